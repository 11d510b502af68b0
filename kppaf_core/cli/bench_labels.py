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


def many_objects_input(seed: int = 0, *, num_present: int = 9) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``render_labels_multi``'s input for a ``bench_decode.many_objects_frame``: 21 classes of 8 keypoints and
    12 edges, ``num_present`` of them seen once each (all keypoints visible), the others with no instance."""
    from kppaf_core.cli.bench_decode import many_objects_frame

    objects, _, _, uv, _ = many_objects_frame(seed, num_present=num_present)
    none = (np.zeros((0, 8, 2)), np.zeros((0, 8), bool))
    return [(uv[o][None], np.ones((1, 8), bool), obj.edges) if o in uv else (*none, obj.edges)
            for o, obj in enumerate(objects)]


def render_per_class(per_class, *, image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: each class's ``render_labels`` on its own, stacked, with one background channel
    ``max(1 - max over all keypoint channels, 0)``, as ``render_labels_multi`` did before it drew all classes
    into one allocation."""
    from kppaf_core.learning.labels import render_labels

    maps = [render_labels(*c, image_hw=image_hw) for c in per_class]
    keypoints = np.concatenate([h[:-1] for h, _ in maps])  # (sum K, Hm, Wm)
    background = np.maximum(1.0 - keypoints.max(axis=0), 0.0)[None]
    return np.concatenate([keypoints, background]), np.concatenate([p for _, p in maps])


def bench_labels21(quick: bool = False) -> BenchEntry:
    """Milliseconds per label set of the 21-object model (169 heatmap and 504 PAF channels at 80 x 60) for a
    frame with 9 classes in view, one instance each (target: at most 1 ms, i.e. >= 1,000 frames per second),
    against the per-class ``render_labels`` stacked (``render_per_class``); the note gives 3 and 6 in view."""
    import cv2

    from kppaf_core.learning.labels import render_labels_multi

    cv2.setNumThreads(1)
    hw = (480, 640)
    rows = {}
    for n in (3, 6, 9):
        per_class = many_objects_input(0, num_present=n)
        ours = render_labels_multi(per_class, image_hw=hw)
        for got, want in zip(ours, render_per_class(per_class, image_hw=hw)):
            if not np.array_equal(got, want):
                raise AssertionError("render_labels_multi and the per-class labels disagree on the benchmark input")
        values, bases = [], []
        for _ in range(2 if quick else 5):  # alternated, so that a change of load hits both alike
            values.append(median_ms(lambda: render_labels_multi(per_class, image_hw=hw), 5 if quick else 40))
            bases.append(median_ms(lambda: render_per_class(per_class, image_hw=hw), 2 if quick else 10))
        rows[n] = float(np.median(values)), float(np.median(bases))
    value, base = rows[9]
    note = (f"9 of 21 classes in view; 3 in view {rows[3][0]:.2f} ms (per class {rows[3][1]:.2f} ms), 6 in view "
            f"{rows[6][0]:.2f} ms ({rows[6][1]:.2f} ms)")
    return BenchEntry("labels_21obj_9inst_640x480", value, "ms", 1.0, "render_labels_per_class_stacked", base,
                      base / value, note=note)
