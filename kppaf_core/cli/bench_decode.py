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


YCBV_NUM_OBJECTS = 21
# The YCB-V test camera (BOP ycbv camera_uw.json), 640 x 480.
YCBV_K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])


def many_objects_frame(seed: int = 0, *, num_present: int = 6):
    """A YCB-V-like frame: 21 box-shaped objects of 8 keypoints and the paper's 12 edges (each object a box of
    its own size, the same in every frame), ``num_present`` of them seen once each at random poses 600-900 mm
    from the YCB-V camera, all their keypoints in the 640x480 image.

    Returns:
        ``objects`` (21 ``ObjectSpec``, obj_id 1..21), ``K (3, 3)``, ``present`` (sorted object indices) and
        ``uv_px``: per present object index its ``(8, 2)`` keypoints in pixels, ``poses``: its ``(R, t_mm)``.
    """
    from kppaf_core.learning.dataset import ObjectSpec

    sizes = np.random.default_rng(21).uniform(50.0, 110.0, (YCBV_NUM_OBJECTS, 3))  # mm, fixed per object
    objects = [ObjectSpec(obj_id=o + 1, xyz_mm=box_keypoints_mm(tuple(sizes[o])), edges=PAPER_EDGES)
               for o in range(YCBV_NUM_OBJECTS)]
    rng = np.random.default_rng(seed)
    present = sorted(rng.choice(YCBV_NUM_OBJECTS, size=num_present, replace=False).tolist())
    uv_px, poses = {}, {}
    for o in present:
        while True:  # redraw until every keypoint lies well inside the image
            axis = rng.normal(size=3)
            R = rotation(axis / np.linalg.norm(axis) * rng.uniform(0.4, 0.9))
            t = np.array([rng.uniform(-200, 200), rng.uniform(-150, 150), rng.uniform(600, 900)])
            uv = project(objects[o].xyz_mm, R, t, YCBV_K)[0]
            if np.all((uv >= 16) & (uv <= [624, 464])):
                break
        uv_px[o], poses[o] = uv, (R, t)
    return objects, YCBV_K, present, uv_px, poses


def many_objects_maps(objects, uv_px: dict, *, seed: int = 0, noise: float = 0.01,
                      map_hw: tuple[int, int] = (60, 80)) -> tuple[np.ndarray, np.ndarray]:
    """The network output of a ``many_objects_frame``: every object's ``synthetic_maps`` of its instance (zero
    for an absent object), the background ``max(1 - max_k H_k, 0)``, and Gaussian noise of std ``noise`` on
    every channel (the absent objects' channels near zero, as a trained network's).

    Returns:
        ``heatmaps (sum K + 1, Hm, Wm) float32`` (169 channels for 21 objects) and ``pafs (sum 2E, Hm, Wm)``
        (504).
    """
    heat, pafs = [], []
    for o, obj in enumerate(objects):
        if o in uv_px:
            h, p = synthetic_maps([uv_px[o]], obj.edges, map_hw)
        else:
            h = np.zeros((obj.num_keypoints, *map_hw), np.float32)
            p = np.zeros((2 * len(obj.edges), *map_hw), np.float32)
        heat.append(h)
        pafs.append(p)
    kp = np.concatenate(heat)  # (sum K, Hm, Wm)
    heatmaps = np.concatenate([kp, np.maximum(1.0 - kp.max(axis=0), 0.0)[None]])  # (sum K + 1, Hm, Wm)
    pafs = np.concatenate(pafs)  # (sum 2E, Hm, Wm)
    rng = np.random.default_rng(seed)
    heatmaps += rng.normal(0, noise, heatmaps.shape).astype(np.float32)
    pafs += rng.normal(0, noise, pafs.shape).astype(np.float32)
    return heatmaps, pafs


def bench_decode(quick: bool = False) -> "BenchEntry":
    """find_peaks + group + solve_instances(keep="best") for one instance on 60x80 maps (target: at most
    0.5 ms on one core, warm), against the same stage with the plain reference peak finder and grouping."""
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
    return BenchEntry("decode_pnp_1inst_60x80", value, "ms", 0.5, "find_peaks_reference+group_reference+pnp",
                      base, base / value)


