"""Evaluation on a BOP split: predictions matched to ground truth, ADD / ADD-S / 2D projection AuC per
object in the paper's format, MSSD / MSPD recalls, the BOP results CSV and accuracy-threshold curves.

Each estimate is matched to the closest ground truth of its class (by translation), one to one; a ground
truth left without an estimate counts as a failure at every threshold. The ADD column uses ADD-S for the
objects the chosen convention calls symmetric (PoseCNN's "ADD(-S)"); the ADD-S column uses ADD-S for all.

The estimates come from a predictor run on the frames (``evaluate_frames``) or from any method's BOP results
CSV (``evaluate_results``); both go through ``score_frame``, so the two are scored by the same rules.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, Sequence

import numpy as np

from kppaf_core.config import EVAL_BATCH_SIZE
from kppaf_core.evaluation import metrics as M
from kppaf_core.evaluation.registry import AR_COLUMN, METRICS, average_recall, table_columns
from kppaf_core.evaluation.scores import MIN_DETECTION_INLIERS, InstanceScore, ObjectModel, detection_rate

DETECTION_COLUMN = "det"
"""Table key of the detection rate (percent of the targets at least 10 % visible given a pose on >= 4 keypoints)."""

__all__ = ["ObjectModel", "InstanceScore", "EvalResult", "object_models", "score_frame", "target_instances",
           "evaluate_frames", "evaluate_results", "format_table", "curves_png", "write_report",
           "default_convention", "format_depth_ratios", "pose_diagnostics", "keypoint_truth", "DIAGNOSTIC_FIELDS"]

Convention = Literal["bop", "posecnn", "keypoints"]


def default_convention(dataset) -> Convention:
    """The convention a dataset is scored by unless one is asked for: on the original YCB-Video layout its
    class ids are PoseCNN's, so the field's list (whatever symmetries a model's keypoint sets declare: a
    shape's symmetry that the texture breaks, say); elsewhere the keypoint sets' and models_info's."""
    return "posecnn" if dataset.layout == "ycbv" else "keypoints"

_LOG = logging.getLogger(__name__)


@dataclass
class EvalResult:
    scores: list[InstanceScore] = field(default_factory=list)
    estimates: list = field(default_factory=list)  # bop.PoseResult, for the results CSV
    models: dict[int, ObjectModel] = field(default_factory=dict)
    image_widths: list[int] = field(default_factory=list)
    timings_ms: list[dict] = field(default_factory=list)

    def table(self) -> dict[str, dict[str, float]]:
        """Per object (by obj_id, plus ``mean``): each registry metric's value under its ``column``
        (``ADD``, ``ADD-S``, ``2D`` AuC in percent, ``MSSD``, ``MSPD``, ``VSD`` recall), the instance count
        ``n`` and BOP's ``AR``. MSPD uses the median image width (640 when none was recorded)."""
        out: dict[str, dict[str, float]] = {}
        width = int(np.median(self.image_widths)) if self.image_widths else 640
        for oid in sorted({s.obj_id for s in self.scores}):
            rows = [s for s in self.scores if s.obj_id == oid]
            model = self.models[oid]
            entry: dict[str, float] = {m.column: m.aggregate(m.errors(rows, model), model, width) for m in METRICS}
            entry["n"] = len(rows)
            entry[AR_COLUMN] = average_recall(entry)
            entry[DETECTION_COLUMN] = detection_rate(rows)
            entry["n_vsd"] = sum(r.vsd is not None for r in rows)
            out[str(oid)] = entry
        if out:
            out["mean"] = {k: float(np.mean([v[k] for v in out.values()]))
                           for k in table_columns() + (DETECTION_COLUMN,)}
            out["mean"]["n"] = sum(v["n"] for k, v in out.items() if k != "mean")
            out["mean"]["n_vsd"] = sum(v["n_vsd"] for k, v in out.items() if k != "mean")
        return out

    def diagnostics(self) -> dict[str, dict[str, Any]]:
        """Per object (by obj_id): the medians over its matched instances of the depth ratio, the lateral
        and the rotation error, each keypoint's median 2D error (over the instances that predicted it), and
        ``n_instances``, how many matched instances the medians are of. A median of nothing is None."""
        def median(values) -> float | None:
            v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
            return float(np.median(v)) if v.size else None

        out: dict[str, dict[str, Any]] = {}
        for oid in sorted({s.obj_id for s in self.scores}):
            rows = [s for s in self.scores if s.obj_id == oid and s.matched]
            model = self.models[oid]
            n_kp = 0 if model.keypoints_mm is None else len(model.keypoints_mm)
            kp = [[r.keypoint_err_px[k] for r in rows if r.keypoint_err_px is not None] for k in range(n_kp)]
            out[str(oid)] = {"median_depth_ratio": median(r.depth_ratio for r in rows),
                             "median_lateral_mm": median(r.lateral_mm for r in rows),
                             "median_rotation_deg": median(r.rotation_deg for r in rows),
                             "keypoint_median_err_px": [median(v) for v in kp],
                             "n_instances": len(rows)}
        return out

    def summary(self) -> dict[str, float]:
        """The mean AuCs (ADD, ADD-S, 2D: the registry's ``"auc"`` metrics) over objects; empty when nothing
        was scored."""
        t = self.table()
        return {m.column: t["mean"][m.column] for m in METRICS if m.kind == "auc"} if t else {}


def object_models(dataset, obj_ids: Iterable[int], *, convention: Convention = "keypoints",
                  symmetric_by_keypoints: dict[int, bool] | None = None, renderable: bool = False,
                  specs: Mapping[int, object] | None = None) -> dict[int, ObjectModel]:
    """Dense model points, trees, diameters and symmetry sets of the dataset's models.

    ``convention`` decides which objects the ADD column scores with ADD-S: ``bop`` and ``posecnn`` are
    YCB-V's two lists, ``keypoints`` uses the symmetries of the keypoint sets (and models_info).
    ``specs``: obj_id -> the model's ``ObjectSpec`` (keypoints and their symmetries), for the keypoints' 2D
    errors; ``symmetric_by_keypoints`` defaults to their symmetries.
    """
    from kppaf_core.objects.symmetry import symmetry_transforms

    infos = dataset.models_info()
    specs = specs or {}
    if symmetric_by_keypoints is None:
        symmetric_by_keypoints = {oid: spec.symmetric for oid, spec in specs.items()}
    models = {}
    for oid in obj_ids:
        info = infos.get(oid)
        mesh = dataset.load_model_mm(oid)  # either layout's model, in mm (YCB-Video's are in metres)
        pts = np.asarray(mesh.vertices, dtype=np.float64)
        syms = symmetry_transforms(info.symmetries_discrete, info.symmetries_continuous) if info else np.eye(4)[None]
        if convention == "keypoints":
            symmetric = (symmetric_by_keypoints or {}).get(oid, False) or len(syms) > 1
        else:
            symmetric = oid in M.symmetric_ids(convention)
        diameter = float(info.diameter_mm) if info else float(M_diameter(pts))
        render_model = None
        if renderable and len(mesh.faces) == 0:
            # YCB-Video folders often hold points.xyz alone for some classes: nothing to render, so VSD skips
            # this object's instances (as it skips those of frames without depth); the rest is scored.
            _LOG.warning("obj_id %d: its model %s has points and no faces: its instances' VSD is not scored",
                         oid, _model_file(dataset, oid))
        elif renderable:
            from kppaf_core.data.render import RenderModel

            render_model = RenderModel.from_mesh(mesh)
        spec = specs.get(oid)
        kp_syms = (symmetry_transforms(spec.symmetries_discrete, list(spec.symmetries_continuous))
                   if spec is not None and spec.symmetric else None)
        models[oid] = ObjectModel(oid, pts, M.make_tree(pts), diameter, syms, symmetric, render_model,
                                  keypoints_mm=None if spec is None else np.asarray(spec.xyz_mm, np.float64),
                                  keypoint_symmetries=kp_syms)
    return models


def _model_file(dataset, obj_id: int) -> str:
    """The model file of ``obj_id`` for messages (the dataset's own reader's name of it, where it has one)."""
    try:
        return str(dataset.model_path(obj_id))
    except Exception:  # a message must not fail: any reader's error is reported where the model is read
        return "(model)"


def M_diameter(pts: np.ndarray) -> float:
    from kppaf_core.objects.mesh import diameter

    return diameter(pts)


def _match(estimates: list, gts: list) -> list[tuple[int, int]]:
    """One-to-one matching of estimates to ground truths of one class in one frame, as ``(estimate index,
    gt index)`` pairs.

    Only the ``len(gts)`` estimates with the highest ``score`` take part (BOP's rule for a known number of
    instances: extra guesses cannot buy a match), then pairs are taken greedily by translation distance.
    """
    if not estimates or not gts:
        return []
    order = sorted(range(len(estimates)), key=lambda i: -float(estimates[i].score))  # stable: ties keep order
    top = order[: len(gts)]
    d = np.array([[np.linalg.norm(estimates[i].t_cam_obj_mm - g.t_cam_obj_mm) for g in gts] for i in top])
    pairs = []
    used_e, used_g = set(), set()
    for flat in np.argsort(d, axis=None, kind="stable"):
        r, j = divmod(int(flat), len(gts))
        if r not in used_e and j not in used_g:
            pairs.append((top[r], j))
            used_e.add(r)
            used_g.add(j)
    return pairs


def score_frame(frame, instances: Sequence, models: dict[int, ObjectModel], *, time_s: float = -1.0,
                depth_test_mm: np.ndarray | None = None, min_visib: float = 0.0) -> tuple[list[InstanceScore], list]:
    """Scores of a frame's ground-truth instances of the evaluated objects, and its estimates as CSV rows.

    Each ground truth is scored against the estimate ``_match`` pairs it with: of a class with n instances
    in the frame, only the n highest-scored estimates count (all of them are written as rows).

    ``min_visib``: ground truths less visible than this (``visib_fract`` of scene_gt_info.json) are not
    targets: they are neither scored nor matched, as in BOP 2019, whose targets are the instances at least
    0.1 visible. 0 scores every annotated instance (the YCB-Video toolbox's rule).

    With the frame's depth image and renderable models, VSD is scored too (the estimate and the ground
    truth rendered alone, compared with the frame's depth as BOP 2019 does: all three as distances from the
    optical centre, ``vsd.depth_to_dist``).
    """
    from kppaf_core.data.bop import PoseResult

    scores, rows = [], []
    for oid, model in models.items():
        gts = target_instances(frame, oid, min_visib)
        est_idx = [n for n, e in enumerate(instances) if e.obj_id == oid and e.has_pose]
        ests = [instances[n] for n in est_idx]
        for e in ests:
            rows.append(PoseResult(frame.scene_id, frame.im_id, oid, float(e.score), e.R_cam_obj, e.t_cam_obj_mm,
                                   time_s))
        matched = dict((j, i) for i, j in _match(ests, gts))
        for j, g in enumerate(gts):
            if j not in matched:
                inf = math.inf
                no_vsd = None if depth_test_mm is None or model.render_model is None else (inf,) * 10
                scores.append(InstanceScore(frame.scene_id, frame.im_id, oid, g.gt_id, False, inf, inf, inf, inf, inf,
                                            no_vsd, visib_fract=g.visib_fract))
                continue
            e = ests[matched[j]]
            inliers = getattr(e, "inliers", None)
            args = (e.R_cam_obj, e.t_cam_obj_mm, g.R_cam_obj, g.t_cam_obj_mm)
            diagnostics = pose_diagnostics(e, g, model, frame.K)
            scores.append(InstanceScore(
                frame.scene_id, frame.im_id, oid, g.gt_id, True,
                add_mm=M.add(*args, model.pts_mm),
                adds_mm=M.adds(*args, model.pts_mm, tree=model.tree),
                proj2d_px=M.proj2d(*args, frame.K, model.pts_mm),
                mssd_mm=M.mssd(*args, model.pts_mm, model.symmetries),
                mspd_px=M.mspd(*args, frame.K, model.pts_mm, model.symmetries),
                vsd=_vsd(model, e, g, frame.K, depth_test_mm),
                est_index=est_idx[matched[j]],
                # A results file's poses carry no keypoints (empty inliers): matched is detected.
                detected=inliers is None or len(inliers) == 0 or int(np.count_nonzero(inliers)) >= MIN_DETECTION_INLIERS,
                visib_fract=g.visib_fract,
                **diagnostics,
            ))
    return scores, rows


DIAGNOSTIC_FIELDS = ("score", "inliers", "depth_ratio", "lateral_mm", "rotation_deg", "keypoint_err_px")
"""The fields of ``InstanceScore`` that ``pose_diagnostics`` fills: why a matched pose is off."""


def keypoint_truth(est, gt, model: ObjectModel, K: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Each keypoint's true projection and 2D error: ``(uv_true (K, 2) px, err (K,) px)``, the error NaN
    where ``est`` has no keypoint; None without keypoints (a results file's poses, a model without a
    keypoint set).

    The truth is the ground-truth pose, or for a keypoint set with symmetries the symmetry-equivalent pose
    nearest the estimate's rotation (the keypoints the network could rightly have found there).
    """
    from kppaf_core.geometry import project

    uv = np.asarray(est.uv_px, dtype=np.float64)
    if model.keypoints_mm is None or uv.shape != (len(model.keypoints_mm), 2):
        return None
    R_gt, t_gt = np.asarray(gt.R_cam_obj, np.float64), np.asarray(gt.t_cam_obj_mm, np.float64).reshape(3)
    if model.keypoint_symmetries is not None and est.R_cam_obj is not None:
        _, s = M.re_sym(est.R_cam_obj, R_gt, model.keypoint_symmetries)
        S = model.keypoint_symmetries[s]
        R_gt, t_gt = R_gt @ S[:3, :3], R_gt @ S[:3, 3] + t_gt
    uv_true, _ = project(model.keypoints_mm, R_gt, t_gt, K)  # (K, 2)
    err = np.linalg.norm(uv - uv_true, axis=1)  # (K,) NaN where uv is
    return uv_true, err


def pose_diagnostics(est, gt, model: ObjectModel, K: np.ndarray) -> dict[str, Any]:
    """Why an estimate matched to a ground truth is off, as ``InstanceScore``'s ``DIAGNOSTIC_FIELDS``: its
    score, PnP inliers (None without keypoints), the translation error split into the depth ratio (estimated
    / true distance from the camera centre) and the lateral error (mm, perpendicular to the true viewing
    ray, ``metrics.depth_lateral``), the rotation error (degrees, the minimum over the object's
    ``rotation_symmetries``), and each keypoint's 2D error (``keypoint_truth``)."""
    inliers = getattr(est, "inliers", None)
    depth, lateral = M.depth_lateral(est.t_cam_obj_mm, gt.t_cam_obj_mm)
    rot, _ = M.re_sym(est.R_cam_obj, gt.R_cam_obj, model.rotation_symmetries)
    kp = keypoint_truth(est, gt, model, K)
    return {"score": float(est.score),
            "inliers": None if inliers is None or len(inliers) == 0 else int(np.count_nonzero(inliers)),
            "depth_ratio": depth, "lateral_mm": lateral, "rotation_deg": rot,
            "keypoint_err_px": None if kp is None else tuple(float(v) for v in kp[1])}


def target_instances(frame, obj_id: int, min_visib: float = 0.0) -> list:
    """The ground truths of ``obj_id`` in ``frame`` that are scored: those at least ``min_visib`` visible.

    Raises:
        ValueError: ``min_visib > 0`` and an instance has no ``visib_fract`` (no scene_gt_info.json entry).
    """
    gts = [g for g in frame.instances if g.obj_id == obj_id]
    if min_visib <= 0.0:
        return gts
    for g in gts:
        if g.visib_fract is None:
            raise ValueError(f"scene {frame.scene_id} image {frame.im_id} gt_id {g.gt_id}: no visib_fract in "
                             f"scene_gt_info.json to compare with the minimum visible fraction {min_visib}")
    return [g for g in gts if g.visib_fract >= min_visib]


def _vsd(model: ObjectModel, est, gt, K: np.ndarray, depth_test_mm: np.ndarray | None) -> tuple[float, ...] | None:
    if depth_test_mm is None or model.render_model is None:
        return None
    from kppaf_core.data.render import render_depth
    from kppaf_core.evaluation.vsd import VSD_DELTA_MM, depth_to_dist, vsd, vsd_taus

    hw = depth_test_mm.shape
    d_est = render_depth([(model.render_model, est.R_cam_obj, est.t_cam_obj_mm)], K, hw)
    d_gt = render_depth([(model.render_model, gt.R_cam_obj, gt.t_cam_obj_mm)], K, hw)
    # BOP compares distances from the optical centre, not z-depths: off the image centre the two differ by
    # sqrt(1 + x^2 + y^2), on both the tau test and the delta visibility test.
    dist_est, dist_gt, dist_test = (depth_to_dist(d, K) for d in (d_est, d_gt, depth_test_mm))
    errors = vsd(dist_est, dist_gt, dist_test, delta_mm=VSD_DELTA_MM, taus=vsd_taus(model.diameter_mm))
    return tuple(float(v) for v in errors)


PROGRESS_FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed} elapsed, ETA {remaining}, {rate_noinv_fmt}]"
"""The evaluation progress bar (on standard error): frames per second even below one a second (tqdm's own
format turns to seconds per frame there), and the time left."""


