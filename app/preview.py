"""Label preview: what the network is trained on for one view of the object.

A virtual pinhole camera with an exact ``K`` (principal point included, which viser's own camera cannot
express: the preview is rendered as an image, not by the browser) looks at the object; the object is
rendered with the project's renderer, its keypoints are projected, and the heatmaps and PAFs are drawn
exactly as training draws them (``labels_from_poses``, stride 8; which keypoints are drawn is decided by
``labels.label_visibility``, the rule ``PoseDataset`` uses) and overlaid on the render.

Conventions: OpenCV camera, ``p_cam = R_cam_obj @ p_obj + t_cam_obj``, mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from kppaf_core.config import LabelConfig, field_range
from kppaf_core.geometry import look_at, project
from kppaf_core.learning.labels import keypoint_visibility, labels_from_poses
from kppaf_core.objects.quality import YCBV_HW, YCBV_K
from kppaf_core.data.render import Light, RenderModel, render

Show = Literal["heatmaps + PAFs", "heatmaps", "PAFs", "image"]
SHOW_OPTIONS: tuple[str, ...] = ("heatmaps + PAFs", "heatmaps", "PAFs", "image")


@dataclass(frozen=True)
class LabelSlider:
    """A slider of the preview's label settings; ``field`` names the ``LabelConfig`` field it sets."""

    field: str
    label: str
    min: float
    max: float
    step: float
    value: float


# How far each label slider reaches (LabelConfig field, label, low, high, step): a choice of the view only.
# The allowed range is LabelConfig's own (field_range), which the reach must lie inside, and the initial
# value is LabelConfig's default.
_LABEL_SLIDERS = (("sigma_px", "sigma (px)", 1.0, 20.0, 0.5),
                  ("paf_width_cells", "PAF width (cells)", 0.0, 4.0, 0.25))


def label_sliders() -> dict[str, LabelSlider]:
    """The label sliders of the preview, by ``LabelConfig`` field.

    Raises:
        ValueError: a slider reaches outside its field's range.
    """
    out = {}
    for name, label, lo, hi, step in _LABEL_SLIDERS:
        rng = field_range(LabelConfig, name)
        if not (rng.contains(lo) and rng.contains(hi)):
            raise ValueError(f"the {label!r} slider reaches [{lo:g}, {hi:g}], outside labels.{name} {rng.text()}")
        out[name] = LabelSlider(name, label, lo, hi, step, float(getattr(LabelConfig(), name)))
    return out


