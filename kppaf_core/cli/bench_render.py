"""Benchmark of the CPU renderer: one 640 x 480 frame of three ~16k-face meshes (the YCB-V camera, fx = fy = 572),
colour + depth + masks, against the straightforward trimesh recipe on the same scene.

The baseline, ``trimesh_fullframe_rebuild``, is what one writes first with trimesh: per frame, copy each mesh
into the camera frame (so ``mesh.ray`` builds a new Embree BVH), cast all 640 x 480 pixel rays at it with
``intersects_location(multiple_hits=False)`` and keep the nearest hit per pixel (depth only, no colour, so it
is favoured). trimesh's pure-numpy ``ray_triangle`` intersector is not used as the baseline: it needs about
0.25 ms per ray on these meshes, i.e. tens of seconds per frame.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable

import numpy as np

from kppaf_core.cli.bench import BenchEntry, median_ms

_K_572 = np.array([[572.0, 0.0, 320.0], [0.0, 572.0, 240.0], [0.0, 0.0, 1.0]])
_HW = (480, 640)
_YCB = Path(__file__).resolve().parents[3] / "shared" / "ycb_models"
_YCB_NAMES = ("002_master_chef_can", "004_sugar_box", "010_potted_meat_can")
_DEMO = Path(__file__).resolve().parents[2] / "keypoint_sets" / "meshes"


def _demo_mesh_16k(path: Path) -> "trimesh.Trimesh":  # noqa: F821
    from kppaf_core.objects.mesh import load_mesh

    mesh = load_mesh(path).mesh
    while len(mesh.faces) < 10_000:
        mesh = mesh.subdivide()
    return mesh


def bench_scene() -> tuple[str, list, list]:
    """``(label, meshes, poses)``: three meshes (YCB if ../shared/ycb_models exists, else subdivided demo
    meshes) at z = 360..400 mm, together covering about a quarter of the image."""
    from scipy.spatial.transform import Rotation

    from kppaf_core.objects.mesh import load_mesh

    if all((_YCB / n / "textured.obj").is_file() for n in _YCB_NAMES):
        label = "ycb3"
        meshes = [load_mesh(_YCB / n / "textured.obj").mesh for n in _YCB_NAMES]
    else:
        label = "demo3_subdivided"
        meshes = [_demo_mesh_16k(_DEMO / p) for p in ("box/box.obj", "can/can.obj", "bowl/bowl.ply")]
    eulers = [(100, 10, 20), (80, -20, 100), (120, 15, 200)]
    ts = [(-140.0, 20.0, 380.0), (10.0, -10.0, 360.0), (150.0, 30.0, 400.0)]
    poses = [(Rotation.from_euler("xyz", e, degrees=True).as_matrix(), np.array(t)) for e, t in zip(eulers, ts)]
    return label, meshes, poses


def baseline_depth(meshes: list, poses: list, K: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """``(H, W) float32`` depth by the straightforward trimesh recipe (see the module docstring)."""
    import trimesh

    h, w = image_hw
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    dirs = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], axis=1) @ np.linalg.inv(K).T  # (H*W, 3)
    origins = np.zeros_like(dirs)
    zbuf = np.full(h * w, np.inf)
    for mesh, (R, t) in zip(meshes, poses):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        posed = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        posed.apply_transform(T)
        loc, ray, _tri = posed.ray.intersects_location(origins, dirs, multiple_hits=False)
        np.minimum.at(zbuf, ray, loc[:, 2])
    return np.where(np.isfinite(zbuf), zbuf, 0).astype(np.float32).reshape(h, w)


def bench_render(quick: bool = False) -> BenchEntry:
    """Milliseconds per 640 x 480 frame of three ~16k-face meshes (target: at most 500 ms on one core)."""
    from kppaf_core.data.render import Light, RenderModel, render

    label, meshes, poses = bench_scene()
    models = [RenderModel.from_mesh(m) for m in meshes]
    items = [(m, R, t) for m, (R, t) in zip(models, poses)]
    light = Light(direction_cam=(0.3, 0.4, 1.0))
    ours = render(items, _K_572, _HW, light=light)
    base = baseline_depth(meshes, poses, _K_572, _HW)
    # Both must see the same scene: the same silhouettes (but for a few grazing pixels) and depths.
    both = (ours.depth_mm > 0) & (base > 0)
    differ = int(((ours.depth_mm > 0) != (base > 0)).sum())
    if differ > 20 or both.sum() < 0.15 * base.size or np.abs(ours.depth_mm[both] - base[both]).max() > 0.05:
        raise AssertionError("render and the trimesh baseline disagree on the benchmark scene")
    repeats = 3 if quick else 11
    value = median_ms(lambda: render(items, _K_572, _HW, light=light), repeats)
    base_ms = median_ms(lambda: baseline_depth(meshes, poses, _K_572, _HW), 1 if quick else 3)
    return BenchEntry(f"render_640x480_{label}", value, "ms", 500.0, "trimesh_fullframe_rebuild", base_ms,
                      base_ms / value)


def _cpu_ms_per_frame(draw: Callable[[int], object], frames: range) -> float:
    """Median CPU milliseconds (this process's, not wall-clock) of ``draw(i)`` over ``frames``."""
    draw(frames[0])  # warm up lazy imports
    times = []
    for i in frames:
        t0 = time.process_time()
        draw(i)
        times.append(time.process_time() - t0)
    return float(np.median(times) * 1e3)


def _table_config() -> "SynthConfig":  # noqa: F821
    """The table-top settings both synth entries time (kppaf synth --render.scene table --render.shadows ...)."""
    from kppaf_core.config import SynthConfig

    return SynthConfig(scene="table", shadows=True, specular=(0.0, 0.5), white_balance=0.1,
                       motion_blur_fraction=0.15, jpeg_fraction=0.5)


def bench_synth_table(quick: bool = False) -> BenchEntry:
    """CPU milliseconds per 640 x 480 synthetic frame of the table-top scene (resting objects, table and
    floor, shadows, highlights, camera effects: ``kppaf synth --render.scene table --render.shadows ...``)
    against the Lambert floating-object frame of the default ``kppaf synth`` in the same run (its
    ``ratio`` below 1 is what the realism costs). Frames per CPU-second are 1000 / value. The demo objects."""
    from kppaf_core.config import SynthConfig
    from kppaf_core.data import synth

    sets = [_DEMO.parent / f"{n}.json" for n in ("box", "can", "bowl")]
    targets = synth._load_targets(sets)
    pool = synth._distractor_pool()
    lambert = SynthConfig()
    table = _table_config()
    kit = synth._table_kit(table, targets, pool)
    frames = range(4 if quick else 16)
    value = _cpu_ms_per_frame(lambda i: synth._draw_frame(i, 0, table, targets, pool, [], kit), frames)
    base = _cpu_ms_per_frame(lambda i: synth._draw_frame(i, 0, lambert, targets, pool, []), frames)
    return BenchEntry("synth_table_frame_640x480", value, "ms", None, "synth_floating_lambert_frame", base,
                      base / value)


def bench_synth_mitsuba(quick: bool = False, spp: int | None = None) -> BenchEntry:
    """CPU milliseconds per 640 x 480 table-top frame path-traced by Mitsuba (``kppaf synth --render.engine
    mitsuba``, the default ``render.spp`` and bounces) against the ray caster's table frame of the same scenes
    (the same settings otherwise) in the same run: ``ratio`` is how many times cheaper the ray caster's frame
    is, inverted (below 1). CPU time of the whole process, all of Dr.Jit's threads counted. The demo objects."""
    from kppaf_core.data import synth

    sets = [_DEMO.parent / f"{n}.json" for n in ("box", "can", "bowl")]
    targets = synth._load_targets(sets)
    pool = synth._distractor_pool()
    table = _table_config()
    mitsuba = dataclasses.replace(table, engine="mitsuba", **({} if spp is None else {"spp": spp}))
    kit_m = synth._table_kit(mitsuba, targets, pool)
    kit_e = synth._table_kit(table, targets, pool)
    frames = range(2 if quick else 6)
    value = _cpu_ms_per_frame(lambda i: synth._draw_frame(i, 0, mitsuba, targets, pool, [], kit_m), frames)
    base = _cpu_ms_per_frame(lambda i: synth._draw_frame(i, 0, table, targets, pool, [], kit_e), frames)
    return BenchEntry(f"synth_mitsuba_frame_640x480_{mitsuba.spp}spp", value, "ms", None,
                      "synth_table_frame_640x480", base, base / value,
                      note=f"Mitsuba {mitsuba.spp} spp, {mitsuba.bounces} bounces: {value / 1e3:.1f} CPU-s a frame, "
                           f"{3.6e6 / value:.0f} frames per CPU-hour; the ray caster's: {base / 1e3:.2f} CPU-s")


def bench_synth(quick: bool = False) -> list[BenchEntry]:
    """The table frame against the floating one, and Mitsuba's frame against the table frame (when Mitsuba
    is installed: ``pip install 'kppaf[render]'``)."""
    from kppaf_core.data import mitsuba_engine

    entries = [bench_synth_table(quick)]
    try:
        mitsuba_engine.mitsuba()
    except mitsuba_engine.MitsubaUnavailable as e:
        print(f"synth_mitsuba: skipped, {e}")
        return entries
    return entries + [bench_synth_mitsuba(quick)]