def _score_frames(frames: Sequence, estimates: Iterable, models: dict, *, progress: bool | str, vsd: bool,
                  min_visib: float) -> EvalResult:
    """Score every frame's estimates: ``estimates`` yields, frame by frame in the order of ``frames``,
    ``(instances, time_s, image_width, timings_ms)`` (``image_width`` or ``timings_ms`` None when unknown).
    The one loop of both evaluation paths. ``progress``: show a progress bar; a string names it (e.g. the
    model's object)."""
    result = EvalResult(models=models)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(frames), desc=progress if isinstance(progress, str) else None, unit="frame",
                   bar_format=PROGRESS_FORMAT, dynamic_ncols=True)
    no_depth = 0
    for frame, (instances, time_s, width, timings) in zip(frames, estimates, strict=True):
        depth = frame.load_depth_mm() if vsd and frame.depth_path is not None and frame.depth_scale else None
        no_depth += int(vsd and depth is None)
        scores, rows = score_frame(frame, instances, models, time_s=time_s, depth_test_mm=depth, min_visib=min_visib)
        result.scores.extend(scores)
        result.estimates.extend(rows)
        if width is not None:
            result.image_widths.append(width)
        if timings is not None:
            result.timings_ms.append(timings)
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    if no_depth:
        _LOG.warning("%d of %d frames have no depth image: VSD is scored on the other frames' instances",
                     no_depth, len(frames))
    return result


