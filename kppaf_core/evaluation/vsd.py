"""Visible Surface Discrepancy (VSD) and BOP's average recall (AR = mean of AR_VSD, AR_MSSD, AR_MSPD).

Written from the definitions in Hodan et al., "On Evaluation of 6D Object Pose Estimation" (ECCVW 2016)
and "BOP: Benchmark for 6D Object Pose Estimation" (ECCV 2018) with the BOP 2019/2020 challenge settings.
Not a port of bop_toolkit; names and argument order follow it where it has them.

Inputs are depth maps (H, W) in mm, 0 = no value: ``depth_est`` / ``depth_gt`` are the object rendered
alone at the estimated / ground-truth pose, ``depth_test`` is the test image's depth. Rendering is not done
here (the core stays free of a renderer); pass the renderer's output.

Definition implemented (per pixel p; X = rendered silhouette, ``depth > 0``):

- visible in a rendering D: ``p in X`` and (``D(p) - D_test(p) <= delta`` or ``D_test(p) == 0``)
  (``visib_mode="bop19"``, BOP 2019/2020: missing test depth counts as visible). ``"bop18"`` instead needs
  a test depth: ``D_test(p) > 0`` and ``D(p) - D_test(p) <= delta``.
- ``V_gt`` = visible pixels of the ground-truth rendering. ``V_est`` = visible pixels of the estimate's
  rendering, plus its silhouette pixels that lie in ``V_gt`` (``V_est = V_est' | (V_gt & X_est)``,
  Hodan et al. 2016, eq. 14): an estimate lying behind the true surface is hidden in the test depth by the
  object itself, and must not be penalised for that.
- cost ``c(p)`` on ``U = V_est | V_gt``: ``"step"``: 0 if ``p`` is in ``V_est & V_gt`` and
  ``|D_est(p) - D_gt(p)| < tau`` (strict), else 1; ``"tlinear"``: ``min(|D_est - D_gt| / tau, 1)`` on the
  intersection, 1 elsewhere. ``e_VSD = mean of c over U``.
- Empty union (neither rendering visible anywhere): the error is 1.0, a failure, never a hit.

Depth (z) versus distance: the maps are compared as given. With z-depth maps (what a renderer and a depth
camera give) the comparison is along z. bop_toolkit compares distances from the optical centre; to get
that variant convert all three maps with :func:`depth_to_dist` first, as ``evaluate`` (``kppaf eval``)
does. The two differ only off the image centre, by the factor ``sqrt(1 + x^2 + y^2)`` of the normalised
pixel coordinates, on both tau and delta.

Recall thresholds are the decimal values 0.05, 0.10, ..., 0.50 (``i / 20``, the nearest doubles), and BOP
counts ``error < threshold``: an error that equals a threshold fails. (``np.arange(0.05, 0.51, 0.05)``
gives 0.15000000000000002 and 0.35000000000000003, which lets an error of exactly 0.15 or 0.35 pass.)

Pure numpy; no I/O, no printing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from kppaf_core.evaluation.metrics import recall

__all__ = [
    "VSD_TAU_FRACTIONS",
    "VSD_ERROR_THRESHOLDS",
    "VSD_DELTA_MM",
    "vsd",
    "vsd_taus",
    "depth_to_dist",
    "bop_recall_vsd",
    "bop_ar",
    "BopScores",
]

VSD_TAU_FRACTIONS: tuple[float, ...] = tuple(i / 20 for i in range(1, 11))  # 0.05..0.50 of the diameter
VSD_ERROR_THRESHOLDS: tuple[float, ...] = tuple(i / 20 for i in range(1, 11))  # theta on e_VSD, 0.05..0.50
VSD_DELTA_MM: float = 15.0  # misalignment tolerance of the visibility test, BOP 2019/2020

_COSTS = ("step", "tlinear")
_VISIB_MODES = ("bop19", "bop18")


# --------------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------------


def _depth(x: Any, name: str) -> np.ndarray:
    """(H, W) numeric array, finite and >= 0; the dtype is kept (uint16 PNG depth stays cheap)."""
    try:
        a = np.asarray(x)
    except (TypeError, ValueError) as e:  # ragged nested lists
        raise ValueError(f"{name}: expected a numeric (H, W) array, got {type(x).__name__}") from e
    if a.dtype.kind not in "uif":
        raise ValueError(f"{name}: expected a numeric (H, W) array, got dtype {a.dtype}")
    if a.ndim != 2:
        raise ValueError(f"{name}: expected shape (H, W), got {a.shape}")
    if a.dtype.kind != "u" and not ((a >= 0) & (a < np.inf)).all():  # NaN fails both comparisons
        raise ValueError(f"{name}: expected finite depths >= 0 (0 = no value)")
    return a


def _number(x: Any, name: str, *, positive: bool) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected a number, got {x!r}") from e
    if not (math.isfinite(v) and (v > 0 if positive else v >= 0)):
        raise ValueError(f"{name}: expected a {'positive' if positive else 'non-negative'} finite number, got {x!r}")
    return v


def _taus(taus: Any) -> np.ndarray:
    try:
        t = np.asarray(taus, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"taus: expected a sequence of numbers, got {type(taus).__name__}") from e
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"taus: expected shape (T,) with T >= 1, got {t.shape}")
    if not (np.isfinite(t).all() and (t > 0).all()):
        raise ValueError(f"taus: expected positive finite values (mm), got {t.tolist()}")
    return t


def _fraction(x: Any, name: str) -> float:
    v = _number(x, name, positive=False)
    if v > 1:
        raise ValueError(f"{name}: expected a recall in [0, 1], got {x!r}")
    return v


# --------------------------------------------------------------------------------------------------------
# VSD
# --------------------------------------------------------------------------------------------------------


def vsd(
    depth_est: ArrayLike,
    depth_gt: ArrayLike,
    depth_test: ArrayLike,
    *,
    delta_mm: float = VSD_DELTA_MM,
    taus: Sequence[float] | ArrayLike,
    cost: Literal["step", "tlinear"] = "step",
    visib_mode: Literal["bop19", "bop18"] = "bop19",
) -> np.ndarray:
    """(T,) VSD error in [0, 1] for each tau (mm), from the object's renderings and the test depth.

    depth_est, depth_gt: (H, W) mm, the object rendered alone at the estimated / ground-truth pose,
    0 = no surface. depth_test: (H, W) mm, the test image's depth, 0 = missing. Any numeric dtype
    (uint16 PNGs too); values must be finite and >= 0. taus: (T,) positive, absolute in mm (see
    :func:`vsd_taus`). delta_mm: visibility tolerance. cost: ``"step"`` (BOP) or ``"tlinear"``.
    visib_mode: ``"bop19"`` (missing test depth counts as visible) or ``"bop18"`` (it does not).
    The visibility masks, the strict ``< tau`` and the empty case (1.0) are defined in the module docstring.
    All taus are scored in one pass: the depth differences of the intersection are sorted once.

    >>> gt = np.zeros((4, 4)); gt[1:3, 1:3] = 500.0   # a 2x2 patch at 500 mm
    >>> est = gt.copy(); est[1, 1] = 510.0           # one pixel 10 mm behind
    >>> vsd(est, gt, gt, taus=[5.0, 20.0]).tolist()  # 1 of 4 pixels fails at tau 5
    [0.25, 0.0]
    """
    d_est, d_gt = _depth(depth_est, "depth_est"), _depth(depth_gt, "depth_gt")
    d_test = _depth(depth_test, "depth_test")
    if not (d_est.shape == d_gt.shape == d_test.shape):
        raise ValueError(
            "depth_est, depth_gt, depth_test: expected one shape (H, W), "
            f"got {d_est.shape}, {d_gt.shape}, {d_test.shape}"
        )
    tau = _taus(taus)  # (T,)
    delta = _number(delta_mm, "delta_mm", positive=False)
    if cost not in _COSTS:
        raise ValueError(f"cost: expected one of {_COSTS}, got {cost!r}")
    if visib_mode not in _VISIB_MODES:
        raise ValueError(f"visib_mode: expected one of {_VISIB_MODES}, got {visib_mode!r}")

    # Only pixels on either silhouette can be in the union: gather them once, in float64 (no uint wrap).
    idx = np.flatnonzero((d_est > 0) | (d_gt > 0))  # (P,)
    e = d_est.ravel()[idx].astype(np.float64)  # (P,)
    g = d_gt.ravel()[idx].astype(np.float64)
    t = d_test.ravel()[idx].astype(np.float64)
    if visib_mode == "bop19":
        vis_est = (e > 0) & ((e - t <= delta) | (t == 0))
        v_gt = (g > 0) & ((g - t <= delta) | (t == 0))
    else:
        vis_est = (e > 0) & (t > 0) & (e - t <= delta)
        v_gt = (g > 0) & (t > 0) & (g - t <= delta)
    v_est = vis_est | (v_gt & (e > 0))  # Hodan 2016 eq. 14: hidden only by the true object = visible
    n_union = int(np.count_nonzero(v_est | v_gt))
    if n_union == 0:
        return np.ones(tau.size)
    inter = v_est & v_gt
    dist = np.sort(np.abs(e[inter] - g[inter]))  # (I,)
    k = np.searchsorted(dist, tau, side="left")  # (T,) pixels with dist < tau
    if cost == "step":
        return (n_union - k) / n_union
    # tlinear: matched pixels cost dist / tau, every other union pixel costs 1.
    csum = np.concatenate(([0.0], np.cumsum(dist)))  # (I + 1,)
    return (n_union - k + csum[k] / tau) / n_union


def vsd_taus(diameter_mm: float) -> np.ndarray:
    """(10,) BOP's absolute VSD taus (mm): diameter * [0.05, 0.10, ..., 0.50]."""
    return _number(diameter_mm, "diameter_mm", positive=True) * np.asarray(VSD_TAU_FRACTIONS)


