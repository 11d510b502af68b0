from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import REPO, ycb_mesh
from PIL import Image
from scipy.spatial.transform import Rotation

from kppaf_core.data.render import Light, RenderModel, RenderResult, render, render_depth, sample_texture

H, W = 48, 64
# Principal point between pixel centres, so that no silhouette edge below passes through a pixel centre.
K = np.array([[90.0, 0.0, 31.5], [0.0, 90.0, 23.5], [0.0, 0.0, 1.0]])
EYE = np.eye(3)
LOOK_AT_PLUS_Z = np.diag([1.0, -1.0, -1.0])  # camera looks at the model's +z side, model +y up in the image
FLAT = Light(direction_cam=(0.0, 0.0, 1.0), ambient=1.0, diffuse=0.0)  # shows the albedo unchanged
DEMO = REPO / "keypoint_sets" / "meshes"


def cube(size: float = 100.0) -> RenderModel:
    return RenderModel.from_mesh(trimesh.creation.box(extents=(size, size, size)))


def quad(half: float, **visual) -> trimesh.Trimesh:
    """Square in the model plane z = 0, normal +z, vertices (-,-), (+,-), (+,+), (-,+)."""
    v = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False, **visual)


def pixel_rays(K: np.ndarray, h: int, w: int) -> np.ndarray:
    """``(H, W, 3)`` rays K^-1 [u, v, 1] through the pixel centres."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T


# -- intersector -----------------------------------------------------------------------------------------

def test_uses_embree_built_once():
    pytest.importorskip("embreex")
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    model = cube()
    assert model.uses_embree and isinstance(model._intersector, RayMeshIntersector)
    scene_before = model._intersector._scene
    render([(model, EYE, [0, 0, 500.0])], K, (H, W))
    render([(model, Rotation.from_euler("y", 30, degrees=True).as_matrix(), [20, 0, 600.0])], K, (H, W))
    assert model._intersector._scene is scene_before  # rays move, the BVH is not rebuilt


def test_model_keeps_its_own_geometry():
    mesh = trimesh.creation.box(extents=(100.0, 100.0, 100.0))
    model = RenderModel.from_mesh(mesh)
    mesh.apply_translation([0, 0, 1000.0])
    assert render_depth([(model, EYE, [0, 0, 500.0])], K, (H, W))[24, 32] == pytest.approx(450.0)


# -- depth ------------------------------------------------------------------------------------------------

def test_depth_of_a_tilted_plane_matches_the_plane_equation():
    model = RenderModel.from_mesh(quad(2000.0))
    R = Rotation.from_euler("xy", [30, -20], degrees=True).as_matrix()
    t = np.array([10.0, -20.0, 600.0])
    depth = render_depth([(model, R, t)], K, (H, W))
    n_cam = R[:, 2]  # plane normal in the camera frame; the plane passes through t
    rays = pixel_rays(K, H, W)
    want = (n_cam @ t) / (rays @ n_cam)  # z of the ray with unit z component
    assert (depth > 0).all()
    np.testing.assert_allclose(depth, want, atol=1e-3)  # issue asks 0.5 mm; float64 re-intersection does better


def test_depth_of_a_fronto_parallel_plane():
    depth = render_depth([(RenderModel.from_mesh(quad(2000.0)), EYE, [0, 0, 750.0])], K, (H, W))
    np.testing.assert_allclose(depth, 750.0, atol=1e-3)


def test_box_front_face_depth_and_silhouette():
    out = render([(cube(100.0), EYE, [0, 0, 500.0])], K, (H, W))
    # Front face z = 450, half-width 50 mm -> 10 px about the principal point; nothing else shows.
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    inside = (np.abs(u - K[0, 2]) < 90 * 50 / 450) & (np.abs(v - K[1, 2]) < 90 * 50 / 450)
    np.testing.assert_array_equal(out.masks[0], inside)
    np.testing.assert_allclose(out.depth_mm[inside], 450.0, atol=1e-3)
    assert (out.depth_mm[~inside] == 0).all()
    assert out.depth_mm.dtype == np.float32 and out.rgb.dtype == np.uint8 and out.instance_ids.dtype == np.int16


def test_depth_is_z_not_ray_length():
    depth = render_depth([(RenderModel.from_mesh(quad(2000.0)), EYE, [0, 0, 500.0])], K, (H, W))
    assert depth[0, 0] == pytest.approx(500.0, abs=1e-3)  # corner ray is longer than 500 mm


def test_agrees_with_trimesh_reference_intersector():
    """Two implementations: Embree in the model frame vs trimesh's numpy intersector on the posed mesh."""
    from trimesh.ray.ray_triangle import RayMeshIntersector

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=40.0)
    mesh.vertices[:, 2] *= 1.6
    R = Rotation.from_euler("xyz", [30, 50, -10], degrees=True).as_matrix()
    t = np.array([15.0, 10.0, 300.0])
    h, w = 30, 40
    Ks = np.array([[60.0, 0, 19.5], [0, 60.0, 14.5], [0, 0, 1]])
    depth = render_depth([(RenderModel.from_mesh(mesh), R, t)], Ks, (h, w))
    posed = mesh.copy()
    posed.vertices = mesh.vertices @ R.T + t
    rays = pixel_rays(Ks, h, w).reshape(-1, 3)
    loc, ray, _ = RayMeshIntersector(posed).intersects_location(np.zeros_like(rays), rays, multiple_hits=False)
    want = np.zeros(h * w)
    want[ray] = loc[:, 2]
    want = want.reshape(h, w)
    assert ((depth > 0) != (want > 0)).sum() <= 2  # a grazing edge pixel may go either way
    both = (depth > 0) & (want > 0)
    np.testing.assert_allclose(depth[both], want[both], atol=1e-3)


