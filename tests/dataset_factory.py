"""Writers of tiny, real test data: a BOP folder, an original YCB-Video folder and a raw keypoint set.

Every image is a real file (PNG written with OpenCV, 16-bit depth, masks), every annotation a real JSON or
MATLAB file, and each writer returns the ground truth it wrote so that tests can compare readers against it.
Masks are the projected convex hulls of real meshes (a box and a cylinder), so poses, masks, bounding boxes,
visible fractions and depth agree with each other.

Use from a test file::

    from dataset_factory import write_tiny_bop

(``tests/conftest.py`` puts ``tests/`` on ``sys.path``: ``--import-mode=importlib`` does not.)
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

WIDTH, HEIGHT = 80, 60
K_TINY = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
BACKGROUND_MM = 1500.0

# BOP objects: 1 is a 50 x 40 x 30 mm box; 2 a cylinder of radius 15 mm and height 80 mm along z.
BOX_EXTENTS_MM = (50.0, 40.0, 30.0)
CYLINDER_RADIUS_MM, CYLINDER_HEIGHT_MM = 15.0, 80.0
# 180 degrees about x maps the cylinder onto itself; so does any rotation about z.
SYM_X180 = [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0]

# Per frame: instances as (obj_id, centre u px, centre v px, depth z mm, rotation vector rad).
_SceneSpec = dict[int, list[tuple[int, float, float, float, tuple[float, float, float]]]]
_SCENES: tuple[_SceneSpec, ...] = (
    {  # ids are not contiguous and "10" sorts before "5" as a string
        1: [(1, 30, 30, 600, (0.3, -0.2, 0.5)), (2, 35, 28, 800, (1.2, 0.1, -0.4))],  # 2 partly behind 1
        5: [(2, 45, 25, 700, (0.0, 0.9, 0.2))],
        10: [(1, 25, 30, 650, (0.1, 0.1, 0.1)), (1, 55, 35, 900, (-0.5, 0.4, 1.0)), (2, 15, 15, 750, (0.7, 0, 0))],
    },
    {
        0: [(1, 40, 30, 700, (0.2, 0.3, -0.1))],
        2: [(2, 40, 30, 500, (1.5708, 0.0, 0.0)), (1, 42, 32, 1000, (0.0, 0.0, 0.3))],  # 1 mostly hidden
    },
)
_DEPTH_SCALES = (0.1, 1.0)


@dataclass(frozen=True, eq=False)
class WrittenInstance:
    """Ground truth of one instance as written (mm; masks (H, W) bool)."""

    obj_id: int
    gt_id: int
    R_cam_obj: np.ndarray
    t_cam_obj_mm: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    visib_fract: float
    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_all: int
    px_count_visib: int


@dataclass(frozen=True, eq=False)
class WrittenFrame:
    """Ground truth of one frame: ``rgb`` (H, W, 3) uint8 RGB, ``depth_mm`` (H, W) float64 as stored."""

    split: str
    scene_id: int
    im_id: int
    K: np.ndarray
    depth_scale: float
    rgb: np.ndarray
    depth_mm: np.ndarray
    instances: tuple[WrittenInstance, ...]


@dataclass(frozen=True, eq=False)
class TinyBop:
    """What ``write_tiny_bop`` wrote. ``models_info`` and ``camera`` are the JSON objects as written."""

    root: Path
    frames: tuple[WrittenFrame, ...]
    models_info: dict[str, dict]
    camera: dict[str, float]
    targets: tuple[tuple[int, int, int, int], ...]

    def frame(self, split: str, scene_id: int, im_id: int) -> WrittenFrame:
        for f in self.frames:
            if (f.split, f.scene_id, f.im_id) == (split, scene_id, im_id):
                return f
        raise KeyError((split, scene_id, im_id))

    def scene_dir(self, split: str, scene_id: int) -> Path:
        return self.root / split / f"{scene_id:06d}"


def _meshes():
    import trimesh

    box = trimesh.creation.box(extents=BOX_EXTENTS_MM)
    cylinder = trimesh.creation.cylinder(radius=CYLINDER_RADIUS_MM, height=CYLINDER_HEIGHT_MM, sections=24)
    return {1: box, 2: cylinder}


def _rotation(rotvec: Sequence[float]) -> np.ndarray:
    import cv2

    R, _ = cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))
    return R


def _hull_mask(pts_obj_mm: np.ndarray, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) bool: the filled convex hull of the projected points (all in front of the camera)."""
    import cv2

    pts_cam = pts_obj_mm @ R.T + t_mm  # (N, 3)
    uv = pts_cam @ K.T
    uv = uv[:, :2] / uv[:, 2:]  # (N, 2)
    hull = cv2.convexHull(np.round(uv).astype(np.int32))
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    return mask.astype(bool)


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return (-1, -1, -1, -1)
    return (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))


