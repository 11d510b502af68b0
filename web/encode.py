"""Images the page loads: network maps as small PNGs at map resolution, thumbnails, re-encoded frames.

Pure functions, arrays in and bytes out. The page decodes the map PNGs itself (``web/static/js/``), so the
encodings below are part of the API: ``/heatmap`` is value x 255 grey, ``/paf`` is R = 128 + 127 vx,
G = 128 + 127 vy, B = the edge's index (the page colours arrows by edge; |v| follows from R and G).
"""

from __future__ import annotations

import numpy as np

from kppaf_web.errors import NotFound

THUMB_WIDTH = 160


def _png(img: np.ndarray) -> bytes:
    import cv2

    return cv2.imencode(".png", img)[1].tobytes()


def rgb_png(rgb: np.ndarray) -> bytes:
    """``(H, W, 3) uint8`` RGB -> PNG bytes."""
    return _png(np.ascontiguousarray(rgb[:, :, ::-1]))


def thumbnail_jpeg(rgb: np.ndarray, width: int = THUMB_WIDTH) -> bytes:
    """``(H, W, 3) uint8`` RGB -> a JPEG ``width`` pixels wide (aspect kept)."""
    import cv2

    h, w = rgb.shape[:2]
    small = cv2.resize(rgb, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    return cv2.imencode(".jpg", small[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()


def heatmap_png(heatmaps: np.ndarray, keypoint: int | None = None, *, obj_id: int) -> bytes:
    """One keypoint's heatmap, or the maximum over them: an 8-bit grey PNG, value x 255 clipped to [0, 1].

    Args:
        heatmaps: ``(K, Hm, Wm)`` one object's keypoint heatmaps (no background channel).
        keypoint: index in ``0..K-1``; None: the maximum over all. Out of range: ``NotFound``.
        obj_id: the object's id, for the error message.
    Returns:
        PNG bytes of an ``(Hm, Wm)`` image.
    """
    hm = heatmaps
    if keypoint is not None:
        if not 0 <= keypoint < hm.shape[0]:
            raise NotFound(f"obj_id {obj_id} has keypoints 0..{hm.shape[0] - 1}, not {keypoint}")
        hm = hm[keypoint : keypoint + 1]
    img = np.clip(hm.max(axis=0), 0.0, 1.0)  # (Hm, Wm)
    return _png(np.round(img * 255).astype(np.uint8))


def paf_png(pafs: np.ndarray, edge: int | None = None, *, obj_id: int) -> bytes:
    """One edge's PAF, or per cell the edge vector of largest magnitude: an RGB PNG with
    R = 128 + 127 vx, G = 128 + 127 vy (vx, vy clipped to [-1, 1]) and B = the index of the edge shown
    (per cell the strongest one's when no ``edge`` is given; modulo 256), so that the page colours each arrow
    by its edge.

    Args:
        pafs: ``(2E, Hm, Wm)`` one object's PAFs, x then y channel per edge.
        edge: index in ``0..E-1``; None: the strongest edge per cell. Out of range: ``NotFound``.
        obj_id: the object's id, for the error message.
    Returns:
        PNG bytes of an ``(Hm, Wm, 3)`` image.
    """
    n_edges = pafs.shape[0] // 2
    pf = pafs.reshape(n_edges, 2, *pafs.shape[1:])  # (E, 2, Hm, Wm)
    if edge is not None:
        if not 0 <= edge < n_edges:
            raise NotFound(f"obj_id {obj_id} has edges 0..{n_edges - 1}, not {edge}")
        v = pf[edge]  # (2, Hm, Wm)
        index = np.full(v.shape[1:], edge)
    else:
        mag = np.hypot(pf[:, 0], pf[:, 1])  # (E, Hm, Wm)
        best = mag.argmax(axis=0)  # (Hm, Wm)
        v = np.take_along_axis(pf, best[None, None], axis=0)[0]  # (2, Hm, Wm)
        index = best
    v = np.clip(v, -1.0, 1.0)
    rgb = np.stack([128 + 127 * v[0], 128 + 127 * v[1], index % 256], axis=-1)  # (Hm, Wm, 3)
    return rgb_png(np.round(rgb).astype(np.uint8))
