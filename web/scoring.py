"""Scoring for the page: each frame's predictions matched to its ground truth and scored with
``kppaf_core.evaluation.evaluate.score_frame`` (the same numbers as ``kppaf eval``), the per-instance metric
rows, the dataset summary, and the board of default predictions that a background thread fills so that
frames can be sorted by error.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from kppaf_web import schemas as S
from kppaf_web.errors import NotFound, TooLarge
from kppaf_web.frames import FrameRef, Frames
from kppaf_web.pose_geometry import ObjectGeometry, floats, points, unposed

_LOG = logging.getLogger(__name__)


def metric_values(score, model, width: int) -> list[S.MetricValue]:
    """The per-instance metrics of the registry (``kppaf_core.evaluation.registry.METRICS``, those with a
    pass rule, in its order) of one scored ground truth (``InstanceScore``) of an object (``ObjectModel``)
    in an image ``width`` pixels wide: value (None when no estimate was matched), threshold, passed."""
    out = []
    for m in S.PER_INSTANCE_METRICS:
        value, thr = m.error(score, model), m.threshold(model, width)
        out.append(S.MetricValue(name=m.name, value=value if math.isfinite(value) else None, unit=m.unit,
                                 threshold=thr, passed=m.passes(value, thr)))
    return out


def metric_thresholds() -> list[S.MetricThreshold]:
    """When each per-instance metric passes, for the page's legend (the registry's words)."""
    return [S.MetricThreshold(name=m.name, threshold=m.threshold_text, description=m.description)
            for m in S.PER_INSTANCE_METRICS]


@dataclass(frozen=True)
class FrameStats:
    """The default prediction's numbers of one frame (or of one object's instances in it), for the frame list."""

    num_pred: int
    failed: int
    missed: int
    error: float | None  # the worst first-metric (ADD(-S)) error in units of its threshold, of the matched
    by_object: tuple[tuple[int, "FrameStats"], ...] = ()  # obj_id -> the same numbers of its instances alone

    def of(self, obj_id: int | None) -> "FrameStats":
        """These numbers, or those of ``obj_id``'s instances alone (zero failures without any)."""
        if obj_id is None:
            return self
        return dict(self.by_object).get(obj_id, FrameStats(0, 0, 0, None))

    @property
    def sort_error(self) -> float:
        """The frame's error in the order by error: a missed target is the worst (inf); -1 without any."""
        return math.inf if self.missed else (self.error if self.error is not None else -1.0)


def _tally(rows: list[tuple[int, bool, bool, float | None]], num_pred: int) -> FrameStats:
    """FrameStats of ``(obj_id, missed, failed, error ratio)`` rows of scored ground truths."""
    errors = [r[3] for r in rows if r[3] is not None]
    return FrameStats(num_pred=num_pred, failed=sum(r[2] for r in rows), missed=sum(r[1] for r in rows),
                      error=max(errors) if errors else None)


