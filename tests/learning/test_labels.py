from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from kppaf_core.geometry import project
from kppaf_core.config import LabelConfig
from kppaf_core.learning.labels import (
    keypoint_visibility,
    labels_from_poses,
    map_shape,
    render_labels,
    render_labels_multi,
    to_map_coords,
)
from kppaf_core.reference import render_labels_reference

RING = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])
HW = (96, 128)  # 12 x 16 cells: small enough for the reference loop


def cell_px(i: float, j: float, stride: int = 8) -> list[float]:
    """Input pixel (x, y) of the centre of cell (i, j)."""
    return [j * stride + stride / 2 - 0.5, i * stride + stride / 2 - 0.5]


def one(*pts: list[float]) -> np.ndarray:
    """(1, K, 2) keypoints of one instance."""
    return np.array([pts], dtype=np.float64)


def random_class(rng: np.random.Generator, n_inst: int, hw: tuple[int, int] = HW):
    """Instances spread over and beyond the image, some keypoints hidden (NaN), edges that share keypoints."""
    h, w = hw
    uv = rng.uniform([-30, -30], [w + 30, h + 30], size=(n_inst, 8, 2))
    visible = rng.random((n_inst, 8)) > 0.2
    uv[0, :2] = [[w + 4, h / 2], [-5, -6]]  # just outside two borders, visible
    visible[0, :2] = True
    if n_inst >= 2:  # a near copy of instance 0: the same edges overlap on the same channels
        uv[1] = uv[0] + rng.normal(scale=3.0, size=(8, 2))
        visible[1] = True
    uv[~visible] = np.nan
    return uv, visible, RING


def assert_same(got, want):
    for g, r in zip(got, want):
        assert g.shape == r.shape and g.dtype == np.float32
        np.testing.assert_allclose(g, r, atol=1e-5, rtol=0)


# --- shapes, dtypes, errors ---------------------------------------------------------------------------------


def test_shapes_and_dtypes():
    heat, paf = render_labels(np.zeros((2, 8, 2)), np.ones((2, 8), bool), RING, image_hw=(480, 640))
    assert heat.shape == (9, 60, 80) and paf.shape == (24, 60, 80)
    assert heat.dtype == np.float32 and paf.dtype == np.float32
    assert map_shape((480, 640), 8) == (60, 80)
    # No instances: no blobs, background everywhere, no PAF; no edges: no PAF channels.
    heat, paf = render_labels(np.zeros((0, 8, 2)), np.zeros((0, 8), bool), RING, image_hw=HW)
    assert heat.shape == (9, 12, 16) and np.all(heat[:8] == 0) and np.all(heat[8] == 1) and not paf.any()
    heat, paf = render_labels(one([10, 10]), np.ones((1, 1), bool), np.zeros((0, 2), int), image_hw=HW)
    assert heat.shape == (2, 12, 16) and paf.shape == (0, 12, 16)


def test_input_errors():
    ok = dict(image_hw=HW)
    uv, vis = np.zeros((1, 8, 2)), np.ones((1, 8), bool)
    with pytest.raises(ValueError, match=r"uv_px should be \(I, K, 2\), got \(8, 2\)"):
        render_labels(np.zeros((8, 2)), vis, RING, **ok)
    with pytest.raises(ValueError, match=r"uv_px should be \(I, K, 2\), got \(1, 8, 3\)"):
        render_labels(np.zeros((1, 8, 3)), vis, RING, **ok)
    with pytest.raises(ValueError, match=r"visible should be \(I, K\) = \(1, 8\), got \(8,\)"):
        render_labels(uv, np.ones(8, bool), RING, **ok)
    with pytest.raises(ValueError, match=r"edges should index keypoints in \[0, 8\)"):
        render_labels(uv, vis, np.array([[0, 8]]), **ok)
    with pytest.raises(ValueError, match=r"edges should index keypoints"):
        render_labels(uv, vis, np.array([[-1, 2]]), **ok)
    with pytest.raises(ValueError, match=r"edges should be \(E, 2\), got \(12, 3\)"):
        render_labels(uv, vis, np.zeros((12, 3), int), **ok)
    with pytest.raises(ValueError, match="integer"):
        render_labels(uv, vis, RING.astype(float), **ok)
    with pytest.raises(ValueError, match=r"\(H, W\) = \(100, 128\) should be divisible by the stride 8"):
        render_labels(uv, vis, RING, image_hw=(100, 128))
    with pytest.raises(ValueError, match="finite"):
        render_labels(np.full((1, 8, 2), np.nan), vis, RING, **ok)
    with pytest.raises(ValueError, match="boolean"):
        render_labels(uv, np.full((1, 8), 0.5), RING, **ok)
    with pytest.raises(ValueError, match="class 1: edges"):
        render_labels_multi([(uv, vis, RING), (uv, vis, RING + 1)], **ok)
    with pytest.raises(ValueError, match="at least one class"):
        render_labels_multi([], **ok)
    with pytest.raises(ValueError, match="sigma_px"):
        LabelConfig(sigma_px=0.0)
    with pytest.raises(ValueError, match="occluded"):
        LabelConfig(occluded="hide")  # type: ignore[arg-type]


