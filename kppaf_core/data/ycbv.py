"""Reader for the ORIGINAL YCB-Video release (PoseCNN's layout), into the same ``Frame`` / ``Instance`` as BOP.

Layout::

    <root>/data/<video:04d>/<frame:06d>-color.png    RGB
    <root>/data/<video:04d>/<frame:06d>-depth.png    uint16, depth png / factor_depth = metres
    <root>/data/<video:04d>/<frame:06d>-label.png    uint8, pixel = class id of the visible object, 0 = none
    <root>/data/<video:04d>/<frame:06d>-meta.mat     poses (3, 4, N) in METRES, cls_indexes (N, 1) 1-based,
                                                     intrinsic_matrix (3, 3), factor_depth (e.g. 10000)
    <root>/image_sets/<name>.txt                     optional: lines "NNNN/NNNNNN" (train, val, keyframe, ...)
    <root>/image_sets/classes.txt                    optional: class folder names, line i = class id i
    <root>/models/<class name>/                      points.xyz (metres), textured.obj, ...

Everything is converted at this edge to the core's units: translations in mm (``t * 1000``), depth in mm
(``depth_scale = 1000 / factor_depth`` mm per png unit), ``obj_id`` = the 1-based class index (the BOP ``ycbv``
object ids are the same numbers). Visible masks come from ``-label.png`` (pixels equal to the class id):
``Instance.mask_visib_path`` is the label image and ``Instance.mask_label`` the class id, so
``Frame.load_mask_visib`` works as for BOP; this layout has no full (amodal) masks.

WARNING: the model frames of this release are NOT those of BOP's ``ycbv`` models. BOP's ``obj_0000NN.ply`` are
in mm and centred on their bounding box; the original YCB-Video models have another origin per object. Poses
read here refer to the original models (``models/<class>/``): do not apply them to BOP ``ycbv`` meshes, nor
BOP ``ycbv`` poses to these meshes, without the per-object offset between the two frames.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from kppaf_core.data.bop import (DatasetError, DatasetSummary, Frame, Instance, SplitSummary, check_pinhole,
                                 pose_problem)

__all__ = ["ALL_FRAMES", "MODEL_FRAME_WARNING", "YCBV_CLASS_NAMES", "YcbVideoDataset"]

_LOG = logging.getLogger(__name__)

MODEL_FRAME_WARNING = (
    "the original YCB-Video models (and the poses in its -meta.mat files) use another origin per object than"
    " BOP's ycbv models (mm, centred on the bounding box): do not mix poses and meshes of the two releases"
    " without the per-object offset"
)

# Class id i (1-based) is YCBV_CLASS_NAMES[i - 1], as in the release's image_sets/classes.txt.
YCBV_CLASS_NAMES: tuple[str, ...] = (
    "002_master_chef_can",
    "003_cracker_box",
    "004_sugar_box",
    "005_tomato_soup_can",
    "006_mustard_bottle",
    "007_tuna_fish_can",
    "008_pudding_box",
    "009_gelatin_box",
    "010_potted_meat_can",
    "011_banana",
    "019_pitcher_base",
    "021_bleach_cleanser",
    "024_bowl",
    "025_mug",
    "035_power_drill",
    "036_wood_block",
    "037_scissors",
    "040_large_marker",
    "051_large_clamp",
    "052_extra_large_clamp",
    "061_foam_brick",
)

_FRAME_RE = re.compile(r"^(\d+)/(\d+)$")
_META_SUFFIX = "-meta.mat"
_MODEL_FILES = ("textured.obj", "textured_simple.obj", "mesh.ply", "textured.ply")
# The pseudo split of every frame under data/ (no image set): what Frame.split says of such frames.
ALL_FRAMES = "data"


def _array(meta: Mapping[str, Any], key: str, path: Path) -> np.ndarray:
    if key not in meta:
        raise DatasetError(f"{path}: {key}: missing")
    value = np.asarray(meta[key])
    if value.dtype.kind not in "iuf":
        raise DatasetError(f"{path}: {key}: expected numbers, got an array of {value.dtype}")
    if not np.all(np.isfinite(value)):
        raise DatasetError(f"{path}: {key}: expected finite numbers")
    return value.astype(np.float64)


class YcbVideoDataset:
    """The original YCB-Video dataset at ``root`` (the folder holding ``data/``).

    See the module docstring: poses are converted to mm, and they refer to the ORIGINAL YCB-Video model
    frames, not to BOP's ``ycbv`` models.
    """

    def __init__(self, root: str | os.PathLike[str], *, data_dir: str = "data") -> None:
        self.root = Path(root)
        self.data_dir = self.root / data_dir
        if not self.data_dir.is_dir():
            raise DatasetError(f"{self.data_dir}: not a folder (expected YCB-Video's data/<video>/ folders)")

    layout = "ycbv"
    default_split = ALL_FRAMES
    """The split ``kppaf eval`` / ``inspect`` use when given none: every frame under ``data/``."""

    def __repr__(self) -> str:
        return f"YcbVideoDataset({str(self.root)!r})"

    @property
    def name(self) -> str:
        """``ycbv``: the BOP name of this dataset (its object ids are the same class numbers)."""
        return "ycbv"

    # -- what BopDataset offers too (train, eval and inspect use either) -----------------------------------

    def splits(self) -> list[str]:
        """``data`` (every frame under ``data/``) and the names of ``image_sets/*.txt``."""
        return [ALL_FRAMES] + [s for s in self.image_sets() if s != ALL_FRAMES]

    def models_info(self, folder: str = "models") -> Mapping[int, Any]:
        """Empty: this layout has no models_info.json (diameters come from the meshes, no symmetries)."""
        return {}

    def obj_ids(self) -> list[int]:
        """Class ids (1-based) with a folder in ``models/``, ascending."""
        return [oid for oid, name in self.class_names().items() if (self.root / "models" / name).is_dir()]

    def camera(self) -> None:
        """None: each frame's ``-meta.mat`` holds its intrinsics."""
        return None

    # -- listing -------------------------------------------------------------------------------------------

    def image_sets(self) -> list[str]:
        """Names of ``image_sets/*.txt`` frame lists (``train``, ``val``, ``keyframe``, ...), sorted."""
        folder = self.root / "image_sets"
        if not folder.is_dir():
            return []
        return sorted(p.stem for p in folder.glob("*.txt") if p.stem != "classes")

    def video_ids(self) -> list[int]:
        """Numeric folder names under ``data/``, ascending."""
        with os.scandir(self.data_dir) as entries:
            return sorted(int(e.name) for e in entries if e.is_dir() and e.name.isdigit())

    def frame_ids(self, image_set: str | None = None) -> list[tuple[int, int]]:
        """(video_id, frame_id) pairs of an image set, in file order; of every ``-meta.mat`` if None."""
        if image_set is None:
            ids = []
            for video_id in self.video_ids():
                folder = self.data_dir / f"{video_id:04d}"
                with os.scandir(folder) as entries:
                    names = [e.name for e in entries if e.name.endswith(_META_SUFFIX)]
                for name in names:
                    stem = name[: -len(_META_SUFFIX)]
                    if stem.isdigit():
                        ids.append((video_id, int(stem)))
            return sorted(ids)
        return self._read_image_set(image_set)

    def _image_set_path(self, image_set: str) -> Path:
        if isinstance(image_set, str) and image_set.endswith(".txt") and ("/" in image_set or "\\" in image_set):
            path = Path(image_set)  # a frame list of the user's, outside the (perhaps read-only) root
            if not path.is_file():
                raise DatasetError(f"{path}: file not found (a frame list: lines 'NNNN/NNNNNN')")
            return path
        if not isinstance(image_set, str) or not image_set or "/" in image_set or "\\" in image_set:
            raise ValueError(f"image_set: expected a name such as 'keyframe' or a path to a .txt frame list, "
                             f"got {image_set!r}")
        name = image_set[:-4] if image_set.endswith(".txt") else image_set
        path = self.root / "image_sets" / f"{name}.txt"
        if not path.is_file():
            raise DatasetError(f"{path}: file not found; image sets: {self.image_sets()}")
        return path

    def _read_image_set(self, image_set: str) -> list[tuple[int, int]]:
        path = self._image_set_path(image_set)
        ids = []
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            line = line.strip()
            if not line:
                continue
            m = _FRAME_RE.match(line)
            if m is None:
                raise DatasetError(f"{path}: line {lineno}: expected 'NNNN/NNNNNN' (video/frame), got {line!r}")
            ids.append((int(m.group(1)), int(m.group(2))))
        return ids

    # -- frames --------------------------------------------------------------------------------------------

    def _stem(self, video_id: int, frame_id: int) -> Path:
        return self.data_dir / f"{video_id:04d}" / f"{frame_id:06d}"

    def frames(
        self,
        image_set: str | None = None,
        *,
        video_ids: Iterable[int] | None = None,
        obj_id: int | None = None,
    ) -> Iterator[Frame]:
        """Frames of an image set (all of ``data/`` if None), with poses in mm and 1-based ``obj_id``.

        Reads each frame's ``-meta.mat`` when the iteration reaches it; no image is read. ``Frame.split`` is
        the image set's name (``"data"`` without one), ``scene_id`` the video, ``im_id`` the frame number.
        ``obj_id``: keep only that class's instances and skip frames without it.
        """
        if obj_id is not None and (isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer))):
            raise ValueError(f"obj_id: expected an integer or None, got {obj_id!r}")
        if image_set == ALL_FRAMES:
            image_set = None
        ids = self.frame_ids(image_set)
        if video_ids is not None:
            wanted = {int(v) for v in video_ids}
            ids = [i for i in ids if i[0] in wanted]
        split = "data" if image_set is None else Path(image_set).name.removesuffix(".txt")
        _LOG.debug("%s: %d frames in %r", self.root, len(ids), split)
        return self._iter_frames(split, ids, None if obj_id is None else int(obj_id))

    def _iter_frames(self, split: str, ids: list[tuple[int, int]], obj_id: int | None) -> Iterator[Frame]:
        for video_id, frame_id in ids:
            frame = self.read_frame(video_id, frame_id, split=split)
            if obj_id is not None:
                kept = tuple(i for i in frame.instances if i.obj_id == obj_id)
                if not kept:
                    continue
                frame = dataclasses.replace(frame, instances=kept)
            yield frame

    def read_frame(self, video_id: int, frame_id: int, *, split: str = "data") -> Frame:
        """One frame from its ``-meta.mat``; poses converted to mm. No image is read."""
        import scipy.io  # imported where used

        stem = self._stem(video_id, frame_id)
        meta_path = stem.with_name(stem.name + _META_SUFFIX)
        if not meta_path.is_file():
            raise DatasetError(f"{meta_path}: file not found (video {video_id}, frame {frame_id})")
        try:
            meta = scipy.io.loadmat(str(meta_path))
        except Exception as e:  # scipy raises ValueError, TypeError, OSError... on a broken file
            raise DatasetError(f"{meta_path}: cannot read as a MATLAB file: {e}") from e

        poses = _array(meta, "poses", meta_path)
        if poses.shape == (3, 4):  # MATLAB drops a trailing singleton dimension: one instance
            poses = poses[:, :, None]
        if poses.ndim != 3 or poses.shape[:2] != (3, 4):
            raise DatasetError(f"{meta_path}: poses: expected shape (3, 4, N), got {poses.shape}")
        cls = _array(meta, "cls_indexes", meta_path).ravel()
        if len(cls) != poses.shape[2]:
            raise DatasetError(
                f"{meta_path}: cls_indexes: expected {poses.shape[2]} class ids (one per pose), got {len(cls)}"
            )
        if not np.all(cls == np.round(cls)) or np.any(cls < 1):
            raise DatasetError(f"{meta_path}: cls_indexes: expected 1-based integer class ids, got {cls.tolist()}")
        K = _array(meta, "intrinsic_matrix", meta_path)
        if K.shape != (3, 3):
            raise DatasetError(f"{meta_path}: intrinsic_matrix: expected shape (3, 3), got {K.shape}")
        check_pinhole(K, meta_path, "intrinsic_matrix")  # the same rule as BOP's cam_K
        factor = _array(meta, "factor_depth", meta_path).ravel()
        if factor.shape != (1,) or factor[0] <= 0:
            raise DatasetError(f"{meta_path}: factor_depth: expected one positive number, got {factor.tolist()}")

        for i in range(poses.shape[2]):  # the same rule as BOP's cam_R_m2c / cam_t_m2c
            bad = pose_problem(poses[:, :3, i], poses[:, 3, i] * 1000.0)
            if bad is not None:
                field_ = f"poses[:, :3, {i}]" if bad[0] == "R" else f"poses[:, 3, {i}]"
                raise DatasetError(f"{meta_path}: {field_} ({'R' if bad[0] == 'R' else 't'} of cls_indexes "
                                   f"{int(cls[i])}): {bad[1]}")
        label_path = stem.with_name(stem.name + "-label.png")
        label = label_path if label_path.is_file() else None
        instances = tuple(
            Instance(
                obj_id=int(c),
                gt_id=i,
                R_cam_obj=poses[:, :3, i],
                t_cam_obj_mm=poses[:, 3, i] * 1000.0,  # metres -> mm
                mask_visib_path=label,
                mask_label=int(c),
            )
            for i, c in enumerate(cls)
        )
        color = stem.with_name(stem.name + "-color.png")
        depth = stem.with_name(stem.name + "-depth.png")
        return Frame(
            split=split,
            scene_id=int(video_id),
            im_id=int(frame_id),
            K=K,
            depth_scale=1000.0 / float(factor[0]),  # png / factor_depth = metres
            rgb_path=color if color.is_file() else None,
            depth_path=depth if depth.is_file() else None,
            instances=instances,
            layout="ycbv",
        )

    def summary(self, image_set: str | None = None) -> DatasetSummary:
        """Videos, frames and instances per class of an image set (all of ``data/`` if None)."""
        videos = set()
        frames = 0
        counts: dict[int, int] = {}
        for frame in self.frames(image_set):
            videos.add(frame.scene_id)
            frames += 1
            for inst in frame.instances:
                counts[inst.obj_id] = counts.get(inst.obj_id, 0) + 1
        name = "data" if image_set is None else image_set.removesuffix(".txt")
        return DatasetSummary(root=self.root, splits=(SplitSummary(name, len(videos), frames, counts),))

    # -- models (original YCB-Video frames!) ---------------------------------------------------------------

    def class_names(self) -> dict[int, str]:
        """class id (1-based) -> class folder name, from ``image_sets/classes.txt`` or the known 21 names."""
        path = self.root / "image_sets" / "classes.txt"
        if not path.is_file():
            return {i + 1: name for i, name in enumerate(YCBV_CLASS_NAMES)}
        names = [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
        return {i + 1: name for i, name in enumerate(names)}

    def _model_dir(self, obj_id: int) -> Path:
        names = self.class_names()
        if obj_id not in names:
            raise DatasetError(
                f"{self.root / 'image_sets' / 'classes.txt'}: no class {obj_id} (ids 1..{len(names)});"
                f" note: {MODEL_FRAME_WARNING}"
            )
        return self.root / "models" / names[obj_id]

    def model_path(self, obj_id: int) -> Path:
        """The model of class ``obj_id`` in ``models/<class>/``, in METRES: textured.obj, else
        textured_simple.obj (else mesh.ply, textured.ply), else points.xyz (points only: enough for the
        metrics, not for rendering or the keypoint surface check).

        WARNING: the mesh is in the original YCB-Video model frame, which the poses of this reader refer to;
        BOP's ``ycbv`` models use another origin per object.
        """
        if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id < 1:
            raise ValueError(f"obj_id: expected a 1-based class index, got {obj_id!r}")
        folder = self._model_dir(int(obj_id))
        for name in (*_MODEL_FILES, "points.xyz"):
            if (folder / name).is_file():
                return folder / name
        raise DatasetError(
            f"{folder}: no model file ({', '.join(_MODEL_FILES)}, points.xyz) for class {obj_id};"
            f" note: {MODEL_FRAME_WARNING}"
        )

    def load_model_mm(self, obj_id: int) -> Any:
        """The model of class ``obj_id`` as a ``trimesh.Trimesh`` in mm (converted from the release's metres).

        From ``points.xyz`` (no mesh file): a Trimesh of the points with no faces.
        """
        import trimesh

        path = self.model_path(obj_id)
        if path.name == "points.xyz":
            return trimesh.Trimesh(vertices=self.model_points_mm(obj_id), faces=np.zeros((0, 3), int), process=False)
        from kppaf_core.objects.mesh import MeshError, load_mesh

        try:
            return load_mesh(path, "m").mesh
        except MeshError as e:
            # The release's textured_simple.obj name an .mtl it does not ship: the geometry is all a dataset
            # reader needs, so read it without the materials (kppaf fps / author still refuse such a file).
            if "material library" not in str(e) and "texture" not in str(e):
                raise DatasetError(f"{e} (class {obj_id}); note: {MODEL_FRAME_WARNING}") from None
            _LOG.info("%s: read without its materials (%s)", path, e)
            try:
                return load_mesh(path, "m", geometry_only=True).mesh
            except MeshError as err:
                raise DatasetError(f"{err} (class {obj_id})") from None

    def model_points_mm(self, obj_id: int) -> np.ndarray:
        """(N, 3) float64 model points of ``models/<class>/points.xyz``, converted from metres to mm.

        WARNING: in the original YCB-Video model frame, not BOP's ``ycbv`` frame (see the module docstring).
        """
        path = self._model_dir(obj_id) / "points.xyz"
        if not path.is_file():
            raise DatasetError(f"{path}: file not found (class {obj_id}); note: {MODEL_FRAME_WARNING}")
        try:
            pts = np.loadtxt(path, dtype=np.float64, ndmin=2)
        except ValueError as e:
            raise DatasetError(f"{path}: expected lines of 3 numbers (x y z in metres): {e}") from e
        if pts.shape[1] != 3 or len(pts) == 0:
            raise DatasetError(f"{path}: expected lines of 3 numbers (x y z in metres), got shape {pts.shape}")
        return pts * 1000.0
