"""The inspection page on real YCB-Video frames (../shared/ycbv_real_dev, the original layout) with a results
CSV: the frames' own ground-truth poses, written as a BOP results file, are served, drawn on the objects in
headless Chromium and scored as perfect. Skips when the real frames are absent. Screenshot in test-artifacts/."""

from __future__ import annotations

import httpx
import pytest
from browser import artifact_path
from conftest import REPO

REAL = REPO.parent / "shared" / "ycbv_real_dev"
TIMEOUT_MS = 60_000


@pytest.fixture(scope="module")
def real_server(tmp_path_factory):
    if not (REAL / "data").is_dir():
        pytest.skip(f"{REAL} is absent")
    from kppaf_core.data.bop import PoseResult, write_results_csv
    from kppaf_core.data.layout import open_dataset
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    ds = open_dataset(REAL)
    frames = list(ds.frames(ds.default_split))
    rows = [PoseResult(f.scene_id, f.im_id, g.obj_id, 1.0, g.R_cam_obj, g.t_cam_obj_mm)
            for f in frames for g in f.instances]
    csv = tmp_path_factory.mktemp("real") / "gt.csv"
    write_results_csv(csv, rows)
    app = create_app(REAL, results=csv)
    with ServerThread(app) as srv:
        assert app.state.inspector.wait_scored(timeout=600)
        yield srv, len(frames), len(rows)


def test_ground_truth_results_on_real_frames_score_perfectly(real_server):
    srv, n_frames, n_rows = real_server
    with httpx.Client(base_url=srv.url, timeout=60) as c:
        info = c.get("/api/info").json()
        assert info["source"] == "results" and info["num_frames"] == n_frames == 60
        table = [r for r in c.get("/api/summary").json()["table"] if r["key"] != "mean"]
        assert sum(r["n"] for r in table) == n_rows and len(table) >= 10
        for row in table:
            assert row["add"] == pytest.approx(100.0) and row["adds"] == pytest.approx(100.0), row
            assert row["proj2d"] == pytest.approx(100.0), row
        fid = c.get("/api/frames").json()["frames"][0]["id"]
        overlay = c.get(f"/api/frames/{fid}/overlay").json()
        instances = overlay["prediction"]["instances"]
        assert instances and all(i["pose"] and i["pose"]["contour"] for i in instances)
        assert all(i["matched_gt_id"] is not None and all(m["passed"] for m in i["metrics"]) for i in instances)


def test_the_page_draws_the_poses_on_the_real_frames(chromium, real_server):
    srv, _, _ = real_server
    with httpx.Client(base_url=srv.url, timeout=60) as c:
        fid = c.get("/api/frames").json()["frames"][0]["id"]
    page = chromium.new_page()
    problems: list[str] = []
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    try:
        page.goto(srv.url + f"#frame={fid}")
        page.wait_for_function(
            f"() => window.kppaf && window.kppaf.busy === 0 && window.kppaf.renders > 0 && window.kppaf.state.overlay"
            f" && window.kppaf.state.overlay.frame.id === '{fid}'", timeout=TIMEOUT_MS)
        page.screenshot(path=str(artifact_path("inspect_real_ycbv_gt_results.png")), full_page=True)
        before = page.evaluate("() => document.getElementById('view').toDataURL('image/png')")
        n = page.evaluate("() => window.kppaf.renders")
        page.click("#layer-pose")  # the poses off: the canvas changes, so they were drawn
        page.wait_for_function(f"() => window.kppaf.renders > {n} && window.kppaf.busy === 0", timeout=TIMEOUT_MS)
        assert page.evaluate("() => document.getElementById('view').toDataURL('image/png')") != before
    finally:
        page.close()
    assert not problems, problems


# -- the shipped synthetic-only model on the real frames ------------------------------------------------------

MODEL = REPO / "keypoint_sets" / "ycbv" / "ycbv4_synth.pt"


@pytest.fixture(scope="module")
def model_server():
    if not (REAL / "data").is_dir():
        pytest.skip(f"{REAL} is absent")
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    app = create_app(REAL, checkpoints=[MODEL])
    with ServerThread(app) as srv:
        assert app.state.inspector.wait_scored(timeout=900)
        yield srv


def _canvas(page) -> str:
    return page.evaluate("() => document.getElementById('view').toDataURL('image/png')")


def test_the_synthetic_model_on_real_frames_heatmaps_skeletons_and_poses(chromium, model_server):
    """The page with the model trained only on synthetic frames: a real frame where it posed an object that
    the ground truth has, drawn with its heatmaps, PAFs, skeleton and pose (screenshots of each)."""
    srv = model_server
    with httpx.Client(base_url=srv.url, timeout=120) as c:
        info = c.get("/api/info").json()
        assert info["num_frames"] == 60
        posed = None
        for f in c.get("/api/frames").json()["frames"]:
            pred = c.get(f"/api/frames/{f['id']}/overlay").json()["prediction"]
            if any(i["pose"] and i["matched_gt_id"] is not None for i in pred["instances"]):
                posed = f["id"]
                break
        assert posed is not None, "the model posed no object on any real frame"
        table = c.get("/api/summary").json()["table"]
        assert {r["key"] for r in table} >= {"1", "3", "8", "9", "mean"}
        # YCB-Video's convention, as kppaf eval's: the ADD column is the can's strict ADD, though the model
        # trained with its shape's symmetry (which ADD-S, not ADD, forgives).
        can = next(r for r in table if r["key"] == "1")
        assert can["add"] < can["adds"], can
    page = chromium.new_page()
    problems: list[str] = []
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    try:
        page.goto(srv.url + f"#frame={posed}")
        idle = "window.kppaf && window.kppaf.busy === 0 && window.kppaf.renders > 0"
        page.wait_for_function(f"() => {idle} && window.kppaf.state.overlay"
                               f" && window.kppaf.state.overlay.frame.id === '{posed}'", timeout=TIMEOUT_MS)
        page.screenshot(path=str(artifact_path("inspect_real_ycbv_model_pose.png")), full_page=True)
        for layer, name in (("layer-heatmap", "heatmap"), ("layer-paf", "paf")):
            before, n = _canvas(page), page.evaluate("() => window.kppaf.renders")
            page.check(f"#{layer}")
            page.wait_for_function(f"() => {idle} && window.kppaf.renders > {n}", timeout=TIMEOUT_MS)
            assert _canvas(page) != before, f"{layer} drew nothing on the real frame"
            page.screenshot(path=str(artifact_path(f"inspect_real_ycbv_model_{name}.png")), full_page=True)
            n = page.evaluate("() => window.kppaf.renders")
            page.uncheck(f"#{layer}")
            page.wait_for_function(f"() => {idle} && window.kppaf.renders > {n}", timeout=TIMEOUT_MS)
        # The skeleton and the pose are drawn: turning each off changes the picture.
        for layer in ("layer-skeleton", "layer-pose"):
            before, n = _canvas(page), page.evaluate("() => window.kppaf.renders")
            page.uncheck(f"#{layer}")
            page.wait_for_function(f"() => {idle} && window.kppaf.renders > {n}", timeout=TIMEOUT_MS)
            assert _canvas(page) != before, f"{layer} was not drawn"
            n = page.evaluate("() => window.kppaf.renders")
            page.check(f"#{layer}")
            page.wait_for_function(f"() => {idle} && window.kppaf.renders > {n}", timeout=TIMEOUT_MS)
    finally:
        page.close()
    assert not problems, problems