def depth_to_dist(depth: ArrayLike, K: ArrayLike) -> np.ndarray:
    """(H, W) float64 distance from the optical centre (mm) of each pixel of a z-depth map (H, W) mm.

    K: (3, 3) pinhole intrinsics; pixel (v, u) = (row, column) has normalised coordinates
    ``x = (u - cx) / fx, y = (v - cy) / fy`` and distance ``depth * sqrt(1 + x^2 + y^2)``; 0 stays 0.
    Convert all three maps before :func:`vsd` to compare along camera rays, as bop_toolkit does.
    """
    d = _depth(depth, "depth")
    try:
        Km = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"K: expected a numeric (3, 3) array, got {type(K).__name__}") from e
    if Km.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {Km.shape}")
    fx, fy, cx, cy = Km[0, 0], Km[1, 1], Km[0, 2], Km[1, 2]
    if not (np.isfinite(Km).all() and fx != 0 and fy != 0):
        raise ValueError("K: expected finite intrinsics with non-zero fx and fy")
    H, W = d.shape
    x = (np.arange(W) - cx) / fx  # (W,)
    y = (np.arange(H) - cy) / fy  # (H,)
    return d * np.sqrt(1.0 + x[None, :] ** 2 + y[:, None] ** 2)  # (H, W)


