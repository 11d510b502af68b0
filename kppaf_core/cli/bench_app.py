"""Benchmark of the authoring app: a click on a 100k-face mesh until its keypoint is drawn, on the server.

The figure is what the server spends on one click event: the ray cast against the full mesh, the state
update and the scene nodes sent to the browser (sphere, label, panels), measured on a real viser server
(no browser attached: the browser's share is not the server's). The baseline is the same click with
trimesh's pure-numpy ray intersector (``trimesh.ray.ray_triangle``) in place of Embree, in the same run.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry

FACES = 100_000
SHARED_CAN = Path(__file__).resolve().parents[3] / "shared" / "ycb_models" / "002_master_chef_can" / "textured.obj"


def mesh_100k() -> "trimesh.Trimesh":  # noqa: F821
    """About 100,000 faces: the YCB master chef can subdivided (when ../shared is there), else a sphere."""
    import trimesh

    from kppaf_core.objects.mesh import load_mesh

    if SHARED_CAN.is_file():
        src = load_mesh(SHARED_CAN).mesh
        mesh = trimesh.Trimesh(vertices=np.asarray(src.vertices), faces=np.asarray(src.faces), process=False)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=5, radius=60.0)
    while len(mesh.faces) * 4 <= FACES:
        mesh = mesh.subdivide()
    # Split just enough faces in four to reach the count (each split adds 3 faces).
    extra = (FACES - len(mesh.faces)) // 3
    if extra > 0:
        mesh = mesh.subdivide(face_index=np.arange(extra))
    return mesh


class _TrianglePicker:
    """The baseline: trimesh's non-Embree intersector on the same full mesh."""

    def __init__(self, mesh):
        from trimesh.ray.ray_triangle import RayMeshIntersector

        self.mesh = mesh
        self.rays = RayMeshIntersector(mesh)

    def pick(self, origin_world, dir_world, T_world_obj):
        from kppaf_app.picking import Hit, _ray_to_object
        from kppaf_core.objects.mesh import barycentric

        o, d, scale = _ray_to_object(origin_world, dir_world, T_world_obj)
        loc, _, tri = self.rays.intersects_location(o[None], d[None], multiple_hits=False)
        if len(loc) == 0:
            return None
        xyz, face = loc[0], int(tri[0])
        dist = float(np.linalg.norm(xyz - o) / np.linalg.norm(d))
        return Hit(xyz_obj=xyz, face=face, barycentric=barycentric(self.mesh, xyz[None], np.array([face]))[0],
                   distance=dist)


