"""The inspection page on the 60 real YCB-Video frames (../shared/ycbv_real_dev): why a pose failed (the
per-instance diagnostics, keypoint error vectors, the summary's medians), the ground truth of objects no model
predicts (own style, never a miss), sort by error with misses worst, the object filter on badges and overlay,
the summary as kppaf eval's with the instances behind each figure, the first frame within 2 s with plotly
loaded only when the summary is opened, and the clutter controls (presets, isolating an instance). Skips
when the real frames are absent. Screenshots and the first frame's time in test-artifacts/."""

from __future__ import annotations

import json
import math

import httpx
import numpy as np
import pytest
from browser import artifact_path
from conftest import REPO
from web_support import TIMEOUT_MS, one_torch_thread, wait_idle, watched_page

REAL = REPO.parent / "shared" / "ycbv_real_dev"
MODEL = REPO / "keypoint_sets" / "ycbv" / "ycbv4_synth.pt"
SIX = (2, 1)  # video 0002, frame 1: six instances, the potted meat can (9) the model's only object there
CAN, MUSTARD, GELATIN = 9, 5, 8


def _real():
    if not (REAL / "data").is_dir():
        pytest.skip(f"{REAL} is absent")


@pytest.fixture(scope="module")
def model_server():
    """The shipped synthetic-only YCB model on the real frames, every frame scored."""
    _real()
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    app = create_app(REAL, checkpoints=[MODEL])
    with one_torch_thread(), ServerThread(app) as srv:
        assert app.state.inspector.wait_scored(timeout=900)
        yield srv, app


@pytest.fixture(scope="module")
def csv_server(tmp_path_factory):
    """A results CSV of the real frames' ground truth of the can (9) and the gelatin box (8), with a miss, a
    failure and a depth error planted, served without a network."""
    _real()
    from kppaf_core.data.bop import PoseResult, write_results_csv
    from kppaf_core.data.layout import open_dataset
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    ds = open_dataset(REAL)
    frames = list(ds.frames(ds.default_split))
    rows, planted = [], {}
    for f in frames:
        for g in f.instances:
            if g.obj_id not in (CAN, GELATIN):
                continue
            t = g.t_cam_obj_mm
            if g.obj_id == CAN and f.im_id == 3:
                planted["miss"] = (f.scene_id, f.im_id)
                continue  # the can missed: no row
            if g.obj_id == CAN and f.im_id == 5:
                planted["fail"] = (f.scene_id, f.im_id)
                t = t + np.array([400.0, 0.0, 0.0])  # the worst posed failure
            if g.obj_id == CAN and f.im_id >= 10:
                t = 1.2 * t  # 20 % too far: a depth error
            rows.append(PoseResult(f.scene_id, f.im_id, g.obj_id, 1.0, g.R_cam_obj, t))
    csv = tmp_path_factory.mktemp("real_diag") / "planted.csv"
    write_results_csv(csv, rows)
    app = create_app(REAL, results=csv)
    with ServerThread(app) as srv:
        assert app.state.inspector.wait_scored(timeout=600)
        yield srv, planted


def _frame_id(c, scene_id, im_id) -> str:
    return next(f["id"] for f in c.get("/api/frames").json()["frames"]
                if (f["scene_id"], f["im_id"]) == (scene_id, im_id))


# -- the API -----------------------------------------------------------------------------------------------------


