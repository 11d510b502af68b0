"""Benchmark of start-up at scale: ``kppaf inspect``'s first page, ``kppaf dataset`` and the training data
loader on generated BOP datasets of YCB-V's size (its test set has 20,738 frames, its real training set
113,198), against the frame count.

The datasets are written quickly by ``make_scale_dataset``: real scene JSON files (YCB-V's camera, five
instances per frame, poses and ``scene_gt_info`` as BOP writes them) for every frame, and image files that
are hard links to a handful of real PNGs, so that the annotations cost what YCB-V's cost and the images
cost no disk.

Each figure comes from a fresh process (its start-up and its memory are the figure): ``kppaf inspect``'s app
made (ground truth only) and served by a real uvicorn server until its first ``/api/frames`` page and
``/api/info`` are answered; ``kppaf dataset DIR`` run to its end; the training loader
(``learning.dataset.training_frames`` of one object and its ``PoseDataset``) made and its first sample drawn.
Memory is the process's peak resident set (``VmHWM``) and its resident set at the end (``VmRSS``), in MiB.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry

YCBV_K = [1066.778, 0.0, 312.9869, 0.0, 1067.487, 241.3109, 0.0, 0.0, 1.0]
YCBV_OBJECTS = 21
_HW = (480, 640)
_TEMPLATES = 6  # distinct scene contents, cycled over the scenes


def _box_ply(size_mm: float) -> str:
    """An ASCII PLY of a cube ``size_mm`` wide centred on the origin (8 vertices, 12 faces)."""
    h = size_mm / 2
    verts = [(x, y, z) for x in (-h, h) for y in (-h, h) for z in (-h, h)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    lines = ["ply", "format ascii 1.0", "element vertex 8", "property float x", "property float y",
             "property float z", "element face 12", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{x} {y} {z}" for x, y, z in verts] + [f"3 {a} {b} {c}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def _write_models(root: Path) -> None:
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    info = {}
    for oid in range(1, YCBV_OBJECTS + 1):
        size = 40.0 + 5.0 * oid
        info[str(oid)] = {"diameter": size * 3 ** 0.5, "min_x": -size / 2, "min_y": -size / 2, "min_z": -size / 2,
                          "size_x": size, "size_y": size, "size_z": size}
        (models / f"obj_{oid:06d}.ply").write_text(_box_ply(size), encoding="utf-8")
    (models / "models_info.json").write_text(json.dumps(info), encoding="utf-8")


def _write_images(folder: Path, count: int) -> list[tuple[Path, Path, Path]]:
    """``count`` real (rgb, depth, mask) PNG triples of 640x480 that the frames' files link to."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    h, w = _HW
    out = []
    for n in range(count):
        rgb = rng.integers(0, 256, size=(h // 8, w // 8, 3), dtype=np.uint8)
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_LINEAR)
        depth = np.full((h, w), 8000 + 500 * n, np.uint16)  # 0.1 mm units: 800 mm and on
        mask = np.zeros((h, w), np.uint8)
        mask[100 + 10 * n : 300, 200 : 400 + 10 * n] = 255
        paths = (folder / f"rgb_{n}.png", folder / f"depth_{n}.png", folder / f"mask_{n}.png")
        for p, img in zip(paths, (rgb, depth, mask)):
            cv2.imwrite(str(p), img)
        out.append(paths)
    return out


def _scene_tables(rng: np.random.Generator, im_ids: range, instances: int) -> tuple[str, str, str]:
    """The JSON texts of one scene (scene_camera, scene_gt, scene_gt_info): YCB-V's camera, ``instances``
    objects of a fixed set per scene (a video), each frame's poses a little moved."""
    from scipy.spatial.transform import Rotation

    obj_ids = sorted(rng.choice(np.arange(1, YCBV_OBJECTS + 1), size=instances, replace=False).tolist())
    cams, gts, infos = {}, {}, {}
    base_R = Rotation.random(instances, random_state=int(rng.integers(1 << 31)))
    base_t = np.column_stack([rng.uniform(-150, 150, instances), rng.uniform(-100, 100, instances),
                              rng.uniform(700, 1200, instances)])
    for n, im in enumerate(im_ids):
        cams[str(im)] = {"cam_K": YCBV_K, "depth_scale": 0.1}
        turn = Rotation.from_rotvec([0.0, 0.002 * n, 0.0])
        R = (turn * base_R).as_matrix().reshape(instances, 9)
        t = base_t + [0.05 * n, 0.0, 0.0]
        gts[str(im)] = [{"cam_R_m2c": R[i].tolist(), "cam_t_m2c": t[i].tolist(), "obj_id": obj_ids[i]}
                        for i in range(instances)]
        infos[str(im)] = [{"bbox_obj": [200, 100, 200, 200], "bbox_visib": [200, 100, 190, 200], "px_count_all": 40000,
                           "px_count_valid": 39000, "px_count_visib": 38000, "visib_fract": 0.95}
                          for _ in range(instances)]
    return _bop_json(cams), _bop_json(gts), _bop_json(infos)


def _bop_json(table: dict) -> str:
    """JSON as bop_toolkit's ``save_json`` writes it: one line per image id."""
    return "{\n" + ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in table.items()) + "\n}\n"