# --- the two implementations agree ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("n_inst", [1, 3])
def test_vectorised_matches_reference(seed, n_inst):
    uv, vis, edges = random_class(np.random.default_rng(seed), n_inst)
    args = (uv, vis, edges)
    assert_same(render_labels(*args, image_hw=HW), render_labels_reference(*args, image_hw=HW))


def test_vectorised_matches_reference_other_settings():
    rng = np.random.default_rng(7)
    cfg = LabelConfig(stride=4, sigma_px=3.0, exp_cut=2.0, paf_width_cells=2.5)
    uv, vis, edges = random_class(rng, 3, hw=(48, 64))
    assert_same(render_labels(uv, vis, edges, image_hw=(48, 64), cfg=cfg),
                render_labels_reference(uv, vis, edges, image_hw=(48, 64), cfg=cfg))


def test_multi_class_matches_reference_per_class():
    rng = np.random.default_rng(3)
    classes = [random_class(rng, 2), random_class(rng, 1)]
    classes[1] = (classes[1][0][:, :5], classes[1][1][:, :5], np.array([[0, 1], [1, 2], [3, 4]]))
    heat, paf = render_labels_multi(classes, image_hw=HW)
    refs = [render_labels_reference(*c, image_hw=HW) for c in classes]
    keypoints = np.concatenate([h[:-1] for h, _ in refs])  # (8 + 5, Hm, Wm)
    assert heat.shape == (14, 12, 16) and paf.shape == (2 * 12 + 2 * 3, 12, 16)
    np.testing.assert_allclose(heat[:-1], keypoints, atol=1e-5)
    np.testing.assert_allclose(heat[-1], np.maximum(1 - keypoints.max(axis=0), 0), atol=1e-5)
    np.testing.assert_allclose(paf, np.concatenate([p for _, p in refs]), atol=1e-5)


def test_multi_class_channel_counts():
    rng = np.random.default_rng(0)
    for n_classes in (1, 3):
        classes = [random_class(rng, 1, hw=(480, 640)) for _ in range(n_classes)]
        heat, paf = render_labels_multi(classes, image_hw=(480, 640))
        assert heat.shape == (8 * n_classes + 1, 60, 80) and paf.shape == (24 * n_classes, 60, 80)
    single = render_labels(*classes[0], image_hw=(480, 640))
    heat, paf = render_labels_multi(classes[:1], image_hw=(480, 640))
    np.testing.assert_array_equal(heat, single[0])
    np.testing.assert_array_equal(paf, single[1])


# --- heatmaps ------------------------------------------------------------------------------------------------


def test_blob_peak_at_the_keypoint_cell():
    heat, _ = render_labels(one(cell_px(5, 7), cell_px(2, 3)), np.ones((1, 2), bool), np.zeros((0, 2), int),
                            image_hw=HW)
    assert np.unravel_index(heat[0].argmax(), heat[0].shape) == (5, 7)
    assert heat[0, 5, 7] == pytest.approx(1.0, abs=1e-6)
    assert heat[1, 2, 3] == pytest.approx(1.0, abs=1e-6)
    # One cell (8 px) away: exp(-64 / 98).
    assert heat[0, 5, 8] == pytest.approx(math.exp(-64 / 98), abs=1e-6)
    np.testing.assert_allclose(heat[2], np.maximum(1 - heat[:2].max(axis=0), 0), atol=1e-7)
    assert heat[2, 5, 7] == pytest.approx(0.0, abs=1e-6) and heat[2, 11, 15] == 1.0


