from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from dataset_factory import cube_corners_set
from kppaf_core.objects import keypoint_set as kps

REPO = Path(__file__).resolve().parents[2]


def problems_of(data: dict) -> list[str]:
    ks, problems = kps.validate_data(data)
    assert (ks is None) == bool(problems)
    return problems


def test_valid_set_and_arrays():
    ks, problems = kps.validate_data(cube_corners_set())
    assert problems == []
    assert ks.xyz().shape == (8, 3) and ks.xyz().dtype == np.float64
    assert ks.edge_array().shape == (12, 2)
    assert ks.discrete_symmetries().shape == (0, 4, 4)
    assert ks.names()[0] == "c0"


def test_models_are_frozen():
    ks = kps.KeypointSet.model_validate(cube_corners_set())
    with pytest.raises(Exception):
        ks.edges = []  # type: ignore[misc]


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (lambda d: d["edges"].__setitem__(3, [3, 9]), "edges[3][1]: keypoint index 9 out of range (8 keypoints)"),
        (lambda d: d["edges"].__setitem__(2, [2, 2]), "edges[2]: self-loop on keypoint 2"),
        (lambda d: d["edges"].append([1, 0]), "edges[12]: duplicate of edges[0] (1-0)"),
        (lambda d: d["keypoints"][5].__setitem__("name", "c1"), "keypoints[5].name: duplicate name 'c1'"),
        (lambda d: d.__setitem__("bogus", 1), "bogus: Extra inputs are not permitted"),
        (lambda d: d["keypoints"][0].__setitem__("colour", "red"), "keypoints[0].colour: Extra inputs"),
        (lambda d: d.__setitem__("schema_version", 2), "schema_version: Input should be 1"),
        (lambda d: d["keypoints"][2].__setitem__("xyz", [1, 2]), "keypoints[2].xyz[2]: Field required"),
        (lambda d: d["keypoints"][2].__setitem__("name", ""), "keypoints[2].name: String should have at least 1"),
        (lambda d: d["mesh"].__setitem__("units", "cm"), "mesh.units: Input should be 'mm' or 'm'"),
        (lambda d: d["mesh"].__setitem__("sha256", "abc"), "mesh.sha256: String should match pattern"),
        (lambda d: d["object"].__setitem__("obj_id", 0), "object.obj_id: Input should be greater than or equal to 1"),
        (lambda d: d.__setitem__("symmetries_discrete", [[1.0] * 9]), "symmetries_discrete[0]: expected 16 numbers"),
        (
            lambda d: d.__setitem__("symmetries_discrete", [[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]),
            "symmetries_discrete[0]: the 3x3 block is not a rotation",
        ),
        (
            lambda d: d.__setitem__("symmetries_continuous", [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]),
            "symmetries_continuous[0].axis: axis must not be the zero vector",
        ),
        (
            lambda d: d["keypoints"][1].update(face=3, barycentric=[0.5, 0.6, 0.1]),
            "keypoints[1].barycentric: barycentric coordinates must sum to 1",
        ),
        (lambda d: d["keypoints"][1].update(face=3), "keypoints[1]: face and barycentric must be given together"),
        (lambda d: d.__setitem__("keypoints", d["keypoints"][:3]), "keypoints: List should have at least 4 items"),
        (lambda d: d.__setitem__("edges", [[0, 1], [2, 3], [4, 5], [6, 7], [1, 2], [5, 6]]),
         "edges: the edge graph is not connected; 2 components: {0, 1, 2, 3}, {4, 5, 6, 7}"),
        (lambda d: d["provenance"].__setitem__("method", "magic"), "provenance.method: Input should be 'manual' or 'fps'"),
        (lambda d: d["keypoints"][0].__setitem__("xyz", [float("nan"), 0, 0]), "keypoints[0].xyz[0]: Input should be a finite number"),
    ],
)
def test_each_rejection_names_its_json_path(mutate, expected):
    data = cube_corners_set()
    mutate(data)
    problems = problems_of(data)
    assert any(p.startswith(expected) for p in problems), problems


def test_every_problem_is_reported_at_once():
    data = cube_corners_set()
    data["edges"][3] = [3, 9]
    data["edges"][5] = [5, 5]
    data["keypoints"][2]["xyz"] = [1, 2]
    data["extra"] = True
    problems = problems_of(data)
    assert len(problems) == 4, problems


def test_other_counts_are_allowed():
    data = cube_corners_set()
    data["keypoints"] = data["keypoints"][:5]
    data["edges"] = [[0, 1], [1, 2], [2, 3], [3, 4]]
    assert problems_of(data) == []


