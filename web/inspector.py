"""The inspection session behind the page: a BOP dataset, its predictions and the caches that make
browsing fast. No web framework here: ``web/api.py`` turns an ``Inspector`` into HTTP endpoints.

Predictions come from one or more checkpoints (each predicts its objects; the network's maps of a frame are
cached, so that the decode debugger re-runs only grouping and PnP), from a BOP results CSV (poses only), or
from nothing (ground truth only). A background thread runs the network on every frame, decodes with the
checkpoints' settings and scores the result, so that frames can be sorted by error and the dataset summary
fills in; a request for a frame not reached yet computes it at once.

All geometry is projected here with each frame's exact ``K``, in the frame's image pixels.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from kppaf_core.geometry import BOX_EDGES, apply_affine, box_corners, cell_to_px_affine, compose, invert, project
from kppaf_core.objects.mesh import decimate
from kppaf_web import schemas as S

_LOG = logging.getLogger(__name__)

_BROWSER_IMAGE_EXTS = (".png", ".jpg", ".jpeg")
_THUMB_WIDTH = 160
_CONTOUR_FACES = 4000  # meshes with more faces are decimated (vertex clustering) for the outline
_CONTOUR_MASK_PX = 256  # the outline is rasterised at most this large, then scaled back
_ID_RE = re.compile(r"^[A-Za-z0-9_]{1,64}-\d{6,9}-\d{6,9}$")
FRAME_ID_PATTERN = _ID_RE.pattern

# Pass thresholds of the per-instance metrics (value < threshold passes).
ADD_FRACTION = 0.1  # of the diameter, ADD(-S) and ADD-S (the usual 10 % rule)
PROJ2D_PX = 5.0
MSSD_FRACTION = 0.1
MSPD_PX_AT_640 = 10.0


class NotFound(LookupError):
    """No such frame, object, keypoint or edge."""


class Unavailable(RuntimeError):
    """The request needs something this session does not have (network maps without a checkpoint)."""


class Forbidden(PermissionError):
    """A file outside the dataset root (a symbolic link leading out of it)."""


class BadRequest(ValueError):
    """A request that names things correctly but asks for something impossible."""


# --------------------------------------------------------------------------------------------------------
# Geometry


def _points(uv: np.ndarray) -> list[S.Point | None]:
    """``(N, 2)`` -> JSON points, None where not finite."""
    return [(float(x), float(y)) if math.isfinite(x) and math.isfinite(y) else None for x, y in uv.tolist()]


def _floats(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=np.float64).tolist()]


def mesh_contour_px(vertices: np.ndarray, faces: np.ndarray, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray,
                    image_hw: tuple[int, int]) -> list[list[S.Point]]:
    """Outline of the mesh under a pose: the projected faces rasterised (at most ``_CONTOUR_MASK_PX``
    pixels across), their outer contours in image pixels. Empty when part of the mesh is behind the camera."""
    import cv2

    uv = project(vertices, R, t_mm, K)[0]  # (V, 2)
    if not np.isfinite(uv).all():
        return []
    h, w = image_hw
    lo = np.maximum(np.floor(uv.min(axis=0)), [-w, -h])
    hi = np.minimum(np.ceil(uv.max(axis=0)), [2 * w, 2 * h])
    size = hi - lo
    if (size <= 0).any():
        return []
    s = min(1.0, _CONTOUR_MASK_PX / float(size.max()))
    mw, mh = (np.ceil(size * s) + 3).astype(int)
    q = np.round(((np.clip(uv, lo, hi) - lo) * s + 1.0) * 4).astype(np.int32)  # 2 fractional bits (shift=2)
    mask = np.zeros((mh, mw), np.uint8)
    cv2.fillPoly(mask, q[faces], 1, lineType=cv2.LINE_8, shift=2)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        c = cv2.approxPolyDP(c, 0.5, True)[:, 0, :].astype(np.float64)  # (P, 2) mask pixels
        if len(c) >= 2:
            out.append([(float(x), float(y)) for x, y in ((c - 1.0) / s + lo).tolist()])
    return out


@dataclass(frozen=True, eq=False)
class ObjectGeometry:
    """What drawing an object needs: bounding-box corners ``(8, 3)``, axis length, a light mesh for outlines."""

    corners_mm: np.ndarray
    axis_mm: float
    vertices_mm: np.ndarray
    faces: np.ndarray

    @classmethod
    def from_mesh(cls, vertices_mm: np.ndarray, faces: np.ndarray) -> "ObjectGeometry":
        v, f, _ = decimate(vertices_mm, faces, _CONTOUR_FACES)
        return cls(box_corners(vertices_mm.min(axis=0), vertices_mm.max(axis=0)), 0.5 * float(np.ptp(vertices_mm, axis=0).min()), v, f)

    def pose(self, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray, image_hw: tuple[int, int]) -> S.PoseGeometry:
        box = project(self.corners_mm, R, t_mm, K)[0]
        axes = project(np.vstack([np.zeros(3), np.eye(3) * self.axis_mm]), R, t_mm, K)[0]
        in_front = bool(np.isfinite(box).all())
        contour = mesh_contour_px(self.vertices_mm, self.faces, R, t_mm, K, image_hw) if in_front else []
        return S.PoseGeometry(R_cam_obj=np.asarray(R, float).tolist(), t_cam_obj_mm=np.asarray(t_mm, float).tolist(),
                              in_front=in_front, box=_points(box), axes=_points(axes), contour=contour)


# --------------------------------------------------------------------------------------------------------
# The session's parts


@dataclass
class _Net:
    """One checkpoint: its predictor and the names of its objects and keypoints."""

    name: str
    predictor: object  # kppaf_core.inference.predict.Predictor
    object_names: dict[int, str]
    keypoint_names: dict[int, list[str]]
    lock: threading.Lock = field(default_factory=threading.Lock)

    def slices(self) -> dict[int, tuple[slice, slice]]:
        """obj_id -> (heatmap channels, PAF channels) of that object."""
        from kppaf_core.learning.dataset import channel_slices

        objects = self.predictor.objects
        return {o.obj_id: s for o, s in zip(objects, channel_slices(objects))}


@dataclass(frozen=True, eq=False)
class _Maps:
    """One network's last-stage output on one frame: ``heatmaps (sum K + 1, Hm, Wm)``, ``pafs (sum 2E, Hm, Wm)``
    float32 as the network gave them (so that decoding gives what ``kppaf eval`` gives), the image-to-input
    affine ``A`` (2x3) and the timings (ms)."""

    heatmaps: np.ndarray
    pafs: np.ndarray
    A: np.ndarray
    timings_ms: dict[str, float]

    @property
    def nbytes(self) -> int:
        return self.heatmaps.nbytes + self.pafs.nbytes


@dataclass(frozen=True)
class _FrameRef:
    id: str
    frame: object  # kppaf_core.data.bop.Frame


@dataclass(frozen=True)
class _Stats:
    """The default prediction's numbers of one frame, for the frame list."""

    num_pred: int
    failed: int
    missed: int
    error: float | None