class Scorer:
    """Predictions of a frame -> what the page shows of them, scored against the ground truth. Thread-safe.

    Args:
        frames: the session's frames (image sizes).
        geometry: obj_id -> drawing geometry (objects without a model file are drawn without a pose).
        specs: obj_id -> ``ObjectSpec`` of the objects with a keypoint set (their ground-truth keypoints).
        models: obj_id -> ``evaluate.ObjectModel`` of the objects scored.
        min_visib: score only the ground truths at least this visible.
        cache: keep each frame's ground-truth geometry.
    """

    def __init__(self, frames: Frames, geometry: dict[int, ObjectGeometry], specs: dict, models: dict, *,
                 min_visib: float = 0.0, cache: bool = True) -> None:
        self.frames = frames
        self.geometry = geometry
        self.specs = specs
        self.models = models
        self.min_visib = float(min_visib)
        self.cache = cache
        self._lock = threading.Lock()
        self._gt: dict[str, list[tuple[object, S.PoseGeometry, list[S.Point | None]]]] = {}

    def ground_truth(self, ref: FrameRef):
        """Per GT instance: (instance, pose geometry, projected keypoints); cached, the ground truth is fixed."""
        from kppaf_core.learning.dataset import frame_keypoints

        with self._lock:
            cached = self._gt.get(ref.id)
        if cached is not None:
            return cached
        f = ref.frame
        hw = self.frames.image_hw(ref)
        kps: dict[int, list[S.Point | None]] = {}
        for spec in self.specs.values():
            uv, _, gt_ids = frame_keypoints(f, spec)
            for n, g in enumerate(gt_ids):
                kps[g] = points(uv[n])
        out = []
        for inst in f.instances:
            geom = self.geometry.get(inst.obj_id)
            pose = (geom.pose(inst.R_cam_obj, inst.t_cam_obj_mm, f.K, hw) if geom
                    else unposed(inst.R_cam_obj, inst.t_cam_obj_mm))
            out.append((inst, pose, kps.get(inst.gt_id, [])))
        if self.cache:
            with self._lock:
                self._gt[ref.id] = out
        return out

    def prediction(self, ref: FrameRef, instances: list, peaks: list[S.PeakList], timings: dict[str, float],
                   params: list[S.DecodeParams]) -> tuple[S.Prediction, FrameStats, list]:
        """The page's view of a frame's predicted instances (``predict.PredictedInstance``), their stats for
        the frame list, and ``score_frame``'s per-ground-truth scores."""
        from kppaf_core.evaluation.evaluate import score_frame

        f = ref.frame
        hw = self.frames.image_hw(ref)
        scores, _ = (score_frame(f, instances, self.models, min_visib=self.min_visib) if self.models
                     else ([], []))
        by_gt = {(s.obj_id, s.gt_id): s for s in scores}
        # The estimate each ground truth was scored against (score_frame's own one-to-one matching).
        matched_gt = {s.est_index: s.gt_id for s in scores if s.est_index is not None}  # instance index -> gt_id
        gt_of_inst = {g: n for n, g in matched_gt.items()}

        gt_out, rows = [], []
        for inst, pose, kps in self.ground_truth(ref):
            s = by_gt.get((inst.obj_id, inst.gt_id))
            model = self.models.get(inst.obj_id)
            metrics = metric_values(s, model, hw[1]) if s is not None else []
            diagnostics = None
            if s is not None:
                if not s.matched:
                    rows.append((inst.obj_id, True, True, None))
                else:
                    m = metrics[0]  # the registry's first metric, ADD(-S), decides a frame's pass or fail
                    ratio = m.value / m.threshold if m.value is not None and m.threshold > 0 else None
                    rows.append((inst.obj_id, False, not m.passed, ratio))
                    diagnostics = _diagnostics(s, instances[s.est_index], inst, model, f.K)
            gt_out.append(S.GroundTruth(obj_id=inst.obj_id, gt_id=inst.gt_id, visib_fract=inst.visib_fract,
                                        covered=model is not None, keypoints=kps, pose=pose,
                                        matched=gt_of_inst.get(inst.gt_id) if s else None, metrics=metrics,
                                        diagnostics=diagnostics))
        pred_out = []
        for n, e in enumerate(instances):
            geom = self.geometry.get(e.obj_id)
            pose = geom.pose(e.R_cam_obj, e.t_cam_obj_mm, f.K, hw) if (e.has_pose and geom) else None
            g = matched_gt.get(n)
            s = by_gt.get((e.obj_id, g)) if g is not None else None
            pred_out.append(S.PredictedInstance(
                index=n, obj_id=e.obj_id, score=float(e.score), keypoints=points(e.uv_px),
                keypoint_scores=floats(e.keypoint_score), num_keypoints=int(np.isfinite(e.uv_px).all(axis=1).sum()),
                pose=pose, inliers=[bool(v) for v in e.inliers],
                reproj_error_px=float(e.reproj_error_px) if math.isfinite(e.reproj_error_px) else None,
                matched_gt_id=g, metrics=metric_values(s, self.models[e.obj_id], hw[1]) if s is not None else []))
        pred = S.Prediction(params=params, instances=pred_out, ground_truth=gt_out, peaks=peaks, timings_ms=timings)
        per_object = tuple((oid, _tally([r for r in rows if r[0] == oid],
                                        sum(e.obj_id == oid for e in instances)))
                           for oid in sorted({r[0] for r in rows}))
        stats = dataclasses.replace(_tally(rows, len(instances)), by_object=per_object)
        return pred, stats, scores


def _diagnostics(score, est, gt, model, K) -> S.Diagnostics:
    """The page's view of a matched ground truth's diagnostics (``InstanceScore``'s), with the true
    keypoint projections its keypoint errors are measured from."""
    from kppaf_core.evaluation.evaluate import keypoint_truth

    truth = keypoint_truth(est, gt, model, K)
    errs = score.keypoint_err_px or ()
    return S.Diagnostics(depth_ratio=score.depth_ratio, lateral_mm=score.lateral_mm, rotation_deg=score.rotation_deg,
                         score=score.score, inliers=score.inliers,
                         keypoint_err_px=[float(v) if math.isfinite(v) else None for v in errs],
                         keypoint_truth=points(truth[0]) if truth is not None else [])


