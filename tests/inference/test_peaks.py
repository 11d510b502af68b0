from __future__ import annotations

import doctest

import numpy as np
import pytest

from kppaf_core.inference import peaks as peaks_module
from kppaf_core.cli.bench_decode import synthetic_maps
from kppaf_core.config import PeakConfig
from kppaf_core.inference.peaks import find_peaks, global_maxima
from kppaf_core.reference import find_peaks_reference

STRIDE = 8


def _random_blobs(seed: int, k: int = 8, per_channel: int = 3, hw=(60, 80)) -> tuple[np.ndarray, np.ndarray]:
    """``(K, Hm, Wm)`` heatmaps with ``per_channel`` well-separated blobs per channel, and their ``(K, P, 2)``
    true centres in input pixels (random sub-pixel positions, away from the border)."""
    rng = np.random.default_rng(seed)
    hm, wm = hw
    # One blob per column band, so that blobs of a channel never overlap.
    band = wm * STRIDE / per_channel
    uv = np.stack([
        np.stack([rng.uniform(band * p + 24, band * (p + 1) - 24, k), rng.uniform(24, hm * STRIDE - 24, k)], -1)
        for p in range(per_channel)], axis=1)  # (K, P, 2)
    heat = np.zeros((k, hm, wm), np.float32)
    for p in range(per_channel):
        h, _ = synthetic_maps([uv[:, p]], np.zeros((0, 2), np.int64), hw)
        heat = np.maximum(heat, h)
    return heat, uv


def _errors(found, uv_true: np.ndarray) -> np.ndarray:
    """Distance of every true centre to the nearest found peak of its channel."""
    out = []
    for k in range(len(uv_true)):
        mine = found.uv_px[found.kp == k]
        for t in uv_true[k]:
            out.append(np.linalg.norm(mine - t, axis=1).min())
    return np.array(out)


def test_subcell_refinement_cuts_the_error():
    heat, uv = _random_blobs(0)
    fine = find_peaks(heat)
    coarse = find_peaks(heat, cfg=PeakConfig(refine=False))
    assert len(fine) == len(coarse) == uv.shape[0] * uv.shape[1]  # one peak per blob, nothing else
    e_fine, e_coarse = _errors(fine, uv), _errors(coarse, uv)
    assert e_fine.mean() < 1.0
    assert e_coarse.mean() > 2.0  # about 3.1 px: uniform in an 8 px cell
    assert e_coarse.max() <= np.hypot(4, 4) + 1e-9  # the nearest cell centre
    # A sampled Gaussian is a parabola in log space: the fit is exact but for the float32 maps.
    assert e_fine.max() < 0.05


def test_threshold_sort_order_and_scores():
    heat = np.zeros((3, 20, 30), np.float32)
    heat[0, 5, 5], heat[0, 15, 20], heat[0, 10, 10] = 0.3, 0.9, 0.6
    heat[1, 8, 8] = 0.09  # below the threshold
    heat[2, 3, 25] = 0.11
    p = find_peaks(heat, cfg=PeakConfig(threshold=0.1, refine=False))
    assert p.kp.tolist() == [0, 0, 0, 2]
    np.testing.assert_allclose(p.score, [0.9, 0.6, 0.3, 0.11], rtol=1e-6)
    assert p.kp.dtype == np.int64 and p.uv_px.dtype == np.float64 and p.score.dtype == np.float32
    assert p.uv_px.shape == (4, 2)
    np.testing.assert_allclose(p.uv_px[0], [20 * 8 + 3.5, 15 * 8 + 3.5])
    assert len(find_peaks(heat, cfg=PeakConfig(threshold=0.95))) == 0


def test_plateau_gives_one_peak_first_in_raster_order():
    heat = np.zeros((1, 10, 10), np.float32)
    heat[0, 4:6, 3:6] = 0.5  # a 2x3 plateau
    p = find_peaks(heat, cfg=PeakConfig(refine=False))
    assert len(p) == 1
    np.testing.assert_allclose(p.uv_px[0], [3 * 8 + 3.5, 4 * 8 + 3.5])
    ref = find_peaks_reference(heat, cfg=PeakConfig(refine=False))
    np.testing.assert_array_equal(ref.uv_px, p.uv_px)


def test_channels_do_not_leak_into_each_other_and_borders_work():
    heat = np.zeros((2, 6, 8), np.float32)
    heat[0, 5, 3] = 0.5  # last row of channel 0
    heat[1, 0, 3] = 0.9  # first row of channel 1, right below it in the stack
    heat[1, 5, 7] = 0.4  # corner
    p = find_peaks(heat)
    assert p.kp.tolist() == [0, 1, 1]
    # With a neighbour missing at the border, that axis is not refined.
    np.testing.assert_allclose(p.uv_px[2], [7 * 8 + 3.5, 5 * 8 + 3.5])


def test_refinement_stays_within_half_a_cell():
    heat = np.zeros((1, 5, 7), np.float32)
    heat[0, 2, 2], heat[0, 2, 3] = 0.8, 0.8  # two-cell plateau: the first cell, refined to the midpoint
    heat[0, 1, 2], heat[0, 3, 2] = 0.2, 0.2  # symmetric in y: no vertical offset
    p = find_peaks(heat)
    assert len(p) == 1
    np.testing.assert_allclose(p.uv_px[0], [2.5 * 8 + 3.5, 2 * 8 + 3.5])
    rng = np.random.default_rng(0)
    noisy = rng.random((4, 30, 40)).astype(np.float32)
    fine, coarse = find_peaks(noisy), find_peaks(noisy, cfg=PeakConfig(refine=False))
    assert np.abs(fine.uv_px - coarse.uv_px).max() <= 4.0 + 1e-9


def test_agrees_with_the_plain_reference():
    rng = np.random.default_rng(3)
    for seed in range(4):
        heat, _ = _random_blobs(seed, k=3, per_channel=2, hw=(20, 30))
        heat += rng.normal(0, 0.05, heat.shape).astype(np.float32)  # many spurious maxima
        heat[0, 3:5, 7:9] = 0.7  # and a plateau
        for cfg in (PeakConfig(), PeakConfig(refine=False, threshold=0.05)):
            a, b = find_peaks(heat, cfg=cfg), find_peaks_reference(heat, cfg=cfg)
            assert len(a) > 6
            np.testing.assert_array_equal(a.kp, b.kp)
            np.testing.assert_array_equal(a.score, b.score)
            np.testing.assert_allclose(a.uv_px, b.uv_px, atol=1e-9)


def test_global_maxima_one_per_channel():
    heat, uv = _random_blobs(1, k=4, per_channel=2, hw=(30, 40))
    heat[2] *= 0.05  # channel 2 below the threshold
    p = global_maxima(heat)
    assert p.kp.tolist() == [0, 1, 3]
    for i, k in enumerate(p.kp):
        assert np.linalg.norm(uv[k] - p.uv_px[i], axis=1).min() < 0.1


def test_input_checks_and_empty():
    with pytest.raises(ValueError, match=r"\(K, Hm, Wm\).*\(60, 80\)"):
        find_peaks(np.zeros((60, 80), np.float32))
    with pytest.raises(ValueError, match=r"\(K, Hm, Wm\)"):
        global_maxima(np.zeros((1, 9, 60, 80), np.float32))
    assert len(find_peaks(np.zeros((0, 60, 80), np.float32))) == 0
    assert len(find_peaks(np.zeros((3, 60, 80), np.float32))) == 0


def test_doctests():
    assert doctest.testmod(peaks_module, raise_on_error=False).failed == 0
