"""Object symmetries: BOP I/O, constructors, the full symmetry set, closure checks, pose canonicalisation
and symmetry suggestions from surface samples.

Conventions (BOP, see ``CONVENTIONS.md``): a symmetry ``S`` is a rigid transform of the object frame in
millimetres, a 4x4 matrix ``[[S_R, S_t], [0, 1]]`` that maps the model onto itself. It applies to a
ground-truth pose ``T_cam_obj = (R_gt, t_gt)`` as ``(R_gt @ S_R, R_gt @ S_t + t_gt)``, i.e.
``T_cam_obj @ S``. A continuous symmetry is a rotation by any angle about ``axis`` through the point
``offset``: ``S_R = Rot(axis, theta)``, ``S_t = -S_R @ offset + offset``.

Pure numpy/scipy: no I/O, no printing (``logging`` only), no import of other kppaf modules.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.spatial import cKDTree

logger = logging.getLogger(__name__)

__all__ = [
    "ContinuousSymmetry",
    "SymmetrySuggestion",
    "discrete_from_bop",
    "continuous_from_bop",
    "to_bop",
    "rotation_about",
    "n_fold",
    "symmetry_transforms",
    "check_closure",
    "canonical_pose",
    "canonical_poses",
    "suggest_symmetries",
    "suggestions_to_symmetries",
]

# Largest deviation of S_R^T S_R from I (max abs entry) accepted when reading a rotation. BOP files store
# about 6 decimals (0.866025), i.e. errors ~1e-6; 1e-3 still catches a typo or a scaled matrix.
_ORTHO_TOL = 1e-3
# Accepted deviation of the last row of a 4x4 from [0, 0, 0, 1].
_ROW_TOL = 1e-6


# ----------------------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


def _vec3(x: Any, name: str) -> np.ndarray:
    """(3,) float64 from anything array-like, or ValueError naming ``name``."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected 3 numbers, got non-numeric {x!r}") from exc
    if a.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite numbers, got {a.tolist()}")
    return a


def _unit_axis(x: Any, name: str) -> np.ndarray:
    a = _vec3(x, name)
    norm = float(np.linalg.norm(a))
    if norm < 1e-9:
        raise ValueError(f"{name}: expected a non-zero axis, got {a.tolist()}")
    return a / norm


def _skew(a: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) cross-product matrix, ``_skew(a) @ v == np.cross(a, v)``."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(3,) unit axis, (M,) angles -> (M, 3, 3) rotations (Rodrigues)."""
    K = _skew(axis)
    c = np.cos(angles)[:, None, None]
    s = np.sin(angles)[:, None, None]
    return c * np.eye(3) + s * K + (1.0 - c) * np.outer(axis, axis)  # (M, 3, 3)


def _rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(M, 3, 3), (M, 3) -> (M, 4, 4)."""
    T = np.zeros((R.shape[0], 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T


def _about(axis: np.ndarray, angles: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Rotations about the line through ``offset``: (M,) angles -> (M, 4, 4), t = -R @ offset + offset."""
    R = _rotations(axis, angles)  # (M, 3, 3)
    t = offset - R @ offset  # (M, 3)
    return _rigid(R, t)


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> nearest proper rotation(s) in the Frobenius sense (SVD projection)."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def _rotation_problem(R: np.ndarray) -> str | None:
    """Why a (3, 3) matrix is not a proper rotation within ``_ORTHO_TOL``, or None."""
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > _ORTHO_TOL:
        return f"rotation part is not orthonormal (max |R^T R - I| = {err:.3g} > {_ORTHO_TOL:g})"
    if np.linalg.det(R) < 0:
        return "rotation part is a reflection (det = -1), not a rigid motion"
    return None


def _as_transforms(x: Any, name: str) -> np.ndarray:
    """None / [] / (N, 4, 4) array-like -> (N, 4, 4) float64, or ValueError."""
    if x is None:
        return np.zeros((0, 4, 4))
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return np.zeros((0, 4, 4))
    if a.ndim != 3 or a.shape[1:] != (4, 4):
        raise ValueError(f"{name}: expected shape (N, 4, 4), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite numbers")
    return a


def _as_continuous(x: Any, name: str) -> list[ContinuousSymmetry]:
    if x is None:
        return []
    out = list(x)
    for i, c in enumerate(out):
        if not isinstance(c, ContinuousSymmetry):
            raise ValueError(f"{name}[{i}]: expected ContinuousSymmetry, got {type(c).__name__}")
    return out


# ----------------------------------------------------------------------------------------------------------
# Data types
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ContinuousSymmetry:
    """A continuous rotational symmetry: any rotation about ``axis`` through ``offset``.

    axis: (3,) unit vector (normalised on construction). offset: (3,) mm, any point on the axis.
    Arrays are stored read-only copies; equality compares values exactly.
    """

    axis: np.ndarray
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis", _readonly(_unit_axis(self.axis, "axis")))
        object.__setattr__(self, "offset", _readonly(_vec3(self.offset, "offset")))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ContinuousSymmetry):
            return NotImplemented
        return bool(np.array_equal(self.axis, other.axis) and np.array_equal(self.offset, other.offset))

    def __hash__(self) -> int:
        return hash((self.axis.tobytes(), self.offset.tobytes()))

    def __repr__(self) -> str:
        return f"ContinuousSymmetry(axis={self.axis.tolist()}, offset={self.offset.tolist()})"


@dataclass(frozen=True, eq=False)
class SymmetrySuggestion:
    """A symmetry proposed by :func:`suggest_symmetries` from the geometry alone.

    kind: "discrete" (an ``n``-fold axis) or "continuous" (``n == 0``).
    axis: (3,) unit vector, sign chosen so that its largest component is positive.
    offset: (3,) mm, the point of the axis nearest the bounding-box centre (or ``centre_mm``).
    score_mm: mean nearest-neighbour distance (mm) of the rotated samples to the samples, the worst over
    the rotations tested (2 pi k / n for k <= n / 2; 0.7, 1.9, 2.9 rad for continuous).
    transforms: (n-1, 4, 4) for discrete (identity excluded), (0, 4, 4) for continuous.
    """

    kind: Literal["discrete", "continuous"]
    axis: np.ndarray
    offset: np.ndarray
    n: int
    score_mm: float
    transforms: np.ndarray

    def __repr__(self) -> str:
        ax = np.round(self.axis, 4).tolist()
        off = np.round(self.offset, 3).tolist()
        return (
            f"SymmetrySuggestion(kind={self.kind!r}, n={self.n}, axis={ax}, offset={off}, "
            f"score_mm={self.score_mm:.3f})"
        )


