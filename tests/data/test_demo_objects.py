"""Tests for kppaf_core/data/demo_objects.py: the shipped demo meshes match the code and load as designed.

PNG textures are compared by decoded pixels against the shipped files: the encoder's bytes depend on the
zlib build, the pixels do not. Every other file, and a second build in the same environment, must match
byte for byte.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from kppaf_core.data.demo_objects import (
    BOX_SIZE_MM,
    CAN_HEIGHT_MM,
    CAN_RADIUS_MM,
    bowl_profile_mm,
    build_demo_meshes,
    demo_mesh_path,
    demo_names,
)

SHIPPED_ROOT = Path(__file__).resolve().parents[2] / "keypoint_sets"
SEGMENTS = 64
NGON_AREA = 0.5 * SEGMENTS * math.sin(2 * math.pi / SEGMENTS)  # area of the 64-gon of circumradius 1

EXTENTS_MM = {
    "box": BOX_SIZE_MM,
    "can": (2 * CAN_RADIUS_MM, 2 * CAN_RADIUS_MM, CAN_HEIGHT_MM),
    "bowl": (160.0, 160.0, 55.0),
}
FACE_COUNTS = {"box": 1460, "can": 2688, "bowl": 7680}


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh build laid out as a keypoint_sets root: ``<root>/meshes/...``."""
    root = tmp_path_factory.mktemp("demo")
    build_demo_meshes(root / "meshes")
    return root


@pytest.fixture(scope="module")
def meshes() -> dict[str, trimesh.Trimesh]:
    return {name: trimesh.load(demo_mesh_path(name), force="mesh") for name in demo_names()}


def _closed_geometry(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh's geometry with UV-seam duplicates merged by position."""
    return trimesh.Trimesh(mesh.vertices.copy(), mesh.faces.copy(), process=True)


# --------------------------------------------------------------------------------------------------
# Files


def test_regenerated_files_match_shipped(built: Path) -> None:
    shipped, fresh = SHIPPED_ROOT / "meshes", built / "meshes"
    assert _files(fresh) == _files(shipped)
    for rel in _files(fresh):
        if rel.endswith(".png"):
            with Image.open(fresh / rel) as a, Image.open(shipped / rel) as b:
                assert a.mode == b.mode == "RGB"
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=rel)
        else:
            assert (fresh / rel).read_bytes() == (shipped / rel).read_bytes(), (
                f"{rel} differs from the shipped file: regenerate with `python -m kppaf_core.cli.demo "
                "keypoint_sets/meshes`"
            )


def test_build_is_deterministic(built: Path, tmp_path: Path) -> None:
    paths = build_demo_meshes(tmp_path)
    assert {name: p.relative_to(tmp_path).as_posix() for name, p in paths.items()} == {
        "box": "box/box.obj",
        "can": "can/can.obj",
        "bowl": "bowl/bowl.ply",
    }
    for rel in _files(built / "meshes"):
        assert (tmp_path / rel).read_bytes() == (built / "meshes" / rel).read_bytes(), rel


def test_shipped_assets_are_small() -> None:
    total = sum(p.stat().st_size for p in (SHIPPED_ROOT / "meshes").rglob("*") if p.is_file())
    assert total < 1_500_000


def test_demo_mesh_path(built: Path) -> None:
    assert demo_names() == ("box", "can", "bowl")
    for name in demo_names():
        path = demo_mesh_path(name)
        assert path.is_file() and path.is_relative_to(SHIPPED_ROOT / "meshes")
        rel = path.relative_to(SHIPPED_ROOT / "meshes")
        assert demo_mesh_path(name, root=built) == built / "meshes" / rel


def test_demo_mesh_path_unknown_name_lists_valid_names() -> None:
    with pytest.raises(ValueError, match=r"'cup'.*box, can, bowl"):
        demo_mesh_path("cup")


def test_demo_mesh_path_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="python -m kppaf_core.cli.demo"):
        demo_mesh_path("box", root=tmp_path)


# --------------------------------------------------------------------------------------------------
# Geometry


@pytest.mark.parametrize("name", ["box", "can", "bowl"])
def test_extents_centre_and_face_count(meshes: dict[str, trimesh.Trimesh], name: str) -> None:
    mesh = meshes[name]
    np.testing.assert_allclose(mesh.extents, EXTENTS_MM[name], atol=1e-4)
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-6)
    assert len(mesh.faces) == FACE_COUNTS[name]
    assert mesh.area_faces.min() > 1e-3  # no degenerate triangles


@pytest.mark.parametrize(
    ("name", "volume_mm3"),
    [
        ("box", BOX_SIZE_MM[0] * BOX_SIZE_MM[1] * BOX_SIZE_MM[2]),
        ("can", NGON_AREA * CAN_RADIUS_MM**2 * CAN_HEIGHT_MM),
    ],
)
def test_convex_objects_are_closed_with_outward_faces(
    meshes: dict[str, trimesh.Trimesh], name: str, volume_mm3: float
) -> None:
    mesh = meshes[name]
    geometry = _closed_geometry(mesh)
    assert geometry.is_watertight and geometry.is_winding_consistent
    assert geometry.volume == pytest.approx(volume_mm3, rel=1e-6)
    # Convex and centred: every face normal points away from the origin.
    assert (np.einsum("fi,fi->f", mesh.face_normals, mesh.triangles_center) > 0).all()