def make_scale_dataset(out: Path | str, frames: int, *, frames_per_scene: int = 2000, instances: int = 5,
                       split: str = "test", masks: bool = True) -> Path:
    """A BOP dataset of ``frames`` frames of YCB-V's kind in ``out`` (a new folder): scenes of
    ``frames_per_scene`` frames (the last one shorter), ``instances`` per frame, 21 cube models. Each frame's
    rgb/ and depth/ file (and, with ``masks``, each instance's mask_visib/ file) is a hard link to one of a
    few real PNGs under ``out/images``. Returns ``out``."""
    out = Path(out)
    if frames < 1 or frames_per_scene < 1 or instances < 1:
        raise ValueError(f"frames, frames_per_scene and instances must be positive, got {frames}, "
                         f"{frames_per_scene}, {instances}")
    out.mkdir(parents=True, exist_ok=False)
    _write_models(out)
    images = _write_images(out / "images", 4)
    rng = np.random.default_rng(1)
    templates: dict[int, tuple[str, str, str]] = {}
    scene_id, done = 0, 0
    while done < frames:
        n = min(frames_per_scene, frames - done)
        key = scene_id % _TEMPLATES if n == frames_per_scene else -1
        texts = templates.get(key) if key >= 0 else None
        if texts is None:
            texts = _scene_tables(rng, range(1, n + 1), instances)
            if key >= 0:
                templates[key] = texts
        _write_scene(out / split / f"{scene_id:06d}", texts, n, instances, images, masks)
        done += n
        scene_id += 1
    return out


def _write_scene(scene: Path, texts: tuple[str, str, str], n: int, instances: int,
                 images: list[tuple[Path, Path, Path]], masks: bool) -> None:
    import shutil

    for sub in ("rgb", "depth") + (("mask_visib",) if masks else ()):
        (scene / sub).mkdir(parents=True)
    for name, text in zip(("scene_camera.json", "scene_gt.json", "scene_gt_info.json"), texts):
        (scene / name).write_text(text, encoding="utf-8")
    # A copy of the few images per scene: a file takes at most 65,000 hard links (ext4).
    own = scene / "image_files"
    own.mkdir()
    images = [tuple(Path(shutil.copyfile(p, own / p.name)) for p in triple) for triple in images]
    for im in range(1, n + 1):
        rgb, depth, mask = images[im % len(images)]
        os.link(rgb, scene / "rgb" / f"{im:06d}.png")
        os.link(depth, scene / "depth" / f"{im:06d}.png")
        if masks:
            for g in range(instances):
                os.link(mask, scene / "mask_visib" / f"{im:06d}_{g:06d}.png")


_MEMORY = """
def memory_mib():
    out = {}
    for line in open("/proc/self/status"):
        if line.startswith(("VmHWM", "VmRSS")):
            name, value = line.split(":")
            out[name] = int(value.split()[0]) / 1024
    return out
"""

_INSPECT = _MEMORY + """
import json, sys, time
import httpx
from kppaf_web.api import create_app
from kppaf_web.server import ServerThread
t0 = time.perf_counter()
app = create_app(sys.argv[1])
made = time.perf_counter()
with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=600) as client:
    page = client.get("/api/frames", params={"limit": 200})
    info = client.get("/api/info")
    page.raise_for_status(); info.raise_for_status()
    answered, wall = time.perf_counter(), time.time()
    n = page.json()["total"]
    obj = info.json()["objects"][0]["obj_id"]
    t = time.perf_counter()
    client.get("/api/frames", params={"limit": 200, "offset": max(n - 200, 0), "sort": "error",
                                      "obj_id": obj}).raise_for_status()
    last = time.perf_counter() - t
print(json.dumps({"first_page_s": answered - t0, "create_app_s": made - t0, "wall_end": wall, "frames": n,
                  "last_page_ms": 1e3 * last, **memory_mib()}))
"""