def evaluate_frames(predictor, frames: Sequence, dataset, *, convention: Convention = "keypoints",
                    progress: bool | str = False, vsd: bool = False, min_visib: float = 0.0,
                    batch_size: int = EVAL_BATCH_SIZE) -> EvalResult:
    """Predict on frames and score the ground-truth instances of the predictor's objects that are at least
    ``min_visib`` visible (all for 0; see ``score_frame``), VSD too when ``vsd`` and the frames have depth.
    ``progress``: a progress bar on standard error (frames/s, time left); a string is its label.
    ``batch_size``: frames per network call (``Predictor.predict_many``); the next batch's images are read
    in a background thread while this one is predicted and scored."""
    if not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
    # A model of more objects than the dataset has (e.g. calibrated on frames of one of them) is scored on
    # the dataset's own: an object it has no model of, and that no frame shows, has nothing to score.
    listed = set(dataset.obj_ids())
    if any(o.obj_id not in listed for o in predictor.objects):
        listed |= {i.obj_id for f in frames for i in f.instances}
    obj_ids = [o.obj_id for o in predictor.objects if o.obj_id in listed]
    models = object_models(dataset, obj_ids, convention=convention, renderable=vsd,
                           specs={o.obj_id: o for o in predictor.objects})

    def estimates():
        for batch, images in prefetched_images(frames, batch_size):
            for image, pred in zip(images, predictor.predict_many(images, [f.K for f in batch])):
                yield pred.instances, pred.timings_ms["total"] / 1e3, image.shape[1], pred.timings_ms

    return _score_frames(frames, estimates(), models, progress=progress, vsd=vsd, min_visib=min_visib)


