"""Overlay images of predictions: heatmaps, PAFs, skeletons and poses drawn on the frame (``cv2``).

Pure functions from arrays to ``(H, W, 3) uint8`` RGB images; the caller writes them.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from kppaf_core.geometry import BOX_EDGES, box_corners, cell_to_px_affine, compose, invert, project_cam

# One colour per instance (RGB), without red and green: those mean fail and pass (PASS_COLOUR,
# FAIL_COLOUR). A ground truth without an estimate in white; a pose's x, y, z axes in red, green, blue. PAF
# edges have a colour each (``edge_colours``), in the skeletons and the PAF arrows alike. The inspection page
# draws with these too (sent in its /api/info).
PALETTE = [(255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240), (240, 50, 230),
           (250, 190, 212), (170, 110, 40)]
PASS_COLOUR = (60, 180, 75)
FAIL_COLOUR = (230, 25, 75)
GT_COLOUR = (255, 255, 255)
AXIS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))


def edge_colours(num_edges: int) -> list[tuple[int, int, int]]:
    """RGB colours of ``num_edges`` PAF edges: hues evenly around the colour wheel, bright."""
    import colorsys

    return [tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(e / max(1, num_edges), 0.75, 1.0))
            for e in range(num_edges)]


def heatmap_overlay(rgb: np.ndarray, heatmaps: np.ndarray, A_in_img: np.ndarray, *, stride: int,
                    channel: int | None = None, alpha: float = 0.6) -> np.ndarray:
    """The maximum over keypoint heatmaps (or one ``channel``), colour-mapped and blended on the image.

    Args:
        rgb: ``(H, W, 3) uint8``.
        heatmaps: ``(K + 1, Hm, Wm)`` network output (background channel last).
        A_in_img: 2x3 affine from image pixels to network-input pixels (the maps are at ``stride`` of it).
    """
    import cv2

    h, w = rgb.shape[:2]
    maps = heatmaps[:-1] if channel is None else heatmaps[channel : channel + 1]
    m = np.clip(maps.max(axis=0), 0, 1)  # (Hm, Wm)
    A_map_img = compose(invert(cell_to_px_affine(stride)), A_in_img)  # image pixel -> map cell
    up = cv2.warpAffine(m.astype(np.float32), A_map_img, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    colour = cv2.applyColorMap((up * 255).astype(np.uint8), cv2.COLORMAP_JET)[:, :, ::-1]
    weight = (alpha * up)[:, :, None]
    return (rgb * (1 - weight) + colour * weight).astype(np.uint8)


def draw_skeleton(rgb: np.ndarray, uv_px: np.ndarray, edges: np.ndarray, colour: Sequence[int], *,
                  radius: int = 4, thickness: int = 2) -> np.ndarray:
    """Keypoints ``(K, 2)`` (NaN = missing) in the instance's ``colour`` and their edges, each in its edge
    colour (``edge_colours``), on a copy of the image."""
    import cv2

    out = np.ascontiguousarray(rgb.copy())
    ok = np.isfinite(uv_px).all(axis=1)
    pts = np.where(ok[:, None], uv_px, 0).round().astype(int)
    edges = np.asarray(edges).reshape(-1, 2)
    for (a, b), c in zip(edges, edge_colours(len(edges))):
        if ok[a] and ok[b]:
            cv2.line(out, tuple(pts[a]), tuple(pts[b]), c, thickness, cv2.LINE_AA)
    for k in np.flatnonzero(ok):
        cv2.circle(out, tuple(pts[k]), radius, tuple(int(c) for c in colour), -1, cv2.LINE_AA)
        cv2.putText(out, str(k), tuple(pts[k] + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def draw_pose(rgb: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray, vertices_mm: np.ndarray,
              colour: Sequence[int], *, dashed: bool = False, axes: bool = True) -> np.ndarray:
    """The model's 3D bounding box (and its axes) under a pose, on a copy of the image."""
    import cv2

    out = np.ascontiguousarray(rgb.copy())
    corners = box_corners(vertices_mm.min(axis=0), vertices_mm.max(axis=0)) @ R.T + t  # (8, 3) camera frame
    if (corners[:, 2] <= 1).any():
        return out
    uv = project_cam(corners, K).round().astype(int)
    col = tuple(int(c) for c in colour)
    for a, b in BOX_EDGES:
        p, q = uv[a], uv[b]
        if dashed:
            n = max(2, int(np.hypot(*(q - p)) // 8))
            for i in range(0, n, 2):
                s, e = p + (q - p) * i / n, p + (q - p) * min(i + 1, n) / n
                cv2.line(out, tuple(s.astype(int)), tuple(e.astype(int)), col, 1, cv2.LINE_AA)
        else:
            cv2.line(out, tuple(p), tuple(q), col, 2, cv2.LINE_AA)
    if axes:
        size = 0.5 * float(np.ptp(vertices_mm, axis=0).min())
        origin = np.array([0.0, 0, 0])
        for i, c in enumerate(AXIS_COLOURS):
            ends = np.stack([origin, np.eye(3)[i] * size]) @ R.T + t
            p = project_cam(ends, K).round().astype(int)
            cv2.line(out, tuple(p[0]), tuple(p[1]), c, 1 if dashed else 2, cv2.LINE_AA)
    return out


def prediction_overlay(rgb: np.ndarray, K: np.ndarray, instances: Sequence, objects: Sequence, *,
                       heatmaps: np.ndarray | None = None, A_in_img: np.ndarray | None = None,
                       stride: int | None = None,
                       ground_truth: Sequence = (), vertices_mm: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """One picture of a frame's result: heatmaps (if given) beneath, each instance's skeleton and pose
    in its own colour (skeleton edges in their edge colours), and the ground-truth poses as dashed white boxes. ``heatmaps`` need ``A_in_img`` and
    the network's ``stride``."""
    out = rgb
    if heatmaps is not None:
        if A_in_img is None or stride is None:
            raise ValueError("heatmaps need A_in_img and stride (the network's output stride)")
        out = heatmap_overlay(out, heatmaps, A_in_img, stride=stride)
    by_id = {o.obj_id: o for o in objects}
    vertices_mm = vertices_mm or {}
    for gt in ground_truth:
        if gt.obj_id in vertices_mm:
            out = draw_pose(out, gt.R_cam_obj, gt.t_cam_obj_mm, K, vertices_mm[gt.obj_id], GT_COLOUR, dashed=True)
    for n, inst in enumerate(instances):
        colour = PALETTE[n % len(PALETTE)]
        out = draw_skeleton(out, inst.uv_px, by_id[inst.obj_id].edges, colour)
        if inst.has_pose and inst.obj_id in vertices_mm:
            out = draw_pose(out, inst.R_cam_obj, inst.t_cam_obj_mm, K, vertices_mm[inst.obj_id], colour)
    return out
