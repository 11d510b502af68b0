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

from kppaf_app.server import start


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
        app.stop()