# -- masks, occlusion -------------------------------------------------------------------------------------

def two_cubes() -> tuple[list, RenderResult]:
    far, near = cube(200.0), cube(60.0)
    items = [(far, EYE, [0, 0, 800.0]), (near, Rotation.from_euler("z", 20, degrees=True).as_matrix(), [60, 30, 400.0])]
    return items, render(items, K, (H, W))


def test_masks_agree_with_depth_and_instances():
    items, out = two_cubes()
    assert out.masks.shape == out.masks_visib.shape == (2, H, W)
    for i in range(2):
        np.testing.assert_array_equal(out.masks_visib[i], (out.depth_mm > 0) & (out.instance_ids == i))
        assert not (out.masks_visib[i] & ~out.masks[i]).any()
    np.testing.assert_array_equal(out.masks_visib.any(axis=0), out.depth_mm > 0)
    np.testing.assert_array_equal(out.instance_ids == -1, out.depth_mm == 0)
    assert out.masks_visib.sum(axis=0).max() == 1


def test_occlusion():
    items, out = two_cubes()
    overlap = out.masks[0] & out.masks[1]
    assert overlap.sum() > 20
    assert not (out.masks_visib[0] & overlap).any()  # the far cube is hidden there...
    np.testing.assert_array_equal(out.masks[0], render([items[0]], K, (H, W)).masks[0])  # ...its mask is whole
    np.testing.assert_array_equal(out.masks_visib[1], out.masks[1])
    near_alone = render_depth([items[1]], K, (H, W))
    np.testing.assert_array_equal(out.depth_mm[overlap], near_alone[overlap])
    assert (np.abs(out.depth_mm[overlap] - 370.0) < 1e-3).sum() > 10  # the near cube's front face, z = 370
    assert (out.depth_mm[out.masks_visib[0]] > 690).all()
    swapped = render(items[::-1], K, (H, W))
    np.testing.assert_array_equal(swapped.depth_mm, out.depth_mm)
    np.testing.assert_array_equal(swapped.masks_visib, out.masks_visib[::-1])


def test_two_instances_of_one_model():
    model = cube(40.0)
    out = render([(model, EYE, [-40, 0, 400.0]), (model, EYE, [40, 0, 400.0])], K, (H, W))
    assert out.masks_visib[0].sum() == out.masks_visib[1].sum() > 0
    assert (np.flatnonzero(out.masks_visib[0].any(axis=0)).max()
            < np.flatnonzero(out.masks_visib[1].any(axis=0)).min())


