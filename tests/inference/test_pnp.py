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


# Issue 27 item 1: a real frame's potted meat can (video 0002, frame 13, the shipped ycbv4 model), its eight
# keypoints as torch on one thread put them (UV) and on two (UV2): at most 7e-6 px apart, and the pose
# moved 13 mm in depth: RANSAC keeps four nearly coplanar keypoints, and SQPnP returned one of their two
# poses or the other.
_CAN_UV = [[375.5067942784887, 292.55021391657925], [487.73445415319406, 274.83221339284], [375.0319660242981,
           292.13359954969445], [487.7979380113466, 275.77631659542755], [432.6820091097135, 284.1418264321189],
           [433.13382978208614, 284.57419593508183], [487.91801738610224, 274.3743918593706], [378.4696745151474,
           293.67120028327054]]
_CAN_UV2 = [[375.5067924367571, 292.55021179043035], [487.7344532450738, 274.8322133677328], [375.0319642454356,
            292.1335986501194], [487.79793708683815, 275.77631020801465], [432.68201252360495, 284.1418249566972],
            [433.1338302216114, 284.57420091560044], [487.9180153785066, 274.3743943905237], [378.469671974046,
            293.67119374493893]]
_CAN_XYZ = [[-52.769858, 11.299603, 33.311792], [44.927655, -9.980042, -47.13441], [-43.842575, -21.242105, -49.445655],
            [35.612077, 27.620093, 33.033522], [0.366307, -25.547749, 4.592189], [-4.9803, 24.505579, -32.207789],
            [42.678345, -22.621393, 32.299604], [-49.040762, 13.122321, -15.547879]]
_YCBV_K = [[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]]


def test_last_bit_changes_of_the_keypoints_do_not_change_the_pose():
    uv, xyz, K = np.array(_CAN_UV), np.array(_CAN_XYZ), np.array(_YCBV_K)
    a = solve_pnp(uv, xyz, K)
    b = solve_pnp(np.array(_CAN_UV2), xyz, K)
    assert a.inliers.tolist() == b.inliers.tolist() and a.num_inliers == 4
    assert np.abs(a.t_cam_obj_mm - b.t_cam_obj_mm).max() < 0.01
    assert np.abs(a.R_cam_obj - b.R_cam_obj).max() < 1e-5
    # And it is the better of the two poses of those four keypoints: the lower squared reprojection error.
    import cv2

    inl = a.inliers
    for p in (uv, np.array(_CAN_UV2)):
        for flags in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP):
            ok, r, t = cv2.solvePnP(xyz[inl], p[inl], K, None, flags=flags)
            r, t = cv2.solvePnPRefineLM(xyz[inl], p[inl], K, None, r, t)
            proj = cv2.projectPoints(xyz[inl], r, t, K, None)[0].reshape(-1, 2)
            mine = cv2.projectPoints(xyz[inl], cv2.Rodrigues(a.R_cam_obj)[0], a.t_cam_obj_mm, K, None)[0].reshape(-1, 2)
            assert ((mine - p[inl]) ** 2).sum() <= ((proj - p[inl]) ** 2).sum() + 1e-6
