"""Training foresight: what a network trained on a keypoint set will fail to learn, from the mesh's shape
symmetries alone, before anyone trains.

A network that cannot tell a symmetric view of the shape from the view itself (the texture is weak, or too
small at the training distance) sees the same image labelled under both poses, ``T_cam_obj`` and
``T_cam_obj @ S``, and learns the mean of the two labellings. For a symmetry ``S`` of the shape:

- each keypoint ``a`` lands where keypoint ``pi_S(a)`` is: the two are *confusable*;
- each PAF edge ``(a, b)`` whose image ``(pi_S(a), pi_S(b))`` is ``(b, a)`` is drawn both ways at the same
  place in training: its PAF is learnt as zero, the edge is *dead* unless ``S`` is declared (the training
  labels then give each view one labelling); ``kppaf eval --edges`` measures exactly this afterwards;
- an edge mapped onto another edge shares its band with it and survives, weakened.

``pi_S`` is the one-to-one assignment of the moved keypoints ``S @ xyz`` to the keypoints that minimises the
total distance (a set placed by FPS is only roughly symmetric: the sugar box's keypoints land 17 to 43 mm
from their partners on a 206 mm box, and the network confuses them all the same). A continuous symmetry
moves every keypoint off its axis along a circle: all of them are confusable and every edge with an end off
the axis is dead.

The symmetries are those :func:`kppaf_core.objects.symmetry.suggest_symmetries` finds on the mesh
(texture ignored), whether or not the set declares them. Pure numpy/scipy; no printing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from kppaf_core.objects.symmetry import (ContinuousSymmetry, SymmetrySuggestion, suggest_symmetries,
                                         symmetry_transforms)

__all__ = ["SymmetryEffect", "Foresight", "shape_symmetries", "foresight", "propose_edges", "DECLARE_CONSEQUENCE"]

# What declaring a symmetry does, said wherever the remedy is offered (the command and the app).
DECLARE_CONSEQUENCE = ("the training labels and ADD-S then use it (each view gets one labelling, so its "
                       "dead edges are learnt); ADD of a textured object then counts the symmetric pose as wrong")

# A shape symmetry counts as declared when the declared set holds a member within these of it.
_DECLARED_ROT_DEG = 3.0
_DECLARED_T_FRACTION = 0.02  # of the diameter (offsets found on one mesh by two runs agree to ~1 mm)
# A keypoint is on a continuous symmetry's axis (it does not move) within this fraction of the diameter.
_ON_AXIS_FRACTION = 0.02


@dataclass(frozen=True)
class SymmetryEffect:
    """What one symmetry of the shape does to a keypoint set.

    kind: "discrete" (one rotation ``transform``) or "continuous" (every rotation about ``axis``).
    label: e.g. "half turn about [-0.04 0.01 1.00]". axis: (3,) unit; offset: (3,) mm, a point on the axis.
    angle_deg: the rotation's angle (discrete), 0 for continuous. transform: (4, 4) (discrete) or None.
    suggestion: index into the suggestions it came from.
    declared: the keypoint set declares it (its labels then give each view one labelling).
    keypoint_map: (K,) pi_S as a tuple (discrete), None (continuous: a keypoint off the axis maps onto a circle).
    map_error_mm: (K,) distance from ``S @ xyz[a]`` to ``xyz[pi_S(a)]`` (discrete), else empty.
    confusable: keypoints ``a`` with ``pi_S(a) != a`` (continuous: every keypoint off the axis).
    reversed_edges: edges mapped onto themselves reversed (dead unless declared).
    mapped_edges: (e, f) pairs, edge e mapped onto another edge f (either direction).
    """

    kind: Literal["discrete", "continuous"]
    label: str
    axis: np.ndarray
    offset: np.ndarray
    angle_deg: float
    transform: np.ndarray | None
    suggestion: int
    declared: bool
    keypoint_map: tuple[int, ...] | None
    map_error_mm: tuple[float, ...]
    confusable: tuple[int, ...]
    reversed_edges: tuple[int, ...]
    mapped_edges: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Foresight:
    """The report: one :class:`SymmetryEffect` per symmetry of the shape, and what follows.

    dead_edges: edges that an undeclared shape symmetry maps onto themselves reversed (sorted).
    proposed_edges: an edge graph with no dead edge (:func:`propose_edges`), or None with ``why_no_proposal``.
    """

    effects: tuple[SymmetryEffect, ...]
    n_keypoints: int
    edges: tuple[tuple[int, int], ...]
    dead_edges: tuple[int, ...]
    proposed_edges: tuple[tuple[int, int], ...] | None
    why_no_proposal: str | None

    def dead_by(self, effect: SymmetryEffect) -> tuple[int, ...]:
        """The edges ``effect`` kills: its reversed edges unless it is declared."""
        return () if effect.declared else effect.reversed_edges

    def undeclared_with_dead_edges(self) -> list[SymmetryEffect]:
        return [e for e in self.effects if not e.declared and e.reversed_edges]

    def rows(self, names: Sequence[str]) -> list[dict[str, str]]:
        """One row per symmetry, the columns the command's table and the app's panel show."""
        out = []
        for i, e in enumerate(self.effects):
            dead = ", ".join(f"{j} ({names[a]}-{names[b]})" for j in e.reversed_edges
                             for a, b in [self.edges[j]]) or "none"
            onto = ", ".join(f"{a}->{b}" for a, b in e.mapped_edges) or "none"
            if e.kind == "continuous":
                conf = "all off the axis" if len(e.confusable) == self.n_keypoints else \
                    ", ".join(names[a] for a in e.confusable) or "none"
            else:
                pi = e.keypoint_map
                conf = ", ".join(f"{names[a]}~{names[pi[a]]}" if pi[pi[a]] == a else f"{names[a]}->{names[pi[a]]}"
                                 for a in e.confusable if a < pi[a] or pi[pi[a]] != a) or "none"
            out.append({"#": str(i + 1), "symmetry": e.label, "declared": "yes" if e.declared else "no",
                        "edges reversed (dead unless declared)": dead, "edges onto other edges": onto,
                        "confusable keypoints": conf})
        return out


def shape_symmetries(mesh: "trimesh.Trimesh", *, samples: int = 20_000, seed: int = 0,  # noqa: F821
                     tol_mm: float | None = None, max_n: int = 8) -> list[SymmetrySuggestion]:
    """The shape's symmetries as ``kppaf symmetries`` finds them (the same sampling and defaults)."""
    from kppaf_core.objects.mesh import sample_surface

    pts, _ = sample_surface(mesh, samples, seed=seed)
    return suggest_symmetries(pts, tol_mm=tol_mm, max_n=max_n)


