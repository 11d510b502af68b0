"""Scoring predictions against ground truth: matching, the paper's AuC table, the report files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kppaf_core.data.bop import BopDataset, read_results_csv
from kppaf_core.evaluation.evaluate import EvalResult, format_table, object_models, score_frame, write_report
from kppaf_core.inference.predict import PredictedInstance


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from dataset_factory import write_tiny_bop

    root = tmp_path_factory.mktemp("eval") / "bop"
    write_tiny_bop(root, splits={"test": (1, 2)})
    ds = BopDataset(root)
    return ds, list(ds.frames("test"))


def as_estimate(gt, dt=(0.0, 0.0, 0.0), score=1.0):
    return PredictedInstance(gt.obj_id, np.zeros((8, 2)), np.ones(8), score, gt.R_cam_obj,
                             gt.t_cam_obj_mm + np.asarray(dt), np.ones(8, bool), 0.5)


def evaluate(ds, frames, make):
    models = object_models(ds, [1, 2])
    result = EvalResult(models=models)
    for f in frames:
        scores, rows = score_frame(f, make(f), models, time_s=0.1)
        result.scores.extend(scores)
        result.estimates.extend(rows)
        result.image_widths.append(640)
    return result


def test_perfect_estimates_score_100(tiny):
    ds, frames = tiny
    table = evaluate(ds, frames, lambda f: [as_estimate(g) for g in f.instances]).table()
    for key in ("1", "2", "mean"):
        assert table[key]["ADD"] == pytest.approx(100) and table[key]["2D"] == pytest.approx(100)
        assert table[key]["MSSD"] == pytest.approx(1) and table[key]["MSPD"] == pytest.approx(1)


def test_a_shift_scores_as_its_add(tiny):
    ds, frames = tiny
    result = evaluate(ds, frames, lambda f: [as_estimate(g, (20.0, 0, 0)) for g in f.instances])
    for s in result.scores:
        assert s.add_mm == pytest.approx(20.0) and s.matched
    # Every error is 20 mm: the curve steps from 0 to 1 at 20 of 100 mm, an exact area of 80. The VOC-style
    # sum of the YCB-Video toolbox takes the first step's value at its upper end: (20 * 1/n + 80 * 1) / 100.
    n = sum(s.obj_id == 1 for s in result.scores)
    assert result.table()["1"]["ADD"] == pytest.approx(80.0 + 20.0 / n)


def test_missing_estimates_are_failures_and_matching_is_by_closeness(tiny):
    ds, frames = tiny
    result = evaluate(ds, frames, lambda f: [])
    assert all(not s.matched and np.isinf(s.add_mm) for s in result.scores)
    assert result.table()["mean"]["ADD"] == 0.0
    # A frame with two instances of object 1: estimates given in reverse order still match the right ones.
    frame = next(f for f in frames if sum(i.obj_id == 1 for i in f.instances) == 2)
    models = object_models(ds, [1])
    gts = [g for g in frame.instances if g.obj_id == 1]
    scores, _ = score_frame(frame, [as_estimate(g) for g in reversed(gts)], models)
    assert all(s.add_mm < 1e-6 for s in scores)


def test_only_as_many_estimates_as_ground_truths_count_the_highest_scored(tiny):
    ds, frames = tiny
    models = object_models(ds, [1])
    frame = next(f for f in frames if sum(i.obj_id == 1 for i in f.instances) == 1)
    (gt,) = [g for g in frame.instances if g.obj_id == 1]
    exact, far = as_estimate(gt, score=1.0), as_estimate(gt, (300.0, 0, 0), score=2.0)
    # The extra, exact guess does not count: the higher-scored one is the estimate.
    (s,), rows = score_frame(frame, [exact, far], models)
    assert s.matched and s.add_mm == pytest.approx(300.0)
    assert len(rows) == 2  # both are written to the results CSV (BOP applies the same rule there)
    (s,), _ = score_frame(frame, [as_estimate(gt, score=3.0), far], models)
    assert s.add_mm < 1e-6
    # Two instances: three estimates, the lowest-scored exact one for the second instance is not used.
    frame2 = next(f for f in frames if sum(i.obj_id == 1 for i in f.instances) == 2)
    g1, g2 = [g for g in frame2.instances if g.obj_id == 1]
    ests = [as_estimate(g1, score=5.0), as_estimate(g1, (0, 40.0, 0), score=4.0), as_estimate(g2, score=1.0)]
    scores, _ = score_frame(frame2, ests, models)
    errs = sorted(sc.add_mm for sc in scores)
    assert errs[0] < 1e-6 and errs[1] > 10.0


def test_ground_truths_under_the_minimum_visible_fraction_are_not_targets(tiny):
    import dataclasses

    ds, frames = tiny
    models = object_models(ds, [1])
    frame = next(f for f in frames if sum(i.obj_id == 1 for i in f.instances) == 2)
    g1, g2 = [g for g in frame.instances if g.obj_id == 1]
    hidden, seen = dataclasses.replace(g1, visib_fract=0.05), dataclasses.replace(g2, visib_fract=0.9)
    others = tuple(g for g in frame.instances if g.obj_id != 1)
    frame = dataclasses.replace(frame, instances=(hidden, seen) + others)
    ests = [as_estimate(seen, score=5.0), as_estimate(hidden, score=1.0)]
    every, _ = score_frame(frame, ests, models)
    assert sorted(s.gt_id for s in every) == sorted([g1.gt_id, g2.gt_id])
    (only,), rows = score_frame(frame, ests, models, min_visib=0.1)  # BOP 2019's targets
    assert only.gt_id == g2.gt_id and only.matched and only.add_mm < 1e-6
    assert len(rows) == 2  # every estimate is still written to the results CSV
    # Only the target can be matched: an estimate of the hidden one is scored against it, and fails.
    (missed,), _ = score_frame(frame, [as_estimate(hidden)], models, min_visib=0.1)
    assert missed.gt_id == g2.gt_id and missed.add_mm > 100.0
    (none,), _ = score_frame(frame, [], models, min_visib=0.1)
    assert none.gt_id == g2.gt_id and not none.matched
    unknown = dataclasses.replace(frame, instances=(dataclasses.replace(g1, visib_fract=None),))
    with pytest.raises(ValueError, match=f"gt_id {g1.gt_id}: no visib_fract"):
        score_frame(unknown, [], models, min_visib=0.1)
    assert len(score_frame(unknown, [], models)[0]) == 1


def test_detection_rate_counts_poses_on_four_inliers_of_targets_at_least_10_percent_visible(tiny):
    import dataclasses

    from kppaf_core.evaluation.scores import detection_rate

    ds, frames = tiny
    models = object_models(ds, [1])
    frame = next(f for f in frames if sum(i.obj_id == 1 for i in f.instances) == 2)
    g1, g2 = [g for g in frame.instances if g.obj_id == 1]

    def with_inliers(gt, n):
        e = as_estimate(gt)
        return dataclasses.replace(e, inliers=np.arange(8) < n)

    seen = dataclasses.replace(frame, instances=(dataclasses.replace(g1, visib_fract=0.5),
                                                 dataclasses.replace(g2, visib_fract=0.5)))
    scores, _ = score_frame(seen, [with_inliers(g1, 4), with_inliers(g2, 3)], models)
    by_gt = {s.gt_id: s for s in scores}
    assert by_gt[g1.gt_id].detected and not by_gt[g2.gt_id].detected and by_gt[g2.gt_id].matched
    assert detection_rate(scores) == 50.0
    # A ground truth under 10 % visible is scored but not counted in the rate.
    hidden = dataclasses.replace(frame, instances=(dataclasses.replace(g1, visib_fract=0.5),
                                                   dataclasses.replace(g2, visib_fract=0.05)))
    scores, _ = score_frame(hidden, [with_inliers(g1, 8)], models)
    assert len(scores) == 2 and detection_rate(scores) == 100.0
    assert np.isnan(detection_rate([]))
    # The table's det column, and the Markdown table's "detected %".
    result = EvalResult(models=models, scores=list(scores), image_widths=[640])
    assert result.table()["1"]["det"] == 100.0
    assert "detected %" in format_table({"paf": result.table()})


def test_symmetric_object_scores_adds_in_the_add_column(tiny):
    ds, frames = tiny
    models = object_models(ds, [2])
    assert models[2].symmetric  # the tiny dataset's cylinder has symmetries in models_info
    posecnn = object_models(ds, [2], convention="posecnn")
    assert not posecnn[2].symmetric  # obj 2 is not in PoseCNN's YCB-V list


def test_report_files(tiny, tmp_path):
    ds, frames = tiny
    result = evaluate(ds, frames, lambda f: [as_estimate(g, (5.0, 0, 0)) for g in f.instances])
    tables = {"paf": result.table()}
    paths = write_report(tmp_path, tables, result, dataset_name="tiny_bop", split="test", names={1: "box"})
    md = paths["markdown"].read_text()
    assert md.startswith("| object | ADD | ADD-S | 2D | detected % | n |") and "| box |" in md and "**mean**" in md
    doc = json.loads(paths["json"].read_text())
    assert doc["tables"]["paf"]["1"]["n"] == sum(s.obj_id == 1 for s in result.scores)
    rows = read_results_csv(paths["csv"])
    assert paths["csv"].name == "kppaf_tinybop-test.csv" and len(rows) == len(result.estimates)
    assert paths["curves"].stat().st_size > 1000
    assert "ADD (paf)" in format_table({"paf": tables["paf"], "heatmaps": tables["paf"]})


def test_vsd_and_bop_ar_from_rendered_depth(tiny):
    from kppaf_core.data.render import render_depth

    ds, frames = tiny
    models = object_models(ds, [1], renderable=True)
    frame = next(f for f in frames if any(i.obj_id == 1 for i in f.instances))
    gt = next(i for i in frame.instances if i.obj_id == 1)
    # The test depth: the object itself, rendered at its true pose.
    depth = render_depth([(models[1].render_model, gt.R_cam_obj, gt.t_cam_obj_mm)], frame.K, (480, 640))
    frame_one = type(frame)(frame.split, frame.scene_id, frame.im_id, frame.K, frame.depth_scale, frame.rgb_path,
                            frame.depth_path, (gt,))
    perfect, _ = score_frame(frame_one, [as_estimate(gt)], models, depth_test_mm=depth)
    assert perfect[0].vsd == (0.0,) * 10
    far, _ = score_frame(frame_one, [as_estimate(gt, (300.0, 0, 0))], models, depth_test_mm=depth)
    assert far[0].vsd == (1.0,) * 10  # no overlap at all
    result = EvalResult(scores=perfect + far, models=models, image_widths=[640])
    t = result.table()["1"]
    assert t["VSD"] == pytest.approx(0.5) and t["AR"] == pytest.approx(np.mean([t["VSD"], t["MSSD"], t["MSPD"]]))
    # A frame without depth (here: no depth given) no longer removes VSD and AR for the whole object: VSD is
    # the recall over the instances that have it, and the table says how many that was.
    no_depth, _ = score_frame(frame_one, [as_estimate(gt)], models)
    assert no_depth[0].vsd is None
    mixed = EvalResult(scores=perfect + far + no_depth, models=models, image_widths=[640]).table()
    assert mixed["1"]["VSD"] == pytest.approx(0.5) and mixed["1"]["n_vsd"] == 2 and mixed["1"]["n"] == 3
    assert np.isfinite(mixed["1"]["AR"])
    assert "VSD over 2 of 3 instances (and AR over the same): the others' frames have no depth image" in format_table({"paf": mixed})
    none = EvalResult(scores=no_depth, models=models, image_widths=[640]).table()["1"]
    assert np.isnan(none["VSD"]) and none["n_vsd"] == 0


def test_vsd_compares_distances_from_the_optical_centre_as_bop(tiny):
    """BOP's VSD converts the two renderings and the test depth to distances along the camera rays
    (bop_toolkit's pose_error.vsd); near the corner of a wide-angle image a z-depth comparison differs."""
    import dataclasses

    from kppaf_core.data.render import render_depth
    from kppaf_core.evaluation.vsd import depth_to_dist, vsd, vsd_taus

    ds, frames = tiny
    models = object_models(ds, [1], renderable=True)
    frame = next(f for f in frames if any(i.obj_id == 1 for i in f.instances))
    # 80 x 60 px with f = 30 px (a ~106 degree horizontal view); the box sits near the bottom-right corner,
    # where a ray's distance is about 1.7 times its z.
    K = np.array([[30.0, 0.0, 40.0], [0.0, 30.0, 30.0], [0.0, 0.0, 1.0]])
    t_gt = np.array([330.0, 240.0, 300.0])
    gt = dataclasses.replace(next(i for i in frame.instances if i.obj_id == 1), R_cam_obj=np.eye(3),
                             t_cam_obj_mm=t_gt)
    corner = dataclasses.replace(frame, K=K, instances=(gt,))
    est = as_estimate(gt, (0.0, 0.0, 10.0))  # 10 mm further along z
    model = models[1].render_model
    d_gt = render_depth([(model, gt.R_cam_obj, t_gt)], K, (60, 80))
    d_est = render_depth([(model, est.R_cam_obj, est.t_cam_obj_mm)], K, (60, 80))
    taus = vsd_taus(models[1].diameter_mm)
    along_rays = vsd(*(depth_to_dist(d, K) for d in (d_est, d_gt, d_gt)), taus=taus)
    along_z = vsd(d_est, d_gt, d_gt, taus=taus)
    assert np.abs(along_rays - along_z).max() > 0.2  # the case tells the two apart

    (s,), _ = score_frame(corner, [est], models, depth_test_mm=d_gt)
    np.testing.assert_allclose(s.vsd, along_rays)


# -- another method's results file (kppaf eval --results) ----------------------------------------------------


def gt_rows(frames, time_s=0.25):
    from kppaf_core.data.bop import PoseResult

    return [PoseResult(f.scene_id, f.im_id, g.obj_id, 1.0, g.R_cam_obj, g.t_cam_obj_mm, time_s)
            for f in frames for g in f.instances]


def test_ground_truth_poses_as_a_results_csv_score_100_and_ar_1(tiny, tmp_path):
    from kppaf_core.data.bop import write_results_csv
    from kppaf_core.evaluation.evaluate import evaluate_results

    ds, frames = tiny
    path = write_results_csv(tmp_path / "gt.csv", gt_rows(frames))
    result = evaluate_results(read_results_csv(path), frames, ds, vsd=True)
    table = result.table()
    assert set(table) == {"1", "2", "mean"}
    assert table["mean"]["n"] == sum(len(f.instances) for f in frames)
    for key in table:
        for col in ("ADD", "ADD-S", "2D"):
            assert table[key][col] == pytest.approx(100.0)
        for col in ("MSSD", "MSPD", "VSD", "AR"):
            assert table[key][col] == pytest.approx(1.0)
    assert [t["total"] for t in result.timings_ms] == [250.0] * len(frames)


def test_a_perturbed_results_csv_scores_what_the_metrics_give(tiny, tmp_path):
    """Each ground truth moved by its own rotation and shift, one image left without rows and one extra,
    lower-scored exact guess: every instance's errors are the metrics' on the same poses, the table the
    metrics' AuCs and recalls of them, and the same as the checkpoint path (score_frame) gives."""
    from scipy.spatial.transform import Rotation

    from kppaf_core.data.bop import PoseResult, write_results_csv
    from kppaf_core.evaluation import metrics as M
    from kppaf_core.evaluation.evaluate import evaluate_results
    from dataset_factory import WIDTH

    ds, frames = tiny
    rng = np.random.default_rng(7)
    skipped = (frames[1].scene_id, frames[1].im_id)
    rows, moved = [], {}
    for f in frames:
        if (f.scene_id, f.im_id) == skipped:
            continue
        for g in f.instances:
            dR = Rotation.from_rotvec(rng.normal(size=3) * rng.uniform(0.02, 0.4)).as_matrix()
            R, t = dR @ g.R_cam_obj, g.t_cam_obj_mm + rng.normal(size=3) * rng.uniform(1.0, 40.0)
            moved[(f.scene_id, f.im_id, g.gt_id)] = (R, t)
            rows.append(PoseResult(f.scene_id, f.im_id, g.obj_id, 2.0, R, t, 0.1))
        g = f.instances[0]  # an exact guess, scored lower: the n highest-scored rows of a class count
        rows.append(PoseResult(f.scene_id, f.im_id, g.obj_id, 1.0, g.R_cam_obj, g.t_cam_obj_mm, 0.1))
    path = write_results_csv(tmp_path / "moved.csv", rows)
    result = evaluate_results(read_results_csv(path), frames, ds)

    models = object_models(ds, [1, 2])
    errors = {oid: {k: [] for k in ("ADD", "ADD-S", "2D", "MSSD", "MSPD")} for oid in models}
    for f in frames:
        for g in f.instances:
            m, e = models[g.obj_id], errors[g.obj_id]
            if (f.scene_id, f.im_id) == skipped:
                for k in e:
                    e[k].append(np.inf)
                continue
            R, t = moved[(f.scene_id, f.im_id, g.gt_id)]
            args = (R, t, g.R_cam_obj, g.t_cam_obj_mm)
            e["ADD-S"].append(M.adds(*args, m.pts_mm))
            e["ADD"].append(e["ADD-S"][-1] if m.symmetric else M.add(*args, m.pts_mm))
            e["2D"].append(M.proj2d(*args, f.K, m.pts_mm))
            e["MSSD"].append(M.mssd(*args, m.pts_mm, m.symmetries))
            e["MSPD"].append(M.mspd(*args, f.K, m.pts_mm, m.symmetries))
    assert models[2].symmetric and not models[1].symmetric  # models_info's symmetries (no keypoint sets)
    table = result.table()
    for oid, e in errors.items():
        row = table[str(oid)]
        assert row["n"] == len(e["ADD"])
        assert row["ADD"] == pytest.approx(M.auc_posecnn(e["ADD"], M.ADD_AUC_MAX_MM))
        assert row["ADD-S"] == pytest.approx(M.auc_posecnn(e["ADD-S"], M.ADD_AUC_MAX_MM))
        assert row["2D"] == pytest.approx(M.auc_posecnn(e["2D"], M.PROJ_AUC_MAX_PX))
        assert row["MSSD"] == pytest.approx(M.bop_recall_mssd(e["MSSD"], models[oid].diameter_mm))
        assert row["MSPD"] == pytest.approx(M.bop_recall_mspd(e["MSPD"], WIDTH))
        assert 0.0 < row["ADD"] < 100.0
    # The checkpoint path on the same poses gives the same table.
    by_image = {}
    for r in rows:
        by_image.setdefault((r.scene_id, r.im_id), []).append(
            PredictedInstance(r.obj_id, np.zeros((8, 2)), np.ones(8), r.score, r.R, r.t_mm, np.ones(8, bool), 0.5))
    same = EvalResult(models=models)
    for f in frames:
        same.scores.extend(score_frame(f, by_image.get((f.scene_id, f.im_id), []), models)[0])
        same.image_widths.append(WIDTH)
    expected = same.table()
    assert expected.keys() == table.keys()
    for key, row in expected.items():
        assert row == pytest.approx(table[key], nan_ok=True)
    # Every row of the frames scored goes to the report's CSV, as for a checkpoint.
    assert len(result.estimates) == len(rows)


def test_results_of_no_frame_scored_are_refused(tiny):
    from kppaf_core.data.bop import PoseResult
    from kppaf_core.evaluation.evaluate import evaluate_results

    ds, frames = tiny
    elsewhere = [PoseResult(99, 0, 1, 1.0, np.eye(3), np.zeros(3))]
    with pytest.raises(ValueError, match=r"other.csv: none of its 1 rows is of one of the 5 frames"):
        evaluate_results(elsewhere, frames, ds, where="other.csv")
    # No rows at all: a method that found nothing scores 0, it is not an error.
    assert evaluate_results([], frames, ds, obj_ids=[1]).table()["1"]["ADD"] == 0.0


def test_the_results_reader_refuses_an_object_the_dataset_has_no_model_for(tiny, tmp_path):
    from kppaf_core.data.bop import DatasetError

    ds, frames = tiny
    path = tmp_path / "r.csv"
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n"
                    "1,1,1,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1\n\n"
                    "1,1,7,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1\n")
    with pytest.raises(DatasetError, match=r"r.csv: line 4, column 3 \(obj_id\): the dataset has no model for "
                                           r"obj_id 7 \(its objects: \[1, 2\]\)"):
        read_results_csv(path, obj_ids=ds.obj_ids())
    assert len(read_results_csv(path)) == 2


