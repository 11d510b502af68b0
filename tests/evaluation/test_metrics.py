"""Tests for kppaf_core.evaluation.metrics: hand-worked numbers, invariants and plain reference loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kppaf_core.evaluation import metrics as M

# --------------------------------------------------------------------------------------------------------
# Helpers and plain references (written for clarity, not speed)
# --------------------------------------------------------------------------------------------------------

K = np.array([[600.0, 0.0, 320.0], [0.0, 550.0, 240.0], [0.0, 0.0, 1.0]])


def rot_z(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def rigid(R: np.ndarray, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def cylinder_pts(n_around: int = 12, heights=(-30.0, 0.0, 30.0), radius: float = 40.0) -> np.ndarray:
    """Rings of points: closed under rotations about z by multiples of 360 / n_around degrees."""
    a = 2 * np.pi * np.arange(n_around) / n_around
    return np.array([[radius * np.cos(x), radius * np.sin(x), h] for h in heights for x in a])


def random_poses(rng: np.random.Generator, B: int, *, noise_rad: float = 0.1, noise_mm: float = 20.0):
    R_gt = Rotation.random(B, random_state=rng.integers(1 << 31)).as_matrix()
    t_gt = rng.normal(size=(B, 3)) * 50 + [0, 0, 800]
    R_est = Rotation.from_rotvec(rng.normal(size=(B, 3)) * noise_rad).as_matrix() @ R_gt
    t_est = t_gt + rng.normal(size=(B, 3)) * noise_mm
    return R_est, t_est, R_gt, t_gt


def transform(R, t, pts):
    return [[sum(R[i][j] * p[j] for j in range(3)) + t[i] for i in range(3)] for p in pts]


def add_ref(R_e, t_e, R_g, t_g, pts) -> float:
    a, b = transform(R_e, t_e, pts), transform(R_g, t_g, pts)
    return sum(math.dist(x, y) for x, y in zip(a, b)) / len(pts)


def adds_ref(R_e, t_e, R_g, t_g, pts) -> float:
    """Python double loop: for each true-posed point, the closest estimated-posed point."""
    est, gt = transform(R_e, t_e, pts), transform(R_g, t_g, pts)
    total = 0.0
    for g in gt:
        best = math.inf
        for e in est:
            best = min(best, math.dist(g, e))
        total += best
    return total / len(pts)


def adds_brute(R_e, t_e, R_g, t_g, pts) -> float:
    """Full distance matrix in numpy (exact, O(N^2))."""
    est, gt = pts @ R_e.T + t_e, pts @ R_g.T + t_g
    d = np.sqrt(((gt[:, None, :] - est[None, :, :]) ** 2).sum(axis=2))
    return float(d.min(axis=1).mean())


def project_ref(K, X):
    return [(K[0][0] * x / z + K[0][1] * y / z + K[0][2], K[1][1] * y / z + K[1][2]) for x, y, z in X]


def mssd_ref(R_e, t_e, R_g, t_g, pts, syms) -> float:
    est = transform(R_e, t_e, pts)
    best = math.inf
    for S in syms:
        gt = transform(R_g @ S[:3, :3], R_g @ S[:3, 3] + t_g, pts)
        best = min(best, max(math.dist(x, y) for x, y in zip(est, gt)))
    return best


def mspd_ref(R_e, t_e, R_g, t_g, K, pts, syms) -> float:
    est = project_ref(K, transform(R_e, t_e, pts))
    best = math.inf
    for S in syms:
        gt = project_ref(K, transform(R_g @ S[:3, :3], R_g @ S[:3, 3] + t_g, pts))
        best = min(best, max(math.dist(x, y) for x, y in zip(est, gt)))
    return best


def auc_voc_ref(errors, max_threshold) -> float:
    """The YCB-Video toolbox recipe, step by step with Python lists."""
    n = len(errors)
    d = sorted(e if math.isfinite(e) else math.inf for e in errors)
    kept = [x for x in d if x <= max_threshold]
    if not kept:
        return 0.0
    acc = [(i + 1) / n for i in range(len(kept))]
    rec = [0.0] + kept + [max_threshold]
    pre = [0.0] + acc + [acc[-1]]
    for i in range(1, len(pre)):
        pre[i] = max(pre[i], pre[i - 1])
    area = 0.0
    for i in range(1, len(rec)):
        if rec[i] != rec[i - 1]:
            area += (rec[i] - rec[i - 1]) * pre[i]
    return area / max_threshold * 100.0


# --------------------------------------------------------------------------------------------------------
# Pose errors: hand-worked cases
# --------------------------------------------------------------------------------------------------------


def test_identity_gives_zero_everywhere():
    pts = cylinder_pts()
    I, t = np.eye(3), np.array([5.0, -3.0, 700.0])
    syms = np.eye(4)[None]
    assert M.add(I, t, I, t, pts) == 0.0
    assert M.adds(I, t, I, t, pts) == 0.0
    assert M.proj2d(I, t, I, t, K, pts) == 0.0
    assert M.mssd(I, t, I, t, pts, syms) == 0.0
    assert M.mspd(I, t, I, t, K, pts, syms) == 0.0
    assert M.re(I, I) == 0.0
    assert M.te(t, t) == 0.0


def test_shift_along_x():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(200, 3)) * 30
    R = Rotation.random(random_state=1).as_matrix()
    t_gt = np.array([10.0, 20.0, 900.0])
    for d in (0.5, 7.0, 40.0):
        t_est = t_gt + [d, 0.0, 0.0]
        assert M.add(R, t_est, R, t_gt, pts) == pytest.approx(d, abs=1e-9)
        assert M.adds(R, t_est, R, t_gt, pts) <= d + 1e-9
        assert M.te(t_est, t_gt) == pytest.approx(d, abs=1e-12)
        assert M.re(R, R) == pytest.approx(0.0, abs=1e-6)
        assert M.mssd(R, t_est, R, t_gt, pts, np.eye(4)[None]) == pytest.approx(d, abs=1e-9)


def test_proj2d_fronto_parallel_shift():
    # A planar object facing the camera at depth Z: a shift (dx, dy) moves every pixel by (fx dx, fy dy) / Z.
    xs, ys = np.meshgrid(np.linspace(-50, 50, 6), np.linspace(-30, 30, 5))
    pts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    Z, dx, dy = 1000.0, 3.0, -4.0
    t_gt = np.array([0.0, 0.0, Z])
    t_est = t_gt + [dx, dy, 0.0]
    expected = math.hypot(600.0 * dx / Z, 550.0 * dy / Z)  # (1.8, -2.2) px
    assert M.proj2d(np.eye(3), t_est, np.eye(3), t_gt, K, pts) == pytest.approx(expected, abs=1e-9)
    assert M.proj(np.eye(3), t_est, np.eye(3), t_gt, K, pts) == pytest.approx(expected, abs=1e-9)
    # The same shift at twice the depth moves half as far.
    t_gt2, t_est2 = t_gt * 2, t_gt * 2 + [dx, dy, 0.0]
    assert M.proj2d(np.eye(3), t_est2, np.eye(3), t_gt2, K, pts) == pytest.approx(expected / 2, abs=1e-9)
    # MSPD with the identity only is the largest of the equal shifts.
    assert M.mspd(np.eye(3), t_est, np.eye(3), t_gt, K, pts, np.eye(4)[None]) == pytest.approx(expected, abs=1e-9)


def test_symmetric_object_under_its_symmetry():
    pts = cylinder_pts(n_around=12)
    R_gt = Rotation.random(random_state=3).as_matrix()
    t_gt = np.array([-20.0, 15.0, 750.0])
    S = rot_z(30.0)  # one of the 12-fold symmetries of the rings
    R_est = R_gt @ S
    assert M.adds(R_est, t_gt, R_gt, t_gt, pts) == pytest.approx(0.0, abs=1e-9)
    assert M.add(R_est, t_gt, R_gt, t_gt, pts) > 10.0
    syms = np.stack([rigid(rot_z(30.0 * k)) for k in range(12)])
    assert M.mssd(R_est, t_gt, R_gt, t_gt, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert M.mspd(R_est, t_gt, R_gt, t_gt, K, pts, syms) == pytest.approx(0.0, abs=1e-6)
    # Without the symmetry listed, MSSD is the largest point displacement: the chord 2 r sin(15 deg).
    chord = 2 * 40.0 * math.sin(math.radians(15.0))
    assert M.mssd(R_est, t_gt, R_gt, t_gt, pts, np.eye(4)[None]) == pytest.approx(chord, abs=1e-9)


def test_point_set_closed_under_180_degrees_with_offset():
    # Closed under a 180-degree turn about an axis through c (not the origin): S = (R, c - R c).
    rng = np.random.default_rng(4)
    c = np.array([5.0, -2.0, 1.0])
    R180 = Rotation.from_rotvec(np.pi * np.array([1.0, 1.0, 0.0]) / math.sqrt(2)).as_matrix()
    S = rigid(R180, c - R180 @ c)
    half = rng.normal(size=(40, 3)) * 25
    pts = np.concatenate([half, half @ S[:3, :3].T + S[:3, 3]])
    R_gt, t_gt = Rotation.random(random_state=5).as_matrix(), np.array([0.0, 0.0, 600.0])
    R_est, t_est = R_gt @ S[:3, :3], R_gt @ S[:3, 3] + t_gt
    assert M.adds(R_est, t_est, R_gt, t_gt, pts) == pytest.approx(0.0, abs=1e-9)
    assert M.adi(R_est, t_est, R_gt, t_gt, pts) == pytest.approx(0.0, abs=1e-9)
    assert M.add(R_est, t_est, R_gt, t_gt, pts) > 10.0
    syms = np.stack([np.eye(4), S])
    assert M.mssd(R_est, t_est, R_gt, t_gt, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert M.mspd(R_est, t_est, R_gt, t_gt, K, pts, syms) == pytest.approx(0.0, abs=1e-6)


def test_mssd_zero_for_every_listed_symmetry_and_bop_dict_form():
    pts = cylinder_pts(n_around=6, heights=(-10.0, 10.0))
    syms = np.stack([rigid(rot_z(60.0 * k)) for k in range(6)])
    R_gt, t_gt = Rotation.random(random_state=6).as_matrix(), np.array([1.0, 2.0, 500.0])
    bop_syms = [{"R": S[:3, :3], "t": S[:3, 3:4]} for S in syms]  # bop_toolkit's t is (3, 1)
    for S in syms:
        R_est, t_est = R_gt @ S[:3, :3], R_gt @ S[:3, 3] + t_gt
        assert M.mssd(R_est, t_est, R_gt, t_gt, pts, syms) == pytest.approx(0.0, abs=1e-9)
        assert M.mssd(R_est, t_est, R_gt, t_gt, pts, bop_syms) == pytest.approx(0.0, abs=1e-9)


def test_re_known_angles():
    R = Rotation.random(random_state=7).as_matrix()
    for deg in (1e-4, 0.5, 30.0, 90.0, 179.0, 180.0):
        D = Rotation.from_rotvec(np.radians(deg) * np.array([0.6, 0.0, 0.8])).as_matrix()
        assert M.re(D @ R, R) == pytest.approx(deg, abs=1e-7)
        assert M.re(R, D @ R) == pytest.approx(deg, abs=1e-7)


def test_re_agrees_with_arccos_form():
    rng = np.random.default_rng(8)
    for _ in range(20):
        A, B = Rotation.random(2, random_state=rng.integers(1 << 31)).as_matrix()
        ref = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(A @ B.T) - 1) / 2))))
        assert M.re(A, B) == pytest.approx(ref, abs=1e-6)


def test_te_accepts_column_vectors():
    assert M.te(np.array([[3.0], [4.0], [0.0]]), np.zeros(3)) == pytest.approx(5.0)
    pts = cylinder_pts()
    t_col = np.array([[3.0], [4.0], [600.0]])
    assert M.add(np.eye(3), t_col, np.eye(3), np.array([0, 0, 600.0]), pts) == pytest.approx(5.0)


# --------------------------------------------------------------------------------------------------------
# Against plain reference loops
# --------------------------------------------------------------------------------------------------------


def test_add_and_adds_against_python_loops():
    rng = np.random.default_rng(10)
    pts = rng.normal(size=(25, 3)) * 40
    for R_e, t_e, R_g, t_g in zip(*random_poses(rng, 6, noise_rad=0.5, noise_mm=30.0)):
        assert M.add(R_e, t_e, R_g, t_g, pts) == pytest.approx(add_ref(R_e, t_e, R_g, t_g, pts), abs=1e-9)
        assert M.adds(R_e, t_e, R_g, t_g, pts) == pytest.approx(adds_ref(R_e, t_e, R_g, t_g, pts), abs=1e-9)


def test_adds_exact_against_brute_force_on_a_dense_model():
    rng = np.random.default_rng(11)
    p = rng.normal(size=(2600, 3))
    pts = p / np.linalg.norm(p, axis=1, keepdims=True) * [60.0, 40.0, 25.0]  # surface-like
    model = M.ModelPoints(pts)
    R_e, t_e, R_g, t_g = random_poses(rng, 3, noise_rad=0.3, noise_mm=15.0)
    got = M.adds_many(R_e, t_e, R_g, t_g, model)
    ref = [adds_brute(*pose, pts) for pose in zip(R_e, t_e, R_g, t_g)]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("leafsize", [2, 16])
def test_batched_equals_single_and_brute_force(leafsize, monkeypatch):
    monkeypatch.setattr(M, "_CHUNK_ROWS", 1000)  # several chunks of poses
    rng = np.random.default_rng(12)
    pts = rng.normal(size=(300, 3)) * [50.0, 30.0, 20.0]
    model = M.ModelPoints(pts, leafsize=leafsize)  # small leaves: many leaves, a real reordering
    tree = M.make_tree(pts, leafsize=leafsize)
    B = 13
    R_e, t_e, R_g, t_g = random_poses(rng, B, noise_rad=0.4, noise_mm=40.0)
    ref = np.array([adds_brute(*pose, pts) for pose in zip(R_e, t_e, R_g, t_g)])
    np.testing.assert_allclose(M.adds_many(R_e, t_e, R_g, t_g, model), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(M.adds_many(R_e, t_e, R_g, t_g, pts, tree=tree), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(M.adds_many(R_e, t_e, R_g, t_g, pts), ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(M.adds_many(R_e, t_e[..., None], R_g, t_g[..., None], pts, tree=model), ref, atol=1e-9)
    single = [M.adds(*pose, pts, tree=tree) for pose in zip(R_e, t_e, R_g, t_g)]
    np.testing.assert_allclose(single, ref, rtol=0, atol=1e-9)
    single = [M.adds(*pose, model) for pose in zip(R_e, t_e, R_g, t_g)]
    np.testing.assert_allclose(single, ref, rtol=0, atol=1e-9)
    add_single = [M.add(*pose, pts) for pose in zip(R_e, t_e, R_g, t_g)]
    np.testing.assert_allclose(M.add_many(R_e, t_e, R_g, t_g, pts), add_single, rtol=0, atol=1e-9)
    np.testing.assert_allclose(M.add_many(R_e, t_e, R_g, t_g, model), add_single, rtol=0, atol=1e-9)
    assert M.adds_many(R_e[:0], t_e[:0], R_g[:0], t_g[:0], model).shape == (0,)


def test_adds_many_nan_pose_gives_nan_only_there():
    rng = np.random.default_rng(13)
    pts = rng.normal(size=(50, 3)) * 20
    R_e, t_e, R_g, t_g = random_poses(rng, 4)
    t_e[1] = np.nan
    R_e[2] = np.nan
    out = M.adds_many(R_e, t_e, R_g, t_g, pts)
    assert np.isnan(out[1]) and np.isnan(out[2])
    assert out[0] == pytest.approx(adds_brute(R_e[0], t_e[0], R_g[0], t_g[0], pts), abs=1e-9)
    assert math.isnan(M.adds(R_e[2], t_e[2], R_g[2], t_g[2], pts))
    assert math.isnan(M.add(R_e[1], t_e[1], R_g[1], t_g[1], pts))
    assert math.isnan(M.mssd(R_e[1], t_e[1], R_g[1], t_g[1], pts, np.eye(4)[None]))
    assert math.isnan(M.mspd(R_e[1], t_e[1], R_g[1], t_g[1], K, pts, np.eye(4)[None]))


def test_mssd_mspd_against_loops():
    rng = np.random.default_rng(14)
    pts = rng.normal(size=(30, 3)) * 30
    c = np.array([3.0, 1.0, -2.0])
    syms = [np.eye(4)] + [rigid(rot_z(a), c - rot_z(a) @ c) for a in (90.0, 180.0, 270.0)]
    syms = np.stack(syms)
    for R_e, t_e, R_g, t_g in zip(*random_poses(rng, 4, noise_rad=1.0, noise_mm=30.0)):
        assert M.mssd(R_e, t_e, R_g, t_g, pts, syms) == pytest.approx(mssd_ref(R_e, t_e, R_g, t_g, pts, syms), abs=1e-9)
        assert M.mspd(R_e, t_e, R_g, t_g, K, pts, syms) == pytest.approx(
            mspd_ref(R_e, t_e, R_g, t_g, K, pts, syms), abs=1e-9
        )
        assert M.proj2d(R_e, t_e, R_g, t_g, K, pts) == pytest.approx(
            sum(math.dist(a, b) for a, b in zip(project_ref(K, transform(R_e, t_e, pts)),
                                                project_ref(K, transform(R_g, t_g, pts)))) / len(pts),
            abs=1e-9,
        )
        # Orderings that must hold: ADD-S <= ADD <= max distance = MSSD with the identity only.
        a, s = M.add(R_e, t_e, R_g, t_g, pts), M.adds(R_e, t_e, R_g, t_g, pts)
        assert s <= a + 1e-12
        assert a <= M.mssd(R_e, t_e, R_g, t_g, pts, syms[:1]) + 1e-12


def test_mssd_chunked_symmetries(monkeypatch):
    monkeypatch.setattr(M, "_CHUNK_ROWS", 64)  # 2 symmetries per chunk at N = 30
    rng = np.random.default_rng(15)
    pts = rng.normal(size=(30, 3)) * 30
    syms = np.stack([rigid(rot_z(a)) for a in np.arange(0, 360, 36.0)])
    R_g, t_g = np.eye(3), np.array([0.0, 0.0, 600.0])
    R_e = rot_z(216.0 + 1.0)
    assert M.mssd(R_e, t_g, R_g, t_g, pts, syms) == pytest.approx(mssd_ref(R_e, t_g, R_g, t_g, pts, syms), abs=1e-9)
    assert M.mspd(R_e, t_g, R_g, t_g, K, pts, syms) == pytest.approx(
        mspd_ref(R_e, t_g, R_g, t_g, K, pts, syms), abs=1e-9
    )


# --------------------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------------------


def test_shape_errors_name_expected_and_actual():
    pts, I, t = cylinder_pts(), np.eye(3), np.zeros(3)
    with pytest.raises(ValueError, match=r"R_est: expected shape \(3, 3\), got \(4, 4\)"):
        M.add(np.eye(4), t, I, t, pts)
    with pytest.raises(ValueError, match=r"t_gt: expected shape \(3,\) or \(3, 1\), got \(2,\)"):
        M.adds(I, t, I, np.zeros(2), pts)
    with pytest.raises(ValueError, match=r"pts: expected shape \(N, 3\) with N >= 1, got \(5, 2\)"):
        M.add(I, t, I, t, np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r"pts: expected shape \(N, 3\) with N >= 1, got \(0, 3\)"):
        M.adds(I, t, I, t, np.zeros((0, 3)))
    with pytest.raises(ValueError, match="pts: expected finite"):
        M.add(I, t, I, t, np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match=r"K: expected shape \(3, 3\), got \(3, 4\)"):
        M.proj2d(I, t, I, t, np.zeros((3, 4)), pts)
    with pytest.raises(ValueError, match=r"syms: expected shape \(M, 4, 4\).*got \(4, 4\)"):
        M.mssd(I, t, I, t, pts, np.eye(4))
    with pytest.raises(ValueError, match=r"syms: expected shape \(M, 4, 4\).*got \(0, 4, 4\)"):
        M.mspd(I, t, I, t, K, pts, np.zeros((0, 4, 4)))
    with pytest.raises(ValueError, match=r"R_est: expected shape \(B, 3, 3\), got \(3, 3\)"):
        M.adds_many(I, t, I, t, pts)
    with pytest.raises(ValueError, match=r"R_gt: expected shape \(2, 3, 3\), got \(3, 3, 3\)"):
        M.add_many(np.stack([I, I]), np.zeros((2, 3)), np.stack([I, I, I]), np.zeros((2, 3)), pts)
    with pytest.raises(ValueError, match=r"t_est: expected shape \(2, 3\) or \(2, 3, 1\), got \(3,\)"):
        M.adds_many(np.stack([I, I]), t, np.stack([I, I]), np.zeros((2, 3)), pts)


def test_adds_rejects_non_rotation_and_foreign_trees():
    pts, I, t = cylinder_pts(), np.eye(3), np.zeros(3)
    with pytest.raises(ValueError, match="R_est: expected rotation matrices"):
        M.adds(2 * I, t, I, t, pts)
    other = M.make_tree(pts + 1.0)
    with pytest.raises(ValueError, match="tree: built on other points"):
        M.adds(I, t, I, t, pts, tree=other)
    with pytest.raises(ValueError, match="tree: expected a tree on pts of shape"):
        M.adds(I, t, I, t, pts, tree=M.make_tree(pts[:5]))
    with pytest.raises(ValueError, match="tree: built on other points"):
        M.adds(I, t, I, t, pts, tree=M.ModelPoints(pts * 2))
    with pytest.raises(ValueError, match="tree: expected a scipy.spatial.cKDTree"):
        M.adds(I, t, I, t, pts, tree="tree")
    with pytest.raises(ValueError, match="workers"):
        M.adds_many(I[None], t[None], I[None], t[None], pts, workers=0)


def test_model_points_is_read_only_and_keeps_order():
    pts = np.random.default_rng(16).normal(size=(100, 3))
    model = M.ModelPoints(pts)
    assert len(model) == 100
    np.testing.assert_array_equal(model.pts, pts)
    with pytest.raises(ValueError):
        model.pts[0, 0] = 1.0
    assert "N=100" in repr(model)


# --------------------------------------------------------------------------------------------------------
# AuC
# --------------------------------------------------------------------------------------------------------


def test_auc_all_zero_and_all_failed():
    assert M.auc_posecnn(np.zeros(10), M.ADD_AUC_MAX_MM) == pytest.approx(100.0)
    assert M.auc_exact(np.zeros(10), M.ADD_AUC_MAX_MM) == pytest.approx(100.0)
    assert M.auc_posecnn(np.full(5, 100.5), 100.0) == 0.0
    assert M.auc_posecnn(np.array([np.nan, np.inf]), 100.0) == 0.0
    assert M.auc_exact(np.full(5, 250.0), 100.0) == 0.0


def test_auc_nan_counts_as_failure():
    # [0, NaN], max 100: n = 2, the zero has accuracy 1/2 over the whole range -> 50 %.
    assert M.auc_posecnn(np.array([0.0, np.nan]), 100.0) == pytest.approx(50.0)
    assert M.auc_exact(np.array([0.0, np.nan]), 100.0) == pytest.approx(50.0)
    assert M.auc_posecnn([10.0, np.nan, 30.0], 40.0) == pytest.approx(M.auc_posecnn([10.0, 1e9, 30.0], 40.0))


def test_auc_worked_example():
    # errors 10, 30, 50, 120 mm with max 100 mm: n = 4, kept m = 3, accuracy 1/4, 2/4, 3/4.
    # recall points [0, 10, 30, 50, 100], precision [0, .25, .5, .75, .75]
    # VOC area = 10*.25 + 20*.5 + 20*.75 + 50*.75 = 2.5 + 10 + 15 + 37.5 = 65 -> 65 %.
    # exact area = (90 + 70 + 50 + 0) / 4 / 100 = 52.5 %; the gap 12.5 = 100 * 50 / (4 * 100).
    e = np.array([50.0, 120.0, 10.0, 30.0])
    assert M.auc_posecnn(e, 100.0) == pytest.approx(65.0, abs=1e-12)
    assert M.auc_exact(e, 100.0) == pytest.approx(52.5, abs=1e-12)
    # Ties: errors 0, 0, 50 with max 100: recall [0, 0, 0, 50, 100], precision [0, 1/3, 2/3, 1, 1];
    # r changes at 50 (area 50 * 1) and at 100 (50 * 1) -> 100 %; exact: (100 + 100 + 50) / 3 = 83.33 %.
    assert M.auc_posecnn([0.0, 0.0, 50.0], 100.0) == pytest.approx(100.0)
    assert M.auc_exact([0.0, 0.0, 50.0], 100.0) == pytest.approx(250.0 / 3)


def test_auc_posecnn_against_reference_loop_and_exact():
    rng = np.random.default_rng(20)
    e = rng.uniform(0.0, 150.0, size=200)
    e[rng.choice(200, 5, replace=False)] = np.nan
    ref = auc_voc_ref(list(e), 100.0)
    got = M.auc_posecnn(e, 100.0)
    assert got == pytest.approx(ref, abs=1e-9)
    exact = M.auc_exact(e, 100.0)
    gap = got - exact
    assert 0.0 < gap <= 0.5 + 1e-12  # about half a point with 200 errors
    d_m = np.nanmax(e[e <= 100.0])
    assert gap == pytest.approx(100.0 * d_m / (200 * 100.0), abs=1e-9)
    # The same on pixels with the 40 px maximum.
    e_px = rng.exponential(15.0, size=300)
    assert M.auc_posecnn(e_px, M.PROJ_AUC_MAX_PX) == pytest.approx(auc_voc_ref(list(e_px), 40.0), abs=1e-9)


def test_auc_input_errors():
    with pytest.raises(ValueError, match="empty"):
        M.auc_posecnn(np.array([]), 100.0)
    with pytest.raises(ValueError, match="empty"):
        M.auc_exact([], 100.0)
    with pytest.raises(ValueError, match=r"errors: expected shape \(n,\), got \(2, 2\)"):
        M.auc_posecnn(np.zeros((2, 2)), 100.0)
    with pytest.raises(ValueError, match="non-negative"):
        M.auc_posecnn(np.array([1.0, -2.0]), 100.0)
    with pytest.raises(ValueError, match="max_threshold"):
        M.auc_posecnn(np.array([1.0]), 0.0)
    with pytest.raises(ValueError, match="num"):
        M.accuracy_curve(np.array([1.0]), 10.0, num=1)


def test_accuracy_curve():
    e = np.array([0.0, 10.0, 30.0, np.nan, 200.0])
    thr, acc = M.accuracy_curve(e, 100.0, num=11)
    np.testing.assert_allclose(thr, np.arange(0, 101, 10.0))
    np.testing.assert_allclose(acc, [0.2, 0.4, 0.4, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6])
    rng = np.random.default_rng(21)
    e = rng.uniform(0, 120, size=100)
    thr, acc = M.accuracy_curve(e, 100.0, num=20001)
    assert np.all(np.diff(acc) >= 0)
    area = float(np.sum((acc[1:] + acc[:-1]) / 2 * np.diff(thr))) / 100.0 * 100.0
    assert area == pytest.approx(M.auc_exact(e, 100.0), abs=0.01)


# --------------------------------------------------------------------------------------------------------
# BOP recalls
# --------------------------------------------------------------------------------------------------------


def test_recall_is_strictly_below():
    np.testing.assert_allclose(M.recall([1.0, 2.0, 3.0, np.inf], [2.0, 3.5]), [0.25, 0.75])
    np.testing.assert_allclose(M.recall([1.0, np.nan], [0.5, 5.0]), [0.0, 0.5])
    per_target = np.array([[1.5, 1.5], [1.5, 3.0]])  # (T=2, n=2)
    np.testing.assert_allclose(M.recall([1.0, 2.0], per_target), [0.5, 1.0])
    with pytest.raises(ValueError, match="thresholds"):
        M.recall([1.0, 2.0], np.zeros((2, 3)))


def test_bop_thresholds_and_recalls():
    np.testing.assert_allclose(M.mssd_thresholds(200.0), np.arange(1, 11) * 10.0)
    np.testing.assert_allclose(M.mspd_thresholds(640), np.arange(1, 11) * 5.0)
    np.testing.assert_allclose(M.mspd_thresholds(1280), np.arange(1, 11) * 10.0)  # thresholds grow with width
    np.testing.assert_allclose(M.mspd_thresholds(320), np.arange(1, 11) * 2.5)
    # diameter 100: thresholds 5..50 mm. 4 passes all 10, 12 passes 15..50 (8), 60 and NaN none.
    assert M.bop_recall_mssd([4.0, 12.0, 60.0, np.nan], 100.0) == pytest.approx(18 / 40)
    # per-target diameters: 4/100 passes all 10; 12/200 = 0.06 passes 0.10..0.50 (9).
    assert M.bop_recall_mssd([4.0, 12.0], [100.0, 200.0]) == pytest.approx(19 / 20)
    # 640 px wide: 4 passes all, 12 passes 8 -> 0.9; 1280 px: thresholds 10i, 4 passes all, 12 passes 9.
    assert M.bop_recall_mspd([4.0, 12.0], 640) == pytest.approx(0.9)
    assert M.bop_recall_mspd([4.0, 12.0], 1280) == pytest.approx(19 / 20)
    with pytest.raises(ValueError, match="diameter"):
        M.bop_recall_mssd([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="image_width"):
        M.bop_recall_mspd([1.0], 0)


def bop_mspd_recall_reference(errors, image_width: float) -> float:
    """AR_MSPD as bop_toolkit defines it (scripts/eval_calc_scores.py): each error is first normalised to a
    640 px wide image, ``e * 640 / width``, then compared with the fixed thresholds 5, 10, ..., 50 px."""
    normalised = np.asarray(errors, dtype=np.float64) * (640.0 / image_width)
    return float(np.mean([np.mean(normalised < thr) for thr in range(5, 51, 5)]))


def test_mspd_recall_scales_with_the_image_width_as_bop():
    # At 1280 px an error of 15 px is 7.5 px at 640: it passes 10..50, 9 of 10 (the old rule gave 0.4).
    assert bop_mspd_recall_reference([15.0], 1280) == pytest.approx(0.9)
    assert M.bop_recall_mspd([15.0], 1280) == pytest.approx(0.9)
    assert bop_mspd_recall_reference([15.0], 320) == pytest.approx(0.4)  # 30 px at 640: passes 35..50
    assert M.bop_recall_mspd([15.0], 320) == pytest.approx(0.4)
    rng = np.random.default_rng(3)
    errors = rng.uniform(0.0, 120.0, size=200)
    for width in (320, 640, 720, 1280, 1920):
        assert M.bop_recall_mspd(errors, width) == pytest.approx(bop_mspd_recall_reference(errors, width))


# --------------------------------------------------------------------------------------------------------
# YCB-V lists
# --------------------------------------------------------------------------------------------------------


def test_ycbv_symmetric_lists():
    assert M.YCBV_SYMMETRIC_POSECNN == frozenset({13, 16, 19, 20, 21})
    assert M.YCBV_SYMMETRIC_BOP == frozenset({1, 13, 16, 18, 19, 20, 21})
    assert M.symmetric_ids("bop") == M.YCBV_SYMMETRIC_BOP
    assert M.symmetric_ids("posecnn") == M.YCBV_SYMMETRIC_POSECNN
    assert M.YCBV_SYMMETRIC_BOP - M.YCBV_SYMMETRIC_POSECNN == {1, 18}
    names = {i: M.YCBV_OBJECT_NAMES[i] for i in M.YCBV_SYMMETRIC_BOP - M.YCBV_SYMMETRIC_POSECNN}
    assert names == {1: "002_master_chef_can", 18: "040_large_marker"}
    with pytest.raises(ValueError, match="convention"):
        M.symmetric_ids("pvnet")  # type: ignore[arg-type]


def test_ycbv_object_names():
    assert sorted(M.YCBV_OBJECT_NAMES) == list(range(1, 22))
    assert M.YCBV_OBJECT_NAMES[13] == "024_bowl"
    assert M.YCBV_OBJECT_NAMES[14] == "025_mug"
    assert M.YCBV_OBJECT_NAMES[21] == "061_foam_brick"
    numbers = [int(M.YCBV_OBJECT_NAMES[i][:3]) for i in range(1, 22)]
    assert numbers == sorted(numbers)
    with pytest.raises(TypeError):
        M.YCBV_OBJECT_NAMES[22] = "x"  # type: ignore[index]


def test_ycbv_names_match_the_dataset_reader_when_present():
    ycbv = pytest.importorskip("kppaf_core.data.ycbv")
    names = getattr(ycbv, "YCBV_CLASS_NAMES", None)
    if names is None:
        pytest.skip("kppaf_core.data.ycbv has no YCBV_CLASS_NAMES")
    assert tuple(M.YCBV_OBJECT_NAMES[i] for i in range(1, 22)) == tuple(names)