# -- colour -----------------------------------------------------------------------------------------------

QUADRANTS = {"top_left": (220, 30, 30), "top_right": (30, 200, 40), "bottom_left": (40, 60, 210),
             "bottom_right": (250, 250, 250)}


def write_textured_quad(folder) -> None:
    """An OBJ quad, 100 mm, whose vt (0, 1) corner is at model (-50, +50): by the OBJ convention it shows the
    image's top-left corner there."""
    img = np.zeros((8, 8, 3), dtype=np.uint8)
    img[:4, :4], img[:4, 4:] = QUADRANTS["top_left"], QUADRANTS["top_right"]
    img[4:, :4], img[4:, 4:] = QUADRANTS["bottom_left"], QUADRANTS["bottom_right"]
    Image.fromarray(img).save(folder / "quad.png")
    (folder / "quad.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd quad.png\n")
    (folder / "quad.obj").write_text(
        "mtllib quad.mtl\nusemtl m\n"
        "v -50 -50 0\nv 50 -50 0\nv 50 50 0\nv -50 50 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")


def test_texture_orientation_from_an_obj_file(tmp_path):
    write_textured_quad(tmp_path)
    model = RenderModel.from_file(tmp_path / "quad.obj", units="mm")
    assert model.colour_source == "texture"
    # Seen from its +z side with model +y up: the image should appear as it is, neither flipped nor mirrored.
    out = render([(model, LOOK_AT_PLUS_Z, [0, 0, 500.0])], K, (H, W), light=FLAT)
    r = int(90 * 25 / 500)  # quadrant centres are 25 mm from the centre
    cu, cv = 31.5, 23.5
    at = {"top_left": (cv - r, cu - r), "top_right": (cv - r, cu + r),
          "bottom_left": (cv + r, cu - r), "bottom_right": (cv + r, cu + r)}
    for name, (v, u) in at.items():
        np.testing.assert_array_equal(out.rgb[int(v + 0.5), int(u + 0.5)], QUADRANTS[name], err_msg=name)


