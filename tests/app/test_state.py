"""The authoring app's editing state (``app/state.py``) and its files (``app/persist.py``), without viser."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import trimesh

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.mesh import LoadedMesh, keypoint_problems, load_mesh

from kppaf_app import persist
from kppaf_app.state import (AuthoringState, EditError, Provenance, Symmetry, continuous_symmetry,
                             discrete_symmetry, symmetry_keypoint_problems)

CUBE = [(x, y, z) for z in (-50.0, 50.0) for x, y in ((50.0, 50.0), (-50.0, 50.0), (-50.0, -50.0), (50.0, -50.0))]


def cube_state(n: int = 8) -> tuple[AuthoringState, list[int]]:
    st = AuthoringState(object_name="cube")
    return st, [st.add_keypoint(p) for p in CUBE[:n]]


@pytest.fixture
def cube_mesh(tmp_path) -> LoadedMesh:
    path = tmp_path / "cube.ply"
    trimesh.creation.box(extents=(100.0, 100.0, 100.0)).export(path)
    return load_mesh(path, "mm")


# -- keypoints ------------------------------------------------------------------------------------------


def test_add_names_selects_and_bumps_revision():
    st = AuthoringState(object_name="cube")
    r0 = st.revision
    a = st.add_keypoint((1, 2, 3), face=4, barycentric=(0.2, 0.3, 0.5))
    b = st.add_keypoint((4, 5, 6))
    assert st.revision > r0
    assert st.doc.names() == ["kp0", "kp1"]
    assert st.selected == b
    kp = st.doc.keypoint(a)
    assert kp.xyz == (1.0, 2.0, 3.0) and kp.face == 4 and kp.barycentric == (0.2, 0.3, 0.5)
    np.testing.assert_array_equal(st.doc.xyz(), [[1, 2, 3], [4, 5, 6]])


def test_fresh_names_fill_gaps_and_names_must_be_unique():
    st, uids = cube_state(3)
    st.delete_keypoint(uids[1])
    assert st.add_keypoint((0, 0, 0)) and st.doc.names() == ["kp0", "kp2", "kp1"]
    with pytest.raises(EditError, match="already exists"):
        st.rename_keypoint(uids[0], "kp2")
    with pytest.raises(EditError, match="must not be empty"):
        st.rename_keypoint(uids[0], "  ")
    with pytest.raises(EditError, match="face and barycentric"):
        st.add_keypoint((0, 0, 0), face=1)
    with pytest.raises(EditError, match="3 finite numbers"):
        st.add_keypoint((0, np.nan, 0))
    st.rename_keypoint(uids[0], " top ")
    assert st.doc.keypoint(uids[0]).name == "top"


def test_move_and_delete_take_their_edges():
    st, (a, b, c, d, *_) = cube_state()
    st.add_edge(a, b)
    st.add_edge(b, c)
    st.move_keypoint(b, (7, 8, 9), face=1, barycentric=(1, 0, 0))
    assert st.doc.keypoint(b).xyz == (7.0, 8.0, 9.0) and st.doc.keypoint(b).face == 1
    st.delete_keypoint(b)
    assert st.doc.edges == ()
    assert len(st.doc.keypoints) == 7
    with pytest.raises(EditError, match="no keypoint"):
        st.move_keypoint(b, (0, 0, 0))


def test_reorder_keeps_edges_on_the_same_keypoints():
    st, uids = cube_state(4)
    st.add_edge(uids[0], uids[3])
    st.reorder_keypoint(uids[3], 0)
    assert st.doc.names() == ["kp3", "kp0", "kp1", "kp2"]
    assert st.doc.edge_indices() == [(1, 0)]  # still kp0 -> kp3
    st.reorder_keypoint(uids[3], 99)  # clipped to the end
    assert st.doc.names()[-1] == "kp3"


def test_replace_and_fill_keypoints():
    st, uids = cube_state(2)
    st.add_edge(uids[0], uids[1])
    new = st.replace_keypoints(np.array(CUBE[2:5]), None, None, keep_existing=True)
    assert len(st.doc.keypoints) == 5 and len(st.doc.edges) == 1 and len(new) == 3
    st.replace_keypoints(np.array(CUBE), np.arange(8), np.full((8, 3), 1 / 3),
                         provenance=Provenance("fps", 3, "mean", 1000))
    assert len(st.doc.keypoints) == 8 and st.doc.edges == ()
    assert st.doc.provenance == Provenance("fps", 3, "mean", 1000)
    assert st.doc.names() == [f"kp{i}" for i in range(8)]
    st.undo()
    assert len(st.doc.keypoints) == 5  # one undo step for the whole replacement


# -- edges ----------------------------------------------------------------------------------------------


def test_edges_duplicates_self_loops_and_toggling():
    st, (a, b, c, *_) = cube_state()
    st.add_edge(a, b)
    with pytest.raises(EditError, match="duplicate edge: kp1-kp0 already exists"):
        st.add_edge(b, a)
    with pytest.raises(EditError, match="two different keypoints"):
        st.add_edge(c, c)
    assert st.toggle_edge(b, c) is True
    assert st.toggle_edge(c, b) is False
    assert st.doc.edge_indices() == [(0, 1)]
    with pytest.raises(EditError, match="no edge"):
        st.remove_edge(b, c)
    with pytest.raises(EditError, match="duplicate or self edge"):
        st.set_edges([(a, b), (b, a)])


def test_pick_for_edge_needs_two_picks_and_toggles():
    st, (a, b, *_) = cube_state()
    assert "pick a second" in st.pick_for_edge(a)
    assert st.snapshot().edge_anchor == a
    assert st.pick_for_edge(b) == "edge kp0-kp1 added"
    assert st.snapshot().edge_anchor is None
    st.pick_for_edge(b)
    assert st.pick_for_edge(a) == "edge kp1-kp0 removed"
    assert st.doc.edges == ()
    st.pick_for_edge(a)
    assert st.pick_for_edge(a) == "edge pick cancelled"


def test_default_graph_is_the_papers_12_edges_and_connected():
    st, _ = cube_state()
    assert st.apply_default_edges((0, 0, 1)) == 12
    edges = st.doc.edge_indices()
    assert len({frozenset(e) for e in edges}) == 12
    assert kps.graph_problems(st.doc.names(), edges) == []
    z = st.doc.xyz()[:, 2]
    verticals = [e for e in edges if z[e[0]] != z[e[1]]]
    assert len(verticals) == 4  # upper polygon 4, lower polygon 4, verticals 4


def test_problems_report_disconnected_graph_and_too_few_keypoints():
    st, (a, b, c, d, *_) = cube_state(4)
    problems = st.problems()
    assert any("not connected" in p for p in problems)
    st.set_edges([(a, b), (b, c), (c, d)])
    assert st.problems() == []
    st.delete_keypoint(d)
    assert any("at least 4 keypoints" in p for p in st.problems())


# -- symmetries -----------------------------------------------------------------------------------------


def test_symmetry_check_tells_fine_permuted_and_broken_apart():
    names = [f"kp{i}" for i in range(8)]
    cube = np.array(CUBE)
    on_axis = np.array([[0, 0, -50.0], [0, 0, 50.0]])
    z4 = discrete_symmetry((0, 0, 1), 4)
    # Keypoints on the axis are mapped onto themselves: nothing to say.
    assert symmetry_keypoint_problems(on_axis, names, [z4, continuous_symmetry((0, 0, 2))], tol_mm=1.0) == []
    # The cube's corners trade places under the 4-fold axis.
    (msg,) = symmetry_keypoint_problems(cube, names, [z4], tol_mm=1.0)
    assert "only up to a permutation" in msg and "kp0->kp1" in msg
    # Under a continuous axis, corners land nowhere near a keypoint.
    (msg,) = symmetry_keypoint_problems(cube, names, [continuous_symmetry((0, 0, 1))], tol_mm=1.0)
    assert "does not map the keypoint set onto itself" in msg
    # One corner moved off the grid breaks the 4-fold symmetry.
    moved = cube.copy()
    moved[0] += (5.0, 0, 0)
    (msg,) = symmetry_keypoint_problems(moved, names, [z4], tol_mm=1.0)
    assert "does not map" in msg and "5.0 mm" in msg


def test_symmetries_add_remove_and_warn_through_problems():
    st, _ = cube_state()
    st.set_edges([])
    st.apply_default_edges((0, 0, 1))
    s = discrete_symmetry((0, 0, 1), 4, (0, 0, 0))
    st.add_symmetry(s)
    with pytest.raises(EditError, match="already listed"):
        st.add_symmetry(s)
    with pytest.raises(EditError, match="n should be an integer >= 2"):
        discrete_symmetry((0, 0, 1), 1)
    with pytest.raises(EditError, match="zero vector"):
        continuous_symmetry((0, 0, 0))
    assert any("permutation" in p for p in st.problems())
    assert st.doc.discrete_transforms().shape == (3, 4, 4)
    st.remove_symmetry(0)
    assert st.doc.symmetries == () and st.problems() == []
    with pytest.raises(EditError, match="no symmetry 0"):
        st.remove_symmetry(0)


# -- undo, redo, selection, listeners -------------------------------------------------------------------


def test_undo_redo_walks_the_history_and_a_new_edit_clears_redo():
    st = AuthoringState()
    a = st.add_keypoint((0, 0, 0))
    st.move_keypoint(a, (1, 0, 0))
    st.rename_keypoint(a, "tip")
    assert st.undo() and st.doc.keypoint(a).name == "kp0"
    assert st.undo() and st.doc.keypoint(a).xyz == (0.0, 0.0, 0.0)
    assert st.redo() and st.doc.keypoint(a).xyz == (1.0, 0.0, 0.0)
    st.move_keypoint(a, (2, 0, 0))
    assert not st.redo()
    assert st.undo() and st.undo() and st.undo()
    assert st.doc.keypoints == () and not st.undo()
    assert st.selected is None  # the selected keypoint was undone away


def test_a_drag_is_one_undo_step():
    st = AuthoringState()
    a = st.add_keypoint((0, 0, 0))
    for x in range(1, 20):
        st.move_keypoint(a, (x, 0, 0), coalesce="drag-1")
    st.end_gesture()
    st.move_keypoint(a, (100, 0, 0), coalesce="drag-1")  # a new gesture after end_gesture
    st.undo()
    assert st.doc.keypoint(a).xyz == (19.0, 0.0, 0.0)
    st.undo()
    assert st.doc.keypoint(a).xyz == (0.0, 0.0, 0.0)


def test_selection_is_not_undone_and_listeners_hear_every_change():
    st = AuthoringState()
    heard = []
    unsubscribe = st.subscribe(heard.append)
    a = st.add_keypoint((0, 0, 0))
    st.select(None)
    st.select(a)
    assert heard == sorted(heard) and len(heard) == 3 and heard[-1] == st.revision
    st.undo()
    assert st.doc.keypoints == ()
    unsubscribe()
    st.redo()
    assert len(heard) == 4
    with pytest.raises(EditError):
        st.select(12345)


def test_a_failing_edit_changes_nothing():
    st, (a, b, *_) = cube_state()
    st.add_edge(a, b)
    rev, doc = st.revision, st.doc
    with pytest.raises(EditError):
        st.add_edge(b, a)
    assert st.revision == rev and st.doc is doc


def test_concurrent_edits_from_many_threads_do_not_corrupt_the_state():
    st = AuthoringState()
    base = [st.add_keypoint((float(i), 0.0, 0.0)) for i in range(8)]
    errors = []

    def worker(t: int) -> None:
        try:
            for i in range(50):
                uid = st.add_keypoint((t * 1000.0 + i, 1.0, 0.0))
                st.move_keypoint(uid, (t * 1000.0 + i, 2.0, 0.0))
                try:
                    st.toggle_edge(base[i % 8], uid)
                except EditError:
                    pass
                if i % 5 == 0:
                    st.delete_keypoint(uid)
        except Exception as err:  # pragma: no cover - reported below
            errors.append(err)

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(6)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    doc = st.doc
    assert len(doc.keypoints) == 8 + 6 * 40
    assert len(set(doc.names())) == len(doc.keypoints)
    uids = {k.uid for k in doc.keypoints}
    assert all(a in uids and b in uids for a, b in doc.edges)
    assert all(k.xyz[1] == 2.0 for k in doc.keypoints[8:])
    assert len({frozenset(e) for e in doc.edges}) == len(doc.edges)


# -- files ----------------------------------------------------------------------------------------------


def test_save_validates_writes_atomically_and_keeps_the_previous_version(tmp_path, cube_mesh):
    st, _ = cube_state(3)
    out = tmp_path / "sets" / "cube.json"
    with pytest.raises(kps.KeypointSetError, match="at least 4 items") as err:
        persist.save_validated(st, out, cube_mesh)
    assert str(out) in str(err.value) and not out.exists()
    st.add_keypoint(CUBE[3])
    st.apply_default_edges((0, 0, 1))
    st.add_symmetry(discrete_symmetry((0, 0, 1), 2))
    st.set_object(obj_id=7)
    persist.save_validated(st, out, cube_mesh)
    first = out.read_text()
    ks = kps.load(out)
    assert ks.mesh.file == "../cube.ply" and ks.mesh.sha256 == cube_mesh.sha256 and ks.mesh.units == "mm"
    assert ks.object == kps.ObjectInfo(name="cube", obj_id=7)
    assert len(ks.keypoints) == 4 and len(ks.symmetries_discrete) == 1
    st.rename_keypoint(st.doc.keypoints[0].uid, "first")
    persist.save_validated(st, out, cube_mesh)
    assert kps.backup_path(out).read_text() == first
    assert kps.load(out).keypoints[0].name == "first"
    assert not list(out.parent.glob(".*.tmp"))


def test_saved_set_loads_back_into_the_same_document(tmp_path, cube_mesh):
    st, _ = cube_state()
    st.apply_default_edges((0, 0, 1))
    st.add_symmetry(discrete_symmetry((0, 0, 1), 4))
    st.add_symmetry(continuous_symmetry((0, 0, 1), (1, 2, 3)))
    path = persist.save_validated(st, tmp_path / "cube.json", cube_mesh)
    back = AuthoringState()
    back.load(persist.load_validated(path))
    assert back.doc.names() == st.doc.names()
    np.testing.assert_allclose(back.doc.xyz(), st.doc.xyz())
    assert back.doc.edge_indices() == st.doc.edge_indices()
    # The 3 matrices of the 4-fold axis come back as one 4-fold axis.
    kinds = [(s.kind, s.n) for s in back.doc.symmetries]
    assert kinds == [("discrete", 4), ("continuous", 0)]
    np.testing.assert_allclose(back.doc.discrete_transforms(), st.doc.discrete_transforms(), atol=1e-6)
    assert back.doc.symmetries[1].offset == (1.0, 2.0, 3.0)


def test_loading_a_bad_file_names_the_file_and_the_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema_version": 1, "keypoints": [{"name": "a", "xyz": [1, 2]}]}))
    with pytest.raises(kps.KeypointSetError) as err:
        persist.load_draft(bad)
    assert str(bad) in str(err.value) and "keypoints[0].xyz" in str(err.value)
    bad.write_text("{not json")
    with pytest.raises(kps.KeypointSetError, match="not valid JSON"):
        persist.load_draft(bad)
    with pytest.raises(kps.KeypointSetError, match="file not found"):
        persist.load_draft(tmp_path / "missing.json")


def test_draft_with_too_few_keypoints_saves_and_loads_with_its_problems(tmp_path, cube_mesh):
    st, (a, b) = cube_state(2)
    path, problems = persist.save_draft(st, tmp_path / "draft.json", cube_mesh)
    assert any("at least 4 items" in p for p in problems)
    with pytest.raises(kps.KeypointSetError):
        kps.load(path)  # not a valid set yet, and validate says why
    data, problems = persist.load_draft(path)
    assert len(data["keypoints"]) == 2 and problems
    back = AuthoringState()
    back.load(data)
    assert back.doc.names() == ["kp0", "kp1"]


def test_autosave_writes_every_edit_within_a_second(tmp_path, cube_mesh):
    st = AuthoringState(object_name="cube")
    path = tmp_path / "new" / "auto.json"
    saver = persist.Autosaver(st, path, cube_mesh, delay_s=0.25)
    try:
        uids = []
        for i, p in enumerate(CUBE[:5]):
            uids.append(st.add_keypoint(p))
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                if path.exists() and len(json.loads(path.read_text())["keypoints"]) == i + 1:
                    break
                time.sleep(0.02)
            else:
                pytest.fail(f"edit {i} did not reach {path} within 1 s")
        saves = saver.saves
        st.select(uids[0])  # selection is not an edit
        time.sleep(0.5)
        assert saver.saves == saves
        st.apply_default_edges((0, 0, 1))
    finally:
        saver.close()  # a closing server writes what is pending
    ks = kps.load(path)
    assert len(ks.keypoints) == 5 and len(ks.edges) > 0 and saver.last_problems == []
    assert keypoint_problems(ks, cube_mesh) == []
    assert kps.backup_path(path).exists()


def test_autosave_after_loading_writes_nothing_until_an_edit(tmp_path, cube_mesh):
    st, _ = cube_state()
    st.apply_default_edges((0, 0, 1))
    path = persist.save_validated(st, tmp_path / "cube.json", cube_mesh)
    before = path.read_bytes()
    saver = persist.Autosaver(st, path, cube_mesh, delay_s=0.05, saved=True)
    time.sleep(0.2)
    saver.flush()
    assert path.read_bytes() == before and saver.saves == 0
    st.rename_keypoint(st.doc.keypoints[0].uid, "renamed")
    saver.close()
    assert kps.load(path).keypoints[0].name == "renamed"
    with pytest.raises(ValueError, match="within a second"):
        persist.Autosaver(st, path, cube_mesh, delay_s=2.0)


def test_export_writes_bop_symmetries_and_coco_skeleton(tmp_path, cube_mesh):
    st, _ = cube_state()
    st.apply_default_edges((0, 0, 1))
    st.add_symmetry(discrete_symmetry((0, 0, 1), 2))
    with pytest.raises(ValueError, match="BOP object id"):
        persist.export_files(st, cube_mesh, tmp_path, "cube")
    st.set_object(obj_id=3)
    bop, coco = persist.export_files(st, cube_mesh, tmp_path, "cube")
    entry = json.loads(bop.read_text())["3"]
    assert len(entry["symmetries_discrete"]) == 1 and entry["diameter"] == pytest.approx(100 * np.sqrt(3))
    T = np.array(entry["symmetries_discrete"][0]).reshape(4, 4)
    np.testing.assert_allclose(T[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-9)
    cat = json.loads(coco.read_text())
    assert cat["keypoints"] == st.doc.names() and len(cat["skeleton"]) == 12
    assert min(min(e) for e in cat["skeleton"]) == 1  # COCO is 1-based


def test_symmetry_entries_describe_themselves():
    assert discrete_symmetry((0, 0, 2), 3).label().startswith("3-fold about [+0.000 +0.000 +1.000]")
    assert Symmetry("matrix", matrix=tuple(np.eye(4).ravel())).label().startswith("matrix: rotation by 0.0 deg")
    assert continuous_symmetry((1, 0, 0)).check_transforms().shape == (11, 4, 4)
