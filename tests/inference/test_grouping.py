from __future__ import annotations

import doctest

import numpy as np
import pytest

from kppaf_core.inference import grouping as grouping_module
from kppaf_core.geometry import project
from kppaf_core.cli.bench_decode import PAPER_EDGES, box_keypoints_mm, rotation, synthetic_maps
from kppaf_core.config import GroupConfig, PeakConfig
from kppaf_core.inference.grouping import Instance, group, heatmaps_only
from kppaf_core.inference.peaks import Peaks, find_peaks
from kppaf_core.reference import group_reference

K_CAM = np.array([[600.0, 0, 319.5], [0, 600, 239.5], [0, 0, 1]])
MAP_HW = (60, 80)
IMAGE_HW = (480, 640)


def _box_uv(t_mm, rotvec=(0.5, -0.4, 0.3)) -> np.ndarray:
    """``(8, 2)`` projected corners of the 120 x 80 x 60 mm demo box."""
    return project(box_keypoints_mm(), rotation(rotvec), np.asarray(t_mm, float), K_CAM)[0]


def _decode(instances_uv, edges, cfg=GroupConfig(), **kw) -> list[Instance]:
    heat, pafs = synthetic_maps(instances_uv, edges, MAP_HW)
    return group(find_peaks(heat), pafs, edges, len(instances_uv[0]), cfg=cfg, image_hw=IMAGE_HW, **kw)


def _assert_matches(inst: Instance, uv_true: np.ndarray, tol_px: float = 1.0):
    """The instance holds exactly the true keypoints (NaN where the truth is NaN), each within tol_px."""
    missing = np.isnan(uv_true).any(axis=1)
    np.testing.assert_array_equal(inst.present, ~missing)
    assert np.isnan(inst.uv_px[missing]).all() and np.isnan(inst.peak_score[missing]).all()
    assert (inst.peak_index[missing] == -1).all()
    assert np.linalg.norm(inst.uv_px[~missing] - uv_true[~missing], axis=1).max() < tol_px
    assert inst.num_keypoints == int((~missing).sum())


def _match_each(instances: list[Instance], truths: list[np.ndarray]):
    assert len(instances) == len(truths)
    for truth in truths:
        best = min(instances, key=lambda inst: np.nanmean(np.linalg.norm(inst.uv_px - truth, axis=1)))
        _assert_matches(best, truth)


def test_one_instance_of_the_paper_graph():
    uv = _box_uv([15.0, -10.0, 650.0])
    out = _decode([uv], PAPER_EDGES)
    assert len(out) == 1
    _assert_matches(out[0], uv)
    inst = out[0]
    assert inst.uv_px.shape == (8, 2) and inst.peak_index.dtype == np.int64
    # Score: 8 peaks of about 1 and 12 edges of at most 1 each.
    assert 8 + 6 < inst.score <= 8 + 12 + 1e-6


def test_two_instances_side_by_side_and_heatmaps_only_mixes_them():
    a = _box_uv([-130.0, 0.0, 650.0])
    b = _box_uv([130.0, 10.0, 650.0], rotvec=(-0.3, 0.6, 0.2))
    out = _decode([a, b], PAPER_EDGES)
    _match_each(out, [a, b])
    assert out[0].score >= out[1].score
    # Without PAFs, one instance: each keypoint is the global maximum, i.e. one of the two objects.
    heat, _ = synthetic_maps([a, b], PAPER_EDGES, MAP_HW)
    only = heatmaps_only(heat)
    assert len(only) == 1 and only[0].num_keypoints == 8
    for k in range(8):
        assert min(np.linalg.norm(only[0].uv_px[k] - a[k]), np.linalg.norm(only[0].uv_px[k] - b[k])) < 1.0


def test_heatmaps_only_threshold_and_empty():
    uv = _box_uv([0.0, 0.0, 650.0])
    heat, _ = synthetic_maps([uv], PAPER_EDGES, MAP_HW)
    heat[3] *= 0.05
    (inst,) = heatmaps_only(heat)
    assert inst.num_keypoints == 7 and np.isnan(inst.uv_px[3]).all() and inst.peak_index[3] == -1
    assert inst.score == pytest.approx(float(np.nansum(inst.peak_score)))
    assert heatmaps_only(np.zeros((8, 60, 80), np.float32)) == []


def test_chain_graph_two_instances():
    chain = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])
    a = np.array([[60, 60], [120, 90], [180, 60], [240, 90], [300, 60]], float)
    b = a + [280, 300]
    _match_each(_decode([a, b], chain), [a, b])


