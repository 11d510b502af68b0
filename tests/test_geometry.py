"""Tests for kppaf_core/geometry.py: the one projection, grid, affine and box rule every stage uses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from kppaf_core.geometry import (
    BOX_EDGES,
    apply_affine,
    box_corners,
    cell_centre_px,
    cell_to_px_affine,
    compose,
    invert,
    look_at,
    project,
    project_cam,
    px_to_cell,
    rigid,
)


def _camera():
    return np.array([[500.0, 0, 64], [0, 500.0, 48], [0, 0, 1]])


def test_project_matches_opencv_and_batches():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-50, 50, size=(8, 3))
    rvec = np.array([0.3, -0.2, 0.5])
    R, _ = cv2.Rodrigues(rvec)
    t = np.array([10.0, -5.0, 600.0])
    uv, z = project(pts, R, t, _camera())
    want, _ = cv2.projectPoints(pts, rvec, t, _camera(), None)
    np.testing.assert_allclose(uv, want[:, 0], atol=1e-9)
    np.testing.assert_allclose(z, (pts @ R.T + t)[:, 2])
    uv_b, z_b = project(pts, np.stack([R, np.eye(3)]), np.stack([t, [0, 0, -100.0]]), _camera())
    assert uv_b.shape == (2, 8, 2) and z_b.shape == (2, 8)
    np.testing.assert_allclose(uv_b[0], uv)
    assert np.isnan(uv_b[1][z_b[1] <= 0]).all()
    with pytest.raises(ValueError, match=r"pts_obj_mm should be \(K, 3\)"):
        project(pts[:, :2], R, t, _camera())
    with pytest.raises(ValueError, match=r"t_cam_obj_mm should be \(2, 3\)"):
        project(pts, np.stack([R, R]), t, _camera())


def test_project_cam_is_project_of_camera_frame_points():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-50, 50, size=(20, 3))
    R, _ = cv2.Rodrigues(np.array([-0.4, 0.1, 0.2]))
    t = np.array([-30.0, 12.0, 800.0])
    np.testing.assert_allclose(project_cam(pts @ R.T + t, _camera()), project(pts, R, t, _camera())[0])
    np.testing.assert_allclose(rigid(R, t)[:3] @ np.append(pts[0], 1.0), R @ pts[0] + t)


def test_cell_grid_round_trips_and_matches_its_affine():
    ij = np.array([[0.0, 0.0], [3.25, 7.5], [59.0, 79.0]])
    for stride in (4, 8, 16):
        px = cell_centre_px(ij, stride)
        np.testing.assert_allclose(px_to_cell(px, stride), ij)
        np.testing.assert_allclose(apply_affine(cell_to_px_affine(stride), ij), px)
    # Cell 0 of stride 8 covers input pixels 0..7: its centre is 3.5.
    assert cell_centre_px(np.zeros(2), 8).tolist() == [3.5, 3.5]


def test_affines_compose_and_invert():
    A = np.array([[2.0, 0.0, 5.0], [0.0, 2.0, -3.0]])
    B = np.array([[0.5, 0.1, 1.0], [-0.1, 0.5, 2.0]])
    uv = np.array([[10.0, 20.0], [-4.0, 7.0]])
    np.testing.assert_allclose(apply_affine(compose(A, B), uv), apply_affine(A, apply_affine(B, uv)))
    np.testing.assert_allclose(apply_affine(invert(A), apply_affine(A, uv)), uv)


def test_box_edges_are_the_twelve_sides_of_the_box():
    lo, hi = np.array([-60.0, -40.0, -25.0]), np.array([60.0, 40.0, 25.0])
    corners = box_corners(lo, hi)
    assert corners.shape == (8, 3) and len(BOX_EDGES) == 12
    assert {tuple(c) for c in corners.tolist()} == {(x, y, z) for x in (-60, 60) for y in (-40, 40) for z in (-25, 25)}
    lengths = np.linalg.norm(corners[BOX_EDGES[:, 0]] - corners[BOX_EDGES[:, 1]], axis=1)
    assert sorted(lengths.tolist()) == [50.0] * 4 + [80.0] * 4 + [120.0] * 4
    assert len({tuple(sorted(e)) for e in BOX_EDGES.tolist()}) == 12


def test_look_at_centres_the_target():
    R, t = look_at(np.array([300.0, -200.0, 400.0]), np.array([10.0, 20.0, 5.0]))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    uv, z = project(np.array([[10.0, 20.0, 5.0]]), R, t, _camera())
    np.testing.assert_allclose(uv[0], [64.0, 48.0], atol=1e-9)
    assert z[0] > 0