def decode_per_object(heatmaps: np.ndarray, pafs: np.ndarray, objects, K: np.ndarray, *,
                      input_hw: tuple[int, int], cfg) -> list:
    """A many-object model's maps decoded one object at a time through the one-object path, as
    ``predict.decode`` did before it took all objects in one pass: ``find_peaks``, ``group`` and
    ``solve_instances(keep="best")`` on each object's channels (keypoints left in network-input pixels).

    Returns:
        ``(obj_id, instance, pose)`` of each object that gave a pose, in channel order.
    """
    from kppaf_core.inference.grouping import group
    from kppaf_core.inference.peaks import find_peaks
    from kppaf_core.inference.pnp import solve_instances
    from kppaf_core.learning.dataset import channel_slices

    out = []
    for obj, (hs, ps) in zip(objects, channel_slices(objects)):
        insts = group(find_peaks(heatmaps[hs], cfg=cfg.peaks), pafs[ps], obj.edges, obj.num_keypoints,
                      cfg=cfg.group, image_hw=input_hw)
        out.extend((obj.obj_id, inst, res) for inst, res in solve_instances(insts, obj.xyz_mm, K, cfg=cfg.pnp,
                                                                              keep="best"))
    return out


def _check_many(found: list, per_object: list, present: list[int], poses: dict) -> None:
    """``decode``'s instances must be the per-object loop's, and each object in view found near its pose."""
    if [i.obj_id - 1 for i in found] != present or [o - 1 for o, _, _ in per_object] != present:
        raise AssertionError(f"objects {present} in view, decode found {[i.obj_id - 1 for i in found]}, the "
                             f"per-object loop {[o - 1 for o, _, _ in per_object]}")
    for inst, (_, ref, res), o in zip(found, per_object, present):
        same = (np.array_equal(inst.uv_px, ref.uv_px, equal_nan=True) and inst.R_cam_obj is not None
                and np.array_equal(inst.R_cam_obj, res.R_cam_obj)
                and np.array_equal(inst.t_cam_obj_mm, res.t_cam_obj_mm))
        if not same or np.abs(inst.t_cam_obj_mm - poses[o][1]).max() > 10.0:
            raise AssertionError(f"object {o}: decode and the per-object loop disagree, or miss the pose")


def bench_decode21(quick: bool = False) -> "BenchEntry":
    """``predict.decode`` of a YCB-V-like frame for the 21-object model (169 heatmap and 504 PAF channels at
    60x80) with 9 objects in view, one instance each, keep="best" (target: at most 5 ms on one core), against
    the per-object loop over the one-object path on the same maps (``decode_per_object``); the note gives 3
    and 6 objects in view and the two stages."""
    import cv2

    from kppaf_core.cli.bench import BenchEntry, median_ms
    from kppaf_core.config import DecodeConfig
    from kppaf_core.inference.predict import decode

    cfg = DecodeConfig(keep="best")
    identity = np.array([[1.0, 0, 0], [0, 1, 0]])
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # threadpoolctl does not reach OpenCV's own pool
    try:
        rows = {}
        for n in (3, 6, 9):
            objects, K, present, uv, poses = many_objects_frame(0, num_present=n)
            heat, pafs = many_objects_maps(objects, uv)
            stages = []

            def fast():
                found, t = decode(heat, pafs, objects, K, A_in_img=identity, input_hw=(480, 640), cfg=cfg)
                stages.append((t["peaks_grouping"], t["pnp"]))
                return found

            def plain():
                return decode_per_object(heat, pafs, objects, K, input_hw=(480, 640), cfg=cfg)

            _check_many(fast(), plain(), present, poses)
            values, bases = [], []
            for _ in range(2 if quick else 5):  # alternated, so that a change of load hits both alike
                values.append(median_ms(fast, 3 if quick else 30))
                bases.append(median_ms(plain, 2 if quick else 10))
            rows[n] = float(np.median(values)), float(np.median(bases)), np.median(stages, axis=0)
    finally:
        cv2.setNumThreads(threads)
    value, base, (t_group, t_pnp) = rows[9]
    note = (f"9 of 21 objects in view: peaks+grouping {t_group:.2f} ms, PnP {t_pnp:.2f} ms; 3 in view "
            f"{rows[3][0]:.2f} ms (per-object loop {rows[3][1]:.2f} ms), 6 in view {rows[6][0]:.2f} ms "
            f"({rows[6][1]:.2f} ms)")
    return BenchEntry("decode_pnp_21obj_9inst_60x80", value, "ms", 5.0, "per_object_decode_loop", base,
                      base / value, note=note)