def test_star_graph_with_edges_in_both_directions():
    star = np.array([[0, 1], [2, 0], [0, 3], [4, 0], [0, 5]])
    centre = np.array([200.0, 200.0])
    ang = np.linspace(0, 2 * np.pi, 5, endpoint=False) + 0.3
    a = np.vstack([centre, centre + 90 * np.stack([np.cos(ang), np.sin(ang)], 1)])
    b = a + [260, 60]
    _match_each(_decode([a, b], star), [a, b])


def test_occluded_keypoint_is_nan():
    uv = _box_uv([15.0, -10.0, 650.0])
    uv[2] = np.nan  # no blob and no PAF on its three edges
    out = _decode([uv], PAPER_EDGES)
    assert len(out) == 1
    _assert_matches(out[0], uv)


def test_partial_instances_are_merged():
    uv = np.array([[100, 100], [180, 120], [260, 100], [340, 120]], float)
    cfg = GroupConfig(min_keypoints=2)
    # Edges 0-1 and 2-3 build two partial instances first; 1-2 joins them.
    split = _decode([uv], np.array([[0, 1], [2, 3]]), cfg)
    assert sorted(i.num_keypoints for i in split) == [2, 2]
    merged = _decode([uv], np.array([[0, 1], [2, 3], [1, 2]]), cfg)
    assert len(merged) == 1
    _assert_matches(merged[0], uv)
    assert merged[0].score == pytest.approx(sum(i.score for i in split) + 1.0, abs=0.05)


def _line_peaks(xs: list[float], kps: list[int]) -> Peaks:
    return Peaks(np.array(kps), np.array([[x, 99.5] for x in xs]), np.ones(len(xs), np.float32))


def test_conflicting_partial_instances_are_not_merged():
    # a0 - a1 and b2 - b1 form two instances that both hold a keypoint of type 1; edge 0-2 would join them.
    peaks = _line_peaks([99.5, 179.5, 259.5, 339.5], [0, 1, 1, 2])  # a0, a1, b1, b2
    edges = np.array([[0, 1], [2, 1], [0, 2]])
    pafs = np.zeros((6, 20, 50), np.float32)
    pafs[0], pafs[2], pafs[4] = 1.0, -1.0, 1.0  # +x, -x, +x everywhere
    # With H = 160 px, segments longer than 80 px are penalised: the short pairs win each edge.
    kw = dict(cfg=GroupConfig(min_keypoints=2), image_hw=(160, 400))
    for fn in (group, group_reference):
        out = fn(peaks, pafs, edges, 3, **kw)
        assert sorted(i.peak_index.tolist() for i in out) == [[-1, 2, 3], [0, 1, -1]]


def test_filters_min_keypoints_and_mean_score():
    uv = _box_uv([15.0, -10.0, 650.0])
    assert len(_decode([uv], PAPER_EDGES, GroupConfig(min_keypoints=9))) == 0
    (inst,) = _decode([uv], PAPER_EDGES)
    mean = inst.score / inst.num_keypoints
    assert len(_decode([uv], PAPER_EDGES, GroupConfig(min_mean_score=mean - 1e-6))) == 1
    assert len(_decode([uv], PAPER_EDGES, GroupConfig(min_mean_score=mean + 1e-6))) == 0


def test_wrong_directions_are_rejected():
    uv = np.array([[100, 100], [200, 100], [300, 100], [400, 100]], float)
    chain = np.array([[0, 1], [1, 2], [2, 3]])
    heat, pafs = synthetic_maps([uv], chain, MAP_HW)
    assert len(group(find_peaks(heat), -pafs, chain, 4, image_hw=IMAGE_HW)) == 0
    assert len(group(find_peaks(heat), pafs, chain, 4, image_hw=IMAGE_HW)) == 1