def test_the_progress_bar_names_its_run_and_shows_frames_per_second_and_time_left(tiny, capsys):
    """Issue 17 item 8 (the demo was silent for minutes): tqdm's own format turns to seconds per frame below one
    frame a second, which a slow CPU evaluation always is; the bar keeps frames/s and the ETA."""
    from tqdm import tqdm

    from kppaf_core.evaluation.evaluate import PROGRESS_FORMAT, evaluate_results

    slow = tqdm.format_meter(3, 36, 10.0, prefix="demo_box", unit="frame", bar_format=PROGRESS_FORMAT)
    assert slow.startswith("demo_box:   8%|") and slow.endswith("3/36 [00:10 elapsed, ETA 01:50,  0.30frame/s]")
    ds, frames = tiny
    evaluate_results([], frames, ds, obj_ids=[1], progress="results of nothing")
    err = capsys.readouterr().err.replace("\r", "\n")
    assert "results of nothing: 100%|" in err and f"| {len(frames)}/{len(frames)} [" in err and "frame/s]" in err


def test_batched_evaluation_scores_as_the_per_image_path(tmp_path_factory):
    """``kppaf eval``'s batches (``batch_size`` frames per network call, images read ahead in a thread) give
    the per-frame results of batch size 1, in the frames' order."""
    from kppaf_core.evaluation.evaluate import evaluate_frames
    from kppaf_core.inference.predict import Predictor
    from web_support import BOX_CHECKPOINT, box_dataset, one_torch_thread

    ds = BopDataset(box_dataset(tmp_path_factory))
    frames = [f for split in ds.splits() for f in ds.frames(split)][:5]
    with one_torch_thread():
        predictor = Predictor.from_checkpoint(BOX_CHECKPOINT)
        one = evaluate_frames(predictor, frames, ds, batch_size=1)
        three = evaluate_frames(predictor, frames, ds, batch_size=3)  # 3 + 2: a short last batch
    assert len(one.scores) == len(three.scores) >= len(frames)
    assert [(s.scene_id, s.im_id, s.obj_id) for s in one.scores] == [(s.scene_id, s.im_id, s.obj_id)
                                                                     for s in three.scores]
    np.testing.assert_allclose([s.add_mm for s in three.scores], [s.add_mm for s in one.scores], atol=0.05)
    assert [(r.scene_id, r.im_id) for r in three.estimates] == [(r.scene_id, r.im_id) for r in one.estimates]
    assert len(three.timings_ms) == len(frames) and all(t["network"] > 0 for t in three.timings_ms)
    with pytest.raises(ValueError, match="batch_size"):
        evaluate_frames(predictor, frames, ds, batch_size=0)