def test_blob_off_centre_peaks_at_nearest_cell():
    heat, _ = render_labels(one([45.0, 30.0]), np.ones((1, 1), bool), np.zeros((0, 2), int), image_hw=HW)
    i, j = np.round(to_map_coords(np.array([45.0, 30.0]), 8)[::-1]).astype(int)
    assert np.unravel_index(heat[0].argmax(), heat[0].shape) == (i, j) == (3, 5)  # map (5.19, 3.31)


def test_cut_at_exp_cut():
    uv = one(cell_px(6, 8))
    vis = np.ones((1, 1), bool)
    no_edges = np.zeros((0, 2), int)
    heat, _ = render_labels(uv, vis, no_edges, image_hw=HW)
    # Offsets in cells -> exponent (8 d)^2 / 98: (2, 0) 2.61 and (2, 1) 3.27 kept; (2, 2) 5.22 and (3, 0) cut.
    assert heat[0, 6, 10] == pytest.approx(math.exp(-256 / 98), abs=1e-6)
    assert heat[0, 7, 10] == pytest.approx(math.exp(-320 / 98), abs=1e-6)
    assert heat[0, 8, 10] == 0 and heat[0, 6, 11] == 0
    nonzero = heat[0][heat[0] > 0]
    assert nonzero.min() >= math.exp(-4.6052) - 1e-7
    strict, _ = render_labels(uv, vis, no_edges, image_hw=HW, cfg=LabelConfig(exp_cut=3.0))
    assert strict[0, 6, 10] > 0 and strict[0, 7, 10] == 0


def test_max_over_instances():
    uv = np.array([[cell_px(5, 5)], [cell_px(5, 6)]])  # two instances, one keypoint, one cell apart
    heat, _ = render_labels(uv, np.ones((2, 1), bool), np.zeros((0, 2), int), image_hw=HW)
    singles = [render_labels(uv[n:n + 1], np.ones((1, 1), bool), np.zeros((0, 2), int), image_hw=HW)[0]
               for n in range(2)]
    np.testing.assert_allclose(heat[0], np.maximum(singles[0][0], singles[1][0]), atol=1e-7)
    assert heat[0, 5, 5] == pytest.approx(1.0) and heat[0, 5, 6] == pytest.approx(1.0)


# --- PAFs ----------------------------------------------------------------------------------------------------


def test_paf_band_of_a_horizontal_edge():
    args = (one(cell_px(5, 2), cell_px(5, 9)), np.ones((1, 2), bool), np.array([[0, 1]]))
    _, paf = render_labels(*args, image_hw=HW)
    np.testing.assert_array_equal(paf, render_labels_reference(*args, image_hw=HW)[1])
    set_cells = np.hypot(paf[0], paf[1]) > 0
    expected = np.zeros((12, 16), bool)
    expected[4:7, 1:11] = True  # within 1 cell of the segment (borders included), and 1 cell past each end
    np.testing.assert_array_equal(set_cells, expected)
    assert np.all(paf[0][expected] == 1.0) and np.all(paf[1] == 0)
    _, back = render_labels(one(cell_px(5, 2), cell_px(5, 9)), np.ones((1, 2), bool), np.array([[1, 0]]),
                            image_hw=HW)
    np.testing.assert_array_equal(back, -paf)


