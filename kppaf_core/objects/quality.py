"""How good a keypoint set is for PnP: visibility over a view sphere, spacing and conditioning.

Over ``N >= 200`` views spread evenly on a sphere around the object (a Fibonacci lattice), each looking at
the bounding-box centre from ``distance_mm`` with intrinsics ``K``:

- a keypoint is **visible** in a view when it projects inside the image and the ray from the camera to it
  meets no surface more than ``tol_mm`` before it (ray cast against the mesh with Embree);
- the **PnP fraction** is the share of views with at least 4 visible keypoints (PnP's minimum);
- each keypoint's **visibility** is the share of views it is visible in;
- the **spacing** is the smallest distance between two keypoints relative to the object's diameter;
- the **conditioning** of PnP in a view is the condition number ``sigma_max / sigma_min`` of the Jacobian
  ``J (2n, 6)`` of the n visible keypoints' pixel positions with respect to the pose (a rotation about the
  object centre, in mm of arc at half the diameter, and a translation, mm). ``1 / sigma_min`` is the
  first-order pose error, in mm, that one pixel of keypoint noise can cause in the worst direction.
  Collinear or clustered keypoints give a large (or infinite) condition number.

Pure numpy on a ``RenderModel``; no I/O, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kppaf_core.geometry import look_at, project_cam, view_sphere

MIN_VIEWS = 200
PNP_MIN = 4
# YCB-Video's camera (the paper's dataset), 640 x 480.
YCBV_K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
YCBV_HW = (480, 640)


@dataclass(frozen=True)
class QualityReport:
    """The quality of a keypoint set; ``N`` views, ``K`` keypoints.

    Attributes:
        view_dirs: ``(N, 3)`` unit directions from the object centre to the cameras (object frame).
        visible: ``(N, K) bool``.
        pnp_fraction: share of views with at least 4 visible keypoints.
        keypoint_visibility: ``(K,)`` share of views each keypoint is visible in.
        min_distance_mm: smallest distance between two keypoints; ``min_pair`` the two indices.
        min_distance_rel: ``min_distance_mm / diameter_mm``.
        condition: ``(N,)`` condition number of the PnP Jacobian per view (NaN: fewer than 4 visible,
            inf: degenerate).
        error_mm_per_px: ``(N,)`` ``1 / sigma_min``, worst-case pose error per pixel of keypoint noise.
        diameter_mm, distance_mm: the object's diameter and the cameras' distance from its centre.
    """

    view_dirs: np.ndarray
    visible: np.ndarray
    pnp_fraction: float
    keypoint_visibility: np.ndarray
    min_distance_mm: float
    min_pair: tuple[int, int]
    min_distance_rel: float
    condition: np.ndarray
    error_mm_per_px: np.ndarray
    diameter_mm: float
    distance_mm: float

    @property
    def n_views(self) -> int:
        return int(self.view_dirs.shape[0])

    @property
    def median_condition(self) -> float:
        """Median condition number over the views PnP can solve (inf when none)."""
        c = self.condition[~np.isnan(self.condition)]
        return float(np.median(c)) if len(c) else math.inf

    @property
    def worst_condition(self) -> float:
        """90th percentile of the condition number over the views PnP can solve."""
        c = self.condition[~np.isnan(self.condition)]
        return float(np.quantile(c, 0.9, method="higher")) if len(c) else math.inf  # no interpolation: inf stays inf

    @property
    def median_error_mm_per_px(self) -> float:
        e = self.error_mm_per_px[~np.isnan(self.error_mm_per_px)]
        return float(np.median(e)) if len(e) else math.inf

    def warnings(self, names: Sequence[str]) -> list[str]:
        """What deserves attention, in words."""
        out = []
        if self.pnp_fraction < 0.95:
            out.append(f"only {100 * self.pnp_fraction:.0f} % of the views see at least {PNP_MIN} keypoints: "
                       "PnP fails in the others; spread the keypoints over more sides")
        for k in np.flatnonzero(self.keypoint_visibility < 0.2):
            out.append(f"{names[k]} is visible in only {100 * self.keypoint_visibility[k]:.0f} % of the views")
        if self.min_distance_rel < 0.05:
            i, j = self.min_pair
            out.append(f"{names[i]} and {names[j]} are {self.min_distance_mm:.1f} mm apart "
                       f"({100 * self.min_distance_rel:.1f} % of the diameter): their heatmap peaks will merge")
        if self.median_condition > 1e3:
            out.append(f"PnP is badly conditioned (median condition number {self.median_condition:.3g}): "
                       "the keypoints are nearly collinear or clustered")
        return out

    def format(self, names: Sequence[str]) -> str:
        """A Markdown summary: one table of the measures, one of the keypoints' visibility."""
        i, j = self.min_pair
        lines = [
            "| measure | value |",
            "|---|---:|",
            f"| Views with >= {PNP_MIN} visible keypoints (of {self.n_views}, camera {self.distance_mm:.0f} mm "
            f"from the centre) | **{100 * self.pnp_fraction:.1f} %** |",
            f"| Smallest keypoint distance ({names[i]}-{names[j]}) | {self.min_distance_mm:.1f} mm = "
            f"{100 * self.min_distance_rel:.1f} % of the diameter |",
            f"| PnP condition number, median | {self.median_condition:.3g} |",
            f"| PnP condition number, 90th percentile | {self.worst_condition:.3g} |",
            f"| Pose error per pixel of noise, median | {self.median_error_mm_per_px:.2f} mm/px |",
            "",
            "| keypoint | visible in |",
            "|---|---:|",
        ]
        lines += [f"| {n} | {100 * v:.0f} % |" for n, v in zip(names, self.keypoint_visibility)]
        return "\n".join(lines)