def test_each_matched_instance_says_why_its_pose_is_off(tiny, tmp_path):
    """Per instance: depth ratio, lateral and rotation error, score, inliers and each keypoint's 2D error;
    per object in results.json, their medians."""
    from kppaf_core.evaluation.metrics import depth_lateral, re_sym
    from kppaf_core.geometry import project
    from kppaf_core.learning.dataset import ObjectSpec

    ds, frames = tiny
    xyz = np.array([[x, y, z] for x in (-20.0, 20.0) for y in (-20.0, 20.0) for z in (-20.0, 20.0)])
    spec = ObjectSpec(1, xyz, np.array([[0, 1]]))
    models = object_models(ds, [1], specs={1: spec})
    frame = next(f for f in frames if sum(i.obj_id == 1 for i in f.instances) == 1)
    (gt,) = [g for g in frame.instances if g.obj_id == 1]
    # 30 % too far along the viewing ray, 10 degrees about the optical axis, keypoint 3 not found.
    a = np.radians(10.0)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    R_est, t_est = Rz @ gt.R_cam_obj, 1.3 * gt.t_cam_obj_mm
    uv_true, _ = project(xyz, gt.R_cam_obj, gt.t_cam_obj_mm, frame.K)
    uv = uv_true + np.array([3.0, 4.0])  # every keypoint 5 px off
    uv[3] = np.nan
    inliers = np.array([1, 1, 1, 0, 1, 1, 0, 1], bool)
    est = PredictedInstance(1, uv, np.ones(8), 2.5, R_est, t_est, inliers, 0.5)
    (s,), _ = score_frame(frame, [est], models)
    assert s.depth_ratio == pytest.approx(1.3) and s.lateral_mm == pytest.approx(0.0, abs=1e-6)
    assert s.rotation_deg == pytest.approx(10.0) and s.score == 2.5 and s.inliers == 6
    assert np.isnan(s.keypoint_err_px[3])
    assert np.delete(np.array(s.keypoint_err_px), 3) == pytest.approx(np.full(7, 5.0))
    # A sideways shift is lateral, not depth: 40 mm across the ray at the same distance.
    ray = gt.t_cam_obj_mm / np.linalg.norm(gt.t_cam_obj_mm)
    side = np.cross(ray, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    ratio, lateral = depth_lateral(gt.t_cam_obj_mm + 40.0 * side, gt.t_cam_obj_mm)
    assert lateral == pytest.approx(40.0) and ratio == pytest.approx(np.sqrt(1 + (40.0 / np.linalg.norm(
        gt.t_cam_obj_mm)) ** 2))
    # Symmetry-aware: a half turn about z that is a symmetry of the object is no rotation error.
    half = np.diag([-1.0, -1.0, 1.0, 1.0])
    assert re_sym(gt.R_cam_obj @ half[:3, :3], gt.R_cam_obj, np.stack([np.eye(4), half]))[0] == pytest.approx(0.0)
    assert re_sym(gt.R_cam_obj @ half[:3, :3], gt.R_cam_obj, np.eye(4)[None])[0] == pytest.approx(180.0)
    # A miss has no diagnostics; the results file has the per-object medians in the agreed schema.
    result = EvalResult(models=models)
    for f in frames:
        gts = [g for g in f.instances if g.obj_id == 1]
        made = [PredictedInstance(1, uv, np.ones(8), 1.0, g.R_cam_obj, 1.1 * g.t_cam_obj_mm, inliers, 0.5)
                for g in gts[:1]]
        result.scores.extend(score_frame(f, made, models)[0])
    missed = [r for r in result.scores if not r.matched]
    assert missed and all(r.depth_ratio is None and r.keypoint_err_px is None for r in missed)
    write_report(tmp_path, {"paf": result.table()}, result, dataset_name="tiny", split="test")
    doc = json.loads((tmp_path / "results.json").read_text())
    d = doc["diagnostics"]["1"]
    assert set(d) == {"median_depth_ratio", "median_lateral_mm", "median_rotation_deg", "keypoint_median_err_px",
                      "n_instances"}
    assert d["median_depth_ratio"] == pytest.approx(1.1) and d["median_rotation_deg"] == pytest.approx(0.0, abs=1e-4)
    assert d["n_instances"] == sum(r.matched for r in result.scores)
    assert len(d["keypoint_median_err_px"]) == 8 and d["keypoint_median_err_px"][3] is None
    assert doc["instances"][0]["depth_ratio"] is not None or doc["instances"][0]["matched"] is False
