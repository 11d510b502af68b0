"""Tests for kppaf_core.evaluation.vsd: hand-worked VSD cases, a plain per-pixel reference, recalls and AR."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kppaf_core.evaluation import vsd as V

# --------------------------------------------------------------------------------------------------------
# Helpers and a plain reference (written for clarity, not speed)
# --------------------------------------------------------------------------------------------------------

H, W = 30, 40
FAR = 2000.0  # the table / wall behind the object in the test depth
TAUS = [5.0, 10.0, 15.0, 20.0, 25.0]


def square(r0: int, c0: int, z: float, size: int = 10) -> np.ndarray:
    """(H, W) depth of a fronto-parallel size x size square at z mm, 0 elsewhere."""
    d = np.zeros((H, W))
    d[r0:r0 + size, c0:c0 + size] = z
    return d


def scene(*objects: np.ndarray, background: float = FAR) -> np.ndarray:
    """Test depth: the nearest surface of the objects, the background where none."""
    d = np.full((H, W), background)
    for o in objects:
        d = np.where((o > 0) & (o < d), o, d)
    return d


def vsd_reference(est, gt, test, delta, taus, cost="step", visib_mode="bop19"):
    """Per-pixel loops over the definition."""
    est, gt, test = (np.asarray(a, dtype=float) for a in (est, gt, test))

    def visible(d, r, c):
        if d[r, c] <= 0:
            return False
        if visib_mode == "bop19":
            return test[r, c] == 0 or d[r, c] - test[r, c] <= delta
        return test[r, c] > 0 and d[r, c] - test[r, c] <= delta

    out = []
    for tau in taus:
        total, n = 0.0, 0
        for r in range(est.shape[0]):
            for c in range(est.shape[1]):
                in_gt = visible(gt, r, c)
                in_est = visible(est, r, c) or (in_gt and est[r, c] > 0)
                if not (in_gt or in_est):
                    continue
                n += 1
                if in_gt and in_est:
                    dd = abs(est[r, c] - gt[r, c])
                    total += (0.0 if dd < tau else 1.0) if cost == "step" else min(dd / tau, 1.0)
                else:
                    total += 1.0
        out.append(total / n if n else 1.0)
    return np.array(out)


# --------------------------------------------------------------------------------------------------------
# VSD: hand-worked cases
# --------------------------------------------------------------------------------------------------------


def test_identical_maps_give_zero():
    gt = square(5, 5, 500.0)
    e = V.vsd(gt, gt, scene(gt), taus=TAUS)
    assert e.shape == (len(TAUS),)
    np.testing.assert_array_equal(e, 0.0)
    # est == gt == test, the test depth being exactly the object (0 = missing elsewhere).
    np.testing.assert_array_equal(V.vsd(gt, gt, gt, taus=TAUS), 0.0)


def test_sideways_shift_without_overlap_gives_one():
    gt, est = square(5, 5, 500.0), square(5, 25, 500.0)
    np.testing.assert_array_equal(V.vsd(est, gt, scene(gt), taus=TAUS), 1.0)


@pytest.mark.parametrize("d", [10.0, -10.0, 20.0, -20.0])
def test_depth_shift(d):
    """Same silhouette, est = gt + d; test depth = gt.

    Shifted towards the camera (d < 0): est - test = d <= delta, visible. Shifted behind (d > 0): est - test
    = d, so the estimate is hidden in the test depth when d > delta = 15 (d = 20), but those pixels are in
    V_gt and on the estimate's silhouette, hence in V_est (eq. 14). Either way V_est = V_gt = the square,
    |D_est - D_gt| = |d| everywhere: error 0 when |d| < tau, 1 when tau <= |d| (strict).
    """
    gt = square(5, 5, 500.0)
    est = np.where(gt > 0, gt + d, 0.0)
    expected = np.array([0.0 if abs(d) < tau else 1.0 for tau in TAUS])
    np.testing.assert_array_equal(V.vsd(est, gt, scene(gt), taus=TAUS), expected)
    if abs(d) == 10.0:
        np.testing.assert_array_equal(expected, [1, 1, 0, 0, 0])  # tau = 10 = |d| fails


def test_half_overlap():
    """Two 10x10 squares at one depth overlapping in 50 px: union 150, 100 px outside the intersection."""
    gt, est = square(5, 5, 500.0), square(5, 10, 500.0)
    assert np.count_nonzero((gt > 0) & (est > 0)) == 50
    e = V.vsd(est, gt, scene(gt), taus=TAUS)
    np.testing.assert_allclose(e, 100 / 150)
    # tlinear with a 10 mm depth offset: (100 + 50 * min(10 / tau, 1)) / 150.
    est10 = np.where(est > 0, 510.0, 0.0)
    e = V.vsd(est10, gt, scene(gt), taus=[5.0, 20.0, 40.0], cost="tlinear")
    np.testing.assert_allclose(e, [(100 + 50) / 150, (100 + 25) / 150, (100 + 12.5) / 150])


def test_occluder_in_front_removes_pixels_from_both_masks():
    """An occluder at 300 mm covers the left half (50 px) of the gt square at 500 mm.

    Those pixels have gt - test = 200 > delta and est - test > delta, and are not in V_gt: they drop out of
    both masks. An estimate 10 mm behind: the visible 50 px all have |d| = 10.
    """
    gt = square(5, 5, 500.0)
    occ = np.zeros((H, W))
    occ[5:15, 5:10] = 300.0
    test = scene(gt, occ)
    est = np.where(gt > 0, 510.0, 0.0)
    np.testing.assert_array_equal(V.vsd(est, gt, test, taus=TAUS), [1, 1, 0, 0, 0])
    # Shifted sideways by 5 px into the occluded half: est covers cols 0..9 (50 px hidden behind the occluder,
    # cols 0..4 in front of the background, visible), gt visible at cols 10..14. Union 50 + 50 = 100, of
    # which est and gt share nothing visible: error 1.
    est_left = square(5, 0, 500.0)
    np.testing.assert_array_equal(V.vsd(est_left, gt, test, taus=TAUS), 1.0)
    # Partly hidden: est shifted 2 px right,, visible at cols 7..16 minus the occluded cols 7..9, i.e.
    # cols 10..16 (70 px); gt visible at cols 10..14 (50 px); union 70, intersection 50 at equal depth.
    est_right = square(5, 7, 500.0)
    np.testing.assert_allclose(V.vsd(est_right, gt, test, taus=TAUS), 20 / 70)


def test_mixed_differences_all_taus_in_one_pass():
    """4 gt pixels with |D_est - D_gt| = 0, 5, 10, 20: errors (4 - #{d < tau}) / 4."""
    gt = np.zeros((2, 2)) + 500.0
    est = gt + np.array([[0.0, 5.0], [10.0, 20.0]])
    test = np.zeros((2, 2))  # missing everywhere: all visible in bop19
    e = V.vsd(est, gt, test, taus=[1.0, 5.0, 6.0, 15.0, 25.0])
    np.testing.assert_allclose(e, [3 / 4, 3 / 4, 2 / 4, 1 / 4, 0.0])
    e = V.vsd(est, gt, test, taus=[10.0, 40.0], cost="tlinear")
    np.testing.assert_allclose(e, [(0 + 0.5 + 1 + 1) / 4, (0 + 5 / 40 + 10 / 40 + 20 / 40) / 4])


def test_delta_is_inclusive():
    """Visible where rendered - test <= delta: a gt pixel 15 mm behind a foreign surface still counts."""
    gt = np.array([[500.0, 500.0]])
    est = np.array([[500.0, 0.0]])  # the estimate covers only the first pixel, exactly
    # 500 - 485 = 15 <= 15: the second gt pixel is visible and unmatched: union 2, error 1/2.
    np.testing.assert_allclose(V.vsd(est, gt, np.array([[500.0, 485.0]]), taus=[10.0]), [0.5])
    # 500 - 484.9 > 15: hidden, it drops out of V_gt: union 1, error 0.
    np.testing.assert_allclose(V.vsd(est, gt, np.array([[500.0, 484.9]]), taus=[10.0]), [0.0])
    np.testing.assert_allclose(V.vsd(est, gt, np.array([[500.0, 485.0]]), taus=[10.0], delta_mm=14.9), [0.0])


def test_visib_modes_on_missing_test_depth():
    gt = square(5, 5, 500.0)
    missing = np.zeros((H, W))
    np.testing.assert_array_equal(V.vsd(gt, gt, missing, taus=TAUS), 0.0)  # bop19: visible
    np.testing.assert_array_equal(V.vsd(gt, gt, missing, taus=TAUS, visib_mode="bop18"), 1.0)  # empty union
    # With a valid test depth both modes agree.
    np.testing.assert_array_equal(V.vsd(gt, gt, scene(gt), taus=TAUS, visib_mode="bop18"), 0.0)


def test_empty_union_is_one():
    z = np.zeros((H, W))
    np.testing.assert_array_equal(V.vsd(z, z, scene(), taus=TAUS), 1.0)
    # Both renderings hidden behind an occluder.
    gt = square(5, 5, 500.0)
    wall = np.full((H, W), 100.0)
    np.testing.assert_array_equal(V.vsd(gt, gt, wall, taus=TAUS), 1.0)
    # No estimate rendered (e.g. behind the camera) but gt visible: union = V_gt, error 1.
    np.testing.assert_array_equal(V.vsd(z, gt, scene(gt), taus=TAUS), 1.0)


def test_integer_depth_same_as_float():
    """uint16 PNG depths: an estimate in front of the gt must not wrap around in the subtraction."""
    gt = square(5, 5, 500.0)
    est = np.where(gt > 0, 490.0, 0.0)
    test = scene(gt)
    ref = V.vsd(est, gt, test, taus=TAUS)
    got = V.vsd(est.astype(np.uint16), gt.astype(np.uint16), test.astype(np.uint16), taus=TAUS)
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(ref, [1, 1, 0, 0, 0])


@pytest.mark.parametrize("cost", ["step", "tlinear"])
@pytest.mark.parametrize("visib_mode", ["bop19", "bop18"])
def test_matches_per_pixel_reference(cost, visib_mode):
    rng = np.random.default_rng(3)
    h, w = 12, 14
    taus = [3.0, 8.0, 20.0, 40.0]
    for _ in range(5):
        gt = np.where(rng.random((h, w)) < 0.6, rng.uniform(480, 520, (h, w)), 0.0)
        est = np.where(rng.random((h, w)) < 0.6, rng.uniform(470, 530, (h, w)), 0.0)
        test = np.where(rng.random((h, w)) < 0.15, 0.0, rng.uniform(450, 560, (h, w)))
        got = V.vsd(est, gt, test, taus=taus, cost=cost, visib_mode=visib_mode, delta_mm=10.0)
        want = vsd_reference(est, gt, test, 10.0, taus, cost, visib_mode)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------------------
# Taus, distances
# --------------------------------------------------------------------------------------------------------


def test_constants_and_taus():
    assert V.VSD_TAU_FRACTIONS == (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
    assert V.VSD_ERROR_THRESHOLDS == (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
    assert V.VSD_DELTA_MM == 15.0
    np.testing.assert_allclose(V.vsd_taus(200.0), [10, 20, 30, 40, 50, 60, 70, 80, 90, 100])
    with pytest.raises(ValueError, match="diameter_mm"):
        V.vsd_taus(0.0)


def test_depth_to_dist():
    K = np.array([[100.0, 0, 2], [0, 100.0, 1], [0, 0, 1]])
    d = np.zeros((3, 5))
    d[1, 2] = 500.0  # the principal point: unchanged
    d[1, 4] = 300.0  # x = 0.02
    d[0, 2] = 400.0  # y = -0.01
    got = V.depth_to_dist(d, K)
    assert got.shape == (3, 5)
    assert got[1, 2] == 500.0
    assert got[1, 4] == pytest.approx(300.0 * np.sqrt(1 + 0.02**2))
    assert got[0, 2] == pytest.approx(400.0 * np.sqrt(1 + 0.01**2))
    assert np.count_nonzero(got) == 3
    with pytest.raises(ValueError, match=r"K: expected shape \(3, 3\)"):
        V.depth_to_dist(d, np.eye(2))


# --------------------------------------------------------------------------------------------------------
# Input errors
# --------------------------------------------------------------------------------------------------------


def test_input_errors():
    a = np.zeros((4, 5))
    with pytest.raises(ValueError, match=r"depth_est: expected shape \(H, W\), got \(20,\)"):
        V.vsd(a.ravel(), a, a, taus=[1.0])
    with pytest.raises(ValueError, match=r"expected one shape \(H, W\), got \(4, 5\), \(5, 4\), \(4, 5\)"):
        V.vsd(a, a.T, a, taus=[1.0])
    with pytest.raises(ValueError, match="depth_test: expected finite depths"):
        V.vsd(a, a, np.full((4, 5), np.nan), taus=[1.0])
    with pytest.raises(ValueError, match="depth_gt: expected finite depths"):
        V.vsd(a, a - 1, a, taus=[1.0])
    with pytest.raises(ValueError, match="depth_est: expected a numeric"):
        V.vsd(a.astype(bool), a, a, taus=[1.0])
    with pytest.raises(ValueError, match=r"taus: expected shape \(T,\)"):
        V.vsd(a, a, a, taus=[])
    with pytest.raises(ValueError, match="taus: expected positive"):
        V.vsd(a, a, a, taus=[5.0, 0.0])
    with pytest.raises(ValueError, match="delta_mm"):
        V.vsd(a, a, a, taus=[1.0], delta_mm=-1.0)
    with pytest.raises(ValueError, match="cost"):
        V.vsd(a, a, a, taus=[1.0], cost="linear")
    with pytest.raises(ValueError, match="visib_mode"):
        V.vsd(a, a, a, taus=[1.0], visib_mode="bop20")
    with pytest.raises(TypeError):
        V.vsd(a, a, a, [1.0])  # taus is keyword-only


# --------------------------------------------------------------------------------------------------------
# Recall and AR
# --------------------------------------------------------------------------------------------------------


def test_bop_recall_vsd_by_hand():
    # Column tau_1: errors 0 and 1 -> half pass every threshold: 0.5.
    # Column tau_2: 0.3 passes 0.35..0.50 (4 of 10; 0.3 < 0.3 is false), inf never: 4/10 * 1/2 = 0.2.
    errors = np.array([[0.0, 0.3], [1.0, np.inf]])
    assert V.bop_recall_vsd(errors) == pytest.approx(0.35)
    assert V.bop_recall_vsd(np.zeros((3, 10))) == 1.0
    assert V.bop_recall_vsd(np.ones((3, 10))) == 0.0
    # A missing estimate as NaN is a failure too; 0.12 passes 0.15..0.50 (8 of 10).
    assert V.bop_recall_vsd(np.array([[0.12], [np.nan]])) == pytest.approx(0.4)
    # Custom thresholds.
    assert V.bop_recall_vsd(np.array([[0.2], [0.6]]), thresholds=[0.5, 0.7]) == pytest.approx(0.75)


def test_bop_recall_vsd_errors():
    with pytest.raises(ValueError, match=r"errors: expected shape \(n, T\)"):
        V.bop_recall_vsd(np.zeros(5))
    with pytest.raises(ValueError, match=r"errors: expected shape \(n, T\)"):
        V.bop_recall_vsd(np.zeros((0, 10)))
    with pytest.raises(ValueError, match="non-negative"):
        V.bop_recall_vsd(np.array([[-0.1]]))


def test_bop_ar_and_scores():
    # The paper's YCB-V BOP 2020 result: VSD 0.506, MSSD 0.567, MSPD 0.654 -> AR 0.5757 (reported 0.575).
    assert V.bop_ar(0.506, 0.567, 0.654) == pytest.approx(1.727 / 3)
    assert V.bop_ar(1.0, 1.0, 1.0) == 1.0
    s = V.BopScores.from_recalls(0.5, 0.25, 0.75)
    assert s == V.BopScores(ar=0.5, vsd=0.5, mssd=0.25, mspd=0.75)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.ar = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="recall_mssd"):
        V.bop_ar(0.5, 1.5, 0.5)
    with pytest.raises(ValueError, match="recall_vsd"):
        V.bop_ar(float("nan"), 0.5, 0.5)


def test_end_to_end_ar_from_errors():
    """Two targets of a 200 mm object: VSD errors per tau, MSSD (mm) and MSPD (px) -> AR."""
    from kppaf_core.evaluation.metrics import bop_recall_mspd, bop_recall_mssd

    gt = square(5, 5, 500.0)
    est = np.where(gt > 0, 525.0, 0.0)  # 25 mm behind: fails tau 10, 20 (25 >= 20), passes tau >= 30
    e_vsd = np.stack([V.vsd(est, gt, scene(gt), taus=V.vsd_taus(200.0)), np.ones(10)])  # 2nd: no estimate
    r_vsd = V.bop_recall_vsd(e_vsd)
    assert r_vsd == pytest.approx(8 / 10 / 2)
    r_mssd = bop_recall_mssd(np.array([25.0, np.inf]), 200.0)  # 25 < 30..100: 8 of 10, one of two targets
    r_mspd = bop_recall_mspd(np.array([12.0, np.inf]), 640.0)  # 12 < 15..50: 8 of 10
    scores = V.BopScores.from_recalls(r_vsd, r_mssd, r_mspd)
    assert scores.ar == pytest.approx(0.4)