def _rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def _angle_name(deg: float) -> str:
    if abs(deg - 180.0) < 0.5:
        return "half turn"
    if abs(deg - 90.0) < 0.5:
        return "quarter turn"
    return f"{deg:.0f} deg turn"


def _fmt(v: np.ndarray) -> str:
    return "[" + " ".join(f"{x:.2f}" for x in v) + "]"


def _is_declared(T: np.ndarray, declared: np.ndarray, t_tol: float) -> bool:
    if len(declared) == 0:
        return False
    cos = (np.einsum("mij,ij->m", declared[:, :3, :3], T[:3, :3]) - 1.0) / 2.0
    dt = np.linalg.norm(declared[:, :3, 3] - T[:3, 3], axis=1)
    return bool(np.any((cos >= math.cos(math.radians(_DECLARED_ROT_DEG))) & (dt <= t_tol)))


def _continuous_declared(axis: np.ndarray, offset: np.ndarray, declared: Sequence[ContinuousSymmetry],
                         t_tol: float) -> bool:
    for c in declared:
        if abs(float(c.axis @ axis)) < math.cos(math.radians(_DECLARED_ROT_DEG)):
            continue
        d = offset - c.offset
        if np.linalg.norm(d - (d @ c.axis) * c.axis) <= t_tol:
            return True
    return False


