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
