"""Synthetic training data: random scenes of the target objects, rendered and written as a BOP dataset.

Each frame shows 1-3 instances of the target objects (sometimes several of the same object, so that PAF
grouping has something to do) in uniformly random orientations, with untextured primitive distractors in front
of and around them, on a procedural or user-supplied background, under random lighting and mild sensor noise.
One ``kppaf_core.data.render.render`` call per frame renders everything; distractors are rendered white and
coloured (flat or with a procedural pattern in image space) afterwards, so their meshes are prepared once.

Layout written (``kppaf_core.data.bop.BopDataset`` reads it back)::

    out_dir/synth_config.json               the generation parameters (resuming checks them)
    out_dir/camera.json                     width, height, fx, fy, cx, cy, depth_scale
    out_dir/models/obj_NNNNNN.ply           target meshes in mm, the keypoint sets' frame (vertex colours)
    out_dir/models/models_info.json         diameter, min_*, size_*, symmetries from the keypoint sets
    out_dir/test_targets_bop19.json         test instances with visib_fract >= min_visib_fract
    out_dir/{train,test}/NNNNNN/            rgb/, depth/ (uint16, mm / depth_scale), mask/, mask_visib/,
                                            scene_gt.json, scene_camera.json, scene_gt_info.json

Determinism and resuming: frame ``i`` is drawn from ``np.random.default_rng([seed, i])`` alone, and its place
(split, scene, image id) follows from ``i`` alone, so the same call gives the same files, and a call with more
``frames`` extends a dataset. A frame is complete when its images exist and its entries are in all three scene
JSON files; complete frames are skipped. Images are written first, the scene JSON files atomically every
``save_every`` frames and at the end, so a killed run leaves valid JSON files and is finished by running the
same command again.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import tempfile
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from kppaf_core.atomic import atomic_open, atomic_write_text, file_mode
from kppaf_core.config import SynthConfig
from kppaf_core.data.bop import DatasetError, mask_bbox, read_image
from kppaf_core.geometry import project_cam

__all__ = ["SYNTH_FORMAT_VERSION", "SynthConfig", "SynthError", "SynthSummary", "frame_location", "synthesize"]

_LOG = logging.getLogger(__name__)

SYNTH_FORMAT_VERSION = 1
"""Bumped whenever the same settings would draw different frames: a dataset is only resumed by the same version."""

_CONFIG_FILE = "synth_config.json"
_BACKGROUND_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
_SPLITS = ("train", "test")


class SynthError(ValueError):
    """Bad input to ``synthesize``, or a folder it cannot resume; the message names the file and field."""


@dataclass(frozen=True)
class SynthSummary:
    """What ``synthesize`` did. Counts are over the ``frames`` asked for (the folder may hold more from an
    earlier, longer run)."""

    out_dir: Path
    frames_written: int
    frames_skipped: int
    frames_per_split: Mapping[str, int]
    """Split name -> number of frames."""
    instances_per_obj: Mapping[int, int]
    """obj_id -> annotated instances (every instance in scene_gt)."""
    visible_instances_per_obj: Mapping[int, int] = field(default_factory=dict)
    """obj_id -> instances with visib_fract >= min_visib_fract."""
    repeat_frames: int = 0
    """Frames showing 2 or more instances of one object."""


# ----------------------------------------------------------------------------------------------------------
# Frame layout


def frame_location(i: int, cfg: SynthConfig) -> tuple[str, int, int]:
    """(split, scene_id, im_id) of frame ``i``: a function of ``i`` and the config only.

    >>> [frame_location(i, SynthConfig(test_fraction=0.2, frames_per_scene=2))[0] for i in range(6)]
    ['train', 'train', 'train', 'train', 'test', 'train']
    """
    f = Fraction(cfg.test_fraction).limit_denominator(10_000)
    tests_before = math.floor(i * f)
    is_test = math.floor((i + 1) * f) > tests_before
    k = tests_before if is_test else i - tests_before
    return ("test" if is_test else "train", k // cfg.frames_per_scene, k % cfg.frames_per_scene)


# ----------------------------------------------------------------------------------------------------------
# Targets


@dataclass(frozen=True, eq=False)
class _Target:
    obj_id: int
    name: str
    keypoint_file: Path
    keypoint_sha256: str
    mesh_path: Path
    mesh_sha256: str
    mesh_units: str
    texture_sha256: str | None  # of the texture's pixels: an OBJ's bytes do not change with its texture
    mesh: Any  # trimesh.Trimesh in mm, with its texture
    model: Any  # render.RenderModel
    centre_obj_mm: np.ndarray  # (3,) bounding-box centre
    radius_mm: float  # bounding sphere about centre_obj_mm
    vertices_mm: np.ndarray  # (V, 3)
    info: dict[str, Any]  # models_info entry


def _load_targets(keypoint_files: Sequence[Path]) -> list[_Target]:
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.data import render
    from kppaf_core.objects.mesh import bounds_info, load_mesh

    if isinstance(keypoint_files, (str, os.PathLike)) or len(keypoint_files) == 0:
        raise SynthError(f"keypoint_files: expected a non-empty list of keypoint-set files, got {keypoint_files!r}")
    targets: list[_Target] = []
    seen: dict[int, Path] = {}
    sets = [(Path(kf), kps.load(kf)) for kf in keypoint_files]
    given = {ks.object.obj_id for _, ks in sets if ks.object.obj_id is not None}
    free = (i for i in range(1, len(sets) + len(given) + 1) if i not in given)
    for kf, ks in sets:
        obj_id = ks.object.obj_id
        if obj_id is None:
            # A set straight from `kppaf fps` has no id: number it, in the order given, with the first free id.
            obj_id = next(free)
            _LOG.warning("%s: no object.obj_id: obj_id %d in this dataset (set one with kppaf fps --obj-id N or "
                         "the authoring app's BOP object id; train with --obj-id %d)", kf, obj_id, obj_id)
        if obj_id in seen:
            raise SynthError(f"{kf}: object.obj_id {obj_id} is also the obj_id of {seen[obj_id]}; "
                             "obj_ids must be unique")
        seen[obj_id] = kf
        mesh_path = kf.parent / ks.mesh.file
        loaded = load_mesh(mesh_path, ks.mesh.units)
        if ks.mesh.sha256 is not None and ks.mesh.sha256 != loaded.sha256:
            _LOG.warning("%s: mesh.sha256 does not match %s: the mesh changed since the keypoints were placed",
                         kf, mesh_path)
        verts = loaded.vertices_mm
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        centre = (lo + hi) / 2
        if np.linalg.norm(centre) > 0.05 * np.linalg.norm(hi - lo):
            _LOG.info("%s: the model origin is %.1f mm from the bounding-box centre (BOP puts it there); "
                      "the mesh is used as it is, in the keypoint set's frame", mesh_path, np.linalg.norm(centre))
        info: dict[str, Any] = {k: float(v) for k, v in bounds_info(verts).items()}
        if ks.symmetries_discrete:
            info["symmetries_discrete"] = [[float(x) for x in s] for s in ks.symmetries_discrete]
        if ks.symmetries_continuous:
            info["symmetries_continuous"] = [
                {"axis": [float(x) for x in s.axis], "offset": [float(x) for x in s.offset]}
                for s in ks.symmetries_continuous
            ]
        targets.append(_Target(
            obj_id=int(obj_id), name=ks.object.name, keypoint_file=kf, keypoint_sha256=kps.sha256_file(kf),
            mesh_path=mesh_path, mesh_sha256=loaded.sha256, mesh_units=loaded.file_units,
            texture_sha256=_texture_sha256(loaded.mesh), mesh=loaded.mesh,
            model=render.RenderModel.from_mesh(loaded.mesh), centre_obj_mm=centre,
            radius_mm=float(np.linalg.norm(verts - centre, axis=1).max()), vertices_mm=verts, info=info,
        ))
    return targets


def _texture_pixels(mesh: Any) -> np.ndarray | None:
    """A textured mesh's texture image as (H, W, 3) uint8 RGB; None without one."""
    image = getattr(getattr(mesh.visual, "material", None), "image", None)
    return None if image is None else np.asarray(image.convert("RGB"))


