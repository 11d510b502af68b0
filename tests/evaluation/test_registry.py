"""Tests for kppaf_core.evaluation.registry: every metric reaches the table, the report and its pass rule
matches the definitions (bop_toolkit's for MSPD)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kppaf_core.evaluation import metrics as M
from kppaf_core.evaluation.evaluate import EvalResult, format_table, write_report
from kppaf_core.evaluation.registry import AR_COLUMN, METRICS, UnknownMetricError, ar_metrics, metric, table_columns
from kppaf_core.evaluation.scores import InstanceScore, ObjectModel


def model(obj_id: int = 1, *, symmetric: bool = False, diameter: float = 100.0) -> ObjectModel:
    pts = np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]])
    return ObjectModel(obj_id, pts, M.make_tree(pts), diameter, np.eye(4)[None], symmetric)


def score(obj_id: int, gt_id: int, *, add: float, adds: float, proj: float, mssd: float, mspd: float,
          vsd: tuple[float, ...] | None = None) -> InstanceScore:
    return InstanceScore(1, 0, obj_id, gt_id, math.isfinite(add), add, adds, proj, mssd, mspd, vsd)


def result(*, with_vsd: bool) -> EvalResult:
    rng = np.random.default_rng(0)
    scores = []
    for oid in (1, 2):
        for j in range(6):
            e = rng.uniform(0.0, 60.0, size=5)
            vsd = tuple(rng.uniform(0.0, 0.6, size=10)) if with_vsd else None
            scores.append(score(oid, j, add=e[0], adds=e[1], proj=e[2], mssd=e[3], mspd=e[4], vsd=vsd))
        scores.append(score(oid, 9, add=math.inf, adds=math.inf, proj=math.inf, mssd=math.inf, mspd=math.inf,
                            vsd=(math.inf,) * 10 if with_vsd else None))  # a missed target
    models = {1: model(1), 2: model(2, symmetric=True, diameter=80.0)}
    return EvalResult(scores=scores, models=models, image_widths=[1280, 1280])


def test_every_metric_reaches_the_table_the_markdown_and_the_json(tmp_path):
    res = result(with_vsd=True)
    table = res.table()
    assert list(table) == ["1", "2", "mean"]
    for row in table.values():
        for m in METRICS:
            assert m.column in row and math.isfinite(row[m.column]), m.name
        assert math.isfinite(row[AR_COLUMN]) and "n" in row
    md = format_table({"paf": table})
    head, bop = md.split("\n\nBOP")
    for m in METRICS:
        assert f" {m.column} |" in (head if m.kind == "auc" else bop), m.name
    assert f" {AR_COLUMN} |" in bop
    doc = json.loads(write_report(tmp_path, {"paf": table}, res, dataset_name="d", split="s")["json"].read_text())
    assert [d["column"] for d in doc["metrics"]] == [m.column for m in METRICS]
    assert set(table_columns()) <= set(doc["tables"]["paf"]["mean"])


def test_table_values_are_the_metric_functions(tmp_path):
    """The table's keys and values as they were before the registry: the same functions on the same errors."""
    res = result(with_vsd=False)
    table = res.table()
    assert list(table["1"]) == ["ADD", "ADD-S", "2D", "MSSD", "MSPD", "VSD", "n", "AR", "det", "n_vsd"]
    assert list(table["mean"]) == ["ADD", "ADD-S", "2D", "MSSD", "MSPD", "VSD", "AR", "det", "n", "n_vsd"]
    for oid, sym, diameter in ((1, False, 100.0), (2, True, 80.0)):
        rows = [s for s in res.scores if s.obj_id == oid]
        t = table[str(oid)]
        add = np.array([s.adds_mm if sym else s.add_mm for s in rows])
        assert t["ADD"] == M.auc_posecnn(add, 100.0)
        assert t["ADD-S"] == M.auc_posecnn(np.array([s.adds_mm for s in rows]), 100.0)
        assert t["2D"] == M.auc_posecnn(np.array([s.proj2d_px for s in rows]), 40.0)
        assert t["MSSD"] == M.bop_recall_mssd(np.array([s.mssd_mm for s in rows]), diameter)
        assert t["MSPD"] == M.bop_recall_mspd(np.array([s.mspd_px for s in rows]), 1280)
        assert math.isnan(t["VSD"]) and math.isnan(t["AR"]) and t["n"] == len(rows)  # no depth: no VSD, no AR
    assert table["mean"]["n"] == len(res.scores)
    assert res.summary() == {k: table["mean"][k] for k in ("ADD", "ADD-S", "2D")}
    assert "\n\nBOP recalls (paf):" in format_table({"paf": table})  # MSSD / MSPD still shown without VSD