def test_each_instance_says_why_and_the_summary_gives_the_medians_of_kppaf_eval(model_server):
    srv, app = model_server
    from kppaf_core.evaluation.evaluate import EvalResult

    insp = app.state.inspector
    _, scores = insp.board.scored()
    want = EvalResult(scores=list(scores), models=insp.models).diagnostics()  # kppaf eval's results.json figures
    with httpx.Client(base_url=srv.url, timeout=120) as c:
        fid = _frame_id(c, *SIX)
        pred = c.get(f"/api/frames/{fid}/overlay").json()["prediction"]
        table = {r["key"]: r for r in c.get("/api/summary").json()["table"]}
    (can,) = [g for g in pred["ground_truth"] if g["obj_id"] == CAN]
    d = can["diagnostics"]
    assert d is not None and can["matched"] is not None
    inst = pred["instances"][can["matched"]]
    assert d["score"] == pytest.approx(inst["score"]) and d["inliers"] == sum(inst["inliers"])
    assert d["depth_ratio"] > 0 and d["lateral_mm"] >= 0 and 0 <= d["rotation_deg"] <= 180
    # Each keypoint's error is the length of its vector, true projection -> the estimate's keypoint.
    assert len(d["keypoint_err_px"]) == len(d["keypoint_truth"]) == 8
    for err, t, p in zip(d["keypoint_err_px"], d["keypoint_truth"], inst["keypoints"]):
        assert (err is None) == (p is None)
        if err is not None:
            assert err == pytest.approx(math.dist(t, p), rel=1e-6)
    for key, diag in want.items():
        assert table[key]["depth_ratio"] == pytest.approx(diag["median_depth_ratio"])
        assert table[key]["keypoint_err_px"] == pytest.approx(diag["keypoint_median_err_px"])
        assert table[key]["detected"] is not None
    assert table[str(CAN)]["depth_ratio"] > 0


def test_untrained_ground_truth_is_never_a_miss(model_server):
    srv, _ = model_server
    with httpx.Client(base_url=srv.url, timeout=120) as c:
        fid = _frame_id(c, *SIX)
        ov = c.get(f"/api/frames/{fid}/overlay").json()
    gts = ov["prediction"]["ground_truth"]
    assert len(gts) == 6
    assert {g["obj_id"] for g in gts if g["covered"]} == {CAN}
    assert all(g["metrics"] == [] and g["diagnostics"] is None for g in gts if not g["covered"])
    covered_missed = sum(g["covered"] and g["matched"] is None for g in gts)
    assert ov["frame"]["missed"] == covered_missed == 0


def test_sort_by_error_puts_misses_worst_and_the_filter_counts_its_object_alone(csv_server):
    srv, planted = csv_server
    with httpx.Client(base_url=srv.url, timeout=120) as c:
        by_error = c.get("/api/frames", params={"sort": "error"}).json()["frames"]
        missed = [f for f in by_error if f["missed"]]
        assert missed and {(f["scene_id"], f["im_id"]) for f in missed} == {planted["miss"]}
        assert by_error[0]["missed"], "a frame with a missed target is the worst"
        posed_fail = next(i for i, f in enumerate(by_error) if (f["scene_id"], f["im_id"]) == planted["fail"])
        assert posed_fail == 1
        # The filter: the gelatin box is posed right in every frame, so its badges pass.
        gelatin = c.get("/api/frames", params={"obj_id": GELATIN}).json()["frames"]
        assert gelatin and all(f["failed"] == 0 and f["missed"] == 0 for f in gelatin)
        can = c.get("/api/frames", params={"obj_id": CAN, "sort": "error"}).json()["frames"]
        assert (can[0]["scene_id"], can[0]["im_id"]) == planted["miss"] and can[0]["missed"] == 1
        # The summary: eval's columns, the planted depth error in the median, the instances behind a cell.
        table = {r["key"]: r for r in c.get("/api/summary").json()["table"]}
        assert table[str(CAN)]["detected"] == pytest.approx(95.0)  # 19 of its 20 targets
        assert table[str(CAN)]["depth_ratio"] == pytest.approx(1.2, abs=0.01)  # 11 of 19 matched are 20 % far
        assert table[str(GELATIN)]["depth_ratio"] == pytest.approx(1.0)
        behind = c.get("/api/summary/frames", params={"obj_id": CAN, "metric": "ADD-S"}).json()
        assert len(behind["instances"]) == 20 and behind["instances"][0]["error"] is None  # the miss first
        errs = [i["error"] for i in behind["instances"][1:]]
        assert errs == sorted(errs, reverse=True)
        point = c.get("/api/summary/frames", params={"obj_id": CAN, "metric": "ADD-S", "max_error": 1.0}).json()
        assert 0 < len(point["instances"]) < 20 and all(i["error"] <= 1.0 for i in point["instances"])
        bad = c.get("/api/summary/frames", params={"obj_id": CAN, "metric": "nope"})
        assert bad.status_code == 400 and "unknown name 'nope'" in bad.json()["message"]


# -- the page ----------------------------------------------------------------------------------------------------


