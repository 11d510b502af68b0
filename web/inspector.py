"""The inspection session behind the page: a thin facade that composes the parts below and answers what
``web/api.py`` asks. No web framework here.

- ``frames.Frames``: which frames exist, their ids, their images (only files under the dataset root).
- ``networks.Networks`` with ``map_cache.MapCache``: the checkpoints and each frame's network output, kept
  (bytes-bounded, least recently used dropped) so that the decode debugger re-runs only grouping and PnP.
- ``decoding``: ``predict.decode`` re-run on the cached maps with the checkpoints' or the debugger's settings.
- ``scoring.Scorer`` / ``scoring.ScoreBoard``: predictions scored against the ground truth as ``kppaf eval``
  scores them; a background thread fills the board so that frames sort by error and the summary fills in.
- ``pose_geometry``: the box, axes and mesh outline of each pose, projected with the frame's exact ``K``.
- ``encode``: heatmaps and PAFs as small PNGs.

Predictions come from one or more checkpoints, from a BOP results CSV (poses only), or from nothing
(ground truth only).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from kppaf_core.config import EVAL_BATCH_SIZE
from kppaf_core.evaluation.overlay import AXIS_COLOURS, FAIL_COLOUR, GT_COLOUR, PALETTE, PASS_COLOUR, edge_colours
from kppaf_core.geometry import BOX_EDGES
from kppaf_web import decoding, encode
from kppaf_web import schemas as S
from kppaf_web.errors import BadRequest, NotFound, Unavailable
from kppaf_web.frames import FrameRef, Frames
from kppaf_web.map_cache import ResponseCache
from kppaf_web.networks import Networks
from kppaf_web.pose_geometry import load_geometry
from kppaf_web.scoring import Computed, ScoreBoard, Scorer, metric_thresholds, summary, summary_frames

__all__ = ["Inspector"]

RESPONSE_CACHE_BYTES = 64 << 20
"""Most bytes of response bodies kept (overlays of scored frames, map PNGs): an overlay is about 7 kB, a map
PNG 1 to 10 kB, so this keeps thousands of frames."""

_COLOURS = S.Colours(palette=list(PALETTE), ground_truth=GT_COLOUR, passed=PASS_COLOUR, failed=FAIL_COLOUR,
                     axes=list(AXIS_COLOURS))


class _LazyGeometry(Mapping):
    """obj_id -> ``ObjectGeometry`` (``load_geometry``) of the objects with a model file, each mesh read at its
    first use, so that a session starts without reading (or importing trimesh for) any mesh. A missing model
    file of a ``required`` object raises here at once. Thread-safe."""

    def __init__(self, dataset, obj_ids: Sequence[int], *, required: Sequence[int]) -> None:
        for oid in required:
            dataset.model_path(oid)  # DatasetError naming the file
        self._dataset = dataset
        self._obj_ids = list(obj_ids)
        self._required = list(required)
        self._loaded: dict[int, object | None] = {}  # obj_id -> its geometry, None: no model file
        self._lock = threading.Lock()

    def __getitem__(self, obj_id: int):
        if obj_id not in self._obj_ids:
            raise KeyError(obj_id)
        with self._lock:
            if obj_id not in self._loaded:
                self._loaded[obj_id] = load_geometry(self._dataset, [obj_id], required=self._required).get(obj_id)
            geometry = self._loaded[obj_id]
        if geometry is None:
            raise KeyError(obj_id)
        return geometry

    def __iter__(self):
        return (oid for oid in self._obj_ids if oid in self)

    def __len__(self) -> int:
        return sum(1 for _ in self)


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
        convention: which objects the ADD column scores with ADD-S (see ``kppaf_core.evaluation.evaluate``);
            None: ``posecnn`` on the original YCB-Video layout (as ``kppaf eval``), else ``keypoints``.
        min_visib: score only the ground truths at least this visible (0.1: BOP 2019's test targets; 0: all).
        cache: keep network output, predictions and ground-truth geometry per frame (off only for the
            benchmark's uncached baseline: every request then runs the network).
        cache_bytes: most bytes of cached network output; the least recently used frames are dropped.
        title: the page's title.
        layout: the dataset's layout (``auto``, ``bop``, ``ycbv``).
        score_batch: frames per network call of the background scoring (``kppaf eval``'s default), the next
            batch's network pass run while this one is scored; None: one frame at a time, nothing ahead.
        decode_workers: processes that run the decode debugger's requests (``decoding.DecodePool``, ``kppaf
            inspect``: one per core); 0: each in its request's thread.
    """

    def __init__(self, dataset_root: Path | str, *, checkpoints: Sequence[Path | str] = (),
                 results: Path | str | None = None, splits: Sequence[str] | None = None,
                 max_frames: int | None = None, device: str = "cpu",
                 convention: Literal["keypoints", "bop", "posecnn"] | None = None, min_visib: float = 0.0,
                 cache: bool = True, cache_bytes: int = 1 << 30, title: str = "kppaf inspect",
                 layout: str = "auto", score_batch: int | None = EVAL_BATCH_SIZE,
                 decode_workers: int = 0) -> None:
        from kppaf_core.evaluation.evaluate import default_convention, object_models

        if checkpoints and results is not None:
            raise ValueError("give checkpoints or a results CSV, not both")
        self.title = title
        # The decode debugger's requests in worker processes (``decoding.DecodePool``); 0: in the calling thread.
        self.decode_pool = decoding.DecodePool(decode_workers) if decode_workers else None
        self._score_lock = threading.Lock()
        self.frames = Frames(dataset_root, splits=splits, max_frames=max_frames, layout=layout)
        self.dataset = self.frames.dataset
        self.splits = self.frames.splits
        self.networks = Networks(checkpoints, load_rgb=self.frames.load_rgb, device=device, cache=cache,
                                 cache_bytes=cache_bytes)
        self._results = self.frames.read_results(Path(results)) if results is not None else None
        self.source: Literal["checkpoints", "results", "ground_truth"] = (
            "checkpoints" if self.networks else "results" if results is not None else "ground_truth")

        nets = self.networks
        gt_objs = set(self.frames.obj_ids())  # from the frame index: no frame is built
        pred_objs = set(nets.net_of) | {p.obj_id for rows in (self._results or {}).values() for p in rows}
        self.obj_ids = sorted(gt_objs | pred_objs)
        self.scored_obj_ids = sorted(pred_objs)
        convention = convention or default_convention(self.dataset)
        self.models = (object_models(self.dataset, self.scored_obj_ids, convention=convention,
                                     specs=nets.specs) if self.scored_obj_ids else {})
        geometry = _LazyGeometry(self.dataset, self.obj_ids, required=self.scored_obj_ids)
        self.names = {oid: f"obj {oid}" for oid in self.obj_ids}
        if self.dataset.name == "ycbv":
            from kppaf_core.evaluation.metrics import YCBV_OBJECT_NAMES

            self.names.update({o: n for o, n in YCBV_OBJECT_NAMES.items() if o in self.names})
        for net in nets.nets:
            self.names.update(net.object_names)
        infos = self.dataset.models_info()
        self.diameters = {oid: float(infos[oid].diameter_mm) if oid in infos else None for oid in self.obj_ids}
        for oid, m in self.models.items():
            self.diameters[oid] = m.diameter_mm
        self.scorer = Scorer(self.frames, geometry, nets.specs, self.models, min_visib=min_visib, cache=cache)
        self.board = ScoreBoard(self.refs, self._compute_default, keep=cache and self.source != "ground_truth",
                                prepare=(self.networks.compute_many if self.source == "checkpoints"
                                         and score_batch is not None else None),
                                batch_size=score_batch or 1)
        self._positions: dict[str, int] = {}  # scored frame id -> position, for the order by error
        self._order: tuple[tuple, np.ndarray] | None = None  # the last order by error and what it was of
        self._order_lock = threading.Lock()
        self.responses = ResponseCache(RESPONSE_CACHE_BYTES) if cache else None

    # -- frames --------------------------------------------------------------------------------------------

    @property
    def refs(self) -> Sequence[FrameRef]:
        """The session's frames in order (each ``FrameRef`` made when asked for)."""
        return self.frames.refs

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    def ref(self, frame_id: str) -> FrameRef:
        return self.frames.ref(frame_id)

    def image(self, frame_id: str) -> tuple[Path | None, bytes | None, str]:
        return self.frames.image(frame_id)

    def thumbnail(self, frame_id: str) -> bytes:
        return self.frames.thumbnail(frame_id)

    def image_hw(self, ref: FrameRef) -> tuple[int, int]:
        return self.frames.image_hw(ref)

    def summary_of(self, ref: FrameRef, obj_id: int | None = None) -> S.FrameSummary:
        """The frame's line in the list, from the frame index and the score board (no frame is built); with
        ``obj_id``, its numbers (failed, missed, error) are of that object's instances alone."""
        objs = ref.objects()
        st = self.board.stats(ref.id)
        st = st.of(obj_id) if st is not None else None
        return S.FrameSummary(
            id=ref.id, split=ref.split, scene_id=ref.scene_id, im_id=ref.im_id,
            obj_ids=sorted({int(o) for o in objs}), num_gt=len(objs), scored=st is not None,
            num_pred=st.num_pred if st else None, failed=st.failed if st else None,
            missed=st.missed if st else None, error=st.error if st else None)

    def frame_list(self, *, obj_id: int | None = None, sort: Literal["id", "error"] = "id", offset: int = 0,
                   limit: int = 1000) -> S.FrameList:
        """One page of the frame list: ``limit`` frames from ``offset`` of the frames showing ``obj_id`` (all
        without), in id order or by error. Only the page's frames are summarised."""
        selected = self.frames.showing(obj_id) if obj_id is not None else None  # positions, ascending
        total = len(self.frames) if selected is None else len(selected)
        if sort == "error":
            page = self._error_order(selected, obj_id)[offset : offset + limit]
        elif selected is not None:
            page = selected[offset : offset + limit]
        else:
            page = range(min(offset, total), min(offset + limit, total))
        return S.FrameList(total=total, scored=self.num_scored(), num_frames=self.num_frames, offset=offset,
                           frames=[self.summary_of(self.frames.at(int(p)), obj_id) for p in page])

    def _error_order(self, selected: np.ndarray | None, obj_id: int | None = None) -> np.ndarray:
        """Positions of the frames (all, or ``selected``) by error: the frames scored so far first, by their
        worst error (a missed target is the worst of all, then the worst ADD(-S) in units of its threshold,
        so failures come first), then more failing instances; ties and the unscored frames after them in id
        order. With ``obj_id``, the errors of its instances alone. Kept until the board or the selection
        changes."""
        stats = self.board.scored_stats()
        key = (len(stats), None if selected is None else id(selected), obj_id)
        with self._order_lock:
            if self._order is not None and self._order[0] == key:
                return self._order[1]
        keyed = []
        for fid, st in stats.items():
            pos = self._positions.get(fid)
            if pos is None:
                pos = self._positions.setdefault(fid, self.frames.position(fid))
            st = st.of(obj_id)
            keyed.append((-st.sort_error, -st.failed, pos))
        keyed.sort()
        scored = np.array([k[-1] for k in keyed], dtype=np.int64)
        is_scored = np.zeros(len(self.frames), dtype=bool)
        is_scored[scored] = True
        if selected is not None:
            scored = scored[np.isin(scored, selected)]
        rest = np.flatnonzero(~is_scored) if selected is None else selected[~is_scored[selected]]
        order = np.concatenate([scored, rest])
        with self._order_lock:
            self._order = (key, order)
        return order

    # -- network maps --------------------------------------------------------------------------------------

    def heatmap_png(self, frame_id: str, obj_id: int, keypoint: int | None = None) -> bytes:
        """The heatmap of one keypoint of an object, or the maximum over its keypoints (``encode.heatmap_png``);
        kept (a frame's maps do not change)."""
        def make() -> bytes:
            hm, _ = self.networks.of_object(self.ref(frame_id), obj_id)
            return encode.heatmap_png(hm, keypoint, obj_id=obj_id)

        return self._kept(("heatmap", frame_id, obj_id, keypoint), make)

    def paf_png(self, frame_id: str, obj_id: int, edge: int | None = None) -> bytes:
        """The PAF of one edge, or per cell the strongest edge (``encode.paf_png``); kept."""
        def make() -> bytes:
            _, pf = self.networks.of_object(self.ref(frame_id), obj_id)
            return encode.paf_png(pf, edge, obj_id=obj_id)

        return self._kept(("paf", frame_id, obj_id, edge), make)

    # -- response bodies kept ------------------------------------------------------------------------------

    def cached(self, endpoint: str, frame_id: str, *args) -> bytes | None:
        """The body that ``overlay_json`` (``endpoint`` "overlay"), ``heatmap_png`` ("heatmap") or ``paf_png``
        ("paf") gave for these arguments and kept, or None. It computes nothing and never waits for long, so
        that the server's event loop can answer from it without a worker thread."""
        return self.responses.get((endpoint, frame_id, *args)) if self.responses is not None else None

    def _kept(self, key: tuple, make) -> bytes:
        """``make()``'s bytes, kept under ``key`` (the first kept wins; without the cache, made every time)."""
        data = self.responses.get(key) if self.responses is not None else None
        if data is None:
            data = make()
            if self.responses is not None:
                data = self.responses.put(key, data)
        return data

    # -- decoding and scoring ------------------------------------------------------------------------------

    def start(self) -> None:
        """Predict and score every frame in a background thread (frames asked for meanwhile come first); the
        decode processes start too."""
        self.board.start()
        if self.decode_pool is not None:
            self.decode_pool.start()

    def stop(self) -> None:
        self.board.stop()
        if self.decode_pool is not None:
            self.decode_pool.close()

    def num_scored(self) -> int:
        return self.board.num_scored()

    def wait_scored(self, timeout: float | None = None) -> bool:
        """Block until every frame is scored (True) or ``timeout`` seconds have passed (False). Without a
        running background thread, scores the rest here."""
        return True if self.source == "ground_truth" else self.board.wait(timeout)

    def model_infos(self) -> list[S.ModelInfo]:
        """The session's networks, each with its own stored settings and the sliders at them."""
        nets = self.networks.nets
        if not nets:
            return []
        k_max = max(o.num_keypoints for o in self.networks.specs.values())
        return [S.ModelInfo(index=i, name=net.name, obj_ids=[o.obj_id for o in net.predictor.objects],
                            decode=decoding.params_of(net.predictor.decode_cfg),
                            sliders=decoding.sliders(net.predictor.decode_cfg, k_max))
                for i, net in enumerate(nets)]

    def _compute_default(self, ref: FrameRef) -> Computed:
        """The prediction with the checkpoints' own decoder settings (``ScoreBoard`` calls it once a frame)."""
        maps = None
        if self.source == "checkpoints":
            maps = self.networks.maps(ref)
            cfgs = decoding.model_configs(self.networks.nets)
            instances, peaks, timings = decoding.decode_maps(self.networks.nets, maps, ref.frame.K, cfgs)
            params = [decoding.params_of(c) for c in cfgs]
        elif self.source == "results":
            f = ref.frame
            (instances, timings), peaks, params = decoding.results_instances(
                self._results.get((f.split, f.scene_id, f.im_id), [])), [], []
        else:
            instances, peaks, timings, params = [], [], {}, []
        pred, stats, scores = self.scorer.prediction(ref, instances, peaks, timings, params)
        return pred, stats, scores, maps

    def overlay(self, frame_id: str) -> S.Overlay:
        """Everything the page draws on a frame, with the default decoder settings."""
        ref = self.ref(frame_id)
        pred, maps = self.board.get(ref)
        if maps is None and self.source == "checkpoints":
            maps = self.networks.maps(ref)
        h, w = self.image_hw(ref)
        return S.Overlay(frame=self.summary_of(ref), width=w, height=h, K=ref.frame.K.tolist(),
                         maps=self.networks.map_infos(maps), prediction=pred)

    def overlay_json(self, frame_id: str) -> bytes:
        """``overlay`` serialised (JSON bytes), kept once the frame is scored: its prediction, stats and map
        geometry are then fixed for the session (unscored, or without the cache, serialised every time)."""
        data = self.cached("overlay", frame_id)
        if data is None:
            ov = self.overlay(frame_id)
            data = ov.model_dump_json().encode()
            if ov.frame.scored and self.responses is not None:
                data = self.responses.put(("overlay", frame_id), data)
        return data

    def decode(self, frame_id: str, request: S.DecodeRequest) -> S.Prediction:
        """Grouping and PnP re-run on the frame's cached network output with other settings, per model
        (``request.models[i]`` for network ``i``; missing or None: its stored settings)."""
        ref = self.ref(frame_id)
        if not self.networks:
            raise Unavailable("nothing to decode: this session has no network (start it with --checkpoint)")
        nets = self.networks.nets
        cfgs = decoding.model_configs(nets, request.models)  # BadRequest for too many entries
        maps = self.networks.maps(ref)
        if self.decode_pool is None:
            instances, peaks, timings = decoding.decode_maps(nets, maps, ref.frame.K, cfgs)
        else:
            instances, peaks, timings = self.decode_pool.run(nets, maps, ref.frame.K, cfgs)
        # Scoring the decoded instances holds the GIL: one request at a time, as with one decode thread, so
        # that the decodes under way in the pool do not slow the browsing down more than that.
        with self._score_lock:
            return self.scorer.prediction(ref, instances, peaks, timings, [decoding.params_of(c) for c in cfgs])[0]

    def summary(self) -> S.Summary:
        """The per-object AuC table (the paper's format) and accuracy-threshold curves of the frames scored."""
        refs, scores = self.board.scored()
        complete = self.source == "ground_truth" or len(refs) == self.num_frames
        return summary(scores, [self.image_hw(r)[1] for r in refs], self.models, self.names, complete=complete,
                       scored=len(refs), num_frames=self.num_frames)

    def summary_frames(self, obj_id: int, metric: str, max_error: float | None = None) -> S.SummaryFrames:
        """The instances behind a figure of the summary (``scoring.summary_frames``), of the frames scored."""
        from kppaf_core.evaluation.registry import UnknownMetricError

        if obj_id not in self.models:
            raise NotFound(f"obj_id {obj_id} is not scored in this session (scored: {sorted(self.models)})")
        try:
            return summary_frames(self.board.scored_frames(), self.models, obj_id, metric, max_error)
        except UnknownMetricError as err:
            raise BadRequest(str(err)) from None

    # -- info ----------------------------------------------------------------------------------------------

    def note(self) -> str:
        """What the frames are (synthetic: kppaf synth's seed) and, per network, whether it was trained on
        them, so that a split named "train" is not taken for training data when it was held out."""
        import json

        root = Path(self.dataset.root).resolve()
        parts = []
        try:
            synth = json.loads((root / "synth_config.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            synth = None
        if isinstance(synth, dict) and synth.get("generator") == "kppaf.synth":
            parts.append(f"synthetic frames rendered by kppaf synth (seed {synth.get('seed', '?')})")
        nets = self.networks.nets
        seen, elsewhere, unknown = [], [], []
        for net in nets:
            if net.trained_on is None:
                unknown.append(net.name)
                continue
            folder, split = net.trained_on
            p = Path(folder).expanduser()
            try:
                same = p.exists() and p.resolve() == root
            except OSError:
                same = False
            (seen if same else elsewhere).append((net.name, split if same else p.name))
        for name, split in seen:
            parts.append(f"{name} was trained on split '{split}' of these frames: its scores there are not held out")
        if elsewhere and not seen:
            names = sorted({folder for _, folder in elsewhere})
            parts.append(f"held out: no model shown was trained on this folder (they were trained on "
                         f"{', '.join(repr(n) for n in names)}); the split names ({', '.join(self.splits)}) are "
                         "the dataset's own, not training data")
        elif elsewhere:
            parts.append("trained on other folders: " + ", ".join(f"{n} ({f!r})" for n, f in elsewhere))
        if unknown:
            parts.append(f"the training data of {', '.join(unknown)} is not recorded")
        return "; ".join(parts)

    def info(self) -> S.Info:
        infos = self.dataset.models_info()
        objects = []
        for oid in self.obj_ids:
            spec = self.networks.specs.get(oid)
            net = self.networks.net_of.get(oid)
            model = self.models.get(oid)
            symmetric = model.symmetric if model else (infos[oid].is_symmetric if oid in infos else False)
            edges = [(int(a), int(b)) for a, b in spec.edges] if spec else []
            objects.append(S.ObjectInfo(
                obj_id=oid, name=self.names.get(oid, f"obj {oid}"), diameter_mm=self.diameters.get(oid),
                symmetric=bool(symmetric), num_keypoints=spec.num_keypoints if spec else 0,
                keypoint_names=net.keypoint_names.get(oid, []) if net else [],
                edges=edges, has_maps=net is not None,
                model=self.networks.nets.index(net) if net is not None else None,
                edge_colours=edge_colours(len(edges))))
        return S.Info(title=self.title, dataset=self.dataset.name, source=self.source, splits=self.splits,
                      num_frames=self.num_frames, objects=objects, note=self.note(), has_maps=bool(self.networks),
                      models=self.model_infos(), thresholds=metric_thresholds(),
                      box_edges=BOX_EDGES.tolist(), colours=_COLOURS)
