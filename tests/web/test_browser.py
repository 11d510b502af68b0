"""The inspection page in headless Chromium (Debian's package, driven by Playwright) against a real uvicorn
server: every overlay toggles independently and changes the canvas, the decode debugger's slider redraws,
keyboard navigation, sorting and the dataset summary work, and the console stays free of errors.
Screenshots are kept in test-artifacts/."""

from __future__ import annotations

import base64
import hashlib
import json

import httpx
import numpy as np
import pytest
from browser import artifact_path
from web_support import TIMEOUT_MS, scored_box_server, wait_idle, watched_page


LAYERS = ["layer-heatmap", "layer-paf", "layer-peaks", "layer-skeleton", "layer-pose", "layer-gt", "layer-metrics",
          "pose-contour", "pose-box", "pose-axes", "gt-outline"]


@pytest.fixture(scope="module")
def page_server(tmp_path_factory):
    with scored_box_server(tmp_path_factory) as (srv, _app):
        yield srv


@pytest.fixture
def page(chromium, page_server):
    with watched_page(chromium) as page:
        yield page


def canvas_hash(page) -> str:
    url = page.evaluate("() => document.getElementById('view').toDataURL('image/png')")
    return hashlib.sha256(base64.b64decode(url.split(",", 1)[1])).hexdigest()


def renders(page) -> int:
    return page.evaluate("() => window.kppaf.renders")


def posed_frame(url: str) -> str:
    """A frame where the model found the box, gave it a pose and the pose was scored."""
    with httpx.Client(base_url=url) as c:
        for f in c.get("/api/frames").json()["frames"]:
            pred = c.get(f"/api/frames/{f['id']}/overlay").json()["prediction"]
            if any(i["pose"] and i["matched_gt_id"] is not None for i in pred["instances"]) and pred["peaks"][0]["xy"]:
                return f["id"]
    raise AssertionError("the demo model posed no frame of the test set")


def test_every_overlay_toggles_and_the_decoder_redraws(page, page_server):
    frame_id = posed_frame(page_server.url)
    page.goto(page_server.url + f"#frame={frame_id}")
    wait_idle(page)
    page.wait_for_function(f"() => window.kppaf.state.overlay && window.kppaf.state.overlay.frame.id === '{frame_id}'",
                           timeout=TIMEOUT_MS)
    assert "kppaf inspect" in page.title()
    page.screenshot(path=str(artifact_path("inspect_page.png")), full_page=True)

    for layer in LAYERS:
        before = canvas_hash(page)
        n = renders(page)
        page.click(f"#{layer}")
        wait_idle(page, n)
        toggled = canvas_hash(page)
        assert toggled != before, f"toggling {layer} did not change the canvas"
        page.screenshot(path=str(artifact_path(f"inspect_{layer}.png")))
        n = renders(page)
        page.click(f"#{layer}")
        wait_idle(page, n)
        assert canvas_hash(page) == before, f"toggling {layer} back did not restore the canvas"

    # The timings are a table beside the image, never drawn over it.
    before = canvas_hash(page)
    assert page.locator("#timings-panel").is_hidden()
    n = renders(page)
    page.click("#layer-timings")
    wait_idle(page, n)
    assert canvas_hash(page) == before and page.locator("#timings-panel").is_visible()
    assert "network" in page.inner_text("#timings-table")
    page.click("#layer-timings")

    # Heatmap of one keypoint, and the PAF as angle colour: other pictures again.
    page.check("#layer-heatmap")
    wait_idle(page)
    with_max = canvas_hash(page)
    n = renders(page)
    page.select_option("#heatmap-channel", "1:4")
    wait_idle(page, n)
    assert canvas_hash(page) != with_max
    page.screenshot(path=str(artifact_path("inspect_heatmap_keypoint.png")))
    page.uncheck("#layer-heatmap")
    page.check("#layer-paf")
    wait_idle(page)
    arrows = canvas_hash(page)
    n = renders(page)
    page.select_option("#paf-style", "angle")
    wait_idle(page, n)
    assert canvas_hash(page) != arrows
    page.screenshot(path=str(artifact_path("inspect_paf_angle.png")))
    n = renders(page)
    page.uncheck("#layer-paf")
    page.check("#layer-peaks")
    wait_idle(page, n)

    # The decode debugger: the peak threshold to its maximum leaves no peak, instance or pose.
    before = canvas_hash(page)
    n = renders(page)
    page.focus("#slider-peak_threshold")
    page.keyboard.press("End")
    page.wait_for_function(f"() => window.kppaf.renders > {n} && window.kppaf.busy === 0 && "
                           "window.kppaf.state.prediction.instances.length === 0", timeout=TIMEOUT_MS)
    # The slider ends one step below 1: peaks.threshold's range is [0, 1) (a peak must lie above it).
    assert page.input_value("#slider-peak_threshold") == "0.99"
    assert canvas_hash(page) != before
    page.screenshot(path=str(artifact_path("inspect_slider_max.png")))
    # Back step by step with the keyboard: each step re-decodes and redraws; the last ones bring the box back.
    page.click("#decode-reset")
    wait_idle(page)
    assert canvas_hash(page) == before
    page.focus("#slider-ransac_threshold_px")
    n = renders(page)
    for _ in range(3):
        page.keyboard.press("ArrowLeft")
    page.wait_for_function(f"() => window.kppaf.renders > {n} && window.kppaf.busy === 0", timeout=TIMEOUT_MS)
    assert "decoded in" in page.inner_text("#decode-status")

    # Slider moved -> grouping and PnP re-run on the server -> canvas redrawn: within 100 ms.
    latencies = []
    for value in (0.3, 0.4, 0.5, 0.6, 0.7, 0.9, 0.95, 0.85, 0.75, 0.65):
        n = renders(page)
        t0 = page.evaluate("""(v) => { const s = document.getElementById('slider-min_fraction');
            s.value = String(v); const t = performance.now(); s.dispatchEvent(new Event('input')); return t; }""",
                           value)
        page.wait_for_function(f"() => window.kppaf.renders > {n} && window.kppaf.busy === 0", timeout=TIMEOUT_MS)
        latencies.append(page.evaluate("() => window.kppaf.renderedAt") - t0)
    artifact_path("inspect_slider_latency_ms.json").write_text(json.dumps([round(x, 1) for x in latencies]) + "\n")
    assert np.median(latencies) < 100, latencies
    assert not page.problems, page.problems


