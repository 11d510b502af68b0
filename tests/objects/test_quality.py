"""The keypoint-set quality report (``kppaf_core/quality.py``): shapes, errors and numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from kppaf_core.geometry import look_at, view_sphere
from kppaf_core.objects.quality import MIN_VIEWS, pnp_jacobian, quality_report
from kppaf_core.data.render import RenderModel


def model_of(mesh: trimesh.Trimesh) -> RenderModel:
    return RenderModel(np.asarray(mesh.vertices), np.asarray(mesh.faces))


@pytest.fixture(scope="module")
def box():
    mesh = trimesh.creation.box(extents=(100.0, 80.0, 60.0))
    return mesh, model_of(mesh)


def test_view_sphere_is_even_and_deterministic():
    d = view_sphere(500)
    assert d.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_array_equal(d, view_sphere(500))
    # Even: every octant holds about an eighth of the directions.
    octant = (d > 0) @ np.array([1, 2, 4])
    assert np.bincount(octant, minlength=8).min() > 500 / 8 * 0.85


def test_look_at_is_an_opencv_camera_looking_at_the_target():
    R, t = look_at(np.array([300.0, 0, 0]), np.zeros(3))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ np.zeros(3) + t, [0, 0, 300.0], atol=1e-9)  # target on the optical axis
    up = R @ np.array([0, 0, 1.0])
    assert up[1] < -0.99  # the object's z points up in the image (OpenCV y points down)


def test_box_corners_are_visible_from_seven_eighths_of_the_sphere(box):
    mesh, model = box
    rep = quality_report(model, np.asarray(mesh.vertices), n_views=400)
    assert rep.visible.shape == (400, 8) and rep.keypoint_visibility.shape == (8,)
    # A corner hides only when all three of its faces turn away: 1/8 of the far-away sphere (a little more
    # at a finite distance).
    np.testing.assert_allclose(rep.keypoint_visibility, 7 / 8, atol=0.05)
    assert rep.pnp_fraction == 1.0  # any view of a box sees at least one face: 4 corners
    assert rep.min_distance_mm == pytest.approx(60.0)
    assert rep.min_distance_rel == pytest.approx(60.0 / math.sqrt(100**2 + 80**2 + 60**2))
    assert 1 < rep.median_condition < 1e3 and np.isfinite(rep.median_error_mm_per_px)
    assert rep.warnings([f"c{i}" for i in range(8)]) == []


def test_points_on_a_sphere_are_visible_from_its_cap():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=50.0)
    model = model_of(mesh)
    rng = np.random.default_rng(0)
    xyz = mesh.vertices[rng.choice(len(mesh.vertices), 6, replace=False)]
    rep = quality_report(model, xyz, n_views=MIN_VIEWS)
    # A surface point of a sphere of radius r is seen from distance D where the camera is above its
    # horizon: a cap of (1 - r / D) / 2 of the view sphere.
    expected = (1 - 50.0 / rep.distance_mm) / 2
    np.testing.assert_allclose(rep.keypoint_visibility, expected, atol=0.04)


def test_hidden_and_collinear_keypoints_are_reported(box):
    _, model = box
    names = [f"k{i}" for i in range(6)]
    line = np.array([[x, 0.0, 30.0] for x in np.linspace(-40, 40, 6)])  # all on the top face, collinear
    rep = quality_report(model, line, n_views=MIN_VIEWS)
    assert rep.pnp_fraction == pytest.approx(0.5, abs=0.05)  # only views from above see the top face
    assert np.isinf(rep.median_condition)
    warnings = rep.warnings(names)
    assert any("see at least 4" in w for w in warnings) and any("badly conditioned" in w for w in warnings)
    close = np.array([[50.0, 0, 0], [50.0, 1, 0], [-50.0, 0, 0], [0, 40.0, 0], [0, -40.0, 0], [0, 0, 30.0]])
    rep = quality_report(model, close, n_views=MIN_VIEWS)
    assert rep.min_pair == (0, 1) and rep.min_distance_mm == pytest.approx(1.0)
    assert any("k0 and k1 are 1.0 mm apart" in w for w in rep.warnings(names))
    assert "| k0 |" in rep.format(names)


def test_pnp_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(5, 3)) * 30 + [0, 0, 500.0]
    K = np.array([[600.0, 0, 320], [0, 610.0, 240], [0, 0, 1]])
    centre, L = np.array([0, 0, 500.0]), 40.0
    J = pnp_jacobian(pts, K, centre, L)
    assert J.shape == (10, 6)

    def project(delta):
        w = delta[:3] / L
        th = np.linalg.norm(w)
        Kx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        R = np.eye(3) + Kx if th == 0 else np.eye(3) + np.sin(th) / th * Kx + (1 - np.cos(th)) / th**2 * Kx @ Kx
        p = (pts - centre) @ R.T + centre + delta[3:]
        uv = p @ K.T
        return (uv[:, :2] / uv[:, 2:]).reshape(-1)

    eps = 1e-4
    num = np.stack([(project(eps * e) - project(-eps * e)) / (2 * eps) for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-7)


def test_bad_input_is_refused(box):
    _, model = box
    with pytest.raises(ValueError, match="at least 200"):
        quality_report(model, np.zeros((4, 3)), n_views=50)
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        quality_report(model, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="inside the object"):
        quality_report(model, np.zeros((4, 3)), distance_mm=10.0)
    with pytest.raises(ValueError, match="K should be"):
        quality_report(model, np.zeros((4, 3)), K=np.eye(2))


def test_diameter_agrees_with_all_pairs_and_stays_small_on_huge_hulls():
    from scipy.spatial.distance import pdist

    from kppaf_core.objects.mesh import diameter as object_diameter

    rng = np.random.default_rng(0)
    for pts in (rng.normal(size=(3000, 3)) * [50, 30, 10], trimesh.creation.icosphere(subdivisions=4).vertices * 40):
        assert object_diameter(pts) == pytest.approx(pdist(pts).max(), rel=1e-12)
    # Beyond the exact limit: a sphere with every vertex on its hull (the exact path would compare
    # 40k x 40k pairs); the refined estimate is still the true diameter to 0.1 %.
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=60.0).vertices
    assert object_diameter(sphere, exact_up_to=1000) == pytest.approx(120.0, rel=1e-3)
    ellipsoid = rng.normal(size=(250_000, 3))
    ellipsoid = ellipsoid / np.linalg.norm(ellipsoid, axis=1, keepdims=True) * [80, 40, 20]
    assert object_diameter(ellipsoid) == pytest.approx(160.0, rel=2e-3)