def _texture_sha256(mesh: Any) -> str | None:
    pixels = _texture_pixels(mesh)
    if pixels is None:
        return None
    return hashlib.sha256(f"{pixels.shape}".encode() + pixels.tobytes()).hexdigest()


def _ply_bytes(mesh: Any) -> bytes:
    """The mesh as a binary PLY with vertex colours (a texture is baked into the vertices)."""
    import trimesh

    out = trimesh.Trimesh(vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces), process=False)
    colours = None
    try:
        if mesh.visual.kind == "texture":
            colours = mesh.visual.to_color().vertex_colors
        elif mesh.visual.kind in ("vertex", "face"):
            colours = mesh.visual.vertex_colors
    except Exception as err:  # a texture trimesh cannot sample: keep the geometry, which is what BOP needs
        _LOG.warning("cannot bake the texture into vertex colours (%s); the PLY has no colours", err)
    if colours is not None and len(colours) == len(out.vertices):
        out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=np.asarray(colours, dtype=np.uint8))
    return out.export(file_type="ply", encoding="binary")


def _write_bytes_if_changed(path: Path, data: bytes) -> None:
    if path.is_file() and path.read_bytes() == data:
        return
    with atomic_open(path, "wb") as f:
        f.write(data)


def _write_text_if_changed(path: Path, text: str) -> None:
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return
    atomic_write_text(path, text)


# ----------------------------------------------------------------------------------------------------------
# Distractors: a small pool of primitive shapes, prepared once per process


@dataclass(frozen=True, eq=False)
class _Distractor:
    model: Any  # render.RenderModel, white
    radius_mm: float  # bounding sphere about the bounding-box centre (the pool's: the origin)


@functools.lru_cache(maxsize=1)
def _distractor_pool() -> tuple[_Distractor, ...]:
    """Boxes, spheres, cylinders, capsules, cones and tori of 30-130 mm, white, centred on the origin."""
    from trimesh import creation

    rng = np.random.default_rng(20240613)  # the pool is part of the generator: fixed shapes
    meshes = []
    for _ in range(4):
        meshes.append(creation.box(extents=rng.uniform(25, 110, 3)))
    for r in (18.0, 35.0):
        meshes.append(creation.icosphere(subdivisions=3, radius=r))
    for r, h in ((15.0, 100.0), (35.0, 60.0)):
        meshes.append(creation.cylinder(radius=r, height=h, sections=32))
    meshes.append(creation.capsule(height=60.0, radius=14.0, count=[16, 16]))
    meshes.append(creation.cone(radius=30.0, height=70.0, sections=32))
    for major, minor in ((35.0, 10.0), (25.0, 12.0)):
        meshes.append(creation.torus(major_radius=major, minor_radius=minor, major_sections=40, minor_sections=16))
    centred = [m.vertices - m.bounds.mean(axis=0) for m in meshes]
    return tuple(_white_distractor(v, m.faces, float(np.linalg.norm(v, axis=1).max()))
                 for v, m in zip(centred, meshes))


def _white_distractor(vertices_mm: np.ndarray, faces: np.ndarray, radius_mm: float) -> _Distractor:
    """A distractor mesh rendered white (coloured in image space afterwards)."""
    import trimesh

    from kppaf_core.data import render

    m = trimesh.Trimesh(vertices=np.asarray(vertices_mm), faces=np.asarray(faces), process=False)
    m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.full((len(m.vertices), 4), 255, np.uint8))
    return _Distractor(model=render.RenderModel.from_mesh(m), radius_mm=radius_mm)


# ----------------------------------------------------------------------------------------------------------
# Procedural textures and backgrounds