def test_first_frame_without_plotly_until_the_summary_is_opened(chromium, model_server):
    """The first frame with its overlays is drawn without plotly, which loads only when the summary is opened.
    How long it took (three loads of the page) goes to test-artifacts/inspect_first_frame_ms.json; it is not
    asserted here, as timed tests on a shared machine are not (the issue's target: 2 s)."""
    srv, _ = model_server
    figures = []
    for _ in range(3):
        with watched_page(chromium) as page:
            page.goto(srv.url)
            page.wait_for_function("() => window.kppaf && window.kppaf.renders > 0 && window.kppaf.state.overlay",
                                   timeout=TIMEOUT_MS)
            figures.append((page.evaluate("() => window.kppaf.renderedAt"),
                            page.evaluate("() => performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd")))
            assert not page.problems, page.problems
    artifact_path("inspect_first_frame_ms.json").write_text(json.dumps({
        "first_frame_with_overlays_ms": [round(f, 1) for f, _ in figures],
        "dom_content_loaded_ms": [round(d, 1) for _, d in figures], "target_ms": 2000,
        "page": "kppaf inspect, 60 real YCB-Video frames, ycbv4_synth.pt, headless Chromium, three loads"},
        indent=1) + "\n")
    with watched_page(chromium) as page:
        plotly = []
        page.on("request", lambda r: plotly.append(r.url) if "plotly" in r.url else None)
        page.goto(srv.url)
        page.wait_for_function("() => window.kppaf && window.kppaf.renders > 0 && window.kppaf.state.overlay",
                               timeout=TIMEOUT_MS)
        wait_idle(page)
        page.wait_for_function("() => document.querySelectorAll('#auc-table tr').length > 2", timeout=TIMEOUT_MS)
        assert plotly == [], "plotly was loaded before the summary was opened"
        assert page.evaluate("() => typeof Plotly") == "undefined"
        page.click("#summary > summary")
        page.wait_for_function("() => window.kppaf.curvesDrawn > 0", timeout=TIMEOUT_MS)
        assert plotly and page.evaluate("() => typeof Plotly") == "object"
        heads = page.locator("#auc-table th").all_inner_texts()
        assert heads[:9] == ["object", "ADD", "ADD-S", "2D", "detected %", "n", "MSSD", "MSPD", "depth ratio"]
        # A click on a cell lists the instances behind it; one of them opens its frame.
        page.locator(f'#auc-table tr[data-key="{CAN}"] td[data-col="ADD-S"]').click()
        page.wait_for_function("() => window.kppaf.listed > 0", timeout=TIMEOUT_MS)
        listed = page.locator("#summary-frames button")
        assert listed.count() == 20
        # A curve point (plotly's click event on the ADD-S panel, at 60 mm): the can's instances counted there.
        with httpx.Client(base_url=srv.url, timeout=60) as c:
            counted = c.get("/api/summary/frames", params={"obj_id": CAN, "metric": "ADD-S", "max_error": 60}).json()
        page.evaluate(f"() => document.getElementById('curve-1').emit('plotly_click', "
                      f"{{points: [{{x: 60, data: {{meta: {CAN}}}}}]}})")
        page.wait_for_function(f"() => document.querySelectorAll('#summary-frames button').length === "
                               f"{len(counted['instances'])} && document.getElementById('summary-frames')"
                               f".textContent.includes('error <= 60')", timeout=TIMEOUT_MS)
        assert 0 < len(counted["instances"]) < 20
        page.locator(f'#auc-table tr[data-key="{CAN}"] td[data-col="ADD-S"]').click()
        page.wait_for_function("() => document.querySelectorAll('#summary-frames button').length === 20",
                               timeout=TIMEOUT_MS)
        target = listed.nth(3).get_attribute("data-frame")
        page.locator("#summary").screenshot(path=str(artifact_path("inspect_real_summary.png")))
        listed.nth(3).click()
        page.wait_for_function(f"() => window.kppaf.state.overlay.frame.id === {target!r}", timeout=TIMEOUT_MS)
        assert not page.problems, page.problems


def _canvas(page) -> str:
    return page.evaluate("() => document.getElementById('view').toDataURL('image/png')")