_DATASET = _MEMORY + """
import contextlib, io, json, sys, time
from kppaf_core.cli.main import main
with contextlib.redirect_stdout(io.StringIO()):
    code = main(["dataset", sys.argv[1]])
print(json.dumps({"code": code, "wall_end": time.time(), **memory_mib()}))
"""

_LOADER = _MEMORY + """
import json, sys, time
import numpy as np
from kppaf_core.data.layout import open_dataset
from kppaf_core.learning.dataset import ObjectSpec, PoseDataset, training_frames
t0 = time.perf_counter()
ds = open_dataset(sys.argv[1])
frames = training_frames(ds, sys.argv[2], [int(sys.argv[3])])
box = np.array([[x, y, z] for x in (-20, 20) for y in (-20, 20) for z in (-20, 20)], dtype=float)
data = PoseDataset(frames, [ObjectSpec(int(sys.argv[3]), box, np.array([[0, 1], [1, 3], [3, 2], [2, 0]]))])
made = time.perf_counter()
data[len(data) // 2]
print(json.dumps({"start_s": made - t0, "first_sample_s": time.perf_counter() - made, "frames": len(data),
                  "wall_end": time.time(), **memory_mib()}))
"""


def _child(script: str, *args: str) -> dict:
    """Run ``script`` in a fresh interpreter (one thread); its JSON line, with ``process_s``: seconds from
    the process's launch to the end of its timed part."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.time()
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["process_s"] = row.pop("wall_end") - t0
    return row


def _median_row(rows: list[dict]) -> dict:
    """Per key the median over repeats (memory included: the figures are of one process each)."""
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def measure(root: Path, split: str, obj_id: int, repeats: int) -> dict[str, dict]:
    """Start-up time and memory of inspect, ``kppaf dataset`` and the loader on one dataset (medians)."""
    return {"inspect": _median_row([_child(_INSPECT, str(root)) for _ in range(repeats)]),
            "dataset": _median_row([_child(_DATASET, str(root)) for _ in range(repeats)]),
            "loader": _median_row([_child(_LOADER, str(root), split, str(obj_id)) for _ in range(repeats)])}


def _describe(n: int, m: dict[str, dict]) -> str:
    i, d, lo = m["inspect"], m["dataset"], m["loader"]
    return (f"{n:,} frames: inspect first page {i['first_page_s']:.2f} s after create_app "
            f"({i['process_s']:.2f} s after the process's launch), peak {i['VmHWM']:.0f} MiB, last page by error "
            f"of one object {i['last_page_ms']:.0f} ms; kppaf dataset {d['process_s']:.2f} s, peak "
            f"{d['VmHWM']:.0f} MiB; loader {lo['start_s']:.2f} s ({lo['process_s']:.2f} s after launch, "
            f"{lo['frames']:,.0f} frames of one object; its first sample, imports included, "
            f"{1e3 * lo['first_sample_s']:.0f} ms), peak "
            f"{lo['VmHWM']:.0f} MiB")


def bench_scale(quick: bool = False) -> BenchEntry:
    """Seconds from ``create_app`` to the first page of the frame list and ``/api/info`` answered on 100,000
    frames (target: 2 s); baseline: the same on 10,000 frames, in the same run (quick: 5,000 and 500). The
    note gives every start-up time and memory at both sizes."""
    sizes = (500, 5_000) if quick else (10_000, 100_000)
    per_scene = 500 if quick else 2_000
    repeats = 1 if quick else 3
    found = {}
    with tempfile.TemporaryDirectory(prefix="kppaf-bench-scale-") as tmp:
        for n in sizes:
            root = make_scale_dataset(Path(tmp) / f"frames{n}", n, frames_per_scene=per_scene)
            first = json.loads((root / "test" / "000000" / "scene_gt.json").read_text(encoding="utf-8"))
            found[n] = measure(root, "test", int(first["1"][0]["obj_id"]), repeats)
    small, big = (found[n]["inspect"]["first_page_s"] for n in sizes)
    note = "; ".join(_describe(n, found[n]) for n in sizes)
    return BenchEntry(f"inspect_first_page_{_count(sizes[1])}_frames", big, "s", 2.0,
                      f"inspect_first_page_{_count(sizes[0])}_frames", small, small / big, note=note)


def _count(n: int) -> str:
    """10000 -> '10k', 500 -> '500'."""
    return f"{n // 1000}k" if n % 1000 == 0 else str(n)
