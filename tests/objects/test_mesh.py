from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import ycb_mesh

from kppaf_core.objects.mesh import (
    MeshError, barycentric, bbox_centre, bounds_info, diameter, load_mesh, sample_surface, surface_distance,
)


def write_box(path, extents=(120.0, 80.0, 50.0), scale=1.0):
    mesh = trimesh.creation.box(extents=np.array(extents) * scale)
    mesh.export(path)
    return mesh


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj", ".glb"])
def test_load_formats_in_mm(tmp_path, suffix):
    write_box(tmp_path / f"box{suffix}")
    loaded = load_mesh(tmp_path / f"box{suffix}")
    assert loaded.file_units == "mm" and loaded.detected
    np.testing.assert_allclose(sorted(loaded.mesh.extents), [50, 80, 120], atol=1e-4)
    assert len(loaded.sha256) == 64


def test_metres_are_detected_and_converted(tmp_path):
    write_box(tmp_path / "box_m.ply", scale=1e-3)
    loaded = load_mesh(tmp_path / "box_m.ply")
    assert loaded.file_units == "m"
    np.testing.assert_allclose(sorted(loaded.mesh.extents), [50, 80, 120], atol=1e-4)
    declared = load_mesh(tmp_path / "box_m.ply", units="mm")
    assert not declared.detected and declared.mesh.extents.max() < 1


def test_real_textured_ycb_mesh():
    loaded = load_mesh(ycb_mesh("004_sugar_box"))
    assert loaded.file_units == "m"
    assert isinstance(loaded.mesh.visual, trimesh.visual.TextureVisuals)
    assert loaded.mesh.visual.uv is not None and len(loaded.mesh.visual.uv) == len(loaded.mesh.vertices)
    assert 150 < loaded.mesh.extents.max() < 200  # the sugar box is about 176 mm tall


def test_real_untextured_ycb_ply():
    loaded = load_mesh(ycb_mesh("025_mug"))
    assert loaded.file_units == "m"


def test_bad_meshes_name_the_file(tmp_path):
    with pytest.raises(MeshError, match=r"nothing\.ply: file not found"):
        load_mesh(tmp_path / "nothing.ply")
    text = tmp_path / "notes.ply"
    text.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match=r"notes\.ply"):
        load_mesh(text)
    empty = tmp_path / "empty.obj"
    empty.write_text("# no geometry\n")
    with pytest.raises(MeshError, match=r"empty\.obj: .*(empty|does not contain)"):
        load_mesh(empty)
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r"nan\.obj: 1 vertices are NaN"):
        load_mesh(nan)
    points = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(points)
    with pytest.raises(MeshError, match=r"cloud\.ply"):
        load_mesh(points)


def test_missing_texture_is_an_error(tmp_path):
    obj = tmp_path / "tex.obj"
    (tmp_path / "tex.mtl").write_text("newmtl m\nmap_Kd missing_texture.png\n")
    obj.write_text("mtllib tex.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n")
    with pytest.raises(MeshError, match=r"tex\.obj: texture 'missing_texture\.png' named in tex\.mtl not found"):
        load_mesh(obj)
    obj.write_text("mtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match="material library 'gone.mtl' not found"):
        load_mesh(obj)


def test_a_texture_outside_the_mesh_folder_or_not_an_image_is_refused(tmp_path):
    """fps and author accepted a texture path such as ../../etc/passwd, or a texture that is no image,
    without a word."""
    mesh_dir = tmp_path / "mesh"
    mesh_dir.mkdir()
    obj = mesh_dir / "tex.obj"
    obj.write_text("mtllib tex.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n")
    (tmp_path / "secret.png").write_bytes(b"not yours")
    (mesh_dir / "tex.mtl").write_text("newmtl m\nmap_Kd ../secret.png\n")
    with pytest.raises(MeshError, match=r"tex\.obj: texture '\.\./secret\.png' named in tex\.mtl lies outside"):
        load_mesh(obj)
    (mesh_dir / "notes.png").write_text("just text")
    (mesh_dir / "tex.mtl").write_text("newmtl m\nmap_Kd notes.png\n")
    with pytest.raises(MeshError, match=r"texture 'notes\.png' named in tex\.mtl is not a readable image"):
        load_mesh(obj)
    obj.write_text("mtllib ../../elsewhere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match="material library '../../elsewhere.mtl' lies outside the mesh's folder"):
        load_mesh(obj)
    # A real image in a subfolder is fine.
    from PIL import Image

    (mesh_dir / "maps").mkdir()
    Image.new("RGB", (4, 4), (200, 10, 10)).save(mesh_dir / "maps" / "t.png")
    (mesh_dir / "tex.mtl").write_text("newmtl m\nmap_Kd maps/t.png\n")
    obj.write_text("mtllib tex.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n")
    assert len(load_mesh(obj).mesh.faces) == 1


def test_sampling_is_on_surface_deterministic_and_area_weighted():
    mesh = trimesh.creation.box(extents=(100.0, 100.0, 10.0))
    pts, faces = sample_surface(mesh, 20_000, seed=3)
    pts2, _ = sample_surface(mesh, 20_000, seed=3)
    np.testing.assert_array_equal(pts, pts2)
    assert not np.array_equal(pts, sample_surface(mesh, 20_000, seed=4)[0])
    assert surface_distance(mesh, pts[:500]).max() < 1e-9
    # Area weighting: the two 100 x 100 faces hold 2e4 of the 2.4e4 mm^2 area.
    on_big_faces = np.isclose(np.abs(pts[:, 2]), 5.0).mean()
    assert abs(on_big_faces - 20_000 / 24_000) < 0.02
    bary = barycentric(mesh, pts, faces)
    tris = mesh.vertices[mesh.faces[faces]]
    np.testing.assert_allclose(np.einsum("ni,nij->nj", bary, tris), pts, atol=1e-9)


def test_diameter_and_bounds():
    mesh = trimesh.creation.box(extents=(30.0, 40.0, 120.0))
    assert diameter(mesh.vertices) == pytest.approx(np.sqrt(30**2 + 40**2 + 120**2))
    moved = mesh.vertices + [10, 0, 0]
    np.testing.assert_allclose(bbox_centre(moved), [10, 0, 0])
    info = bounds_info(moved)
    assert info["min_x"] == pytest.approx(-5) and info["size_z"] == pytest.approx(120)
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(300, 3))
    brute = np.sqrt(((cloud[:, None] - cloud[None]) ** 2).sum(-1)).max()
    assert diameter(cloud) == pytest.approx(brute)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        diameter(np.zeros((5, 2)))