def prefetched_images(frames: Sequence, batch_size: int) -> Iterable[tuple[Sequence, list[np.ndarray]]]:
    """``(batch, their RGB images)`` for consecutive batches of ``frames``, the next batch read by a
    background thread while the caller works on this one (image decoding releases the GIL)."""
    from concurrent.futures import ThreadPoolExecutor

    batches = [frames[i : i + batch_size] for i in range(0, len(frames), batch_size)]
    if not batches:
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kppaf-read") as pool:
        pending = pool.submit(lambda b=batches[0]: [f.load_rgb() for f in b])
        for n, batch in enumerate(batches):
            images = pending.result()
            if n + 1 < len(batches):
                pending = pool.submit(lambda b=batches[n + 1]: [f.load_rgb() for f in b])
            yield batch, images


def instances_from_results(rows: Sequence) -> tuple[list, float]:
    """One image's results rows (``bop.PoseResult``) as predicted instances with poses only (no keypoints),
    and the image's time in seconds (the largest of the rows', as BOP wants one per image; -1 unknown)."""
    from kppaf_core.inference.predict import PredictedInstance

    instances = [PredictedInstance(r.obj_id, np.zeros((0, 2)), np.zeros(0), r.score, r.R, r.t_mm,
                                   np.zeros(0, bool), float("nan")) for r in rows]
    return instances, max((r.time_s for r in rows), default=-1.0)


