"""The inspection page as the demo shows it: three models (box, can, bowl), frames with several instances.

Headless Chromium against a real uvicorn server on frames of the demo's held-out test set (seed 1000): the
decode debugger edits the settings of the selected object's model only, estimates are tied to their ground
truths, labels do not cover each other, every layer that is on has its legend, sorting by error selects the
first failure, and the summary keeps its legend off the curves. Screenshots in test-artifacts/:
inspect_demo_all_layers.png (a multi-instance frame with every layer on), inspect_demo_summary.png,
inspect_demo_sorted.png.
"""

from __future__ import annotations

import json

import httpx
import pytest
from browser import artifact_path
from web_support import TIMEOUT_MS, one_torch_thread, wait_idle, watched_page

FRAMES = 8


@pytest.fixture(scope="module")
def demo_server(tmp_path_factory):
    from kppaf_core.cli.demo import build_demo_test_set, demo_model_path
    from kppaf_core.data.bop import BopDataset
    from kppaf_core.data.demo_objects import demo_names
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    root = tmp_path_factory.getbasetemp() / "web_demo_set"
    build_demo_test_set(root, frames=FRAMES)
    app = create_app(root, checkpoints=[demo_model_path(n) for n in demo_names()], splits=BopDataset(root).splits())
    with one_torch_thread(), ServerThread(app) as srv:
        assert app.state.inspector.wait_scored(timeout=600)
        yield srv


@pytest.fixture
def page(chromium, demo_server):
    with watched_page(chromium) as page:
        yield page


def open_frame(page, url: str, frame_id: str) -> None:
    page.goto(url + f"#frame={frame_id}")
    wait_idle(page)
    page.wait_for_function(f"() => window.kppaf.state.overlay && window.kppaf.state.overlay.frame.id === '{frame_id}'",
                           timeout=TIMEOUT_MS)
    wait_idle(page)


def overlays(url: str) -> dict[str, dict]:
    with httpx.Client(base_url=url) as c:
        return {f["id"]: c.get(f"/api/frames/{f['id']}/overlay").json() for f in c.get("/api/frames").json()["frames"]}


def test_the_debugger_edits_the_settings_of_the_selected_objects_model(page, demo_server):
    url = demo_server.url
    info = httpx.get(url + "api/info").json()
    models = info["models"]
    assert len(models) == 3
    # The three checkpoints were shipped with different settings: one set for all would change some of them.
    assert len({json.dumps(m["decode"], sort_keys=True) for m in models}) > 1
    ovs = overlays(url)
    # A frame with a can (the can's model is not the first) and an object of another model.
    can = next(o for o in info["objects"] if o["name"] == "demo_can")
    can_model = models[can["model"]]
    assert can["model"] != 0
    frame_id, ov = next((fid, o) for fid, o in ovs.items()
                        if can["obj_id"] in o["frame"]["obj_ids"] and len(set(o["frame"]["obj_ids"])) > 1)
    open_frame(page, url, frame_id)

    page.select_option("#obj-filter", str(can["obj_id"]))
    wait_idle(page)
    assert page.input_value("#decode-model") == str(can_model["index"])
    assert can_model["name"] in page.inner_text("#decode-which")
    for s in can_model["sliders"]:  # the sliders show the can model's stored settings
        assert float(page.input_value(f"#slider-{s['name']}")) == pytest.approx(can_model["decode"][s["name"]])

    bodies = []
    page.on("request", lambda r: bodies.append(r.post_data_json) if r.url.endswith("/decode") else None)
    n = page.evaluate("() => window.kppaf.renders")
    page.evaluate("""() => { const s = document.getElementById('slider-peak_threshold');
        s.value = '0.9'; s.dispatchEvent(new Event('input')); }""")
    wait_idle(page, n)
    page.wait_for_function("() => window.kppaf.busy === 0", timeout=TIMEOUT_MS)
    body = bodies[-1]["models"]
    assert body[can_model["index"]]["peak_threshold"] == 0.9
    assert all(b is None for i, b in enumerate(body) if i != can_model["index"])  # the others keep theirs
    pred = page.evaluate("() => window.kppaf.state.prediction")
    assert [p["peak_threshold"] for p in pred["params"]] == [
        0.9 if m["index"] == can_model["index"] else m["decode"]["peak_threshold"] for m in models]
    # Only the can's instances changed: the other objects' are those of their stored settings.
    others = lambda p: [i["keypoints"] for i in p["instances"] if i["obj_id"] != can["obj_id"]]  # noqa: E731
    assert others(pred) == others(ov["prediction"])

    page.click("#decode-reset")
    wait_idle(page)
    assert float(page.input_value("#slider-peak_threshold")) == pytest.approx(can_model["decode"]["peak_threshold"])
    assert "stored settings" in page.inner_text("#decode-status")
    pred = page.evaluate("() => window.kppaf.state.prediction")
    assert pred["instances"] == ov["prediction"]["instances"]

    # The object filter back to all: choosing a frame switches to the model of its objects.
    page.select_option("#obj-filter", "")
    wait_idle(page)
    box = next(o for o in info["objects"] if o["name"] == "demo_box")
    box_only = next((fid for fid, o in ovs.items() if set(o["frame"]["obj_ids"]) == {box["obj_id"]}), None)
    if box_only is not None:
        page.click(f"#frame-list li[data-id='{box_only}']")
        page.wait_for_function(f"() => window.kppaf.state.overlay.frame.id === '{box_only}'", timeout=TIMEOUT_MS)
        assert page.input_value("#decode-model") == str(box["model"])
    assert not page.problems, page.problems


