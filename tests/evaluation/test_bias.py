"""The depth bias of issue 25, reproduced on maps: a network's heatmap around a keypoint on the object's
outline spreads inwards only (the keypoint cannot lie outside the object, so the MSE-optimal map is the label
blurred by that one-sided uncertainty); its peak, which the decoder reads, lies inside the true keypoint,
the keypoints come out contracted, and PnP explains the smaller object by a farther one. The labels and the
decoder alone are exact (no spread: ratio 1)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from kppaf_core.config import LabelConfig, PeakConfig
from kppaf_core.evaluation.bias import depth_ratio, keypoint_scale_ratio
from kppaf_core.geometry import apply_affine, invert, project
from kppaf_core.inference.peaks import find_peaks
from kppaf_core.inference.pnp import solve_pnp
from kppaf_core.inference.predict import shift_from_centre
from kppaf_core.learning.dataset import letterbox
from kppaf_core.learning.labels import render_labels

K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
BOX_MM = np.array([[x, y, z] for x in (-45, 45) for y in (-35, 35) for z in (-15, 15)], float)  # gelatin-box size


def _pose():
    a, b = np.radians(30), 0.4
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    return Rx @ Ry, np.array([30.0, -20.0, 1000.0])  # at 1 m: about 6 cells across at the 240x320 input


def _decode_spread_maps(spread_cells: float, *, sigma_px: float = 7.0, shift_px: float = 0.0):
    """The box's keypoints -> labels blurred by a half-normal inward spread of the keypoint position ->
    peaks (the best per channel) -> [shifted outwards] -> PnP; the scale and depth ratios."""
    R, t = _pose()
    uv, _ = project(BOX_MM, R, t, K)
    c, _ = project(BOX_MM.mean(0, keepdims=True), R, t, K)
    A = letterbox((480, 640), (240, 320))
    uv_in, c_in = apply_affine(A, uv), apply_affine(A, c)[0]
    inward = (c_in - uv_in) / np.linalg.norm(c_in - uv_in, axis=1, keepdims=True)
    q = norm.ppf(0.5 + 0.5 * (np.arange(32) + 0.5) / 32)  # quantiles of a half-normal
    maps = 0.0
    for r in q * spread_cells * 8:
        h, _ = render_labels((uv_in + r * inward)[None], np.ones((1, 8), bool), np.zeros((0, 2), int),
                             image_hw=(240, 320), cfg=LabelConfig(sigma_px=sigma_px))
        maps = maps + h[:-1] / len(q)  # (K, Hm, Wm): the expected label, what MSE training converges to
    p = find_peaks(maps, cfg=PeakConfig(threshold=0.01))
    best = np.array([p.uv_px[p.kp == k][np.argmax(p.score[p.kp == k])] for k in range(8)])
    if shift_px:
        best = shift_from_centre(best, np.full(8, shift_px))
    pred = apply_affine(invert(A), best)
    res = solve_pnp(pred, BOX_MM, K)
    return keypoint_scale_ratio(pred, uv, c[0]), depth_ratio(res.t_cam_obj_mm, t)


def test_labels_and_decoder_alone_are_exact():
    scale, depth = _decode_spread_maps(0.0)
    assert scale == pytest.approx(1.0, abs=1e-3) and depth == pytest.approx(1.0, abs=1e-3)


def test_an_inward_spread_of_the_heatmaps_contracts_the_keypoints_and_pushes_the_pose_away():
    """Half a cell of one-sided spread (what the shipped model's maps show on average, the README's
    experiment) contracts the keypoints by about 11 % and puts the box 11 % too far; a wider spread, more.
    A narrower label does not undo it (the peak follows the spread's mass), an outward shift of the decoded
    keypoints by the spread's pull does."""
    s_half, d_half = _decode_spread_maps(0.5)
    s_one, d_one = _decode_spread_maps(1.0)
    assert 0.85 < s_half < 0.93 and 1.07 < d_half < 1.15
    assert s_one < s_half and d_one > d_half
    s_narrow, d_narrow = _decode_spread_maps(0.5, sigma_px=4.0)
    assert abs(s_narrow - s_half) < 0.02 and d_narrow > 1.07
    s_fixed, d_fixed = _decode_spread_maps(0.5, shift_px=2.7)
    assert abs(d_fixed - 1) < 0.03 and abs(s_fixed - 1) < 0.03


def test_shift_from_centre_moves_each_keypoint_along_its_ray():
    uv = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [np.nan, np.nan]])
    out = shift_from_centre(uv, np.array([1.0, 2.0, -1.0, 3.0]))
    c = uv[:3].mean(0)
    for k, s in enumerate((1.0, 2.0, -1.0)):
        d = uv[k] - c
        assert np.allclose(out[k], uv[k] + s * d / np.linalg.norm(d))
    assert np.isnan(out[3]).all()


def test_ratios_check_their_inputs():
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        keypoint_scale_ratio(np.zeros((3, 2)), np.zeros((4, 2)), np.zeros(2))
    assert np.isnan(keypoint_scale_ratio(np.full((2, 2), np.nan), np.ones((2, 2)), np.zeros(2)))
    with pytest.raises(ValueError, match="away from the camera centre"):
        depth_ratio(np.ones(3), np.zeros(3))
    assert depth_ratio([0, 0, 1380.0], [0, 0, 1000.0]) == pytest.approx(1.38)