def evaluate_results(results: Sequence, frames: Sequence, dataset, *, obj_ids: Iterable[int] | None = None,
                     convention: Convention = "keypoints", progress: bool | str = False, vsd: bool = False,
                     min_visib: float = 0.0, where: str = "results") -> EvalResult:
    """Score another method's poses (``bop.PoseResult`` rows, e.g. ``read_results_csv``) on frames, exactly as
    ``evaluate_frames`` scores a predictor's: the same matching (of a class with n instances in a frame, the
    n highest-scored rows), ``min_visib`` targets, VSD when ``vsd`` and the frames have depth, and table.

    ``obj_ids``: the objects scored (default: those the rows name). A frame without rows of an object counts
    its instances as failures, as BOP does. ``convention="keypoints"`` has no keypoint sets here: the ADD
    column uses ADD-S for the objects with symmetries in the dataset's models_info. A frame's time is the
    rows' ``time_s`` (the largest, should they disagree, as BOP wants one per image), kept in ``timings_ms``
    when known. ``where``: the results' source (e.g. the CSV's path) for the messages.

    Raises:
        ValueError: there are rows, and none is of an image of ``frames``.
    """
    results = list(results)
    obj_ids = sorted({r.obj_id for r in results} if obj_ids is None else {int(o) for o in obj_ids})
    by_image: dict[tuple[int, int], list] = {}
    for r in results:
        by_image.setdefault((r.scene_id, r.im_id), []).append(r)
    images = {(f.scene_id, f.im_id) for f in frames}
    unused = sum(len(rows) for key, rows in by_image.items() if key not in images)
    if results and unused == len(results):
        raise ValueError(f"{where}: none of its {len(results)} rows is of one of the {len(frames)} frames scored "
                         f"(scene_id, im_id of another split or dataset?)")
    if unused:
        _LOG.warning("%s: %d of %d rows are not of a frame scored: left out", where, unused, len(results))
    models = object_models(dataset, obj_ids, convention=convention, renderable=vsd)

    def estimate(frame):
        instances, time_s = instances_from_results(by_image.get((frame.scene_id, frame.im_id), []))
        return instances, time_s, _image_width(frame), ({"total": time_s * 1e3} if time_s >= 0 else None)

    return _score_frames(frames, map(estimate, frames), models, progress=progress, vsd=vsd, min_visib=min_visib)


