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
from kppaf_core.geometry import rigid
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
    rotation vector. Infinite for points behind the camera. The caller silences numpy's division warnings
    (a point at depth 0)."""
    if R.shape != (3, 3):
        import cv2

        R = cv2.Rodrigues(R)[0]
    p_cam = obj @ R.T + t.reshape(3)  # (n, 3)
    uvw = p_cam @ K.T  # (n, 3): geometry.project_cam's product, without its conversions
    diff = uvw[:, :2] / uvw[:, 2:3] - img  # (n, 2)
    err = np.sqrt(np.add.reduce(diff * diff, axis=1))  # what np.linalg.norm(axis=1) computes, minus its checks
    return np.where(p_cam[:, 2] > 0, err, np.inf)


def _sampler(cfg: PnPConfig) -> int:
    """The OpenCV flag RANSAC samples with for ``cfg.method``."""
    import cv2

    flag = {"sqpnp": cv2.SOLVEPNP_AP3P, "epnp": cv2.SOLVEPNP_EPNP, "ap3p": cv2.SOLVEPNP_AP3P}.get(cfg.method)
    if flag is None:
        raise ValueError(f"cfg.method should be 'sqpnp', 'epnp' or 'ap3p', got {cfg.method!r}")
    return flag


def _check_points(uv_px: np.ndarray, pts: np.ndarray) -> np.ndarray:
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv_px should be (N, 2), got shape {uv.shape}")
    if pts.shape != (len(uv), 3):
        raise ValueError(f"pts_obj_mm should be (N, 3) = ({len(uv)}, 3), got shape {pts.shape}")
    return uv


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
    pts = np.asarray(pts_obj_mm, dtype=np.float64)
    uv = _check_points(uv_px, pts)
    K = _check_K(K)
    return _solve(uv, pts, np.logical_and.reduce(np.isfinite(pts), axis=1), K, cfg, _sampler(cfg))


def _solve(uv: np.ndarray, pts: np.ndarray, pts_ok: np.ndarray, K: np.ndarray, cfg: PnPConfig,
           sampler: int) -> PnPResult | None:
    """``solve_pnp`` on checked inputs: ``uv (N, 2)``, ``pts (N, 3)`` float64, ``pts_ok (N,)`` which 3D points
    are finite, ``K`` float64, the RANSAC ``sampler`` flag."""
    idx = (np.logical_and.reduce(np.isfinite(uv), axis=1) & pts_ok).nonzero()[0]
    n = len(idx)
    if n < max(cfg.min_keypoints, 1):
        return None
    if n == len(uv):  # the usual case: no copies
        obj, img = np.ascontiguousarray(pts), np.ascontiguousarray(uv)  # (n, 3), (n, 2)
    else:
        obj, img = pts[idx], uv[idx]
    with np.errstate(divide="ignore", invalid="ignore"):  # for _reproj_err
        return _fit(obj, img, idx, len(uv), K, cfg, sampler)


def _fit(obj: np.ndarray, img: np.ndarray, idx: np.ndarray, num_points: int, K: np.ndarray, cfg: PnPConfig,
         sampler: int) -> PnPResult | None:
    """The pose from the ``n`` finite correspondences ``obj (n, 3)``, ``img (n, 2)``, which are the points
    ``idx (n,)`` of the ``num_points`` given to ``solve_pnp``."""
    import cv2

    n = len(idx)
    thr = cfg.reproj_threshold_px
    try:
        inl = None  # RANSAC's inlier indices; None: every point
        everyone = False
        if cfg.method == "sqpnp" and n >= 3:
            # Consensus check first: when SQPnP on all points already explains every point, RANSAC could only
            # find that same full set and refit it with SQPnP, so its ~0.1 ms are saved.
            ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
            everyone = ok and np.count_nonzero(_reproj_err(obj, img, K, rvec, tvec) <= thr) == n
        ransac = None
        if not everyone:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, K, None, iterationsCount=cfg.iterations, reprojectionError=thr,
                confidence=cfg.confidence, flags=sampler)
            if not ok or inl is None or len(inl) < 3:
                return None
            inl = inl.ravel()
            ransac = (rvec, tvec)
            if cfg.method == "sqpnp":
                ok, r, t = cv2.solvePnP(obj[inl], img[inl], K, None, flags=cv2.SOLVEPNP_SQPNP)
                if ok:
                    rvec, tvec = r, t
        candidates = [(rvec, tvec)]
        o, i = (obj, img) if inl is None else (obj[inl], img[inl])
        planar = _planar_starts(o, i, K)
        if planar:  # near-planar points have two poses: every start competes, refined, on its error
            if ransac is not None and ransac[0] is not rvec:
                candidates.append(ransac)
            candidates += planar
        if cfg.refine:
            candidates = [cv2.solvePnPRefineLM(o, i, K, None, r.copy(), t.copy()) for r, t in candidates]
        if len(candidates) > 1:  # the lowest sum of squared reprojection errors, what LM minimises
            sse = []
            for r, t in candidates:
                e = _reproj_err(o, i, K, r, t)
                sse.append(float(np.add.reduce(e * e)))
            rvec, tvec = candidates[int(np.argmin(sse))]
        else:
            rvec, tvec = candidates[0]
        R = cv2.Rodrigues(rvec)[0]
    except cv2.error:
        return None
    t = tvec.reshape(3)
    z = obj @ R[2] + t[2]  # (n,) depths
    err = _reproj_err(obj, img, K, R, t)
    front = z > 0
    good = front & (err <= thr)
    n_good = int(np.count_nonzero(good))
    if n_good == 0 or (np.count_nonzero(front) < n if inl is None else not front[inl].all()):
        return None
    inliers = np.zeros(num_points, dtype=bool)
    inliers[idx[good]] = True
    return PnPResult(R, t, inliers, float(np.add.reduce(err[good]) / n_good), n_good)  # the mean, as .mean()


# Points this flat (smallest over largest singular value of the centred points) have two poses that explain
# them almost equally well, the mirror images of planar PnP's ambiguity.
_NEAR_PLANAR = 0.15


def _planar_starts(obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Both poses of near-planar points, from IPPE on the points flattened onto their plane: starts for the
    refinement, so that the better of the two minima is found whatever the other solvers return. The few
    inliers of a partly seen object (4 of 8 keypoints, on one face) are often this flat, and SQPnP then
    returns one minimum or the other for keypoints that differ only in their last bits (torch on one or two
    threads): the pose depended on the thread count. Empty for other point sets, or when IPPE fails."""
    import cv2

    if len(obj) < 4:
        return []
    c = obj.mean(axis=0)
    d = obj - c
    w, v = np.linalg.eigh(d.T @ d)  # (3,) ascending, the squared singular values of d
    if not w[0] <= _NEAR_PLANAR**2 * w[2]:
        return []
    flat = c + d @ v[:, 1:] @ v[:, 1:].T  # (n, 3) on the plane of the two largest axes
    try:
        n, rs, ts, _ = cv2.solvePnPGeneric(flat, img, K, None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return []
    return [(np.asarray(r, np.float64), np.asarray(t, np.float64)) for r, t in zip(rs[:n], ts[:n])]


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
    if not instances:
        return []
    # Checked once for all instances, not once each.
    K, sampler, pts_ok = _check_K(K), _sampler(cfg), np.logical_and.reduce(np.isfinite(pts), axis=1)
    out = []
    for inst in instances:
        res = _solve(_check_points(inst.uv_px, pts), pts, pts_ok, K, cfg, sampler)
        if res is not None:
            out.append((inst, res))
    if keep == "best" and out:
        return [min(out, key=lambda ir: (-ir[1].num_inliers, ir[1].reproj_error_px))]
    return out