# --------------------------------------------------------------------------------------------------------
# Recall and AR
# --------------------------------------------------------------------------------------------------------


def bop_recall_vsd(errors: ArrayLike, *, thresholds: Sequence[float] = VSD_ERROR_THRESHOLDS) -> float:
    """AR_VSD: mean over taus and error thresholds of the fraction of targets with ``error < threshold``.

    errors: (n, T) VSD errors, one row per target and one column per tau; give a target without an
    estimate a row of 1.0 (or inf; NaN also fails). thresholds: (Θ,) on the error, BOP's 0.05..0.50.

    >>> bop_recall_vsd(np.array([[0.0, 0.3], [1.0, np.inf]]))  # (10/20 + 4/20) / 2: 0.3 fails at 0.3
    0.35
    """
    try:
        e = np.asarray(errors, dtype=np.float64)
    except (TypeError, ValueError) as ex:
        raise ValueError(f"errors: expected a numeric (n, T) array, got {type(errors).__name__}") from ex
    if e.ndim != 2 or e.shape[0] == 0 or e.shape[1] == 0:
        raise ValueError(f"errors: expected shape (n, T) with n, T >= 1, got {e.shape}")
    th = np.asarray(thresholds, dtype=np.float64)
    if th.ndim != 1 or th.size == 0:
        raise ValueError(f"thresholds: expected shape (Θ,) with Θ >= 1, got {th.shape}")
    # recall() turns NaN and inf into failures and rejects negative errors, as for MSSD and MSPD.
    return float(np.mean([recall(e[:, j], th) for j in range(e.shape[1])]))


def bop_ar(recall_vsd: float, recall_mssd: float, recall_mspd: float) -> float:
    """BOP's AR: the mean of AR_VSD, AR_MSSD and AR_MSPD, each in [0, 1].

    >>> round(bop_ar(0.5, 0.6, 0.7), 12)
    0.6
    """
    r_vsd, r_mssd = _fraction(recall_vsd, "recall_vsd"), _fraction(recall_mssd, "recall_mssd")
    return (r_vsd + r_mssd + _fraction(recall_mspd, "recall_mspd")) / 3.0


@dataclass(frozen=True)
class BopScores:
    """BOP scores of one method on one dataset, each in [0, 1]; build with :meth:`from_recalls`."""

    ar: float
    """Average recall: the mean of the three below."""
    vsd: float
    """AR_VSD."""
    mssd: float
    """AR_MSSD."""
    mspd: float
    """AR_MSPD."""

    @classmethod
    def from_recalls(cls, vsd: float, mssd: float, mspd: float) -> BopScores:
        """Scores with ``ar = bop_ar(vsd, mssd, mspd)``."""
        return cls(ar=bop_ar(vsd, mssd, mspd), vsd=float(vsd), mssd=float(mssd), mspd=float(mspd))