# ----------------------------------------------------------------------------------------------------------
# BOP I/O
# ----------------------------------------------------------------------------------------------------------


def discrete_from_bop(sym_list: Sequence[Sequence[float]] | None) -> np.ndarray:
    """BOP ``symmetries_discrete`` -> (N, 4, 4) float64.

    sym_list: N entries of 16 numbers each, a row-major 4x4 with the translation in mm (identity not listed).
    Rotation parts are checked (orthonormal within 1e-3, det +1) and then projected onto the nearest exact
    rotation, so that files written with 6 decimals compose cleanly. Raises ValueError naming the index.
    """
    if sym_list is None:
        return np.zeros((0, 4, 4))
    if isinstance(sym_list, (str, bytes, Mapping)):
        raise ValueError(f"symmetries_discrete: expected a list of 16-number lists, got {type(sym_list).__name__}")
    out = np.zeros((len(sym_list), 4, 4))
    for i, entry in enumerate(sym_list):
        where = f"symmetries_discrete[{i}]"
        try:
            a = np.asarray(entry, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: expected 16 numbers, got non-numeric {entry!r}") from exc
        if a.ndim != 1:
            raise ValueError(f"{where}: expected a flat list of 16 numbers, got shape {a.shape}")
        if a.size != 16:
            raise ValueError(f"{where}: expected 16 numbers, got {a.size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: expected finite numbers, got {a.tolist()}")
        T = a.reshape(4, 4)
        if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > _ROW_TOL:
            raise ValueError(f"{where}: expected last row [0, 0, 0, 1], got {T[3].tolist()}")
        problem = _rotation_problem(T[:3, :3])
        if problem is not None:
            raise ValueError(f"{where}: {problem}")
        T = T.copy()
        T[:3, :3] = _nearest_rotation(T[:3, :3])
        T[3] = [0.0, 0.0, 0.0, 1.0]
        out[i] = T
    return out


def continuous_from_bop(sym_list: Sequence[Mapping[str, Any]] | None) -> list[ContinuousSymmetry]:
    """BOP ``symmetries_continuous`` -> list of :class:`ContinuousSymmetry`.

    sym_list: entries ``{"axis": [x, y, z], "offset": [x, y, z] (mm)}``. ``offset`` may be omitted (origin);
    other keys are rejected so that a typo does not silently become a zero offset. The axis is normalised.
    Raises ValueError naming the index.
    """
    if sym_list is None:
        return []
    if isinstance(sym_list, (str, bytes, Mapping)):
        raise ValueError(f"symmetries_continuous: expected a list of dicts, got {type(sym_list).__name__}")
    out: list[ContinuousSymmetry] = []
    for i, entry in enumerate(sym_list):
        where = f"symmetries_continuous[{i}]"
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}: expected a dict with 'axis' and 'offset', got {type(entry).__name__}")
        unknown = set(entry) - {"axis", "offset"}
        if unknown:
            raise ValueError(f"{where}: unexpected keys {sorted(unknown)}, expected 'axis' and 'offset'")
        if "axis" not in entry:
            raise ValueError(f"{where}: missing 'axis'")
        axis = _unit_axis(entry["axis"], f"{where}.axis")
        offset = _vec3(entry.get("offset", (0.0, 0.0, 0.0)), f"{where}.offset")
        out.append(ContinuousSymmetry(axis=axis, offset=offset))
    return out


def _clean(x: np.ndarray) -> list[float]:
    # cos(pi/2) = 6e-17 and -0.0 make files noisy; values this small mean 0 in mm and in rotations.
    x = np.where(np.abs(x) < 1e-12, 0.0, x)
    return [float(v) for v in x.ravel()]


def to_bop(
    discrete: np.ndarray | Sequence[np.ndarray] | None,
    continuous: Sequence[ContinuousSymmetry] | None = None,
) -> dict[str, list]:
    """(N, 4, 4) discrete + continuous list -> the symmetry part of a ``models_info.json`` entry.

    Returns ``{"symmetries_discrete": [[16 floats], ...], "symmetries_continuous": [{"axis", "offset"}]}``,
    with a key left out when its list is empty (as BOP does). An identity in ``discrete`` is dropped,
    since BOP does not list it.
    """
    D = _as_transforms(discrete, "discrete")
    C = _as_continuous(continuous, "continuous")
    out: dict[str, list] = {}
    disc = [_clean(T) for T in D if not np.allclose(T, np.eye(4), atol=1e-9)]
    if disc:
        out["symmetries_discrete"] = disc
    if C:
        out["symmetries_continuous"] = [{"axis": _clean(c.axis), "offset": _clean(c.offset)} for c in C]
    return out


# ----------------------------------------------------------------------------------------------------------
# Constructors and the full set
# ----------------------------------------------------------------------------------------------------------


def rotation_about(axis: Any, angle: float, offset: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4): rotation by ``angle`` (rad) about ``axis`` through ``offset`` (mm), t = -R @ offset + offset."""
    a = _unit_axis(axis, "axis")
    o = _vec3(offset, "offset")
    if not np.isfinite(angle):
        raise ValueError(f"angle: expected a finite number, got {angle!r}")
    return _about(a, np.array([float(angle)]), o)[0]


def n_fold(axis: Any, n: int, offset: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """(n-1, 4, 4): rotations by 2 pi k / n, k = 1..n-1, about ``axis`` through ``offset`` (mm).

    The identity (k = 0) is excluded, as in BOP's ``symmetries_discrete``; n = 1 gives (0, 4, 4).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    a = _unit_axis(axis, "axis")
    o = _vec3(offset, "offset")
    k = np.arange(1, int(n))
    return _about(a, 2.0 * np.pi * k / int(n), o)