def _edge_index(edges: Sequence[tuple[int, int]]) -> dict[tuple[int, int], int]:
    out: dict[tuple[int, int], int] = {}
    for j, (a, b) in enumerate(edges):
        out.setdefault((min(a, b), max(a, b)), j)
    return out


def _discrete_effect(T: np.ndarray, xyz: np.ndarray, edges: Sequence[tuple[int, int]]
                     ) -> tuple[tuple[int, ...], tuple[float, ...], tuple[int, ...], tuple[int, ...],
                                tuple[tuple[int, int], ...]]:
    from scipy.optimize import linear_sum_assignment

    moved = xyz @ T[:3, :3].T + T[:3, 3]  # (K, 3)
    cost = np.linalg.norm(moved[:, None, :] - xyz[None, :, :], axis=2)  # (K, K)
    _, pi = linear_sum_assignment(cost)
    err = tuple(float(cost[a, pi[a]]) for a in range(len(xyz)))
    index = _edge_index(edges)
    rev, onto = [], []
    for j, (a, b) in enumerate(edges):
        pa, pb = int(pi[a]), int(pi[b])
        if (pa, pb) == (b, a):
            rev.append(j)
        elif (pa, pb) != (a, b):
            f = index.get((min(pa, pb), max(pa, pb)))
            if f is not None and f != j:
                onto.append((j, f))
    conf = tuple(a for a in range(len(xyz)) if int(pi[a]) != a)
    return tuple(int(p) for p in pi), err, conf, tuple(rev), tuple(onto)


def foresight(xyz_mm: np.ndarray, edges: Sequence[tuple[int, int]], suggestions: Sequence[SymmetrySuggestion], *,
              diameter_mm: float, declared_discrete: np.ndarray | None = None,
              declared_continuous: Sequence[ContinuousSymmetry] = (), n_edges: int = 12) -> Foresight:
    """What the shape's symmetries do to a keypoint set (see the module's docstring for the rules).

    xyz_mm: (K, 3) keypoints, object frame, mm. edges: E pairs of 0-based indices.
    suggestions: the shape's symmetries (:func:`shape_symmetries`). diameter_mm: the object's diameter
    (sets the tolerance of "declared" and "on the axis"). declared_discrete: (N, 4, 4), the set's
    ``symmetries_discrete``; declared_continuous: its continuous ones. n_edges: size of the proposed graph.

    >>> from kppaf_core.objects.symmetry import SymmetrySuggestion, n_fold
    >>> xyz = np.array([[10., 0, 5], [-10, 0, 5], [0, 10, -5], [0, -10, -5]])
    >>> turn = SymmetrySuggestion("discrete", np.array([0., 0, 1]), np.zeros(3), 2, 0.5, n_fold([0, 0, 1], 2))
    >>> f = foresight(xyz, [(0, 1), (1, 2), (2, 3), (3, 0)], [turn], diameter_mm=30.0, n_edges=4)
    >>> f.dead_edges, f.effects[0].keypoint_map
    ((0, 2), (1, 0, 3, 2))
    """
    xyz = np.asarray(xyz_mm, dtype=np.float64).reshape(-1, 3)
    E = tuple((int(a), int(b)) for a, b in edges)
    for j, (a, b) in enumerate(E):
        if not (0 <= a < len(xyz) and 0 <= b < len(xyz)):
            raise ValueError(f"edges[{j}]: {a, b} out of range for {len(xyz)} keypoints")
    if not (diameter_mm > 0):
        raise ValueError(f"diameter_mm: expected a positive number, got {diameter_mm!r}")
    t_tol = _DECLARED_T_FRACTION * diameter_mm
    declared = np.zeros((0, 4, 4)) if declared_discrete is None else np.asarray(declared_discrete, float).reshape(-1, 4, 4)
    # Every member the declared set implies (discretised continuous axes included, as training uses them).
    members = symmetry_transforms(declared, list(declared_continuous), max_sym_disc_step=0.02)
    effects: list[SymmetryEffect] = []
    for si, s in enumerate(suggestions):
        axis, offset = np.asarray(s.axis, float), np.asarray(s.offset, float)
        if s.kind == "continuous":
            r = xyz - offset
            radius = np.linalg.norm(r - np.outer(r @ axis, axis), axis=1)
            off_axis = radius > _ON_AXIS_FRACTION * diameter_mm
            conf = tuple(int(a) for a in np.flatnonzero(off_axis))
            rev = tuple(j for j, (a, b) in enumerate(E) if off_axis[a] or off_axis[b])
            effects.append(SymmetryEffect(
                "continuous", f"continuous about {_fmt(axis)} through {_fmt(offset)} mm", axis, offset, 0.0, None, si,
                _continuous_declared(axis, offset, declared_continuous, t_tol), None, (), conf, rev, ()))
            continue
        for T in s.transforms:
            T = np.asarray(T, float)
            deg = _rotation_angle_deg(T[:3, :3])
            pi, err, conf, rev, onto = _discrete_effect(T, xyz, E)
            effects.append(SymmetryEffect(
                "discrete", f"{_angle_name(deg)} about {_fmt(axis)} through {_fmt(offset)} mm", axis, offset, deg,
                T, si, _is_declared(T, members, t_tol), pi, err, conf, rev, onto))
    dead = tuple(sorted({j for e in effects if not e.declared for j in e.reversed_edges}))
    proposal, why = propose_edges(xyz, effects, n_edges=n_edges)
    return Foresight(tuple(effects), len(xyz), E, dead, proposal, why)


