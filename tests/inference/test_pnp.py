from __future__ import annotations

import doctest

import numpy as np
import pytest

from kppaf_core.inference import pnp as pnp_module
from kppaf_core.geometry import project
from kppaf_core.cli.bench_decode import PAPER_EDGES, box_keypoints_mm, noisy_scene, rotation, synthetic_maps
from kppaf_core.inference.grouping import Instance, group
from kppaf_core.inference.peaks import find_peaks
from kppaf_core.config import PnPConfig
from kppaf_core.inference.pnp import PnPResult, solve_instances, solve_pnp

K_CAM = np.array([[600.0, 0, 319.5], [0, 600, 239.5], [0, 0, 1]])  # 640 x 480
PTS = box_keypoints_mm()
R_TRUE = rotation([0.5, -0.4, 0.3])
T_TRUE = np.array([15.0, -10.0, 650.0])


def _rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def _instance(uv: np.ndarray) -> Instance:
    have = np.isfinite(uv).all(axis=1)
    return Instance(uv, np.where(have, 1.0, np.nan), np.where(have, np.arange(len(uv)), -1),
                    float(have.sum()), int(have.sum()))


@pytest.mark.parametrize("method", ["sqpnp", "epnp", "ap3p"])
@pytest.mark.parametrize("refine", [True, False])
def test_recovers_a_known_pose_noise_free(method, refine):
    uv = project(PTS, R_TRUE, T_TRUE, K_CAM)[0]
    res = solve_pnp(uv, PTS, K_CAM, cfg=PnPConfig(method=method, refine=refine))
    assert isinstance(res, PnPResult)
    assert _rot_err_deg(res.R_cam_obj, R_TRUE) < 0.1
    assert np.linalg.norm(res.t_cam_obj_mm - T_TRUE) < 0.5
    assert res.num_inliers == 8 and res.inliers.all() and res.reproj_error_px < 1e-3
    T = res.T_cam_obj
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, :3], res.R_cam_obj)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    np.testing.assert_allclose(T[:3, :3] @ PTS[0] + T[:3, 3], res.R_cam_obj @ PTS[0] + res.t_cam_obj_mm)


def test_noise_and_one_outlier():
    rot, trans = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        uv = project(PTS, R_TRUE, T_TRUE, K_CAM)[0] + rng.normal(0, 1.5, (8, 2))
        bad = int(rng.integers(8))
        uv[bad] += [45.0, -35.0]
        res = solve_pnp(uv, PTS, K_CAM)
        assert res is not None
        assert not res.inliers[bad] and res.num_inliers == 7
        assert res.reproj_error_px < 4.0
        rot.append(_rot_err_deg(res.R_cam_obj, R_TRUE))
        trans.append(np.linalg.norm(res.t_cam_obj_mm - T_TRUE))
    assert np.median(rot) < 2.0 and max(rot) < 5.0
    assert np.median(trans) < 10.0 and max(trans) < 30.0
    # Without RANSAC the outlier would pull the pose: plain least squares on all 8 points is worse.
    rng = np.random.default_rng(0)
    uv = project(PTS, R_TRUE, T_TRUE, K_CAM)[0] + rng.normal(0, 1.5, (8, 2))
    uv[3] += [45.0, -35.0]
    loose = solve_pnp(uv, PTS, K_CAM, cfg=PnPConfig(reproj_threshold_px=1000.0))
    tight = solve_pnp(uv, PTS, K_CAM)
    assert loose.num_inliers == 8
    assert _rot_err_deg(tight.R_cam_obj, R_TRUE) < _rot_err_deg(loose.R_cam_obj, R_TRUE)


def test_nan_keypoints_are_ignored_and_too_few_give_none():
    uv = project(PTS, R_TRUE, T_TRUE, K_CAM)[0]
    uv[[1, 6]] = np.nan
    res = solve_pnp(uv, PTS, K_CAM)
    assert res is not None and res.inliers.tolist() == [True, False, True, True, True, True, False, True]
    assert np.linalg.norm(res.t_cam_obj_mm - T_TRUE) < 0.5
    uv[[0, 2, 3, 4]] = np.nan  # 2 finite points left
    assert solve_pnp(uv, PTS, K_CAM) is None
    four = project(PTS, R_TRUE, T_TRUE, K_CAM)[0]
    four[4:] = np.nan
    assert solve_pnp(four, PTS, K_CAM, cfg=PnPConfig(min_keypoints=5)) is None
    res4 = solve_pnp(four, PTS, K_CAM)
    assert res4 is not None and res4.num_inliers == 4


def test_degenerate_input_gives_none_not_an_exception():
    assert solve_pnp(np.zeros((8, 2)), PTS, K_CAM) is None  # all points on one pixel
    assert solve_pnp(np.random.default_rng(0).uniform(0, 640, (8, 2)), PTS, K_CAM) is None  # no consensus
    assert solve_pnp(project(PTS, R_TRUE, T_TRUE, K_CAM)[0], np.zeros((8, 3)), K_CAM) is None  # a point object
    assert solve_pnp(np.full((8, 2), np.inf), PTS, K_CAM) is None


