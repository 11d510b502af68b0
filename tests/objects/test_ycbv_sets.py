"""The YCB-Video keypoint sets in keypoint_sets/ycbv/: the objects' own sets (no symmetry: labels and prints
break them) and, in shape_symmetric/, the same keypoints and edges with the symmetries of the shape alone,
which the shipped synthetic-only model trains on for the objects whose appearance it cannot yet tell apart
at 1 m (README, "Models of four YCB objects")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kppaf_core.objects import keypoint_set as kps

REPO = Path(__file__).resolve().parents[2]
SETS = REPO / "keypoint_sets" / "ycbv"
SHAPE = SETS / "shape_symmetric"
YCB_MODELS = REPO.parent / "shared" / "ycb_models"
NAMES = ("002_master_chef_can", "004_sugar_box", "009_gelatin_box", "010_potted_meat_can")
MODEL = SETS / "ycbv4_synth.pt"


def _shape_sets() -> list[Path]:
    return sorted(SHAPE.glob("*.json"))


def test_the_shape_symmetric_sets_keep_their_objects_keypoints_and_edges():
    shape = _shape_sets()
    assert {p.name for p in shape} >= {f"{n}.json" for n in NAMES}
    for path in shape:
        ks = kps.load(path)
        base = kps.load(SETS / f"{ks.object.name}.json")
        assert base.symmetries_discrete == [] and base.symmetries_continuous == [], base.object.name
        assert ks.symmetries_discrete or ks.symmetries_continuous, path
        np.testing.assert_allclose(ks.xyz(), base.xyz(), err_msg=str(path))
        assert ks.edges == base.edges and ks.object == base.object, path
        # The same mesh, referenced from one folder deeper.
        assert (path.parent / ks.mesh.file).resolve() == (SETS / base.mesh.file).resolve()
        assert ks.mesh.sha256 == base.mesh.sha256


def _group(ks: kps.KeypointSet) -> np.ndarray:
    from kppaf_core.objects.symmetry import continuous_from_bop, symmetry_transforms

    cont = continuous_from_bop([s.model_dump() for s in ks.symmetries_continuous])
    return symmetry_transforms(ks.discrete_symmetries(), cont)


def test_the_shape_symmetries_form_a_group():
    from kppaf_core.objects.symmetry import check_closure

    for path in _shape_sets():
        assert check_closure(_group(kps.load(path))) == [], path


@pytest.mark.skipif(not YCB_MODELS.is_dir(), reason=f"{YCB_MODELS} is absent")
def test_each_shape_symmetry_maps_the_mesh_onto_itself():
    """Geometry only (texture is what these sets ignore): every symmetry moves the surface onto itself
    within 2.5 mm on average, while the quarter turns about the same axes, which are not symmetries, move
    it by more than twice that plus 1 mm (the gelatin box's sides, 89 and 73 mm, differ least)."""
    import trimesh
    from scipy.spatial import cKDTree

    from kppaf_core.objects.mesh import load_mesh
    from kppaf_core.objects.symmetry import rotation_about

    for path in _shape_sets():
        ks = kps.load(path)
        mesh = load_mesh(path.parent / ks.mesh.file, ks.mesh.units).mesh
        pts = np.asarray(trimesh.sample.sample_surface(mesh, 20000, seed=0)[0])
        tree = cKDTree(pts)
        probe = pts[::20]
        group = _group(ks)
        assert len(group) > 1, path
        for T in group[1 : 1 + 40]:  # a continuous axis: its first steps
            moved = probe @ T[:3, :3].T + T[:3, 3]
            on = tree.query(moved)[0].mean()
            assert on < 2.5, (path, T)
            # A quarter turn about the same axis is not one (boxes and cans alike, except for the continuous).
            axis = _axis_of(T[:3, :3])
            quarter = rotation_about(axis, np.pi / 2, offset=pts.mean(0))
            if not ks.symmetries_continuous:
                off = tree.query(probe @ quarter[:3, :3].T + quarter[:3, 3])[0].mean()
                assert off > 2 * on + 1.0, (path, on, off)


def _axis_of(R: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eig(R)
    return np.real(v[:, np.argmin(np.abs(w - 1))])


@pytest.mark.skipif(not MODEL.is_file(), reason=f"{MODEL} is absent")
def test_the_shipped_model_trained_on_the_sets_in_the_repository():
    """The model's keypoint sets are files of keypoint_sets/ycbv/: its README recipe trains on exactly these."""
    from kppaf_core.learning import checkpoint as ckpt

    c = ckpt.load(MODEL)
    files = [kps.load(p) for p in [*SETS.glob("*.json"), *_shape_sets()]]
    for ks in c.keypoint_sets:
        same = [f for f in files if f.object == ks.object and f.symmetries_discrete == ks.symmetries_discrete
                and f.symmetries_continuous == ks.symmetries_continuous and f.keypoints == ks.keypoints]
        assert same, f"{MODEL}: its set of {ks.object.name} is none of keypoint_sets/ycbv/"


def test_the_shipped_ycb_models_stay_small():
    """All of keypoint_sets/ycbv/ at most 40 MB (issue 25), each model a loadable checkpoint of the four objects."""
    import json

    import torch

    total = sum(p.stat().st_size for p in SETS.rglob("*") if p.is_file())
    assert total <= 40 * 2**20, f"keypoint_sets/ycbv/ holds {total / 2**20:.1f} MiB"
    for path in sorted(SETS.glob("*.pt")):
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        names = [json.loads(s)["object"]["name"] for s in ckpt["keypoint_sets"]]
        assert names == list(NAMES), path
