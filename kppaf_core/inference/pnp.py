"""Object pose from the 2D keypoints of an instance and their 3D positions on the model: PnP + RANSAC.

OpenCV's ``solvePnPRansac`` hypothesises from EPnP on 5-point samples unless the flag is P3P or AP3P, and
refits the inliers with EPnP after a P3P/AP3P search. So the default ``"sqpnp"`` runs AP3P-RANSAC (minimal
4-point samples, which survive one or two outliers among 8 points best) and refits its inliers with SQPnP
itself; before that it tries SQPnP on all points and skips RANSAC when every point is already an inlier (the
usual case, and the same answer). ``"epnp"`` and ``"ap3p"`` are OpenCV's RANSAC with that flag as is. A
Levenberg-Marquardt refinement on the inliers follows when ``refine`` is set. Poses are ``T_cam_obj`` in
millimetres: ``p_cam = R_cam_obj @ p_obj + t_cam_obj_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from kppaf_core.config import PnPConfig
from kppaf_core.geometry import project_cam, rigid
from kppaf_core.inference.grouping import Instance


@dataclass(frozen=True, eq=False)  # holds arrays: == is identity; compare the fields
class PnPResult:
    """A pose and how well it explains the keypoints.

    Attributes:
        R_cam_obj: ``(3, 3)`` rotation, object to camera.
        t_cam_obj_mm: ``(3,)`` translation in mm.
        inliers: ``(N,) bool`` per input point: finite and within the threshold under the final pose.
        reproj_error_px: mean reprojection error of the inliers in pixels.
        num_inliers: ``inliers.sum()``.
    """

    R_cam_obj: np.ndarray
    t_cam_obj_mm: np.ndarray
    inliers: np.ndarray
    reproj_error_px: float
    num_inliers: int

    @property
    def T_cam_obj(self) -> np.ndarray:
        """``(4, 4)`` homogeneous transform, translation in mm."""
        return rigid(self.R_cam_obj, self.t_cam_obj_mm)


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K should be (3, 3), got shape {K.shape}")
    return K


def _reproj_err(obj: np.ndarray, img: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(n,)`` pixel distance between ``img (n, 2)`` and the projection of ``obj (n, 3)``; R may be a
    rotation vector. Infinite for points behind the camera."""
    if R.shape != (3, 3):
        import cv2

        R = cv2.Rodrigues(R)[0]
    p_cam = obj @ R.T + t.reshape(3)  # (n, 3)
    z = p_cam[:, 2]
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(project_cam(p_cam, K) - img, axis=1)
    return np.where(z > 0, err, np.inf)