def test_input_checks():
    uv = project(PTS, R_TRUE, T_TRUE, K_CAM)[0]
    with pytest.raises(ValueError, match=r"uv_px should be \(N, 2\), got shape \(8, 3\)"):
        solve_pnp(np.zeros((8, 3)), PTS, K_CAM)
    with pytest.raises(ValueError, match=r"pts_obj_mm should be \(N, 3\) = \(8, 3\), got shape \(7, 3\)"):
        solve_pnp(uv, PTS[:7], K_CAM)
    with pytest.raises(ValueError, match=r"K should be \(3, 3\)"):
        solve_pnp(uv, PTS, K_CAM[:2])
    with pytest.raises(ValueError, match="cfg.method"):
        solve_pnp(uv, PTS, K_CAM, cfg=PnPConfig(method="dls"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"pts_obj_mm should be \(K, 3\)"):
        solve_instances([], PTS[:, :2], K_CAM)
    with pytest.raises(ValueError, match="keep should be"):
        solve_instances([], PTS, K_CAM, keep="first")  # type: ignore[arg-type]


def test_solve_instances_all_and_best():
    rng = np.random.default_rng(1)
    good = project(PTS, R_TRUE, T_TRUE, K_CAM)[0] + rng.normal(0, 0.5, (8, 2))
    other_R, other_t = rotation([0.1, 0.2, -0.3]), np.array([-120.0, 30.0, 800.0])
    worse = project(PTS, other_R, other_t, K_CAM)[0] + rng.normal(0, 0.5, (8, 2))
    worse[[2, 5]] += [[60.0, 40.0], [-50.0, 70.0]]  # two outliers: 6 inliers
    sparse = good.copy()
    sparse[:5] = np.nan  # 3 keypoints: no pose
    instances = [_instance(worse), _instance(sparse), _instance(good)]
    everything = solve_instances(instances, PTS, K_CAM)
    assert [inst for inst, _ in everything] == [instances[0], instances[2]]
    assert [res.num_inliers for _, res in everything] == [6, 8]
    (best,) = solve_instances(instances, PTS, K_CAM, keep="best")
    assert best[0] is instances[2]
    assert np.linalg.norm(best[1].t_cam_obj_mm - T_TRUE) < 5
    # Equal inliers: the lower reprojection error wins.
    noisier = project(PTS, R_TRUE, T_TRUE, K_CAM)[0] + rng.normal(0, 2.0, (8, 2))
    (best,) = solve_instances([_instance(noisier), _instance(good)], PTS, K_CAM, keep="best")
    assert best[0].uv_px is good
    assert solve_instances([], PTS, K_CAM, keep="best") == []


def test_round_trip_maps_to_pose():
    uv = project(PTS, R_TRUE, T_TRUE, K_CAM)[0]
    heat, pafs = synthetic_maps([uv], PAPER_EDGES, (60, 80))
    (inst, res), = solve_instances(group(find_peaks(heat), pafs, PAPER_EDGES, 8, image_hw=(480, 640)), PTS,
                                   K_CAM, keep="best")
    assert inst.num_keypoints == 8
    assert _rot_err_deg(res.R_cam_obj, R_TRUE) < 0.2
    assert np.linalg.norm(res.t_cam_obj_mm - T_TRUE) < 1.0
    # The benchmark's scene: map noise and spurious peaks.
    heat, pafs, K, pts, R, t = noisy_scene(0)
    (inst, res), = solve_instances(group(find_peaks(heat), pafs, PAPER_EDGES, 8, image_hw=(480, 640)), pts, K,
                                   keep="best")
    assert _rot_err_deg(res.R_cam_obj, R) < 0.5 and np.linalg.norm(res.t_cam_obj_mm - t) < 3.0


def test_doctests():
    assert doctest.testmod(pnp_module, raise_on_error=False).failed == 0


def test_warm_up_runs_each_opencv_path_and_leaves_results_alone():
    # warm_up is what Predictor runs at load so that the first frame's PnP is not the slow one (kppaf bench
    # --only pnp measures it); it must not change what solve_pnp answers.
    from kppaf_core.inference.pnp import solve_pnp, warm_up

    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    pts = np.array([[x, y, z] for x in (-50, 50) for y in (-40, 40) for z in (-30, 30)], float)
    p = pts + [0, 0, 500.0]
    uv = p[:, :2] / p[:, 2:] * 600 + [320, 240]
    before = solve_pnp(uv, pts, K)
    warm_up()
    after = solve_pnp(uv, pts, K)
    np.testing.assert_array_equal(before.T_cam_obj, after.T_cam_obj)