def symmetry_transforms(
    discrete: np.ndarray | None,
    continuous: Sequence[ContinuousSymmetry] | None = None,
    max_sym_disc_step: float = 0.01,
) -> np.ndarray:
    """(M, 4, 4): every symmetry transform, the identity first, as BOP's ``get_symmetry_transformations``.

    discrete: (N, 4, 4) without the identity (BOP style; an identity in it is kept as a duplicate).
    Each continuous symmetry is discretised into ``steps = ceil(pi / max_sym_disc_step)`` rotations by
    ``2 pi i / steps``; a step of 0.01 gives 315. Step 0 (the identity) is included once for all continuous
    axes together, so one axis gives 315 members and one axis with N discrete ones 315 * (N + 1).
    Each discrete element D (identity included) is combined with each continuous element C as C @ D,
    i.e. ``R = R_c @ R_d, t = R_c @ t_d + t_c``. Several continuous axes are concatenated, not multiplied,
    as bop_toolkit does (the result is then not a group).

    Note: older bop_toolkit releases start the continuous steps at i = 1 and so leave the identity (and
    the pure discrete elements) out of the set whenever a continuous symmetry exists; here it is always in.
    """
    D = _as_transforms(discrete, "discrete")
    C = _as_continuous(continuous, "continuous")
    if not (np.isfinite(max_sym_disc_step) and max_sym_disc_step > 0):
        raise ValueError(f"max_sym_disc_step: expected a positive number, got {max_sym_disc_step!r}")
    D_all = np.concatenate([np.eye(4)[None], D], axis=0)  # (N+1, 4, 4)
    if not C:
        return D_all
    steps = int(math.ceil(math.pi / max_sym_disc_step))
    angles = 2.0 * math.pi * np.arange(1, steps) / steps
    conts = [np.eye(4)[None]] + [_about(c.axis, angles, c.offset) for c in C]
    C_all = np.concatenate(conts, axis=0)  # (Mc, 4, 4), identity first
    # Discrete-major order like bop_toolkit: for each D, all C.
    return np.einsum("cij,djk->dcik", C_all, D_all).reshape(-1, 4, 4)  # (N+1)*Mc x 4 x 4


# ----------------------------------------------------------------------------------------------------------
# Closure
# ----------------------------------------------------------------------------------------------------------


def _rot_angle_deg(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (...) rotation angle in degrees."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def check_closure(
    transforms: np.ndarray,
    *,
    rot_tol_deg: float = 1.0,
    trans_tol_mm: float = 1.0,
    max_problems: int = 20,
) -> list[str]:
    """Check that a symmetry set is closed under composition; return the problems (empty list = closed).

    transforms: (M, 4, 4). The identity is treated as a member whether listed or not. For every pair
    (A, B) of members, A @ B must lie within ``rot_tol_deg`` (angle of the relative rotation) and
    ``trans_tol_mm`` (translation difference) of some member. At most ``max_problems`` messages are
    returned, followed by one line counting the rest. Also reports members that are not rigid.

    The tolerances suit BOP's discretised continuous sets (step 1.14 deg at 0.01 rad): products of
    discretised steps land exactly on other steps, so 1 deg and 1 mm only absorb rounding in the files.
    """
    T = _as_transforms(transforms, "transforms")
    if max_problems < 0:
        raise ValueError(f"max_problems: expected >= 0, got {max_problems}")
    if not (rot_tol_deg > 0 and trans_tol_mm > 0):
        raise ValueError(f"tolerances must be positive, got rot_tol_deg={rot_tol_deg}, trans_tol_mm={trans_tol_mm}")
    problems: list[str] = []
    for i in range(T.shape[0]):
        p = _rotation_problem(T[i, :3, :3])
        if p is not None or np.max(np.abs(T[i, 3] - [0, 0, 0, 1])) > _ROW_TOL:
            problems.append(f"transforms[{i}] is not a rigid transform: {p or 'last row is not [0, 0, 0, 1]'}")
    if problems:
        return problems
    is_id = np.array([np.allclose(t, np.eye(4), atol=1e-9) for t in T], dtype=bool)
    members = np.concatenate([np.eye(4)[None], T], axis=0)  # (M+1, 4, 4): index 0 = implicit identity
    names = ["I"] + [f"T[{i}]" for i in range(T.shape[0])]
    gen = np.flatnonzero(~is_id)  # products with the identity are trivially members
    if gen.size == 0:
        return []
    # Search in a joint feature space where both tolerances have unit length: any member that meets both
    # tolerances lies within sqrt(2) of the product, so the candidates of a radius-sqrt(2) search include it.
    # Frobenius distance of rotations = 2 sqrt(2) sin(angle / 2).
    rot_scale = 2.0 * math.sqrt(2.0) * math.sin(math.radians(rot_tol_deg) / 2.0)

    def feat(X: np.ndarray) -> np.ndarray:
        return np.concatenate([X[:, :3, :3].reshape(-1, 9) / rot_scale, X[:, :3, 3] / trans_tol_mm], axis=1)

    tree = cKDTree(feat(members))
    A = T[gen]
    prods = np.einsum("aij,bjk->abik", A, A).reshape(-1, 4, 4)  # (G*G, 4, 4)
    pair_a = np.repeat(gen, gen.size)
    pair_b = np.tile(gen, gen.size)
    k = min(4, members.shape[0])
    _, idx = tree.query(feat(prods), k=k, distance_upper_bound=math.sqrt(2.0) + 1e-9)
    idx = idx.reshape(prods.shape[0], k)
    ok = np.zeros(prods.shape[0], dtype=bool)
    valid = idx < members.shape[0]
    cos_tol = math.cos(math.radians(rot_tol_deg))
    for j in range(k):
        rows = np.flatnonzero(valid[:, j] & ~ok)  # only products without a match yet
        cand = members[idx[rows, j]]
        P = prods[rows]
        # cos(angle of cand_R^T P_R) = (trace(cand_R^T P_R) - 1) / 2 = (sum(cand_R * P_R) - 1) / 2
        cos_ang = (np.einsum("mij,mij->m", cand[:, :3, :3], P[:, :3, :3]) - 1.0) / 2.0
        dt = np.linalg.norm(cand[:, :3, 3] - P[:, :3, 3], axis=1)
        ok[rows[(cos_ang >= cos_tol - 1e-12) & (dt <= trans_tol_mm)]] = True
    # With all k slots inside the radius an acceptable member might be further down the list: check exactly.
    for p in np.flatnonzero(~ok & valid[:, -1]):
        ang = _rot_angle_deg(np.swapaxes(members[:, :3, :3], 1, 2) @ prods[p, :3, :3])
        dt = np.linalg.norm(members[:, :3, 3] - prods[p, :3, 3], axis=1)
        ok[p] = bool(np.any((ang <= rot_tol_deg) & (dt <= trans_tol_mm)))
    bad = np.flatnonzero(~ok)
    for p in bad[:max_problems]:
        P = prods[p]
        ang = _rot_angle_deg(np.swapaxes(members[:, :3, :3], 1, 2) @ P[:3, :3])
        dt = np.linalg.norm(members[:, :3, 3] - P[:3, 3], axis=1)
        near = int(np.argmin(ang / rot_tol_deg + dt / trans_tol_mm))
        problems.append(
            f"T[{pair_a[p]}] @ T[{pair_b[p]}] (rotation {float(_rot_angle_deg(P[:3, :3])):.2f} deg) is not in the "
            f"set: nearest member {names[near]} differs by {ang[near]:.2f} deg and {dt[near]:.2f} mm "
            f"(tolerance {rot_tol_deg:g} deg, {trans_tol_mm:g} mm)"
        )
    if bad.size > max_problems:
        problems.append(f"... and {bad.size - max_problems} more products outside the set")
    return problems