def test_paf_unit_length_where_set_and_zero_far_away():
    uv = one([20.0, 15.0], [100.0, 70.0])
    _, paf = render_labels(uv, np.ones((1, 2), bool), np.array([[0, 1]]), image_hw=HW)
    norm = np.hypot(paf[0], paf[1])
    assert (norm > 0).sum() > 10
    np.testing.assert_allclose(norm[norm > 0], 1.0, atol=1e-6)
    direction = (uv[0, 1] - uv[0, 0]) / np.linalg.norm(uv[0, 1] - uv[0, 0])
    np.testing.assert_allclose(paf[:, norm > 0].T, np.broadcast_to(direction, ((norm > 0).sum(), 2)), atol=1e-6)
    a, b = to_map_coords(uv[0], 8)
    ii, jj = np.mgrid[0:12, 0:16]
    cells = np.stack([jj, ii], axis=-1).astype(float)
    u = (b - a) / np.linalg.norm(b - a)
    dist = np.abs((cells - a) @ np.array([u[1], -u[0]]))
    assert not norm[dist > 1.01].any()  # nothing beyond the band
    assert norm[0, 15] == 0 and norm[11, 0] == 0


def test_paf_averages_overlapping_instances():
    # Instance 0 horizontal, instance 1 vertical, both through cell (5, 8).
    uv = np.array([[cell_px(5, 4), cell_px(5, 12)], [cell_px(1, 8), cell_px(9, 8)]])
    _, paf = render_labels(uv, np.ones((2, 2), bool), np.array([[0, 1]]), image_hw=HW)
    np.testing.assert_allclose(paf[:, 5, 8], [0.5, 0.5], atol=1e-7)  # mean of (1, 0) and (0, 1)
    np.testing.assert_allclose(paf[:, 5, 4], [1.0, 0.0], atol=1e-7)  # horizontal only
    np.testing.assert_allclose(paf[:, 2, 8], [0.0, 1.0], atol=1e-7)  # vertical only
    # Opposite directions on the same cells average to zero.
    uv = np.array([[cell_px(5, 4), cell_px(5, 12)], [cell_px(5, 12), cell_px(5, 4)]])
    _, paf = render_labels(uv, np.ones((2, 2), bool), np.array([[0, 1]]), image_hw=HW)
    assert not paf.any()


def test_different_edges_do_not_mix():
    # Two edges of one instance cross; each keeps its own channels.
    uv = one(cell_px(5, 4), cell_px(5, 12), cell_px(1, 8), cell_px(9, 8))
    _, paf = render_labels(uv, np.ones((1, 4), bool), np.array([[0, 1], [2, 3]]), image_hw=HW)
    np.testing.assert_allclose(paf[:, 5, 8], [1.0, 0.0, 0.0, 1.0], atol=1e-7)


def test_zero_length_edge_is_skipped():
    _, paf = render_labels(one([40.0, 40.0], [40.0, 40.0], [90.0, 40.0]), np.ones((1, 3), bool),
                           np.array([[0, 1], [1, 2]]), image_hw=HW)
    assert not paf[:2].any() and paf[2:].any()


def test_invisible_keypoints_draw_nothing():
    uv = one(cell_px(3, 3), [np.nan, np.nan], cell_px(8, 12))
    vis = np.array([[True, False, True]])
    heat, paf = render_labels(uv, vis, np.array([[0, 1], [1, 2], [0, 2]]), image_hw=HW)
    assert heat[0].max() == pytest.approx(1.0) and not heat[1].any() and heat[2].max() == pytest.approx(1.0)
    assert not paf[:4].any() and paf[4:].any()
    # Hiding keypoint 2 of the second instance removes only that instance's contributions.
    uv2 = np.concatenate([uv, one(cell_px(8, 3), cell_px(3, 8), cell_px(10, 14))])
    vis2 = np.array([[True, False, True], [True, True, False]])
    heat2, paf2 = render_labels(uv2, vis2, np.array([[0, 1], [1, 2], [0, 2]]), image_hw=HW)
    assert heat2[1].max() == pytest.approx(1.0) and heat2[2, 10, 14] < 0.05
    assert paf2[:2].any() and not paf2[2:4].any()
    np.testing.assert_array_equal(paf2[4:], paf[4:])