def bench_click(quick: bool = False) -> BenchEntry:
    """Click to keypoint drawn, server side, 100k-face mesh (target: at most 50 ms)."""
    from kppaf_app.server import start
    from kppaf_core.objects.mesh import sample_surface

    mesh = mesh_100k()
    with tempfile.TemporaryDirectory(prefix="kppaf-bench-click-") as tmp:
        path = Path(tmp) / "mesh_100k.ply"
        mesh.export(path)
        app = start(path, port=0, units="mm")
        try:
            full = app.loaded.mesh
            assert len(full.faces) == len(mesh.faces)
            T = app.T_world_obj()
            eye = np.asarray(app.server.initial_camera.position, dtype=np.float64)
            targets_obj, _ = sample_surface(full, 200, seed=1)
            targets = targets_obj @ T[:3, :3].T + T[:3, 3]
            embree = app.mesh.picker
            baseline = _TrianglePicker(full)
            # Two implementations must agree on where a click lands.
            for p in targets[:5]:
                a, b = embree.pick(eye, p - eye, T), baseline.pick(eye, p - eye, T)
                if (a is None) != (b is None) or (a is not None and np.linalg.norm(a.xyz_obj - b.xyz_obj) > 1e-3):
                    raise AssertionError("Embree and trimesh's ray_triangle disagree on a click")

            def click_times(n: int) -> list[float]:
                times = []
                for p in targets[:n]:
                    t0 = time.perf_counter()
                    msg = app.handle_click(eye, p - eye)
                    times.append(time.perf_counter() - t0)
                    if msg.startswith("added"):
                        app.state.undo()  # untimed: every click meets the same, empty set
                return times

            n = 10 if quick else 40
            click_times(3)  # warm up
            value = float(np.median(click_times(n)) * 1e3)
            app.mesh.picker = baseline
            click_times(1)  # builds the baseline's own acceleration structure, untimed
            base = float(np.median(click_times(max(3, n // 4))) * 1e3)
        finally:
            app.stop()
    return BenchEntry(f"click_to_keypoint_{round(len(mesh.faces) / 1000)}k_faces", value, "ms", 50.0,
                      "trimesh_ray_triangle_pick", base, base / value)


SHARED_SUGAR = Path(__file__).resolve().parents[3] / "shared" / "ycb_models" / "004_sugar_box" / "textured.obj"
REPO_BOX = Path(__file__).resolve().parents[2] / "keypoint_sets" / "meshes" / "box" / "box.obj"

# A child that starts the app as the baseline did (texture loaded and sent as it is, no background
# analyses) or as it does now, says "ready" with its phases, and stops.
_START_CHILD = """
import json, sys
from kppaf_app.server import start
app = start(sys.argv[1], port=0, background=sys.argv[2] == "new", display_texture_px=None if sys.argv[2] == "old" else 2048)
print("ready " + json.dumps(app.startup_s), flush=True)
app.analyses.wait(60)
print("done " + json.dumps(app.analyses.timings), flush=True)
app.stop()
"""


def _until(cmd: list[str], prefix: str, then: str | None = None) -> tuple[float, str, str]:
    """Seconds from spawning ``cmd`` to its first stdout line starting with ``prefix``; that line, and the
    first one starting with ``then`` (waited for untimed)."""
    import os
    import signal
    import subprocess

    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        line, later = "", ""
        for out in p.stdout:
            if out.startswith(prefix):
                line = out
                break
        dt = time.perf_counter() - t0
        if not line:
            raise RuntimeError(f"{' '.join(cmd)} ended without printing {prefix!r}")
        if then is not None:
            later = next((out for out in p.stdout if out.startswith(then)), "")
        return dt, line, later
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        try:
            p.wait(60)
        except subprocess.TimeoutExpired:  # timed already; a first start in a fresh clone was seen to take longer to stop
            p.kill()
            p.wait(10)


def bench_author_start(quick: bool = False) -> BenchEntry:
    """``kppaf author`` on the sugar box (its 4096 px texture; the bundled box when ../shared is absent):
    seconds from the command to the GUI being served (the address printed), target 3 s. The baseline is
    the start-up as it was, the texture loaded and sent before anything shows (as a 4096 px PNG) and no
    background analyses, in a child process of the same run."""
    import json
    import sys

    mesh = SHARED_SUGAR if SHARED_SUGAR.is_file() else REPO_BOX
    runs = 1 if quick else 3
    cli = [sys.executable, "-m", "kppaf_core.cli", "author", str(mesh), "--port", "0"]
    value = float(np.median([_until(cli, "kppaf author:")[0] for _ in range(runs)]))
    child = [sys.executable, "-c", _START_CHILD, str(mesh)]
    base = float(np.median([_until(child + ["old"], "ready")[0] for _ in range(runs)]))
    _, ready, done = _until(child + ["new"], "ready", then="done")
    phases = json.loads(ready.split(" ", 1)[1])
    after = json.loads(done.split(" ", 1)[1]) if done else {}
    note = (f"{mesh.parent.name}/{mesh.name}; before the GUI: " + ", ".join(f"{k} {v:.2f} s" for k, v in phases.items())
            + "; after it, in the background: " + ", ".join(f"{k} {v:.2f} s" for k, v in after.items()))
    return BenchEntry("author_start_to_gui", value, "s", 3.0, "texture_first_no_background", base, base / value,
                      note=note)