def solve_pnp(
    uv_px: np.ndarray, pts_obj_mm: np.ndarray, K: np.ndarray, *, cfg: PnPConfig = PnPConfig()
) -> PnPResult | None:
    """The pose of an object from 2D-3D keypoint correspondences; NaN keypoints are ignored.

    Args:
        uv_px: ``(N, 2)`` image points in pixels, NaN where missing.
        pts_obj_mm: ``(N, 3)`` the same keypoints in the object frame, mm.
        K: ``(3, 3)`` camera intrinsics (no distortion).
        cfg: method, RANSAC and refinement options.

    Returns:
        The pose, or None with fewer than ``cfg.min_keypoints`` finite points or when no pose is found (also
        when the object would lie behind the camera).

    >>> K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    >>> pts = np.array([[x, y, z] for x in (-50, 50) for y in (-40, 40) for z in (-30, 30)], float)
    >>> p = pts + [0, 0, 500.0]
    >>> uv = p[:, :2] / p[:, 2:] * 600 + [320, 240]
    >>> res = solve_pnp(uv, pts, K)
    >>> res.num_inliers, bool(np.allclose(res.T_cam_obj[:3, 3], [0, 0, 500], atol=1e-6))
    (8, True)
    """
    import cv2

    uv = np.asarray(uv_px, dtype=np.float64)
    pts = np.asarray(pts_obj_mm, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv_px should be (N, 2), got shape {uv.shape}")
    if pts.shape != (len(uv), 3):
        raise ValueError(f"pts_obj_mm should be (N, 3) = ({len(uv)}, 3), got shape {pts.shape}")
    K = _check_K(K)
    sampler = {"sqpnp": cv2.SOLVEPNP_AP3P, "epnp": cv2.SOLVEPNP_EPNP, "ap3p": cv2.SOLVEPNP_AP3P}.get(cfg.method)
    if sampler is None:
        raise ValueError(f"cfg.method should be 'sqpnp', 'epnp' or 'ap3p', got {cfg.method!r}")
    finite = np.isfinite(uv).all(axis=1) & np.isfinite(pts).all(axis=1)
    idx = np.flatnonzero(finite)
    if len(idx) < max(cfg.min_keypoints, 1):
        return None
    obj = np.ascontiguousarray(pts[idx])  # (n, 3)
    img = np.ascontiguousarray(uv[idx])  # (n, 2)
    try:
        inl = None
        if cfg.method == "sqpnp" and len(idx) >= 3:
            # Consensus check first: when SQPnP on all points already explains every point, RANSAC could only
            # find that same full set and refit it with SQPnP, so its ~0.1 ms are saved.
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
            if ok and np.all(_reproj_err(obj, img, K, rvec, tvec) <= cfg.reproj_threshold_px):
                inl = np.arange(len(idx))
        if inl is None:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, K, None, iterationsCount=cfg.iterations, reprojectionError=cfg.reproj_threshold_px,
                confidence=cfg.confidence, flags=sampler)
            if not ok or inl is None or len(inl) < 3:
                return None
            inl = inl.ravel()
            if cfg.method == "sqpnp":
                ok, rvec, tvec = cv2.solvePnP(obj[inl], img[inl], K, None, flags=cv2.SOLVEPNP_SQPNP)
                if not ok:
                    return None
        if cfg.refine:
            rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
        R = cv2.Rodrigues(rvec)[0]
    except cv2.error:
        return None
    t = tvec.reshape(3)
    z = obj @ R[2] + t[2]  # (n,) depths
    err = _reproj_err(obj, img, K, R, t)
    good = (z > 0) & (err <= cfg.reproj_threshold_px)
    if not good.any() or not np.all(z[inl] > 0):
        return None
    inliers = np.zeros(len(uv), dtype=bool)
    inliers[idx[good]] = True
    return PnPResult(R, t, inliers, float(err[good].mean()), int(good.sum()))


def warm_up() -> None:
    """Run every OpenCV path of ``solve_pnp`` once (SQPnP, AP3P- and EPnP-RANSAC, the LM refinement) on a
    small problem, so that a prediction's first PnP costs what the later ones do: OpenCV's first calls pay for
    lazy initialisation (measured about 5 ms against 0.7 ms warm). ``Predictor`` calls it when it loads."""
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    pts = np.array([[x, y, z] for x in (-50, 50) for y in (-40, 40) for z in (-30, 30)], float)
    p = pts + [5.0, -8.0, 500.0]
    uv = p[:, :2] / p[:, 2:] * 600 + [320, 240]
    uv[3] += 40.0  # one outlier: the RANSAC path runs too
    for method in ("sqpnp", "epnp"):
        solve_pnp(uv, pts, K, cfg=PnPConfig(method=method))


def solve_instances(
    instances: Sequence[Instance],
    pts_obj_mm: np.ndarray,
    K: np.ndarray,
    *,
    cfg: PnPConfig = PnPConfig(),
    keep: Literal["all", "best"] = "all",
) -> list[tuple[Instance, PnPResult]]:
    """A pose per grouped instance.

    Args:
        instances: from ``group``; each ``uv_px`` is ``(K, 2)`` with NaN for missing keypoints.
        pts_obj_mm: ``(K, 3)`` the keypoints in the object frame, mm.
        K: ``(3, 3)`` camera intrinsics.
        keep: ``"all"`` instances that gave a pose, in the given order; ``"best"`` only the one with the most
            inliers, then the lowest reprojection error (when one instance per class is expected).

    Returns:
        ``(instance, pose)`` pairs.
    """
    pts = np.asarray(pts_obj_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts_obj_mm should be (K, 3), got shape {pts.shape}")
    if keep not in ("all", "best"):
        raise ValueError(f"keep should be 'all' or 'best', got {keep!r}")
    out = []
    for inst in instances:
        res = solve_pnp(inst.uv_px, pts, K, cfg=cfg)
        if res is not None:
            out.append((inst, res))
    if keep == "best" and out:
        return [min(out, key=lambda ir: (-ir[1].num_inliers, ir[1].reproj_error_px))]
    return out