def summary(scores: Sequence, image_widths: Sequence[int], models: dict, names: dict[int, str], *,
            complete: bool, scored: int, num_frames: int) -> S.Summary:
    """The per-object AuC table (the paper's format) and accuracy-threshold curves of the scores so far
    (``evaluate.InstanceScore``, with the widths of the images of the frames scored)."""
    from kppaf_core.evaluation import metrics as M
    from kppaf_core.evaluation.evaluate import EvalResult, format_table

    result = EvalResult(scores=list(scores), models=models, image_widths=list(image_widths))
    table = result.table() if scores else {}

    def pct(recall):  # a BOP recall (0..1) in %, the table's one scale
        return 100.0 * float(recall) if math.isfinite(recall) else None

    from kppaf_core.evaluation.evaluate import DETECTION_COLUMN

    diagnostics = result.diagnostics() if scores else {}
    rows = [S.AucRow(key=key, name="mean" if key == "mean" else names.get(int(key), f"obj {key}"),
                     add=v["ADD"], adds=v["ADD-S"], proj2d=v["2D"], mssd=pct(v["MSSD"]), mspd=pct(v["MSPD"]),
                     detected=v[DETECTION_COLUMN] if math.isfinite(v[DETECTION_COLUMN]) else None, n=int(v["n"]),
                     depth_ratio=diagnostics.get(key, {}).get("median_depth_ratio"),
                     keypoint_err_px=diagnostics.get(key, {}).get("keypoint_median_err_px", []))
            for key, v in table.items()]
    markdown = format_table({"paf": table}, names).split("\n\nBOP")[0].rstrip() + "\n" if table else ""
    panels = []
    for metric in S.CURVE_METRICS:  # the registry's AuC metrics, on their AuC ranges
        curves = []
        for oid in sorted({s.obj_id for s in scores}):
            errs = metric.errors([s for s in scores if s.obj_id == oid], models[oid])  # (n,)
            thr, acc = M.accuracy_curve(errs, metric.curve_max, num=201)
            curves.append(S.Curve(obj_id=oid, name=names.get(oid, f"obj {oid}"),
                                  threshold=np.round(thr, 4).tolist(), accuracy=np.round(acc, 5).tolist()))
        panels.append(S.CurvePanel(metric=metric.name, unit=metric.unit, max_threshold=metric.curve_max,
                                   curves=curves))
    return S.Summary(complete=complete, scored=scored, num_frames=num_frames, table=rows, markdown=markdown,
                     curves=panels)


def summary_frames(scored: Sequence[tuple[str, Sequence]], models: dict, obj_id: int, metric_name: str,
                   max_error: float | None = None) -> S.SummaryFrames:
    """The instances of ``obj_id`` behind a figure of the summary, worst first (a miss is the worst):
    ``scored`` is ``(frame id, its scores)`` per frame scored; ``max_error``, a curve point's threshold,
    keeps those counted there (error <= it). ``metric_name``: a registry metric (its name or column).

    Raises:
        kppaf_core.evaluation.registry.UnknownMetricError: another metric name (a ValueError).
    """
    from kppaf_core.evaluation.registry import metric

    m = metric(metric_name)
    model = models.get(obj_id)
    found = []
    if model is not None:
        for frame_id, scores in scored:
            for s in scores:
                if s.obj_id != obj_id:
                    continue
                e = m.error(s, model)
                if max_error is not None and not e <= max_error:
                    continue
                found.append((-e if not math.isnan(e) else math.inf, frame_id, s.gt_id, e))
    found.sort()
    return S.SummaryFrames(obj_id=obj_id, metric=m.name, max_error=max_error, instances=[
        S.InstanceRef(frame_id=fid, gt_id=g, error=e if math.isfinite(e) else None) for _, fid, g, e in found])


Computed = tuple[S.Prediction, FrameStats, list, object]  # prediction, stats, scores, anything else (maps)