def test_keypoints_outside_the_image():
    # 10 px left of the image: the blob's inside part is drawn, as the reference draws it.
    uv = one([-10.0, 43.5], [59.5, 43.5], [-1000.0, 43.5])  # on the centre line of row 5
    vis = np.ones((1, 3), bool)
    edges = np.array([[0, 1], [2, 1]])
    got = render_labels(uv, vis, edges, image_hw=HW)
    assert_same(got, render_labels_reference(uv, vis, edges, image_hw=HW))
    heat, paf = got
    assert heat[0, 5, 0] == pytest.approx(math.exp(-(13.5**2) / 98), abs=1e-6)
    assert heat[0, :, 3:].max() == 0
    assert not heat[2].any()  # far outside: nothing
    # The segment from far outside is clipped by the grid: set on the inside cells up to its end.
    assert np.all(paf[2, 4:7, :8] == 1.0) and not paf[2, :, 9:].any()


# --- projection and visibility --------------------------------------------------------------------------------


def _camera():
    return np.array([[500.0, 0, 64], [0, 500.0, 48], [0, 0, 1]])


def test_visibility_in_front_and_inside():
    uv = np.array([[[10.0, 10.0], [127.4, 95.4], [127.6, 10.0], [-0.6, 10.0], [50.0, 50.0]]])
    z = np.array([[500.0, 500.0, 500.0, 500.0, -1.0]])
    assert keypoint_visibility(uv, z, HW).tolist() == [[True, True, False, False, False]]
    with pytest.raises(ValueError, match=r"z_mm should be \(I, K\) = \(1, 5\)"):
        keypoint_visibility(uv, z[0], HW)


def test_visibility_with_mask():
    mask = np.zeros(HW, bool)
    mask[20:40, 30:60] = True
    uv = np.array([[[45.0, 30.0], [60.0, 30.0], [61.0, 30.0], [45.0, 40.2]]])  # in, 1 px off, 2 px off, 1 px off
    z = np.full((1, 4), 500.0)
    assert keypoint_visibility(uv, z, HW, mask_visib=[mask]).tolist() == [[True, True, False, True]]
    # A second instance with an empty mask: fully occluded.
    uv2 = np.concatenate([uv, uv])
    vis = keypoint_visibility(uv2, np.full((2, 4), 500.0), HW, mask_visib=np.stack([mask, ~np.ones(HW, bool)]))
    assert not vis[1].any() and vis[0].tolist() == [True, True, False, True]
    with pytest.raises(ValueError, match="2 masks"):
        keypoint_visibility(uv2, np.full((2, 4), 500.0), HW, mask_visib=[mask])


def test_visibility_with_depth():
    depth = np.full(HW, 505.0)
    depth[:, 64:] = 300.0  # an occluder on the right half
    depth[:, 100:] = 0.0  # unknown depth
    uv = np.array([[[20.0, 20.0], [70.0, 20.0], [110.0, 20.0], [20.0, 50.0]]])
    z = np.array([[500.0, 500.0, 500.0, 514.0]])  # the last one 9 mm behind the surface: within tolerance
    assert keypoint_visibility(uv, z, HW, depth_mm=depth).tolist() == [[True, False, True, True]]
    assert keypoint_visibility(uv, z, HW, depth_mm=depth, tol_mm=5.0).tolist() == [[True, False, True, False]]
    # Both: either test suffices; unknown depth leaves the decision to the mask.
    mask = np.zeros(HW, bool)
    mask[15:25, 65:75] = True  # keypoint 1 is in its mask (the depth disagrees)
    assert keypoint_visibility(uv, z, HW, mask_visib=[mask], depth_mm=depth).tolist() == [
        [True, True, False, True]]