def test_browsing_sorting_and_the_summary(page, page_server):
    page.goto(page_server.url)
    wait_idle(page)
    items = page.locator("#frame-list li")
    assert items.count() == 6
    first = page.inner_text("#frame-title")
    page.locator("body").press("j")
    page.wait_for_function(f"() => document.getElementById('frame-title').textContent !== {first!r}",
                           timeout=TIMEOUT_MS)
    wait_idle(page)
    assert "current" in (items.nth(1).get_attribute("class") or "")
    assert "#frame=" in page.url
    page.locator("body").press("k")
    page.wait_for_function(f"() => document.getElementById('frame-title').textContent === {first!r}",
                           timeout=TIMEOUT_MS)

    page.select_option("#sort", "error")
    wait_idle(page)
    with httpx.Client(base_url=page_server.url) as c:
        want = [f["id"] for f in c.get("/api/frames", params={"sort": "error"}).json()["frames"]]
    page.wait_for_function(f"() => document.querySelector('#frame-list li').dataset.id === {want[0]!r}",
                           timeout=TIMEOUT_MS)
    assert [items.nth(i).get_attribute("data-id") for i in range(6)] == want
    page.select_option("#obj-filter", "1")
    wait_idle(page)
    assert "6 frames" in page.inner_text("#frame-count")

    # The summary (opened: plotly loads then): the paper's table and three curves drawn by the local plotly.
    page.click("#summary > summary")
    page.wait_for_function("() => document.querySelectorAll('#auc-table tr').length >= 3", timeout=TIMEOUT_MS)
    table = page.inner_text("#auc-table")
    assert "demo_box" in table and "ADD(-S)" in table and "mean" in table
    for n in range(3):
        page.wait_for_selector(f"#curve-{n} .main-svg", timeout=TIMEOUT_MS)
        assert page.locator(f"#curve-{n} .scatterlayer .trace").count() == 1
    page.locator("#summary").screenshot(path=str(artifact_path("inspect_summary.png")))
    assert not page.problems, page.problems
