"""End to end: the authoring app in a real headless Chromium (WebGL in software), driven by Playwright.

A user's session on the real YCB master chef can (a bundled demo can when ../shared is absent): click on
the mesh, fill up with farthest-point sampling, apply the default edge graph, rename from a second tab,
save, and validate the saved file against the mesh. A screenshot is kept as a test artifact.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from browser import artifact_path
from conftest import REPO, SHARED_YCB

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.mesh import keypoint_problems, load_mesh, surface_distance

from kppaf_app.server import DEAD_RGB, start


def author_mesh() -> Path:
    """The real YCB can when ../shared has it, else the bundled demo can (never skipped)."""
    real = SHARED_YCB / "002_master_chef_can" / "textured.obj"
    return real if real.is_file() else REPO / "keypoint_sets" / "meshes" / "can" / "can.obj"


def wait_for(what: str, condition: Callable[[], object], timeout: float = 20.0):
    """Poll the server until ``condition()`` is truthy; fail naming ``what``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"timed out after {timeout:g} s waiting for {what}")


def close_pages(chromium) -> None:
    """Close the pages the test opened (the persistent context keeps its first, blank one)."""
    for page in chromium.pages[1:]:
        page.close()


def open_app(chromium, url: str):
    page = chromium.new_page()
    page.set_default_timeout(30_000)
    page.goto(url)
    page.wait_for_selector("canvas")
    page.get_by_role("button", name="Fill up with FPS").wait_for()
    return page


