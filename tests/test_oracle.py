"""The decoder fed with the labels themselves in place of the network: grouping and PnP must give the
poses back (the oracle round trip), and PAFs must separate instances that heatmaps alone cannot."""

from __future__ import annotations

import numpy as np
import pytest

from kppaf_core.config import DecodeConfig, LabelConfig
from kppaf_core.learning.dataset import ObjectSpec
from kppaf_core.objects.keypoint_set import ring_edges
from kppaf_core.geometry import project
from kppaf_core.learning.labels import render_labels
from kppaf_core.inference.predict import decode

K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
IDENTITY = np.array([[1.0, 0, 0], [0, 1, 0]])
HW = (480, 640)


def cube_object(size_mm: float = 100.0) -> ObjectSpec:
    h = size_mm / 2
    xyz = np.array([[x, y, z] for z in (-h, h) for x, y in ((h, h), (-h, h), (-h, -h), (h, -h))])
    return ObjectSpec(obj_id=1, xyz_mm=xyz, edges=np.array(ring_edges(xyz, np.array([0, 0, 1.0]))))


def rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(deg)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def labels_for(obj, poses):
    uv = np.stack([project(obj.xyz_mm, R, t, K)[0] for R, t in poses])  # (I, K, 2)
    return render_labels(uv, np.ones(uv.shape[:2], bool), obj.edges, image_hw=HW, cfg=LabelConfig())


def add_mm(R_est, t_est, R_gt, t_gt, pts):
    return float(np.linalg.norm((pts @ R_est.T + t_est) - (pts @ R_gt.T + t_gt), axis=1).mean())


@pytest.mark.parametrize("seed", range(5))
def test_oracle_round_trip_recovers_the_pose(seed):
    rng = np.random.default_rng(seed)
    obj = cube_object()
    R = rot(rng.normal(size=3), rng.uniform(10, 80))
    t = np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(600, 900)])
    heatmaps, pafs = labels_for(obj, [(R, t)])
    out, timings = decode(heatmaps, pafs, [obj], K, A_in_img=IDENTITY, input_hw=HW, cfg=DecodeConfig())
    assert len(out) == 1 and out[0].has_pose
    surface = np.random.default_rng(0).uniform(-50, 50, size=(2000, 3))
    assert add_mm(out[0].R_cam_obj, out[0].t_cam_obj_mm, R, t, surface) < 1.0
    assert set(timings) == {"peaks_grouping", "pnp"}


def test_two_instances_are_separated_by_pafs_not_by_heatmaps():
    obj = cube_object()
    R1, R2 = rot([1, 1, 0], 30), rot([0, 1, 1], -25)
    poses = [(R1, np.array([-150.0, 0, 800])), (R2, np.array([150.0, 20, 850]))]
    heatmaps, pafs = labels_for(obj, poses)
    cfg = DecodeConfig(keep="all")
    out, _ = decode(heatmaps, pafs, [obj], K, A_in_img=IDENTITY, input_hw=HW, cfg=cfg)
    posed = [o for o in out if o.has_pose]
    assert len(posed) == 2
    pts = obj.xyz_mm
    for R, t in poses:
        best = min(add_mm(o.R_cam_obj, o.t_cam_obj_mm, R, t, pts) for o in posed)
        assert best < 1.0
    # Heatmaps only: one instance of the global maxima, which mixes or misses the two objects.
    only, _ = decode(heatmaps, pafs, [obj], K, A_in_img=IDENTITY, input_hw=HW,
                     cfg=DecodeConfig(mode="heatmaps", keep="all"))
    assert len([o for o in only if o.has_pose]) <= 1
    recovered = sum(min(add_mm(o.R_cam_obj, o.t_cam_obj_mm, R, t, pts) for o in only if o.has_pose) < 1.0
                    for R, t in poses) if any(o.has_pose for o in only) else 0
    assert recovered <= 1


def test_keep_best_gives_one_instance_per_class():
    obj = cube_object()
    poses = [(rot([1, 0, 0], 20), np.array([-150.0, 0, 800])), (rot([0, 1, 0], 20), np.array([150.0, 0, 800]))]
    heatmaps, pafs = labels_for(obj, poses)
    out, _ = decode(heatmaps, pafs, [obj], K, A_in_img=IDENTITY, input_hw=HW, cfg=DecodeConfig(keep="best"))
    assert len(out) == 1 and out[0].has_pose
