from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from dataset_factory import cube_corners_set

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.export import FORMATS, edges_from_coco, export, write_export


@pytest.fixture
def cube():
    data = cube_corners_set()
    data["symmetries_discrete"] = [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]
    data["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    ks = kps.KeypointSet.model_validate(data)
    return ks, trimesh.creation.box(extents=(100.0, 100.0, 100.0)).vertices


def test_coco_round_trip(cube):
    ks, _ = cube
    cat = json.loads(export(ks, "coco")["coco_category.json"])
    assert cat["keypoints"] == ks.names() and cat["id"] == 1 and cat["name"] == "cube"
    assert min(min(p) for p in cat["skeleton"]) == 1  # COCO's skeleton is 1-based
    assert edges_from_coco(cat) == [tuple(e) for e in ks.edges]
    cat["skeleton"][0] = [0, 1]
    with pytest.raises(ValueError, match=r"skeleton\[0\].*1-based"):
        edges_from_coco(cat)


def test_pvnet_files_read_back(cube, tmp_path):
    ks, vertices = cube
    files = export(ks, "pvnet", vertices_mm=vertices + [5, 0, 0])
    written = write_export(files, tmp_path / "pvnet")
    assert sorted(p.name for p in written) == ["center.txt", "fps.txt"]
    np.testing.assert_allclose(np.loadtxt(tmp_path / "pvnet" / "fps.txt"), ks.xyz())
    np.testing.assert_allclose(np.loadtxt(tmp_path / "pvnet" / "center.txt"), [5, 0, 0])
    metres = export(ks, "pvnet", vertices_mm=vertices, units="m")
    np.testing.assert_allclose(np.loadtxt(metres["fps.txt"].splitlines()), ks.xyz() / 1000)


def test_bop_entry_matches_models_info_spec(cube):
    ks, vertices = cube
    info = json.loads(export(ks, "bop", vertices_mm=vertices)["models_info.json"])
    entry = info["1"]
    assert entry["diameter"] == pytest.approx(100 * np.sqrt(3))
    assert {k: entry[k] for k in ("min_x", "min_y", "min_z")} == {"min_x": -50, "min_y": -50, "min_z": -50}
    assert entry["size_x"] == entry["size_y"] == entry["size_z"] == 100
    assert entry["symmetries_discrete"] == [list(map(float, ks.symmetries_discrete[0]))]
    assert entry["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
    # The symmetry module reads the entry back as BOP's toolkit would.
    from kppaf_core.objects.symmetry import continuous_from_bop, discrete_from_bop

    np.testing.assert_allclose(discrete_from_bop(entry["symmetries_discrete"]), ks.discrete_symmetries())
    assert len(continuous_from_bop(entry["symmetries_continuous"])) == 1
    no_id = ks.replace(object={"name": "cube"})
    with pytest.raises(ValueError, match=r"object\.obj_id .*kppaf export --obj-id N"):
        export(no_id, "bop", vertices_mm=vertices)
    assert "7" in json.loads(export(no_id, "bop", vertices_mm=vertices, obj_id=7)["models_info.json"])


def test_json_is_canonical(cube, tmp_path):
    ks, _ = cube
    text = export(ks, "json")["keypoints.json"]
    assert kps.loads(text) == ks
    write_export({"keypoints.json": text}, tmp_path / "out.json")
    assert kps.load(tmp_path / "out.json") == ks


def test_every_format_listed_is_exported(cube):
    ks, vertices = cube
    for fmt in FORMATS:
        assert export(ks, fmt, vertices_mm=vertices)
    with pytest.raises(ValueError, match="needs the mesh"):
        export(ks, "pvnet")