class ScoreBoard:
    """Each frame's prediction with the checkpoints' decoder settings, computed once and kept with its
    scores; a background thread computes every frame in turn (a frame asked for meanwhile is computed at
    once by its request). Thread-safe.

    Args:
        refs: the frames, in the order the thread visits them.
        compute: ``ref -> (prediction, stats, scores, extra)``; ``extra`` (the network maps) goes back to the
            caller that computed it.
        keep: keep what was computed (off: every call computes again; nothing counts as scored).
        prepare: called with each batch of ``batch_size`` frames not scored yet before their ``compute``
            (the networks' batched pass, whose maps ``compute`` then finds kept), the next batch's while
            this one is scored.
    """

    def __init__(self, refs: Sequence[FrameRef], compute: Callable[[FrameRef], Computed], *, keep: bool,
                 prepare: Callable[[Sequence[FrameRef]], None] | None = None, batch_size: int = 1) -> None:
        self.refs = refs  # not copied: a session's refs are a view that makes each FrameRef when asked for
        self._compute = compute
        self.keep = keep
        self._prepare = prepare
        self.batch_size = batch_size
        self._lock = threading.Lock()
        self._frame_locks: dict[str, threading.Lock] = {}
        self._done: dict[str, tuple[S.Prediction, FrameStats]] = {}
        self._scores: dict[str, tuple[FrameRef, list]] = {}  # in the order the frames were scored
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _frame_lock(self, frame_id: str) -> threading.Lock:
        with self._lock:
            return self._frame_locks.setdefault(frame_id, threading.Lock())

    def get(self, ref: FrameRef) -> tuple[S.Prediction, object]:
        """The frame's default prediction, and the ``extra`` of ``compute`` when it was computed by this call
        (else None)."""
        with self._lock:
            done = self._done.get(ref.id)
        if done is not None:
            return done[0], None
        with self._frame_lock(ref.id):  # one computation per frame, however many requests wait for it
            with self._lock:
                done = self._done.get(ref.id)
            if done is not None:
                return done[0], None
            pred, stats, scores, extra = self._compute(ref)
            if self.keep:
                with self._lock:
                    self._done[ref.id] = (pred, stats)
                    self._scores[ref.id] = (ref, scores)
            return pred, extra

    def stats(self, frame_id: str) -> FrameStats | None:
        with self._lock:
            done = self._done.get(frame_id)
        return done[1] if done else None

    def num_scored(self) -> int:
        with self._lock:
            return len(self._done)

    def scored_stats(self) -> dict[str, FrameStats]:
        """frame id -> stats of every frame scored so far (a copy)."""
        with self._lock:
            return {fid: done[1] for fid, done in self._done.items()}

    def scored_frames(self) -> list[tuple[str, list]]:
        """``(frame id, its scores)`` of every frame scored so far, in the order they were scored."""
        with self._lock:
            return [(ref.id, scores) for ref, scores in self._scores.values()]

    def scored(self) -> tuple[list[FrameRef], list]:
        """The frames scored so far, in the order they were scored (``refs`` order, but for the frames the
        page asked for first), and all their scores. Costs the frames scored, not every frame of ``refs``."""
        with self._lock:
            done = list(self._scores.values())
        return [ref for ref, _ in done], [s for _, scores in done for s in scores]

    def start(self) -> None:
        """Compute every frame in a background thread (once; only when results are kept)."""
        if not self.keep or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="kppaf-inspect-precompute", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until every frame is scored (True) or ``timeout`` seconds have passed (False). Without a
        running background thread, computes the rest here."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.num_scored() < len(self.refs):
            if self._thread is None or not self._thread.is_alive():
                for ref in self.refs:
                    self.get(ref)
                return True
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def _run(self) -> None:
        """Visit the frames in batches; with ``prepare``, the next batch's network pass runs in a second thread
        while this batch is decoded and scored (on two cores, the network and the scoring overlap)."""
        from concurrent.futures import ThreadPoolExecutor

        def batches():
            n = len(self.refs)
            for start in range(0, n, self.batch_size):
                yield [self.refs[i] for i in range(start, min(start + self.batch_size, n))]

        def prepare(batch):
            with self._lock:
                todo = [r for r in batch if r.id not in self._done]
            if todo and self._prepare is not None and not self._stop.is_set():
                try:
                    self._prepare(todo)
                except Exception:  # each frame's own computation reports it
                    _LOG.exception("frames %s ... %s: the network pass failed", todo[0].id, todo[-1].id)

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kppaf-inspect-network") as pool:
            it = batches()
            batch = next(it, None)
            pending = pool.submit(prepare, batch) if batch is not None else None
            while batch is not None:
                pending.result()
                following = next(it, None)
                pending = pool.submit(prepare, following) if following is not None else None
                for ref in batch:
                    if self._stop.is_set():
                        return
                    try:
                        self.get(ref)
                    except (NotFound, TooLarge) as err:  # a bad frame (its file named in the log already)
                        _LOG.warning("frame %s: not scored: %s", ref.id, err)
                    except Exception:  # keep going: the frame's own request reports the error
                        _LOG.exception("frame %s: prediction failed", ref.id)
                batch = following