"""Training-time camera effects (hue, channel gain, blur, sensor noise): off by default and then without
any trace, on the image only (the labels stay those of the geometry)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kppaf_core.config import DataConfig
from kppaf_core.learning.dataset import camera_effects, rotate_hue

EFFECTS = dict(hue_deg=30.0, channel_gain=0.2, blur_fraction=1.0, blur_sigma_px=2.0, noise_std=0.05)


def test_hue_rotation_turns_colours_about_the_grey_axis():
    rgb = np.random.default_rng(0).uniform(0, 1, (20, 30, 3)).astype(np.float32)
    red_green_blue = np.eye(3, dtype=np.float32)
    np.testing.assert_allclose(rotate_hue(red_green_blue, 120), red_green_blue[[1, 2, 0]], atol=1e-6)
    np.testing.assert_allclose(rotate_hue(rgb, 360), rgb, atol=1e-5)
    turned = rotate_hue(rgb, 47)
    np.testing.assert_allclose(turned.mean(-1), rgb.mean(-1), atol=1e-5)  # brightness kept
    grey = lambda x: x - x.mean(-1, keepdims=True)  # noqa: E731
    np.testing.assert_allclose(np.linalg.norm(grey(turned), axis=-1), np.linalg.norm(grey(rgb), axis=-1), atol=1e-5)
    np.testing.assert_allclose(rotate_hue(np.full((2, 2, 3), 0.4, np.float32), 90), 0.4, atol=1e-6)
    assert np.abs(turned - rgb).max() > 0.1


def test_effects_off_leave_the_image_and_the_random_stream_alone():
    img = np.random.default_rng(1).uniform(0, 1, (24, 32, 3)).astype(np.float32)
    rng, ref = np.random.default_rng(7), np.random.default_rng(7)
    assert camera_effects(img, rng, DataConfig()) is img
    assert rng.random() == ref.random()  # nothing drawn: runs without the effects see the samples of before


def test_each_effect_changes_what_it_should():
    rng = np.random.default_rng(3)
    img = np.zeros((48, 64, 3), np.float32)
    img[:, ::2] = 0.8  # stripes one pixel wide: high frequencies for the blur to take
    img[..., 0] = 0.3
    base = DataConfig()
    blurred = camera_effects(img, rng, dataclasses.replace(base, blur_fraction=1.0, blur_sigma_px=3.0))
    assert np.abs(np.diff(blurred[..., 1], axis=1)).mean() < 0.5 * np.abs(np.diff(img[..., 1], axis=1)).mean()
    flat = np.full((64, 64, 3), 0.5, np.float32)
    noisy = [camera_effects(flat, np.random.default_rng(s), dataclasses.replace(base, noise_std=0.1)) for s in range(8)]
    stds = [float((n - 0.5).std()) for n in noisy]
    assert 0 < min(stds) and max(stds) <= 0.11 and max(stds) > 0.02
    gained = camera_effects(flat, rng, dataclasses.replace(base, channel_gain=0.3))
    per_channel = gained.reshape(-1, 3).mean(0)
    assert np.ptp(per_channel) > 0 and np.all(np.abs(per_channel - 0.5) <= 0.15 + 1e-6)
    hued = camera_effects(np.stack([img[..., 1], img[..., 0], img[..., 0]], -1), rng,
                          dataclasses.replace(base, hue_deg=90.0))
    assert hued.min() >= 0 and hued.max() <= 1 and hued.dtype == np.float32


@pytest.mark.parametrize("field,value", [("hue_deg", 200.0), ("noise_std", -0.1), ("blur_fraction", 1.5),
                                         ("blur_sigma_px", 0.0)])
def test_out_of_range_effects_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        DataConfig(**{field: value})


def test_effects_change_the_image_not_the_labels(tmp_path):
    from dataset_factory import write_tiny_bop

    from kppaf_core.data.bop import BopDataset
    from kppaf_core.learning.dataset import ObjectSpec, PoseDataset

    tiny = write_tiny_bop(tmp_path / "bop")
    frames = list(BopDataset(tiny.root).frames("test"))
    xyz = np.array([[-20.0, -20, -20], [20, -20, -20], [20, 20, -20], [-20, 20, 20], [0, 0, 25], [10, -5, 5]])
    spec = ObjectSpec(obj_id=1, xyz_mm=xyz, edges=np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]))
    plain = PoseDataset(frames, [spec], data=DataConfig(input_hw=(96, 128)), seed=5)[0]
    effects = PoseDataset(frames, [spec], data=DataConfig(input_hw=(96, 128), **EFFECTS), seed=5)[0]
    np.testing.assert_array_equal(plain["heatmaps"], effects["heatmaps"])
    np.testing.assert_array_equal(plain["pafs"], effects["pafs"])
    assert np.abs(plain["image"] - effects["image"]).mean() > 0.01


def _tiny_frames_and_spec(tmp_path):
    from dataset_factory import write_tiny_bop

    from kppaf_core.data.bop import BopDataset
    from kppaf_core.learning.dataset import ObjectSpec

    tiny = write_tiny_bop(tmp_path / "bop")
    frames = list(BopDataset(tiny.root).frames("test"))
    xyz = np.array([[-20.0, -20, -20], [20, -20, -20], [20, 20, -20], [-20, 20, 20], [0, 0, 25], [10, -5, 5]])
    return frames, ObjectSpec(obj_id=1, xyz_mm=xyz, edges=np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]))


def test_native_crops_show_the_frame_at_its_own_resolution_anywhere_in_it(tmp_path):
    """--data.native-crops: a 30x40 input cut out of the 60x80 frame at its pixels (not the frame shrunk into
    it), the cut shifted over the whole frame from epoch to epoch; without augmentation the centre cut."""
    from kppaf_core.learning.dataset import PoseDataset, frame_keypoints, native_input_hw, native_zoom

    frames, spec = _tiny_frames_and_spec(tmp_path)
    assert native_zoom((60, 80), (30, 40)) == 2.0 and native_zoom((60, 80), (96, 128)) == 1.0
    assert native_input_hw((60, 80), 8) == (64, 80) and native_input_hw((480, 640), 8) == (480, 640)
    uv_frame, _, _ = frame_keypoints(frames[0], spec)
    uv_frame = uv_frame.reshape(-1, 2)
    still = dict(input_hw=(32, 40), scale_range=(1.0, 1.0), rotate_deg=0.0, brightness=0, contrast=0, saturation=0)
    # 60x80 into 32x40: the letterbox shrinks by 0.5, so native is a zoom of 2 (to the frame's own pixels).
    shrunk = PoseDataset(frames, [spec], data=DataConfig(**still, translate_frac=0.0), seed=1)
    native = PoseDataset(frames, [spec], data=DataConfig(**still, native_crops=True), seed=1)
    pair = lambda uv: np.linalg.norm(uv[0] - uv[1])  # noqa: E731
    uv_shrunk = shrunk.sample(0)[1][0][0].reshape(-1, 2)
    assert pair(uv_shrunk) == pytest.approx(0.5 * pair(uv_frame), rel=1e-6)
    offsets = []
    for epoch in range(40):
        native.set_epoch(epoch)
        img, per_class = native.sample(0)
        assert img.shape == (3, 32, 40)
        uv_in = per_class[0][0].reshape(-1, 2)
        shift = uv_in - uv_frame  # scale 1, no rotation: the cut is a pure shift of the frame
        np.testing.assert_allclose(shift, shift[:1].repeat(len(shift), 0), atol=1e-6)
        offsets.append(-shift[0])  # where the cut's corner lies in the frame (pixel centres at integers)
    offsets = np.array(offsets)
    # The cut reaches both sides of the frame: its corner spans [0, 80 - 40] x [0, 60 - 32], and 2 frame
    # pixels more in y, where the letterbox pads the 30-row frame to the input's 32 rows.
    assert offsets[:, 0].min() < 5 and offsets[:, 0].max() > 35
    assert offsets[:, 1].min() < 4 and offsets[:, 1].max() > 24
    assert offsets[:, 0].min() > -1 and offsets[:, 0].max() < 41
    assert offsets[:, 1].min() > -3 and offsets[:, 1].max() < 31
    centre = PoseDataset(frames, [spec], data=DataConfig(input_hw=(32, 40), native_crops=True), train=False)
    uv_centre = centre.sample(0)[1][0][0].reshape(-1, 2)
    np.testing.assert_allclose(uv_centre - uv_frame, np.broadcast_to(uv_centre[0] - uv_frame[0], uv_frame.shape),
                               atol=1e-6)
    np.testing.assert_allclose(uv_frame[0] - uv_centre[0], (20, 14), atol=0.75)  # (80 - 40) / 2, (60 - 32) / 2


def test_native_crops_draw_what_the_shrunk_frames_draw():
    """The zoom changes the similarity, not the random stream: the samples' colours, effects and later draws
    are those of the same seed without it."""
    from kppaf_core.learning.dataset import random_similarity

    cfg = DataConfig()
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    S1, angle1 = random_similarity(a, (240, 320), cfg)
    S2, angle2 = random_similarity(b, (240, 320), cfg, zoom=2.0)
    assert angle1 == angle2 and a.random() == b.random()
    scale = lambda S: float(np.sqrt(abs(np.linalg.det(S[:, :2]))))  # noqa: E731
    assert scale(S2) == pytest.approx(2 * scale(S1))
