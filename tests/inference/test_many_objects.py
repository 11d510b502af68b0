"""Decoding and labels for a many-object model (YCB-V's 21 objects: 169 heatmap and 504 PAF channels): the
one-pass paths (all objects' peaks at once, ``group_many``, ``render_labels_multi`` drawing only the classes
in view) must give exactly what the one-object paths give object by object."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kppaf_core.cli.bench_decode import (PAPER_EDGES, decode_per_object, many_objects_frame, many_objects_maps,
                                         synthetic_maps)
from kppaf_core.cli.bench_labels import many_objects_input, render_per_class
from kppaf_core.config import DecodeConfig, GroupConfig, LabelConfig, PeakConfig
from kppaf_core.inference.grouping import group, group_many, heatmaps_only
from kppaf_core.inference.peaks import Peaks, find_peaks, global_maxima
from kppaf_core.inference.predict import decode
from kppaf_core.learning.dataset import channel_slices
from kppaf_core.learning.labels import render_labels, render_labels_multi

IDENTITY = np.array([[1.0, 0, 0], [0, 1, 0]])
HW = (480, 640)


def _frame(seed: int, n: int):
    objects, K, present, uv, poses = many_objects_frame(seed, num_present=n)
    heat, pafs = many_objects_maps(objects, uv, seed=seed)
    return objects, K, present, uv, poses, heat, pafs


def _assert_same_instances(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.uv_px, y.uv_px)
        np.testing.assert_array_equal(x.peak_index, y.peak_index)
        np.testing.assert_array_equal(x.peak_score, y.peak_score)
        assert x.score == y.score and x.num_keypoints == y.num_keypoints


def test_the_frame_has_the_21_object_channel_layout():
    objects, K, present, uv, poses, heat, pafs = _frame(0, 6)
    assert len(objects) == 21 and heat.shape == (169, 60, 80) and pafs.shape == (504, 60, 80)
    assert len(present) == 6 and sorted(uv) == present
    absent = [o for o in range(21) if o not in present]
    # The absent objects' channels hold noise only, below the peak threshold.
    assert all(np.abs(heat[8 * o:8 * o + 8]).max() < PeakConfig().threshold for o in absent)


@pytest.mark.parametrize("n", [3, 6, 9])
def test_decode_finds_each_object_in_view_with_its_keypoints_and_pose(n):
    objects, K, present, uv, poses, heat, pafs = _frame(n, n)
    found, timings = decode(heat, pafs, objects, K, A_in_img=IDENTITY, input_hw=HW, cfg=DecodeConfig(keep="best"))
    assert [i.obj_id - 1 for i in found] == present  # each object in view once, nothing else
    for inst, o in zip(found, present):
        assert inst.has_pose and inst.inliers.all()
        assert np.linalg.norm(inst.uv_px - uv[o], axis=1).max() < 1.0  # the 8 keypoints, sub-pixel
        R, t = poses[o]
        assert np.abs(inst.t_cam_obj_mm - t).max() < 5.0
        assert np.degrees(np.arccos(np.clip((np.trace(inst.R_cam_obj.T @ R) - 1) / 2, -1, 1))) < 1.0
    assert set(timings) == {"peaks_grouping", "pnp"}


@pytest.mark.parametrize("seed", range(3))
def test_decode_equals_the_per_object_loop(seed):
    objects, K, present, uv, poses, heat, pafs = _frame(seed, 7)
    found, _ = decode(heat, pafs, objects, K, A_in_img=IDENTITY, input_hw=HW, cfg=DecodeConfig(keep="best"))
    loop = decode_per_object(heat, pafs, objects, K, input_hw=HW, cfg=DecodeConfig(keep="best"))
    assert [i.obj_id for i in found] == [o for o, _, _ in loop]
    for inst, (_, ref, res) in zip(found, loop):
        np.testing.assert_array_equal(inst.uv_px, ref.uv_px)
        np.testing.assert_array_equal(inst.R_cam_obj, res.R_cam_obj)
        np.testing.assert_array_equal(inst.t_cam_obj_mm, res.t_cam_obj_mm)
        assert inst.reproj_error_px == res.reproj_error_px


@pytest.mark.parametrize("mode", ["heatmaps", "paf+heatmaps"])
def test_the_heatmap_modes_give_each_objects_global_maxima(mode):
    objects, K, present, uv, poses, heat, pafs = _frame(4, 5)
    silent = present[0]
    pafs[24 * silent:24 * silent + 24] = 0.0  # one object's PAFs not learnt: only the heatmaps find it
    cfg = dataclasses.replace(DecodeConfig(), mode=mode)
    found, _ = decode(heat, pafs, objects, K, A_in_img=IDENTITY, input_hw=HW, cfg=cfg)
    assert sorted(i.obj_id - 1 for i in found if i.has_pose) == present
    by_obj = {i.obj_id - 1: i for i in found}
    for o, (hs, _) in zip(range(21), channel_slices(objects)):
        if o not in present:
            continue
        (alone,) = heatmaps_only(heat[hs], cfg=cfg.peaks)
        if mode == "heatmaps" or o == silent:
            np.testing.assert_array_equal(by_obj[o].uv_px, alone.uv_px)
        else:  # the PAF grouping's instance where it finds one
            (grouped,) = group(find_peaks(heat[hs]), pafs[24 * o:24 * o + 24], PAPER_EDGES, 8, image_hw=HW)
            np.testing.assert_array_equal(by_obj[o].uv_px, grouped.uv_px)


def test_peaks_of_all_channels_split_by_object_equal_each_objects_peaks():
    objects, K, present, uv, poses, heat, pafs = _frame(1, 8)
    slices = channel_slices(objects)
    starts = [hs.start for hs, _ in slices] + [168]
    for find in (find_peaks, global_maxima):
        split = find(heat[:168]).split(starts)
        assert len(split) == 21
        for part, (hs, _) in zip(split, slices):
            alone = find(heat[hs])
            np.testing.assert_array_equal(part.kp, alone.kp)
            np.testing.assert_array_equal(part.uv_px, alone.uv_px)
            np.testing.assert_array_equal(part.score, alone.score)
    assert [len(p) > 0 for p in find_peaks(heat[:168]).split(starts)] == [o in present for o in range(21)]
    assert Peaks.empty().split([0, 8, 16])[1].kp.tolist() == []


def test_a_nan_cell_is_no_peak_and_hides_its_neighbours():
    h = np.zeros((2, 10, 12), np.float32)
    h[0, 3, 3], h[0, 3, 4] = 0.9, np.nan  # a maximum next to a NaN
    h[1, 6, 8] = 0.7  # an ordinary one in the other channel
    h[1, 0, 0] = np.nan
    p = find_peaks(h)
    assert p.kp.tolist() == [1] and np.isfinite(p.uv_px).all() and p.score.tolist() == [pytest.approx(0.7)]


def _several_instances_case(rng):
    """Three objects of the paper graph, two of them seen twice (PAFs averaged over both), one not at all."""
    heats, pafs, truths = [], [], []
    for n_inst in (2, 0, 1, 2):
        uvs = [np.column_stack([rng.uniform(100, 540, 1) + rng.uniform(-40, 40, 8),
                                rng.uniform(100, 380, 1) + rng.uniform(-40, 40, 8)]) for _ in range(n_inst)]
        if n_inst:
            h, p = synthetic_maps(uvs, PAPER_EDGES, (60, 80))
        else:
            h, p = np.zeros((8, 60, 80), np.float32), np.zeros((24, 60, 80), np.float32)
        heats.append(h)
        pafs.append(p)
        truths.append(uvs)
    return np.concatenate(heats), np.concatenate(pafs), truths


@pytest.mark.parametrize("seed", range(4))
def test_group_many_equals_group_object_by_object(seed):
    heat, pafs, _ = _several_instances_case(np.random.default_rng(seed))
    starts = [0, 8, 16, 24, 32]
    peaks = find_peaks(heat).split(starts)
    for cfg in (GroupConfig(), GroupConfig(min_keypoints=2, long_limb_penalty=False)):
        many = group_many(peaks, pafs, [PAPER_EDGES] * 4, [8] * 4, [0, 24, 48, 72], cfg=cfg, image_hw=HW)
        assert len(many) == 4 and many[1] == []
        for o in range(4):
            _assert_same_instances(many[o], group(peaks[o], pafs[24 * o:24 * o + 24], PAPER_EDGES, 8, cfg=cfg,
                                                  image_hw=HW))
    assert sum(len(m) for m in many) >= 3


def test_group_many_checks_its_inputs():
    heat, pafs, _ = _several_instances_case(np.random.default_rng(0))
    peaks = find_peaks(heat).split([0, 8, 16])
    with pytest.raises(ValueError, match="one entry per object"):
        group_many(peaks, pafs, [PAPER_EDGES], [8, 8], [0, 24])
    with pytest.raises(ValueError, match=r"pafs should be \(C, Hm, Wm\)"):
        group_many(peaks, pafs[0], [PAPER_EDGES] * 2, [8, 8], [0, 24])
    with pytest.raises(ValueError, match=r"pafs should be \(2E, Hm, Wm\) = \(24, Hm, Wm\), got shape \(8, 60, 80\)"):
        group_many(peaks, pafs[:32], [PAPER_EDGES] * 2, [8, 8], [0, 24])  # the second object's PAFs cut short
    with pytest.raises(ValueError, match="edges should index keypoints 0..6"):
        group_many(peaks, pafs, [PAPER_EDGES] * 2, [8, 7], [0, 24])
    assert group_many([], pafs, [], [], []) == []


# --- labels ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [0, 3, 9, 21])
def test_21_object_labels_equal_the_per_object_labels_stacked(n):
    per_class = many_objects_input(n, num_present=n)
    heat, pafs = render_labels_multi(per_class, image_hw=HW)
    assert heat.shape == (169, 60, 80) and pafs.shape == (504, 60, 80)
    want_heat, want_pafs = render_per_class(per_class, image_hw=HW)
    np.testing.assert_array_equal(heat, want_heat)
    np.testing.assert_array_equal(pafs, want_pafs)
    seen = [c for c, (uv, _, _) in enumerate(per_class) if len(uv)]
    assert all(heat[8 * c:8 * c + 8].max() > 0.9 and np.abs(pafs[24 * c:24 * c + 24]).max() > 0.9 for c in seen)
    for c in set(range(21)) - set(seen):
        assert not heat[8 * c:8 * c + 8].any() and not pafs[24 * c:24 * c + 24].any()
    if n == 0:
        assert (heat[-1] == 1.0).all()


@pytest.mark.parametrize("seed", range(6))
def test_mixed_classes_equal_their_own_labels(seed):
    """Classes seen twice (drawn on their own), seen once with hidden or off-image keypoints (drawn together),
    and absent, with other label settings too."""
    rng = np.random.default_rng(seed)
    per_class = many_objects_input(seed, num_present=8)
    for c, (uv, vis, edges) in enumerate(per_class):
        if not len(uv):
            continue
        vis = vis.copy()
        vis[0, rng.integers(8)] = c % 2 == 0  # some classes lose a keypoint
        if c % 3 == 0:
            uv, vis = np.concatenate([uv, uv + [70.0, -40.0]]), np.concatenate([vis, vis])
        elif c % 3 == 1:
            uv = uv + rng.uniform(-400, 400, 2)  # partly or wholly off the image
        per_class[c] = (uv, vis, edges)
    for cfg in (LabelConfig(), LabelConfig(sigma_px=4.0, exp_cut=2.0, paf_width_cells=2.5)):
        heat, pafs = render_labels_multi(per_class, image_hw=HW, cfg=cfg)
        alone = [render_labels(*c, image_hw=HW, cfg=cfg) for c in per_class]
        keypoints = np.concatenate([h[:-1] for h, _ in alone])
        np.testing.assert_array_equal(heat[:-1], keypoints)
        np.testing.assert_array_equal(heat[-1], np.maximum(1 - keypoints.max(axis=0), 0))
        np.testing.assert_array_equal(pafs, np.concatenate([p for _, p in alone]))