def pnp_jacobian(pts_cam_mm: np.ndarray, K: np.ndarray, centre_cam_mm: np.ndarray, length_mm: float) -> np.ndarray:
    """``(2n, 6)`` Jacobian of the pixel positions of ``n`` camera-frame points ``(n, 3)`` with respect to the
    pose: a rotation about ``centre_cam_mm`` (in mm of arc at radius ``length_mm``) and a translation (mm)."""
    p = np.asarray(pts_cam_mm, dtype=np.float64).reshape(-1, 3)
    fx, fy = float(K[0, 0]), float(K[1, 1])
    X, Y, Z = p[:, 0], p[:, 1], p[:, 2]
    dproj = np.zeros((len(p), 2, 3))
    dproj[:, 0, 0] = fx / Z
    dproj[:, 0, 2] = -fx * X / Z**2
    dproj[:, 1, 1] = fy / Z
    dproj[:, 1, 2] = -fy * Y / Z**2
    q = p - np.asarray(centre_cam_mm, dtype=np.float64).reshape(3)
    # d p / d omega = -[q]x ; omega = arc / length
    skew = np.zeros((len(p), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2] = -q[:, 2], q[:, 1]
    skew[:, 1, 0], skew[:, 1, 2] = q[:, 2], -q[:, 0]
    skew[:, 2, 0], skew[:, 2, 1] = -q[:, 1], q[:, 0]
    dpose = np.concatenate([-skew / length_mm, np.broadcast_to(np.eye(3), (len(p), 3, 3))], axis=2)  # (n, 3, 6)
    return np.einsum("nij,njk->nik", dproj, dpose).reshape(-1, 6)  # (2n, 6)


def quality_report(
    model: "RenderModel",  # noqa: F821
    xyz_mm: np.ndarray,
    *,
    n_views: int = 256,
    K: np.ndarray = YCBV_K,
    image_hw: tuple[int, int] = YCBV_HW,
    distance_mm: float | None = None,
    tol_mm: float | None = None,
    diameter_mm: float | None = None,
) -> QualityReport:
    """The quality report of keypoints ``xyz_mm (K, 3)`` on a mesh.

    Args:
        model: ``kppaf_core.data.render.RenderModel`` of the mesh (mm).
        n_views: number of views, at least 200.
        K: ``(3, 3)`` intrinsics; image_hw: ``(H, W)``. Default: YCB-Video's camera.
        distance_mm: camera distance from the bounding-box centre; default such that the diameter spans half
            the image height.
        tol_mm: a surface hit this much before a keypoint still counts as the keypoint itself; default
            ``max(0.5, 0.002 * diameter)``.
        diameter_mm: the object's diameter if known (default: :func:`kppaf_core.objects.mesh.diameter` of the mesh).
    """
    xyz = np.asarray(xyz_mm, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < 2:
        raise ValueError(f"xyz_mm should be (K, 3) with K >= 2, got {xyz.shape}")
    if n_views < MIN_VIEWS:
        raise ValueError(f"n_views should be at least {MIN_VIEWS}, got {n_views}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K should be (3, 3), got {K.shape}")
    h, w = int(image_hw[0]), int(image_hw[1])
    from kppaf_core.objects.mesh import diameter

    diam = diameter(model.vertices_mm) if diameter_mm is None else float(diameter_mm)
    centre = model.bounds_mm.mean(axis=0)
    if distance_mm is None:
        distance_mm = float(K[1, 1]) * diam / (0.5 * h)
    if distance_mm <= diam / 2:
        raise ValueError(f"distance_mm {distance_mm:.1f} puts the camera inside the object (diameter {diam:.1f} mm)")
    tol = max(0.5, 0.002 * diam) if tol_mm is None else float(tol_mm)

    dirs = view_sphere(n_views)
    k = len(xyz)
    visible = np.zeros((n_views, k), dtype=bool)
    condition = np.full(n_views, np.nan)
    error = np.full(n_views, np.nan)
    for v, d in enumerate(dirs):
        cam = centre + distance_mm * d
        R, t = look_at(cam, centre)
        p_cam = xyz @ R.T + t  # (K, 3)
        uv = project_cam(p_cam, K)
        inside = (p_cam[:, 2] > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
        rays = xyz - cam  # (K, 3): parameter 1 is the keypoint itself
        ray_idx, _tri, s = model.first_hits(cam, rays)
        blocked = np.zeros(k, dtype=bool)
        length = np.linalg.norm(rays, axis=1)
        blocked[ray_idx] = s < 1.0 - tol / length[ray_idx]
        vis = inside & ~blocked
        visible[v] = vis
        if vis.sum() >= PNP_MIN:
            J = pnp_jacobian(p_cam[vis], K, R @ centre + t, diam / 2)
            sv = np.linalg.svd(J, compute_uv=False)
            condition[v] = sv[0] / sv[-1] if sv[-1] > 1e-12 * sv[0] else math.inf
            error[v] = 1.0 / sv[-1] if sv[-1] > 1e-12 * sv[0] else math.inf

    dist = np.linalg.norm(xyz[:, None, :] - xyz[None, :, :], axis=-1)  # (K, K)
    dist[np.diag_indices(k)] = np.inf
    i, j = np.unravel_index(int(np.argmin(dist)), dist.shape)
    return QualityReport(
        view_dirs=dirs,
        visible=visible,
        pnp_fraction=float((visible.sum(axis=1) >= PNP_MIN).mean()),
        keypoint_visibility=visible.mean(axis=0),
        min_distance_mm=float(dist[i, j]),
        min_pair=(int(min(i, j)), int(max(i, j))),
        min_distance_rel=float(dist[i, j] / diam),
        condition=condition,
        error_mm_per_px=error,
        diameter_mm=float(diam),
        distance_mm=float(distance_mm),
    )