def test_loads_reports_bad_json_with_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(kps.KeypointSetError, match=r"bad\.json: not valid JSON"):
        kps.load(bad)
    with pytest.raises(kps.KeypointSetError, match="file not found"):
        kps.load(tmp_path / "missing.json")


def test_save_is_atomic_and_keeps_a_backup(tmp_path):
    path = tmp_path / "set.json"
    first = kps.KeypointSet.model_validate(cube_corners_set())
    kps.save(first, path)
    assert not kps.backup_path(path).exists()
    assert kps.load(path).xyz().tolist() == first.xyz().tolist()
    second = first.replace(object={"name": "cube2", "obj_id": 1})
    kps.save(second, path)
    assert kps.load(path).object.name == "cube2"
    assert kps.load(kps.backup_path(path)).object.name == "cube"
    # Nothing but the file and its backup: no temporary left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set.json", "set.json.bak"]
    # Saving updates the modified time, not the created time.
    assert kps.load(path).provenance.created == first.provenance.created


def test_failed_save_loses_nothing(tmp_path, monkeypatch):
    path = tmp_path / "set.json"
    ks = kps.KeypointSet.model_validate(cube_corners_set())
    kps.save(ks, path)
    before = path.read_bytes()

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        kps.save(ks.replace(object={"name": "other"}), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["set.json"]


def test_drafts_save_like_sets_and_load_back_with_their_problems(tmp_path):
    # An editor's autosave: an incomplete set is written as save writes (atomic, .bak kept), refused by load,
    # read back by load_draft with what is missing; a valid one is written by save itself.
    path = tmp_path / "draft.json"
    data = cube_corners_set()
    data["keypoints"] = data["keypoints"][:2]
    data["edges"] = [[0, 1]]
    written, problems = kps.save_draft(data, path)
    assert written == path and any("at least 4" in p for p in problems)
    assert not kps.backup_path(path).exists()
    with pytest.raises(kps.KeypointSetError, match="at least 4"):
        kps.load(path)
    back, again = kps.load_draft(path)
    assert [k["name"] for k in back["keypoints"]] == ["c0", "c1"] and again == problems
    full = cube_corners_set()
    assert kps.save_draft(full, path) == (path, [])
    saved = kps.load(path)
    assert saved == kps.KeypointSet.model_validate(full)  # as given: a draft's save does not touch the time
    assert kps.load_draft(kps.backup_path(path))[0]["keypoints"] == back["keypoints"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["draft.json", "draft.json.bak"]


def test_load_draft_refuses_what_is_not_even_a_draft(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema_version": 1, "keypoints": [{"name": "a", "xyz": [1, 2]}]}')
    with pytest.raises(kps.KeypointSetError) as err:
        kps.load_draft(bad)
    assert str(bad) in str(err.value) and "keypoints[0].xyz" in str(err.value)
    bad.write_text("{ not json")
    with pytest.raises(kps.KeypointSetError, match=r"bad\.json: not valid JSON"):
        kps.load_draft(bad)
    with pytest.raises(kps.KeypointSetError, match="file not found"):
        kps.load_draft(tmp_path / "missing.json")
    data = cube_corners_set()
    data["keypoints"], data["edges"] = data["keypoints"][:2], [[0, 5]]  # an edge to no keypoint: malformed
    bad.write_text(json.dumps(data))
    with pytest.raises(kps.KeypointSetError, match=r"edges\[0\]\[1\]: keypoint index 5 out of range"):
        kps.load_draft(bad)


def test_replace_validates():
    ks = kps.KeypointSet.model_validate(cube_corners_set())
    with pytest.raises(Exception, match="out of range"):
        ks.replace(edges=[[0, 1], [1, 2], [2, 3], [3, 99]])


def test_schema_file_is_in_sync_with_models():
    path = REPO / "keypoint_sets" / "schema.json"
    assert path.read_text() == kps.schema_text(), "run `kppaf schema` to regenerate keypoint_sets/schema.json"


def test_schema_describes_the_format():
    schema = kps.json_schema()
    assert schema["additionalProperties"] is False
    assert set(schema["required"]) >= {"object", "mesh", "keypoints", "edges", "provenance"}


def test_every_shipped_keypoint_set_validates():
    files = sorted((REPO / "keypoint_sets").glob("*.json"))
    files = [f for f in files if f.name != "schema.json"]
    assert files, "keypoint_sets/ should ship keypoint sets"
    from kppaf_core.objects.mesh import keypoint_problems, load_mesh

    for f in files:
        ks = kps.load(f)
        loaded = load_mesh(f.parent / ks.mesh.file, ks.mesh.units)
        assert keypoint_problems(ks, loaded) == [], f


def test_ring_edges_gives_the_papers_graph():
    data = cube_corners_set()
    ks = kps.KeypointSet.model_validate(data)
    edges = kps.ring_edges(ks.xyz(), np.array([0.0, 0.0, 1.0]))
    assert len(edges) == 12
    assert kps.graph_problems(ks.names(), edges) == []
    assert {tuple(sorted(e)) for e in edges} == {tuple(sorted(e)) for e in data["edges"]}


@pytest.mark.parametrize("k", [4, 5, 6, 7, 9, 12])
def test_ring_edges_is_connected_and_simple_for_any_count(k):
    rng = np.random.default_rng(k)
    xyz = rng.normal(size=(k, 3)) * [30, 30, 80]
    edges = kps.ring_edges(xyz, kps.principal_axis(xyz))
    assert kps.graph_problems([f"k{i}" for i in range(k)], edges) == []


def test_json_path():
    assert kps.json_path(("edges", 3, 1)) == "edges[3][1]"
    assert kps.json_path(("keypoints", 2, "xyz")) == "keypoints[2].xyz"
    assert kps.json_path(()) == "(root)"


def test_atomic_writes_keep_the_replaced_files_mode_and_honour_the_umask(tmp_path):
    import os
    import stat

    from kppaf_core.atomic import _UMASK, atomic_write_text

    new = tmp_path / "new.json"
    atomic_write_text(new, "{}")
    assert stat.S_IMODE(new.stat().st_mode) == 0o666 & ~_UMASK  # as open() would, not mkstemp's 0600
    os.chmod(new, 0o640)
    atomic_write_text(new, "{}\n")
    assert stat.S_IMODE(new.stat().st_mode) == 0o640 and new.read_text() == "{}\n"


@pytest.mark.parametrize("edge, problem", [
    ([True, 1], "edges[0][0]: Input should be a valid integer"),
    ([0, False], "edges[0][1]: Input should be a valid integer"),
    ([0.0, 1], "edges[0][0]: Input should be a valid integer"),
])
def test_an_edge_holding_a_boolean_is_named_as_the_problem(edge, problem):
    """JSON true is not keypoint 1: validate said "INVALID, 0 problem(s)" for it."""
    data = cube_corners_set()
    data["edges"][0] = edge
    ks, problems = kps.validate_data(data)
    assert ks is None and problem in problems, problems


def test_limits_one_number_each_for_keypoints_edges_and_coordinates():
    """fps -k 100000 reached 19.7 GB before a traceback, 1e300 mm coordinates were accepted and exported:
    counts and coordinates beyond the project's limits are refused, naming the field."""
    from kppaf_core.config import MAX_COORD_MM, MAX_KEYPOINTS, ModelConfig

    data = cube_corners_set()
    data["keypoints"][3]["xyz"] = [1e300, 0.0, 0.0]
    ks, problems = kps.validate_data(data)
    assert ks is None and any(p.startswith("keypoints[3].xyz[0]:") and "less than or equal" in p for p in problems)
    data = cube_corners_set()
    data["keypoints"][0]["xyz"] = [MAX_COORD_MM, 0.0, 0.0]  # at the limit: not refused for its size
    assert not any(p.startswith("keypoints[0].xyz") for p in kps.validate_data(data)[1])
    data = cube_corners_set()
    data["keypoints"] = data["keypoints"] * (MAX_KEYPOINTS // 8 + 1)
    _, problems = kps.validate_data(data)
    assert any(p.startswith("keypoints:") and f"at most {MAX_KEYPOINTS}" in p for p in problems), problems
    with pytest.raises(ValueError, match=f"model.num_keypoints {MAX_KEYPOINTS + 1}"):
        ModelConfig(num_keypoints=MAX_KEYPOINTS + 1)
    with pytest.raises(ValueError, match="data.input_hw"):
        from kppaf_core.config import DataConfig

        DataConfig(input_hw=(100_000, 320))


def test_fps_refuses_keypoint_counts_over_the_limit():
    from kppaf_core.objects.fps import fps_keypoint_set
    from kppaf_core.objects.mesh import load_mesh

    with pytest.raises(ValueError, match=r"k should be in \[4, 1024\]"):
        fps_keypoint_set(load_mesh(REPO / "keypoint_sets" / "meshes" / "box" / "box.obj"), 100_000)
