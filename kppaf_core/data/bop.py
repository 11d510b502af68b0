"""Readers for datasets in the BOP format, and the BOP results CSV.

Layout (thodan/bop_toolkit ``docs/bop_datasets_format.md``)::

    <root>/camera.json                      optional: width, height, fx, fy, cx, cy, depth_scale
    <root>/models/models_info.json          per obj_id: diameter, min_x/y/z, size_x/y/z, symmetries
    <root>/models/obj_000001.ply            meshes in mm, centred on their bounding box
    <root>/test_targets_bop19.json          optional: [{scene_id, im_id, obj_id, inst_count}, ...]
    <root>/<split>/<scene_id:06d>/scene_camera.json   {im_id: {cam_K, depth_scale, [cam_R_w2c, cam_t_w2c]}}
    <root>/<split>/<scene_id:06d>/scene_gt.json       {im_id: [{obj_id, cam_R_m2c, cam_t_m2c}, ...]}
    <root>/<split>/<scene_id:06d>/scene_gt_info.json  optional: {im_id: [{bbox_obj, visib_fract, ...}, ...]}
    <root>/<split>/<scene_id:06d>/rgb|gray/<im_id:06d>.png|.jpg|.tif
    <root>/<split>/<scene_id:06d>/depth/<im_id:06d>.png
    <root>/<split>/<scene_id:06d>/mask[_visib]/<im_id:06d>_<gt_id:06d>.png

Everything is in millimetres, as BOP: ``T_cam_obj`` is BOP's ``cam_R_m2c`` / ``cam_t_m2c``,
``p_cam = R_cam_obj @ p_obj + t_cam_obj_mm``. Listing frames reads the scene JSON files only (each once per
iteration); images are read when a ``Frame.load_*`` method is called. Nothing is cached between calls except a
dataset's own ``models_info`` / ``camera`` and, for ``frame_index``, where each image's entries lie in its scene's
tables and the last frames it built. Every missing or malformed file raises ``DatasetError`` naming the file and
the field.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import struct
import threading
import types
import warnings
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from kppaf_core.atomic import atomic_write_text
from kppaf_core.config import MAX_IMAGE_SIDE, MAX_RESULTS_CSV_BYTES, MAX_RESULTS_ROWS, MAX_TRANSLATION_MM
from kppaf_core.data.frame_index import FrameIndex
from kppaf_core.geometry import are_rotations, rigid, rotation_problem

if TYPE_CHECKING:
    from kppaf_core.objects.symmetry import ContinuousSymmetry

__all__ = [
    "RESULTS_CSV_HEADER",
    "BopDataset",
    "Camera",
    "DatasetError",
    "DatasetSummary",
    "ImageTooLarge",
    "Frame",
    "Instance",
    "ModelInfo",
    "PoseResult",
    "SplitSummary",
    "Target",
    "check_pinhole",
    "image_size",
    "pose_problem",
    "read_image",
    "read_results_csv",
    "results_csv_name",
    "write_results_csv",
]

_LOG = logging.getLogger(__name__)

RESULTS_CSV_HEADER = "scene_id,im_id,obj_id,score,R,t,time"
_CSV_COLUMNS = tuple(RESULTS_CSV_HEADER.split(","))

# Image extensions in the order we prefer them when several files share a stem.
_IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
_SCENE_DIR_RE = re.compile(r"^\d+$")


class DatasetError(ValueError):
    """A dataset file is missing or malformed. The message names the file and the field."""


# ----------------------------------------------------------------------------------------------------------
# Validation helpers. `where` is a file path, `field` a JSON path such as "'3'[0].cam_R_m2c".


def _fail(where: Path | str, field_: str | None, msg: str) -> DatasetError:
    return DatasetError(f"{where}: {field_}: {msg}" if field_ else f"{where}: {msg}")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_name(v: Any) -> str:
    return "null" if v is None else type(v).__name__


def _numbers(value: Any, n: int, where: Path | str, field_: str) -> np.ndarray:
    """A JSON list of `n` finite numbers -> (n,) float64."""
    if not isinstance(value, list):
        raise _fail(where, field_, f"expected a list of {n} numbers, got {_type_name(value)}")
    if len(value) != n:
        raise _fail(where, field_, f"expected {n} numbers, got {len(value)}")
    for i, v in enumerate(value):
        if not _is_number(v):
            raise _fail(where, field_, f"expected {n} numbers, got {v!r} at index {i}")
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise _fail(where, field_, f"expected {n} finite numbers, got {value!r}")
    return arr


def _number(value: Any, where: Path | str, field_: str) -> float:
    if not _is_number(value) or not math.isfinite(value):
        raise _fail(where, field_, f"expected a finite number, got {value!r}")
    return float(value)


def _integer(value: Any, where: Path | str, field_: str) -> int:
    # Integral floats (1.0) are accepted: some tools write every number as a float.
    if isinstance(value, bool) or not (
        isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    ):
        raise _fail(where, field_, f"expected an integer, got {value!r}")
    return int(value)


def _bbox(value: Any, where: Path | str, field_: str) -> tuple[int, int, int, int]:
    arr = _numbers(value, 4, where, field_)
    if not np.all(arr == np.round(arr)):
        raise _fail(where, field_, f"expected 4 integers [x, y, w, h], got {value!r}")
    x, y, w, h = (int(v) for v in arr)
    return (x, y, w, h)


def mask_bbox(mask: np.ndarray) -> list[int]:
    """BOP's ``[x, y, w, h]`` of a boolean ``(H, W)`` mask (scene_gt_info's ``bbox_obj`` / ``bbox_visib``);
    ``[-1, -1, -1, -1]`` when it is empty, as BOP writes it."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    x0, y0 = int(xs.min()), int(ys.min())
    return [x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1]


def _require(entry: Mapping[str, Any], key: str, where: Path | str, prefix: str) -> Any:
    if key not in entry:
        raise _fail(where, f"{prefix}.{key}" if prefix else key, "missing")
    return entry[key]


def _mapping(value: Any, where: Path | str, field_: str | None) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _fail(where, field_ or "top level", f"expected a JSON object, got {_type_name(value)}")
    return value


def _id_key(key: str, where: Path | str, what: str = "an image id") -> int:
    if not isinstance(key, str) or not key.strip().isdigit():
        raise _fail(where, repr(key), f"expected {what} (a non-negative integer) as key")
    return int(key)


def _read_text(path: Path, encoding: str = "utf-8") -> str:
    try:
        return path.read_text(encoding=encoding)
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read: {e}") from e


def _load_json(path: Path) -> Any:
    text = _read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise DatasetError(
            f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})"
        ) from None
    except RecursionError:
        raise DatasetError(f"{path}: JSON nested too deeply to be a BOP file") from None


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _as_array(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)  # copy: the frozen object owns its arrays
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite numbers")
    return _readonly(arr)


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # frozen dataclasses normalise their fields in __post_init__


# ----------------------------------------------------------------------------------------------------------
# Frames and instances