def test_labels_from_poses_keep_and_drop():
    pts = np.array([[-30.0, -20, 0], [30, -20, 0], [30, 20, 0], [-30, 20, 0]])
    R, t = np.eye(3)[None], np.array([[0.0, 0.0, 500.0]])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    heat, paf, vis = labels_from_poses(pts, R, t, _camera(), edges, image_hw=HW)
    assert vis.all() and heat.shape == (5, 12, 16) and paf.shape == (8, 12, 16)
    uv, _ = project(pts, R[0], t[0], _camera())
    for k in range(4):  # round trip: each blob peaks at the cell nearest its projection
        i, j = np.unravel_index(heat[k].argmax(), heat[k].shape)
        np.testing.assert_allclose(to_map_coords(uv[k], 8), [j, i], atol=0.5 + 1e-9)
    depth = np.full(HW, 500.0)
    c, r = np.floor(uv[2] + 0.5).astype(int)
    depth[r - 2:r + 3, c - 2:c + 3] = 200.0  # something in front of keypoint 2
    drop = LabelConfig(occluded="drop")
    heat_d, paf_d, vis_d = labels_from_poses(pts, R, t, _camera(), edges, image_hw=HW, cfg=drop, depth_mm=depth)
    assert vis_d.tolist() == [[True, True, False, True]]
    assert not heat_d[2].any() and not paf_d[2:6].any() and paf_d[:2].any()
    heat_k, _, vis_k = labels_from_poses(pts, R, t, _camera(), edges, image_hw=HW, depth_mm=depth)
    assert vis_k.all() and heat_k[2].max() > 0.9
    with pytest.raises(ValueError, match="needs mask_visib or depth_mm"):
        labels_from_poses(pts, R, t, _camera(), edges, image_hw=HW, cfg=drop)


def _one_frame(tmp_path, pts, R, t, depth_mm):
    """A real BOP frame on disk (png image and 16-bit depth, 1 mm per unit) with one instance of object 1."""
    from kppaf_core.data.bop import Frame, Instance

    cv2.imwrite(str(tmp_path / "rgb.png"), np.full((*HW, 3), 90, np.uint8))
    cv2.imwrite(str(tmp_path / "depth.png"), depth_mm.astype(np.uint16))
    inst = Instance(obj_id=1, gt_id=0, R_cam_obj=R, t_cam_obj_mm=t)
    return Frame(split="test", scene_id=1, im_id=0, K=_camera(), depth_scale=1.0, rgb_path=tmp_path / "rgb.png",
                 depth_path=tmp_path / "depth.png", instances=(inst,))


@pytest.mark.parametrize("occluded", ["keep", "drop"])
def test_labels_from_poses_draws_what_training_draws(tmp_path, occluded):
    # What the authoring app's preview shows (labels_from_poses) must be what training learns (PoseDataset):
    # here with keypoints outside the image on both sides and one hidden behind an occluder.
    from kppaf_core.config import DataConfig
    from kppaf_core.learning.dataset import ObjectSpec, PoseDataset

    pts = np.array([[-30.0, -20, 0], [30, -20, 0], [30, 20, 0], [-30, 20, 0], [75, 0, 0], [-72, 10, 0]])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [1, 4], [4, 2], [0, 5], [5, 3]])
    R, t = np.eye(3), np.array([0.0, 0.0, 500.0])
    uv, _ = project(pts, R, t, _camera())
    assert (uv[4, 0] > HW[1]) and (uv[5, 0] < 0)  # 11 px right of the image, 8 px left of it
    depth = np.full(HW, 500.0)
    c, r = np.floor(uv[2] + 0.5).astype(int)
    depth[r - 2:r + 3, c - 2:c + 3] = 200.0  # something in front of keypoint 2
    cfg = LabelConfig(occluded=occluded)
    frame = _one_frame(tmp_path, pts, R, t, depth)
    spec = ObjectSpec(obj_id=1, xyz_mm=pts, edges=edges)
    # The letterbox of an image into an input of its own size is the identity: the same pixels, the same maps.
    sample = PoseDataset([frame], [spec], data=DataConfig(input_hw=HW, augment=False), labels=cfg, train=False)[0]
    heat, paf, vis = labels_from_poses(pts, R[None], t[None], _camera(), edges, image_hw=HW, cfg=cfg,
                                       depth_mm=depth)
    np.testing.assert_array_equal(sample["heatmaps"], heat)
    np.testing.assert_array_equal(sample["pafs"], paf)
    if occluded == "drop":  # "drop" labels what the image shows: in front, inside and not occluded
        assert vis.tolist() == [[True, True, False, True, False, False]]
        assert not heat[4].any() and not heat[5].any() and not paf[8:].any()
    else:  # "keep": everything in front, the inside part of an outside blob and its PAFs drawn
        assert vis.all() and heat[4].any() and heat[5].any() and paf[8:].any()

