"""Outlines of poses: a convex mesh is outlined by the hull of its projected hull vertices, which must be the
outline the rasteriser draws of all its faces; a concave or open mesh keeps the rasteriser."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from kppaf_web.pose_geometry import ObjectGeometry, convex_hull_vertices, mesh_contour_px

K = np.array([[1066.0, 0.0, 320.0], [0.0, 1066.0, 240.0], [0.0, 0.0, 1.0]])


def area(contours) -> float:
    return sum(abs(cv2.contourArea(np.array(c, np.float32))) for c in contours)


def seams_split(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with each face's vertices its own (as texture seams leave a scanned mesh)."""
    v = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.faces).reshape(-1)]
    return v, np.arange(len(v)).reshape(-1, 3)


@pytest.mark.parametrize("make", [lambda: trimesh.creation.box(extents=(120.0, 80.0, 50.0)),
                                  lambda: trimesh.creation.cylinder(radius=40.0, height=100.0, sections=48)])
@pytest.mark.parametrize("euler", [(30, 20, 10), (80, -40, 5), (0, 0, 0)])
def test_a_convex_mesh_is_outlined_by_its_hull_as_the_rasteriser_outlines_it(make, euler):
    v, f = seams_split(make())
    geometry = ObjectGeometry.from_mesh(v, f)
    assert geometry.hull_mm is not None and len(geometry.hull_mm) < len(v)
    R = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    t = np.array([15.0, -10.0, 700.0])
    hull = geometry.contour(R, t, K, (480, 640))
    raster = mesh_contour_px(geometry.vertices_mm, geometry.faces, R, t, K, (480, 640))
    assert len(hull) == 1 and area(raster) > 1000
    assert area(hull) == pytest.approx(area(raster), rel=0.02)  # the rasteriser's pixel edges
    far = mesh_contour_px(geometry.vertices_mm, geometry.faces, R, t + [200.0, 0, 0], K, (480, 640))
    assert area(far) == pytest.approx(area(geometry.contour(R, t + [200.0, 0, 0], K, (480, 640))), rel=0.02)
    assert geometry.contour(R, np.array([0.0, 0.0, 10.0]), K, (480, 640)) == []  # partly behind the camera


def test_concave_and_open_meshes_keep_the_rasteriser():
    open_box = trimesh.creation.box(extents=(50.0, 50.0, 50.0))
    open_box.update_faces(np.arange(len(open_box.faces)) != 0)  # one triangle gone: not closed
    assert convex_hull_vertices(*seams_split(open_box)) is None
    cup = trimesh.creation.annulus(r_min=30.0, r_max=40.0, height=60.0)  # closed, far from its hull
    geometry = ObjectGeometry.from_mesh(*seams_split(cup))
    assert geometry.hull_mm is None
    R, t = Rotation.from_euler("x", 50, degrees=True).as_matrix(), np.array([0.0, 0.0, 600.0])
    outline = geometry.contour(R, t, K, (480, 640))
    assert outline == mesh_contour_px(geometry.vertices_mm, geometry.faces, R, t, K, (480, 640))
    assert area(outline) > 1000