def _random_colour(rng: np.random.Generator) -> np.ndarray:
    """(3,) float32 in [0, 255], from HSV so that saturated and grey colours both occur."""
    import cv2

    hsv = np.array([[[rng.uniform(0, 180), 255 * rng.random() ** 0.7, rng.uniform(30, 255)]]], np.float32)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def _value_noise(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """(H, W, 3) float32: random colours on a coarse grid, smoothly resized, 1-3 octaves."""
    import cv2

    out = np.zeros((h, w, 3), np.float32)
    total = 0.0
    cells = int(rng.integers(2, 12))
    for octave in range(int(rng.integers(1, 4))):
        n = cells * 2 ** octave
        grid = rng.uniform(0, 255, (max(2, n * h // max(h, w)), max(2, n * w // max(h, w)), 3)).astype(np.float32)
        if rng.random() < 0.5:  # mostly one hue
            grid = grid.mean(axis=2, keepdims=True) * (_random_colour(rng) / 255)[None, None]
        weight = 0.5 ** octave
        out += weight * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += weight
    return out / total


def _stripes(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    angle = rng.uniform(0, np.pi)
    period = rng.uniform(4, max(8.0, 0.3 * max(h, w)))
    phase = (xx * np.cos(angle) + yy * np.sin(angle)) * (2 * np.pi / period)
    s = np.sin(phase)
    s = (s > 0).astype(np.float32) if rng.random() < 0.5 else 0.5 + 0.5 * s
    a, b = _random_colour(rng), _random_colour(rng)
    return a + s[..., None] * (b - a)


def _checker(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    angle = rng.uniform(0, np.pi / 2)
    cell = rng.uniform(4, max(8.0, 0.2 * max(h, w)))
    u = (xx * np.cos(angle) + yy * np.sin(angle)) / cell
    v = (-xx * np.sin(angle) + yy * np.cos(angle)) / cell
    s = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    a, b = _random_colour(rng), _random_colour(rng)
    return a + s[..., None] * (b - a)


def _gradient(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if rng.random() < 0.5:
        angle = rng.uniform(0, 2 * np.pi)
        s = xx * np.cos(angle) + yy * np.sin(angle)
    else:
        s = np.hypot(xx - rng.uniform(0, w), yy - rng.uniform(0, h))
    s = (s - s.min()) / max(float(np.ptp(s)), 1e-6)
    a, b = _random_colour(rng), _random_colour(rng)
    return a + s[..., None] * (b - a)


def _blobs(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    import cv2

    img = np.empty((h, w, 3), np.float32)
    img[:] = _random_colour(rng)
    size = max(h, w)
    for _ in range(int(rng.integers(5, 40))):
        centre = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        axes = (int(rng.uniform(0.02, 0.25) * size) + 1, int(rng.uniform(0.02, 0.25) * size) + 1)
        cv2.ellipse(img, centre, axes, float(rng.uniform(0, 180)), 0, 360,
                    tuple(float(c) for c in _random_colour(rng)), -1)
    sigma = rng.uniform(0, 0.02) * size
    return cv2.GaussianBlur(img, (0, 0), sigma) if sigma > 0.5 else img


_PATTERNS = (_value_noise, _stripes, _checker, _gradient, _blobs)


def _procedural(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """(H, W, 3) float32 in [0, 255]: one random pattern, sometimes modulated by a second one."""
    img = _PATTERNS[int(rng.integers(len(_PATTERNS)))](rng, h, w)
    if rng.random() < 0.4:
        other = _PATTERNS[int(rng.integers(len(_PATTERNS)))](rng, h, w)
        if rng.random() < 0.5:
            img = img * (0.4 + 0.6 * other / 255)
        else:
            a = rng.uniform(0.2, 0.6)
            img = (1 - a) * img + a * other
    return img


def _list_backgrounds(folder: str | None) -> tuple[list[Path], str | None]:
    """The background images (sorted) and a fingerprint of the folder (names and sizes)."""
    if folder is None:
        return [], None
    path = Path(folder)
    if not path.is_dir():
        raise SynthError(f"{path}: backgrounds_dir is not a folder")
    files = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in _BACKGROUND_EXTS)
    if not files:
        raise SynthError(f"{path}: backgrounds_dir holds no images ({', '.join(_BACKGROUND_EXTS)})")
    h = hashlib.sha256()
    for p in files:
        h.update(f"{p.relative_to(path).as_posix()}\t{p.stat().st_size}\n".encode())
    return files, h.hexdigest()


def _background(rng: np.random.Generator, cfg: SynthConfig, files: Sequence[Path]) -> np.ndarray:
    """(H, W, 3) uint8 RGB background."""
    import cv2

    h, w = cfg.image_hw
    if files and rng.random() >= cfg.procedural_background_fraction:
        path = files[int(rng.integers(len(files)))]
        try:
            img = read_image(path, cv2.IMREAD_COLOR)  # its size checked on the header first
        except DatasetError as err:
            raise SynthError(f"{err} (a background image)") from None
        ih, iw = img.shape[:2]
        # The largest crop with the frame's aspect, scaled by 0.4-1, at a random place.
        ch, cw = (ih, ih * w / h) if iw * h >= ih * w else (iw * h / w, iw)
        s = rng.uniform(0.4, 1.0)
        ch, cw = max(1, int(ch * s)), max(1, int(cw * s))
        y0, x0 = int(rng.integers(0, ih - ch + 1)), int(rng.integers(0, iw - cw + 1))
        crop = img[y0:y0 + ch, x0:x0 + cw]
        interp = cv2.INTER_AREA if ch > h else cv2.INTER_LINEAR
        out = cv2.cvtColor(cv2.resize(crop, (w, h), interpolation=interp), cv2.COLOR_BGR2RGB)
        if rng.random() < 0.5:
            out = out[:, ::-1]
        return np.ascontiguousarray(out)
    img = _procedural(rng, h, w) * rng.uniform(0.5, 1.1)
    return np.clip(img, 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------------------------------------
# Scene sampling


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) rotation, uniform over SO(3) (a normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    while np.linalg.norm(q) < 1e-6:
        q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _backproject(cfg: SynthConfig, u: float, v: float, z: float) -> np.ndarray:
    return np.array([(u - cfg.cx) / cfg.fx * z, (v - cfg.cy) / cfg.fy * z, z])


@dataclass(frozen=True, eq=False)
class _Placed:
    index: int  # into the target list or the distractor pool
    R: np.ndarray  # (3, 3) R_cam_obj
    t: np.ndarray  # (3,) t_cam_obj_mm
    centre_cam: np.ndarray  # (3,) bounding-sphere centre in the camera frame
    radius_mm: float


def _choose_objects(rng: np.random.Generator, cfg: SynthConfig, n_obj: int) -> tuple[list[int], bool]:
    lo, hi = cfg.instances_per_frame
    n = int(rng.integers(lo, hi + 1))
    if hi >= 2 and rng.random() < cfg.repeat_fraction:
        n = max(n, 2)
        repeated = int(rng.integers(n_obj))
        n_same = int(rng.integers(2, n + 1))
        rest = [int(o) for o in rng.integers(n_obj, size=n - n_same)]
        return [repeated] * n_same + rest, True
    if n <= n_obj:
        return [int(o) for o in rng.choice(n_obj, size=n, replace=False)], False
    # More instances than objects: repeats cannot be avoided.
    return [int(o) for o in rng.permutation(np.resize(np.arange(n_obj), n))], True


def _overlaps(centre: np.ndarray, radius: float, others: Sequence[_Placed]) -> bool:
    return any(np.linalg.norm(centre - o.centre_cam) < radius + o.radius_mm for o in others)


def _place_targets(rng: np.random.Generator, cfg: SynthConfig, targets: Sequence[_Target],
                   chosen: Sequence[int], tries: int = 50) -> list[_Placed]:
    h, w = cfg.image_hw
    f = max(cfg.fx, cfg.fy)
    placed: list[_Placed] = []
    for idx in chosen:
        tgt = targets[idx]
        r = tgt.radius_mm
        z_fit = f * 2 * r / (cfg.max_object_fraction * min(h, w))
        z_lo, z_hi = max(cfg.distance_mm[0], z_fit), max(cfg.distance_mm[1], z_fit)
        for _ in range(tries):
            R = _random_rotation(rng)
            z = float(rng.uniform(z_lo, z_hi))
            r_px = f * r / z
            mx = min(max(cfg.centre_margin * w, 0.6 * r_px), 0.5 * (w - 1))
            my = min(max(cfg.centre_margin * h, 0.6 * r_px), 0.5 * (h - 1))
            u, v = float(rng.uniform(mx, w - 1 - mx)), float(rng.uniform(my, h - 1 - my))
            centre = _backproject(cfg, u, v, z)
            if not _overlaps(centre, r, placed):
                placed.append(_Placed(idx, R, centre - R @ tgt.centre_obj_mm, centre, r))
                break
        else:
            _LOG.debug("no free place for an instance of obj_id %d after %d tries; frame has one fewer",
                       tgt.obj_id, tries)
    return placed


def _place_distractors(rng: np.random.Generator, cfg: SynthConfig, pool: Sequence[_Distractor],
                       placed_targets: Sequence[_Placed], n: int, tries: int = 30) -> list[_Placed]:
    h, w = cfg.image_hw
    f = max(cfg.fx, cfg.fy)
    out: list[_Placed] = []
    for _ in range(n):
        k = int(rng.integers(len(pool)))
        r = pool[k].radius_mm
        occluder = bool(placed_targets) and rng.random() < cfg.occluder_fraction
        for _ in range(tries):
            R = _random_rotation(rng)
            if occluder:
                tgt = placed_targets[int(rng.integers(len(placed_targets)))]
                z_t = float(tgt.centre_cam[2])
                # In front of the target, no larger in the image than 0.8 of it, partly over it.
                z_near = max(r * z_t / (0.8 * tgt.radius_mm), 2 * r, 80.0)
                z_far = z_t - tgt.radius_mm - r
                if z_far <= z_near:
                    occluder = False
                    continue
                z = float(rng.uniform(z_near, z_far))
                u0, v0 = project_cam(tgt.centre_cam, cfg.K)
                off = f * tgt.radius_mm / z_t * rng.uniform(0.3, 1.3)
                a = rng.uniform(0, 2 * np.pi)
                centre = _backproject(cfg, u0 + off * np.cos(a), v0 + off * np.sin(a), z)
            else:
                z = float(rng.uniform(0.8 * cfg.distance_mm[0], 1.3 * cfg.distance_mm[1]))
                centre = _backproject(cfg, float(rng.uniform(0, w - 1)), float(rng.uniform(0, h - 1)), z)
            if not _overlaps(centre, r, list(placed_targets) + out):
                out.append(_Placed(k, R, centre, centre, r))
                break
    return out


def _light(rng: np.random.Generator, cfg: SynthConfig) -> Any:
    from kppaf_core.data import render

    # render.Light's direction is the one the light travels along: into the scene (positive camera z), at
    # most 70 degrees off the optical axis, so that the sides the camera sees are mostly lit.
    while True:
        d = rng.normal(size=3)
        n = np.linalg.norm(d)
        if n > 1e-6 and d[2] / n >= np.cos(np.radians(70)):
            break
    tint = 1.0 - rng.uniform(0, cfg.light_tint, 3)
    light = render.Light(direction_cam=tuple(float(x) for x in d / n), ambient=float(rng.uniform(*cfg.ambient)),
                         diffuse=float(rng.uniform(*cfg.diffuse)), colour=tuple(float(c) for c in tint / tint.max()))
    if cfg.specular[1] > 0:  # drawn last and only when asked for: the default frames stay what they were
        light = dataclasses.replace(light, specular=float(rng.uniform(*cfg.specular)),
                                    shininess=float(np.exp(rng.uniform(np.log(4.0), np.log(200.0)))))
    return light


# ----------------------------------------------------------------------------------------------------------
# One frame


@dataclass(frozen=True, eq=False)
class _FrameData:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_png: np.ndarray  # (H, W) uint16
    masks: np.ndarray  # (I, H, W) bool, targets only
    masks_visib: np.ndarray  # (I, H, W) bool
    gt: list[dict[str, Any]]
    gt_info: list[dict[str, Any]]


def _bbox_obj(cfg: SynthConfig, tgt: _Target, R: np.ndarray, t: np.ndarray, mask: np.ndarray) -> list[int]:
    """Box of the whole projected object, parts outside the image included (as BOP's bbox_obj)."""
    u, v = project_cam(tgt.vertices_mm @ R.T + t, cfg.K).T  # (V,) each
    # Pixels whose centre lies within the projection, as the renderer samples pixel centres.
    x0, x1 = int(np.ceil(u.min())), int(np.floor(u.max()))
    y0, y1 = int(np.ceil(v.min())), int(np.floor(v.max()))
    x1, y1 = max(x1, x0), max(y1, y0)
    mx0, my0, mw, mh = mask_bbox(mask)
    if mw > 0:  # the mask's pixels are inside the box, whatever rasterisation rule the renderer has
        x0, y0, x1, y1 = min(x0, mx0), min(y0, my0), max(x1, mx0 + mw - 1), max(y1, my0 + mh - 1)
    return [x0, y0, x1 - x0 + 1, y1 - y0 + 1]


_TEXTURE_SIDE = 1024  # target texture maps are cut for distractors at this size at most


@functools.lru_cache(maxsize=8)
def _target_textures(targets: tuple[_Target, ...]) -> tuple[np.ndarray, ...]:
    """The targets' texture maps, (S, S, 3) uint8 at most _TEXTURE_SIDE a side; targets without one are left out."""
    import cv2

    out = []
    for t in targets:
        pixels = _texture_pixels(t.mesh)
        if pixels is None:
            continue
        scale = _TEXTURE_SIDE / max(pixels.shape[:2])
        if scale < 1:
            pixels = cv2.resize(pixels, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        out.append(np.ascontiguousarray(pixels))
    return tuple(out)


def _texture_cut(rng: np.random.Generator, textures: Sequence[np.ndarray], h: int, w: int) -> np.ndarray:
    """(h, w, 3) float32 in [0, 255]: a random square cut of a random texture map (0.15-0.5 of its side, not
    mostly the atlas's black space where a few draws avoid it), turned by a multiple of 90 degrees, resized to
    (h, w)."""
    import cv2

    tex = textures[int(rng.integers(len(textures)))]
    side = max(8, int(rng.uniform(0.15, 0.5) * min(tex.shape[:2])))
    for _ in range(4):  # texture atlases have unused black space: draw again where the cut is mostly that
        y0 = int(rng.integers(tex.shape[0] - side + 1))
        x0 = int(rng.integers(tex.shape[1] - side + 1))
        cut = tex[y0:y0 + side, x0:x0 + side]
        if (cut.max(axis=2) < 8).mean() < 0.5:
            break
    cut = np.rot90(cut, int(rng.integers(4)))
    return cv2.resize(np.ascontiguousarray(cut), (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)


def _colour_distractors(rng: np.random.Generator, cfg: SynthConfig, rgb: np.ndarray, ids: np.ndarray,
                        first: int, n: int, textures: Sequence[np.ndarray] = ()) -> np.ndarray:
    """Distractors are rendered white: multiply their pixels by a colour, a pattern or (a fraction
    target_texture_distractor_fraction, where ``textures`` has the targets' texture maps) a cut of a target's
    texture."""
    if n == 0:
        return rgb
    out = rgb.astype(np.float32)
    for j in range(first, first + n):
        colour = _random_colour(rng)
        textured = rng.random() < cfg.textured_distractor_fraction
        # Drawn only when on, so that 0 draws the frames drawn before the option existed.
        hard = bool(textures) and cfg.target_texture_distractor_fraction > 0 and \
            rng.random() < cfg.target_texture_distractor_fraction
        sel = ids == j
        if not sel.any():
            continue
        if hard or textured:
            x0, y0, bw, bh = mask_bbox(sel)
            pattern = _texture_cut(rng, textures, bh, bw) if hard else _procedural(rng, bh, bw)  # (bh, bw, 3)
            ys, xs = np.nonzero(sel)
            out[ys, xs] *= pattern[ys - y0, xs - x0] / 255
        else:
            out[sel] *= colour / 255
    return out


@dataclass(frozen=True, eq=False)
class _TableKit:
    """What table scenes need of the objects, prepared once per call: their resting poses."""

    target_rests: list[Any]  # tabletop.Resting per target
    distractors: list[_Distractor]  # the primitive pool, then the distractor meshes
    distractor_rests: list[Any]
    mitsuba: Any = None  # mitsuba_engine.MitsubaRenderer with render.engine mitsuba
    textured: list[Any] = field(default_factory=list)  # per distractor: its textured RenderModel (meshes), or None


def _load_distractor_meshes(files: Sequence[str]) -> list[_Distractor]:
    from kppaf_core.objects.mesh import load_mesh

    out = []
    for f in files:
        v = load_mesh(Path(f), "auto", geometry_only=True).mesh  # MeshError names the file
        centre = (v.vertices.min(axis=0) + v.vertices.max(axis=0)) / 2
        out.append(_white_distractor(v.vertices, v.faces, float(np.linalg.norm(v.vertices - centre, axis=1).max())))
    return out


def _textured_model(path: str) -> Any:
    """The RenderModel of a mesh file with its own colours, or None for one without (or with a broken
    material library: its shape is still used)."""
    from kppaf_core.data import render
    from kppaf_core.objects.mesh import MeshError, load_mesh

    try:
        model = render.RenderModel.from_mesh(load_mesh(Path(path), "auto").mesh)
    except MeshError as e:
        _LOG.info("%s: rendered without its colours (%s)", path, e)
        return None
    return None if model.colour_source == "flat" else model


def _table_kit(cfg: SynthConfig, targets: Sequence[_Target], pool: Sequence[_Distractor]) -> _TableKit:
    from kppaf_core.data import tabletop

    distractors = list(pool) + _load_distractor_meshes(cfg.distractor_meshes)
    renderer, textured = None, []
    if cfg.engine == "mitsuba":
        from kppaf_core.data import mitsuba_engine

        try:
            renderer = mitsuba_engine.MitsubaRenderer(cfg.K, cfg.image_hw, spp=cfg.spp, bounces=cfg.bounces)
        except mitsuba_engine.MitsubaUnavailable as e:
            raise SynthError(str(e)) from None
        # Mitsuba shows the distractor meshes with their own textures where they have them (the ray caster
        # only needs their shape); the others get a random colour or pattern, as the primitives do.
        textured = [None] * len(pool) + [_textured_model(f) for f in cfg.distractor_meshes]
    return _TableKit(
        target_rests=[tabletop.resting_poses(t.vertices_mm, np.asarray(t.mesh.faces)) for t in targets],
        distractors=distractors,
        distractor_rests=[tabletop.resting_poses(d.model.vertices_mm, d.model.faces) for d in distractors],
        mitsuba=renderer, textured=textured)


def _distractor_meshes_sha256(files: Sequence[str]) -> str | None:
    """A fingerprint of the distractor mesh files' bytes (resuming needs the same meshes)."""
    if not files:
        return None
    h = hashlib.sha256()
    for f in files:
        path = Path(f)
        if not path.is_file():
            raise SynthError(f"{path}: render.distractor_meshes names a file that does not exist")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def _camera_effects(rng: np.random.Generator, cfg: SynthConfig, rgb: np.ndarray) -> np.ndarray:
    """White balance, motion blur and JPEG compression of a float RGB frame (each off by default)."""
    import cv2

    if cfg.white_balance > 0:
        rgb = rgb * rng.uniform(1 - cfg.white_balance, 1 + cfg.white_balance, 3).astype(np.float32)
    if cfg.motion_blur_fraction > 0 and rng.random() < cfg.motion_blur_fraction:
        n = int(rng.integers(3, 10))
        kernel = np.zeros((n, n), np.float32)
        a = rng.uniform(0, np.pi)
        c = (n - 1) / 2
        for s in np.linspace(-c, c, 2 * n):
            kernel[int(round(c + s * np.sin(a))), int(round(c + s * np.cos(a)))] = 1.0
        rgb = cv2.filter2D(rgb, -1, kernel / kernel.sum())
    if cfg.jpeg_fraction > 0 and rng.random() < cfg.jpeg_fraction:
        q = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        ok, buf = cv2.imencode(".jpg", np.clip(np.rint(rgb), 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, q])
        rgb = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32)  # channel order is kept as it is
    return rgb


def _draw_table_scene(rng: np.random.Generator, cfg: SynthConfig, targets: Sequence[_Target], kit: _TableKit,
                      background: np.ndarray) -> tuple[Any, list[_Placed], int, Any, list[int]]:
    """Render a table scene: the render result, the targets placed (first in the result's items), the
    number of distractors (after them; the table and floor come last), the sampled ``tabletop.TableScene``
    and each distractor's index into ``kit.distractors``."""
    from kppaf_core.data import render, tabletop

    chosen, _ = _choose_objects(rng, cfg, len(targets))
    n_dis = int(rng.integers(cfg.table_distractors[0], cfg.table_distractors[1] + 1))
    scene = tabletop.sample_table_scene(rng, cfg, [kit.target_rests[c] for c in chosen], kit.distractor_rests,
                                        n_dis, _procedural)
    placed = []
    for k, R, t in scene.targets:
        tgt = targets[chosen[k]]
        centre = R @ tgt.centre_obj_mm + t
        placed.append(_Placed(chosen[k], R, t, centre, tgt.radius_mm))
    items = [(targets[p.index].model, p.R, p.t) for p in placed]
    items += [(kit.distractors[k].model, R, t) for k, R, t in scene.distractors]
    n_obj = len(items)
    items += scene.planes
    result = render.render(items, cfg.K, cfg.image_hw, light=scene.light, background=background,
                           shadows=cfg.shadows, casters=range(n_obj))
    return result, placed, len(scene.distractors), scene, [k for k, _, _ in scene.distractors]


def _mitsuba_rgb(seed: int, i: int, cfg: SynthConfig, targets: Sequence[_Target], kit: _TableKit,
                 placed: Sequence[_Placed], scene: Any, kinds: Sequence[int]) -> np.ndarray:
    """The colour image of a sampled table scene path-traced by Mitsuba, ``(H, W, 3) float32`` grey levels.

    Its randomness (materials, lights, the sampler's seed) comes from its own stream, ``[seed, i, 1]``, so
    the scene itself is the one the ray caster draws for frame ``i``."""
    from kppaf_core.data import mitsuba_engine

    rng = np.random.default_rng([seed, i, 1])
    items = [(targets[p.index].model, p.R, p.t) for p in placed]
    own = [kit.textured[k] if k < len(kit.textured) else None for k in kinds]
    items += [(own[j] if own[j] is not None else kit.distractors[k].model, R, t)
              for j, (k, R, t) in enumerate(scene.distractors)]
    items += [(m, R, t) for m, R, t in scene.planes]
    kinds_ = ["target"] * len(placed) + ["distractor"] * len(scene.distractors) + ["plane"] * len(scene.planes)
    R_cw, t_cw = scene.R_cam_world, scene.t_cam_world
    aim_world = R_cw.T @ (np.mean([p.centre_cam for p in placed], axis=0) - t_cw)
    look = mitsuba_engine.sample_look(rng, kinds_, R_cw, t_cw, aim_world, _procedural,
                                      textured_clutter=[o is not None for o in own])
    hdr = kit.mitsuba.render(items, look, seed=int(rng.integers(2**31)))
    return mitsuba_engine.expose(hdr, look.exposure_key)


def _draw_frame(i: int, seed: int, cfg: SynthConfig, targets: Sequence[_Target], pool: Sequence[_Distractor],
                background_files: Sequence[Path], kit: _TableKit | None = None) -> _FrameData:
    from kppaf_core.data import render

    rng = np.random.default_rng([seed, i])
    h, w = cfg.image_hw
    K = cfg.K
    if cfg.scene == "table":
        if kit is None:
            raise ValueError("table scenes need the objects' resting poses (kit)")
        background = _background(rng, cfg, background_files)
        for attempt in range(4):
            result, placed, n_dis, scene, kinds = _draw_table_scene(rng, cfg, targets, kit, background)
            vis = _Visibility.of(result, len(placed))
            if vis.fract.max() >= cfg.min_visib_fract:
                break
        if kit.mitsuba is not None:
            rgb = _mitsuba_rgb(seed, i, cfg, targets, kit, placed, scene, kinds)
            return _finish_frame(rng, cfg, i, targets, dataclasses.replace(result, rgb=rgb), placed, 0, vis)
        return _finish_frame(rng, cfg, i, targets, result, placed, n_dis, vis)
    chosen, _ = _choose_objects(rng, cfg, len(targets))
    background = _background(rng, cfg, background_files)
    light = _light(rng, cfg)
    attempts = 4
    for attempt in range(attempts):
        placed = _place_targets(rng, cfg, targets, chosen)
        if not placed:
            continue
        n_dis = int(rng.integers(cfg.distractors_per_frame[0], cfg.distractors_per_frame[1] + 1))
        if attempt == attempts - 1:
            n_dis = 0  # the last try: nothing in the way
        distractors = _place_distractors(rng, cfg, pool, placed, n_dis)
        items = [(targets[p.index].model, p.R, p.t) for p in placed]
        items += [(pool[d.index].model, d.R, d.t) for d in distractors]
        result = render.render(items, K, (h, w), light=light, background=background, shadows=cfg.shadows)
        vis = _Visibility.of(result, len(placed))
        if vis.fract.max() >= cfg.min_visib_fract or attempt == attempts - 1:
            break
        _LOG.debug("frame %d: no target is %.2f visible, drawing its scene again", i, cfg.min_visib_fract)
    else:  # every try failed to place a target: cannot happen with a sane config
        raise SynthError(f"frame {i}: could not place any target in the image; check distance_mm and image_hw")
    return _finish_frame(rng, cfg, i, targets, result, placed, len(distractors), vis)


@dataclass(frozen=True, eq=False)
class _Visibility:
    """The targets' masks (the first ``n`` items rendered) and how much of each is visible."""

    masks: np.ndarray  # (n, H, W) bool
    masks_visib: np.ndarray  # (n, H, W) bool
    px_all: np.ndarray  # (n,)
    px_vis: np.ndarray  # (n,)
    fract: np.ndarray  # (n,) visible fraction, 0 for a target with no pixel in the image

    @classmethod
    def of(cls, result: Any, n: int) -> "_Visibility":
        masks = np.asarray(result.masks[:n], dtype=bool)
        masks_visib = np.asarray(result.masks_visib[:n], dtype=bool)
        px_all = masks.reshape(n, -1).sum(axis=1)
        px_vis = masks_visib.reshape(n, -1).sum(axis=1)
        fract = np.where(px_all > 0, px_vis / np.maximum(px_all, 1), 0.0)
        return cls(masks, masks_visib, px_all, px_vis, fract)


def _finish_frame(rng: np.random.Generator, cfg: SynthConfig, i: int, targets: Sequence[_Target], result: Any,
                  placed: Sequence[_Placed], n_dis: int, vis: _Visibility) -> _FrameData:
    """Colour the distractors, apply the camera's blur, noise and effects, and annotate the targets."""
    import cv2

    masks, masks_visib, px_all, px_vis, fract = vis.masks, vis.masks_visib, vis.px_all, vis.px_vis, vis.fract
    n_t = len(placed)
    textures = _target_textures(tuple(targets)) if cfg.target_texture_distractor_fraction > 0 else ()
    rgb = _colour_distractors(rng, cfg, np.asarray(result.rgb), np.asarray(result.instance_ids), n_t, n_dis,
                              textures)
    rgb = rgb.astype(np.float32)
    if rng.random() < cfg.blur_fraction:
        rgb = cv2.GaussianBlur(rgb, (0, 0), float(rng.uniform(0.4, 1.0)))
    noise_std = float(rng.uniform(*cfg.noise_std))
    if noise_std > 0:
        rgb = rgb + rng.normal(0.0, noise_std, rgb.shape).astype(np.float32)
    rgb = _camera_effects(rng, cfg, rgb)
    rgb8 = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    depth = np.asarray(result.depth_mm, dtype=np.float64)
    depth_png = np.clip(np.rint(depth / cfg.depth_scale), 0, 65535).astype(np.uint16)
    if depth.max(initial=0.0) / cfg.depth_scale > 65535:
        _LOG.warning("frame %d: depth beyond %.0f mm clipped (depth_scale %g)", i, 65535 * cfg.depth_scale,
                     cfg.depth_scale)

    gt, gt_info = [], []
    for j, p in enumerate(placed):
        tgt = targets[p.index]
        gt.append({"cam_R_m2c": [float(x) for x in p.R.reshape(-1)], "cam_t_m2c": [float(x) for x in p.t],
                   "obj_id": tgt.obj_id})
        gt_info.append({
            "bbox_obj": _bbox_obj(cfg, tgt, p.R, p.t, masks[j]),
            "bbox_visib": mask_bbox(masks_visib[j]),
            "px_count_all": int(px_all[j]),
            "px_count_valid": int(px_all[j]),  # a renderer has depth everywhere on the object
            "px_count_visib": int(px_vis[j]),
            "visib_fract": float(fract[j]),
        })
    return _FrameData(rgb=rgb8, depth_png=depth_png, masks=masks, masks_visib=masks_visib, gt=gt, gt_info=gt_info)


# ----------------------------------------------------------------------------------------------------------
# Files


def _json_by_id(table: Mapping[str, Any]) -> str:
    """A scene JSON file: one image per line, keys in numeric order (as bop_toolkit writes them)."""
    keys = sorted(table, key=int)
    lines = [f"  {json.dumps(k, allow_nan=False)}: {json.dumps(table[k], allow_nan=False)}" for k in keys]
    return "{\n" + ",\n".join(lines) + ("\n" if lines else "") + "}\n"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise SynthError(f"{path}: not valid JSON (line {e.lineno}: {e.msg}); remove the scene folder to "
                         "generate it again") from None
    except RecursionError:
        raise SynthError(f"{path}: JSON nested too deeply; remove the scene folder to generate it again") from None


class _Scene:
    """One scene folder being written: its JSON tables in memory, its file names listed once."""

    def __init__(self, split_dir: Path, scene_id: int, cfg: SynthConfig) -> None:
        self.dir = split_dir / f"{scene_id:06d}"
        self.cfg = cfg
        for sub in ("rgb", "depth", "mask", "mask_visib"):
            (self.dir / sub).mkdir(parents=True, exist_ok=True)
        self.tables: dict[str, dict[str, Any]] = {}
        for name in ("scene_gt", "scene_camera", "scene_gt_info"):
            path = self.dir / f"{name}.json"
            data = _read_json(path) if path.is_file() else {}
            if not isinstance(data, dict):
                raise SynthError(f"{path}: expected a JSON object; remove the scene folder to generate it again")
            self.tables[name] = data
        self.files = {sub: set(os.listdir(self.dir / sub)) for sub in ("rgb", "depth", "mask", "mask_visib")}
        self.dirty = 0

    def complete(self, im_id: int) -> bool:
        key = str(im_id)
        if not all(key in t for t in self.tables.values()):
            return False
        gts = self.tables["scene_gt"][key]
        if not isinstance(gts, list) or len(self.tables["scene_gt_info"][key]) != len(gts):
            return False
        name = f"{im_id:06d}.png"
        if name not in self.files["rgb"] or name not in self.files["depth"]:
            return False
        masks = {f"{im_id:06d}_{g:06d}.png" for g in range(len(gts))}
        return masks <= self.files["mask"] and masks <= self.files["mask_visib"]

    def write(self, im_id: int, data: _FrameData) -> None:
        import cv2

        def imwrite(path: Path, img: np.ndarray) -> None:
            if not cv2.imwrite(str(path), img):
                raise OSError(f"{path}: cannot write the image")

        stem = f"{im_id:06d}"
        imwrite(self.dir / "rgb" / f"{stem}.png", np.ascontiguousarray(data.rgb[:, :, ::-1]))
        imwrite(self.dir / "depth" / f"{stem}.png", data.depth_png)
        for g in range(len(data.gt)):
            imwrite(self.dir / "mask" / f"{stem}_{g:06d}.png", data.masks[g].astype(np.uint8) * 255)
            imwrite(self.dir / "mask_visib" / f"{stem}_{g:06d}.png", data.masks_visib[g].astype(np.uint8) * 255)
        key = str(im_id)
        self.tables["scene_gt"][key] = data.gt
        self.tables["scene_gt_info"][key] = data.gt_info
        self.tables["scene_camera"][key] = {"cam_K": [float(x) for x in self.cfg.K.reshape(-1)],
                                            "depth_scale": float(self.cfg.depth_scale)}
        self.dirty += 1
        if self.dirty >= self.cfg.save_every:
            self.flush()

    def flush(self) -> None:
        if self.dirty == 0:
            return
        # Each file is replaced atomically (never half-written). The three are written and synced first and
        # renamed back to back, so that they disagree (valid JSON, one frame more in some) only if the
        # process dies between two renames; the next run redraws such a frame. scene_camera.json goes last:
        # readers list a scene's images from it.
        names = ("scene_gt", "scene_gt_info", "scene_camera")
        temps: list[tuple[str, Path]] = []
        try:
            for name in names:
                fd, tmp = tempfile.mkstemp(prefix=f".{name}.json.", suffix=".tmp", dir=self.dir)
                temps.append((tmp, self.dir / f"{name}.json"))
                os.chmod(tmp, file_mode(self.dir / f"{name}.json"))  # not mkstemp's owner-only 0600
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(_json_by_id(self.tables[name]))
                    f.flush()
                    os.fsync(f.fileno())
            for tmp, path in temps:
                os.replace(tmp, path)
        finally:
            for tmp, _ in temps:
                Path(tmp).unlink(missing_ok=True)
        self.dirty = 0


def _settings(seed: int, cfg: SynthConfig, targets: Sequence[_Target], backgrounds_sha: str | None) -> dict[str, Any]:
    """What the frames depend on; resuming requires every field to be equal.

    Objects count by what reaches the dataset (mesh bytes and units, obj_id, symmetries): a keypoint set whose
    keypoints or edges were edited still describes the same images, as labels are made at training time.
    """
    return {
        "generator": "kppaf.synth",
        "version": SYNTH_FORMAT_VERSION,
        "seed": int(seed),
        "config": json.loads(json.dumps(dataclasses.asdict(cfg), allow_nan=False)),
        "objects": [{"obj_id": t.obj_id, "mesh_sha256": t.mesh_sha256, "mesh_units": t.mesh_units,
                     "texture_sha256": t.texture_sha256,
                     "symmetries_discrete": t.info.get("symmetries_discrete", []),
                     "symmetries_continuous": t.info.get("symmetries_continuous", [])} for t in targets],
        "backgrounds_sha256": backgrounds_sha,
        **({"distractor_meshes_sha256": _distractor_meshes_sha256(cfg.distractor_meshes)}
           if cfg.distractor_meshes else {}),
    }


def _notes(targets: Sequence[_Target], frames: int, cfg: SynthConfig | None = None) -> dict[str, Any]:
    """Recorded for people, not compared."""
    from kppaf_core import __version__

    notes = {"kppaf_version": __version__, "frames": frames,
             "keypoint_sets": [{"file": str(t.keypoint_file), "sha256": t.keypoint_sha256, "name": t.name}
                               for t in targets]}
    if cfg is not None and cfg.engine == "mitsuba":
        from kppaf_core.data import mitsuba_engine

        notes["renderer"] = {"mitsuba": mitsuba_engine.mitsuba().__version__, "variant": mitsuba_engine.VARIANT}
    return notes


def _differences(old: Any, new: Any, where: str) -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        diffs = []
        for k in list(old) + [k for k in new if k not in old]:
            if k not in old or k not in new:
                diffs.append(f"{where}.{k}" if where else k)
            else:
                diffs += _differences(old[k], new[k], f"{where}.{k}" if where else k)
        return diffs
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [d for i, (a, b) in enumerate(zip(old, new)) for d in _differences(a, b, f"{where}[{i}]")]
    return [] if old == new else [where]


def _get(data: Any, path: str) -> Any:
    for part in path.replace("[", ".[").split("."):
        try:
            data = data[int(part[1:-1])] if part.startswith("[") else data[part]
        except (KeyError, IndexError, TypeError):
            return "<absent>"
    return data


def _check_or_start(out_dir: Path, settings: dict[str, Any], notes: dict[str, Any]) -> dict[str, Any]:
    """The recorded settings of ``out_dir`` (written now for a new dataset); raises if they differ."""
    path = out_dir / _CONFIG_FILE
    if path.is_file():
        recorded = _read_json(path)
        if not isinstance(recorded, dict):
            raise SynthError(f"{path}: expected a JSON object")
        compare = {k: v for k, v in recorded.items() if k != "notes"}
        if isinstance(compare.get("config"), dict):
            # Fields added since the dataset was begun: their defaults draw the frames they drew before.
            defaults = json.loads(json.dumps(dataclasses.asdict(SynthConfig()), allow_nan=False))
            compare["config"] = {**{k: v for k, v in defaults.items() if k not in compare["config"]},
                                 **compare["config"]}
        diffs = _differences(compare, settings, "")
        if diffs:
            d = diffs[0]
            raise SynthError(
                f"{path}: cannot resume: {d} differs (dataset: {_get(compare, d)!r}, now: {_get(settings, d)!r})"
                + (f" and {len(diffs) - 1} more field(s)" if len(diffs) > 1 else "")
                + "; use the same settings, keypoint sets and seed, or another out_dir")
        old_sets = [k.get("sha256") for k in recorded.get("notes", {}).get("keypoint_sets", [])]
        if old_sets != [k["sha256"] for k in notes["keypoint_sets"]]:
            _LOG.info("%s: the keypoint-set files changed since the dataset was begun (their objects did not)",
                      path)
        return recorded
    if out_dir.exists() and any(out_dir.iterdir()):
        raise SynthError(f"{out_dir}: not empty and has no {_CONFIG_FILE}: not a dataset made by kppaf synth; "
                         "choose an empty or new folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    recorded = {**settings, "notes": notes}
    atomic_write_text(path, json.dumps(recorded, indent=2, allow_nan=False) + "\n")
    return recorded


def _write_models(out_dir: Path, cfg: SynthConfig, targets: Sequence[_Target]) -> None:
    models = out_dir / "models"
    models.mkdir(parents=True, exist_ok=True)
    for t in targets:
        _write_bytes_if_changed(models / f"obj_{t.obj_id:06d}.ply", _ply_bytes(t.mesh))
    info = {str(t.obj_id): t.info for t in sorted(targets, key=lambda t: t.obj_id)}
    _write_text_if_changed(models / "models_info.json", json.dumps(info, indent=2, allow_nan=False) + "\n")
    h, w = cfg.image_hw
    camera = {"width": w, "height": h, "fx": cfg.fx, "fy": cfg.fy, "cx": cfg.cx, "cy": cfg.cy,
              "depth_scale": cfg.depth_scale}
    _write_text_if_changed(out_dir / "camera.json", json.dumps(camera, indent=2, allow_nan=False) + "\n")


def _write_test_targets(out_dir: Path, cfg: SynthConfig) -> None:
    """``test_targets_bop19.json`` from every test scene on disk: instances at least min_visib_fract visible."""
    rows = []
    test_dir = out_dir / "test"
    scene_dirs = sorted(p for p in test_dir.iterdir() if p.is_dir() and p.name.isdigit()) if test_dir.is_dir() else []
    for scene_dir in scene_dirs:
        gt_path, info_path, cam_path = (scene_dir / f"{n}.json" for n in ("scene_gt", "scene_gt_info", "scene_camera"))
        if not (gt_path.is_file() and info_path.is_file() and cam_path.is_file()):
            continue
        gts, infos, cams = _read_json(gt_path), _read_json(info_path), _read_json(cam_path)
        for key in sorted(cams, key=int):
            if key not in gts or key not in infos:
                continue
            counts: Counter[int] = Counter()
            for gt, info in zip(gts[key], infos[key]):
                if info["visib_fract"] >= cfg.min_visib_fract:
                    counts[int(gt["obj_id"])] += 1
            rows += [{"im_id": int(key), "inst_count": c, "obj_id": o, "scene_id": int(scene_dir.name)}
                     for o, c in sorted(counts.items())]
    text = ("[\n" + ",\n".join(f"  {json.dumps(r, sort_keys=True, allow_nan=False)}" for r in rows)
            + ("\n" if rows else "") + "]\n")
    _write_text_if_changed(out_dir / "test_targets_bop19.json", text)


# ----------------------------------------------------------------------------------------------------------
# Entry point


def synthesize(keypoint_files: Sequence[Path | str], out_dir: Path | str, *, frames: int, seed: int = 0,
               cfg: SynthConfig = SynthConfig(), progress: bool = False) -> SynthSummary:
    """Write (or extend) a synthetic BOP dataset of the objects of ``keypoint_files`` in ``out_dir``.

    Args:
        keypoint_files: keypoint-set files, each with a unique ``object.obj_id``; their meshes (textured ones
            rendered with their texture) are the targets, in the keypoint sets' frame.
        out_dir: a new or empty folder, or one made by an earlier call with the same settings (resumed:
            complete frames are kept, missing ones drawn; more ``frames`` extends it).
        frames: frames wanted in all (train and test together).
        seed: frame ``i`` is drawn from ``np.random.default_rng([seed, i])``.
        cfg: the scene and camera parameters.
        progress: show a tqdm progress bar.

    Raises:
        SynthError: a keypoint set without obj_id or with a duplicated one, or ``out_dir`` made with other
            settings (the message names the file and the field), or not a synth dataset.
        KeypointSetError, MeshError: unreadable keypoint sets or meshes.
    """
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 0:
        raise ValueError(f"frames: expected a non-negative integer, got {frames!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    if not isinstance(cfg, SynthConfig):
        raise ValueError(f"cfg: expected a SynthConfig, got {type(cfg).__name__}")
    frames, seed = int(frames), int(seed)
    out_dir = Path(out_dir)
    keypoint_files = [Path(p) for p in (keypoint_files if not isinstance(keypoint_files, (str, os.PathLike))
                                        else [keypoint_files])]
    if cfg.engine == "mitsuba" and cfg.scene != "table":
        raise SynthError("render.engine mitsuba renders table scenes (physically lit rooms, not objects pasted "
                         "on a background image): add --render.scene table")
    targets = _load_targets(keypoint_files)
    background_files, backgrounds_sha = _list_backgrounds(cfg.backgrounds_dir)
    pool = _distractor_pool()
    kit = _table_kit(cfg, targets, pool) if cfg.scene == "table" else None  # before anything is written
    recorded = _check_or_start(out_dir, _settings(seed, cfg, targets, backgrounds_sha), _notes(targets, 0, cfg))
    _write_models(out_dir, cfg, targets)

    from tqdm import tqdm

    written = skipped = repeats = 0
    per_split: Counter[str] = Counter()
    instances: Counter[int] = Counter({t.obj_id: 0 for t in targets})
    visible: Counter[int] = Counter({t.obj_id: 0 for t in targets})
    open_scenes: dict[str, _Scene] = {}
    bar = tqdm(total=frames, desc="synth", unit="frame", disable=not progress)
    try:
        for i in range(frames):
            split, scene_id, im_id = frame_location(i, cfg)
            scene = open_scenes.get(split)
            if scene is None or scene.dir.name != f"{scene_id:06d}":
                if scene is not None:
                    scene.flush()
                scene = open_scenes[split] = _Scene(out_dir / split, scene_id, cfg)
            key = str(im_id)
            if scene.complete(im_id):
                skipped += 1
                gts, infos = scene.tables["scene_gt"][key], scene.tables["scene_gt_info"][key]
            else:
                data = _draw_frame(i, seed, cfg, targets, pool, background_files, kit)
                scene.write(im_id, data)
                written += 1
                gts, infos = data.gt, data.gt_info
            per_split[split] += 1
            ids = Counter(int(g["obj_id"]) for g in gts)
            repeats += int(any(c >= 2 for c in ids.values()))
            instances.update(ids)
            visible.update(int(g["obj_id"]) for g, info in zip(gts, infos)
                           if info["visib_fract"] >= cfg.min_visib_fract)
            bar.update(1)
    finally:
        bar.close()
        for scene in open_scenes.values():  # also when interrupted: the frames done so far are kept
            scene.flush()
    before = int(recorded.get("notes", {}).get("frames", 0))
    if frames > before:  # informative only: completeness is judged frame by frame
        recorded["notes"] = _notes(targets, frames, cfg)
        atomic_write_text(out_dir / _CONFIG_FILE, json.dumps(recorded, indent=2, allow_nan=False) + "\n")
    elif before > frames:
        _LOG.info("%s holds %d frames from an earlier run; %d were asked for, the others are kept",
                  out_dir, before, frames)
    _write_test_targets(out_dir, cfg)
    _LOG.info("%s: %d frames written, %d already there", out_dir, written, skipped)
    return SynthSummary(
        out_dir=out_dir, frames_written=written, frames_skipped=skipped,
        frames_per_split={s: per_split.get(s, 0) for s in _SPLITS},
        instances_per_obj=dict(sorted(instances.items())),
        visible_instances_per_obj=dict(sorted(visible.items())), repeat_frames=repeats,
    )