def test_six_instances_readable_isolated_and_with_presets(chromium, model_server):
    srv, _ = model_server
    with httpx.Client(base_url=srv.url, timeout=120) as c:
        fid = _frame_id(c, *SIX)
    with watched_page(chromium) as page:
        page.goto(srv.url + f"#frame={fid}")
        page.wait_for_function(f"() => window.kppaf && window.kppaf.state.overlay && "
                               f"window.kppaf.state.overlay.frame.id === {fid!r}", timeout=TIMEOUT_MS)
        wait_idle(page)
        n = page.evaluate("() => window.kppaf.renders")
        page.select_option("#preset", "everything")
        wait_idle(page, n)
        assert all(page.is_checked(f"#{i}") for i in ("layer-heatmap", "layer-paf", "layer-peaks", "layer-skeleton",
                                                       "layer-pose", "layer-gt", "layer-untrained", "layer-kperr"))
        order = page.evaluate("() => window.kppaf.layerOrder")  # drawn from the bottom up
        assert order.index("heatmap") < order.index("skeleton") < order.index("pose") < order.index("labels")
        legend = page.inner_text("#legend")
        assert "not a trained object" in legend and "keypoint errors" in legend and "no pose" in legend
        assert page.locator('#legend .legend-row[data-layer^="PAF"]').count() == 1
        assert "PAF arrows" in legend and legend.count("(0-1)") == 0  # no row per edge
        rows = page.locator("#metrics-table tr.instance-row")
        texts = rows.all_inner_texts()
        assert sum("not a trained object" in t for t in texts) == 5 and not any("missed" in t for t in texts)
        assert "depth ratio" in page.inner_text("#metrics-table")
        page.screenshot(path=str(artifact_path("inspect_real_six_instances_all_layers.png")), full_page=True)
        everything = _canvas(page)
        # The untrained objects' toggle hides their outlines and rows.
        n = page.evaluate("() => window.kppaf.renders")
        page.uncheck("#layer-untrained")
        wait_idle(page, n)
        assert _canvas(page) != everything and page.locator("#metrics-table tr.untrained").count() == 0
        page.check("#layer-untrained")
        # A click on the can's row isolates it: the others dimmed, its label alone.
        labels_all = len(page.evaluate("() => window.kppaf.labels"))
        n = page.evaluate("() => window.kppaf.renders")
        page.locator("#metrics-table tr.instance-row", has_text="<- #").first.click()
        wait_idle(page, n)
        assert "alone" in page.inner_text("#isolated")
        labels_one = page.evaluate("() => window.kppaf.labels")
        assert len(labels_one) == 1 < labels_all
        assert _canvas(page) != everything
        page.screenshot(path=str(artifact_path("inspect_real_six_instances_isolated.png")), full_page=True)
        page.keyboard.press("Escape")
        page.wait_for_function("() => !window.kppaf.state.isolated", timeout=TIMEOUT_MS)
        # A click on the can on the canvas (one of its keypoints) isolates it too; a click beside it, all again.
        x, y, index = page.evaluate("""() => { const S = window.kppaf.state;
            const inst = S.prediction.instances.find((i) => i.matched_gt_id !== null);
            const p = inst.keypoints.find((q) => q); return [(p[0] + 0.5) * S.scale, (p[1] + 0.5) * S.scale, inst.index]; }""")
        page.locator("#view").click(position={"x": x, "y": y})
        page.wait_for_function(f"() => window.kppaf.state.isolated && window.kppaf.state.isolated.inst === {index}",
                               timeout=TIMEOUT_MS)
        page.locator("#view").click(position={"x": 3, "y": 3})
        page.wait_for_function("() => !window.kppaf.state.isolated", timeout=TIMEOUT_MS)
        # The object filter filters the overlay too: another object than the can leaves nothing of it drawn.
        n = page.evaluate("() => window.kppaf.renders")
        page.select_option("#obj-filter", str(MUSTARD))
        wait_idle(page, n)
        assert page.locator("#metrics-table tr.instance-row", has_text="<- #").count() == 0
        assert page.evaluate("() => window.kppaf.labels.length") == 0
        # Presets: "maps" turns the poses off, "poses" the maps.
        page.select_option("#preset", "maps")
        assert page.is_checked("#layer-heatmap") and not page.is_checked("#layer-pose")
        page.select_option("#preset", "poses")
        assert page.is_checked("#layer-pose") and not page.is_checked("#layer-heatmap")
        assert not page.problems, page.problems
