"""The authoring app's training foresight, evaluation view, backups and hidden keypoints, in-process (a real
viser server on port 0, no browser; tests/app/test_browser.py drives the same in Chromium)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import REPO, ycb_mesh
from evaluation_factory import write_evaluation
from kppaf_core.objects import keypoint_set as kps

from kppaf_app.evaluation import EvaluationError, load_evaluation
from kppaf_app.server import start

EVENT = SimpleNamespace(client=None, target=None)
SUGAR = REPO / "keypoint_sets" / "ycbv" / "004_sugar_box.json"


def sugar_copy(tmp_path: Path) -> Path:
    """The shipped sugar-box set in tmp_path, its mesh reference made absolute."""
    mesh = ycb_mesh("004_sugar_box")
    data = json.loads(SUGAR.read_text())
    data["mesh"]["file"] = str(mesh)
    path = tmp_path / "sugar.json"
    path.write_text(json.dumps(data, indent=2))
    return path


@pytest.fixture
def sugar(tmp_path):
    path = sugar_copy(tmp_path)
    app = start(ycb_mesh("004_sugar_box"), keypoints=path, port=0)
    assert app.analyses.wait(120), app.analyses.progress
    yield app
    app.stop()


def test_the_foresight_tab_names_the_dead_edges_and_its_remedies_fix_them(sugar):
    app = sugar
    fs = app.foresight()
    assert fs.dead_edges == (1, 3, 5, 7)
    app.sync(force=True)
    assert "Dead unless declared: edge(s) 1, 3, 5, 7" in app.gui_foresight.content
    labels = [b.label for b in app._remedy_buttons]
    assert labels[0].startswith("Declare S1") and labels[-1].startswith("Use the proposed edge graph")
    assert "ADD of a textured object" in app.gui_remedy_text.content
    # The view: a red band and a label on each dead edge.
    assert app._drawn_edges[0][2] == (1, 3, 5, 7)
    # One click: the proposed graph; nothing is dead, and Undo brings the old graph back.
    old = app.state.doc.edges
    app._action(lambda: app._use_edges(fs.proposed_edges))(EVENT)
    assert len(app.state.doc.edges) == 12 and app.foresight().dead_edges == ()
    assert "No dead edge" in app.gui_foresight.content and app._remedy_buttons == []
    app.state.undo()
    assert app.state.doc.edges == old
    # The other click: declare the long-axis half turn; nothing dead, and S1 drawn as declared.
    app._action(lambda: app._declare(0))(EVENT)
    assert app.foresight().dead_edges == () and len(app.state.doc.symmetries) == 1
    assert any("S1 2-fold (declared)" == getattr(h, "text", None) for h in app._drawn_axes[1])


def test_suggestions_are_accepted_one_by_one(sugar):
    app = sugar
    app._action(app._suggest)(EVENT)
    assert [b.label for b in app._accept_buttons] == ["Accept S1", "Accept S2", "Accept S3"]
    app._action(lambda: app._accept_one(1))(EVENT)
    (sym,) = app.state.doc.symmetries
    assert "2-fold" in sym.label() and "accepted S2" in app.messages[-1]


def _evaluation(folder: Path, *, diagnostics: bool = True) -> Path:
    return write_evaluation(folder, diagnostics=diagnostics)


def test_an_evaluation_colours_keypoints_and_edges_and_marks_moved_keypoints(sugar, tmp_path):
    app = sugar
    app.gui_eval_path.value = str(_evaluation(tmp_path / "eval"))
    app._action(lambda: app._load_evaluation(Path(app.gui_eval_path.value)))(EVENT)
    assert "PAF support of 12 edges" in app.messages[-1] and "2D errors of 8 keypoints" in app.messages[-1]
    content = app.gui_evaluation.content
    assert "| 1 | kp7-kp3 | -0.01 | NOT LEARNT |" in content and "| 0 | kp1-kp7 | 0.30 | learnt |" in content
    assert "| 3 | kp3 | 30.0 |  |" in content and "| 2 | kp2 | - |  |" in content
    doc = app.state.doc
    drawn = {i: app._drawn[k.uid] for i, k in enumerate(doc.keypoints)}
    assert drawn[0]["colour"] == (60, 180, 75) and drawn[3]["colour"] == (230, 25, 75)  # 2 px green, 30 px red
    assert drawn[2]["colour"] == (150, 150, 150) and drawn[3]["name"] == "kp3: 30.0 px"
    # Edges by their support: the dead ones red, the learnt ones green, the unscored one grey.
    colours = app._drawn_edges[0][4]
    assert colours[1] == (230, 25, 75) and colours[0] == (60, 180, 75) and colours[11] == (150, 150, 150)
    # A keypoint moved after loading: "changed since the evaluation", in the view and the table.
    kp = doc.keypoints[3]
    app.state.move_keypoint(kp.uid, np.add(kp.xyz, [0.0, 0.0, 2.0]))
    assert app._drawn[kp.uid]["name"] == "kp3: 30.0 px, changed since the evaluation"
    assert "| 3 | kp3 | 30.0 | changed since the evaluation |" in app.gui_evaluation.content
    # Off: the PAF legend's colours again.
    app.gui_eval_colour.value = False
    app.sync(force=True)
    assert app._drawn[doc.keypoints[0].uid]["colour"] != (60, 180, 75)


def test_an_evaluation_without_per_keypoint_errors_still_shows_the_edges(tmp_path):
    folder = _evaluation(tmp_path / "old", diagnostics=False)
    ev = load_evaluation(folder, obj_id=3, n_keypoints=8)
    assert ev.keypoint_err_px is None and len(ev.edge_support) == 12 and ev.support(3, 7) == -0.01
    assert any("no per-keypoint errors" in n for n in ev.notes)
    # Another object's evaluation, or a set without an id facing two objects: said, not guessed.
    assert load_evaluation(folder, obj_id=5, n_keypoints=8).edge_support == {}
    ev = load_evaluation(folder, obj_id=None, n_keypoints=8)
    assert ev.obj_id == 3 and any("shows object 3" in n for n in ev.notes)


def test_a_malformed_evaluation_is_refused_naming_the_file_and_field(tmp_path):
    folder = _evaluation(tmp_path / "bad")
    results = json.loads((folder / "results.json").read_text())
    results["diagnostics"]["3"]["keypoint_median_err_px"][2] = "far"
    (folder / "results.json").write_text(json.dumps(results))
    with pytest.raises(EvaluationError, match=r"results\.json: diagnostics\.3\.keypoint_median_err_px\[2\]"):
        load_evaluation(folder, obj_id=3, n_keypoints=8)
    (folder / "edges.json").write_text("{")
    with pytest.raises(EvaluationError, match=r"edges\.json: not valid JSON"):
        load_evaluation(folder, obj_id=3, n_keypoints=8)
    with pytest.raises(EvaluationError, match="neither edges.json"):
        load_evaluation(tmp_path, obj_id=3, n_keypoints=8)


def test_kppaf_author_refuses_a_malformed_evaluation(tmp_path):
    import subprocess
    import sys

    folder = _evaluation(tmp_path / "bad")
    (folder / "edges.json").write_text('{"objects": 3}')
    r = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "author", str(ycb_mesh("004_sugar_box")),
                        "--keypoints", str(sugar_copy(tmp_path)), "--port", "0", "--evaluation", str(folder)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "edges.json: objects: expected a list" in r.stderr and "Traceback" not in r.stderr


def test_the_backup_is_the_file_before_the_session_not_the_last_autosave(tmp_path):
    path = sugar_copy(tmp_path)
    original = path.read_text()
    app = start(ycb_mesh("004_sugar_box"), keypoints=path, port=0, autosave_delay_s=0.0, background=False)
    try:
        bak = kps.backup_path(path)
        for dz in (1.0, 2.0, 3.0):  # three autosaves
            kp = app.state.doc.keypoints[0]
            app.state.move_keypoint(kp.uid, np.add(kp.xyz, [0.0, 0.0, dz]))
            app.autosaver.flush()
        assert app.autosaver.saves == 3 and bak.read_text() == original
        app.gui_path.value = str(path)
        app._action(app._save)(EVENT)
        assert "as it was before this session" in app.messages[-1]
        assert bak.read_text() == original and path.read_text() != original
    finally:
        app.stop()


def test_hidden_keypoints_from_the_camera_are_dimmed_and_their_labels_hidden(sugar):
    app = sugar
    d = app.diameter
    T = app.T_world_obj()
    doc = app.state.doc
    xyz_world = doc.xyz() @ T[:3, :3].T + T[:3, 3]
    # A camera far out along +y (world) sees the keypoints on that side; the others are behind the box.
    eye = np.array([0.0, 3.0 * d, 0.0])
    app._camera_moved(eye)
    hidden = {doc.index_of(u) for u in app._hidden}
    assert hidden and len(hidden) < len(doc.keypoints)
    near = int(np.argmax(xyz_world[:, 1]))
    assert near not in hidden
    for i, k in enumerate(doc.keypoints):
        drawn = app._drawn[k.uid]
        assert drawn["visible"] == (i not in hidden)  # "hide their labels", the default
    app.gui_hidden.value = "dim, labels greyed"
    app.sync(force=True)
    i = next(iter(hidden))
    assert app._drawn[doc.keypoints[i].uid]["name"] == f"({doc.keypoints[i].name}, hidden)"
    assert app._drawn[doc.keypoints[i].uid]["visible"]