# ----------------------------------------------------------------------------------------------------------
# Canonicalisation
# ----------------------------------------------------------------------------------------------------------


def _continuous_group(C: list[ContinuousSymmetry]) -> tuple[str, ContinuousSymmetry | None, np.ndarray | None]:
    """Reduce the continuous list to: ("none"|"axis"|"so3", the axis, the fixed point for so3)."""
    if not C:
        return "none", None, None
    first = C[0]
    distinct = [first]
    for c in C[1:]:
        parallel = abs(float(first.axis @ c.axis)) > math.cos(math.radians(0.1))
        if not parallel:
            distinct.append(c)
            continue
        # Two parallel axes on different lines would make a translation a symmetry of a bounded object.
        d = c.offset - first.offset
        off_line = float(np.linalg.norm(d - (d @ first.axis) * first.axis))
        if off_line > 1e-3:
            raise ValueError(
                f"continuous: parallel axes on different lines ({off_line:.3g} mm apart) are not a symmetry "
                "of a bounded object"
            )
    if len(distinct) == 1:
        return "axis", first, None
    # Two non-parallel continuous axes generate all rotations about their common point.
    Ms = [np.eye(3) - np.outer(c.axis, c.axis) for c in distinct]
    A = np.sum(Ms, axis=0)
    b = np.sum([M @ c.offset for M, c in zip(Ms, distinct)], axis=0)
    p = np.linalg.solve(A, b)
    res = max(float(np.linalg.norm(M @ (p - c.offset))) for M, c in zip(Ms, distinct))
    if res > 1e-3:
        raise ValueError(f"continuous: non-parallel axes must intersect, but they miss by {res:.3g} mm")
    return "so3", None, p


