"""Server-side picking, display decimation, FPS fill and the label preview of the authoring app."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from kppaf_core.objects.fps import fps_keypoints
from kppaf_core.config import LabelConfig
from kppaf_core.objects.mesh import surface_distance
from kppaf_core.data.render import RenderModel

from kppaf_app.picking import Picker, decimate, pick_sphere, transform_from_node
from kppaf_app.preview import CameraParams, label_preview, label_sliders, random_camera, render_view
from kppaf_app.sampling import fps_fill, fps_replace


def quat_about(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([np.cos(angle / 2), *(np.sin(angle / 2) * axis)])


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=50.0)
    return mesh, Picker(RenderModel(np.asarray(mesh.vertices), np.asarray(mesh.faces)), mesh)


def test_node_transform_matches_a_reference_rotation():
    q = quat_about((1, 2, 3), 0.7)
    T = transform_from_node(np.array([1.0, 2, 3]), q, 2.0)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat([*q[1:], q[0]]).as_matrix()  # scipy: x, y, z, w
    np.testing.assert_allclose(T[:3, :3], 2.0 * R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    with pytest.raises(ValueError, match="uniform scale"):
        transform_from_node(np.zeros(3), q, (1.0, 2.0, 1.0))


@pytest.mark.parametrize("scale", [1.0, 0.001])
def test_pick_undoes_the_scene_transform(sphere, scale):
    mesh, picker = sphere
    rng = np.random.default_rng(0)
    q = quat_about(rng.normal(size=3), 1.1)
    T = transform_from_node(np.array([10.0, -20.0, 5.0]) * scale, q, scale)
    for _ in range(20):
        target_obj = trimesh.sample.sample_surface(mesh, 1, seed=int(rng.integers(1 << 30)))[0][0]
        target_world = T[:3, :3] @ target_obj + T[:3, 3]
        # From 200 mm (object frame) outside the sphere, straight above the target.
        origin = target_world + T[:3, :3] @ (target_obj / np.linalg.norm(target_obj)) * 200
        hit = picker.pick(origin, target_world - origin, T)
        assert hit is not None
        np.testing.assert_allclose(hit.xyz_obj, target_obj, atol=1e-6)
        assert surface_distance(mesh, hit.xyz_obj[None])[0] < 1e-6
        p = hit.barycentric @ mesh.vertices[mesh.faces[hit.face]]
        np.testing.assert_allclose(p, hit.xyz_obj, atol=1e-6)
        assert hit.distance == pytest.approx(np.linalg.norm(target_world - origin), rel=1e-9)
    assert picker.pick(np.array([0, 0, 1000.0]), np.array([0, 0, 1.0]), np.eye(4)) is None  # away from it
    with pytest.raises(ValueError, match="non-zero"):
        picker.pick(np.zeros(3), np.zeros(3), np.eye(4))


def test_pick_sphere_finds_the_first_sphere_on_the_ray():
    centres = np.array([[0.0, 0, 0], [0, 0, 50], [30, 0, 0]])
    T = transform_from_node(np.array([5.0, 0, 0]), np.array([1.0, 0, 0, 0]), 2.0)  # world = 2 * obj + (5, 0, 0)
    i, dist = pick_sphere(np.array([5.0, 0, 1000]), np.array([0, 0, -1.0]), centres, 3.0, T)
    assert i == 1 and dist == pytest.approx(1000 - 2 * 53)
    assert pick_sphere(np.array([5.0, 20, 1000]), np.array([0, 0, -1.0]), centres, 3.0, T) is None
    assert pick_sphere(np.array([5.0, 0, 1000]), np.array([0, 0, 1.0]), centres, 3.0, T) is None  # behind
    assert pick_sphere(np.zeros(3), np.array([1.0, 0, 0]), np.zeros((0, 3)), 3.0, T) is None


def test_big_meshes_are_decimated_for_display_only():
    mesh = trimesh.creation.icosphere(subdivisions=7, radius=50.0)  # 327,680 faces
    colours = (np.abs(mesh.vertices) / 50 * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colours)
    small = decimate(mesh, 40_000)
    assert 0.5 * 40_000 < len(small.faces) <= 40_000
    assert surface_distance(mesh, small.vertices).max() < 1.0  # the shape is kept (mm)
    assert small.visual.kind == "vertex"
    # Colours are kept: each display vertex has about the colour of the full mesh near it.
    near = mesh.kdtree.query(small.vertices)[1]
    err = np.abs(small.visual.vertex_colors[:, :3].astype(int) - colours[near].astype(int)).mean()
    assert err < 10
    assert decimate(small, 10**6) is small


def test_fps_replace_is_kppaf_fps_and_fill_keeps_what_is_there(sphere):
    mesh, _ = sphere
    xyz, faces, bary = fps_replace(mesh, 8, seed=3, num_samples=5000)
    ref = fps_keypoints(mesh, 8, seed=3, num_samples=5000)
    np.testing.assert_array_equal(xyz, ref[0])
    existing = xyz[:3]
    new, new_faces, new_bary = fps_fill(mesh, existing, 8, seed=3, num_samples=5000)
    assert new.shape == (5, 3) and new_faces.shape == (5,) and new_bary.shape == (5, 3)
    assert surface_distance(mesh, new).max() < 1e-6
    # Each new point is far from the existing ones (FPS from them): farther than the typical spacing.
    d = np.linalg.norm(new[:, None] - existing[None], axis=-1).min(axis=1)
    assert d.min() > 30.0
    assert fps_fill(mesh, xyz, 8)[0].shape == (0, 3)
    with pytest.raises(ValueError, match="at least 1"):
        fps_replace(mesh, 0)


def test_preview_renders_with_the_exact_K_and_draws_the_training_labels():
    mesh = trimesh.creation.box(extents=(100.0, 100.0, 100.0))
    model = RenderModel.from_mesh(mesh)
    # The principal point deliberately off the image centre.
    params = CameraParams(fx=500, fy=520, cx=300, cy=260, width=640, height=480, azimuth_deg=20,
                          elevation_deg=30, roll_deg=10, distance_mm=600)
    rgb, depth, R, t = render_view(model, params, np.zeros(3))
    assert rgb.shape == (480, 640, 3) and depth.shape == (480, 640)
    # The object centre projects onto the principal point.
    uv = params.K() @ (R @ np.zeros(3) + t)
    np.testing.assert_allclose(uv[:2] / uv[2], [300, 260], atol=1e-9)
    assert depth[260, 300] > 0 and depth[5, 5] == 0
    xyz = np.asarray(mesh.vertices)
    edges = np.array([[0, 1], [1, 3], [3, 2], [2, 0]])
    pv = label_preview(rgb, depth, R, t, params.K(), xyz, edges, sigma_px=5.0, paf_width_cells=1.5)
    assert pv.heatmaps.shape == (9, 60, 80) and pv.pafs.shape == (8, 60, 80)
    assert pv.image.shape == (960, 640, 3)  # heatmaps above, PAFs below
    from kppaf_core.learning.labels import labels_from_poses

    heat, paf, _ = labels_from_poses(xyz, R[None], t[None], params.K(), edges, image_hw=(480, 640),
                                     cfg=LabelConfig(sigma_px=5.0, paf_width_cells=1.5))
    np.testing.assert_array_equal(pv.heatmaps, heat)
    np.testing.assert_array_equal(pv.pafs, paf)
    assert 3 <= pv.visible.sum() < 8  # a box shows some corners, never all
    wider = label_preview(rgb, depth, R, t, params.K(), xyz, edges, sigma_px=10.0, show="heatmaps")
    assert (wider.heatmaps[:-1] > 0.5).sum() > (pv.heatmaps[:-1] > 0.5).sum()
    assert wider.image.shape == (480, 640, 3)
    with pytest.raises(ValueError, match="multiples of the stride"):
        CameraParams(width=630).check()


def test_label_sliders_set_label_config_fields_within_their_ranges():
    from kppaf_core.config import field_range

    sliders = label_sliders()
    assert set(sliders) == {"sigma_px", "paf_width_cells"}
    for name, s in sliders.items():
        rng = field_range(LabelConfig, name)  # the allowed range is the config's
        assert rng.contains(s.min) and rng.contains(s.max) and s.min <= s.value <= s.max
        assert s.value == getattr(LabelConfig(), name)  # starts at the training default
    with pytest.raises(ValueError, match="labels.sigma_px"):
        label_preview(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8)), np.eye(3), np.array([0, 0, 500.0]),
                      np.eye(3), np.zeros((0, 3)), np.zeros((0, 2)), sigma_px=0.0)


@pytest.mark.parametrize("drop_occluded", [False, True])
def test_preview_labels_are_what_training_draws_from_the_same_view(tmp_path, drop_occluded):
    # The rendered view written as a BOP frame and read back by the training dataset: its labels must be the
    # preview's, also for keypoints the view hides (the far corners) or does not show (one beside the image).
    import cv2

    from kppaf_core.config import DataConfig
    from kppaf_core.data.bop import Frame, Instance
    from kppaf_core.learning.dataset import ObjectSpec, PoseDataset

    model = RenderModel.from_mesh(trimesh.creation.box(extents=(100.0, 100.0, 100.0)))
    params = CameraParams(fx=500, fy=500, cx=80, cy=60, width=160, height=120, azimuth_deg=20,
                          elevation_deg=30, roll_deg=10, distance_mm=600)
    rgb, depth, R, t = render_view(model, params, np.zeros(3))
    corners = np.array([[x, y, z] for z in (-50, 50) for x, y in ((50, 50), (-50, 50), (-50, -50), (50, -50))])
    beside = R.T @ (np.array([103.2, 0.0, 600.0]) - t)  # u = 166: 6 px right of the image
    xyz = np.vstack([corners, beside])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6],
                      [3, 7], [0, 8], [8, 3]])
    pv = label_preview(rgb, depth, R, t, params.K(), xyz, edges, sigma_px=5.0, paf_width_cells=1.5,
                       drop_occluded=drop_occluded)
    assert pv.uv_px[8, 0] == pytest.approx(166.0) and 0 < pv.visible[:8].sum() < 8 and not pv.visible[8]

    cv2.imwrite(str(tmp_path / "rgb.png"), rgb[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "depth.tif"), depth.astype(np.float32))  # float mm, read back exactly
    frame = Frame(split="train", scene_id=1, im_id=0, K=params.K(), depth_scale=1.0, rgb_path=tmp_path / "rgb.png",
                  depth_path=tmp_path / "depth.tif", instances=(Instance(obj_id=1, gt_id=0, R_cam_obj=R,
                                                                         t_cam_obj_mm=t),))
    cfg = LabelConfig(sigma_px=5.0, paf_width_cells=1.5, occluded="drop" if drop_occluded else "keep")
    data = DataConfig(input_hw=(params.height, params.width), augment=False)
    sample = PoseDataset([frame], [ObjectSpec(obj_id=1, xyz_mm=xyz, edges=edges)], data=data, labels=cfg,
                         train=False)[0]
    np.testing.assert_array_equal(sample["heatmaps"], pv.heatmaps)
    np.testing.assert_array_equal(sample["pafs"], pv.pafs)
    # "drop" leaves out what the view hides or does not show; "keep" draws the inside part of the outside blob.
    assert bool(pv.heatmaps[8].any()) is not drop_occluded
    if drop_occluded:
        hidden = np.flatnonzero(~pv.visible[:8])
        assert not pv.heatmaps[hidden].any()


def test_random_views_keep_K_and_look_at_the_object():
    base = CameraParams()
    rng = np.random.default_rng(0)
    views = [random_camera(base, 170.0, rng) for _ in range(50)]
    assert all((v.fx, v.fy, v.cx, v.cy, v.width, v.height) == (base.fx, base.fy, base.cx, base.cy, base.width,
                                                                 base.height) for v in views)
    el = np.array([v.elevation_deg for v in views])
    assert el.min() < -30 and el.max() > 30
    for v in views[:5]:
        R, t = v.pose(np.array([1.0, 2.0, 3.0]))
        uv = v.K() @ (R @ np.array([1.0, 2.0, 3.0]) + t)
        np.testing.assert_allclose(uv[:2] / uv[2], [v.cx, v.cy], atol=1e-6)


def test_mesh_scene_decimates_from_the_threshold_but_picks_on_the_full_mesh(tmp_path):
    from kppaf_app.picking import MeshScene
    from kppaf_core.objects.mesh import load_mesh

    path = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=5, radius=40.0).export(path)  # 20,480 faces
    loaded = load_mesh(path, "mm")
    scene = MeshScene.prepare(loaded, decimate_from=20_480, display_faces=2_000)
    assert scene.decimated and len(scene.display.faces) <= 2_000
    assert len(scene.picker.mesh.faces) == 20_480 and scene.picker.mesh is loaded.mesh
    hit = scene.picker.pick(np.array([0, 0, 200.0]), np.array([0.01, 0.02, -1.0]), np.eye(4))
    assert surface_distance(loaded.mesh, hit.xyz_obj[None])[0] < 1e-6  # on the full surface, not the coarse one
    assert scene.diameter_mm == pytest.approx(80.0, rel=1e-3)
    assert not MeshScene.prepare(loaded).decimated


def test_preview_panel_is_cropped_to_the_object_captioned_and_marks_hidden_keypoints():
    mesh = trimesh.creation.box(extents=(100.0, 100.0, 100.0))
    model = RenderModel.from_mesh(mesh)
    params = CameraParams(fx=500, fy=500, cx=320, cy=240, width=640, height=480, azimuth_deg=20,
                          elevation_deg=30, roll_deg=10, distance_mm=900)
    rgb, depth, R, t = render_view(model, params, np.zeros(3))
    xyz = np.asarray(mesh.vertices)
    pv = label_preview(rgb, depth, R, t, params.K(), xyz, np.array([[0, 1], [1, 3]]))
    x0, y0, x1, y1 = pv.crop
    ys, xs = np.nonzero(depth > 0)
    assert x0 <= xs.min() and xs.max() < x1 and y0 <= ys.min() and ys.max() < y1  # the whole object
    assert (x1 - x0) < 0.6 * params.width  # and little else: a 100 mm box at 0.9 m
    from kppaf_app.preview import PANEL_WIDTH

    assert pv.panel.shape[1] == PANEL_WIDTH and pv.panel.shape[0] > 2 * 26  # two captioned panels
    assert (pv.panel[:26] == 25).mean() > 0.8 and (pv.panel[:26] > 200).any()  # a caption bar with text
    # Visible keypoints are filled white dots, hidden ones grey rings: the centre pixel tells them apart.
    f = PANEL_WIDTH / (x1 - x0)
    for k in range(len(xyz)):
        u, v = np.round((pv.uv_px[k] - [x0, y0]) * f).astype(int)
        centre = pv.panel[26 + v, u]
        assert (centre > 240).all() == bool(pv.visible[k]), k
