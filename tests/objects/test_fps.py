from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import ycb_mesh
from scipy.spatial.distance import pdist

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.fps import centre_of, farthest_point_sampling, fps_keypoint_set, fps_keypoints
from kppaf_core.objects.mesh import keypoint_problems, load_mesh, sample_surface, surface_distance
from kppaf_core.reference import fps_reference


def test_matches_the_plain_reference():
    pts = np.random.default_rng(0).normal(size=(5000, 3)) * [50, 30, 10]
    start = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(farthest_point_sampling(pts, 8, start=start), fps_reference(pts, 8, start))


def test_first_pick_is_farthest_from_centre_and_centre_dropped():
    pts = np.array([[0.0, 0, 0], [10, 0, 0], [-4, 0, 0], [0, 7, 0]])
    idx = farthest_point_sampling(pts, 3, start=np.zeros(3))
    assert idx.tolist() == [1, 2, 3]  # 10 first; -4 is 14 from it, (0, 7) only 12.2
    assert 0 not in idx.tolist()


def test_input_checks():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        farthest_point_sampling(np.zeros((4, 2)), 2, start=np.zeros(3))
    with pytest.raises(ValueError, match="k should be in"):
        farthest_point_sampling(np.zeros((4, 3)), 5, start=np.zeros(3))
    with pytest.raises(ValueError, match="centre rule"):
        centre_of(np.zeros((3, 3)), "median")  # type: ignore[arg-type]


def test_deterministic_on_surface_and_spread_beats_random():
    mesh = trimesh.creation.box(extents=(120.0, 80.0, 50.0))
    a, faces, bary = fps_keypoints(mesh, 8, seed=0)
    b, _, _ = fps_keypoints(mesh, 8, seed=0)
    np.testing.assert_array_equal(a, b)
    assert surface_distance(mesh, a).max() < 1e-6
    np.testing.assert_allclose(np.einsum("ni,nij->nj", bary, mesh.vertices[mesh.faces[faces]]), a, atol=1e-6)
    # Spread: the smallest pairwise distance is larger than that of random surface points.
    pts, _ = sample_surface(mesh, 100_000, seed=1)
    rng = np.random.default_rng(0)
    random_min = np.median([pdist(pts[rng.choice(len(pts), 8, replace=False)]).min() for _ in range(200)])
    assert pdist(a).min() > random_min
    # The first pick is a corner (farthest from the centre), the second the opposite corner.
    corners = np.array([[x, y, z] for x in (-60, 60) for y in (-40, 40) for z in (-25, 25)])
    assert np.linalg.norm(a[:2, None] - corners[None], axis=-1).min(axis=1).max() < 2
    np.testing.assert_allclose(a[1], -a[0], atol=3)


def test_centre_rule_changes_the_start():
    mesh = trimesh.creation.cone(radius=30.0, height=100.0)
    np.testing.assert_allclose(centre_of(mesh.vertices, "bbox")[2], 50.0, atol=1e-9)
    assert centre_of(mesh.vertices, "mean")[2] != pytest.approx(50.0)


def test_fps_keypoint_set_on_real_sugar_box():
    loaded = load_mesh(ycb_mesh("004_sugar_box"))
    ks = fps_keypoint_set(loaded, 8, seed=0)
    assert len(ks.keypoints) == 8 and len(ks.edges) == 12
    assert ks.provenance.method == "fps" and ks.provenance.seed == 0 and ks.provenance.centre == "bbox"
    assert ks.mesh.units == "m" and ks.mesh.sha256 == loaded.sha256
    assert keypoint_problems(ks, loaded) == []
    assert kps.graph_problems(ks.names(), ks.edges) == []