def propose_edges(xyz_mm: np.ndarray, effects: Sequence[SymmetryEffect], *, n_edges: int = 12
                  ) -> tuple[tuple[tuple[int, int], ...] | None, str | None]:
    """An edge graph no undeclared shape symmetry kills: ``n_edges`` edges (fewer if fewer pairs are
    allowed), connected, none mapped onto itself reversed, short ones preferred (a short edge is more
    often visible whole). The shortest spanning tree over the allowed pairs first (connected), then the
    shortest remaining pairs. Returns (edges, None), or (None, why) when no connected graph exists
    (a continuous symmetry with every keypoint off its axis forbids every pair).
    """
    xyz = np.asarray(xyz_mm, dtype=np.float64).reshape(-1, 3)
    K = len(xyz)
    if K < 2:
        return None, "fewer than 2 keypoints"
    forbidden: set[tuple[int, int]] = set()
    for e in effects:
        if e.declared:
            continue
        if e.kind == "continuous":
            off = set(e.confusable)
            forbidden |= {(a, b) for a in range(K) for b in range(a + 1, K) if a in off or b in off}
        else:
            pi = e.keypoint_map
            forbidden |= {(min(a, pi[a]), max(a, pi[a])) for a in range(K) if pi[pi[a]] == a and pi[a] != a}
    pairs = sorted(((float(np.linalg.norm(xyz[a] - xyz[b])), a, b) for a in range(K) for b in range(a + 1, K)
                    if (a, b) not in forbidden))
    parent = list(range(K))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    tree, rest = [], []
    for d, a, b in pairs:
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[ra] = rb
            tree.append((a, b))
        else:
            rest.append((a, b))
    if len(tree) != K - 1:
        return None, ("no connected edge graph avoids the dead pairs: every pair of keypoints is reversed by an "
                      "undeclared symmetry, or joins a keypoint that a continuous one moves; declare the symmetry")
    chosen = tree + rest[:max(0, n_edges - len(tree))]
    return tuple(sorted(chosen)), None