@dataclass(frozen=True)
class CameraParams:
    """A virtual camera: intrinsics (pixels) and a view of the object centre.

    ``azimuth_deg`` / ``elevation_deg`` place the camera on a sphere of radius ``distance_mm`` around the
    object's bounding-box centre (object frame; elevation 90 looks down the object's z axis), ``roll_deg``
    turns it about its optical axis.
    """

    fx: float = float(YCBV_K[0, 0])
    fy: float = float(YCBV_K[1, 1])
    cx: float = float(YCBV_K[0, 2])
    cy: float = float(YCBV_K[1, 2])
    width: int = YCBV_HW[1]
    height: int = YCBV_HW[0]
    azimuth_deg: float = 30.0
    elevation_deg: float = 25.0
    roll_deg: float = 0.0
    distance_mm: float = 600.0

    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsics."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def check(self, stride: int = LabelConfig.stride) -> None:
        """Raise ``ValueError`` naming the bad field."""
        if self.width % stride or self.height % stride or self.width < stride or self.height < stride:
            raise ValueError(f"image size {self.width} x {self.height}: width and height must be positive "
                             f"multiples of the stride {stride}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"fx and fy must be > 0, got {self.fx}, {self.fy}")
        if not self.distance_mm > 0:
            raise ValueError(f"distance_mm must be > 0, got {self.distance_mm}")

    def pose(self, centre_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``R_cam_obj (3, 3)``, ``t_cam_obj (3,)`` mm."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        centre = np.asarray(centre_mm, dtype=np.float64).reshape(3)
        R, t = look_at(centre + self.distance_mm * d, centre)
        c, s = math.cos(math.radians(self.roll_deg)), math.sin(math.radians(self.roll_deg))
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return Rz @ R, Rz @ t


def fitting_distance(params: CameraParams, diameter_mm: float, fill: float = 0.5) -> float:
    """The distance at which the object's diameter spans ``fill`` of the image height."""
    return float(params.fy * diameter_mm / (fill * params.height))


def random_camera(params: CameraParams, diameter_mm: float, rng: np.random.Generator) -> CameraParams:
    """The same intrinsics, a random view: direction uniform on the sphere, any roll, the object filling
    30 to 80 % of the image height."""
    import dataclasses

    return dataclasses.replace(
        params,
        azimuth_deg=float(rng.uniform(-180, 180)),
        elevation_deg=float(math.degrees(math.asin(rng.uniform(-1, 1)))),
        roll_deg=float(rng.uniform(-180, 180)),
        distance_mm=fitting_distance(params, diameter_mm, float(rng.uniform(0.3, 0.8))),
    )


@dataclass(frozen=True)
class Preview:
    """A rendered preview.

    Attributes:
        image: ``(H', W, 3) uint8`` the overlay at full size (two images stacked for "heatmaps + PAFs").
        panel: what the app shows: each overlay cropped to the object, enlarged to ``PANEL_WIDTH`` px,
            captioned ("heatmaps", "PAFs"), the keypoints numbered, visible ones filled, hidden ones as rings.
        crop: ``(x0, y0, x1, y1)`` px, the crop of ``panel`` in the image.
        rgb: ``(H, W, 3) uint8`` the plain render.
        heatmaps: ``(K+1, H/8, W/8)``; pafs: ``(2E, H/8, W/8)``, as training draws them.
        uv_px: ``(K, 2)`` projected keypoints; visible: ``(K,) bool`` (in front and not occluded).
        R_cam_obj, t_cam_obj, K: the camera.
    """

    image: np.ndarray
    panel: np.ndarray
    crop: tuple[int, int, int, int]
    rgb: np.ndarray
    heatmaps: np.ndarray
    pafs: np.ndarray
    uv_px: np.ndarray
    visible: np.ndarray
    R_cam_obj: np.ndarray
    t_cam_obj: np.ndarray
    K: np.ndarray


def render_view(model: RenderModel, params: CameraParams, centre_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                               np.ndarray, np.ndarray]:
    """Render the object: ``rgb (H, W, 3) uint8``, ``depth (H, W) float32`` mm, ``R_cam_obj``, ``t_cam_obj``."""
    params.check()
    R, t = params.pose(centre_mm)
    bg = np.full((params.height, params.width, 3), 40, dtype=np.uint8)
    out = render([(model, R, t)], params.K(), (params.height, params.width), light=Light(), background=bg)
    return out.rgb, out.depth_mm, R, t


def label_preview(rgb: np.ndarray, depth_mm: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                  xyz_mm: np.ndarray, edges: np.ndarray, *, sigma_px: float = LabelConfig.sigma_px,
                  paf_width_cells: float = LabelConfig.paf_width_cells, drop_occluded: bool = False,
                  show: Show = "heatmaps + PAFs") -> Preview:
    """Labels of a rendered view and their overlay.

    Args:
        rgb, depth_mm: from :func:`render_view`; R, t, K: its camera.
        xyz_mm: ``(K, 3)`` keypoints; edges: ``(E, 2)`` keypoint indices.
        sigma_px, paf_width_cells: the label parameters (``LabelConfig``); stride 8.
        drop_occluded: label as ``LabelConfig(occluded="drop")`` (keypoints occluded or outside the image
            left out, as training leaves them out).
    """
    from kppaf_core.evaluation.overlay import draw_skeleton

    h, w = rgb.shape[:2]
    xyz = np.asarray(xyz_mm, dtype=np.float64).reshape(-1, 3)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    cfg = LabelConfig(sigma_px=float(sigma_px), paf_width_cells=float(paf_width_cells),
                      occluded="drop" if drop_occluded else "keep")
    if len(xyz):
        heat, paf, vis = labels_from_poses(xyz, R[None], t[None], K, edges, image_hw=(h, w), cfg=cfg,
                                           depth_mm=depth_mm if drop_occluded else None)
        uv, z = project(xyz, R, t, K)
        # What the view shows, whether or not the labels drop the rest: in front, inside, not hidden.
        seen = keypoint_visibility(uv[None], z[None], (h, w), depth_mm=depth_mm, tol_mm=cfg.occlusion_tol_mm)[0]
    else:
        heat = np.zeros((1, h // cfg.stride, w // cfg.stride), np.float32)
        heat[0] = 1.0
        paf = np.zeros((0, h // cfg.stride, w // cfg.stride), np.float32)
        uv, seen, vis = np.zeros((0, 2)), np.zeros(0, bool), np.zeros((1, 0), bool)
    overlays = []
    skeleton_uv = np.where(vis[0][:, None], uv, np.nan) if len(xyz) else uv
    if show in ("heatmaps + PAFs", "heatmaps"):
        overlays.append(("heatmaps (keypoints, stride 8)", _heat_overlay(rgb, heat)))
    if show in ("heatmaps + PAFs", "PAFs"):
        overlays.append(("PAFs (hue: direction)", _paf_overlay(rgb, paf)))
    if show == "image":
        overlays.append(("image", rgb))
    panels = [draw_skeleton(o, skeleton_uv, edges, (255, 255, 255), radius=3, thickness=1) for _, o in overlays]
    image = np.concatenate(panels, axis=0) if len(panels) > 1 else panels[0]
    crop = object_crop(depth_mm, uv[seen] if len(xyz) else uv)
    panel = np.concatenate([_panel(o, caption, crop, skeleton_uv, seen, edges) for caption, o in overlays], axis=0)
    return Preview(image=image, panel=panel, crop=crop, rgb=rgb, heatmaps=heat, pafs=paf, uv_px=uv, visible=seen,
                   R_cam_obj=R, t_cam_obj=t, K=K)


PANEL_WIDTH = 480
"""Width of the app's preview panels, px: the crop is enlarged (or shrunk) to it."""


def object_crop(depth_mm: np.ndarray, uv_px: np.ndarray, *, margin: float = 0.12) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the object's pixels (depth > 0) and the given keypoints, a margin around, at
    least 32 px a side, inside the image; the whole image when nothing is there."""
    h, w = depth_mm.shape
    ys, xs = np.nonzero(depth_mm > 0)
    pts = [np.stack([xs, ys], axis=1)] if len(xs) else []
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    uv = uv[np.isfinite(uv).all(axis=1)]
    if len(uv):
        pts.append(uv)
    if not pts:
        return (0, 0, w, h)
    p = np.concatenate(pts)
    lo, hi = p.min(axis=0), p.max(axis=0)
    pad = margin * (hi - lo).max() + 8
    x0, y0 = np.floor(lo - pad).astype(int)
    x1, y1 = np.ceil(hi + pad).astype(int)
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, max(x1, x0 + 32)), min(h, max(y1, y0 + 32))
    return (int(x0), int(y0), int(x1), int(y1))


def _panel(overlay: np.ndarray, caption: str, crop: tuple[int, int, int, int], uv: np.ndarray, seen: np.ndarray,
           edges: np.ndarray) -> np.ndarray:
    """One overlay cropped, resized to PANEL_WIDTH, its edges and keypoints drawn at that size (numbers
    readable), a caption bar above."""
    import cv2

    x0, y0, x1, y1 = crop
    f = PANEL_WIDTH / (x1 - x0)
    out = cv2.resize(np.ascontiguousarray(overlay[y0:y1, x0:x1]), (PANEL_WIDTH, max(1, round((y1 - y0) * f))),
                     interpolation=cv2.INTER_LINEAR)
    p = (np.asarray(uv, dtype=np.float64).reshape(-1, 2) - [x0, y0]) * f
    ok = np.isfinite(p).all(axis=1)
    for a, b in np.asarray(edges).reshape(-1, 2):
        if ok[a] and ok[b]:
            cv2.line(out, tuple(np.round(p[a]).astype(int)), tuple(np.round(p[b]).astype(int)), (255, 255, 255), 1,
                     cv2.LINE_AA)
    for k in np.flatnonzero(ok):
        c = tuple(np.round(p[k]).astype(int))
        if seen[k]:  # visible: a filled dot, white number
            cv2.circle(out, c, 6, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(out, c, 4, (255, 255, 255), -1, cv2.LINE_AA)
            colour = (255, 255, 255)
        else:  # hidden: a grey ring, grey number
            cv2.circle(out, c, 5, (150, 150, 150), 2, cv2.LINE_AA)
            colour = (170, 170, 170)
        org = (c[0] + 7, c[1] - 6)
        cv2.putText(out, str(k), org, cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, str(k), org, cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 1, cv2.LINE_AA)
    bar = np.full((26, PANEL_WIDTH, 3), 25, np.uint8)
    cv2.putText(bar, caption, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, out], axis=0)


def _upsample(maps: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """``(C, Hm, Wm)`` at stride s to ``(C, H, W)``: cv2's resize puts cell (i, j) at pixel
    ``(j s + s/2 - 0.5, i s + s/2 - 0.5)``, exactly the label grid's cell centres."""
    import cv2

    h, w = hw
    return np.stack([cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR) for m in maps]) if len(maps) else \
        np.zeros((0, h, w), np.float32)


def _heat_overlay(rgb: np.ndarray, heat: np.ndarray, alpha: float = 0.65) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    m = heat[:-1].max(axis=0) if len(heat) > 1 else np.zeros(heat.shape[1:], np.float32)  # (Hm, Wm)
    up = np.clip(_upsample(m[None].astype(np.float32), (h, w))[0], 0, 1)
    colour = cv2.applyColorMap((up * 255).astype(np.uint8), cv2.COLORMAP_JET)[:, :, ::-1]
    weight = (alpha * up)[:, :, None]
    return (rgb * (1 - weight) + colour * weight).astype(np.uint8)


def _paf_overlay(rgb: np.ndarray, paf: np.ndarray, alpha: float = 0.75) -> np.ndarray:
    """PAF vectors as colour: hue is the direction, strength the length (the strongest edge per pixel)."""
    import cv2

    h, w = rgb.shape[:2]
    if len(paf) == 0:
        return rgb.copy()
    up = _upsample(paf.astype(np.float32), (h, w))  # (2E, H, W)
    vx, vy = up[0::2], up[1::2]  # (E, H, W)
    mag = np.hypot(vx, vy)
    best = mag.argmax(axis=0)  # (H, W)
    rows, cols = np.indices((h, w))
    x, y, m = vx[best, rows, cols], vy[best, rows, cols], np.clip(mag[best, rows, cols], 0, 1)
    hue = ((np.degrees(np.arctan2(y, x)) % 360) / 2).astype(np.uint8)  # OpenCV hue is 0..179
    hsv = np.stack([hue, np.full_like(hue, 255), (m * 255).astype(np.uint8)], axis=-1)
    colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    weight = (alpha * m)[:, :, None]
    return (rgb * (1 - weight) + colour * weight).astype(np.uint8)