def _image_width(frame) -> int | None:
    """The frame's width from its image's header (the pixels are not decoded), None without an image."""
    if frame.rgb_path is None:
        return None
    from kppaf_core.data.bop import image_size

    return image_size(frame.rgb_path)[0]


def format_table(tables: dict[str, dict[str, dict[str, float]]], names: dict[int, str] | None = None) -> str:
    """The paper's table as Markdown: one row per object, the registry's AuC columns per decoding mode; then,
    when recalls were scored, BOP's recalls and AR of the first mode (one place: ``registry.METRICS``)."""
    names = names or {}
    modes = list(tables)
    cols = [m.column for m in METRICS if m.kind == "auc"]
    cols = cols + [DETECTION_COLUMN]
    title = {DETECTION_COLUMN: "detected %"}
    head = "| object | " + " | ".join(f"{title.get(c, c)} ({m})" if len(modes) > 1 else title.get(c, c)
                                     for m in modes for c in cols) + " | n |"
    sep = "|---|" + "---:|" * (len(modes) * len(cols) + 1)
    lines = [head, sep]
    first = tables[modes[0]]
    for key in first:
        label = "**mean**" if key == "mean" else names.get(int(key), f"obj {key}")
        vals = " | ".join(f"{tables[m].get(key, {}).get(c, float('nan')):.1f}" for m in modes for c in cols)
        lines.append(f"| {label} | {vals} | {int(first[key]['n'])} |")
    recalls = [m.column for m in METRICS if m.kind == "recall"]
    bop = recalls + [AR_COLUMN]
    if any(math.isfinite(v.get(c, float("nan"))) for v in first.values() for c in recalls):
        lines += ["", f"BOP recalls ({modes[0]}):", "", "| object | " + " | ".join(bop) + " |",
                  "|---|" + "---:|" * len(bop)]
        for key in first:
            label = "**mean**" if key == "mean" else names.get(int(key), f"obj {key}")
            vals = " | ".join("-" if not math.isfinite(first[key].get(c, float("nan"))) else f"{first[key][c]:.3f}"
                              for c in bop)
            lines.append(f"| {label} | {vals} |")
        total = first.get("mean", {})
        if "n_vsd" in total and 0 < total["n_vsd"] < total["n"]:
            unrendered = [names.get(int(k), f"obj {k}") for k, v in first.items()
                          if k != "mean" and v.get("n_vsd") == 0]
            lines += ["", f"VSD over {total['n_vsd']} of {total['n']} instances (and AR over the same): the others' "
                          "frames have no depth image"
                      + (f", or their object no mesh to render (points only: {', '.join(unrendered)})"
                         if unrendered else "") + "."]
    return "\n".join(lines) + "\n"