def _render(
    specs: list[tuple[int, float, float, float, tuple[float, float, float]]],
    K: np.ndarray,
    meshes: Mapping[int, object],
    rng: np.random.Generator,
) -> tuple[list[dict], np.ndarray, np.ndarray]:
    """Poses, full/visible masks, a depth map in mm (one depth per instance) and an RGB image."""
    items = []
    for obj_id, u, v, z, rotvec in specs:
        R = _rotation(rotvec)
        t = z * np.linalg.inv(K) @ np.array([u, v, 1.0])  # the model origin projects to (u, v)
        mask = _hull_mask(np.asarray(meshes[obj_id].vertices), R, t, K)
        items.append({"obj_id": obj_id, "R": R, "t": t, "mask": mask})
    depth = np.full((HEIGHT, WIDTH), BACKGROUND_MM)
    rgb = rng.integers(0, 60, size=(HEIGHT, WIDTH, 3), dtype=np.uint8)
    for i in np.argsort([-it["t"][2] for it in items]):  # far to near: nearer objects overwrite
        it = items[i]
        depth[it["mask"]] = np.round(it["t"][2])
        rgb[it["mask"]] = (80 + 80 * it["obj_id"], 200 - 40 * i, 120)
    for i, it in enumerate(items):
        nearer = [o["mask"] for j, o in enumerate(items) if j != i and o["t"][2] < it["t"][2]]
        it["mask_visib"] = it["mask"] & ~np.any(nearer, axis=0) if nearer else it["mask"].copy()
    return items, depth, rgb


def _write_json(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1), encoding="utf-8")