class Inspector:
    """The state of one inspection session. Thread-safe: the web server calls it from many threads.

    Args:
        dataset_root: BOP dataset root.
        checkpoints: run folders or checkpoint files; each predicts its objects (no object in two).
        results: a BOP results CSV (instead of checkpoints).
        splits: the splits to browse (default: ``test`` if the dataset has one, else every split). Split
            ``test`` is restricted to the frames of ``test_targets_bop19.json`` when that file exists.
        max_frames: browse at most this many frames.
        device: torch device of the networks.
        convention: which objects the ADD column scores with ADD-S (see ``kppaf_core.evaluation.evaluate``).
        min_visib: score only the ground truths at least this visible (0.1: BOP 2019's test targets; 0: all).
        cache: keep network output, predictions and ground-truth geometry per frame (off only for the
            benchmark's uncached baseline: every request then runs the network).
        cache_bytes: most bytes of cached network output; the least recently used frames are dropped.
        title: the page's title.
    """

    def __init__(self, dataset_root: Path | str, *, checkpoints: Sequence[Path | str] = (),
                 results: Path | str | None = None, splits: Sequence[str] | None = None,
                 max_frames: int | None = None, device: str = "cpu",
                 convention: Literal["keypoints", "bop", "posecnn"] = "keypoints", min_visib: float = 0.0,
                 cache: bool = True, cache_bytes: int = 1 << 30, title: str = "kppaf inspect") -> None:
        from kppaf_core.data.bop import BopDataset

        if checkpoints and results is not None:
            raise ValueError("give checkpoints or a results CSV, not both")
        self.title = title
        self.min_visib = float(min_visib)
        self.dataset = BopDataset(dataset_root)
        self.root = self.dataset.root.resolve()
        self.cache = cache
        self.cache_bytes = int(cache_bytes)
        self._lock = threading.RLock()
        self._frame_locks: dict[str, threading.Lock] = {}
        self._maps: OrderedDict[str, list[_Maps]] = OrderedDict()
        self._maps_bytes = 0
        self._default: dict[str, tuple[S.Prediction, _Stats]] = {}
        self._scores: dict[str, list] = {}  # frame id -> evaluate.InstanceScore list
        self._thumbs: OrderedDict[str, bytes] = OrderedDict()
        self._hw: dict[str, tuple[int, int]] = {}
        self._gt_cache: dict[str, list[tuple[object, S.PoseGeometry, list[S.Point | None]]]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

        self.splits = self._choose_splits(splits)
        self._refs = self._list_frames(max_frames)
        self._by_id = {r.id: r for r in self._refs}

        self.nets: list[_Net] = [self._load_net(Path(c), device) for c in checkpoints]
        self._net_of: dict[int, _Net] = {}
        for net in self.nets:
            for o in net.predictor.objects:
                if o.obj_id in self._net_of:
                    raise ValueError(f"obj_id {o.obj_id} is predicted by both {self._net_of[o.obj_id].name} and "
                                     f"{net.name}: give one checkpoint per object")
                self._net_of[o.obj_id] = net
        self._results: dict[tuple[str, int, int], list] | None = None
        if results is not None:
            self._results = self._read_results(Path(results))
        self.source: Literal["checkpoints", "results", "ground_truth"] = (
            "checkpoints" if self.nets else "results" if results is not None else "ground_truth")

        infos = self.dataset.models_info()
        gt_objs = {i.obj_id for r in self._refs for i in r.frame.instances}
        pred_objs = set(self._net_of) | {p.obj_id for rows in (self._results or {}).values() for p in rows}
        self.obj_ids = sorted(gt_objs | pred_objs)
        self.scored_obj_ids = sorted(pred_objs)
        self._specs = {o.obj_id: o for net in self.nets for o in net.predictor.objects}
        self.models = self._load_models(self.scored_obj_ids, convention)
        self.geometry = self._load_geometry(self.obj_ids)
        self.names = {oid: f"obj {oid}" for oid in self.obj_ids}
        if self.dataset.name == "ycbv":
            from kppaf_core.evaluation.metrics import YCBV_OBJECT_NAMES

            self.names.update({o: n for o, n in YCBV_OBJECT_NAMES.items() if o in self.names})
        for net in self.nets:
            self.names.update(net.object_names)
        self.diameters = {oid: float(infos[oid].diameter_mm) if oid in infos else None for oid in self.obj_ids}
        for oid, m in self.models.items():
            self.diameters[oid] = m.diameter_mm

    # -- set-up --------------------------------------------------------------------------------------------

    def _choose_splits(self, splits: Sequence[str] | None) -> list[str]:
        available = self.dataset.splits()
        if not available:
            raise ValueError(f"{self.dataset.root}: no split folder with scene folders (not a BOP dataset?)")
        if not splits:
            return ["test"] if "test" in available else available
        for s in splits:
            if s not in available:
                raise ValueError(f"{self.dataset.root}: no split {s!r}; splits: {available}")
        return list(dict.fromkeys(splits))

    def _list_frames(self, max_frames: int | None) -> list[_FrameRef]:
        targets = None
        if "test" in self.splits and (self.dataset.root / "test_targets_bop19.json").is_file():
            targets = {(t.scene_id, t.im_id) for t in self.dataset.targets()}
        refs: list[_FrameRef] = []
        names: dict[str, str] = {}
        for split in self.splits:
            safe = re.sub(r"[^A-Za-z0-9_]", "_", split)[:48] or "split"
            while safe in names.values():
                safe += "_"
            names[split] = safe
            for frame in self.dataset.frames(split):
                if split == "test" and targets is not None and (frame.scene_id, frame.im_id) not in targets:
                    continue
                refs.append(_FrameRef(f"{safe}-{frame.scene_id:06d}-{frame.im_id:06d}", frame))
                if max_frames is not None and len(refs) >= max_frames:
                    return refs
        if not refs:
            raise ValueError(f"{self.dataset.root}: no frames in split(s) {self.splits}")
        return refs

    @staticmethod
    def _load_net(path: Path, device: str) -> _Net:
        from kppaf_core.learning import checkpoint as ckpt
        from kppaf_core.inference.predict import Predictor

        try:
            c = ckpt.load(path)  # FileNotFoundError / ValueError name the file
        except ValueError as err:
            first = str(err).splitlines()[0] if str(err) else repr(err)
            if len(first) > 160 and ". " in first:  # torch's unpickling errors run on for paragraphs
                first = first[: first.index(". ") + 1] + ")"
            raise ValueError(first) from None
        predictor = Predictor.from_checkpoint(path, device=device)
        names = {o.obj_id: ks.object.name for o, ks in zip(predictor.objects, c.keypoint_sets)}
        kp_names = {o.obj_id: [k.name for k in ks.keypoints] for o, ks in zip(predictor.objects, c.keypoint_sets)}
        return _Net(path.name if path.suffix else str(path), predictor, names, kp_names)

    def _read_results(self, path: Path) -> dict[tuple[str, int, int], list]:
        from kppaf_core.data.bop import read_results_csv

        rows = read_results_csv(path)
        where: dict[tuple[int, int], list[str]] = {}
        for r in self._refs:
            where.setdefault((r.frame.scene_id, r.frame.im_id), []).append(r.frame.split)
        out: dict[tuple[str, int, int], list] = {}
        unknown = 0
        for row in rows:
            splits = where.get((row.scene_id, row.im_id), [])
            if len(splits) > 1:
                raise ValueError(f"{path}: scene {row.scene_id} image {row.im_id} is in splits {splits}: choose "
                                 "the split the results are for (--split)")
            if not splits:
                unknown += 1
                continue
            out.setdefault((splits[0], row.scene_id, row.im_id), []).append(row)
        if rows and not out:
            raise ValueError(f"{path}: none of its {len(rows)} rows is a frame of split(s) {self.splits}")
        if unknown:
            _LOG.warning("%s: %d rows are not frames of split(s) %s", path, unknown, self.splits)
        return out

    def _load_models(self, obj_ids: Sequence[int], convention: str) -> dict:
        from kppaf_core.evaluation.evaluate import object_models

        if not obj_ids:
            return {}
        sym = {o.obj_id: o.symmetric for o in self._specs.values()}
        return object_models(self.dataset, obj_ids, convention=convention, symmetric_by_keypoints=sym)

    def _load_geometry(self, obj_ids: Sequence[int]) -> dict[int, ObjectGeometry]:
        from kppaf_core.data.bop import DatasetError
        from kppaf_core.objects.mesh import load_mesh

        out = {}
        for oid in obj_ids:
            try:
                path = self.dataset.model_path(oid)
            except DatasetError:
                if oid in self.scored_obj_ids:
                    raise
                _LOG.warning("obj %d has no model file: its ground truth is drawn without a pose", oid)
                continue
            mesh = load_mesh(path, "mm").mesh
            out[oid] = ObjectGeometry.from_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))
        return out

    # -- the background thread -----------------------------------------------------------------------------

    def start(self) -> None:
        """Predict and score every frame in a background thread (frames asked for meanwhile come first)."""
        if self.source == "ground_truth" or not self.cache or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._precompute, name="kppaf-inspect-precompute", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def wait_scored(self, timeout: float | None = None) -> bool:
        """Block until every frame is scored (True) or ``timeout`` seconds have passed (False). Without a
        running background thread, scores the rest here."""
        if self.source == "ground_truth":
            return True
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.num_scored() < len(self._refs):
            if self._thread is None or not self._thread.is_alive():
                for ref in self._refs:
                    self._default_prediction(ref)
                return True
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def _precompute(self) -> None:
        for ref in self._refs:
            if self._stop.is_set():
                return
            try:
                self._default_prediction(ref)
            except Exception:  # keep going: the frame's own request reports the error
                _LOG.exception("frame %s: prediction failed", ref.id)

    # -- frames --------------------------------------------------------------------------------------------

    @property
    def num_frames(self) -> int:
        return len(self._refs)

    def num_scored(self) -> int:
        with self._lock:
            return len(self._default)

    def ref(self, frame_id: str) -> _FrameRef:
        if not isinstance(frame_id, str) or not _ID_RE.match(frame_id):
            raise NotFound(f"frame id {frame_id!r} is malformed: expected SPLIT-SCENE-IMAGE, e.g. test-000001-000005")
        ref = self._by_id.get(frame_id)
        if ref is None:
            raise NotFound(f"no frame {frame_id!r} in this dataset")
        return ref

    def _frame_lock(self, frame_id: str) -> threading.Lock:
        with self._lock:
            return self._frame_locks.setdefault(frame_id, threading.Lock())

    def summary_of(self, ref: _FrameRef) -> S.FrameSummary:
        f = ref.frame
        with self._lock:
            done = self._default.get(ref.id)
        st = done[1] if done else None
        return S.FrameSummary(
            id=ref.id, split=f.split, scene_id=f.scene_id, im_id=f.im_id,
            obj_ids=sorted({i.obj_id for i in f.instances}), num_gt=len(f.instances), scored=st is not None,
            num_pred=st.num_pred if st else None, failed=st.failed if st else None,
            missed=st.missed if st else None, error=st.error if st else None)

    def frame_list(self, *, obj_id: int | None = None, sort: Literal["id", "error"] = "id", offset: int = 0,
                   limit: int = 1000) -> S.FrameList:
        refs = self._refs
        if obj_id is not None:
            refs = [r for r in refs if any(i.obj_id == obj_id for i in r.frame.instances)]
        items = [self.summary_of(r) for r in refs]
        if sort == "error":
            # Failures first: frames with more failing instances, then the worst error; unscored last.
            def key(s: S.FrameSummary):
                if not s.scored:
                    return (2, 0, 0.0)
                return (0 if (s.failed or 0) > 0 else 1, -(s.failed or 0), -(s.error if s.error is not None else -1.0))

            items.sort(key=key)  # stable: ties keep the id order
        return S.FrameList(total=len(items), scored=self.num_scored(), num_frames=len(self._refs), offset=offset,
                           frames=items[offset : offset + limit])

    # -- images --------------------------------------------------------------------------------------------

    def _checked(self, path: Path) -> Path:
        resolved = path.resolve()
        if not resolved.is_relative_to(self.root):
            raise Forbidden("the frame's image lies outside the dataset root")
        return resolved

    def image(self, frame_id: str) -> tuple[Path | None, bytes | None, str]:
        """The frame's image: ``(file, None, media type)`` for PNG/JPEG files under the dataset root, else
        ``(None, PNG bytes, "image/png")`` re-encoded (TIFF, ...)."""
        import cv2

        ref = self.ref(frame_id)
        path = ref.frame.rgb_path
        if path is None:
            raise NotFound(f"frame {frame_id!r} has no rgb/ or gray/ image")
        path = self._checked(path)
        ext = path.suffix.lower()
        if ext in _BROWSER_IMAGE_EXTS:
            return path, None, "image/png" if ext == ".png" else "image/jpeg"
        ok, buf = cv2.imencode(".png", ref.frame.load_rgb()[:, :, ::-1])
        return None, buf.tobytes(), "image/png"

    def thumbnail(self, frame_id: str) -> bytes:
        """A JPEG of the frame, ``_THUMB_WIDTH`` pixels wide."""
        import cv2

        ref = self.ref(frame_id)
        with self._lock:
            if frame_id in self._thumbs:
                self._thumbs.move_to_end(frame_id)
                return self._thumbs[frame_id]
        if ref.frame.rgb_path is None:
            raise NotFound(f"frame {frame_id!r} has no rgb/ or gray/ image")
        self._checked(ref.frame.rgb_path)
        rgb = ref.frame.load_rgb()
        h, w = rgb.shape[:2]
        small = cv2.resize(rgb, (_THUMB_WIDTH, max(1, round(h * _THUMB_WIDTH / w))), interpolation=cv2.INTER_AREA)
        data = cv2.imencode(".jpg", small[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
        with self._lock:
            self._thumbs[frame_id] = data
            while len(self._thumbs) > 4096:
                self._thumbs.popitem(last=False)
        return data

    def image_hw(self, ref: _FrameRef) -> tuple[int, int]:
        """``(height, width)`` of the frame's image, read from the file's header once."""
        from PIL import Image

        with self._lock:
            hw = self._hw.get(ref.id)
        if hw is not None:
            return hw
        if ref.frame.rgb_path is None:
            cam = self.dataset.camera()
            if cam is None:
                raise NotFound(f"frame {ref.id!r} has no rgb/ or gray/ image and the dataset no camera.json")
            hw = (cam.height, cam.width)
        else:
            with Image.open(self._checked(ref.frame.rgb_path)) as im:
                hw = (im.height, im.width)
        with self._lock:
            self._hw[ref.id] = hw
        return hw

    # -- network maps --------------------------------------------------------------------------------------

    def _network_maps(self, ref: _FrameRef) -> list[_Maps]:
        """Every network's maps of the frame, from the cache or computed now."""
        with self._lock:
            cached = self._maps.get(ref.id)
            if cached is not None:
                self._maps.move_to_end(ref.id)
                return cached
        if not self.nets:
            raise Unavailable("no network maps: this session shows a results CSV or the ground truth only "
                              "(start it with --checkpoint)")
        rgb = ref.frame.load_rgb()
        out = []
        for net in self.nets:
            with net.lock:
                hm, pf, A, timings = net.predictor.network(rgb)
            hm, pf = np.ascontiguousarray(hm, np.float32), np.ascontiguousarray(pf, np.float32)
            hm.setflags(write=False)  # shared by every request of the frame
            pf.setflags(write=False)
            out.append(_Maps(hm, pf, A, timings))
        if self.cache:
            with self._lock:
                if ref.id not in self._maps:
                    self._maps[ref.id] = out
                    self._maps_bytes += sum(m.nbytes for m in out)
                while self._maps_bytes > self.cache_bytes and len(self._maps) > 1:
                    _, old = self._maps.popitem(last=False)
                    self._maps_bytes -= sum(m.nbytes for m in old)
        return out

    def map_infos(self, ref: _FrameRef, maps: list[_Maps] | None) -> list[S.MapInfo]:
        if maps is None:
            return []
        out = []
        for net, m in zip(self.nets, maps):
            stride = net.predictor.decode_cfg.peaks.stride
            A_img_map = compose(invert(m.A), cell_to_px_affine(stride)).tolist()
            hw = (int(m.heatmaps.shape[1]), int(m.heatmaps.shape[2]))
            out.extend(S.MapInfo(obj_id=o.obj_id, map_hw=hw, A_img_map=A_img_map) for o in net.predictor.objects)
        return out

    def _net_and_maps(self, frame_id: str, obj_id: int) -> tuple[_Net, _Maps]:
        ref = self.ref(frame_id)
        if not self.nets:
            raise Unavailable("no network maps: this session shows a results CSV or the ground truth only "
                              "(start it with --checkpoint)")
        net = self._net_of.get(obj_id)
        if net is None:
            raise NotFound(f"no network predicts obj_id {obj_id}; objects with maps: {sorted(self._net_of)}")
        maps = self._network_maps(ref)
        return net, maps[self.nets.index(net)]

    def heatmap_png(self, frame_id: str, obj_id: int, keypoint: int | None = None) -> bytes:
        """The heatmap of one keypoint of an object, or the maximum over its keypoints: ``(Hm, Wm)`` 8-bit
        grey PNG, value x 255 clipped to [0, 1]."""
        import cv2

        net, m = self._net_and_maps(frame_id, obj_id)
        hm_slice, _ = net.slices()[obj_id]
        hm = m.heatmaps[hm_slice]  # (K, Hm, Wm)
        if keypoint is not None:
            if not 0 <= keypoint < hm.shape[0]:
                raise NotFound(f"obj_id {obj_id} has keypoints 0..{hm.shape[0] - 1}, not {keypoint}")
            hm = hm[keypoint : keypoint + 1]
        img = np.clip(hm.max(axis=0), 0.0, 1.0)  # (Hm, Wm)
        return cv2.imencode(".png", np.round(img * 255).astype(np.uint8))[1].tobytes()

    def paf_png(self, frame_id: str, obj_id: int, edge: int | None = None) -> bytes:
        """The PAF of one edge, or per cell the edge vector of largest magnitude: ``(Hm, Wm)`` RGB PNG with
        R = 128 + 127 vx, G = 128 + 127 vy (vx, vy clipped to [-1, 1]), B = 255 |v| (clipped)."""
        import cv2

        net, m = self._net_and_maps(frame_id, obj_id)
        _, paf_slice = net.slices()[obj_id]
        pf = m.pafs[paf_slice]  # (2E, Hm, Wm)
        n_edges = pf.shape[0] // 2
        pf = pf.reshape(n_edges, 2, *pf.shape[1:])  # (E, 2, Hm, Wm)
        if edge is not None:
            if not 0 <= edge < n_edges:
                raise NotFound(f"obj_id {obj_id} has edges 0..{n_edges - 1}, not {edge}")
            v = pf[edge]  # (2, Hm, Wm)
        else:
            mag = np.hypot(pf[:, 0], pf[:, 1])  # (E, Hm, Wm)
            best = mag.argmax(axis=0)  # (Hm, Wm)
            v = np.take_along_axis(pf, best[None, None], axis=0)[0]  # (2, Hm, Wm)
        v = np.clip(v, -1.0, 1.0)
        mag = np.clip(np.hypot(v[0], v[1]), 0.0, 1.0)
        rgb = np.stack([128 + 127 * v[0], 128 + 127 * v[1], 255 * mag], axis=-1)  # (Hm, Wm, 3)
        return cv2.imencode(".png", np.round(rgb).astype(np.uint8)[:, :, ::-1])[1].tobytes()

    # -- decoding and scoring ------------------------------------------------------------------------------

    def default_params(self) -> S.DecodeParams | None:
        if not self.nets:
            return None
        return params_of(self.nets[0].predictor.decode_cfg)

    def sliders(self) -> list[S.SliderSpec]:
        p = self.default_params()
        if p is None:
            return []
        k_max = max(o.num_keypoints for net in self.nets for o in net.predictor.objects)
        spec = [("peak_threshold", "peak threshold", 0.0, 1.0, 0.01),
                ("paf_score_threshold", "PAF score threshold", -0.2, 1.0, 0.01),
                ("min_fraction", "fraction of samples above it", 0.0, 1.0, 0.05),
                ("min_keypoints", "minimum keypoints", 1, max(k_max, 4), 1),
                ("ransac_threshold_px", "RANSAC threshold (px)", 0.5, 50.0, 0.5)]
        return [S.SliderSpec(name=n, label=lbl, min=lo, max=hi, step=st, value=float(getattr(p, n)))
                for n, lbl, lo, hi, st in spec]

    def _decode(self, ref: _FrameRef, maps: list[_Maps], params: S.DecodeParams | None):
        """Grouping and PnP of every network on its cached maps -> (core instances, peak lists, timings)."""
        from kppaf_core.inference.peaks import find_peaks
        from kppaf_core.inference.predict import decode

        instances, peaks = [], []
        timings = {"preprocess": 0.0, "network": 0.0, "peaks_grouping": 0.0, "pnp": 0.0}
        for net, m in zip(self.nets, maps):
            p = net.predictor
            cfg = p.decode_cfg if params is None else apply_params(p.decode_cfg, params)
            hm, pf = m.heatmaps, m.pafs
            found, t = decode(hm, pf, p.objects, ref.frame.K, A_in_img=m.A, input_hw=p.input_hw, cfg=cfg)
            instances.extend(found)
            for key in ("preprocess", "network"):
                timings[key] += m.timings_ms.get(key, 0.0)
            for key in ("peaks_grouping", "pnp"):
                timings[key] += t[key]
            A_img_in = invert(m.A)
            for oid, (hs, _) in net.slices().items():
                pk = find_peaks(hm[hs], cfg=cfg.peaks)
                uv = apply_affine(A_img_in, pk.uv_px) if len(pk) else np.zeros((0, 2))
                peaks.append(S.PeakList(obj_id=oid, keypoint=pk.kp.tolist(), xy=[(float(x), float(y)) for x, y in uv],
                                        score=[float(s) for s in pk.score]))
        timings["total"] = sum(timings.values())
        return instances, peaks, timings

    def _results_instances(self, ref: _FrameRef):
        from kppaf_core.inference.predict import PredictedInstance

        rows = (self._results or {}).get((ref.frame.split, ref.frame.scene_id, ref.frame.im_id), [])
        out = [PredictedInstance(r.obj_id, np.zeros((0, 2)), np.zeros(0), r.score, r.R, r.t_mm, np.zeros(0, bool),
                                 float("nan")) for r in rows]
        times = [r.time_s for r in rows if r.time_s >= 0]
        return out, ({"total": times[0] * 1e3} if times else {})

    def _ground_truth(self, ref: _FrameRef):
        """Per GT instance: (instance, pose geometry, projected keypoints); cached, the ground truth is fixed."""
        from kppaf_core.learning.dataset import frame_keypoints

        with self._lock:
            cached = self._gt_cache.get(ref.id)
        if cached is not None:
            return cached
        f = ref.frame
        hw = self.image_hw(ref)
        kps: dict[int, list[S.Point | None]] = {}
        for oid, spec in self._specs.items():
            uv, _, gt_ids = frame_keypoints(f, spec)
            for n, g in enumerate(gt_ids):
                kps[g] = _points(uv[n])
        out = []
        for inst in f.instances:
            geom = self.geometry.get(inst.obj_id)
            pose = geom.pose(inst.R_cam_obj, inst.t_cam_obj_mm, f.K, hw) if geom else S.PoseGeometry(
                R_cam_obj=inst.R_cam_obj.tolist(), t_cam_obj_mm=inst.t_cam_obj_mm.tolist(), in_front=False,
                box=[], axes=[], contour=[])
            out.append((inst, pose, kps.get(inst.gt_id, [])))
        if self.cache:
            with self._lock:
                self._gt_cache[ref.id] = out
        return out

    def _metrics(self, score, oid: int, width: int) -> list[S.MetricValue]:
        model = self.models[oid]
        d = model.diameter_mm
        mspd_thr = MSPD_PX_AT_640 * width / 640.0
        rows = [("ADD(-S)", score.adds_mm if model.symmetric else score.add_mm, "mm", ADD_FRACTION * d),
                ("ADD-S", score.adds_mm, "mm", ADD_FRACTION * d), ("2D", score.proj2d_px, "px", PROJ2D_PX),
                ("MSSD", score.mssd_mm, "mm", MSSD_FRACTION * d), ("MSPD", score.mspd_px, "px", mspd_thr)]
        out = []
        for name, value, unit, thr in rows:
            ok = math.isfinite(value)
            out.append(S.MetricValue(name=name, value=float(value) if ok else None, unit=unit, threshold=float(thr),
                                     passed=bool(ok and value < thr)))
        return out

    def _prediction(self, ref: _FrameRef, instances: list, peaks: list[S.PeakList], timings: dict[str, float],
                    params: S.DecodeParams | None) -> tuple[S.Prediction, _Stats, list]:
        from kppaf_core.evaluation.evaluate import score_frame

        f = ref.frame
        hw = self.image_hw(ref)
        scores, _ = (score_frame(f, instances, self.models, min_visib=self.min_visib) if self.models
                     else ([], []))
        by_gt = {(s.obj_id, s.gt_id): s for s in scores}
        # The estimate each ground truth was scored against (score_frame's own one-to-one matching).
        matched_gt = {s.est_index: s.gt_id for s in scores if s.est_index is not None}  # instance index -> gt_id
        gt_of_inst = {g: n for n, g in matched_gt.items()}

        gt_out, failed, missed, worst = [], 0, 0, None
        for inst, pose, kps in self._ground_truth(ref):
            s = by_gt.get((inst.obj_id, inst.gt_id))
            metrics = self._metrics(s, inst.obj_id, hw[1]) if s is not None else []
            if s is not None:
                if not s.matched:
                    missed += 1
                    failed += 1
                else:
                    m = metrics[0]
                    failed += 0 if m.passed else 1
                    ratio = m.value / m.threshold if m.value is not None and m.threshold > 0 else None
                    if ratio is not None:
                        worst = ratio if worst is None else max(worst, ratio)
            gt_out.append(S.GroundTruth(obj_id=inst.obj_id, gt_id=inst.gt_id, visib_fract=inst.visib_fract,
                                        keypoints=kps, pose=pose, matched=gt_of_inst.get(inst.gt_id) if s else None,
                                        metrics=metrics))
        pred_out = []
        for n, e in enumerate(instances):
            geom = self.geometry.get(e.obj_id)
            pose = geom.pose(e.R_cam_obj, e.t_cam_obj_mm, f.K, hw) if (e.has_pose and geom) else None
            g = matched_gt.get(n)
            s = by_gt.get((e.obj_id, g)) if g is not None else None
            pred_out.append(S.PredictedInstance(
                index=n, obj_id=e.obj_id, score=float(e.score), keypoints=_points(e.uv_px),
                keypoint_scores=_floats(e.keypoint_score), num_keypoints=int(np.isfinite(e.uv_px).all(axis=1).sum()),
                pose=pose, inliers=[bool(v) for v in e.inliers],
                reproj_error_px=float(e.reproj_error_px) if math.isfinite(e.reproj_error_px) else None,
                matched_gt_id=g, metrics=self._metrics(s, e.obj_id, hw[1]) if s is not None else []))
        pred = S.Prediction(params=params, instances=pred_out, ground_truth=gt_out, peaks=peaks, timings_ms=timings)
        stats = _Stats(num_pred=len(instances), failed=failed, missed=missed, error=worst)
        return pred, stats, scores

    def _default_prediction(self, ref: _FrameRef) -> tuple[S.Prediction, list[_Maps] | None]:
        """The prediction with the checkpoints' own decoder settings, computed once per frame."""
        with self._lock:
            done = self._default.get(ref.id)
        if done is not None:
            return done[0], None
        with self._frame_lock(ref.id):
            with self._lock:
                done = self._default.get(ref.id)
            if done is not None:
                return done[0], None
            maps = None
            if self.source == "checkpoints":
                maps = self._network_maps(ref)
                instances, peaks, timings = self._decode(ref, maps, None)
                params = self.default_params()
            elif self.source == "results":
                (instances, timings), peaks, params = self._results_instances(ref), [], None
            else:
                instances, peaks, timings, params = [], [], {}, None
            pred, stats, scores = self._prediction(ref, instances, peaks, timings, params)
            if self.source != "ground_truth" and self.cache:
                with self._lock:
                    self._default[ref.id] = (pred, stats)
                    self._scores[ref.id] = scores
            return pred, maps

    def overlay(self, frame_id: str) -> S.Overlay:
        """Everything the page draws on a frame, with the default decoder settings."""
        ref = self.ref(frame_id)
        pred, maps = self._default_prediction(ref)
        if maps is None and self.source == "checkpoints":
            maps = self._network_maps(ref)
        h, w = self.image_hw(ref)
        return S.Overlay(frame=self.summary_of(ref), width=w, height=h, K=ref.frame.K.tolist(),
                         maps=self.map_infos(ref, maps), prediction=pred)

    def decode(self, frame_id: str, params: S.DecodeParams) -> S.Prediction:
        """Grouping and PnP re-run on the frame's cached network output with other settings."""
        ref = self.ref(frame_id)
        if not self.nets:
            raise Unavailable("nothing to decode: this session has no network (start it with --checkpoint)")
        maps = self._network_maps(ref)
        instances, peaks, timings = self._decode(ref, maps, params)
        return self._prediction(ref, instances, peaks, timings, params)[0]

    # -- the dataset summary -------------------------------------------------------------------------------

    def summary(self) -> S.Summary:
        """The per-object AuC table (the paper's format) and accuracy-threshold curves of the frames scored."""
        from kppaf_core.evaluation import metrics as M
        from kppaf_core.evaluation.evaluate import EvalResult, format_table

        with self._lock:
            ids = [r.id for r in self._refs if r.id in self._scores]
            scores = [s for i in ids for s in self._scores[i]]
        widths = [self.image_hw(self._by_id[i])[1] for i in ids]
        result = EvalResult(scores=scores, models=self.models, image_widths=widths)
        table = result.table() if scores else {}
        rows = []
        for key, v in table.items():
            def fin(x):
                return float(x) if math.isfinite(x) else None

            rows.append(S.AucRow(key=key, name="mean" if key == "mean" else self.names.get(int(key), f"obj {key}"),
                                 add=v["ADD"], adds=v["ADD-S"], proj2d=v["2D"], mssd=fin(v["MSSD"]),
                                 mspd=fin(v["MSPD"]), n=int(v["n"])))
        markdown = format_table({"paf": table}, self.names).split("\n\nBOP")[0].rstrip() + "\n" if table else ""
        panels = []
        for metric, unit, mx in (("ADD(-S)", "mm", M.ADD_AUC_MAX_MM), ("ADD-S", "mm", M.ADD_AUC_MAX_MM),
                                 ("2D", "px", M.PROJ_AUC_MAX_PX)):
            curves = []
            for oid in sorted({s.obj_id for s in scores}):
                model = self.models[oid]
                errs = np.array([(s.adds_mm if (metric == "ADD-S" or model.symmetric) else s.add_mm)
                                 if metric != "2D" else s.proj2d_px for s in scores if s.obj_id == oid])
                thr, acc = M.accuracy_curve(errs, mx, num=201)
                curves.append(S.Curve(obj_id=oid, name=self.names.get(oid, f"obj {oid}"),
                                      threshold=np.round(thr, 4).tolist(), accuracy=np.round(acc, 5).tolist()))
            panels.append(S.CurvePanel(metric=metric, unit=unit, max_threshold=mx, curves=curves))
        n_scored = len(ids)
        complete = self.source == "ground_truth" or n_scored == len(self._refs)
        return S.Summary(complete=complete, scored=n_scored, num_frames=len(self._refs), table=rows,
                         markdown=markdown, curves=panels)

    # -- info ----------------------------------------------------------------------------------------------

    def info(self) -> S.Info:
        objects = []
        for oid in self.obj_ids:
            spec = self._specs.get(oid)
            net = self._net_of.get(oid)
            model = self.models.get(oid)
            infos = self.dataset.models_info()
            symmetric = model.symmetric if model else (infos[oid].is_symmetric if oid in infos else False)
            objects.append(S.ObjectInfo(
                obj_id=oid, name=self.names.get(oid, f"obj {oid}"), diameter_mm=self.diameters.get(oid),
                symmetric=bool(symmetric), num_keypoints=spec.num_keypoints if spec else 0,
                keypoint_names=net.keypoint_names.get(oid, []) if net else [],
                edges=[(int(a), int(b)) for a, b in spec.edges] if spec else [], has_maps=net is not None))
        d = "diameter"
        thresholds = [
            S.MetricThreshold(name="ADD(-S)", threshold=f"{ADD_FRACTION:g} x {d}",
                              description="ADD, or ADD-S for symmetric objects (PoseCNN's ADD(-S))"),
            S.MetricThreshold(name="ADD-S", threshold=f"{ADD_FRACTION:g} x {d}", description="ADD-S for every object"),
            S.MetricThreshold(name="2D", threshold=f"{PROJ2D_PX:g} px", description="2D projection error"),
            S.MetricThreshold(name="MSSD", threshold=f"{MSSD_FRACTION:g} x {d}", description="BOP MSSD"),
            S.MetricThreshold(name="MSPD", threshold=f"{MSPD_PX_AT_640:g} px x width / 640", description="BOP MSPD"),
        ]
        return S.Info(title=self.title, dataset=self.dataset.name, source=self.source, splits=self.splits,
                      num_frames=len(self._refs), objects=objects, has_maps=bool(self.nets),
                      decode=self.default_params(), sliders=self.sliders(), thresholds=thresholds,
                      box_edges=BOX_EDGES.tolist())


def params_of(cfg) -> S.DecodeParams:
    """The decode debugger's view of a ``DecodeConfig``."""
    return S.DecodeParams(peak_threshold=cfg.peaks.threshold, paf_score_threshold=cfg.group.sample_threshold,
                          min_fraction=cfg.group.min_fraction, min_keypoints=cfg.group.min_keypoints,
                          ransac_threshold_px=cfg.pnp.reproj_threshold_px, mode=cfg.mode, keep=cfg.keep)


def apply_params(cfg, p: S.DecodeParams):
    """A ``DecodeConfig`` with the debugger's settings (``mode``/``keep`` None: unchanged)."""
    rep = dataclasses.replace
    return rep(cfg, mode=p.mode or cfg.mode, keep=p.keep or cfg.keep,
               peaks=rep(cfg.peaks, threshold=p.peak_threshold),
               group=rep(cfg.group, sample_threshold=p.paf_score_threshold, min_fraction=p.min_fraction,
                         min_keypoints=p.min_keypoints),
               pnp=rep(cfg.pnp, reproj_threshold_px=p.ransac_threshold_px))