def test_sample_texture_bilinear_and_wrap():
    tex = np.zeros((2, 2, 3), dtype=np.uint8)
    tex[0, 0] = (255, 0, 0)  # top-left texel, centre at uv (0.25, 0.75)
    tex[0, 1] = (0, 255, 0)
    got = sample_texture(tex, np.array([[0.25, 0.75], [0.5, 0.75], [0.25, 0.25], [0.0, 1.0]]))
    np.testing.assert_allclose(got, [[1, 0, 0], [0.5, 0.5, 0], [0, 0, 0], [1, 0, 0]], atol=1e-6)
    far = np.array([[1.25, 0.75], [-0.75, 0.75]])
    np.testing.assert_allclose(sample_texture(tex, far, wrap="repeat"), [[1, 0, 0], [1, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(sample_texture(tex, far, wrap="clamp"), [[0, 1, 0], [1, 0, 0]], atol=1e-6)
    with pytest.raises(ValueError, match=r"uv should be \(M, 2\), got \(2,\)"):
        sample_texture(tex, np.array([0.5, 0.5]))
    with pytest.raises(ValueError, match="uint8"):
        sample_texture(tex.astype(np.float32), far)


def test_vertex_colours_interpolate():
    colours = np.array([[255, 0, 0, 255], [0, 0, 255, 255], [0, 0, 255, 255], [255, 0, 0, 255]], dtype=np.uint8)
    mesh = quad(50.0, vertex_colors=colours)  # red at x = -50, blue at x = +50
    model = RenderModel.from_mesh(mesh)
    assert model.colour_source == "vertex"
    out = render([(model, LOOK_AT_PLUS_Z, [0, 0, 500.0])], K, (H, W), light=FLAT)
    row = 23
    for u in range(24, 40):
        x_mm = (u - K[0, 2]) / 90 * 500  # camera x = model x for this pose
        f = (x_mm + 50) / 100
        np.testing.assert_allclose(out.rgb[row, u], [255 * (1 - f), 0, 255 * f], atol=1.0)


def test_face_colours_and_default_grey():
    box = trimesh.creation.box(extents=(100.0, 100.0, 100.0))
    box.visual.face_colors = np.tile([10, 200, 30, 255], (len(box.faces), 1))
    out = render([(RenderModel.from_mesh(box), EYE, [0, 0, 500.0])], K, (H, W), light=FLAT)
    np.testing.assert_array_equal(out.rgb[23, 31], [10, 200, 30])
    grey = render([(cube(), EYE, [0, 0, 500.0])], K, (H, W), light=FLAT)
    np.testing.assert_array_equal(grey.rgb[23, 31], [178, 178, 178])  # 0.7 * 255 = 178.5, rounded to even


def test_background_where_nothing_is_hit():
    bg = np.full((H, W, 3), 77, dtype=np.uint8)
    out = render([(cube(), EYE, [0, 0, 500.0])], K, (H, W), background=bg)
    np.testing.assert_array_equal(out.rgb[~out.masks[0]], 77)
    assert (out.rgb[out.masks[0]] != 77).any()
    black = render([(cube(), EYE, [0, 0, 500.0])], K, (H, W))
    assert (black.rgb[~black.masks[0]] == 0).all()


# -- lighting ---------------------------------------------------------------------------------------------

def brightness(light: Light, R=EYE) -> float:
    out = render([(RenderModel.from_mesh(quad(2000.0)), R, [0, 0, 500.0])], K, (H, W), light=light)
    return float(out.rgb[23, 31, 0])


def test_lighting_lambert_and_ambient_floor():
    grey = 0.7 * 255
    assert brightness(Light(direction_cam=(0, 0, 1))) == pytest.approx(grey, abs=1)  # towards the surface
    # Light travelling towards the camera hits the far side: only the ambient floor is left.
    assert brightness(Light(direction_cam=(0, 0, -1))) == pytest.approx(grey * 0.35, abs=1)
    assert brightness(Light(direction_cam=(1, 0, 0))) == pytest.approx(grey * 0.35, abs=1)  # grazing
    oblique = Light(direction_cam=(np.sin(np.pi / 3), 0, np.cos(np.pi / 3)))
    assert brightness(oblique) == pytest.approx(grey * (0.35 + 0.65 * 0.5), abs=1)
    red = Light(colour=(1.0, 0.0, 0.0), ambient=0.2, diffuse=0.5)
    out = render([(cube(), EYE, [0, 0, 500.0])], K, (H, W), light=red)
    np.testing.assert_allclose(out.rgb[23, 31], [grey * 0.7, 0, 0], atol=1)


def test_lighting_is_two_sided():
    light = Light(direction_cam=(0.3, 0.2, 1.0))
    assert brightness(light, EYE) == brightness(light, LOOK_AT_PLUS_Z)


def test_face_turned_away_from_light_is_darker():
    # A cube turned 45 degrees about y shows two faces; light along the left face's inward normal.
    R = Rotation.from_euler("y", 45, degrees=True).as_matrix()
    light = Light(direction_cam=(np.sqrt(0.5), 0.0, np.sqrt(0.5)))
    out = render([(cube(100.0), R, [0, 0, 500.0])], K, (H, W), light=light)
    left, right = out.rgb[23, 31 - 6, 0], out.rgb[23, 31 + 6, 0]
    assert left > right
    assert left == pytest.approx(178.5, abs=1) and right == pytest.approx(178.5 * 0.35, abs=1)


def test_light_validation():
    assert np.allclose(Light(direction_cam=(0, 0, 5)).direction_cam, (0, 0, 1))
    with pytest.raises(ValueError, match="zero"):
        Light(direction_cam=(0, 0, 0))
    with pytest.raises(ValueError, match=r"\(3,\)"):
        Light(direction_cam=(0, 1))


# -- partly outside, behind the camera ---------------------------------------------------------------------

def test_objects_partly_outside_the_image_match_a_crop():
    """Rendering into a larger canvas with a shifted principal point and cropping must give the same."""
    model = RenderModel.from_file(DEMO / "can" / "can.obj")
    items = [(model, Rotation.from_euler("xz", [70, 30], degrees=True).as_matrix(), [-140.0, 60.0, 400.0]),
             (cube(80.0), Rotation.from_euler("y", 30, degrees=True).as_matrix(), [150.0, -90.0, 500.0])]
    out = render(items, K, (H, W))
    assert out.masks[0][:, 0].any() and out.masks[1][:, -1].any()  # both cut by the image border
    pad = 30
    K_big = K.copy()
    K_big[:2, 2] += pad
    big = render(items, K_big, (H + 2 * pad, W + 2 * pad))
    crop = (slice(pad, pad + H), slice(pad, pad + W))
    np.testing.assert_array_equal(out.depth_mm, big.depth_mm[crop])
    np.testing.assert_array_equal(out.rgb, big.rgb[crop])
    np.testing.assert_array_equal(out.masks, big.masks[(slice(None),) + crop])
    assert big.masks.sum() > out.masks.sum()


def test_object_behind_the_camera_is_not_drawn():
    out = render([(cube(), EYE, [0, 0, -500.0]), (cube(), EYE, [5000.0, 0, 500.0])], K, (H, W))
    assert not out.masks.any() and (out.depth_mm == 0).all() and (out.instance_ids == -1).all()


def test_object_reaching_behind_the_camera():
    # A long plank along the optical axis from z = -300 to z = +900, below the camera: only its front
    # part can be seen, where its top face (y = 40 in the camera) has depth z = 40 * fy / (v - cy).
    plank = RenderModel.from_mesh(trimesh.creation.box(extents=(100.0, 40.0, 1200.0)))
    out = render([(plank, EYE, [0.0, 60.0, 300.0])], K, (H, W))
    v = np.arange(H)
    rows = (v - K[1, 2]) > 90 * 40 / 900 + 1  # rows whose centre ray meets the top face before z = 900
    col = out.depth_mm[:, 31]
    np.testing.assert_allclose(col[rows], 40 * 90 / (v[rows] - K[1, 2]), atol=1e-3)
    assert out.masks[0][-1].any()  # it reaches the bottom of the image


def test_camera_inside_a_box_sees_its_walls():
    out = render([(cube(1000.0), EYE, [0.0, 0.0, 0.0])], K, (H, W))
    assert out.masks[0].all()
    np.testing.assert_allclose(out.depth_mm, 500.0, atol=1e-3)  # the far wall, seen from inside


# -- API --------------------------------------------------------------------------------------------------

def test_render_depth_equals_render_and_empty_scene():
    items, out = two_cubes()
    np.testing.assert_array_equal(render_depth(items, K, (H, W)), out.depth_mm)
    empty = render([], K, (H, W))
    assert empty.masks.shape == (0, H, W) and (empty.instance_ids == -1).all() and not empty.rgb.any()


def test_translation_as_a_column_is_accepted():
    a = render_depth([(cube(), EYE, np.array([[0.0], [0.0], [500.0]]))], K, (H, W))
    np.testing.assert_array_equal(a, render_depth([(cube(), EYE, [0.0, 0.0, 500.0])], K, (H, W)))


@pytest.mark.parametrize("bad_K", [np.eye(3)[:2], np.zeros((3, 3)), np.full((3, 3), np.nan)])
def test_bad_K(bad_K):
    with pytest.raises(ValueError, match="K should be"):
        render([(cube(), EYE, [0, 0, 500.0])], bad_K, (H, W))


def test_bad_K_names_shapes():
    with pytest.raises(ValueError, match=r"\(3, 3\).*\(2, 3\)"):
        render_depth([], np.eye(3)[:2], (H, W))


@pytest.mark.parametrize("hw", [(48,), (0, 64), (48.0, 64.0), (48, 64, 3), (True, 5)])
def test_bad_image_hw(hw):
    with pytest.raises(ValueError, match="image_hw"):
        render([], K, hw)


def test_bad_poses_and_items():
    model = cube()
    with pytest.raises(ValueError, match=r"R_cam_obj should be \(3, 3\), got \(3, 4\)"):
        render([(model, np.eye(3, 4), [0, 0, 500.0])], K, (H, W))
    with pytest.raises(ValueError, match="not a rotation"):
        render([(model, 2 * EYE, [0, 0, 500.0])], K, (H, W))
    with pytest.raises(ValueError, match="not a rotation"):
        render([(model, np.diag([1.0, 1.0, -1.0]), [0, 0, 500.0])], K, (H, W))  # a mirror
    with pytest.raises(ValueError, match=r"t_cam_obj_mm should be \(3,\), got \(2,\)"):
        render([(model, EYE, [0, 500.0])], K, (H, W))
    with pytest.raises(ValueError, match="elements"):
        render([(model, EYE)], K, (H, W))
    with pytest.raises(TypeError, match="RenderModel"):
        render([(trimesh.creation.box(), EYE, [0, 0, 500.0])], K, (H, W))
    with pytest.raises(ValueError, match=r"background should be \(48, 64, 3\) uint8"):
        render([(model, EYE, [0, 0, 500.0])], K, (H, W), background=np.zeros((H, W), np.uint8))


def test_bad_model_inputs():
    with pytest.raises(ValueError, match=r"vertices_mm should be \(V, 3\)"):
        RenderModel(np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="faces index"):
        RenderModel(np.zeros((3, 3)), [[0, 1, 5]])
    with pytest.raises(ValueError, match="wrap"):
        RenderModel.from_mesh(trimesh.creation.box(), wrap="mirror")
    with pytest.raises(TypeError, match="Trimesh"):
        RenderModel.from_mesh("box.obj")


# -- real meshes ------------------------------------------------------------------------------------------

def test_demo_box_letter_face_reads_as_its_texture():
    """The box's top face (letter K) seen from above, model +y up, against its texture rectangle: the
    rendered face must match the atlas (not flipped, not mirrored), better than any flip of it."""
    model = RenderModel.from_file(DEMO / "box" / "box.obj")
    Kb = np.array([[400.0, 0, 63.5], [0, 400.0, 41.5], [0, 0, 1]])  # 120 x 80 mm face at 400 mm: 120 x 80 px
    out = render([(model, LOOK_AT_PLUS_Z, [0, 0, 425.0])], Kb, (84, 128), light=FLAT)
    face = out.rgb[4:80, 6:122].astype(np.float64)  # inner 116 x 76 px of the face
    # The top face rectangle sits at the atlas's (8, 8) px corner, 240 x 160 px for 120 x 80 mm.
    atlas = np.asarray(Image.open(DEMO / "box" / "box_texture.png").convert("RGB"))
    rect = np.asarray(Image.fromarray(atlas[8:168, 8:248]).resize((120, 80), Image.BILINEAR), dtype=np.float64)
    want = rect[2:78, 2:118]
    err = np.abs(face - want).mean()
    assert err < 8  # about 2 grey levels: resampling differences only
    assert err < np.abs(face - want[::-1]).mean() / 4 and err < np.abs(face - want[:, ::-1]).mean() / 4


def test_real_ycb_mesh_at_a_typical_pose():
    model = RenderModel.from_file(ycb_mesh("004_sugar_box"))
    assert model.colour_source == "texture"
    K_ycb = np.array([[572.0, 0, 320.0], [0, 572.0, 240.0], [0, 0, 1]])
    R = Rotation.from_euler("xyz", [90, 0, 90], degrees=True).as_matrix()
    out = render([(model, R, [0.0, 0.0, 600.0])], K_ycb, (480, 640))
    visible = out.masks_visib[0]
    assert 5_000 < visible.sum() < 100_000
    z = out.depth_mm[visible]
    assert z.min() > 600 - 100 and z.max() < 600 + 100
    assert out.rgb[visible].std(axis=0).min() > 10  # textured, not flat


# -- shadows and highlights --------------------------------------------------------------------------------

def _floor_and_cube():
    """A 400 mm grey floor facing the camera at z = 600 mm and a 60 mm cube in front of it (z 440-500),
    lit from 30 degrees off the optical axis, towards +x: the shadow falls to the right of the cube."""
    floor = RenderModel.from_mesh(quad(200.0))
    items = [(cube(60.0), EYE, np.array([0.0, 0.0, 470.0])), (floor, LOOK_AT_PLUS_Z, np.array([0.0, 0.0, 600.0]))]
    a = np.radians(30.0)
    return items, Light(direction_cam=(np.sin(a), 0.0, np.cos(a)), ambient=0.3, diffuse=0.7), np.tan(a)


def test_shadows_darken_what_the_light_cannot_reach():
    items, light, tan_a = _floor_and_cube()
    plain = render(items, K, (H, W), light=light)
    shaded = render(items, K, (H, W), light=light, shadows=True)
    floor_px = plain.instance_ids == 1
    # A floor point (x, y, 600) is in shadow when its ray to the light crosses the cube: at depth z its x is
    # x - (600 - z) tan(a), inside +-30 mm for some z in [440, 500], and |y| < 30.
    rays = pixel_rays(K, H, W)
    pts = rays * (600.0 / rays[..., 2:3])
    x, y = pts[..., 0], pts[..., 1]
    under = floor_px & (x > -30 + 100 * tan_a + 1) & (x < 30 + 160 * tan_a - 1) & (np.abs(y) < 29.0)
    away = floor_px & ~((x > -30 + 100 * tan_a - 1) & (x < 30 + 160 * tan_a + 1) & (np.abs(y) < 31.0))
    assert under.sum() > 20 and away.sum() > 100
    grey = 0.7 * 255
    np.testing.assert_allclose(shaded.rgb[under][:, 0], grey * 0.3, atol=1)
    np.testing.assert_allclose(shaded.rgb[away][:, 0], grey * (0.3 + 0.7 * np.cos(np.radians(30))), atol=1)
    np.testing.assert_array_equal(plain.rgb[away], shaded.rgb[away])
    assert (plain.rgb[under][:, 0] > grey * 0.8).all()  # without shadows the same pixels are lit
    # The cube's own faces are lit as before (no face shadows itself), the masks and depth are the same.
    np.testing.assert_array_equal(plain.rgb[plain.instance_ids == 0], shaded.rgb[plain.instance_ids == 0])
    np.testing.assert_array_equal(plain.depth_mm, shaded.depth_mm)
    # Left out of the casters, the cube shadows nothing.
    uncast = render(items, K, (H, W), light=light, shadows=True, casters=[1])
    np.testing.assert_array_equal(uncast.rgb, plain.rgb)
    with pytest.raises(ValueError, match="casters"):
        render(items, K, (H, W), light=light, shadows=True, casters=[2])


def test_blinn_phong_highlight_where_the_half_vector_meets_the_normal():
    # Head light: the half vector is the view direction, so the highlight sits where the floor faces the
    # camera (the image centre) and fades towards the borders; specular 0 is plain Lambert.
    floor = RenderModel.from_mesh(quad(400.0))
    items = [(floor, LOOK_AT_PLUS_Z, np.array([0.0, 0.0, 300.0]))]
    base = dict(direction_cam=(0.0, 0.0, 1.0), ambient=0.0, diffuse=0.5)
    lambert = render(items, K, (H, W), light=Light(**base)).rgb[..., 0].astype(float)
    shiny = render(items, K, (H, W), light=Light(**base, specular=0.4, shininess=50.0)).rgb[..., 0].astype(float)
    assert (shiny >= lambert).all()
    extra = shiny - lambert
    # At the image centre n.h is almost 1: the highlight is the full 0.4 (clipped at 255).
    assert extra[23, 31] == pytest.approx(min(255 - lambert[23, 31], 0.4 * 255), abs=2)
    # A pixel 30 px off-centre sees the floor at atan(30 / 90) off its normal: (cos(theta / 2)) ** 50 smaller.
    theta = np.arctan(np.hypot(30.0, 0.5) / 90.0)
    assert extra[23, 1] == pytest.approx(0.4 * 255 * np.cos(theta / 2) ** 50, abs=2)
    with pytest.raises(ValueError, match="specular"):
        Light(specular=-0.1)
    with pytest.raises(ValueError, match="shininess"):
        Light(shininess=0.0)
