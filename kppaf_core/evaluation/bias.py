"""Scale and depth bias of estimated keypoints and poses: where a decoder or a network puts keypoints too
close to (or too far from) the object's centre, PnP explains the smaller object by a farther one.

``keypoint_scale_ratio``: predicted vs true distance of the keypoints from the object's projected centre (1
when unbiased; 0.92 means the keypoints come out contracted by 8 %). ``depth_ratio``: estimated vs true
distance of the object origin from the camera.
"""

from __future__ import annotations

import numpy as np


def keypoint_scale_ratio(uv_pred_px: np.ndarray, uv_true_px: np.ndarray, centre_px: np.ndarray) -> float:
    """How far the predicted keypoints lie from the object's projected centre, relative to the true ones.

    Args:
        uv_pred_px: ``(K, 2)`` predicted keypoints, NaN where missing.
        uv_true_px: ``(K, 2)`` their true projections.
        centre_px: ``(2,)`` the projected centre of the object (of its keypoints' 3D mean).

    Returns:
        ``sum_k |pred_k - c| / sum_k |true_k - c|`` over the keypoints predicted (NaN when none is).

    >>> c = np.zeros(2); t = np.array([[10.0, 0], [0, -20]]); p = 0.9 * t
    >>> round(keypoint_scale_ratio(p, t, c), 6)
    0.9
    """
    uv_pred_px = np.asarray(uv_pred_px, np.float64)
    uv_true_px = np.asarray(uv_true_px, np.float64)
    if uv_pred_px.shape != uv_true_px.shape or uv_pred_px.ndim != 2 or uv_pred_px.shape[1] != 2:
        raise ValueError(f"uv_pred_px and uv_true_px should both be (K, 2), got {uv_pred_px.shape} and "
                         f"{uv_true_px.shape}")
    ok = np.isfinite(uv_pred_px).all(axis=1) & np.isfinite(uv_true_px).all(axis=1)
    if not ok.any():
        return float("nan")
    c = np.asarray(centre_px, np.float64).reshape(2)
    den = np.linalg.norm(uv_true_px[ok] - c, axis=1).sum()
    return float(np.linalg.norm(uv_pred_px[ok] - c, axis=1).sum() / den) if den > 0 else float("nan")


def depth_ratio(t_est_mm: np.ndarray, t_gt_mm: np.ndarray) -> float:
    """Estimated over true distance of the object origin from the camera centre (1 when right; 1.38 is
    38 % too far)."""
    t_est_mm = np.asarray(t_est_mm, np.float64).reshape(3)
    t_gt_mm = np.asarray(t_gt_mm, np.float64).reshape(3)
    n = np.linalg.norm(t_gt_mm)
    if not n > 0:
        raise ValueError(f"t_gt_mm should be away from the camera centre, got {t_gt_mm.tolist()}")
    return float(np.linalg.norm(t_est_mm) / n)