def click_until(page, app, x: float, y: float, done: Callable[[], object], what: str, timeout: float = 40.0):
    """Click the canvas until the server reacts: the first clicks may arrive before the scene is loaded."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        page.mouse.click(x, y)
        t1 = time.monotonic()
        while time.monotonic() - t1 < 3.0:
            if done():
                return
            time.sleep(0.05)
    pytest.fail(f"timed out after {timeout:g} s clicking for {what}")


def canvas_rgb(page) -> np.ndarray:
    """The 3D view as WebGL drew it, ``(H, W, 3) int``."""
    import cv2

    png = page.locator("canvas").first.screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(int)


def canvas_pixels(page, rgb: tuple[int, int, int], tol: int = 14) -> int:
    """How many pixels of the 3D view are within ``tol`` of the colour ``rgb``."""
    return int((np.abs(canvas_rgb(page) - np.array(rgb)).max(axis=2) <= tol).sum())


def test_author_a_keypoint_set_in_the_browser(chromium, tmp_path):
    mesh_path = author_mesh()
    autosave = tmp_path / "can_keypoints.json"
    saved = tmp_path / "saved" / "can.json"
    app = start(mesh_path, keypoints=autosave, port=0)
    try:
        assert app.url.startswith("http://127.0.0.1:")
        page = open_app(chromium, app.url)
        box = page.locator("canvas").first.bounding_box()
        # The initial camera looks at the object's centre: the canvas centre lies on the object.
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

        # 1. A click on the mesh puts a keypoint exactly where the ray meets the surface.
        click_until(page, app, cx, cy, lambda: app.state.doc.keypoints, "a keypoint from a click")
        (kp,) = app.state.doc.keypoints
        dist = surface_distance(app.loaded.mesh, np.array([kp.xyz]))[0]
        assert dist < 0.5, f"the clicked keypoint is {dist:.3f} mm from the surface"
        assert kp.uid in app._drawn  # its sphere and label are in the scene
        # The warnings are collapsed under a one-line summary; opening the folder shows them.
        page.get_by_text("warning(s)").first.wait_for()
        page.get_by_text("Warnings", exact=True).first.click()
        page.get_by_text("at least 4 keypoints are needed").first.wait_for()

        # 2. Farthest-point sampling fills the set up to 8, keeping the clicked keypoint.
        count = page.get_by_label("Count")
        count.fill("8")
        seed = page.get_by_label("Seed")
        seed.fill("3")
        seed.blur()
        wait_for("the seed to reach the server", lambda: int(app.gui_fps_seed.value) == 3)
        page.get_by_role("button", name="Fill up with FPS").click()
        wait_for("8 keypoints", lambda: len(app.state.doc.keypoints) == 8)
        assert app.state.doc.keypoints[0].xyz == kp.xyz
        assert app.state.doc.provenance.method == "fps" and app.state.doc.provenance.seed == 3

        # 3. The default graph: upper polygon, lower polygon, verticals.
        page.get_by_role("tab", name="Edges").click()
        page.get_by_role("button", name="Apply default graph").click()
        wait_for("12 edges", lambda: len(app.state.doc.edges) == 12)
        page.get_by_text("8 keypoints, 12 edges: no problems.").first.wait_for()

        # 4. A second tab shows the same state, and its edits reach the first tab.
        page2 = open_app(chromium, app.url)
        page2.get_by_text("8 keypoints, 12 edges: no problems.").first.wait_for()
        click_until(page2, app, cx, cy, lambda: app.state.selected == kp.uid, "selecting the clicked keypoint")
        name_box = page2.locator('input.mantine-TextInput-input[value="kp0"]')
        name_box.fill("front_label")
        page2.get_by_role("button", name="Rename").click()
        wait_for("the rename", lambda: app.state.doc.keypoints[0].name == "front_label")
        page.get_by_role("tab", name="Keypoints").click()
        page.get_by_text("front_label").first.wait_for()
        page2.close()

        # 5. Save through the File tab, to a new file in a new folder.
        page.get_by_role("tab", name="File").click()
        # Text inputs carry no label: find it by its value (the --keypoints file), then hold on to it.
        path_box = page.locator(f'input[value="{autosave}"]').element_handle()
        path_box.fill(str(saved))
        path_box.evaluate("e => e.blur()")
        wait_for("the path to reach the server", lambda: app.gui_path.value == str(saved))
        page.get_by_role("button", name="Save").click()
        wait_for("the saved file", saved.exists)
        page.get_by_text(f"saved {saved}").first.wait_for()
        page.screenshot(path=str(artifact_path("app_author.png")))

        # 6. The saved file is valid, on the surface, and what the user made.
        ks = kps.load(saved)
        assert len(ks.keypoints) == 8 and len(ks.edges) == 12
        assert ks.keypoints[0].name == "front_label"
        assert keypoint_problems(ks, load_mesh(mesh_path), tol_mm=0.5) == []
        assert ks.mesh.sha256 == app.loaded.sha256
        # Every edit also reached the autosave file (within a second).
        wait_for("the autosave", lambda: autosave.exists() and "front_label" in autosave.read_text(), timeout=2.0)
        assert kps.load(autosave).model_dump()["keypoints"] == ks.model_dump()["keypoints"]
    finally:
        close_pages(chromium)  # an open page keeps rendering the scene (a core of software WebGL) for the session
        app.stop()


def test_the_sugar_box_shows_its_dead_edges_remedies_and_a_loaded_evaluation(chromium, tmp_path):
    """The issue's new user on the shipped sugar-box set: the Foresight tab names edges 1, 3, 5, 7 before
    any training and draws them banded red; Replace with FPS asks first; one click gives a graph without
    a dead edge; an evaluation loaded from the File tab colours the set and fills the Evaluation tab."""
    import json

    from conftest import ycb_mesh
    from evaluation_factory import SUGAR, write_evaluation

    mesh = ycb_mesh("004_sugar_box")
    data = json.loads(SUGAR.read_text())
    data["mesh"]["file"] = str(mesh)
    path = tmp_path / "sugar.json"
    path.write_text(json.dumps(data, indent=2))
    app = start(mesh, keypoints=path, port=0)
    try:
        page = open_app(chromium, app.url)
        wait_for("the background analyses", lambda: app.analyses.done, timeout=120)
        page.get_by_text("analyses done").first.wait_for()
        # The browser's camera reached the server: the keypoints it cannot see are known (labels hidden).
        wait_for("the hidden keypoints", lambda: app._hidden)
        page.get_by_text("See-through mesh").first.click()  # the edges inside the box show
        wait_for("the see-through mesh", lambda: app.gui_see_through.value)
        page.get_by_role("tab", name="Foresight").click()
        page.get_by_text("Dead unless declared: edge(s) 1, 3, 5, 7").first.wait_for()
        page.get_by_role("button", name="Declare S1").wait_for()
        # Drawn: the dead edges' red bands are on the canvas (the labels are drawn in WebGL, not the DOM).
        dead = wait_for("the dead edges' red bands", lambda: canvas_pixels(page, DEAD_RGB) > 400 and
                        canvas_pixels(page, DEAD_RGB))
        page.screenshot(path=str(artifact_path("app_sugar_box_dead_edges.png")))

        # Replace with FPS asks before dropping the set; Cancel keeps it.
        before = app.state.doc
        page.get_by_role("tab", name="Keypoints").click()
        page.get_by_role("button", name="Replace with FPS").click()
        page.get_by_text("Replace with FPS drops the 8 keypoint(s)").first.wait_for()
        page.get_by_role("button", name="Cancel").click()
        page.get_by_text("Replace with FPS: cancelled, nothing dropped").first.wait_for()
        assert app.state.doc is before

        # One click: the proposed edge graph, and nothing is dead any more.
        page.get_by_role("tab", name="Foresight").click()
        page.get_by_role("button", name="Use the proposed edge graph").click()
        page.get_by_text("No dead edge.").first.wait_for()
        assert app.foresight().dead_edges == () and len(app.state.doc.edges) == 12
        wait_for("the red bands to go", lambda: canvas_pixels(page, DEAD_RGB) < 0.2 * dead)
        app.state.undo()  # back to the shipped graph, whose edges the evaluation scored
        # Clear edges asks too; confirmed, the graph goes (and Undo brings it back).
        page.get_by_role("tab", name="Edges").click()
        page.get_by_role("button", name="Clear edges").click()
        page.get_by_text("Clear edges drops all 12 edge(s) of the graph.").first.wait_for()
        page.get_by_role("dialog").get_by_role("button", name="Clear edges").click()
        wait_for("the edges cleared", lambda: app.state.doc.edges == ())
        app.state.undo()
        assert app.state.doc.edges == before.edges

        # An evaluation from the File tab.
        folder = write_evaluation(tmp_path / "eval")
        page.get_by_role("tab", name="File").click()
        box = page.get_by_text("Evaluation folder", exact=True).first.locator("xpath=following::input[1]")
        box.fill(str(folder))
        box.blur()
        wait_for("the folder to reach the server", lambda: app.gui_eval_path.value == str(folder))
        page.get_by_role("button", name="Load evaluation").click()
        wait_for("the evaluation", lambda: app.evaluation is not None)
        page.get_by_role("tab", name="Evaluation").click()
        page.get_by_text("NOT LEARNT").first.wait_for()
        # Edges and keypoints now in the evaluation's colours: green (learnt, small error) on the canvas.
        # Drawn: keypoints and edges in the evaluation's colours; unticking the box redraws them in the
        # PAF legend's (many pixels change), ticking it again brings the evaluation's back.
        time.sleep(2.0)
        page.screenshot(path=str(artifact_path("app_sugar_box_evaluation.png")))
        with_eval = canvas_rgb(page)
        toggle = page.get_by_text("Colour by the evaluation", exact=True).first
        toggle.click()
        wait_for("the legend's colours", lambda: not app.gui_eval_colour.value)
        wait_for("the view redrawn", lambda: (np.abs(canvas_rgb(page) - with_eval).max(axis=2) > 60).sum() > 500)
        toggle.click()
        wait_for("the evaluation's colours again", lambda: app.gui_eval_colour.value)
        wait_for("edge 1 (-0.01) red", lambda: app._drawn_edges[0][4][1] == DEAD_RGB)
    finally:
        close_pages(chromium)  # an open page keeps rendering the scene (a core of software WebGL) for the session
        app.stop()
