"""Pose error metrics (ADD, ADD-S, 2D projection, MSSD, MSPD, RE, TE), AuC and BOP recalls, YCB-V lists.

Units: millimetres and pixels. A pose is ``(R, t)`` with ``R: (3, 3)`` and ``t: (3,)`` (or bop_toolkit's
``(3, 1)``) in mm, model-to-camera: ``p_cam = R @ p_obj + t``. ``pts: (N, 3)`` are model points in the
model frame, mm. Names and argument order follow bop_toolkit's ``pose_error.py`` (estimate, then ground
truth): ``add(R_est, t_est, R_gt, t_gt, pts)``, ``adi`` = ``adds``, ``proj`` = ``proj2d``.

A non-finite pose (e.g. a failed PnP written as NaN) gives a NaN error; the AuC and recall functions count
NaN and inf as failures. Model points, intrinsics and symmetries must be finite.

ADD-S speed: the nearest-neighbour distance is rigid-invariant, so instead of building a KD-tree on the
estimated-posed points per call (as bop_toolkit does), the tree is built once on the model points in the
model frame and the ground-truth-posed points are moved into the estimate's model frame,
``q = R_est^T (R_gt p + t_gt - t_est)``. Build it once per object with :class:`ModelPoints` (or
:func:`make_tree`) and score many poses with :func:`adds_many`; the result is the exact nearest neighbour.

AuC follows the YCB-Video toolbox / CosyPose's ``compute_auc_posecnn`` (VOC-style), see
:func:`auc_posecnn`; :func:`auc_exact` is the exact area under the same step curve, for comparison.

Pure numpy/scipy; no I/O, no printing, no import of other kppaf modules.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from kppaf_core.geometry import project_cam

# (M, 4, 4) transforms, or bop_toolkit's list of {"R": (3, 3), "t": (3, 1)}.
SymmetriesLike = ArrayLike | Sequence[Mapping[str, ArrayLike]]

__all__ = [
    "ADD_AUC_MAX_MM",
    "PROJ_AUC_MAX_PX",
    "BOP_MSSD_FRACTIONS",
    "BOP_MSPD_THRESHOLDS_PX",
    "BOP_REFERENCE_WIDTH_PX",
    "YCBV_OBJECT_NAMES",
    "YCBV_SYMMETRIC_BOP",
    "YCBV_SYMMETRIC_POSECNN",
    "symmetric_ids",
    "SymmetriesLike",
    "ModelPoints",
    "make_tree",
    "add",
    "add_many",
    "adds",
    "adi",
    "adds_many",
    "proj2d",
    "proj",
    "mssd",
    "mspd",
    "re_sym",
    "depth_lateral",
    "re",
    "te",
    "auc_posecnn",
    "auc_exact",
    "accuracy_curve",
    "recall",
    "mssd_thresholds",
    "mspd_scale",
    "mspd_thresholds",
    "bop_recall_mssd",
    "bop_recall_mspd",
]

# --------------------------------------------------------------------------------------------------------
# Constants
# --------------------------------------------------------------------------------------------------------

ADD_AUC_MAX_MM: float = 100.0  # 10 cm, PoseCNN's AuC range for ADD and ADD-S
PROJ_AUC_MAX_PX: float = 40.0  # PoseCNN-style AuC range for the 2D projection error

BOP_MSSD_FRACTIONS: tuple[float, ...] = tuple(0.05 * i for i in range(1, 11))  # of the object diameter
BOP_MSPD_THRESHOLDS_PX: tuple[float, ...] = tuple(5.0 * i for i in range(1, 11))  # at 640 px width
BOP_REFERENCE_WIDTH_PX: float = 640.0

YCBV_OBJECT_NAMES: Mapping[int, str] = MappingProxyType(
    {
        1: "002_master_chef_can",
        2: "003_cracker_box",
        3: "004_sugar_box",
        4: "005_tomato_soup_can",
        5: "006_mustard_bottle",
        6: "007_tuna_fish_can",
        7: "008_pudding_box",
        8: "009_gelatin_box",
        9: "010_potted_meat_can",
        10: "011_banana",
        11: "019_pitcher_base",
        12: "021_bleach_cleanser",
        13: "024_bowl",
        14: "025_mug",
        15: "035_power_drill",
        16: "036_wood_block",
        17: "037_scissors",
        18: "040_large_marker",
        19: "051_large_clamp",
        20: "052_extra_large_clamp",
        21: "061_foam_brick",
    }
)

# PoseCNN / PVNet-style evaluations: bowl (13, rotational), wood block, the two clamps, foam brick.
YCBV_SYMMETRIC_POSECNN: frozenset[int] = frozenset({13, 16, 19, 20, 21})
# BOP's models_info.json also lists 002_master_chef_can (1) and 040_large_marker (18).
YCBV_SYMMETRIC_BOP: frozenset[int] = YCBV_SYMMETRIC_POSECNN | {1, 18}

# Largest accepted max-abs deviation of R^T R from I for an estimated rotation in ADD-S. The model-frame
# trick uses R_est^T as the inverse, so its relative distance error is about this deviation; BOP files
# store ~6 decimals (deviation ~1e-6), PoseCNN's float32 poses ~1e-7.
_ORTHO_TOL = 1e-4
# Query points per KD-tree call (B * N rows): bounds the temporary to ~6 MB however many poses are scored.
_CHUNK_ROWS = 1 << 18
# cKDTree's default is 16; 32 queried ~20 % faster on 2,600-point models (fewer nodes, same exact result).
_DEFAULT_LEAFSIZE = 32


def symmetric_ids(convention: Literal["bop", "posecnn"] = "bop") -> frozenset[int]:
    """YCB-V object ids treated as symmetric (scored with ADD-S) under ``convention``.

    ``"bop"``: {1, 13, 16, 18, 19, 20, 21} (BOP's models_info lists the master chef can and the large
    marker too); ``"posecnn"``: {13, 16, 19, 20, 21} (PoseCNN, PVNet and the paper's tables).

    >>> sorted(symmetric_ids("posecnn"))
    [13, 16, 19, 20, 21]
    """
    if convention == "bop":
        return YCBV_SYMMETRIC_BOP
    if convention == "posecnn":
        return YCBV_SYMMETRIC_POSECNN
    raise ValueError(f"convention: expected 'bop' or 'posecnn', got {convention!r}")


# --------------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------------


def _float_array(x: Any, name: str) -> np.ndarray:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected a numeric array, got {type(x).__name__}") from e


def _rot(R: Any, name: str) -> np.ndarray:
    R = _float_array(R, name)
    if R.shape != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3), got {R.shape}")
    return R


def _vec(t: Any, name: str) -> np.ndarray:
    t = _float_array(t, name)
    if t.shape not in ((3,), (3, 1)):
        raise ValueError(f"{name}: expected shape (3,) or (3, 1), got {t.shape}")
    return t.reshape(3)


def _rots(R: Any, name: str) -> np.ndarray:
    R = _float_array(R, name)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"{name}: expected shape (B, 3, 3), got {R.shape}")
    return R


def _vecs(t: Any, name: str, B: int) -> np.ndarray:
    t = _float_array(t, name)
    if t.shape not in ((B, 3), (B, 3, 1)):
        raise ValueError(f"{name}: expected shape ({B}, 3) or ({B}, 3, 1), got {t.shape}")
    return t.reshape(B, 3)


def _points(pts: Any, name: str = "pts") -> np.ndarray:
    if isinstance(pts, ModelPoints):
        return pts.pts
    pts = _float_array(pts, name)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] == 0:
        raise ValueError(f"{name}: expected shape (N, 3) with N >= 1, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return pts


def _intrinsics(K: Any) -> np.ndarray:
    K = _float_array(K, "K")
    if K.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
    if not np.isfinite(K).all():
        raise ValueError("K: expected finite values, got NaN or inf")
    return K


def _symmetries(syms: SymmetriesLike) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3, 3), (M, 3) from (M, 4, 4) matrices or bop_toolkit's list of {'R': (3, 3), 't': (3, 1)}."""
    if isinstance(syms, Sequence) and len(syms) > 0 and all(isinstance(s, Mapping) for s in syms):
        S_R = np.stack([_rot(s["R"], f"syms[{i}]['R']") for i, s in enumerate(syms)])
        S_t = np.stack([_vec(s["t"], f"syms[{i}]['t']") for i, s in enumerate(syms)])
    else:
        S = _float_array(syms, "syms")
        if S.ndim != 3 or S.shape[1:] != (4, 4) or S.shape[0] == 0:
            raise ValueError(f"syms: expected shape (M, 4, 4) with M >= 1 (identity included), got {S.shape}")
        S_R, S_t = S[:, :3, :3], S[:, :3, 3]
    if not (np.isfinite(S_R).all() and np.isfinite(S_t).all()):
        raise ValueError("syms: expected finite values, got NaN or inf")
    return S_R, S_t


def _errors(errors: Any) -> np.ndarray:
    """(n,) float64 with every non-finite value replaced by +inf (a failure)."""
    e = _float_array(errors, "errors")
    if e.ndim != 1:
        raise ValueError(f"errors: expected shape (n,), got {e.shape}")
    if e.size == 0:
        raise ValueError("errors: expected at least one error, got an empty array")
    if (e < 0).any():
        raise ValueError(f"errors: expected non-negative distances, got a minimum of {np.nanmin(e)}")
    return np.where(np.isfinite(e), e, np.inf)


def _positive(x: Any, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected a positive number, got {x!r}") from e
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {x!r}")
    return v


# --------------------------------------------------------------------------------------------------------
# Model points with a KD-tree built once
# --------------------------------------------------------------------------------------------------------


def make_tree(pts: ArrayLike, *, leafsize: int = _DEFAULT_LEAFSIZE) -> cKDTree:
    """A KD-tree on ``pts: (N, 3)`` in the model frame, to pass as ``adds(..., tree=...)``."""
    return cKDTree(_points(pts), leafsize=leafsize)


class ModelPoints:
    """``pts: (N, 3)`` model points (mm, model frame) and their KD-tree, built once per object.

    Pass it wherever ``pts`` is expected (``add``, ``adds``, ``adds_many``, ``mssd``, ...). The ADD-S
    queries are generated in the tree's leaf order, which keeps consecutive queries close in space and
    the search cache-friendly; every metric here is a mean or max over points, so the order is free.
    """

    __slots__ = ("pts", "tree", "_query_pts")

    def __init__(self, pts: ArrayLike, *, leafsize: int = _DEFAULT_LEAFSIZE) -> None:
        p = np.array(_points(pts), dtype=np.float64, copy=True)
        p.setflags(write=False)
        self.pts: np.ndarray = p  # (N, 3), the caller's order
        self.tree: cKDTree = cKDTree(p, leafsize=leafsize)
        q = np.ascontiguousarray(p[self.tree.indices])  # (N, 3), leaf order
        q.setflags(write=False)
        self._query_pts = q

    def __len__(self) -> int:
        return int(self.pts.shape[0])

    def __repr__(self) -> str:
        return f"ModelPoints(N={len(self)}, leafsize={self.tree.leafsize})"


def _tree_for(pts: Any, tree: Any) -> tuple[cKDTree, np.ndarray]:
    """The KD-tree and the (N, 3) query-order model points for ``pts`` (built here when not given)."""
    if isinstance(tree, ModelPoints):
        model = tree
        if isinstance(pts, ModelPoints):
            if pts is not tree:
                raise ValueError("tree: a ModelPoints other than pts; pass one of them")
        elif not np.array_equal(_points(pts), model.pts):
            raise ValueError("tree: built on other points than pts")
        return model.tree, model._query_pts
    if isinstance(pts, ModelPoints):
        if tree is not None and tree is not pts.tree:
            raise ValueError("tree: pts is a ModelPoints with its own tree; leave tree out")
        return pts.tree, pts._query_pts
    p = _points(pts)
    if tree is None:
        t = cKDTree(p, leafsize=_DEFAULT_LEAFSIZE)
        return t, p
    if not isinstance(tree, cKDTree):
        raise ValueError(f"tree: expected a scipy.spatial.cKDTree or ModelPoints, got {type(tree).__name__}")
    if tree.data.shape != p.shape:
        raise ValueError(f"tree: expected a tree on pts of shape {p.shape}, got one on {tree.data.shape}")
    if not np.array_equal(tree.data, p):
        raise ValueError("tree: built on other points than pts (the tree must hold pts in the model frame)")
    return tree, p[tree.indices]


def _check_rotations(R: np.ndarray, name: str) -> None:
    """R: (B, 3, 3). ADD-S inverts R_est by transposing, which needs a rotation."""
    finite = np.isfinite(R).all(axis=(1, 2))
    Rf = R[finite]
    dev = np.abs(np.einsum("bji,bjk->bik", Rf, Rf) - np.eye(3)).max(axis=(1, 2), initial=0.0)
    if (dev > _ORTHO_TOL).any():
        i = int(np.flatnonzero(finite)[int(np.argmax(dev))])
        raise ValueError(
            f"{name}: expected rotation matrices (|R^T R - I| <= {_ORTHO_TOL}), got a deviation of "
            f"{dev.max():.3g} at index {i}"
        )


def _adds_core(
    R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray,
    tree: cKDTree, q_pts: np.ndarray, workers: int,
) -> np.ndarray:
    """(B,) ADD-S from (B, 3, 3) / (B, 3) poses; NaN where a pose is not finite."""
    B, N = R_est.shape[0], q_pts.shape[0]
    out = np.full(B, np.nan)
    ok = (
        np.isfinite(R_est).all(axis=(1, 2)) & np.isfinite(t_est).all(axis=1)
        & np.isfinite(R_gt).all(axis=(1, 2)) & np.isfinite(t_gt).all(axis=1)
    )
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    # Ground-truth-posed points in the estimate's model frame: q = A p + b.
    A = np.einsum("bji,bjk->bik", R_est[idx], R_gt[idx])  # (B', 3, 3) = R_est^T R_gt
    b = np.einsum("bji,bj->bi", R_est[idx], t_gt[idx] - t_est[idx])  # (B', 3)
    step = max(1, _CHUNK_ROWS // N)
    for s in range(0, idx.size, step):
        e = min(s + step, idx.size)
        q = q_pts[None] @ A[s:e].transpose(0, 2, 1) + b[s:e, None, :]  # (b, N, 3)
        d, _ = tree.query(q.reshape(-1, 3), k=1, workers=workers)  # (b * N,)
        out[idx[s:e]] = d.reshape(e - s, N).mean(axis=1)
    return out


# --------------------------------------------------------------------------------------------------------
# Pose errors
# --------------------------------------------------------------------------------------------------------


def add(R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike | ModelPoints) -> float:
    """ADD (mm): mean distance between corresponding model points under the estimate and the truth.

    R_est, R_gt: (3, 3); t_est, t_gt: (3,) or (3, 1) mm; pts: (N, 3) mm or :class:`ModelPoints`.

    >>> pts = np.array([[10.0, 0, 0], [-10.0, 0, 0]])
    >>> add(np.eye(3), np.array([3.0, 4.0, 0]), np.eye(3), np.zeros(3), pts)
    5.0
    """
    R_e, t_e = _rot(R_est, "R_est"), _vec(t_est, "t_est")
    R_g, t_g = _rot(R_gt, "R_gt"), _vec(t_gt, "t_gt")
    p = _points(pts)
    diff = p @ (R_e - R_g).T + (t_e - t_g)  # (N, 3)
    return float(np.sqrt((diff * diff).sum(axis=1)).mean())


def _pose_batch(R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike):
    """Checked batches: R_est, R_gt (B, 3, 3); t_est, t_gt (B, 3); and B."""
    R_e = _rots(R_est, "R_est")
    B = R_e.shape[0]
    R_g = _rots(R_gt, "R_gt")
    if R_g.shape[0] != B:
        raise ValueError(f"R_gt: expected shape ({B}, 3, 3), got {R_g.shape}")
    return R_e, _vecs(t_est, "t_est", B), R_g, _vecs(t_gt, "t_gt", B), B


def add_many(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike | ModelPoints
) -> np.ndarray:
    """(B,) ADD (mm) of B poses: R_est, R_gt (B, 3, 3); t_est, t_gt (B, 3) or (B, 3, 1); pts (N, 3)."""
    R_e, t_e, R_g, t_g, B = _pose_batch(R_est, t_est, R_gt, t_gt)
    p = _points(pts)
    N = p.shape[0]
    out = np.empty(B)
    step = max(1, _CHUNK_ROWS // N)
    for s in range(0, B, step):
        e = min(s + step, B)
        diff = p[None] @ (R_e[s:e] - R_g[s:e]).transpose(0, 2, 1) + (t_e[s:e] - t_g[s:e])[:, None, :]  # (b, N, 3)
        out[s:e] = np.sqrt((diff * diff).sum(axis=2)).mean(axis=1)
    return out


def adds(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike | ModelPoints,
    *, tree: cKDTree | ModelPoints | None = None,
) -> float:
    """ADD-S (mm): mean over ground-truth-posed points of the distance to the closest estimated-posed point.

    R_est, R_gt: (3, 3) rotations; t_est, t_gt: (3,) or (3, 1) mm; pts: (N, 3) mm or :class:`ModelPoints`.
    tree: a KD-tree on ``pts`` from :func:`make_tree` (or a ``ModelPoints``) so that it is built once per
    object; without it a tree is built per call. Exact nearest neighbours (bop_toolkit calls it ``adi``).

    >>> pts = np.array([[10.0, 0, 0], [-10.0, 0, 0]])
    >>> flip = np.diag([-1.0, 1.0, -1.0])  # 180 degrees about y maps the pair onto itself
    >>> adds(flip, np.zeros(3), np.eye(3), np.zeros(3), pts)
    0.0
    """
    R_e, t_e = _rot(R_est, "R_est"), _vec(t_est, "t_est")
    R_g, t_g = _rot(R_gt, "R_gt"), _vec(t_gt, "t_gt")
    _check_rotations(R_e[None], "R_est")
    kd, q_pts = _tree_for(pts, tree)
    return float(_adds_core(R_e[None], t_e[None], R_g[None], t_g[None], kd, q_pts, 1)[0])


adi = adds  # bop_toolkit's name


def adds_many(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts: ArrayLike | ModelPoints,
    *, tree: cKDTree | ModelPoints | None = None, workers: int = 1,
) -> np.ndarray:
    """(B,) ADD-S (mm) of B poses of one object, with one KD-tree for all of them.

    R_est, R_gt: (B, 3, 3) rotations; t_est, t_gt: (B, 3) or (B, 3, 1) mm; pts: (N, 3) mm or
    :class:`ModelPoints`; tree: as in :func:`adds`. All B * N queries go to the tree in a few large calls
    (chunks of about 262k points); ``workers`` is passed to ``cKDTree.query`` (1: single-threaded).
    A non-finite pose gives NaN.
    """
    R_e, t_e, R_g, t_g, B = _pose_batch(R_est, t_est, R_gt, t_gt)
    if not (isinstance(workers, int) and (workers >= 1 or workers == -1)):
        raise ValueError(f"workers: expected a positive int or -1, got {workers!r}")
    _check_rotations(R_e, "R_est")
    kd, q_pts = _tree_for(pts, tree)
    return _adds_core(R_e, t_e, R_g, t_g, kd, q_pts, workers)


def proj2d(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, K: ArrayLike, pts: ArrayLike | ModelPoints
) -> float:
    """2D projection error (px): mean pixel distance between the projections under estimate and truth.

    R_est, R_gt: (3, 3); t_est, t_gt: (3,) or (3, 1) mm; K: (3, 3) intrinsics; pts: (N, 3) mm.
    Points at or behind the camera (z <= 0) give meaningless or infinite distances, as in bop_toolkit.

    >>> K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    >>> pts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    >>> proj2d(np.eye(3), np.array([2.0, 0, 1000]), np.eye(3), np.array([0, 0, 1000.0]), K, pts)
    1.0
    """
    R_e, t_e = _rot(R_est, "R_est"), _vec(t_est, "t_est")
    R_g, t_g = _rot(R_gt, "R_gt"), _vec(t_gt, "t_gt")
    K = _intrinsics(K)
    p = _points(pts)
    duv = project_cam(p @ R_e.T + t_e, K) - project_cam(p @ R_g.T + t_g, K)  # (N, 2)
    return float(np.sqrt((duv * duv).sum(axis=1)).mean())


proj = proj2d  # bop_toolkit's name


def _finite_pose(*arrays: np.ndarray) -> bool:
    return all(bool(np.isfinite(a).all()) for a in arrays)


def _sym_poses(R_gt: np.ndarray, t_gt: np.ndarray, syms: SymmetriesLike) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth under every symmetry: (M, 3, 3) R_gt @ S_R and (M, 3) R_gt @ S_t + t_gt."""
    S_R, S_t = _symmetries(syms)
    return R_gt @ S_R, S_t @ R_gt.T + t_gt


def mssd(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike,
    pts: ArrayLike | ModelPoints, syms: SymmetriesLike,
) -> float:
    """MSSD (mm), BOP: min over symmetries of the max distance between corresponding model points.

    R_est, R_gt: (3, 3); t_est, t_gt: (3,) or (3, 1) mm; pts: (N, 3) mm; syms: (M, 4, 4) symmetry
    transforms of the model frame, the identity included (e.g. ``symmetry.symmetry_transforms``), or
    bop_toolkit's list of ``{"R": (3, 3), "t": (3, 1)}``. Each applies to the truth as
    ``(R_gt @ S_R, R_gt @ S_t + t_gt)``.
    """
    R_e, t_e = _rot(R_est, "R_est"), _vec(t_est, "t_est")
    R_g, t_g = _rot(R_gt, "R_gt"), _vec(t_gt, "t_gt")
    p = _points(pts)
    R_s, t_s = _sym_poses(R_g, t_g, syms)
    if not _finite_pose(R_e, t_e, R_g, t_g):
        return math.nan
    est = p @ R_e.T + t_e  # (N, 3)
    best = math.inf
    step = max(1, _CHUNK_ROWS // p.shape[0])
    for s in range(0, R_s.shape[0], step):
        gt = p[None] @ R_s[s:s + step].transpose(0, 2, 1) + t_s[s:s + step, None, :]  # (m, N, 3)
        diff = gt - est[None]
        worst = (diff * diff).sum(axis=2).max(axis=1)  # (m,) squared
        best = min(best, float(worst.min()))
    return math.sqrt(best)


def mspd(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, K: ArrayLike,
    pts: ArrayLike | ModelPoints, syms: SymmetriesLike,
) -> float:
    """MSPD (px), BOP: min over symmetries of the max pixel distance between corresponding projections.

    R_est, R_gt: (3, 3); t_est, t_gt: (3,) or (3, 1) mm; K: (3, 3); pts: (N, 3) mm; syms: as in :func:`mssd`.
    """
    R_e, t_e = _rot(R_est, "R_est"), _vec(t_est, "t_est")
    R_g, t_g = _rot(R_gt, "R_gt"), _vec(t_gt, "t_gt")
    K = _intrinsics(K)
    p = _points(pts)
    R_s, t_s = _sym_poses(R_g, t_g, syms)
    if not _finite_pose(R_e, t_e, R_g, t_g):
        return math.nan
    uv_est = project_cam(p @ R_e.T + t_e, K)  # (N, 2)
    best = math.inf
    step = max(1, _CHUNK_ROWS // p.shape[0])
    for s in range(0, R_s.shape[0], step):
        gt = p[None] @ R_s[s:s + step].transpose(0, 2, 1) + t_s[s:s + step, None, :]  # (m, N, 3)
        duv = project_cam(gt, K) - uv_est[None]  # (m, N, 2)
        sq = (duv * duv).sum(axis=2)  # (m, N)
        # A point on the camera plane (z = 0) projects to inf or NaN: that symmetry scores inf, not NaN.
        worst = np.where(np.isnan(sq), np.inf, sq).max(axis=1)  # (m,) squared
        best = min(best, float(worst.min()))
    return math.sqrt(best)


def re(R_est: ArrayLike, R_gt: ArrayLike) -> float:
    """Rotation error (degrees) in [0, 180]: the angle of ``R_est @ R_gt^T``. R_est, R_gt: (3, 3).

    Computed as ``atan2(|sin|, cos)`` from the skew and trace parts, which stays accurate near 0 and 180
    degrees where bop_toolkit's ``arccos((trace - 1) / 2)`` loses digits; the values agree otherwise.
    """
    D = _rot(R_est, "R_est") @ _rot(R_gt, "R_gt").T
    cos2 = np.trace(D) - 1.0  # 2 cos(theta)
    sin2 = math.sqrt((D[2, 1] - D[1, 2]) ** 2 + (D[0, 2] - D[2, 0]) ** 2 + (D[1, 0] - D[0, 1]) ** 2)  # 2 |sin|
    return math.degrees(math.atan2(sin2, cos2))


def re_sym(R_est: ArrayLike, R_gt: ArrayLike, syms: SymmetriesLike) -> tuple[float, int]:
    """Rotation error (degrees) up to symmetry: the smallest angle of ``R_est @ (R_gt @ S_R)^T`` over the
    symmetries S (``(M, 4, 4)``, the identity included, as ``mssd`` takes them), and the index of that S.

    >>> re_sym(np.eye(3), np.diag([-1.0, -1.0, 1.0]), np.stack([np.eye(4), np.diag([-1.0, -1.0, 1.0, 1.0])]))
    (0.0, 1)
    """
    R_e, R_g = _rot(R_est, "R_est"), _rot(R_gt, "R_gt")
    R_s, _ = _sym_poses(R_g, np.zeros(3), syms)  # (M, 3, 3)
    D = R_e[None] @ R_s.transpose(0, 2, 1)  # (M, 3, 3)
    cos2 = np.trace(D, axis1=1, axis2=2) - 1.0  # (M,) 2 cos(theta)
    sin2 = np.sqrt((D[:, 2, 1] - D[:, 1, 2]) ** 2 + (D[:, 0, 2] - D[:, 2, 0]) ** 2
                   + (D[:, 1, 0] - D[:, 0, 1]) ** 2)  # (M,) 2 |sin(theta)|
    angles = np.degrees(np.arctan2(sin2, cos2))  # (M,)
    best = int(np.argmin(angles))
    return float(angles[best]), best


def depth_lateral(t_est: ArrayLike, t_gt: ArrayLike) -> tuple[float, float]:
    """A translation error split along the true viewing ray: ``(depth ratio, lateral mm)``.

    The depth ratio is ``|t_est| / |t_gt|``, the estimated over the true distance of the object origin from
    the camera centre (1 is right, 1.3 is 30 % too far); the lateral error is the length of the component of
    ``t_est - t_gt`` perpendicular to the true viewing ray ``t_gt / |t_gt|``. t_est, t_gt: (3,) mm.

    >>> [round(v, 4) for v in depth_lateral([0.0, 30.0, 1500.0], [0.0, 0.0, 1000.0])]
    [1.5003, 30.0]
    """
    t_e, t_g = _vec(t_est, "t_est"), _vec(t_gt, "t_gt")
    dist_gt = float(np.linalg.norm(t_g))
    if not dist_gt > 0:
        raise ValueError(f"t_gt: the true object origin is at the camera centre ({t_g.tolist()}): no viewing ray")
    ray = t_g / dist_gt
    d = t_e - t_g
    lateral = d - float(d @ ray) * ray
    return float(np.linalg.norm(t_e)) / dist_gt, float(np.linalg.norm(lateral))


def te(t_est: ArrayLike, t_gt: ArrayLike) -> float:
    """Translation error (mm): ``|t_est - t_gt|``. t_est, t_gt: (3,) or (3, 1)."""
    return float(np.linalg.norm(_vec(t_est, "t_est") - _vec(t_gt, "t_gt")))


# --------------------------------------------------------------------------------------------------------
# AuC (PoseCNN / YCB-Video toolbox)
# --------------------------------------------------------------------------------------------------------


def auc_posecnn(errors: ArrayLike, max_threshold: float) -> float:
    """Area (%) under the accuracy-threshold curve on [0, max_threshold], VOC-style as the YCB-Video toolbox.

    errors: (n,) non-negative; errors above ``max_threshold``, NaN and inf are failures. Sorted, the m
    errors d_1 <= ... <= d_m not above the maximum have accuracy a_i = i / n; recall points
    [0, d_1..d_m, max] with precision [0, a_1..a_m, a_m] (running maximum); the area sums
    (r_{i+1} - r_i) * p_{i+1} where r changes, divided by the maximum. Each step takes its value at its upper
    end, so this is slightly above :func:`auc_exact` (by 100 * d_m / (n * max), at most 100 / n points).
    Returns 0.0 when nothing is under the maximum; an empty ``errors`` is a ValueError.

    >>> auc_posecnn(np.array([0.0, 0.0]), 100.0)
    100.0
    >>> auc_posecnn(np.array([20.0, 60.0, np.nan, 150.0]), 100.0)  # (20*.25 + 40*.5 + 40*.5) / 100
    45.0
    """
    e = _errors(errors)
    mx = _positive(max_threshold, "max_threshold")
    n = e.size
    d = np.sort(e)
    m = int(np.searchsorted(d, mx, side="right"))  # errors <= max, the smallest m after sorting
    if m == 0:
        return 0.0
    acc = np.arange(1, m + 1, dtype=np.float64) / n  # a_i = i / n
    r = np.concatenate(([0.0], d[:m], [mx]))  # (m + 2,)
    p = np.maximum.accumulate(np.concatenate(([0.0], acc, [acc[-1]])))  # (m + 2,)
    i = np.flatnonzero(r[1:] != r[:-1]) + 1
    return float(np.sum((r[i] - r[i - 1]) * p[i]) / mx * 100.0)


def auc_exact(errors: ArrayLike, max_threshold: float) -> float:
    """Exact area (%) under the accuracy curve ``acc(t) = #{e <= t} / n`` on [0, max_threshold].

    errors: (n,), failures as in :func:`auc_posecnn`. Equals ``100 * mean(max(0, max - e)) / max``.
    """
    e = _errors(errors)
    mx = _positive(max_threshold, "max_threshold")
    return float(np.mean(np.clip(mx - e, 0.0, None)) / mx * 100.0)  # inf errors give 0


def accuracy_curve(errors: ArrayLike, max_threshold: float, *, num: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """(num,) thresholds evenly on [0, max_threshold] and (num,) accuracy: fraction (0..1) of errors <= each.

    errors: (n,); NaN and inf are failures. For plotting; the AuC is :func:`auc_posecnn`.
    """
    e = _errors(errors)
    mx = _positive(max_threshold, "max_threshold")
    if not (isinstance(num, int) and num >= 2):
        raise ValueError(f"num: expected an int >= 2, got {num!r}")
    thr = np.linspace(0.0, mx, num)
    acc = np.searchsorted(np.sort(e), thr, side="right") / e.size
    return thr, acc


# --------------------------------------------------------------------------------------------------------
# BOP recalls
# --------------------------------------------------------------------------------------------------------


def recall(errors: ArrayLike, thresholds: ArrayLike) -> np.ndarray:
    """(T,) fraction of errors strictly below each threshold, as BOP scores (``e < threshold``).

    errors: (n,), one per target; give a target without an estimate an error of inf (NaN also fails).
    thresholds: (T,), or (T, n) for a threshold per target (e.g. per-object diameters).
    """
    e = _errors(errors)
    th = _float_array(thresholds, "thresholds")
    if th.ndim == 1:
        return np.searchsorted(np.sort(e), th, side="left") / e.size
    if th.ndim == 2 and th.shape[1] == e.size:
        return (e[None, :] < th).mean(axis=1)
    raise ValueError(f"thresholds: expected shape (T,) or (T, {e.size}), got {th.shape}")


def mssd_thresholds(diameter: float) -> np.ndarray:
    """(10,) BOP's MSSD thresholds (mm): diameter * [0.05, 0.10, ..., 0.50]."""
    return _positive(diameter, "diameter") * np.asarray(BOP_MSSD_FRACTIONS)


def mspd_scale(image_width: float) -> float:
    """``image_width / 640``: BOP's MSPD thresholds are set for 640 px wide images and grow with the width.

    bop_toolkit (``scripts/eval_calc_scores.py``) multiplies the MSPD errors by ``640 / width`` before
    comparing them with [5, ..., 50] px; multiplying the thresholds by ``width / 640`` instead is the same
    test (``e * 640 / w < thr`` iff ``e < thr * w / 640``). A wider image means larger pixel errors for the
    same pose error, so it is allowed larger thresholds.

    >>> mspd_scale(1280)
    2.0
    """
    return _positive(image_width, "image_width") / BOP_REFERENCE_WIDTH_PX


def mspd_thresholds(image_width: float) -> np.ndarray:
    """(10,) BOP's MSPD thresholds (px): [5, 10, ..., 50] * image_width / 640 (see :func:`mspd_scale`).

    >>> mspd_thresholds(1280)[:3].tolist()
    [10.0, 20.0, 30.0]
    """
    return np.asarray(BOP_MSPD_THRESHOLDS_PX) * mspd_scale(image_width)


def bop_recall_mssd(errors: ArrayLike, diameter: float | ArrayLike) -> float:
    """AR_MSSD: mean recall over BOP's 10 MSSD thresholds. errors: (n,) mm; diameter: scalar or (n,) mm."""
    e = _errors(errors)
    d = _float_array(diameter, "diameter")
    if d.ndim == 0:
        return float(recall(e, mssd_thresholds(float(d))).mean())
    if d.shape != e.shape:
        raise ValueError(f"diameter: expected a number or shape {e.shape}, got {d.shape}")
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise ValueError("diameter: expected positive finite values")
    th = np.asarray(BOP_MSSD_FRACTIONS)[:, None] * d[None, :]  # (10, n)
    return float(recall(e, th).mean())


def bop_recall_mspd(errors: ArrayLike, image_width: float) -> float:
    """AR_MSPD: mean recall over BOP's 10 MSPD thresholds. errors: (n,) px; image_width: px."""
    return float(recall(errors, mspd_thresholds(image_width)).mean())