def _write_models(root: Path, meshes: Mapping[int, object]) -> dict[str, dict]:
    from scipy.spatial.distance import pdist

    models_info: dict[str, dict] = {}
    for obj_id, mesh in meshes.items():
        path = root / "models" / f"obj_{obj_id:06d}.ply"
        path.parent.mkdir(parents=True, exist_ok=True)
        mesh.export(path)
        v = np.asarray(mesh.vertices)
        lo, size = v.min(axis=0), v.max(axis=0) - v.min(axis=0)
        info = {"diameter": float(pdist(v).max())}
        info.update({f"min_{a}": float(lo[i]) for i, a in enumerate("xyz")})
        info.update({f"size_{a}": float(size[i]) for i, a in enumerate("xyz")})
        if obj_id == 2:
            info["symmetries_discrete"] = [SYM_X180]
            info["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
        models_info[str(obj_id)] = info
    _write_json(root / "models" / "models_info.json", models_info)
    return models_info


def write_tiny_bop(
    root: str | os.PathLike[str],
    *,
    splits: Mapping[str, Sequence[int]] | None = None,
    image_folder: str = "rgb",
    image_ext: str = ".png",
    with_gt_info: bool = True,
) -> TinyBop:
    """Write a tiny BOP dataset into ``root`` and return its ground truth.

    ``splits``: split name -> scene ids (default ``{"test": (1, 2)}``). Scene ids alternate between two
    layouts: odd ids 3 frames (ids 1, 5, 10; 6 instances incl. two of object 1 and an occlusion), depth_scale
    0.1; even ids 2 frames (ids 0, 2; 3 instances), depth_scale 1.0 and a world pose. Objects: 1 (box) and 2
    (cylinder, with discrete and continuous symmetries). ``image_folder``: ``rgb`` or ``gray``;
    ``image_ext``: ``.png`` (lossless: compare exactly) or ``.jpg``. Writes ``test_targets_bop19.json`` for
    the ``test`` split (every target except scene 1 image 5, as BOP19 uses a subset).
    """
    import cv2

    root = Path(root)
    splits = {"test": (1, 2)} if splits is None else dict(splits)
    meshes = _meshes()
    models_info = _write_models(root, meshes)
    camera = {
        "width": WIDTH,
        "height": HEIGHT,
        "fx": K_TINY[0, 0],
        "fy": K_TINY[1, 1],
        "cx": K_TINY[0, 2],
        "cy": K_TINY[1, 2],
        "depth_scale": 1.0,
    }
    _write_json(root / "camera.json", camera)

    frames: list[WrittenFrame] = []
    targets: list[tuple[int, int, int, int]] = []
    for split, scene_ids in splits.items():
        for scene_id in scene_ids:
            layout = (scene_id + 1) % 2  # odd ids -> 0, even ids -> 1
            spec, depth_scale = _SCENES[layout], _DEPTH_SCALES[layout]
            scene_dir = root / split / f"{scene_id:06d}"
            rng = np.random.default_rng(1000 * layout + scene_id)
            scene_gt, scene_camera, scene_info = {}, {}, {}
            for im_id, inst_specs in spec.items():
                items, depth_mm, rgb = _render(inst_specs, K_TINY, meshes, rng)
                stem = f"{im_id:06d}"
                (scene_dir / image_folder).mkdir(parents=True, exist_ok=True)
                if image_folder == "gray":
                    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
                    cv2.imwrite(str(scene_dir / "gray" / f"{stem}{image_ext}"), gray)
                    rgb = np.repeat(gray[:, :, None], 3, axis=2)
                else:
                    cv2.imwrite(str(scene_dir / image_folder / f"{stem}{image_ext}"), rgb[:, :, ::-1])
                depth_png = np.round(depth_mm / depth_scale).astype(np.uint16)
                (scene_dir / "depth").mkdir(exist_ok=True)
                cv2.imwrite(str(scene_dir / "depth" / f"{stem}.png"), depth_png)

                cam = {"cam_K": K_TINY.ravel().tolist(), "depth_scale": depth_scale}
                if layout == 1:
                    cam["cam_R_w2c"] = _rotation((0.0, 0.0, 0.25)).ravel().tolist()
                    cam["cam_t_w2c"] = [10.0, -20.0, 300.0]
                scene_camera[str(im_id)] = cam
                gt_entries, info_entries, written = [], [], []
                for gt_id, it in enumerate(items):
                    for folder, mask in (("mask", it["mask"]), ("mask_visib", it["mask_visib"])):
                        (scene_dir / folder).mkdir(exist_ok=True)
                        path = scene_dir / folder / f"{stem}_{gt_id:06d}.png"
                        cv2.imwrite(str(path), mask.astype(np.uint8) * 255)
                    n_all, n_visib = int(it["mask"].sum()), int(it["mask_visib"].sum())
                    w = WrittenInstance(
                        obj_id=it["obj_id"],
                        gt_id=gt_id,
                        R_cam_obj=it["R"],
                        t_cam_obj_mm=it["t"],
                        mask=it["mask"],
                        mask_visib=it["mask_visib"],
                        visib_fract=n_visib / n_all if n_all else 0.0,
                        bbox_obj=_bbox(it["mask"]),
                        bbox_visib=_bbox(it["mask_visib"]),
                        px_count_all=n_all,
                        px_count_visib=n_visib,
                    )
                    written.append(w)
                    gt_entries.append(
                        {
                            "cam_R_m2c": w.R_cam_obj.ravel().tolist(),
                            "cam_t_m2c": w.t_cam_obj_mm.tolist(),
                            "obj_id": w.obj_id,
                        }
                    )
                    info_entries.append(
                        {
                            "bbox_obj": list(w.bbox_obj),
                            "bbox_visib": list(w.bbox_visib),
                            "px_count_all": n_all,
                            "px_count_valid": n_all,
                            "px_count_visib": n_visib,
                            "visib_fract": w.visib_fract,
                        }
                    )
                scene_gt[str(im_id)] = gt_entries
                scene_info[str(im_id)] = info_entries
                frames.append(
                    WrittenFrame(
                        split=split,
                        scene_id=scene_id,
                        im_id=im_id,
                        K=K_TINY.copy(),
                        depth_scale=depth_scale,
                        rgb=rgb,
                        depth_mm=depth_png.astype(np.float64) * depth_scale,
                        instances=tuple(written),
                    )
                )
                if split == "test" and (scene_id, im_id) != (1, 5):
                    for obj_id in sorted({w.obj_id for w in written}):
                        count = sum(w.obj_id == obj_id for w in written)
                        targets.append((scene_id, im_id, obj_id, count))
            _write_json(scene_dir / "scene_gt.json", scene_gt)
            _write_json(scene_dir / "scene_camera.json", scene_camera)
            if with_gt_info:
                _write_json(scene_dir / "scene_gt_info.json", scene_info)
    if "test" in splits:
        _write_json(
            root / "test_targets_bop19.json",
            [{"im_id": i, "inst_count": c, "obj_id": o, "scene_id": s} for s, i, o, c in targets],
        )
    return TinyBop(root=root, frames=tuple(frames), models_info=models_info, camera=camera, targets=tuple(targets))


def write_many_scenes(
    root: str | os.PathLike[str], num_scenes: int, *, split: str = "test", rgb_bytes: bytes | None = b"not a png"
) -> list[tuple[int, int]]:
    """Write ``num_scenes`` scene folders of one frame and one instance each, with JSON files only and
    ``rgb/000000.png`` holding ``rgb_bytes`` (garbage by default, None: no file). Returns (scene_id, im_id)."""
    root = Path(root)
    cam = json.dumps({"0": {"cam_K": K_TINY.ravel().tolist(), "depth_scale": 1.0}})
    gt_entry = {"cam_R_m2c": np.eye(3).ravel().tolist(), "cam_t_m2c": [0.0, 0.0, 500.0], "obj_id": 1}
    gt = json.dumps({"0": [gt_entry]})
    ids = []
    for scene_id in range(num_scenes):
        scene_dir = root / split / f"{scene_id:06d}"
        (scene_dir / "rgb").mkdir(parents=True)
        (scene_dir / "scene_camera.json").write_text(cam)
        (scene_dir / "scene_gt.json").write_text(gt)
        if rgb_bytes is not None:
            (scene_dir / "rgb" / "000000.png").write_bytes(rgb_bytes)
        ids.append((scene_id, 0))
    return ids


# ----------------------------------------------------------------------------------------------------------
# Original YCB-Video layout

YCB_FACTOR_DEPTH = 10000.0
# The release's image_sets/classes.txt: line i is class id i.
YCB_CLASSES = (
    "002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can", "006_mustard_bottle",
    "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box", "010_potted_meat_can", "011_banana",
    "019_pitcher_base", "021_bleach_cleanser", "024_bowl", "025_mug", "035_power_drill", "036_wood_block",
    "037_scissors", "040_large_marker", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick",
)
# (video, frame) -> instances as (1-based class id, centre u px, centre v px, z metres, rotation vector)
_YCB_FRAMES: dict[tuple[int, int], list[tuple[int, float, float, float, tuple[float, float, float]]]] = {
    (0, 1): [(1, 30, 30, 0.6, (0.3, -0.2, 0.5)), (15, 50, 30, 0.8, (1.0, 0.2, 0.0))],
    (0, 2): [
        (1, 32, 31, 0.62, (0.3, -0.2, 0.6)),
        (15, 48, 30, 0.79, (1.0, 0.3, 0.0)),
        (21, 20, 45, 0.9, (0.0, 0.0, 1.0)),
    ],
    (1, 1): [(15, 40, 30, 0.7, (0.0, 0.5, 0.0))],  # one instance: MATLAB keeps poses as (3, 4)
}
_YCB_IMAGE_SETS = {"train": [(0, 1), (0, 2)], "keyframe": [(1, 1)], "val": [(1, 1)]}


@dataclass(frozen=True, eq=False)
class WrittenYcbInstance:
    """One instance as written: ``R_cam_obj`` (3, 3), ``t_cam_obj_m`` (3,) metres as in the file, and the
    same in mm; ``mask_visib`` (H, W) bool = (label == obj_id)."""

    obj_id: int
    R_cam_obj: np.ndarray
    t_cam_obj_m: np.ndarray
    t_cam_obj_mm: np.ndarray
    mask_visib: np.ndarray


@dataclass(frozen=True, eq=False)
class WrittenYcbFrame:
    video_id: int
    frame_id: int
    K: np.ndarray
    rgb: np.ndarray
    depth_mm: np.ndarray
    label: np.ndarray
    instances: tuple[WrittenYcbInstance, ...]


@dataclass(frozen=True, eq=False)
class TinyYcbv:
    root: Path
    frames: tuple[WrittenYcbFrame, ...]
    image_sets: dict[str, list[tuple[int, int]]]

    def frame(self, video_id: int, frame_id: int) -> WrittenYcbFrame:
        for f in self.frames:
            if (f.video_id, f.frame_id) == (video_id, frame_id):
                return f
        raise KeyError((video_id, frame_id))

    def meta_path(self, video_id: int, frame_id: int) -> Path:
        return self.root / "data" / f"{video_id:04d}" / f"{frame_id:06d}-meta.mat"


def write_tiny_ycbv(root: str | os.PathLike[str]) -> TinyYcbv:
    """Write a tiny original-layout YCB-Video folder (2 videos, 3 frames, classes 1, 15 and 21).

    ``-meta.mat`` holds poses (3, 4, N) in metres, cls_indexes (N, 1) 1-based, intrinsic_matrix,
    factor_depth 10000; depth png = metres x 10000; ``-label.png`` pixels = class id. Models: ``points.xyz``
    (metres) for the classes used, ``image_sets/`` with train, keyframe, val and classes.
    """
    import cv2
    import scipy.io

    root = Path(root)
    meshes = _meshes()
    shape_of = {1: meshes[2], 15: meshes[1], 21: meshes[1]}  # a can is a cylinder; drill and brick boxes
    rng = np.random.default_rng(7)
    frames = []
    for (video_id, frame_id), specs in _YCB_FRAMES.items():
        folder = root / "data" / f"{video_id:04d}"
        folder.mkdir(parents=True, exist_ok=True)
        items = []
        for (cls, u, v, z, rv) in specs:
            R = _rotation(rv)
            t_m = z * np.linalg.inv(K_TINY) @ np.array([u, v, 1.0])
            mask = _hull_mask(np.asarray(shape_of[cls].vertices), R, t_m * 1000.0, K_TINY)
            items.append((cls, R, t_m, mask))
        label = np.zeros((HEIGHT, WIDTH), np.uint8)
        depth_m = np.full((HEIGHT, WIDTH), BACKGROUND_MM / 1000.0)
        rgb = rng.integers(0, 60, size=(HEIGHT, WIDTH, 3), dtype=np.uint8)
        for cls, _, t_m, mask in sorted(items, key=lambda it: -it[2][2]):  # far to near
            label[mask] = cls
            depth_m[mask] = t_m[2]
            rgb[mask] = (10 * cls, 100, 200)
        depth_png = np.round(depth_m * YCB_FACTOR_DEPTH).astype(np.uint16)
        stem = folder / f"{frame_id:06d}"
        cv2.imwrite(f"{stem}-color.png", rgb[:, :, ::-1])
        cv2.imwrite(f"{stem}-depth.png", depth_png)
        cv2.imwrite(f"{stem}-label.png", label)
        poses = np.stack([np.hstack([R, t_m[:, None]]) for _, R, t_m, _ in items], axis=2)  # (3, 4, N)
        if poses.shape[2] == 1:
            poses = poses[:, :, 0]  # (3, 4): MATLAB, which wrote the release, drops trailing singleton dims
        centers = np.array([K_TINY @ t_m / t_m[2] for _, _, t_m, _ in items])[:, :2]
        scipy.io.savemat(
            f"{stem}-meta.mat",
            {
                "poses": poses,
                "cls_indexes": np.array([[cls] for cls, *_ in items], dtype=np.float64),  # (N, 1)
                "intrinsic_matrix": K_TINY,
                "factor_depth": np.array([[YCB_FACTOR_DEPTH]]),
                "center": centers,
                "rotation_translation_matrix": np.hstack([np.eye(3), np.zeros((3, 1))]),
            },
        )
        frames.append(
            WrittenYcbFrame(
                video_id=video_id,
                frame_id=frame_id,
                K=K_TINY.copy(),
                rgb=rgb,
                depth_mm=depth_png.astype(np.float64) * (1000.0 / YCB_FACTOR_DEPTH),
                label=label,
                instances=tuple(
                    WrittenYcbInstance(cls, R, t_m, t_m * 1000.0, label == cls) for cls, R, t_m, _ in items
                ),
            )
        )
    sets = root / "image_sets"
    sets.mkdir(parents=True, exist_ok=True)
    for name, ids in _YCB_IMAGE_SETS.items():
        (sets / f"{name}.txt").write_text("".join(f"{v:04d}/{f:06d}\n" for v, f in ids))
    (sets / "classes.txt").write_text("\n".join(YCB_CLASSES) + "\n")
    for cls in sorted({cls for specs in _YCB_FRAMES.values() for cls, *_ in specs}):
        model_dir = root / "models" / YCB_CLASSES[cls - 1]
        model_dir.mkdir(parents=True, exist_ok=True)
        np.savetxt(model_dir / "points.xyz", np.asarray(shape_of[cls].vertices) / 1000.0, fmt="%.6f")
    return TinyYcbv(root=root, frames=tuple(frames), image_sets={k: list(v) for k, v in _YCB_IMAGE_SETS.items()})


def cube_corners_set() -> dict:
    """A valid raw keypoint set: the 8 corners of a 100 mm cube with the paper's 12 edges."""
    xyz = [[x, y, z] for z in (-50, 50) for x, y in ((50, 50), (-50, 50), (-50, -50), (50, -50))]
    edges = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
    return {
        "schema_version": 1,
        "object": {"name": "cube", "obj_id": 1},
        "mesh": {"file": "cube.ply", "units": "mm"},
        "keypoints": [{"name": f"c{i}", "xyz": p} for i, p in enumerate(xyz)],
        "edges": edges,
        "provenance": {"method": "manual", "created": "2026-01-01T00:00:00Z", "modified": "2026-01-01T00:00:00Z"},
    }


def write_ycbv_drill_obj(tiny: TinyYcbv) -> Path:
    """models/035_power_drill/textured_simple.obj of a tiny YCB-Video root: class 15's box (BOX_EXTENTS_MM, as
    its points.xyz) in METRES, naming an .mtl that is not there, as the release's untextured meshes do."""
    import trimesh

    path = tiny.root / "models" / "035_power_drill" / "textured_simple.obj"
    box = trimesh.creation.box(extents=np.asarray(BOX_EXTENTS_MM) / 1000.0)
    path.write_text("mtllib ./textured_simple.obj.mtl\n" + box.export(file_type="obj"))
    return path


def write_png_bomb(path: str | os.PathLike[str], side: int = 16000) -> Path:
    """A real, valid grey PNG of ``side`` x ``side`` zero pixels (a decompression bomb: 16000 px a side is
    about 250 KB on disk, 256 MB decoded), compressed row by row so that writing it never holds the image."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    comp = zlib.compressobj(9)
    row = bytes(side + 1)  # filter byte 0, then the zero pixels
    idat = b"".join(comp.compress(row) for _ in range(side)) + comp.flush()
    path = Path(path)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", idat) + chunk(b"IEND", b""))
    return path