def test_ar_is_the_mean_of_vsd_mssd_mspd():
    assert [m.column for m in ar_metrics()] == ["MSSD", "MSPD", "VSD"]
    t = result(with_vsd=True).table()["1"]
    assert t["AR"] == pytest.approx(np.mean([t["VSD"], t["MSSD"], t["MSPD"]]))


def bop_mspd_correct(error_px: float, image_width: int, threshold_px_at_640: float) -> bool:
    """bop_toolkit (scripts/eval_calc_scores.py): the error is normalised to 640 px wide, then ``<`` the
    threshold."""
    return error_px * 640.0 / image_width < threshold_px_at_640


@pytest.mark.parametrize("width", [640, 1280])
def test_mspd_thresholds_follow_bop_toolkit(width):
    mspd, m = metric("MSPD"), model()
    thr = mspd.threshold(m, width)
    assert thr == pytest.approx(10.0 * width / 640)
    errors = np.array([0.5, 4.9, 5.1, 9.9, 10.1, 14.0, 15.0, 19.9, 20.1, 31.0, 49.0, 55.0, 99.0, 101.0, np.inf])
    for e in errors:
        assert mspd.passes(e, thr) == bop_mspd_correct(e, width, 10.0), e
    want = np.mean([[bop_mspd_correct(e, width, th) for e in errors] for th in range(5, 51, 5)])
    assert mspd.aggregate(errors, m, width) == pytest.approx(want)
    # At 1280 px an error of 15 px is 7.5 px at 640: it passes 9 of BOP's 10 thresholds.
    assert mspd.aggregate(np.array([15.0]), m, 1280) == pytest.approx(0.9)


def test_per_instance_errors_thresholds_and_pass_rule():
    s = score(1, 0, add=30.0, adds=4.0, proj=3.0, mssd=12.0, mspd=8.0)
    plain, sym = model(diameter=100.0), model(symmetric=True, diameter=100.0)
    assert metric("ADD(-S)").error(s, plain) == 30.0 and metric("ADD(-S)").error(s, sym) == 4.0
    assert metric("ADD") is metric("ADD(-S)")  # by table column too
    want = {"ADD(-S)": 10.0, "ADD-S": 10.0, "2D": 5.0, "MSSD": 10.0, "MSPD": 10.0}
    assert {m.name: m.threshold(plain, 640) for m in METRICS if m.per_instance} == want
    assert [m.passes(m.error(s, plain), m.threshold(plain, 640)) for m in METRICS if m.per_instance] == [
        False, True, True, False, True]
    some = metric("2D")
    assert not some.passes(5.0, 5.0) and some.passes(4.999, 5.0)  # strict, as BOP
    assert not some.passes(math.inf, math.inf) and not some.passes(math.nan, 5.0)
    vsd = metric("VSD")
    assert not vsd.per_instance and math.isnan(vsd.threshold(plain, 640)) and math.isnan(vsd.error(s, plain))
    for m in METRICS:
        assert m.unit in ("mm", "px", "") and m.description and m.threshold_text


def test_unknown_metric_names_the_known_ones():
    with pytest.raises(KeyError, match=r"known: ADD\(-S\), ADD, ADD-S, 2D, MSSD, MSPD, VSD"):
        metric("ADDS")
    with pytest.raises(ValueError, match="MSPD"):
        metric("mspd")
    with pytest.raises(UnknownMetricError):
        metric("")


def test_names_and_columns_are_unique():
    names = [m.name for m in METRICS] + [m.column for m in METRICS]
    assert len({m.name for m in METRICS}) == len({m.column for m in METRICS}) == len(METRICS)
    for m in METRICS:  # a name is never another metric's column
        assert metric(m.name) is m and metric(m.column) is m
    assert AR_COLUMN not in names and "n" not in names
