"""Benchmark of the CPU decoding stage (peaks, grouping, PnP) on synthetic maps, and the small map maker it
and the decoder tests use.

The maps follow the label conventions (Gaussian blobs with sigma 7 input px cut at exp(-4.6052), max over
instances; PAF unit vectors on cells within one cell of each segment, averaged where they overlap) but are written
here independently of ``labels.py``, so that the decoder is tested against its own idea of the labels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from kppaf_core.geometry import project

if TYPE_CHECKING:
    from kppaf_core.cli.bench import BenchEntry

# The paper's graph for 8 keypoints: upper polygon 0-1-2-3, lower polygon 4-5-6-7, verticals i - i+4.
PAPER_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                        [0, 4], [1, 5], [2, 6], [3, 7]], dtype=np.int64)


def synthetic_maps(
    instances_uv_px: Sequence[np.ndarray],
    edges: np.ndarray,
    map_hw: tuple[int, int],
    *,
    stride: int = 8,
    sigma_px: float = 7.0,
    paf_halfwidth_cells: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Heatmaps and PAFs for keypoints known in input pixels.

    Args:
        instances_uv_px: per instance ``(K, 2)`` keypoints in input pixels, NaN where absent (no blob, and no
            PAF on its edges).
        edges: ``(E, 2)`` keypoint pairs.
        map_hw: ``(Hm, Wm)`` map size.

    Returns:
        ``heatmaps (K, Hm, Wm) float32`` (no background channel) and ``pafs (2E, Hm, Wm) float32``.
    """
    hm, wm = map_hw
    k = len(instances_uv_px[0]) if len(instances_uv_px) else int(np.max(edges)) + 1
    xs = np.arange(wm) * stride + stride / 2 - 0.5  # (Wm,) cell centres in px
    ys = np.arange(hm) * stride + stride / 2 - 0.5  # (Hm,)
    gx, gy = np.meshgrid(xs, ys)  # (Hm, Wm)
    heat = np.zeros((k, hm, wm), np.float32)
    paf_sum = np.zeros((len(edges), 2, hm, wm), np.float64)
    paf_count = np.zeros((len(edges), hm, wm), np.float64)
    for uv in instances_uv_px:
        uv = np.asarray(uv, dtype=np.float64)
        for kk in range(k):
            if not np.all(np.isfinite(uv[kk])):
                continue
            expo = ((gx - uv[kk, 0]) ** 2 + (gy - uv[kk, 1]) ** 2) / (2 * sigma_px ** 2)
            blob = np.where(expo > 4.6052, 0.0, np.exp(-expo))
            np.maximum(heat[kk], blob, out=heat[kk])
        for e, (a, b) in enumerate(np.asarray(edges).tolist()):
            pa, pb = uv[a], uv[b]
            if not (np.all(np.isfinite(pa)) and np.all(np.isfinite(pb))):
                continue
            d = pb - pa
            length = float(np.hypot(*d))
            if length < 1e-9:
                continue
            u = d / length
            rx, ry = gx - pa[0], gy - pa[1]
            along = np.clip(rx * u[0] + ry * u[1], 0.0, length)
            dist = np.hypot(rx - along * u[0], ry - along * u[1])  # to the segment, end caps included
            on = dist <= paf_halfwidth_cells * stride
            paf_sum[e, 0][on] += u[0]
            paf_sum[e, 1][on] += u[1]
            paf_count[e][on] += 1
    pafs = paf_sum / np.maximum(paf_count, 1)[:, None]  # (E, 2, Hm, Wm)
    return heat, pafs.reshape(2 * len(edges), hm, wm).astype(np.float32)


def box_keypoints_mm(size_mm: tuple[float, float, float] = (120.0, 80.0, 60.0)) -> np.ndarray:
    """``(8, 3)`` corners of a box centred on the origin: upper face 0-1-2-3 (z > 0), lower 4-7 below them."""
    x, y, z = (s / 2 for s in size_mm)
    upper = [[-x, -y, z], [x, -y, z], [x, y, z], [-x, y, z]]
    lower = [[px, py, -z] for px, py, _ in upper]
    return np.array(upper + lower, dtype=np.float64)


def rotation(rotvec: Sequence[float]) -> np.ndarray:
    """``(3,)`` axis-angle -> ``(3, 3)`` rotation (Rodrigues)."""
    r = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def noisy_scene(seed: int = 0, *, num_spurious: int = 4, noise: float = 0.01):
    """One instance of the 8-keypoint box on 60x80 maps (640x480 input) with a little map noise and a few
    spurious blobs. Returns ``heatmaps, pafs, K, pts_obj_mm, R_true, t_true_mm``."""
    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0, 319.5], [0, 600, 239.5], [0, 0, 1]])
    pts = box_keypoints_mm()
    R = rotation([0.5, -0.4, 0.3])
    t = np.array([15.0, -10.0, 650.0])
    uv = project(pts, R, t, K)[0]
    heat, pafs = synthetic_maps([uv], PAPER_EDGES, (60, 80))
    gy, gx = np.indices((60, 80))  # cells
    for _ in range(num_spurious):
        c = rng.integers(len(heat))
        cx, cy = rng.uniform(0, 80), rng.uniform(0, 60)
        heat[c] = np.maximum(heat[c], 0.3 * np.exp(-((gx - cx) ** 2 + (gy - cy) ** 2) / 2))
    heat += rng.normal(0, noise, heat.shape).astype(np.float32)
    pafs += rng.normal(0, noise, pafs.shape).astype(np.float32)
    return heat, pafs, K, pts, R, t


def bench_decode(quick: bool = False) -> "BenchEntry":
    """find_peaks + group + solve_instances(keep="best") for one instance on 60x80 maps (target: at most
    1 ms on one core), against the same stage with the plain reference peak finder and grouping."""
    from kppaf_core.cli.bench import BenchEntry, median_ms
    from kppaf_core.inference.grouping import group
    from kppaf_core.inference.peaks import find_peaks
    from kppaf_core.reference import find_peaks_reference, group_reference
    from kppaf_core.inference.pnp import solve_instances

    heat, pafs, K, pts, R_true, t_true = noisy_scene(0)

    def fast():
        inst = group(find_peaks(heat), pafs, PAPER_EDGES, 8, image_hw=(480, 640))
        return solve_instances(inst, pts, K, keep="best")

    def plain():
        inst = group_reference(find_peaks_reference(heat), pafs, PAPER_EDGES, 8, image_hw=(480, 640))
        return solve_instances(inst, pts, K, keep="best")

    a, b = fast(), plain()
    if len(a) != 1 or len(b) != 1:
        raise AssertionError(f"decoders found {len(a)} and {len(b)} poses on the benchmark maps, expected 1")
    (_, pa), (_, pb) = a[0], b[0]
    if not (np.allclose(pa.T_cam_obj, pb.T_cam_obj, atol=1e-6) and np.abs(pa.t_cam_obj_mm - t_true).max() < 5):
        raise AssertionError("the fast and reference decoders disagree (or miss the pose) on the benchmark maps")
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # threadpoolctl does not reach OpenCV's own pool
    try:
        # Alternate the two in rounds, so that a change of load on a shared machine hits both alike.
        values, bases = [], []
        for _ in range(2 if quick else 5):
            values.append(median_ms(fast, 20 if quick else 100))
            bases.append(median_ms(plain, 2 if quick else 3))
        value, base = float(np.median(values)), float(np.median(bases))
    finally:
        cv2.setNumThreads(threads)
    return BenchEntry("decode_pnp_1inst_60x80", value, "ms", 1.0, "find_peaks_reference+group_reference+pnp",
                      base, base / value)