def _random_case(rng: np.random.Generator):
    k = int(rng.integers(4, 9))
    perm = rng.permutation(k)
    edges = [(int(perm[rng.integers(0, i)]), int(perm[i])) for i in range(1, k)]  # a random spanning tree
    for _ in range(int(rng.integers(0, k))):
        a, b = rng.choice(k, 2, replace=False)
        if (a, b) not in edges and (b, a) not in edges:
            edges.append((int(a), int(b)))
    edges = [e if rng.random() < 0.5 else e[::-1] for e in edges]
    edges = np.array([edges[i] for i in rng.permutation(len(edges))])
    truths = []
    for _ in range(int(rng.integers(1, 4))):
        uv = rng.uniform([20, 20], [620, 460], (k, 2))
        uv = (uv - uv.mean(0)) * rng.uniform(0.15, 0.4) + rng.uniform([100, 100], [540, 380])
        uv[rng.random(k) < 0.1] = np.nan
        truths.append(uv)
    heat, pafs = synthetic_maps(truths, edges, MAP_HW)
    spurious = rng.uniform([0, 0], [640, 480], (k, 2))  # one distractor blob per channel, some too weak
    distract, _ = synthetic_maps([spurious], np.zeros((0, 2), np.int64), MAP_HW)
    heat = np.maximum(heat, distract * rng.uniform(0.05, 0.6, (k, 1, 1)).astype(np.float32))
    heat += rng.normal(0, 0.02, heat.shape).astype(np.float32)
    pafs += rng.normal(0, 0.1, pafs.shape).astype(np.float32)
    return heat, pafs, edges, k


def test_fast_agrees_with_reference_on_random_cases():
    rng = np.random.default_rng(0)
    cfgs = [GroupConfig(min_keypoints=2), GroupConfig(long_limb_penalty=False, min_fraction=0.5, min_keypoints=1)]
    total = 0
    for case in range(20):
        heat, pafs, edges, k = _random_case(rng)
        peaks = find_peaks(heat, cfg=PeakConfig(threshold=0.08))
        cfg = cfgs[case % 2]
        fast = group(peaks, pafs, edges, k, cfg=cfg, image_hw=IMAGE_HW)
        ref = group_reference(peaks, pafs, edges, k, cfg=cfg, image_hw=IMAGE_HW)
        assert len(fast) == len(ref)
        for f, r in zip(fast, ref):
            np.testing.assert_array_equal(f.peak_index, r.peak_index)
            np.testing.assert_array_equal(f.uv_px, r.uv_px)
            assert f.score == pytest.approx(r.score, abs=1e-9)
            assert f.num_keypoints == r.num_keypoints
        total += len(fast)
    assert total > 20  # the cases do produce instances


def test_no_peaks_or_no_edges():
    pafs = np.zeros((24, 60, 80), np.float32)
    assert group(Peaks.empty(), pafs, PAPER_EDGES, 8) == []
    p = Peaks(np.array([0, 1]), np.array([[10.0, 10.0], [50.0, 10.0]]), np.ones(2, np.float32))
    assert group(p, np.zeros((0, 60, 80), np.float32), np.zeros((0, 2), np.int64), 2) == []
    assert group(p, np.zeros((0, 60, 80), np.float32), [], 2) == []
    # Edges as a list of pairs, as a keypoint set holds them.
    uv = np.array([[100, 100], [200, 100], [300, 100], [400, 100]], float)
    chain = [(0, 1), (1, 2), (2, 3)]
    heat, pafs = synthetic_maps([uv], np.array(chain), MAP_HW)
    assert len(group(find_peaks(heat), pafs, chain, 4, image_hw=IMAGE_HW)) == 1


def test_input_checks():
    p = Peaks(np.array([0, 1]), np.array([[10.0, 10.0], [50.0, 10.0]]), np.ones(2, np.float32))
    with pytest.raises(ValueError, match=r"pafs should be \(2E, Hm, Wm\) = \(24, Hm, Wm\), got shape \(12, 60, 80\)"):
        group(p, np.zeros((12, 60, 80)), PAPER_EDGES, 8)
    with pytest.raises(ValueError, match=r"edges should be \(E, 2\)"):
        group(p, np.zeros((24, 60, 80)), PAPER_EDGES.reshape(-1), 8)
    with pytest.raises(ValueError, match="edges should index keypoints 0..6"):
        group(p, np.zeros((24, 60, 80)), PAPER_EDGES, 7)
    with pytest.raises(ValueError, match="two different keypoints"):
        group(p, np.zeros((2, 60, 80)), np.array([[1, 1]]), 8)
    with pytest.raises(ValueError, match="peaks.kp should be in 0..0"):
        group(p, np.zeros((0, 60, 80)), np.zeros((0, 2), np.int64), 1)
    bad = Peaks(np.array([0, 1]), np.zeros((2, 3)), np.ones(2, np.float32))
    with pytest.raises(ValueError, match=r"uv_px \(M, 2\)"):
        group(bad, np.zeros((24, 60, 80)), PAPER_EDGES, 8)


def test_doctests():
    assert doctest.testmod(grouping_module, raise_on_error=False).failed == 0