def test_bowl_is_closed_with_the_volume_of_its_revolved_profile(meshes: dict[str, trimesh.Trimesh]) -> None:
    bowl = meshes["bowl"]
    assert bowl.is_watertight and bowl.is_winding_consistent
    r, z = bowl_profile_mm().T  # (P,), closed along the axis
    r1, z1 = np.roll(r, -1), np.roll(z, -1)
    cross = r * z1 - r1 * z
    area = cross.sum() / 2
    r_centroid = ((r + r1) * cross).sum() / (6 * area)
    # Pappus with the 64-gon in place of the circle: V = 2 pi r_c A * (64-gon area / pi).
    expected = 2 * r_centroid * abs(area) * NGON_AREA
    assert bowl.volume > 0
    assert bowl.volume == pytest.approx(expected, rel=1e-5)
    # A bowl, not a solid: its volume is well below that of the region under its outer surface.
    assert bowl.volume < 0.5 * bowl.convex_hull.volume


# --------------------------------------------------------------------------------------------------
# Visuals


@pytest.mark.parametrize("name", ["box", "can"])
def test_textured_objects_load_with_uv_and_image(meshes: dict[str, trimesh.Trimesh], name: str) -> None:
    mesh = meshes[name]
    assert isinstance(mesh.visual, trimesh.visual.texture.TextureVisuals)
    assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
    assert (mesh.visual.uv >= 0).all() and (mesh.visual.uv <= 1).all()
    assert mesh.visual.material.image.size == (512, 512)
    # Triangles counter-clockwise from outside are counter-clockwise in UV (v up): no mirrored text.
    uv = mesh.visual.uv[mesh.faces]  # (F, 3, 2)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    assert (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0).all()


def _colour_at(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(N, 3) texture colours of the surface at ``points`` (N, 3), looked up through the closest triangle."""
    closest, _, tri = trimesh.proximity.closest_point(mesh, points)
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)  # (N, 3)
    uv = np.einsum("nk,nkc->nc", bary, mesh.visual.uv[mesh.faces[tri]])  # (N, 2)
    image = mesh.visual.material.image
    return trimesh.visual.color.uv_to_interpolated_color(uv, image)[:, :3].astype(float)


def _rotation(axis: str, angle: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, np.eye(3)["xyz".index(axis)])[:3, :3]


@pytest.mark.parametrize(
    ("name", "symmetries", "min_changed"),
    [
        # The box's geometric 2-fold symmetries: most of the surface changes colour.
        ("box", [("x", np.pi), ("y", np.pi), ("z", np.pi)], 0.5),
        # Rotations that map the 64-gon can onto itself, down to one segment, and its upside-down flip.
        # The grey caps and rims and the label's plain background stay put, so the bar is lower.
        ("can", [("z", 2 * np.pi * k / SEGMENTS) for k in (1, 4, 16, 32, 48, 63)] + [("x", np.pi)], 0.05),
    ],
)
def test_texture_breaks_geometric_symmetries(
    meshes: dict[str, trimesh.Trimesh],
    name: str,
    symmetries: list[tuple[str, float]],
    min_changed: float,
) -> None:
    mesh = meshes[name]
    points, _, colours = trimesh.sample.sample_surface(mesh, 1500, sample_color=True, seed=0)
    colours = colours[:, :3].astype(float)
    # The lookup agrees with trimesh's own sampling where nothing moved.
    same = np.abs(_colour_at(mesh, points) - colours).max(axis=1) <= 1
    assert same.mean() > 0.99
    for axis, angle in symmetries:
        moved = points @ _rotation(axis, angle).T
        assert np.abs(trimesh.proximity.signed_distance(mesh, moved[:50])).max() < 1e-3  # a symmetry
        changed = np.abs(_colour_at(mesh, moved) - colours).max(axis=1) > 60
        assert changed.mean() > min_changed, (axis, angle)


def test_bowl_has_vertex_colours_that_keep_it_rotationally_symmetric(
    meshes: dict[str, trimesh.Trimesh],
) -> None:
    bowl = meshes["bowl"]
    assert bowl.visual.kind == "vertex"
    colours = bowl.visual.vertex_colors[:, :3]  # (V, 3)
    assert len(np.unique(colours, axis=0)) >= 5  # not a single colour
    rz = np.stack([np.linalg.norm(bowl.vertices[:, :2], axis=1), bowl.vertices[:, 2]], -1)  # (V, 2)
    profile = bowl_profile_mm()  # (P, 2)
    d = np.linalg.norm(rz[:, None] - profile[None], axis=-1)  # (V, P)
    ring = d.argmin(axis=1)  # (V,) the profile point each vertex revolves
    assert d.min(axis=1).max() < 1e-3
    # Each profile point is revolved into 64 vertices of one colour; the two poles stand alone.
    counts = np.bincount(ring, minlength=len(profile))
    assert counts[0] == counts[-1] == 1 and (counts[1:-1] == SEGMENTS).all()
    for k in range(len(profile)):
        assert (colours[ring == k] == colours[ring == k][0]).all()


def test_shipped_keypoint_sets_are_what_the_code_builds():
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.data.demo_objects import demo_keypoint_set

    root = Path(__file__).resolve().parents[2] / "keypoint_sets"
    for name in demo_names():
        shipped = kps.load(root / f"{name}.json")
        built = demo_keypoint_set(name, root)
        np.testing.assert_allclose(shipped.xyz(), built.xyz(), atol=1e-9)
        assert shipped.edges == built.edges
        assert shipped.symmetries_continuous == built.symmetries_continuous
        assert shipped.mesh == built.mesh  # same file and sha256: the mesh did not change under the set
