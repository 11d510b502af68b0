"""Benchmark of label rendering: one label set (9 heatmap + 24 PAF channels at 80 x 60) for one instance of a
box seen by the YCB-V camera, against the per-cell reference on the same input."""

from __future__ import annotations

import numpy as np

from kppaf_core.cli.bench import BenchEntry, median_ms

# The YCB-V test camera (BOP ycbv camera_uw.json), 640 x 480.
_K_YCBV = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
# The paper's graph on a box's corners: upper polygon, lower polygon, verticals.
_RING_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                        [0, 4], [1, 5], [2, 6], [3, 7]])


def bench_input() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``uv_px (1, 8, 2)``, ``visible (1, 8)``, ``edges (12, 2)``: a 100 x 80 x 60 mm box at 700 mm."""
    from scipy.spatial.transform import Rotation

    from kppaf_core.geometry import project

    corners = np.array([[x, y, z] for z in (30, -30) for x, y in ((50, 40), (-50, 40), (-50, -40), (50, -40))],
                       dtype=np.float64)
    R = Rotation.from_euler("xyz", [25, -35, 10], degrees=True).as_matrix()
    uv, z = project(corners, R[None], np.array([[20.0, -15.0, 700.0]]), _K_YCBV)
    return uv, z > 0, _RING_EDGES


def bench_labels(quick: bool = False) -> BenchEntry:
    """Milliseconds per label set at 640 x 480 (target: at most 1 ms, i.e. >= 1,000 label sets per second)."""
    import cv2

    from kppaf_core.learning.labels import render_labels
    from kppaf_core.reference import render_labels_reference

    cv2.setNumThreads(1)
    uv, visible, edges = bench_input()
    hw = (480, 640)
    ours = render_labels(uv, visible, edges, image_hw=hw)
    ref = render_labels_reference(uv, visible, edges, image_hw=hw)
    for got, want in zip(ours, ref):
        if not np.allclose(got, want, atol=1e-5):
            raise AssertionError("render_labels and its reference disagree on the benchmark input")
    repeats = 21 if quick else 201
    value = median_ms(lambda: render_labels(uv, visible, edges, image_hw=hw), repeats)
    base = median_ms(lambda: render_labels_reference(uv, visible, edges, image_hw=hw), 1 if quick else 5)
    return BenchEntry("labels_640x480_1inst", value, "ms", 1.0, "render_labels_reference", base, base / value)
