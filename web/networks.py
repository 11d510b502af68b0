"""The session's networks: one checkpoint per object group, and each frame's network output through the
map cache (``web/map_cache.py``), computed at most once per frame while it stays cached."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from kppaf_core.geometry import cell_to_px_affine, compose, invert
from kppaf_web import schemas as S
from kppaf_web.errors import NotFound, Unavailable
from kppaf_web.frames import FrameRef
from kppaf_web.map_cache import MapCache, Maps

NO_NETWORK = ("no network maps: this session shows a results CSV or the ground truth only "
              "(start it with --checkpoint)")


@dataclass(eq=False)
class Net:
    """One checkpoint: its predictor and the names of its objects and keypoints."""

    name: str
    predictor: object  # kppaf_core.inference.predict.Predictor
    object_names: dict[int, str]
    keypoint_names: dict[int, list[str]]
    trained_on: tuple[str, str] | None = None  # (dataset folder as given to kppaf train, its training split)
    lock: threading.Lock = field(default_factory=threading.Lock)  # one forward pass at a time

    @cached_property
    def slices(self) -> dict[int, tuple[slice, slice]]:
        """obj_id -> (heatmap channels, PAF channels) of that object."""
        from kppaf_core.learning.dataset import channel_slices

        objects = self.predictor.objects
        return {o.obj_id: s for o, s in zip(objects, channel_slices(objects))}


def load_net(path: Path, device: str) -> Net:
    """A checkpoint's (or an exported ``.onnx`` model's) predictor and names; ``ValueError`` /
    ``FileNotFoundError`` name the file in one line."""
    from kppaf_core.inference.predict import Predictor
    from kppaf_core.learning import checkpoint as ckpt

    path = Path(path)
    try:
        if path.suffix.lower() == ".onnx":
            predictor = Predictor.from_onnx(path, device=device)  # its metadata has the names
            source = predictor.backend.info.source
            trained_on = (str(source["dataset"]), str(source["train_split"])) if source.get("dataset") else None
        else:
            c = ckpt.load(path)  # FileNotFoundError / ValueError name the file
            predictor = Predictor.from_checkpoint(path, device=device)
            cfg = getattr(c, "config", None)
            trained_on = (str(cfg.dataset), str(cfg.train_split)) if getattr(cfg, "dataset", None) else None
    except ValueError as err:
        raise ValueError(ckpt.one_line(err)) from None
    sets = predictor.keypoint_sets
    names = {o.obj_id: ks.object.name for o, ks in zip(predictor.objects, sets)}
    kp_names = {o.obj_id: [k.name for k in ks.keypoints] for o, ks in zip(predictor.objects, sets)}
    return Net(path.name if path.suffix else str(path), predictor, names, kp_names, trained_on)


class Networks:
    """The checkpoints of a session (possibly none) and their cached output. Thread-safe.

    Args:
        checkpoints: run folders, checkpoint files or ``.onnx`` models; each predicts its objects (no object in two).
        device: torch device.
        cache: keep each frame's maps (off: every request runs the networks).
        cache_bytes: most bytes of maps kept.
    """

    def __init__(self, checkpoints: Sequence[Path | str] = (), *, load_rgb: Callable[[FrameRef], np.ndarray],
                 device: str = "cpu", cache: bool = True, cache_bytes: int = 1 << 30) -> None:
        """``load_rgb``: the one checked reader of a frame's pixels (``Frames.load_rgb``)."""
        self._load_rgb = load_rgb
        self.nets: list[Net] = [load_net(Path(c), device) for c in checkpoints]
        self.net_of: dict[int, Net] = {}
        for net in self.nets:
            for o in net.predictor.objects:
                if o.obj_id in self.net_of:
                    raise ValueError(f"obj_id {o.obj_id} is predicted by both {self.net_of[o.obj_id].name} and "
                                     f"{net.name}: give one checkpoint per object")
                self.net_of[o.obj_id] = net
        self.specs = {o.obj_id: o for net in self.nets for o in net.predictor.objects}  # obj_id -> ObjectSpec
        self.cache = MapCache(cache_bytes) if cache else None

    def __bool__(self) -> bool:
        return bool(self.nets)

    def maps(self, ref: FrameRef) -> list[Maps]:
        """Every network's maps of the frame (in ``nets`` order), from the cache or computed now."""
        if self.cache is not None:
            cached = self.cache.get(ref.id)
            if cached is not None:
                return cached
        if not self.nets:
            raise Unavailable(NO_NETWORK)
        return self._compute([ref], [self._load_rgb(ref)])[0]

    def compute_many(self, refs: Sequence[FrameRef]) -> None:
        """Compute and keep the maps of the frames not kept yet, each network run once on all of them (the
        background scoring's batches: the network's throughput, not its per-image latency). Needs the cache.
        A frame whose image cannot be read is left for its own request to report."""
        if self.cache is None or not self.nets:
            return
        todo, images = [], []
        for ref in refs:
            if self.cache.get(ref.id) is None:
                try:
                    images.append(self._load_rgb(ref))
                except Exception:  # reported by maps(ref) when the frame is asked for
                    continue
                todo.append(ref)
        if todo:
            self._compute(todo, images)

    def _compute(self, refs: Sequence[FrameRef], images: Sequence[np.ndarray]) -> list[list[Maps]]:
        per_net = []
        for net in self.nets:
            with net.lock:
                per_net.append(net.predictor.networks(images))
        out = []
        for i, ref in enumerate(refs):
            maps = []
            for results in per_net:
                hm, pf, A, timings = results[i]
                hm, pf = np.ascontiguousarray(hm, np.float32), np.ascontiguousarray(pf, np.float32)
                hm.setflags(write=False)  # shared by every request of the frame
                pf.setflags(write=False)
                maps.append(Maps(hm, pf, A, timings))
            out.append(self.cache.put(ref.id, maps) if self.cache is not None else maps)
        return out

    def of_object(self, ref: FrameRef, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
        """One object's maps on a frame: ``heatmaps (K, Hm, Wm)`` (no background), ``pafs (2E, Hm, Wm)``."""
        if not self.nets:
            raise Unavailable(NO_NETWORK)
        net = self.net_of.get(obj_id)
        if net is None:
            raise NotFound(f"no network predicts obj_id {obj_id}; objects with maps: {sorted(self.net_of)}")
        m = self.maps(ref)[self.nets.index(net)]
        hs, ps = net.slices[obj_id]
        return m.heatmaps[hs], m.pafs[ps]

    def map_infos(self, maps: list[Maps] | None) -> list[S.MapInfo]:
        """Where each object's maps lie on the image (the map-cell-to-image affine)."""
        if maps is None:
            return []
        out = []
        for net, m in zip(self.nets, maps):
            stride = net.predictor.decode_cfg.peaks.stride
            A_img_map = compose(invert(m.A), cell_to_px_affine(stride)).tolist()
            hw = (int(m.heatmaps.shape[1]), int(m.heatmaps.shape[2]))
            out.extend(S.MapInfo(obj_id=o.obj_id, map_hw=hw, A_img_map=A_img_map) for o in net.predictor.objects)
        return out