@dataclass(frozen=True, eq=False)
class Instance:
    """One annotated object instance in one frame.

    ``R_cam_obj``: (3, 3) float64 and ``t_cam_obj_mm``: (3,) float64, model to camera (BOP's ``cam_R_m2c``,
    ``cam_t_m2c``). ``gt_id`` is the index in the frame's ``scene_gt.json`` list (mask file names use it).
    The ``scene_gt_info.json`` fields are None when that file is absent; BOP writes
    ``bbox_visib = (-1, -1, -1, -1)`` for an instance with no visible pixel.
    ``mask_label``: None for BOP's binary masks (pixel > 0); for a label image (YCB-Video's ``-label.png``)
    the value whose pixels form the mask.
    """

    obj_id: int
    gt_id: int
    R_cam_obj: np.ndarray
    t_cam_obj_mm: np.ndarray
    visib_fract: float | None = None
    bbox_obj: tuple[int, int, int, int] | None = None
    bbox_visib: tuple[int, int, int, int] | None = None
    px_count_all: int | None = None
    px_count_visib: int | None = None
    mask_path: Path | None = None
    mask_visib_path: Path | None = None
    mask_label: int | None = None

    def __post_init__(self) -> None:
        for name in ("obj_id", "gt_id", "mask_label", "px_count_all", "px_count_visib"):
            value = getattr(self, name)
            if value is None and name not in ("obj_id", "gt_id"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{name}: expected a non-negative integer, got {value!r}")
            _set(self, name, int(value))
        if self.visib_fract is not None:
            _set(self, "visib_fract", float(self.visib_fract))
        _set(self, "R_cam_obj", _as_array(self.R_cam_obj, (3, 3), "R_cam_obj"))
        _set(self, "t_cam_obj_mm", _as_array(self.t_cam_obj_mm, (3,), "t_cam_obj_mm"))
        for name in ("bbox_obj", "bbox_visib"):
            value = getattr(self, name)
            if value is not None:
                box = tuple(int(v) for v in value)
                if len(box) != 4:
                    raise ValueError(f"{name}: expected (x, y, w, h), got {value!r}")
                _set(self, name, box)

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(4, 4) float64 homogeneous model-to-camera transform, translation in mm."""
        return rigid(self.R_cam_obj, self.t_cam_obj_mm)


@dataclass(frozen=True, eq=False)
class Frame:
    """One image with its camera and annotations. Images are read only by the ``load_*`` methods.

    ``K``: (3, 3) float64 intrinsics in pixels. ``depth_scale``: mm per depth-png unit (None if unknown).
    ``split``: the BOP split (or the YCB-Video image set). ``T_cam_world``: (4, 4) mm, from BOP's optional
    ``cam_R_w2c`` / ``cam_t_w2c``, else None. ``instances`` may be filtered (e.g. by object): each keeps its
    ``gt_id``. ``layout``: the dataset's, ``bop`` or ``ycbv`` (YCB-Video's original release), for messages.
    """

    split: str
    scene_id: int
    im_id: int
    K: np.ndarray
    depth_scale: float | None
    rgb_path: Path | None
    depth_path: Path | None
    instances: tuple[Instance, ...] = ()
    T_cam_world: np.ndarray | None = field(default=None)
    layout: str = "bop"

    def __post_init__(self) -> None:
        _set(self, "K", _as_array(self.K, (3, 3), "K"))
        if self.T_cam_world is not None:
            _set(self, "T_cam_world", _as_array(self.T_cam_world, (4, 4), "T_cam_world"))
        if self.depth_scale is not None:
            scale = float(self.depth_scale)
            if not (math.isfinite(scale) and scale > 0):
                raise ValueError(f"depth_scale: expected a positive number, got {self.depth_scale!r}")
            _set(self, "depth_scale", scale)
        instances = tuple(self.instances)
        for i, inst in enumerate(instances):
            if not isinstance(inst, Instance):
                raise ValueError(f"instances[{i}]: expected an Instance, got {type(inst).__name__}")
        _set(self, "instances", instances)

    def _where(self) -> str:
        if self.layout == "ycbv":
            return f"video {self.scene_id:04d} frame {self.im_id:06d}"
        return f"split {self.split!r} scene {self.scene_id} image {self.im_id}"

    def instance(self, gt_id: int) -> Instance:
        """The instance with this ``gt_id``; ValueError if the frame has none."""
        for inst in self.instances:
            if inst.gt_id == gt_id:
                return inst
        raise ValueError(
            f"{self._where()}: no instance with gt_id {gt_id}; gt_ids: {[i.gt_id for i in self.instances]}"
        )

    def load_rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB. Gray images are repeated into 3 channels; 16-bit images scaled to 8 bit."""
        if self.rgb_path is None:
            if self.layout == "ycbv":
                raise DatasetError(f"{self._where()}: no {self.im_id:06d}-color.png beside its -meta.mat")
            raise DatasetError(f"{self._where()}: no rgb/ or gray/ image in the dataset")
        img = read_image(self.rgb_path)
        if img.dtype == np.uint16:
            img = (img.astype(np.uint32) * 255 // 65535).astype(np.uint8)
        elif img.dtype != np.uint8:
            raise DatasetError(f"{self.rgb_path}: expected an 8- or 16-bit image, got {img.dtype}")
        if img.ndim == 2:
            return np.repeat(img[:, :, None], 3, axis=2)
        if img.ndim == 3 and img.shape[2] == 1:
            return np.repeat(img, 3, axis=2)
        if img.ndim == 3 and img.shape[2] in (3, 4):
            return np.ascontiguousarray(img[:, :, 2::-1])  # OpenCV's BGR(A) -> RGB, alpha dropped
        raise DatasetError(f"{self.rgb_path}: expected a gray or colour image, got shape {img.shape}")

    def load_depth_mm(self) -> np.ndarray:
        """(H, W) float32 depth in mm: depth png x ``depth_scale``; 0 where the sensor had no reading."""
        if self.depth_path is None:
            raise DatasetError(f"{self._where()}: no depth/ image in the dataset")
        if self.depth_scale is None:
            raise DatasetError(
                f"{self._where()}: depth_scale unknown (neither scene_camera.json nor camera.json gives it)"
            )
        depth = read_image(self.depth_path)
        if depth.ndim != 2:
            raise DatasetError(f"{self.depth_path}: expected a single-channel depth image, got {depth.shape}")
        if self.rgb_path is not None:
            wh = image_size(self.rgb_path)  # the header only: the colour image is not decoded
            if (depth.shape[1], depth.shape[0]) != wh:
                raise DatasetError(
                    f"{self.depth_path}: depth image of {depth.shape[1]}x{depth.shape[0]} px, but the colour image "
                    f"{self.rgb_path} is {wh[0]}x{wh[1]} px ({self._where()})")
        return depth.astype(np.float32) * np.float32(self.depth_scale)

    def load_mask_visib(self, gt_id: int) -> np.ndarray:
        """(H, W) bool: the visible pixels of instance ``gt_id``."""
        inst = self.instance(gt_id)
        if inst.mask_visib_path is None:
            raise DatasetError(f"{self._where()} gt_id {gt_id}: no mask_visib file in the dataset")
        return self._mask(inst.mask_visib_path, inst.mask_label)

    def load_mask(self, gt_id: int) -> np.ndarray:
        """(H, W) bool: all pixels of instance ``gt_id``, occluded ones included (BOP's ``mask/``)."""
        inst = self.instance(gt_id)
        if inst.mask_path is None:
            raise DatasetError(
                f"{self._where()} gt_id {gt_id}: no full (amodal) mask file in the dataset"
                " (use load_mask_visib for the visible part)"
            )
        return self._mask(inst.mask_path, inst.mask_label)

    def _mask(self, path: Path, label: int | None) -> np.ndarray:
        """A mask (or a label image's pixels of ``label``), of the colour image's size."""
        mask = _load_mask(path, label)
        if self.rgb_path is not None:
            w, h = image_size(self.rgb_path)
            if mask.shape != (h, w):
                raise DatasetError(f"{path}: mask of {mask.shape[1]}x{mask.shape[0]} px, but the colour image "
                                   f"{self.rgb_path} is {w}x{h} px ({self._where()})")
        return mask


# ----------------------------------------------------------------------------------------------------------
# Image files, read with a bound on their size: a PNG of 748 KB can hold 16000x16000 pixels (a decompression
# bomb, 768 MB decoded; PIL and OpenCV stop only well past that, with their own errors). Every reader of a
# frame's images (colour, depth, masks, label images; eval, train, predict, inspect) reads the size from the
# file's header first (PNG and JPEG parsed here, other formats through PIL's lazy open) and refuses an image
# wider or higher than ``config.MAX_IMAGE_SIDE`` before a pixel is decoded.


class ImageTooLarge(DatasetError):
    """An image wider or higher than ``config.MAX_IMAGE_SIDE``; the message names the file and its size."""


_PNG = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (the size is in them); C4, C8 and CC are other segments.
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_size(f) -> tuple[int, int] | None:
    """``(width, height)`` from a JPEG's start-of-frame segment; None when none is found in the first 1,000
    segments (PIL then reads the header)."""
    f.seek(2)
    for _ in range(1000):
        byte, skipped = f.read(1), 0
        while byte and byte != b"\xff" and skipped < 1024:  # garbage between segments: skipped, as decoders do
            byte, skipped = f.read(1), skipped + 1
        while byte == b"\xff":  # fill bytes
            byte = f.read(1)
        if not byte or skipped >= 1024:
            return None
        marker = byte[0]
        if marker in (0x01, *range(0xD0, 0xD8)):  # no length
            continue
        if marker in (0xD9, 0xDA):  # the end, or the image data: no frame header before them
            return None
        head = f.read(2)
        if len(head) < 2:
            return None
        (length,) = struct.unpack(">H", head)
        if length < 2:  # a segment's length counts its own two bytes: a broken file
            return None
        if marker in _SOF:
            body = f.read(5)
            if len(body) < 5:
                return None
            h, w = struct.unpack(">HH", body[1:5])
            return w, h
        f.seek(length - 2, 1)
    return None


def image_size(path: Path | str) -> tuple[int, int]:
    """``(width, height)`` of an image file from its header; ``ImageTooLarge`` past ``MAX_IMAGE_SIDE`` a
    side, ``DatasetError`` when it is missing or no image."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
            size = None
            if head[:8] == _PNG and head[12:16] == b"IHDR":
                size = struct.unpack(">II", head[16:24])
            elif head[:2] == b"\xff\xd8":
                size = _jpeg_size(f)
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read: {e}") from e
    if size is None:
        from PIL import Image

        try:
            with warnings.catch_warnings():  # PIL warns past its own limit: the check below says it plainly
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                with Image.open(path) as im:
                    size = (im.width, im.height)
        except Image.DecompressionBombError as e:
            raise ImageTooLarge(f"{path}: an image larger than {MAX_IMAGE_SIDE} px a side ({e}); "
                                "kppaf reads images up to that size") from None
        except (OSError, ValueError) as e:  # PIL's UnidentifiedImageError is an OSError
            raise DatasetError(f"{path}: cannot decode image ({e})") from None
    w, h = (int(v) for v in size)
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE:
        raise ImageTooLarge(f"{path}: image of {w}x{h} px, larger than kppaf reads ({MAX_IMAGE_SIDE} px a side): "
                            "a decompression bomb, or an image to scale down first")
    return w, h


def read_image(path: Path | str, flags: int | None = None) -> np.ndarray:
    """The pixels of an image file as OpenCV reads them (``cv2.IMREAD_UNCHANGED`` unless ``flags``), after
    :func:`image_size` has checked its size."""
    import cv2  # imported where used

    path = Path(path)
    image_size(path)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if flags is None else flags)
    if img is None:
        raise DatasetError(f"{path}: cannot decode image")
    return img


def _load_mask(path: Path, label: int | None) -> np.ndarray:
    img = read_image(path)
    if img.ndim == 3 and label is not None:  # a label image of class ids has one channel
        raise DatasetError(f"{path}: a label image of {img.shape[2]} channels; expected one channel of class "
                           "ids (a colour rendering of the labels is not one)")
    if img.ndim == 3:
        img = img[:, :, 0]
    return img == label if label is not None else img > 0


class _SceneFiles:
    """File names of one scene folder, listed once, so that finding a frame's images costs no file reads."""

    def __init__(self, scene_dir: Path) -> None:
        self.rgb = self._stems(scene_dir / "rgb") or self._stems(scene_dir / "gray")
        self.depth = self._stems(scene_dir / "depth")
        self.mask = self._stems(scene_dir / "mask")
        self.mask_visib = self._stems(scene_dir / "mask_visib")

    @staticmethod
    def _stems(folder: Path) -> dict[str, Path]:
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except (FileNotFoundError, NotADirectoryError):
            return {}
        stems: dict[str, Path] = {}
        rank: dict[str, int] = {}
        for e in entries:
            stem, ext = os.path.splitext(e.name)
            ext = ext.lower()
            if ext in _IMAGE_EXTS and (stem not in rank or _IMAGE_EXTS.index(ext) < rank[stem]):
                stems[stem] = folder / e.name
                rank[stem] = _IMAGE_EXTS.index(ext)
        return stems


# ----------------------------------------------------------------------------------------------------------
# The lazy index behind BopDataset.frame_index: scene tables scanned, not parsed; one frame's entries parsed
# when the frame is asked for.

# A top-level key of a scene table: an image id. Nested keys are names (cam_K, obj_id, ...), never digits.
_IMAGE_KEY_RE = re.compile(rb'"(\d+)"\s*:')
# Image ids and every obj_id's value as written (checked to be plain integers after the scan).
_GT_TOKEN_RE = re.compile(rb'"(\d+)"\s*:|"obj_id"\s*:\s*([^,}\s]*)')
_FRAMES_KEPT = 1024  # frames built and kept per split (about 7 kB each with five instances)


def _plain_table(path: Path, last: bytes) -> bytes | None:
    """The bytes of a scene table when they look like one JSON object of bop_toolkit's plain kind: ``{``
    first, ``}`` last and before it the ``last`` character of the last image's entry (``]`` for a list of
    instances, ``}`` for a camera); or ``{}``. Else None: the caller then parses it in full, which names
    any fault as ``frames()`` does."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read: {e}") from e
    head, tail = data[:64].lstrip(), data[-64:].rstrip()  # the ends only: a copy of the whole costs
    if not (head.startswith(b"{") and tail.endswith(b"}")):
        return None
    before = tail[:-1].rstrip()
    if before.endswith(last) or (before.endswith(b"{") and data.strip() == b"{}"):
        return data
    return None


def _key_ids(keys: list[bytes]) -> np.ndarray:
    """``(n,) int64`` of image-id keys as bytes."""
    return np.array(keys, dtype=np.bytes_).astype(np.int64) if len(keys) else np.zeros(0, np.int64)


@dataclass(frozen=True, eq=False)
class _SceneScan:
    """What the index holds of a scene: ``im_ids (N,)`` ascending, ``counts (N,)`` instances per image and
    ``obj_ids`` (sum of counts) in image then ``gt_id`` order; ``frames``: the scene built in full, when its
    tables had to be parsed."""

    im_ids: np.ndarray
    counts: np.ndarray
    obj_ids: np.ndarray
    frames: dict[int, Frame] | None = None


def _gt_entries(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """From ``scene_gt.json``'s text: ``gt_ids (G,)`` its image ids in file order, ``per_entry (G,)`` their
    instance counts and ``objs (M,)`` every obj_id in file order; None when the text is not of the plain
    kind (an obj_id that is not a plain integer, one outside any image's list, an image listed twice)."""
    tokens = np.array(_GT_TOKEN_RE.findall(data), dtype=np.bytes_).reshape(-1, 2)  # (T, 2)
    is_key = tokens[:, 0] != b""  # (T,) image ids; the others are obj_ids
    values = tokens[~is_key, 1]
    if len(values) and not (is_key[0] and np.char.isdigit(values).all()):
        return None
    gt_ids = tokens[is_key, 0].astype(np.int64)  # (G,)
    if len(np.unique(gt_ids)) != len(gt_ids):
        return None
    owner = np.cumsum(is_key)[~is_key] - 1  # (M,) each instance's entry
    return gt_ids, np.bincount(owner, minlength=len(gt_ids)), values.astype(np.int32)


def _scan_gt(path: Path, cam_ids: np.ndarray, cam_path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Per image of ``cam_ids`` (ascending), its instance count ``(N,)`` and every obj_id (image then
    ``gt_id`` order), from ``scene_gt.json``'s text; None when the text is not of the plain kind. An image
    of scene_gt.json that scene_camera.json does not list is an error, as in ``frames()``."""
    data = _plain_table(path, b"]")
    found = _gt_entries(data) if data is not None else None
    if found is None:
        return None
    gt_ids, per_entry, objs = found
    missing = np.setdiff1d(gt_ids, cam_ids)
    if len(missing):
        raise _fail(path, repr(str(missing[0])), f"image not listed in {cam_path.name}")
    starts = np.cumsum(per_entry) - per_entry  # (G,) each entry's first instance
    entry = np.full(len(cam_ids), -1, dtype=np.int64)  # (N,) each camera image's gt entry, -1: none
    entry[np.searchsorted(cam_ids, gt_ids)] = np.arange(len(gt_ids))  # gt_ids are a subset of cam_ids
    has = entry >= 0
    counts = np.zeros(len(cam_ids), dtype=np.int64)
    counts[has] = per_entry[entry[has]]
    first = np.repeat(np.where(has, starts[np.maximum(entry, 0)] if len(gt_ids) else 0, 0), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return counts, objs[first + within]


class _Table:
    """Where each image's entry lies in one scene table, found once; ``entry(im_id)`` parses that entry
    only (the whole table when its text is not of the plain kind, which names any fault)."""

    def __init__(self, path: Path, last: bytes) -> None:
        self.path = path
        self.full: dict[str, Any] | None = None
        data = _plain_table(path, last)
        matches = list(_IMAGE_KEY_RE.finditer(data)) if data is not None else []
        self.ids = _key_ids([m.group(1) for m in matches])
        self.starts = np.array([m.start() for m in matches] + [len(data or b"")], dtype=np.int64)
        self.order = np.argsort(self.ids, kind="stable")
        if data is None or len(np.unique(self.ids)) != len(self.ids):
            self._parse_all()

    def _parse_all(self) -> None:
        self.full = _mapping(_load_json(self.path), self.path, None)

    def image_ids(self) -> np.ndarray:
        """``(n,)`` every image id of the table."""
        if self.full is not None:
            return _key_ids([k.encode() for k in self.full if k.strip().isdigit()])
        return self.ids

    def entry(self, im_id: int) -> tuple[str, Any] | None:
        """``(key as written, value)`` of image ``im_id``, or None when the table has no entry for it."""
        if self.full is not None:
            return next(((k, v) for k, v in self.full.items() if k.strip().isdigit() and int(k) == im_id), None)
        j = int(np.searchsorted(self.ids[self.order], im_id))
        if j >= len(self.ids) or self.ids[self.order[j]] != im_id:
            return None
        n = int(self.order[j])
        with open(self.path, "rb") as f:
            f.seek(int(self.starts[n]))
            body = f.read(int(self.starts[n + 1] - self.starts[n])).rstrip()
        body = body[:-1] if body.endswith(b"," if n + 1 < len(self.ids) else b"}") else b""
        try:
            one = json.loads(b"{" + body + b"}")
        except (json.JSONDecodeError, RecursionError, UnicodeDecodeError):
            one = None
        if not (isinstance(one, dict) and len(one) == 1):
            self._parse_all()  # raises with the line and column of the fault, or reads a table of another kind
            return self.entry(im_id)
        ((key, value),) = one.items()
        return key, value


class _FolderFiles:
    """The image files of one folder of a scene by stem, as ``_SceneFiles`` finds them: listed once; where
    every image name ends in a lower-case extension only the folder is kept, and a frame's file is found
    by trying the extensions in ``_IMAGE_EXTS`` order."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.stems: dict[str, Path] | None = None
        self.any = False
        try:
            with os.scandir(folder) as entries:
                exts = {os.path.splitext(e.name)[1] for e in entries}
        except (FileNotFoundError, NotADirectoryError):
            return
        images = {e for e in exts if e.lower() in _IMAGE_EXTS}
        self.any = bool(images)
        if any(e != e.lower() for e in images):
            self.stems = _SceneFiles._stems(folder)

    def get(self, stem: str) -> Path | None:
        if self.stems is not None:
            return self.stems.get(stem)
        if self.any:
            for ext in _IMAGE_EXTS:
                path = self.folder / (stem + ext)
                if os.path.lexists(path):
                    return path
        return None


class _ProbedFiles:
    """A scene's image folders (``_SceneFiles``' attributes) without a ``Path`` per file."""

    def __init__(self, scene_dir: Path) -> None:
        rgb = _FolderFiles(scene_dir / "rgb")
        self.rgb = rgb if rgb.any else _FolderFiles(scene_dir / "gray")
        self.depth = _FolderFiles(scene_dir / "depth")
        self.mask = _FolderFiles(scene_dir / "mask")
        self.mask_visib = _FolderFiles(scene_dir / "mask_visib")


class _LazySplit:
    """The frames of one split of a ``BopDataset``, built one at a time (``FrameIndex``' loader): each scene
    scanned once, its tables' entry positions and image folders found at its first frame, the last
    ``_FRAMES_KEPT`` frames built kept. Thread-safe."""

    def __init__(self, dataset: "BopDataset", split: str) -> None:
        self.dataset = dataset
        self.split = split
        self._scans: dict[int, _SceneScan] = {}
        self._scene_dirs: dict[int, Path] = {}
        self._tables: dict[tuple[int, str], _Table | None] = {}
        self._files: dict[int, _ProbedFiles] = {}
        self._kept: OrderedDict[tuple[int, int], Frame] = OrderedDict()
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:  # for a DataLoader's worker processes: no lock, nothing kept
        state = dict(self.__dict__)
        state.update(_tables={}, _files={}, _kept=OrderedDict(), _lock=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def scan(self, scene_id: int, scene_dir: Path) -> _SceneScan:
        """The scene's image ids and obj_ids, from its tables' text (parsed in full only when not plain)."""
        cam_path, gt_path = scene_dir / "scene_camera.json", scene_dir / "scene_gt.json"
        cam = _plain_table(cam_path, b"}")
        cam_ids = np.sort(_key_ids(_IMAGE_KEY_RE.findall(cam))) if cam is not None else None
        found = None
        if cam_ids is not None and len(np.unique(cam_ids)) == len(cam_ids) and (len(cam_ids) or cam.strip() == b"{}"):
            if gt_path.is_file():
                found = _scan_gt(gt_path, cam_ids, cam_path)
            else:
                self.dataset._warn_no_gt(self.split, scene_id, gt_path)
                found = (np.zeros(len(cam_ids), np.int64), np.zeros(0, np.int32))
        if found is None:
            frames = {f.im_id: f for f in self.dataset._scene_frames(self.split, scene_id, scene_dir, None)}
            scan = _SceneScan(np.array(list(frames), dtype=np.int64),
                              np.array([len(f.instances) for f in frames.values()], dtype=np.int64),
                              np.array([i.obj_id for f in frames.values() for i in f.instances], dtype=np.int32),
                              frames)
        else:
            scan = _SceneScan(cam_ids, found[0], found[1])
        with self._lock:
            self._scans[scene_id] = scan
            self._scene_dirs[scene_id] = scene_dir
        return scan

    def __call__(self, scene_id: int, im_id: int) -> Frame:
        """Frame ``im_id`` of scene ``scene_id`` (scanned before), built from its entries and validated."""
        with self._lock:
            frame = self._kept.get((scene_id, im_id))
            if frame is not None:
                self._kept.move_to_end((scene_id, im_id))
                return frame
            scan = self._scans[scene_id]
        if scan.frames is not None:
            return scan.frames[im_id]
        frame = self._build(scene_id, im_id)
        with self._lock:
            self._kept[(scene_id, im_id)] = frame
            while len(self._kept) > _FRAMES_KEPT:
                self._kept.popitem(last=False)
        return frame

    def _table(self, scene_id: int, name: str) -> _Table | None:
        with self._lock:
            if (scene_id, name) in self._tables:
                return self._tables[(scene_id, name)]
        path = self._scene_dirs[scene_id] / name
        last = b"}" if name == "scene_camera.json" else b"]"
        table = _Table(path, last) if name == "scene_camera.json" or path.is_file() else None
        if table is not None and name == "scene_gt_info.json":
            missing = np.setdiff1d(table.image_ids(), self._table(scene_id, "scene_camera.json").image_ids())
            if len(missing):
                raise _fail(path, repr(str(missing[0])), "image not listed in scene_camera.json")
        with self._lock:
            return self._tables.setdefault((scene_id, name), table)

    def _build(self, scene_id: int, im_id: int) -> Frame:
        scene_dir = self._scene_dirs[scene_id]
        key, cam = self._table(scene_id, "scene_camera.json").entry(im_id)
        tables = []
        for name in ("scene_gt.json", "scene_gt_info.json"):
            table = self._table(scene_id, name)
            found = table.entry(im_id) if table is not None else None
            tables.append(None if table is None else {key: found[1]} if found is not None else {})
        with self._lock:
            files = self._files.get(scene_id)
        if files is None:
            files = _ProbedFiles(scene_dir)
            with self._lock:
                files = self._files.setdefault(scene_id, files)
        return self.dataset._frame(self.split, scene_id, im_id, key, {key: cam}, tables[0], tables[1], scene_dir,
                                   files, self.dataset._default_depth_scale(), None)


# ----------------------------------------------------------------------------------------------------------
# Dataset-level records


@dataclass(frozen=True, eq=False)
class ModelInfo:
    """One entry of ``models_info.json``, in mm.

    ``min_mm``, ``size_mm``: (3,) bounding box corner and extent. ``symmetries_discrete``: (S, 4, 4) float64
    model-frame transforms (translation in mm, identity not listed; S may be 0), rotations projected onto
    exact rotations. ``symmetries_continuous``: ``kppaf_core.objects.symmetry.ContinuousSymmetry`` (unit axis,
    offset in mm). Both parsed by ``kppaf_core.objects.symmetry``'s ``discrete_from_bop`` / ``continuous_from_bop``.
    """

    obj_id: int
    diameter_mm: float
    min_mm: np.ndarray
    size_mm: np.ndarray
    symmetries_discrete: np.ndarray
    symmetries_continuous: tuple[ContinuousSymmetry, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "min_mm", _as_array(self.min_mm, (3,), "min_mm"))
        _set(self, "size_mm", _as_array(self.size_mm, (3,), "size_mm"))
        sym = np.array(self.symmetries_discrete, dtype=np.float64).reshape(-1, 4, 4)  # (S, 4, 4)
        _set(self, "symmetries_discrete", _readonly(sym))
        _set(self, "symmetries_continuous", tuple(self.symmetries_continuous))

    @property
    def is_symmetric(self) -> bool:
        return len(self.symmetries_discrete) > 0 or len(self.symmetries_continuous) > 0


@dataclass(frozen=True, eq=False)
class Camera:
    """The dataset-wide ``camera.json``: image size in pixels, ``K`` (3, 3), ``depth_scale`` in mm per unit."""

    width: int
    height: int
    K: np.ndarray
    depth_scale: float | None

    def __post_init__(self) -> None:
        _set(self, "K", _as_array(self.K, (3, 3), "K"))


class Target(NamedTuple):
    """One line of ``test_targets_bop19.json``: estimate ``inst_count`` instances of ``obj_id`` here."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass(frozen=True)
class SplitSummary:
    """Counts of one split (or YCB-Video image set)."""

    name: str
    num_scenes: int
    num_frames: int
    instances_per_obj: Mapping[int, int]

    def __post_init__(self) -> None:
        _set(self, "instances_per_obj", types.MappingProxyType(dict(sorted(self.instances_per_obj.items()))))

    @property
    def num_instances(self) -> int:
        return sum(self.instances_per_obj.values())


@dataclass(frozen=True)
class DatasetSummary:
    """Counts per split, with ``format()`` for a readable table."""

    root: Path
    splits: tuple[SplitSummary, ...]

    def split(self, name: str) -> SplitSummary:
        for s in self.splits:
            if s.name == name:
                return s
        raise ValueError(f"no split {name!r} in the summary; splits: {[s.name for s in self.splits]}")

    def format(self) -> str:
        """A multi-line table: one column per split, one row per count and per object."""
        obj_ids = sorted({o for s in self.splits for o in s.instances_per_obj})
        rows: list[tuple[str, list[str]]] = [
            ("scenes", [str(s.num_scenes) for s in self.splits]),
            ("frames", [str(s.num_frames) for s in self.splits]),
            ("instances", [str(s.num_instances) for s in self.splits]),
        ]
        rows += [(f"  obj {o}", [str(s.instances_per_obj.get(o, 0)) for s in self.splits]) for o in obj_ids]
        label_w = max(len(r[0]) for r in rows)
        col_w = [max([len(s.name)] + [len(r[1][i]) for r in rows]) for i, s in enumerate(self.splits)]
        lines = [f"dataset {self.root}"]
        lines.append(" " * label_w + "".join(f"  {s.name:>{w}}" for s, w in zip(self.splits, col_w)))
        for label, values in rows:
            lines.append(f"{label:<{label_w}}" + "".join(f"  {v:>{w}}" for v, w in zip(values, col_w)))
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------------------
# The dataset


class BopDataset:
    """A dataset in the BOP format at ``root`` (e.g. ``.../bop/ycbv``). Reads files on demand.

    ``models_info()`` and ``camera()`` are read once per ``BopDataset`` object; scene files are read anew on
    every iteration of ``frames()``.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self._models_info: dict[str, Mapping[int, ModelInfo]] = {}
        self._camera: list[Camera | None] = []  # empty until read
        self._warned_no_gt: set[str] = set()  # splits whose missing scene_gt.json was reported
        self._lazy: dict[str, _LazySplit] = {}  # split -> the loader behind its frame_index()
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: not a folder (expected a BOP dataset root)")

    layout = "bop"
    default_split = "test"
    """The split ``kppaf eval`` / ``inspect`` use when given none."""

    def __repr__(self) -> str:
        return f"BopDataset({str(self.root)!r})"

    @property
    def name(self) -> str:
        """The folder name, which BOP uses as the dataset name (``ycbv``, ``lmo``, ...)."""
        return self.root.name

    # -- models --------------------------------------------------------------------------------------------

    def models_info(self, folder: str = "models") -> Mapping[int, ModelInfo]:
        """obj_id -> ``ModelInfo`` from ``<folder>/models_info.json`` (``models`` or ``models_eval``)."""
        if folder not in self._models_info:
            self._models_info[folder] = self._read_models_info(self.root / folder / "models_info.json")
        return self._models_info[folder]

    @staticmethod
    def _read_models_info(path: Path) -> Mapping[int, ModelInfo]:
        from kppaf_core.objects import symmetry  # imported where used: it pulls in scipy

        data = _mapping(_load_json(path), path, None)
        infos: dict[int, ModelInfo] = {}
        for key, entry in data.items():
            obj_id = _id_key(key, path, "an object id")
            prefix = repr(key)
            entry = _mapping(entry, path, prefix)
            diameter = _number(_require(entry, "diameter", path, prefix), path, f"{prefix}.diameter")
            if diameter <= 0:
                raise _fail(path, f"{prefix}.diameter", f"expected a positive number, got {diameter!r}")
            mins = [_number(_require(entry, f"min_{a}", path, prefix), path, f"{prefix}.min_{a}") for a in "xyz"]
            sizes = [
                _number(_require(entry, f"size_{a}", path, prefix), path, f"{prefix}.size_{a}") for a in "xyz"
            ]
            try:  # the symmetry module's messages start with the field, e.g. "symmetries_discrete[0]: ..."
                discrete = symmetry.discrete_from_bop(entry.get("symmetries_discrete"))
                continuous = symmetry.continuous_from_bop(entry.get("symmetries_continuous"))
            except ValueError as e:
                raise DatasetError(f"{path}: {prefix}.{e}") from None
            infos[obj_id] = ModelInfo(
                obj_id=obj_id,
                diameter_mm=diameter,
                min_mm=np.array(mins),
                size_mm=np.array(sizes),
                symmetries_discrete=discrete,
                symmetries_continuous=tuple(continuous),
            )
        return types.MappingProxyType(dict(sorted(infos.items())))

    def obj_ids(self) -> list[int]:
        """Object ids listed in ``models/models_info.json``, ascending."""
        return list(self.models_info())

    def model_path(self, obj_id: int, *, folder: str = "models") -> Path:
        """Path of ``<folder>/obj_{obj_id:06d}.ply`` (``folder``: ``models``, ``models_eval``, ...)."""
        if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or obj_id < 0:
            raise ValueError(f"obj_id: expected a non-negative integer, got {obj_id!r}")
        path = self.root / folder / f"obj_{int(obj_id):06d}.ply"
        if not path.is_file():
            others = sorted(p.name for p in self.root.glob("models*") if (p / path.name).is_file())
            hint = f"; found in: {others}" if others else ""
            raise DatasetError(f"{path}: file not found (no model for obj_id {obj_id}{hint})")
        return path

    def load_model_mm(self, obj_id: int, *, folder: str = "models") -> Any:
        """The model ``obj_{obj_id:06d}.ply`` as a ``trimesh.Trimesh`` in mm (BOP models are in mm)."""
        from kppaf_core.objects.mesh import load_mesh  # imported where used: it pulls in trimesh

        return load_mesh(self.model_path(obj_id, folder=folder), "mm").mesh

    # -- cameras and targets -------------------------------------------------------------------------------

    def camera(self) -> Camera | None:
        """The root's ``camera.json``, or None when the dataset has none."""
        if not self._camera:
            self._camera.append(self._read_camera(self.root / "camera.json"))
        return self._camera[0]

    @staticmethod
    def _read_camera(path: Path) -> Camera | None:
        if not path.is_file():
            return None
        data = _mapping(_load_json(path), path, None)
        fx, fy, cx, cy = (_number(_require(data, k, path, ""), path, k) for k in ("fx", "fy", "cx", "cy"))
        width = _integer(_require(data, "width", path, ""), path, "width")
        height = _integer(_require(data, "height", path, ""), path, "height")
        scale = _number(data["depth_scale"], path, "depth_scale") if "depth_scale" in data else None
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return Camera(width=width, height=height, K=K, depth_scale=scale)

    def targets(self, name: str = "test_targets_bop19.json") -> list[Target]:
        """The BOP targets file at the root: a list of ``Target(scene_id, im_id, obj_id, inst_count)``."""
        path = self.root / name
        data = _load_json(path)
        if not isinstance(data, list):
            raise _fail(path, "top level", f"expected a JSON list of targets, got {_type_name(data)}")
        targets = []
        for i, entry in enumerate(data):
            entry = _mapping(entry, path, f"[{i}]")
            values = [_integer(_require(entry, k, path, f"[{i}]"), path, f"[{i}].{k}") for k in Target._fields]
            target = Target(*values)
            if target.inst_count < 1:
                raise _fail(path, f"[{i}].inst_count", f"expected a positive integer, got {target.inst_count}")
            targets.append(target)
        return targets

    # -- splits, scenes, frames ----------------------------------------------------------------------------

    def splits(self) -> list[str]:
        """Sub-folders holding scene folders (``train_pbr``, ``test``, ...), sorted by name."""
        found = []
        for entry in sorted(os.scandir(self.root), key=lambda e: e.name):
            if not entry.is_dir() or entry.name.startswith((".", "models")):
                continue
            with os.scandir(entry.path) as children:
                if any(c.is_dir() and _SCENE_DIR_RE.match(c.name) for c in children):
                    found.append(entry.name)
        return found

    def _split_dir(self, split: str) -> Path:
        if not isinstance(split, str) or not split or "/" in split or "\\" in split or split in (".", ".."):
            raise ValueError(f"split: expected a folder name such as 'test', got {split!r}")
        path = self.root / split
        if not path.is_dir():
            raise DatasetError(f"{path}: no such split folder; splits: {self.splits()}")
        return path

    def scene_ids(self, split: str) -> list[int]:
        """Scene ids (numeric folder names) of a split, ascending."""
        split_dir = self._split_dir(split)
        with os.scandir(split_dir) as entries:
            return sorted(int(e.name) for e in entries if e.is_dir() and _SCENE_DIR_RE.match(e.name))

    def _scene_dirs(self, split: str, scene_ids: Iterable[int] | None) -> list[tuple[int, Path]]:
        split_dir = self._split_dir(split)
        if scene_ids is None:
            ids = self.scene_ids(split)
        else:
            ids = []
            for s in scene_ids:
                if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
                    raise ValueError(f"scene_ids: expected non-negative integers, got {s!r}")
                ids.append(int(s))
        dirs = []
        for scene_id in ids:
            scene_dir = split_dir / f"{scene_id:06d}"
            if not scene_dir.is_dir():
                raise DatasetError(f"{scene_dir}: no such scene folder (split {split!r}, scene {scene_id})")
            dirs.append((scene_id, scene_dir))
        return dirs

    def frames(
        self, split: str, scene_ids: Iterable[int] | None = None, obj_id: int | None = None
    ) -> Iterator[Frame]:
        """Frames of a split, scene by scene, images in ascending id order.

        Reads each scene's ``scene_camera.json`` (required), ``scene_gt.json`` (absent in test sets whose
        ground truth is withheld: frames then have no instances) and ``scene_gt_info.json`` (optional) once,
        when the iteration reaches that scene. ``obj_id``: keep only that object's instances (``gt_id``
        unchanged) and skip frames without it. No image is read.
        """
        if obj_id is not None and (isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer))):
            raise ValueError(f"obj_id: expected an integer or None, got {obj_id!r}")
        scene_dirs = self._scene_dirs(split, scene_ids)  # validate arguments before the first next()
        return self._iter_frames(split, scene_dirs, None if obj_id is None else int(obj_id))

    def frame_index(self, split: str, scene_ids: Iterable[int] | None = None) -> FrameIndex:
        """The frames of a split as a ``FrameIndex``: the frames of ``frames(split)``, in its order, listed from
        each scene's ``scene_camera.json`` image ids and ``scene_gt.json`` obj_ids by a scan of their text (no
        JSON parse, no image file touched). ``index[i]`` builds frame ``i`` from its own entries of the scene
        tables, validated as ``frames()`` validates them, and raises the same ``DatasetError`` for a malformed
        one; its image files are found then. A table that is not of bop_toolkit's plain kind (unbalanced
        brackets, obj_ids that are not plain integers, ...) is parsed in full here instead."""
        scene_dirs = self._scene_dirs(split, scene_ids)
        loader = self._lazy.setdefault(split, _LazySplit(self, split))
        scans = [loader.scan(scene_id, scene_dir) for scene_id, scene_dir in scene_dirs]
        counts = np.concatenate([sc.counts for sc in scans]) if scans else np.zeros(0, np.int64)
        return FrameIndex(
            split,
            np.concatenate([np.full(len(sc.im_ids), scene_id) for (scene_id, _), sc in zip(scene_dirs, scans)]
                           ) if scans else np.zeros(0, np.int64),
            np.concatenate([sc.im_ids for sc in scans]) if scans else np.zeros(0, np.int64),
            np.concatenate([[0], np.cumsum(counts)]),
            np.concatenate([sc.obj_ids for sc in scans]) if scans else np.zeros(0, np.int32),
            loader,
        )

    def _warn_no_gt(self, split: str, scene_id: int, gt_path: Path) -> None:
        if split not in self._warned_no_gt:
            # Once per split: BOP's test sets without ground truth have many such scenes.
            self._warned_no_gt.add(split)
            _LOG.warning("%s: absent: the frames of scene %d (and of any other scene of split %r without one) "
                         "have no ground truth", gt_path, scene_id, split)

    def _iter_frames(self, split: str, scene_dirs: list[tuple[int, Path]], obj_id: int | None) -> Iterator[Frame]:
        for scene_id, scene_dir in scene_dirs:
            yield from self._scene_frames(split, scene_id, scene_dir, obj_id)

    def _default_depth_scale(self) -> float | None:
        cam = self.camera()
        return None if cam is None else cam.depth_scale

    def _scene_frames(self, split: str, scene_id: int, scene_dir: Path, obj_id: int | None) -> Iterator[Frame]:
        cam_path = scene_dir / "scene_camera.json"
        gt_path = scene_dir / "scene_gt.json"
        info_path = scene_dir / "scene_gt_info.json"
        cameras = _mapping(_load_json(cam_path), cam_path, None)
        gts = _mapping(_load_json(gt_path), gt_path, None) if gt_path.is_file() else None
        infos = _mapping(_load_json(info_path), info_path, None) if info_path.is_file() else None
        if gts is None:
            self._warn_no_gt(split, scene_id, gt_path)
        for path, table in ((gt_path, gts), (info_path, infos)):
            if table is not None:
                for key in table:
                    if key not in cameras:
                        raise _fail(path, repr(key), f"image not listed in {cam_path.name}")
        files = _SceneFiles(scene_dir)
        default_scale = self._default_depth_scale()
        _LOG.debug("%s: %d frames", scene_dir, len(cameras))

        for im_id, key in sorted((_id_key(k, cam_path), k) for k in cameras):
            frame = self._frame(split, scene_id, im_id, key, cameras, gts, infos, scene_dir, files, default_scale,
                                obj_id)
            if frame is not None:
                yield frame

    def _frame(self, split: str, scene_id: int, im_id: int, key: str, cameras: dict[str, Any],
               gts: dict[str, Any] | None, infos: dict[str, Any] | None, scene_dir: Path, files: _SceneFiles,
               default_scale: float | None, obj_id: int | None) -> Frame | None:
        """Frame ``key`` of a scene from its entries in the scene's tables (each holding at least that key),
        validated; None when ``obj_id`` is given and the frame has no instance of it."""
        cam_path = scene_dir / "scene_camera.json"
        instances: tuple[Instance, ...] = ()
        if gts is not None:
            instances = self._instances(im_id, key, gts, scene_dir / "scene_gt.json", infos,
                                        scene_dir / "scene_gt_info.json", files, obj_id)
            if obj_id is not None and not instances:
                return None
        cam = _mapping(cameras[key], cam_path, repr(key))
        K = _numbers(_require(cam, "cam_K", cam_path, repr(key)), 9, cam_path, f"{key!r}.cam_K").reshape(3, 3)
        check_pinhole(K, cam_path, f"{key!r}.cam_K")
        scale = default_scale
        if "depth_scale" in cam:
            scale = _number(cam["depth_scale"], cam_path, f"{key!r}.depth_scale")
            if scale <= 0:
                raise _fail(cam_path, f"{key!r}.depth_scale", f"expected a positive number, got {scale!r}")
        T_cam_world = None
        if "cam_R_w2c" in cam or "cam_t_w2c" in cam:
            R = _numbers(_require(cam, "cam_R_w2c", cam_path, repr(key)), 9, cam_path, f"{key!r}.cam_R_w2c")
            t = _numbers(_require(cam, "cam_t_w2c", cam_path, repr(key)), 3, cam_path, f"{key!r}.cam_t_w2c")
            bad = pose_problem(R.reshape(3, 3), t)
            if bad is not None:
                raise _fail(cam_path, f"{key!r}.cam_{bad[0]}_w2c", bad[1])
            T_cam_world = rigid(R.reshape(3, 3), t)
        stem = f"{im_id:06d}"
        return Frame(
            split=split,
            scene_id=scene_id,
            im_id=im_id,
            K=K,
            depth_scale=scale,
            rgb_path=files.rgb.get(stem),
            depth_path=files.depth.get(stem),
            instances=instances,
            T_cam_world=T_cam_world,
        )

    @staticmethod
    def _instances(
        im_id: int,
        key: str,
        gts: dict[str, Any],
        gt_path: Path,
        infos: dict[str, Any] | None,
        info_path: Path,
        files: _SceneFiles,
        obj_id: int | None,
    ) -> tuple[Instance, ...]:
        if key not in gts:
            raise _fail(gt_path, repr(key), "missing (the image is listed in scene_camera.json)")
        gt_list = gts[key]
        if not isinstance(gt_list, list):
            raise _fail(gt_path, repr(key), f"expected a list of instances, got {_type_name(gt_list)}")
        info_list: list[Any] | None = None
        if infos is not None:
            if key not in infos:
                raise _fail(info_path, repr(key), "missing (the image is listed in scene_camera.json)")
            info_list = infos[key]
            if not isinstance(info_list, list):
                raise _fail(info_path, repr(key), f"expected a list of instances, got {_type_name(info_list)}")
            if len(info_list) != len(gt_list):
                msg = f"expected {len(gt_list)} entries as in scene_gt.json, got {len(info_list)}"
                raise _fail(info_path, repr(key), msg)
        instances = []
        for gt_id, gt in enumerate(gt_list):
            f = f"{key!r}[{gt_id}]"
            gt = _mapping(gt, gt_path, f)
            this_obj = _integer(_require(gt, "obj_id", gt_path, f), gt_path, f"{f}.obj_id")
            if this_obj < 0:
                raise _fail(gt_path, f"{f}.obj_id", f"expected a non-negative object id, got {this_obj}")
            if obj_id is not None and this_obj != obj_id:
                continue
            R = _numbers(_require(gt, "cam_R_m2c", gt_path, f), 9, gt_path, f"{f}.cam_R_m2c").reshape(3, 3)
            t = _numbers(_require(gt, "cam_t_m2c", gt_path, f), 3, gt_path, f"{f}.cam_t_m2c")
            bad = pose_problem(R, t)
            if bad is not None:
                raise _fail(gt_path, f"{f}.cam_{bad[0]}_m2c", bad[1])
            extra: dict[str, Any] = {}
            if info_list is not None:
                info = _mapping(info_list[gt_id], info_path, f)
                if "visib_fract" in info:
                    extra["visib_fract"] = _number(info["visib_fract"], info_path, f"{f}.visib_fract")
                for name in ("bbox_obj", "bbox_visib"):
                    if name in info:
                        extra[name] = _bbox(info[name], info_path, f"{f}.{name}")
                for name in ("px_count_all", "px_count_visib"):
                    if name in info:
                        extra[name] = _integer(info[name], info_path, f"{f}.{name}")
            mask_stem = f"{im_id:06d}_{gt_id:06d}"
            instances.append(
                Instance(
                    obj_id=this_obj,
                    gt_id=gt_id,
                    R_cam_obj=R,
                    t_cam_obj_mm=t,
                    mask_path=files.mask.get(mask_stem),
                    mask_visib_path=files.mask_visib.get(mask_stem),
                    **extra,
                )
            )
        return tuple(instances)

    @staticmethod
    def _scene_counts(scene_dir: Path) -> tuple[int, dict[int, int]]:
        """A scene's number of images and instances per obj_id: from a scan of its tables' text when they are
        of the plain kind, else from the parsed JSON (which names any fault)."""
        cam_path, gt_path = scene_dir / "scene_camera.json", scene_dir / "scene_gt.json"
        cam = _plain_table(cam_path, b"}")
        gt = _plain_table(gt_path, b"]") if gt_path.is_file() else b"{}"
        if cam is not None and gt is not None:
            cam_ids = _IMAGE_KEY_RE.findall(cam)
            found = _gt_entries(gt)
            if found is not None and (cam_ids or cam.strip() == b"{}"):
                ids, n = np.unique(found[2], return_counts=True)
                return len(cam_ids), {int(o): int(c) for o, c in zip(ids, n)}
        num_frames = len(_mapping(_load_json(cam_path), cam_path, None))
        counts: dict[int, int] = {}
        if not gt_path.is_file():
            return num_frames, counts
        for key, gt_list in _mapping(_load_json(gt_path), gt_path, None).items():
            if not isinstance(gt_list, list):
                raise _fail(gt_path, repr(key), f"expected a list of instances, got {_type_name(gt_list)}")
            for gt_id, gt in enumerate(gt_list):
                f = f"{key!r}[{gt_id}]"
                gt = _mapping(gt, gt_path, f)
                o = _integer(_require(gt, "obj_id", gt_path, f), gt_path, f"{f}.obj_id")
                counts[o] = counts.get(o, 0) + 1
        return num_frames, counts

    # -- summary -------------------------------------------------------------------------------------------

    def summary(self, split: str | None = None) -> DatasetSummary:
        """Scenes, frames and instances per object of one split, or of every split.

        Counts come from the scene JSON files (frames: ``scene_camera.json``; instances: ``scene_gt.json``, read
        by a scan of their text when they are of bop_toolkit's plain kind, else parsed);
        poses are not validated here, ``frames()`` does that.
        """
        names = self.splits() if split is None else [split]
        summaries = []
        for name in names:
            scene_dirs = self._scene_dirs(name, None)
            num_frames = 0
            counts: dict[int, int] = {}
            for _, scene_dir in scene_dirs:
                frames, objs = self._scene_counts(scene_dir)
                num_frames += frames
                for o, n in objs.items():
                    counts[o] = counts.get(o, 0) + n
            summaries.append(SplitSummary(name, len(scene_dirs), num_frames, counts))
        return DatasetSummary(root=self.root, splits=tuple(summaries))


# ----------------------------------------------------------------------------------------------------------
# BOP results CSV


@dataclass(frozen=True, eq=False)
class PoseResult:
    """One estimated pose, one line of a BOP results CSV.

    ``R``: (3, 3) float64 and ``t_mm``: (3,) float64, model to camera as ``T_cam_obj``. ``time_s``: seconds
    spent on the whole image (the same on every row of an image), -1 if unknown.
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t_mm: np.ndarray
    time_s: float = -1.0

    def __post_init__(self) -> None:
        for name in ("scene_id", "im_id", "obj_id"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{name}: expected a non-negative integer, got {value!r}")
            _set(self, name, int(value))
        score = float(self.score)
        if not math.isfinite(score):
            raise ValueError(f"score: expected a finite number, got {self.score!r}")
        _set(self, "score", score)
        _set(self, "R", _as_array(self.R, (3, 3), "R"))
        _set(self, "t_mm", _as_array(self.t_mm, (3,), "t_mm"))
        time_s = float(self.time_s)
        if not (math.isfinite(time_s) and (time_s >= 0 or time_s == -1)):
            raise ValueError(f"time_s: expected seconds >= 0 or -1 (unknown), got {self.time_s!r}")
        _set(self, "time_s", time_s)

    @classmethod
    def _checked(cls, scene_id: int, im_id: int, obj_id: int, score: float, R: np.ndarray, t_mm: np.ndarray,
                 time_s: float) -> "PoseResult":
        """A row ``read_results_csv`` has checked already (a chunk at a time): built without checking it
        again. ``R`` and ``t_mm`` are read-only float64 arrays."""
        row = object.__new__(cls)
        for name, value in (("scene_id", scene_id), ("im_id", im_id), ("obj_id", obj_id), ("score", score),
                            ("R", R), ("t_mm", t_mm), ("time_s", time_s)):
            object.__setattr__(row, name, value)
        return row

    @property
    def T_cam_obj(self) -> np.ndarray:
        """(4, 4) float64, translation in mm."""
        return rigid(self.R, self.t_mm)


def results_csv_name(method: str, dataset: str, split: str) -> str:
    """BOP's results file name ``METHOD_DATASET-SPLIT.csv``; METHOD may not contain ``_``.

    >>> results_csv_name("kppaf", "ycbv", "test")
    'kppaf_ycbv-test.csv'
    """
    for name, value in (("method", method), ("dataset", dataset), ("split", split)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{name}: expected a non-empty string, got {value!r}")
        if any(c in value for c in "/\\,") or any(c.isspace() for c in value):
            raise ValueError(f"{name}: {value!r} may not contain '/', '\\', ',' or whitespace")
    if "_" in method:
        raise ValueError(
            f"method: {method!r} contains '_': BOP splits the file name METHOD_DATASET-SPLIT.csv at the first"
            " '_', so write e.g. 'kppaf-v2' instead"
        )
    if "_" in dataset or "-" in dataset:
        raise ValueError(f"dataset: {dataset!r} may not contain '_' or '-' (BOP names: ycbv, lmo, tless, ...)")
    if "_" in split:
        raise ValueError(f"split: {split!r} may not contain '_' (BOP writes a split type as 'test-primesense')")
    return f"{method}_{dataset}-{split}.csv"


def _fmt(x: float) -> str:
    return repr(float(x))  # shortest string that reads back to the same float64


def write_results_csv(path: str | os.PathLike[str], rows: Iterable[PoseResult]) -> Path:
    """Write BOP results atomically (a temporary file in the same folder, then ``os.replace``).

    Floats are written at full precision, so ``read_results_csv`` gives back the same numbers. Raises
    ValueError if the rows of one image disagree on ``time_s`` (BOP requires one time per image).
    """
    path = Path(path)
    rows = list(rows)
    times: dict[tuple[int, int], float] = {}
    for i, row in enumerate(rows):
        if not isinstance(row, PoseResult):
            raise ValueError(f"rows[{i}]: expected a PoseResult, got {type(row).__name__}")
        key = (row.scene_id, row.im_id)
        if times.setdefault(key, row.time_s) != row.time_s:
            raise ValueError(
                f"rows[{i}]: time_s {row.time_s!r} differs from {times[key]!r} on another row of scene"
                f" {row.scene_id} image {row.im_id}: BOP needs one time per image"
            )
    lines = [RESULTS_CSV_HEADER]
    for row in rows:
        R = " ".join(_fmt(v) for v in row.R.ravel())  # row-major
        t = " ".join(_fmt(v) for v in row.t_mm)
        lines.append(f"{row.scene_id},{row.im_id},{row.obj_id},{_fmt(row.score)},{R},{t},{_fmt(row.time_s)}")
    text = "\n".join(lines) + "\n"

    atomic_write_text(path, text)
    _LOG.info("%s: wrote %d poses", path, len(rows))
    return path


def _csv_numbers(text: str, n: int, where: str) -> np.ndarray:
    parts = text.split()
    if len(parts) != n:
        raise DatasetError(f"{where}: expected {n} numbers separated by spaces, got {len(parts)}")
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise DatasetError(f"{where}: expected {n} numbers separated by spaces, got {text!r}") from None
    if not np.all(np.isfinite(values)):
        raise DatasetError(f"{where}: expected finite numbers, got {text!r}")
    return values


def check_pinhole(K: np.ndarray, where: Path | str, field_: str) -> None:
    """A ``DatasetError`` naming the file and field unless ``K (3, 3)`` is a pinhole camera matrix: fx and
    fy positive, no shear term below the diagonal, the last row 0 0 1 (an all-zero matrix is none)."""
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0.0, 0.0, 1.0]) and K[1, 0] == 0):
        raise _fail(where, field_, f"not a pinhole camera matrix ({K.reshape(-1).tolist()}): fx and fy must be "
                    "positive and the last row 0 0 1")


def pose_problem(R: np.ndarray, t: np.ndarray) -> tuple[str, str] | None:
    """``(field, what is wrong)`` of a pose read from a file (``"R"`` or ``"t"``), None when it is one: R a
    rotation, t finite and within ``config.MAX_TRANSLATION_MM``. Ground truth and results CSVs alike."""
    said = rotation_problem(R)
    if said is not None:
        return "R", said
    if not (np.isfinite(t).all() and np.abs(t).max() <= MAX_TRANSLATION_MM):
        return "t", f"expected finite coordinates within {MAX_TRANSLATION_MM:g} mm, got {np.asarray(t).tolist()}"
    return None


_CSV_LINE_MAX = 4096  # characters of one row (one at full precision has about 300)
_CSV_CHUNK = 4096  # rows whose numbers are parsed and checked at once
_ID_DIGITS = 18  # an id of more digits is no id (and Python refuses to parse 4300 and more)


def read_results_csv(path: str | os.PathLike[str], *, obj_ids: Iterable[int] | None = None) -> list[PoseResult]:
    """Read a BOP results CSV. Errors name the file, the line number (1 = header) and the column.

    ``obj_ids``: when given, the objects the rows may name (e.g. those the dataset has models of); a row of
    another object is an error at its line, as a results file of another dataset would be.

    The file is read as a stream, each line checked as it is read (a bad line is reported without reading
    the rest): a file larger than ``config.MAX_RESULTS_CSV_BYTES`` is refused before reading, and a stream
    (a pipe, ``/dev/zero``) when it reaches that size, a line longer than 4096 characters or the
    ``config.MAX_RESULTS_ROWS``-th row and one more. ``R`` must be a rotation, ``t`` finite and within
    ``config.MAX_TRANSLATION_MM``.
    """
    path = Path(path)
    known = None if obj_ids is None else frozenset(int(o) for o in obj_ids)
    try:
        st = os.stat(path)
        f = open(path, encoding="utf-8-sig", newline="")
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read: {e}") from e
    limit_mib = MAX_RESULTS_CSV_BYTES / 2**20
    if st.st_size > MAX_RESULTS_CSV_BYTES:
        f.close()
        raise DatasetError(f"{path}: {st.st_size / 2**20:.0f} MiB, larger than kppaf reads as a results CSV "
                           f"({limit_mib:.0f} MiB, about {MAX_RESULTS_ROWS:,} rows): split it by scene")
    results: list[PoseResult] = []
    chunk: list = []  # rows read, their numbers not yet parsed
    read = rows = 0
    with f:
        lineno = 0
        while True:
            try:
                line = f.readline(_CSV_LINE_MAX + 1)
            except UnicodeDecodeError as e:
                raise DatasetError(f"{path}: line {lineno + 1}: not UTF-8 text ({e.reason})") from None
            if not line:
                break
            lineno += 1
            read += len(line)
            if len(line) > _CSV_LINE_MAX:
                raise DatasetError(f"{path}: line {lineno}: longer than {_CSV_LINE_MAX} characters: not a results "
                                   "CSV row")
            if read > MAX_RESULTS_CSV_BYTES:
                raise DatasetError(f"{path}: line {lineno}: more than {limit_mib:.0f} MiB, larger than kppaf reads "
                                   "as a results CSV: split it by scene")
            line = line.rstrip("\r\n")
            if lineno == 1:
                if line.strip().replace(" ", "") != RESULTS_CSV_HEADER:
                    raise DatasetError(f"{path}: line 1: expected the header {RESULTS_CSV_HEADER!r}, got {line!r}")
                continue
            if not line.strip():
                continue
            if rows + len(chunk) >= MAX_RESULTS_ROWS:
                raise DatasetError(f"{path}: line {lineno}: more than {MAX_RESULTS_ROWS:,} rows, more than kppaf "
                                   "reads in one results CSV: split it by scene")
            chunk.append(_csv_split(line, path, lineno, known))
            if len(chunk) >= _CSV_CHUNK:
                results.extend(_csv_rows(chunk, path, known))
                rows += len(chunk)
                chunk = []
    if lineno == 0:
        raise DatasetError(f"{path}: line 1: expected the header {RESULTS_CSV_HEADER!r}, got ''")
    results.extend(_csv_rows(chunk, path, known))
    return results


def _csv_split(line: str, path: Path, lineno: int, known: frozenset[int] | None) -> tuple[int, str, list[int],
                                                                                          list[str]]:
    """``(lineno, line, ids, the 14 number texts)`` of a row whose columns and ids are checked (the numbers
    are parsed a chunk at a time, by :func:`_csv_rows`)."""
    cols = line.split(",")
    if len(cols) != len(_CSV_COLUMNS):
        raise DatasetError(f"{path}: line {lineno}: expected {len(_CSV_COLUMNS)} columns, got {len(cols)}")
    ids = []
    for i in range(3):
        s = cols[i].strip()
        if not (s.isascii() and s.isdigit() and len(s) <= _ID_DIGITS):
            shown = cols[i] if len(cols[i]) <= 40 else f"{cols[i][:20]}... ({len(cols[i])} characters)"
            raise DatasetError(f"{path}: line {lineno}, column {i + 1} ({_CSV_COLUMNS[i]}): expected a "
                               f"non-negative integer, got {shown!r}")
        ids.append(int(s))
    if known is not None and ids[2] not in known:
        raise DatasetError(f"{path}: line {lineno}, column 3 (obj_id): the dataset has no model for obj_id "
                           f"{ids[2]} (its objects: {sorted(known)})")
    numbers = " ".join(cols[3:]).split()
    if len(numbers) != 14:  # 1 score, 9 R, 3 t, 1 time: the row's own check names the column
        _csv_row(line, path, lineno, known)
    return lineno, line, ids, numbers


def _csv_rows(chunk: list, path: Path, known: frozenset[int] | None) -> list[PoseResult]:
    """The rows of a chunk of ``_csv_split``'s, their numbers parsed and checked at once; the first bad row
    is checked again on its own (``_csv_row``), which names its line and column."""
    if not chunk:
        return []
    try:
        V = np.array([n for _, _, _, numbers in chunk for n in numbers], dtype=np.float64).reshape(-1, 14)
        good = np.isfinite(V).all(axis=1)
    except ValueError:  # a text that is no number
        good = np.zeros(len(chunk), bool)
        V = np.zeros((len(chunk), 14))
    R, t, time_s = V[:, 1:10].reshape(-1, 3, 3), V[:, 10:13], V[:, 13]
    good &= are_rotations(R) & (np.abs(t).max(axis=1) <= MAX_TRANSLATION_MM) & ((time_s >= 0) | (time_s == -1))
    for i in np.flatnonzero(~good):  # the first bad row raises, naming its line and column
        lineno, line, _, _ = chunk[int(i)]
        _csv_row(line, path, lineno, known)
    R.setflags(write=False)
    t = t.copy()
    t.setflags(write=False)
    return [PoseResult._checked(*ids, float(V[i, 0]), R[i], t[i], float(time_s[i]))
            for i, (_, _, ids, _) in enumerate(chunk)]


def _csv_row(line: str, path: Path, lineno: int, known: frozenset[int] | None) -> PoseResult:
    """One row of a results CSV, checked; errors name the file, the line and the column."""
    cols = line.split(",")
    if len(cols) != len(_CSV_COLUMNS):
        raise DatasetError(f"{path}: line {lineno}: expected {len(_CSV_COLUMNS)} columns, got {len(cols)}")
    where = [f"{path}: line {lineno}, column {i + 1} ({name})" for i, name in enumerate(_CSV_COLUMNS)]
    ids = []
    for i in range(3):
        s = cols[i].strip()
        if not (s.isascii() and s.isdigit() and len(s) <= _ID_DIGITS):
            shown = cols[i] if len(cols[i]) <= 40 else f"{cols[i][:20]}... ({len(cols[i])} characters)"
            raise DatasetError(f"{where[i]}: expected a non-negative integer, got {shown!r}")
        ids.append(int(s))
    if known is not None and ids[2] not in known:
        raise DatasetError(f"{where[2]}: the dataset has no model for obj_id {ids[2]} (its objects: "
                           f"{sorted(known)})")
    score = _csv_numbers(cols[3], 1, where[3])[0]
    R = _csv_numbers(cols[4], 9, where[4]).reshape(3, 3)
    t = _csv_numbers(cols[5], 3, where[5])
    bad = pose_problem(R, t)
    if bad is not None:
        raise DatasetError(f"{where[4 if bad[0] == 'R' else 5]}: {bad[1]}")
    time_s = _csv_numbers(cols[6], 1, where[6])[0]
    if not (time_s >= 0 or time_s == -1):
        raise DatasetError(f"{where[6]}: expected seconds >= 0 or -1 (unknown), got {cols[6]!r}")
    return PoseResult(ids[0], ids[1], ids[2], float(score), R, t, float(time_s))