def canonical_poses(
    R_cam_obj: np.ndarray,
    t_cam_obj: np.ndarray,
    discrete: np.ndarray | None,
    continuous: Sequence[ContinuousSymmetry] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Batched :func:`canonical_pose`: (B, 3, 3), (B, 3) mm -> (B, 3, 3), (B, 3) mm."""
    R = np.asarray(R_cam_obj, dtype=np.float64)
    t = np.asarray(t_cam_obj, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"R_cam_obj: expected shape (B, 3, 3), got {R.shape}")
    if t.shape != (R.shape[0], 3):
        raise ValueError(f"t_cam_obj: expected shape ({R.shape[0]}, 3), got {t.shape}")
    D = _as_transforms(discrete, "discrete")
    C = _as_continuous(continuous, "continuous")
    kind, cont, centre = _continuous_group(C)
    if kind == "so3":
        # max trace(R_gt @ S_R) over all of SO(3) is at S_R = R_gt^T: the pose keeps only the position of the
        # fixed point, p_cam = R_gt @ p + t_gt = R_can @ p + t_can with R_can = I.
        R_out = np.broadcast_to(np.eye(3), R.shape).copy()
        t_out = t + R @ centre - centre
        return R_out, t_out
    D_all = np.concatenate([np.eye(4)[None], D], axis=0)  # (N+1, 4, 4)
    Rd = D_all[:, :3, :3]
    td = D_all[:, :3, 3]
    if kind == "none":
        scores = np.einsum("bij,dji->bd", R, Rd)  # trace(R @ Rd): (B, N+1)
        best = np.argmax(scores, axis=1)  # (B,)
        S_R, S_t = Rd[best], td[best]  # (B, 3, 3), (B, 3)
    else:
        assert cont is not None
        a, o = cont.axis, cont.offset
        # trace(R Rc(th) Rd) = trace(M Rc(th)) with M = Rd R, and with Rodrigues
        # Rc = cos I + sin [a]x + (1 - cos) a a^T:  = A cos + B sin + C,
        # A = tr M - a^T M a, B = tr(M [a]x), C = a^T M a  ->  max at th = atan2(B, A), value C + hypot(A, B).
        M = np.einsum("dij,bjk->bdik", Rd, R)  # (B, N+1, 3, 3)
        C_ = np.einsum("i,bdij,j->bd", a, M, a)
        A_ = np.trace(M, axis1=-2, axis2=-1) - C_
        B_ = np.einsum("bdij,ji->bd", M, _skew(a))
        scores = C_ + np.hypot(A_, B_)  # (B, N+1)
        best = np.argmax(scores, axis=1)  # (B,)
        ar = np.arange(R.shape[0])
        theta = np.arctan2(B_[ar, best], A_[ar, best])  # (B,)
        Rc = _rotations(a, theta)  # (B, 3, 3)
        tc = o - Rc @ o  # (B, 3)
        S_R = Rc @ Rd[best]  # (B, 3, 3)
        S_t = np.einsum("bij,bj->bi", Rc, td[best]) + tc  # (B, 3)
    R_out = R @ S_R
    t_out = np.einsum("bij,bj->bi", R, S_t) + t
    return R_out, t_out


def canonical_pose(
    R_cam_obj: np.ndarray,
    t_cam_obj: np.ndarray,
    discrete: np.ndarray | None,
    continuous: Sequence[ContinuousSymmetry] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The one pose, among all symmetry-equivalent ones, that training labels use.

    R_cam_obj: (3, 3), t_cam_obj: (3,) mm, discrete: (N, 4, 4) without identity (BOP style),
    continuous: list of :class:`ContinuousSymmetry`. Returns (R (3, 3), t (3,) mm).

    The equivalent poses are ``(R_gt @ S_R, R_gt @ S_t + t_gt)`` for S in the symmetry group
    G = {C(theta) @ D : D in {I} + discrete, theta in [0, 2 pi)}. The rule picks the one that maximises
    ``trace(R_cam_obj @ S_R)``, the pose whose object axes are closest to the camera axes. For each D the
    best continuous angle is solved in closed form (the trace is A cos(theta) + B sin(theta) + C), so
    continuous invariance is exact rather than up to a discretisation.

    Why it is invariant: if a second ground truth is ``T_gt @ S0`` with S0 in G, its equivalent poses are
    ``T_gt @ S0 @ G = T_gt @ G`` because G is a group; the criterion is a function of the resulting pose
    only, so both ground truths pick the same pose. This needs the set to be a group, i.e.
    ``symmetry_transforms(discrete, continuous)`` closed (see :func:`check_closure`). Ties (a measure-zero
    set of poses) are broken by the order of ``discrete``; near them the canonical pose jumps, as any
    choice of one pose per symmetry class must somewhere. Two non-parallel continuous axes mean all
    rotations about their common point: the canonical rotation is then the identity.

    >>> import numpy as np
    >>> flips = n_fold([0, 0, 1], 2)                 # a 2-fold axis along z
    >>> R = rotation_about([0, 0, 1], 3.0)[:3, :3]   # 172 deg about z: close to the flip
    >>> R_c, t_c = canonical_pose(R, np.array([0.0, 0.0, 500.0]), flips)
    >>> print(round(float(np.degrees(np.arctan2(R_c[1, 0], R_c[0, 0]))), 2))  # 172 - 180 deg
    -8.11
    >>> can = [ContinuousSymmetry(axis=np.array([0.0, 0.0, 1.0]))]
    >>> R_c, _ = canonical_pose(R, np.array([0.0, 0.0, 500.0]), None, can)
    >>> bool(np.allclose(R_c, np.eye(3)))
    True
    """
    R = np.asarray(R_cam_obj, dtype=np.float64)
    t = np.asarray(t_cam_obj, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R_cam_obj: expected shape (3, 3), got {R.shape}")
    if t.shape != (3,):
        raise ValueError(f"t_cam_obj: expected shape (3,), got {t.shape}")
    R_out, t_out = canonical_poses(R[None], t[None], discrete, continuous)
    return R_out[0], t_out[0]


# ----------------------------------------------------------------------------------------------------------
# Suggestions from geometry
# ----------------------------------------------------------------------------------------------------------

_CONT_ANGLES = (0.7, 1.9, 2.9)  # rad; not near 2 pi k / n for small n, so only a continuous axis passes all
_SAME_LINE_DEG = 2.0  # two axes closer than this are the same suggestion
_SNAP_DEG = 1.0  # a polished axis this close to a frame axis is tried exactly along it
_N_QUERY = 1000  # rotated samples per score: the standard error of the mean is then ~2 % of it
_N_QUICK = 300  # rotated samples for the early rejection of a rotation
_N_ICP = 500  # samples per ICP step
_OUTLIER_FACTOR = 3.0  # a rotated sample farther than this many tolerances from the surface is an outlier
_OUTLIER_FRAC = 0.01  # at most this fraction of outliers: a mug handle (~5 %) must not average away
_REFINE_FACTOR = 4.0  # a candidate within this factor of passing is refined by ICP
_CAP_FACTOR = 10.0  # while screening, nearest-neighbour distances are capped at this many tolerances


class _Scorer:
    """Scores a rigid transform of the samples against the samples (KD-tree nearest neighbours).

    ``badness`` <= 1 passes: max(mean distance / tol, outlier fraction / _OUTLIER_FRAC).
    """

    def __init__(self, pts: np.ndarray) -> None:
        self.pts = pts
        self.tree = cKDTree(pts)
        rng = np.random.default_rng(0)  # fixed: the suggestions are a pure function of the points
        self.q = pts[rng.permutation(pts.shape[0])[:_N_QUERY]]
        self.tol = np.inf

    def measure(self, T: np.ndarray, n: int = _N_QUERY, capped: bool = True) -> tuple[float, float]:
        """(mean distance mm, badness) of the first ``n`` query samples moved by T (4, 4)."""
        cap = _CAP_FACTOR * self.tol if capped else np.inf
        # The cap bounds the KD-tree search: far-off points of a wrong rotation are what make it slow.
        d, _ = self.tree.query(self.q[:n] @ T[:3, :3].T + T[:3, 3], distance_upper_bound=cap)
        d = np.minimum(d, cap)
        mean = float(d.mean())
        frac = float(np.mean(d > _OUTLIER_FACTOR * self.tol))
        return mean, max(mean / self.tol, frac / _OUTLIER_FRAC)

    def noise_floor(self) -> float:
        """Mean distance of a sample to its nearest other sample: what an exact symmetry scores."""
        d, _ = self.tree.query(self.q, k=2)
        return float(d[:, 1].mean())


def _fit_rigid(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares R, t with R @ p + t ~ q (Kabsch). P, Q: (K, 3)."""
    mp, mq = P.mean(0), Q.mean(0)
    H = (P - mp).T @ (Q - mq)  # (3, 3)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, mq - R @ mp


def _icp_line(
    sc: _Scorer, axis: np.ndarray, point: np.ndarray, angle: float, iters: int
) -> tuple[np.ndarray, np.ndarray]:
    """Trimmed point-to-point ICP from the rotation by ``angle`` about the line; the refined line.

    The angle is re-imposed after every step, so only the line moves (ICP may slide along a continuous
    symmetry; the line stays well determined). Stops early when the line no longer moves.
    """
    a, c = axis.copy(), point.copy()
    q = sc.q[:_N_ICP]
    gate = _OUTLIER_FACTOR * sc.tol  # outliers (a handle, a tab) must not pull the line
    for _ in range(iters):
        T = _about(a, np.array([angle]), c)[0]
        d, idx = sc.tree.query(q @ T[:3, :3].T + T[:3, 3], distance_upper_bound=gate)
        keep = np.isfinite(d)
        if keep.sum() < 20:
            break
        Rf, tf = _fit_rigid(q[keep], sc.pts[idx[keep]])
        _, V = np.linalg.eigh(0.5 * (Rf + Rf.T))  # the axis has eigenvalue 1, the largest
        a_new = V[:, -1] * (1.0 if V[:, -1] @ a >= 0 else -1.0)
        if a_new @ axis < math.cos(math.radians(10.0)):
            break  # wandered off: not a refinement of this candidate
        Ima = np.eye(3) - Rf
        delta, *_ = np.linalg.lstsq(Ima, tf - Ima @ c, rcond=1e-6)  # (I - R) c = t, minimum-norm step
        delta -= (delta @ a_new) * a_new
        moved = math.degrees(math.acos(min(1.0, float(a_new @ a)))) + float(np.linalg.norm(delta))
        a, c = a_new, c + delta
        if moved < 1e-3:
            break
    return a, c


def _worst(sc: _Scorer, a: np.ndarray, c: np.ndarray, angles: Sequence[float],
           capped: bool = True) -> tuple[float, float]:
    """Worst (mean mm, badness) over rotations by ``angles`` about the line (a, c); stops once clearly failed."""
    m_max, b_max = 0.0, 0.0
    for ang in angles:
        T = _about(a, np.array([ang]), c)[0]
        if capped:
            m, b = sc.measure(T, _N_QUICK)
            if b > 1.5 * _REFINE_FACTOR:
                return m, b
        m, b = sc.measure(T, capped=capped)
        m_max, b_max = max(m_max, m), max(b_max, b)
        if b_max > _REFINE_FACTOR:
            break
    return m_max, b_max


def _evaluate(
    sc: _Scorer, axis: np.ndarray, point: np.ndarray, angles: Sequence[float]
) -> tuple[bool, float, np.ndarray, np.ndarray]:
    """(passes, mean mm, axis, point) of the line, refined by a few ICP steps when it nearly passes."""
    m, b = _worst(sc, axis, point, angles)
    if b <= 1.0 or b > _REFINE_FACTOR:
        return b <= 1.0, m, axis, point
    a2, c2 = _icp_line(sc, axis, point, float(angles[-1]), iters=8)
    m2, b2 = _worst(sc, a2, c2, angles)
    if b2 < b:
        return b2 <= 1.0, m2, a2, c2
    return False, m, axis, point


def _canon_axis(a: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a)
    return a if a[np.argmax(np.abs(a))] > 0 else -a


def _same_line(a1: np.ndarray, a2: np.ndarray) -> bool:
    return abs(float(a1 @ a2)) > math.cos(math.radians(_SAME_LINE_DEG))


def _perpendicular(a1: np.ndarray, a2: np.ndarray) -> bool:
    return abs(float(a1 @ a2)) < math.sin(math.radians(_SAME_LINE_DEG))


def _foot(point: np.ndarray, axis: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The point of the line (point, axis) nearest ``centre``."""
    return point + ((centre - point) @ axis) * axis


@dataclass
class _Cand:
    kind: Literal["discrete", "continuous"]
    axis: np.ndarray
    point: np.ndarray
    n: int
    score: float

    def angles(self) -> tuple[float, ...]:
        return _CONT_ANGLES if self.kind == "continuous" else _n_fold_angles(self.n)


def _n_fold_angles(n: int) -> tuple[float, ...]:
    """2 pi k / n for k = 1..n // 2: a wrong n can pass k = 1 by luck (45 deg on a hexagon), not all k."""
    return tuple(2.0 * math.pi * k / n for k in range(1, n // 2 + 1))


def _classify(sc: _Scorer, a0: np.ndarray, point: np.ndarray, max_n: int, floor: float) -> _Cand | None:
    """Continuous, an n-fold, or None for one candidate axis.

    Every n in 2..max_n (and continuous) is tried; a loose tolerance can let a wrong n pass (a hexagonal
    prism passes as continuous and 8-fold), but only the true group's rotations score near the sampling
    floor. So the excess over the floor, e = score - floor, picks: among the passing candidates within
    2 e_min + 0.1 tol of the best, continuous if it is one of them, else the largest n.
    """
    passing: list[_Cand] = []
    ok, m, a, c = _evaluate(sc, a0, point, _CONT_ANGLES)
    if ok:
        passing.append(_Cand("continuous", a, c, 0, m))
    for n in range(max_n, 1, -1):
        ok, m, a, c = _evaluate(sc, a0, point, _n_fold_angles(n))
        if ok:
            passing.append(_Cand("discrete", a, c, n, m))
    if not passing:
        return None
    excess = [max(f.score - floor, 0.0) for f in passing]
    limit = 2.0 * min(excess) + 0.1 * sc.tol
    good = [f for f, e in zip(passing, excess) if e <= limit]
    return max(good, key=lambda f: math.inf if f.kind == "continuous" else f.n)


def _tidy(found: list[_Cand]) -> list[_Cand]:
    """Drop what other suggestions imply; keep the better of duplicates."""
    out: list[_Cand] = []
    for f in sorted(found, key=lambda f: f.score):
        if not any(g.kind == f.kind and g.n == f.n and _same_line(g.axis, f.axis) for g in out):
            out.append(f)
    conts = [f for f in out if f.kind == "continuous"]
    if len(conts) >= 2 and not _same_line(conts[0].axis, conts[1].axis):
        return conts[:2]  # two continuous axes: all rotations about their common point (a sphere)
    for ca in conts:
        # n-folds on a continuous axis are implied, and with it all perpendicular flips are equivalent.
        out = [f for f in out if f.kind == "continuous" or not _same_line(f.axis, ca.axis)]
        flips = [f for f in out if f.kind == "discrete" and f.n == 2 and _perpendicular(f.axis, ca.axis)]
        out = [f for f in out if not any(f is g for g in flips[1:])]
    return out


def _polish(sc: _Scorer, cand: _Cand, centre: np.ndarray, diag: float) -> _Cand | None:
    """Converge the line by ICP, prefer an exact frame axis and the centre when they score as well (mean
    within 2 %), and check the result with uncapped distances. None if it no longer passes."""
    angles = cand.angles()
    a, c = _icp_line(sc, cand.axis, cand.point, angles[-1], iters=25)
    c = _foot(c, a, centre)
    m, b = _worst(sc, a, c, angles, capped=False)
    c0 = _foot(cand.point, cand.axis, centre)
    m0, b0 = _worst(sc, cand.axis, c0, angles, capped=False)
    if m0 < m:  # ICP optimises its own trimmed criterion, not the mean
        a, c, m, b = cand.axis, c0, m0, b0
    e = np.eye(3)[int(np.argmax(np.abs(a)))]
    e = e if e @ a > 0 else -e
    near_frame = float(e @ a) > math.cos(math.radians(_SNAP_DEG))
    near_centre = float(np.linalg.norm(c - centre)) < 0.01 * diag
    options = []
    if near_frame and near_centre:
        options.append((e, centre))
    if near_frame:
        options.append((e, _foot(c, e, centre)))
    if near_centre:
        options.append((a, centre))
    for a2, c2 in options:
        m2, b2 = _worst(sc, a2, c2, angles, capped=False)
        if m2 <= 1.02 * m and b2 <= 1.0:
            a, c, m, b = a2, c2, m2, b2
            break
    if b > 1.0:
        return None
    return _Cand(cand.kind, _canon_axis(a), c, cand.n, m)


def _line_intersection(cands: list[_Cand]) -> np.ndarray:
    """Least-squares common point of the candidates' lines."""
    Ms = [np.eye(3) - np.outer(f.axis, f.axis) for f in cands]
    return np.linalg.solve(np.sum(Ms, axis=0), np.sum([M @ f.point for M, f in zip(Ms, cands)], axis=0))


def _regularise(sc: _Scorer, found: list[_Cand], centre: np.ndarray) -> list[_Cand]:
    """Make the suggested axes exactly consistent, so that together they form a closed group.

    Each axis is only accurate to a fraction of a degree, so flips about slightly wrong axes compose to
    elements just outside the set. With one main axis (continuous, or n-fold with n >= 3) its flips are
    made exactly perpendicular, through its point, at phi0 + k pi / n; three perpendicular 2-folds (a box)
    become an exact orthonormal frame through one point. Kept only where every regularised axis passes.
    """
    mains = [f for f in found if f.kind == "continuous" or f.n >= 3]
    flips = [f for f in found if f.kind == "discrete" and f.n == 2]
    if len(mains) == 1 and flips:
        main = mains[0]
        a, c = main.axis, main.point
        u = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        phis = np.array([math.atan2(f.axis @ v, f.axis @ u) for f in flips])
        if main.kind == "continuous":
            dirs = [math.cos(phis[0]) * u + math.sin(phis[0]) * v]
        else:
            # Flip lines sit at phi0 + k pi / n (and phi ~ phi + pi): 2 n phi is the same angle for all.
            n = main.n
            phi0 = math.atan2(np.sin(2 * n * phis).sum(), np.cos(2 * n * phis).sum()) / (2 * n)
            for k in range(n):  # keep a flip on an exact frame axis where one is that close (a CAD model)
                for e in np.eye(3):
                    if abs(e @ a) < 1e-12:
                        phi_e = math.atan2(e @ v, e @ u)
                        dphi = (phi_e - phi0 - k * math.pi / n + math.pi / 2) % math.pi - math.pi / 2
                        if abs(dphi) < math.radians(_SNAP_DEG):
                            phi0 += dphi
                            break
                else:
                    continue
                break
            dirs = [math.cos(phi0 + k * math.pi / n) * u + math.sin(phi0 + k * math.pi / n) * v for k in range(n)]
        # Through the point of the main axis where the flips cross it (not necessarily at the box centre).
        hits = []
        for f in flips:
            w = c - f.point
            b = float(a @ f.axis)
            hits.append(c + ((b * (f.axis @ w) - a @ w) / max(1.0 - b * b, 1e-12)) * a)
        c_flip = np.mean(hits, axis=0)
        new = [_Cand("discrete", _canon_axis(d), c_flip, 2, 0.0) for d in dirs]
        fixed = [main]
    elif not mains and len(flips) == 3 and all(
        _perpendicular(f.axis, g.axis) for i, f in enumerate(flips) for g in flips[i + 1:]
    ):
        A = np.stack([f.axis for f in flips], axis=1)  # (3, 3), columns near orthonormal
        U, _, Vt = np.linalg.svd(A)
        Q = U @ Vt
        p = _line_intersection(flips)
        new = [_Cand("discrete", _canon_axis(Q[:, i]), _foot(p, Q[:, i], centre), 2, 0.0) for i in range(3)]
        fixed = []
    else:
        return found
    for f in new:
        f.point = _foot(f.point, f.axis, centre)
        f.score, b = _worst(sc, f.axis, f.point, f.angles(), capped=False)
        if b > 1.0:
            logger.debug("suggest_symmetries: regularised %s fails; keeping the axes as found", f)
            return found
    others = [f for f in found if not any(f is g for g in mains + flips)]
    return fixed + new + others


def suggest_symmetries(
    pts_mm: np.ndarray,
    *,
    centre_mm: np.ndarray | None = None,
    tol_mm: float | None = None,
    max_n: int = 8,
) -> list[SymmetrySuggestion]:
    """Propose rotational symmetries of a shape from surface samples (geometry only).

    pts_mm: (N, 3) points sampled uniformly on the surface (area-weighted, e.g. ``trimesh.sample``), mm.
    centre_mm: (3,) point the candidate axes pass through. Default: the mean of the samples (the surface
    centroid, which every symmetry fixes; the bounding-box centre is off a triangular prism's 3-fold
    axis), with each offset reported as the axis point nearest the bounding-box centre (the BOP origin).
    tol_mm: largest accepted score. Default ``0.01 * d + floor``, d the bounding-box diagonal and floor the
    mean distance of a sample to its nearest other sample, i.e. what an exact symmetry scores from the
    sampling alone (~0.6 mm for 20k samples on a 100 mm box, ~0.9 mm on the YCB can). 1 % of the size
    absorbs scan noise and tessellation (BOP models are accurate to about 1 mm on 100-300 mm objects);
    a wrong rotation moves much of the surface by far more.
    max_n: largest n tried for n-fold axes.

    Returns (continuous first, then discrete by decreasing n) the axes whose rotations pass. A rotation
    is scored on 1000 rotated samples against all samples (KD-tree): ``score_mm`` is the mean
    nearest-neighbour distance; it passes when that is <= tol and at most 1 % of the rotated samples are
    farther than 3 tol (a mug handle, a few % of the surface, would otherwise average away).

    - Candidate axes: the principal axes of the samples about the centre, plus the frame's x, y, z where
      no principal axis is within 5 deg (principal axes are arbitrary where the covariance has equal
      eigenvalues: a square cross-section, a cube). Lines close to passing are refined by trimmed ICP.
    - Per axis, continuous (rotations by 0.7, 1.9, 2.9 rad all pass) and every n in 2..max_n (all of
      2 pi k / n, k <= n / 2, pass) are tried. A loose tolerance can pass wrong ones (a hexagonal prism
      passes as continuous and 8-fold), but only the true group's rotations score near the sampling floor:
      among the passing ones within twice the best excess over the floor (+ 0.1 tol), continuous wins,
      else the largest n. Divisors are not reported separately; an axis with both 3- and 4-fold and
      max_n < 12 reports one of them.
    - For an n-fold axis with n >= 3 the perpendicular plane is scanned for the dihedral flips (a square
      box, a hexagonal nut); perpendicular flips outside that family are dropped. A continuous axis keeps
      one perpendicular flip if there is one (it and the rotations imply all others). Two continuous
      axes mean all rotations (a sphere): only those two are returned.
    - Accepted lines are polished by ICP and snapped to the exact frame axis and / or the centre when that
      scores as well (within 2 %).

    Texture is not considered: a labelled can still gets a continuous axis; whether the symmetry holds
    for a textured object is the user's call. Concatenating the ``transforms`` of the discrete
    suggestions (:func:`suggestions_to_symmetries`) gives the full group for cyclic and dihedral shapes,
    not for a cube (its 3-fold axes are found only by chance): check it with :func:`check_closure`.
    About 0.1-0.5 s for 20k samples on one core.
    """
    pts = np.asarray(pts_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts_mm: expected shape (N, 3), got {pts.shape}")
    if pts.shape[0] < 10:
        raise ValueError(f"pts_mm: expected at least 10 points, got {pts.shape[0]}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("pts_mm: expected finite numbers")
    if isinstance(max_n, bool) or not isinstance(max_n, (int, np.integer)) or max_n < 2:
        raise ValueError(f"max_n: expected an integer >= 2, got {max_n!r}")
    lo, hi = pts.min(0), pts.max(0)
    if centre_mm is None:
        # Axes through the samples' mean (the surface centroid, which every symmetry fixes; the bounding-box
        # centre is not on a triangular prism's 3-fold axis), reported at the foot nearest the box centre.
        centre, pivot = 0.5 * (lo + hi), pts.mean(axis=0)
    else:
        centre = pivot = _vec3(centre_mm, "centre_mm")
    diag = float(np.linalg.norm(hi - lo))
    if diag <= 0:
        raise ValueError("pts_mm: all points coincide")
    sc = _Scorer(pts)
    floor = sc.noise_floor()
    if tol_mm is None:
        tol = 0.01 * diag + floor
    else:
        tol = float(tol_mm)
        if not (np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol_mm: expected a positive number, got {tol_mm!r}")
    sc.tol = tol
    logger.debug("suggest_symmetries: %d points, diagonal %.1f mm, floor %.3f mm, tol %.3f mm",
                 pts.shape[0], diag, floor, tol)

    X = pts - pivot
    _, V = np.linalg.eigh(X.T @ X / X.shape[0])
    axes = [_canon_axis(V[:, i]) for i in (2, 1, 0)]
    for e in np.eye(3):
        if all(abs(float(e @ a)) < math.cos(math.radians(5.0)) for a in axes[:3]):
            axes.append(e.copy())

    found: list[_Cand] = []
    for a0 in axes:
        if any(_same_line(f.axis, a0) for f in found):
            continue
        cand = _classify(sc, a0, pivot, int(max_n), floor)
        if cand is not None:
            found.append(cand)
    found = _tidy(found)

    # One flip perpendicular to a continuous axis, if the principal axes did not give it already.
    conts = [f for f in found if f.kind == "continuous"]
    if len(conts) == 1:
        ca = conts[0]
        if not any(f.n == 2 and _perpendicular(f.axis, ca.axis) for f in found):
            u = _canon_axis(np.cross(ca.axis, np.eye(3)[int(np.argmin(np.abs(ca.axis)))]))
            ok, m, a, c = _evaluate(sc, u, ca.point, (math.pi,))
            if ok and _perpendicular(a, ca.axis):
                found.append(_Cand("discrete", a, c, 2, m))

    # Dihedral flips perpendicular to an n-fold axis (n >= 3) lie at phi0 + k pi / n: scan [0, pi / n) for
    # phi0. Two flips at phi and phi' compose to a rotation by 2 (phi' - phi) about the axis, so a
    # perpendicular flip outside that family would contradict the n-fold: drop it (it passed by luck).
    for f in [f for f in found if f.kind == "discrete" and f.n >= 3]:
        u = np.cross(f.axis, np.eye(3)[int(np.argmin(np.abs(f.axis)))])
        u /= np.linalg.norm(u)
        v = np.cross(f.axis, u)
        perp = [g for g in found if g.kind == "discrete" and g.n == 2 and _perpendicular(g.axis, f.axis)]
        phis = np.radians(np.arange(0.0, 180.0 / f.n, 1.0))
        scan = [sc.measure(_about(math.cos(p) * u + math.sin(p) * v, np.array([math.pi]), f.point)[0], _N_QUICK)[1]
                for p in phis]
        family: list[_Cand] = []
        if min(scan) <= _REFINE_FACTOR:
            p0 = float(phis[int(np.argmin(scan))])
            for k in range(f.n):
                p = p0 + k * math.pi / f.n
                d = math.cos(p) * u + math.sin(p) * v
                known = [g for g in perp if _same_line(g.axis, d)]
                if known:
                    family.extend(known)
                    continue
                if any(_same_line(g.axis, d) for g in found):
                    continue  # already an axis of higher order (a cube's other 4-fold axes)
                ok, m, a, c = _evaluate(sc, d, f.point, (math.pi,))
                if ok and _perpendicular(a, f.axis):
                    family.append(_Cand("discrete", a, c, 2, m))
        found = [g for g in found if not any(g is h for h in perp)] + family

    polished = []
    for f in found:
        g = _polish(sc, f, centre, diag)
        if g is None:
            logger.debug("suggest_symmetries: %s failed after polishing", f)
        else:
            polished.append(g)
    out: list[SymmetrySuggestion] = []
    for g in _regularise(sc, _tidy(polished), centre):
        T = n_fold(g.axis, g.n, g.point) if g.kind == "discrete" else np.zeros((0, 4, 4))
        out.append(SymmetrySuggestion(g.kind, _readonly(g.axis), _readonly(g.point), g.n, float(g.score),
                                      _readonly(T)))
    out.sort(key=lambda f: (f.kind != "continuous", -f.n, f.score_mm))
    logger.debug("suggest_symmetries: %s", out)
    return out


def suggestions_to_symmetries(
    suggestions: Sequence[SymmetrySuggestion],
) -> tuple[np.ndarray, list[ContinuousSymmetry]]:
    """Suggestions -> (discrete (N, 4, 4), continuous list), ready for :func:`to_bop`.

    The discrete part concatenates each suggestion's transforms (see :func:`suggest_symmetries` for when
    that is the full group).
    """
    disc = [s.transforms for s in suggestions if s.kind == "discrete"]
    D = np.concatenate(disc, axis=0) if disc else np.zeros((0, 4, 4))
    C = [ContinuousSymmetry(axis=s.axis, offset=s.offset) for s in suggestions if s.kind == "continuous"]
    return D, C