def format_depth_ratios(diagnostics: dict[str, dict[str, Any]], names: dict[int, str] | None = None) -> str:
    """One line: each object's median depth ratio (``EvalResult.diagnostics``), the estimated over the true
    distance from the camera (1.00 is right; above 1, the poses are too far)."""
    names = names or {}
    parts = [f"{names.get(int(k), f'obj {k}')} "
             + ("-" if d["median_depth_ratio"] is None else f"{d['median_depth_ratio']:.2f}")
             for k, d in diagnostics.items()]
    return "median depth ratio (estimated / true distance, over the matched instances): " + ", ".join(parts)


def curves_png(result: EvalResult, path: Path, names: dict[int, str] | None = None) -> Path:
    """Accuracy-threshold curves of the registry's AuC metrics on their AuC ranges (ADD(-S) and ADD-S to
    10 cm, 2D projection to 40 px), one panel per metric, one line per object."""
    import cv2

    names = names or {}
    panels = [(f"{m.name} [{m.unit}]", m.curve_max, m.error) for m in METRICS if m.kind == "auc"]
    pw, ph, pad = 360, 280, 50
    img = np.full((ph + 2 * pad, len(panels) * (pw + pad) + pad, 3), 255, np.uint8)
    colours = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]
    oids = sorted({s.obj_id for s in result.scores})
    font = cv2.FONT_HERSHEY_SIMPLEX
    for p, (title, max_t, err_of) in enumerate(panels):
        x0, y0 = pad + p * (pw + pad), pad
        cv2.rectangle(img, (x0, y0), (x0 + pw, y0 + ph), (0, 0, 0), 1)
        cv2.putText(img, title, (x0, y0 - 12), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for frac in (0.0, 0.5, 1.0):
            cv2.putText(img, f"{frac * max_t:g}", (x0 + int(frac * pw) - 10, y0 + ph + 18), font, 0.4, (0, 0, 0), 1)
            cv2.putText(img, f"{frac:.1f}", (x0 - 32, y0 + ph - int(frac * ph) + 4), font, 0.4, (0, 0, 0), 1)
        for c, oid in enumerate(oids):
            errors = np.array([err_of(s, result.models[oid]) for s in result.scores if s.obj_id == oid])
            thr, acc = M.accuracy_curve(errors, max_t)
            pts = np.stack([x0 + thr / max_t * pw, y0 + ph - acc * ph], axis=1).astype(np.int32)
            colour = colours[c % len(colours)][::-1]
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
            if p == 0:
                cv2.putText(img, names.get(oid, f"obj {oid}"), (x0 + 8, y0 + 18 + 16 * c), font, 0.45, colour, 1,
                            cv2.LINE_AA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


def write_report(out_dir: Path, tables: dict[str, dict], result: EvalResult, *, dataset_name: str, split: str,
                 names: dict[int, str] | None = None, run: dict | None = None) -> dict[str, Path]:
    """Write ``results.md``, ``results.json``, the BOP CSV and ``curves.png`` into ``out_dir``; ``run``: what
    ran the network (``backend.run_info``), kept in the JSON."""
    from kppaf_core.data.bop import results_csv_name, write_results_csv
    from kppaf_core.atomic import atomic_write_json, atomic_write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "markdown": out_dir / "results.md",
        "json": out_dir / "results.json",
        "csv": out_dir / results_csv_name("kppaf", re.sub(r"[^A-Za-z0-9]", "", dataset_name) or "dataset",
                                          re.sub(r"[^A-Za-z0-9]", "", split) or "split"),
        "curves": out_dir / "curves.png",
    }
    atomic_write_text(paths["markdown"], format_table(tables, names))
    # What each table column means, from the registry, so that the file explains itself.
    described = [{"name": m.name, "column": m.column, "unit": m.unit, "kind": m.kind, "in_ar": m.in_ar,
                  "description": m.description, "threshold": m.threshold_text} for m in METRICS]
    # JSON has no infinity or NaN: an unmatched instance's errors, unscored metrics are null.
    atomic_write_json(paths["json"], {"dataset": dataset_name, "split": split, "run": run, "metrics": described,
                                      "tables": tables, "diagnostics": result.diagnostics(),
                                      "instances": [asdict(s) for s in result.scores]}, indent=2)
    write_results_csv(paths["csv"], result.estimates)
    curves_png(result, paths["curves"], names)
    return paths