def test_a_frame_with_several_instances_and_every_layer_on(page, demo_server):
    url = demo_server.url
    info = httpx.get(url + "api/info").json()
    colours = info["colours"]
    assert colours["passed"] not in colours["palette"] and colours["failed"] not in colours["palette"]
    ovs = overlays(url)
    # The frame with the most posed estimates and ground truths.
    frame_id = max(ovs, key=lambda f: (sum(i["pose"] is not None for i in ovs[f]["prediction"]["instances"]),
                                       len(ovs[f]["prediction"]["ground_truth"])))
    pred = ovs[frame_id]["prediction"]
    assert len(pred["ground_truth"]) >= 2 and sum(i["pose"] is not None for i in pred["instances"]) >= 2
    open_frame(page, url, frame_id)
    for layer in ("layer-heatmap", "layer-paf", "layer-peaks", "layer-timings"):
        n = page.evaluate("() => window.kppaf.renders")
        page.check(f"#{layer}")
        wait_idle(page, n)

    # Labels: one per estimate naming its ground truth and first metric, one per missed ground truth;
    # none covers another.
    labels = page.evaluate("() => window.kppaf.labels")
    for i in pred["instances"]:
        if i["matched_gt_id"] is not None:
            assert any(t["text"].startswith(f"#{i['index']} ") and f"-> gt {i['matched_gt_id']}: ADD(-S)" in t["text"]
                       for t in labels), (i["index"], labels)
    for g in pred["ground_truth"]:
        if g["metrics"] and g["matched"] is None:
            assert any(t["text"] == f"gt {g['gt_id']}: missed (no estimate)" for t in labels), labels
    for a in range(len(labels)):
        for b in range(a):
            ra, rb = labels[a]["rect"], labels[b]["rect"]
            apart = ra[0] + ra[2] <= rb[0] or rb[0] + rb[2] <= ra[0] or ra[1] + ra[3] <= rb[1] or rb[1] + rb[3] <= ra[1]
            assert apart, (labels[a], labels[b])
    # A legend row for every layer that is on; the timings beside the image.
    rows = page.evaluate("() => [...document.querySelectorAll('#legend .legend-row')].map(r => r.dataset.layer)")
    for want in ("heatmap", "PAF arrows", "peaks, by keypoint", "estimates",
                 "line styles (each in its instance's colour)", "axes", "ground truth (dashed)", "labels"):
        assert want in rows, rows
    assert page.locator("#timings-panel").is_visible()
    page.screenshot(path=str(artifact_path("inspect_demo_all_layers.png")), full_page=True)

    # The angle colours come with their colour wheel.
    n = page.evaluate("() => window.kppaf.renders")
    page.select_option("#paf-style", "angle")
    wait_idle(page, n)
    assert page.locator("#legend .wheel").count() == 1
    # The ground truth as outline only: no dashed box or keypoints, the outline stays.
    page.check("#gt-outline")
    wait_idle(page)
    page.screenshot(path=str(artifact_path("inspect_demo_angle_outline.png")))
    assert not page.problems, page.problems


def test_sorting_by_error_selects_the_first_failure_and_the_header_says_what_the_set_is(page, demo_server):
    url = demo_server.url
    with httpx.Client(base_url=url) as c:
        by_id = [f["id"] for f in c.get("/api/frames").json()["frames"]]
        by_error = c.get("/api/frames", params={"sort": "error"}).json()["frames"]
    assert by_error[0]["failed"] > 0  # the demo models fail somewhere on these frames
    open_frame(page, url, by_id[-1])  # the last frame selected, the list scrolled down to it
    page.select_option("#sort", "error")
    page.wait_for_function(f"() => window.kppaf.state.overlay.frame.id === {by_error[0]['id']!r}", timeout=TIMEOUT_MS)
    wait_idle(page)
    first = page.locator("#frame-list li").first
    assert first.get_attribute("data-id") == by_error[0]["id"] and "current" in first.get_attribute("class")
    assert page.evaluate("() => document.getElementById('frame-list').scrollTop") == 0
    assert by_error[0]["id"] in page.inner_text("#frame-title")
    page.locator("#browser").screenshot(path=str(artifact_path("inspect_demo_sorted.png")))

    # The split names are the generator's: the header says the frames are held out, and why.
    note = page.inner_text("#dataset-note")
    assert "seed 1000" in note and "held out" in note and "not training data" in note

    # The summary (opened), as kppaf eval's table; the plot legends beneath the plot areas.
    page.click("#summary > summary")
    page.wait_for_function("() => document.querySelectorAll('#auc-table tr').length >= 4", timeout=TIMEOUT_MS)
    table = page.inner_text("#auc-table")
    assert "As kppaf eval" in table and "MSSD" in table and "detected %" in table
    for n in range(3):
        page.wait_for_selector(f"#curve-{n} .legend", timeout=TIMEOUT_MS)
        plot = page.locator(f"#curve-{n} .nsewdrag").first.bounding_box()
        legend = page.locator(f"#curve-{n} .legend").first.bounding_box()
        assert legend["y"] >= plot["y"] + plot["height"], (plot, legend)
        assert page.locator(f"#curve-{n} .scatterlayer .trace").count() == 3
    page.locator("#summary").screenshot(path=str(artifact_path("inspect_demo_summary.png")))
    assert not page.problems, page.problems
