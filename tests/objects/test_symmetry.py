"""Tests for kppaf_core/symmetry.py: BOP I/O, constructors, the full set, closure, canonical poses and
suggestions from geometry."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from kppaf_core.objects.symmetry import (
    ContinuousSymmetry,
    SymmetrySuggestion,
    canonical_pose,
    canonical_poses,
    check_closure,
    continuous_from_bop,
    discrete_from_bop,
    n_fold,
    rotation_about,
    suggest_symmetries,
    suggestions_to_symmetries,
    symmetry_transforms,
    to_bop,
)

YCB = Path(__file__).resolve().parents[3] / "shared" / "ycb_models"

Z = np.array([0.0, 0.0, 1.0])
X = np.array([1.0, 0.0, 0.0])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = pts @ R.T + t
    uv = p @ K.T
    return uv[:, :2] / uv[:, 2:]


def mean_nn(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].mean())


# --------------------------------------------------------------------------------------------------------
# BOP I/O
# --------------------------------------------------------------------------------------------------------


def test_bop_round_trip_through_json():
    D = np.concatenate([n_fold(Z, 4, offset=(1.0, -2.0, 3.0)), n_fold(X, 2, offset=(1.0, -2.0, 3.0))])
    C = [ContinuousSymmetry(axis=np.array([0.0, 0.0, 2.0]), offset=np.array([1.0, -2.0, 3.0]))]
    info = to_bop(D, C)
    assert set(info) == {"symmetries_discrete", "symmetries_continuous"}
    assert len(info["symmetries_discrete"]) == 4 and all(len(s) == 16 for s in info["symmetries_discrete"])
    assert info["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [1.0, -2.0, 3.0]}]
    back = json.loads(json.dumps(info))
    np.testing.assert_allclose(discrete_from_bop(back["symmetries_discrete"]), D, atol=1e-12)
    C2 = continuous_from_bop(back["symmetries_continuous"])
    assert C2 == C


def test_to_bop_omits_empty_keys_and_identity():
    assert to_bop(None, []) == {}
    assert to_bop(np.eye(4)[None], None) == {}
    info = to_bop(n_fold(Z, 2), None)
    assert list(info) == ["symmetries_discrete"]
    assert info["symmetries_discrete"][0] == [-1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                              0.0, 0.0, 0.0, 1.0]


def test_discrete_from_bop_accepts_six_decimals_and_returns_exact_rotations():
    # 120 deg about z as a models_info.json writes it, with a translation in mm.
    entry = [-0.5, -0.866025, 0, 10.5, 0.866025, -0.5, 0, -3.0, 0, 0, 1, 0, 0, 0, 0, 1]
    D = discrete_from_bop([entry])
    assert D.shape == (1, 4, 4) and D.dtype == np.float64
    R = D[0, :3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, np.reshape(entry, (4, 4))[:3, :3], atol=1e-5)
    np.testing.assert_allclose(D[0, :3, 3], [10.5, -3.0, 0.0])
    assert discrete_from_bop([]).shape == (0, 4, 4)
    assert discrete_from_bop(None).shape == (0, 4, 4)


def test_continuous_from_bop_normalises_and_defaults_offset():
    (c,) = continuous_from_bop([{"axis": [0, 0, 5]}])
    np.testing.assert_allclose(c.axis, Z)
    np.testing.assert_allclose(c.offset, 0.0)
    with pytest.raises(ValueError):
        c.axis[0] = 1.0  # read-only


@pytest.mark.parametrize(
    "entry, message",
    [
        (list(range(9)), r"symmetries_discrete\[2\]: expected 16 numbers, got 9"),
        (list(np.diag([2.0, 2.0, 2.0, 1.0]).ravel()), r"symmetries_discrete\[2\]: rotation part is not orthonormal"),
        (list(np.diag([1.0, 1.0, -1.0, 1.0]).ravel()), r"symmetries_discrete\[2\]: .*reflection"),
        (list(np.eye(4).ravel()[:12]) + [0, 0, 1, 1], r"symmetries_discrete\[2\]: expected last row"),
        (["a"] * 16, r"symmetries_discrete\[2\]: expected 16 numbers, got non-numeric"),
        (np.eye(4).tolist(), r"symmetries_discrete\[2\]: expected a flat list"),
    ],
)
def test_discrete_from_bop_errors_name_the_index(entry, message):
    good = list(n_fold(Z, 2)[0].ravel())
    with pytest.raises(ValueError, match=message):
        discrete_from_bop([good, good, entry])


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"axis": [0, 0, 0], "offset": [0, 0, 0]}, r"symmetries_continuous\[1\]\.axis: expected a non-zero axis"),
        ({"axis": [0, 1], "offset": [0, 0, 0]}, r"symmetries_continuous\[1\]\.axis: expected shape \(3,\), got \(2,\)"),
        ({"axis": [0, 0, 1], "offset": [0, 0]}, r"symmetries_continuous\[1\]\.offset: expected shape \(3,\)"),
        ({"offset": [0, 0, 0]}, r"symmetries_continuous\[1\]: missing 'axis'"),
        ({"axis": [0, 0, 1], "ofset": [0, 0, 0]}, r"symmetries_continuous\[1\]: unexpected keys \['ofset'\]"),
        ([0, 0, 1], r"symmetries_continuous\[1\]: expected a dict"),
    ],
)
def test_continuous_from_bop_errors_name_the_index(entry, message):
    with pytest.raises(ValueError, match=message):
        continuous_from_bop([{"axis": [0, 0, 1], "offset": [0, 0, 0]}, entry])


# --------------------------------------------------------------------------------------------------------
# Constructors and the full set
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 8])
def test_n_fold_count_angles_and_fixed_axis(n):
    offset = np.array([5.0, -7.0, 2.0])
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    T = n_fold(axis * 3.0, n, offset=offset)
    assert T.shape == (n - 1, 4, 4)
    angles = sorted(rot_angle_deg(t[:3, :3]) for t in T)
    expected = sorted(min(360.0 * k / n, 360.0 - 360.0 * k / n) for k in range(1, n))
    np.testing.assert_allclose(angles, expected, atol=1e-9)
    for t in T:
        np.testing.assert_allclose(t[:3, :3] @ axis, axis, atol=1e-12)  # rotation about the axis
        for s in (-10.0, 0.0, 25.0):  # every point of the axis line stays put
            p = offset + s * axis
            np.testing.assert_allclose(t[:3, :3] @ p + t[:3, 3], p, atol=1e-9)
        np.testing.assert_allclose(t[3], [0, 0, 0, 1])


def test_n_fold_and_rotation_about_validate():
    with pytest.raises(ValueError, match="n: expected an integer >= 1"):
        n_fold(Z, 0)
    with pytest.raises(ValueError, match="n: expected an integer"):
        n_fold(Z, 2.5)
    with pytest.raises(ValueError, match="axis: expected a non-zero axis"):
        n_fold([0, 0, 0], 3)
    with pytest.raises(ValueError, match=r"offset: expected shape \(3,\), got \(2,\)"):
        rotation_about(Z, 1.0, offset=[0, 0])


def test_rotation_about_maps_x_to_y_and_fixes_offset():
    T = rotation_about(Z, math.pi / 2, offset=(10.0, 0.0, 0.0))
    np.testing.assert_allclose(T[:3, :3] @ X, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [10.0, 0, 0] + T[:3, 3], [10.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [11.0, 0, 0] + T[:3, 3], [10.0, 1.0, 0], atol=1e-12)


def test_symmetry_transforms_counts():
    assert symmetry_transforms(None, []).shape == (1, 4, 4)
    np.testing.assert_allclose(symmetry_transforms(None)[0], np.eye(4))
    D = n_fold(Z, 4)
    T = symmetry_transforms(D)
    assert T.shape == (4, 4, 4)
    np.testing.assert_allclose(T[0], np.eye(4))
    np.testing.assert_allclose(T[1:], D)
    can = [ContinuousSymmetry(axis=Z)]
    # ceil(pi / 0.01) = 315 steps of 2 pi / 315, step 0 (the identity) included.
    T = symmetry_transforms(None, can)
    assert T.shape == (315, 4, 4)
    np.testing.assert_allclose(T[0], np.eye(4))
    np.testing.assert_allclose(rot_angle_deg(T[1, :3, :3]), 360.0 / 315, atol=1e-9)
    assert symmetry_transforms(None, can, max_sym_disc_step=0.1).shape == (32, 4, 4)
    # Two continuous axes are concatenated, sharing the identity.
    assert symmetry_transforms(None, can + [ContinuousSymmetry(axis=X)]).shape == (1 + 2 * 314, 4, 4)
    with pytest.raises(ValueError, match="max_sym_disc_step"):
        symmetry_transforms(None, can, max_sym_disc_step=0.0)
    with pytest.raises(ValueError, match=r"discrete: expected shape \(N, 4, 4\), got \(3, 3\)"):
        symmetry_transforms(np.eye(3))


def test_symmetry_transforms_combines_continuous_after_discrete():
    o = np.array([3.0, -4.0, 10.0])
    flip = n_fold(X, 2, offset=o)
    can = [ContinuousSymmetry(axis=Z, offset=o)]
    T = symmetry_transforms(flip, can)
    assert T.shape == (2 * 315, 4, 4)
    Tc = symmetry_transforms(None, can)
    np.testing.assert_allclose(T[:315], Tc, atol=1e-12)  # discrete identity first, then the flip
    np.testing.assert_allclose(T[315:], Tc @ flip[0], atol=1e-12)
    # Every member maps points of a can about the axis onto the same radius and height band.
    rng = np.random.default_rng(0)
    p = rng.normal(size=(50, 3)) * 20 + o
    r = np.linalg.norm((p - o)[:, :2], axis=1)
    h = np.abs((p - o)[:, 2])
    for t in T[::37]:
        q = p @ t[:3, :3].T + t[:3, 3]
        np.testing.assert_allclose(np.linalg.norm((q - o)[:, :2], axis=1), r, atol=1e-9)
        np.testing.assert_allclose(np.abs((q - o)[:, 2]), h, atol=1e-9)


# --------------------------------------------------------------------------------------------------------
# Closure
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 8])
def test_n_fold_sets_are_closed(n):
    T = n_fold([1.0, 1.0, 0.0], n, offset=(10.0, 20.0, -5.0))
    assert check_closure(T) == []
    assert check_closure(symmetry_transforms(T)) == []  # with the identity listed


def test_bop_style_sets_are_closed():
    o = np.array([0.0, 0.0, 12.0])
    can = [ContinuousSymmetry(axis=Z, offset=o)]
    assert check_closure(symmetry_transforms(n_fold(X, 2, offset=o), can)) == []
    box = np.concatenate([n_fold(X, 2), n_fold([0, 1, 0], 2), n_fold(Z, 2)])
    assert check_closure(box) == []
    assert check_closure(np.zeros((0, 4, 4))) == []


def test_incomplete_sets_are_not_closed():
    only_120 = n_fold(Z, 3)[:1]
    problems = check_closure(only_120)
    # T[0] @ T[0] is the 240-deg rotation (a 120-deg angle), 120 deg from both I and T[0].
    assert len(problems) == 1 and problems[0].startswith("T[0] @ T[0]") and "differs by 120.00 deg" in problems[0]
    two_flips = np.concatenate([n_fold(X, 2), n_fold([0, 1, 0], 2)])  # their product, the z flip, is missing
    assert check_closure(two_flips)
    # A flip whose axis misses the 4-fold axis: the products translate the object.
    bad = np.concatenate([n_fold(Z, 4), n_fold(X, 2, offset=(0.0, 5.0, 0.0))])
    assert check_closure(bad)


def test_check_closure_caps_messages_and_flags_non_rigid():
    many = np.stack([rotation_about(Z, a) for a in np.linspace(0.1, 3.0, 12)])
    problems = check_closure(many, max_problems=5)
    assert len(problems) == 6 and problems[-1].startswith("... and")
    scaled = np.eye(4)[None] * 2.0
    scaled[0, 3, 3] = 1.0
    assert "transforms[0] is not a rigid transform" in check_closure(scaled)[0]
    with pytest.raises(ValueError, match=r"transforms: expected shape \(N, 4, 4\), got \(4, 4\)"):
        check_closure(np.eye(4))


# --------------------------------------------------------------------------------------------------------
# Canonical poses
# --------------------------------------------------------------------------------------------------------

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _group_element(rng, discrete, continuous):
    """A random member of the group {C(theta) @ D}: (4, 4)."""
    D_all = np.concatenate([np.eye(4)[None], discrete], axis=0)
    S = D_all[rng.integers(len(D_all))]
    if continuous:
        c = continuous[0]
        S = rotation_about(c.axis, rng.uniform(0, 2 * math.pi), c.offset) @ S
    return S


OFFSET = np.array([4.0, -6.0, 15.0])
CASES = {
    "2-fold": (n_fold(Z, 2, OFFSET), []),
    "3-fold": (n_fold([1.0, 2.0, 0.5], 3, OFFSET), []),
    "6-fold": (n_fold(Z, 6), []),
    "box D2": (np.concatenate([n_fold(X, 2, OFFSET), n_fold([0, 1, 0], 2, OFFSET), n_fold(Z, 2, OFFSET)]), []),
    "bowl": (np.zeros((0, 4, 4)), [ContinuousSymmetry(axis=Z, offset=OFFSET)]),
    "tilted axis": (np.zeros((0, 4, 4)), [ContinuousSymmetry(axis=np.array([1.0, -1.0, 2.0]), offset=OFFSET)]),
    "can + flip": (n_fold(X, 2, OFFSET), [ContinuousSymmetry(axis=Z, offset=OFFSET)]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_canonical_pose_is_invariant_under_the_group(name):
    discrete, continuous = CASES[name]
    rng = np.random.default_rng(list(CASES).index(name))
    kps_obj = rng.uniform(-50, 50, size=(8, 3))
    for _ in range(50):
        R1 = random_rotation(rng)
        t1 = rng.uniform([-100, -100, 400], [100, 100, 900])
        S = _group_element(rng, discrete, continuous)
        R2, t2 = R1 @ S[:3, :3], R1 @ S[:3, 3] + t1
        Ra, ta = canonical_pose(R1, t1, discrete, continuous)
        Rb, tb = canonical_pose(R2, t2, discrete, continuous)
        np.testing.assert_allclose(Ra, Rb, atol=1e-9)
        np.testing.assert_allclose(ta, tb, atol=1e-7)
        np.testing.assert_allclose(project(K, Ra, ta, kps_obj), project(K, Rb, tb, kps_obj), atol=1e-6)
        np.testing.assert_allclose(Ra.T @ Ra, np.eye(3), atol=1e-12)
        assert np.linalg.det(Ra) > 0


@pytest.mark.parametrize("name", list(CASES))
def test_canonical_pose_is_an_equivalent_pose_and_optimal(name):
    """The canonical pose is T_gt @ S for a member S, and no member of the discretised set beats it."""
    discrete, continuous = CASES[name]
    rng = np.random.default_rng(7)
    T_all = symmetry_transforms(discrete, continuous)  # (M, 4, 4), 315-step discretisation
    for _ in range(10):
        R, t = random_rotation(rng), rng.uniform([-100, -100, 400], [100, 100, 900])
        Rc, tc = canonical_pose(R, t, discrete, continuous)
        S_R = R.T @ Rc
        S_t = R.T @ (tc - t)
        # S is a symmetry: it maps the axis lines / fixed points like the group does, i.e. S equals a member
        # up to the continuous angle; checked on a symmetrised point cloud (ADD-S of the two poses is 0).
        pts = rng.uniform(-40, 40, size=(30, 3)) + OFFSET
        sym_pts = np.concatenate([pts @ T[:3, :3].T + T[:3, 3] for T in T_all])
        moved = sym_pts @ S_R.T + S_t
        assert mean_nn(moved, sym_pts) < 0.5  # 315 steps: neighbours at most ~0.6 mm apart at r = 60
        scores = np.einsum("ij,mji->m", R, T_all[:, :3, :3])  # trace(R @ S_R)
        assert np.trace(Rc) >= scores.max() - 1e-9
        if continuous:  # the closed form beats the 315 steps by at most 1 - cos(step / 2) ~ 5e-5
            assert np.trace(Rc) - scores.max() < 1e-4
        else:
            assert np.isclose(np.trace(Rc), scores.max())


def test_canonical_pose_of_asymmetric_object_is_the_pose():
    rng = np.random.default_rng(3)
    R, t = random_rotation(rng), np.array([10.0, -20.0, 700.0])
    for discrete in (None, [], np.zeros((0, 4, 4))):
        Rc, tc = canonical_pose(R, t, discrete, [])
        np.testing.assert_array_equal(Rc, R)
        np.testing.assert_array_equal(tc, t)


def test_canonical_poses_batched_matches_single():
    discrete, continuous = CASES["can + flip"]
    rng = np.random.default_rng(11)
    R = np.stack([random_rotation(rng) for _ in range(16)])
    t = rng.uniform(-100, 100, size=(16, 3)) + [0, 0, 600]
    Rb, tb = canonical_poses(R, t, discrete, continuous)
    assert Rb.shape == (16, 3, 3) and tb.shape == (16, 3)
    for i in range(16):
        Ri, ti = canonical_pose(R[i], t[i], discrete, continuous)
        np.testing.assert_allclose(Rb[i], Ri, atol=1e-12)
        np.testing.assert_allclose(tb[i], ti, atol=1e-9)


def test_canonical_pose_two_continuous_axes_is_a_sphere():
    c = np.array([1.0, 2.0, 3.0])
    sphere = [ContinuousSymmetry(axis=Z, offset=c), ContinuousSymmetry(axis=X, offset=c)]
    rng = np.random.default_rng(5)
    R, t = random_rotation(rng), np.array([0.0, 0.0, 500.0])
    Rc, tc = canonical_pose(R, t, None, sphere)
    np.testing.assert_allclose(Rc, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(Rc @ c + tc, R @ c + t, atol=1e-9)  # the centre stays where it is seen
    apart = [ContinuousSymmetry(axis=Z), ContinuousSymmetry(axis=X, offset=np.array([0.0, 5.0, 0.0]))]
    with pytest.raises(ValueError, match="must intersect"):
        canonical_pose(R, t, None, apart)


def test_canonical_pose_validates_shapes():
    with pytest.raises(ValueError, match=r"R_cam_obj: expected shape \(3, 3\), got \(3, 4\)"):
        canonical_pose(np.zeros((3, 4)), np.zeros(3), None)
    with pytest.raises(ValueError, match=r"t_cam_obj: expected shape \(3,\), got \(1, 3\)"):
        canonical_pose(np.eye(3), np.zeros((1, 3)), None)
    with pytest.raises(ValueError, match=r"t_cam_obj: expected shape \(2, 3\), got \(3,\)"):
        canonical_poses(np.stack([np.eye(3)] * 2), np.zeros(3), None)
    with pytest.raises(ValueError, match=r"discrete: expected shape \(N, 4, 4\)"):
        canonical_pose(np.eye(3), np.zeros(3), np.eye(4))
    with pytest.raises(ValueError, match=r"continuous\[0\]: expected ContinuousSymmetry"):
        canonical_pose(np.eye(3), np.zeros(3), None, [{"axis": [0, 0, 1]}])


# --------------------------------------------------------------------------------------------------------
# Suggestions from geometry
# --------------------------------------------------------------------------------------------------------


def samples(mesh: trimesh.Trimesh, n: int = 20000, seed: int = 0) -> np.ndarray:
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def _kinds(sugs: list[SymmetrySuggestion]) -> list[tuple[str, int]]:
    return [(s.kind, s.n) for s in sugs]


def _assert_is_symmetry(sug: SymmetrySuggestion, pts: np.ndarray, tol: float) -> None:
    T = sug.transforms if sug.kind == "discrete" else np.stack(
        [rotation_about(sug.axis, a, sug.offset) for a in (0.4, 2.2)])
    for t in T:
        assert mean_nn(pts[::10] @ t[:3, :3].T + t[:3, 3], pts) < tol


def test_box_with_distinct_sides_gives_three_two_folds():
    pts = samples(trimesh.creation.box(extents=(40.0, 80.0, 120.0)))
    t0 = time.perf_counter()
    sugs = suggest_symmetries(pts)
    elapsed = time.perf_counter() - t0
    assert sorted(_kinds(sugs)) == [("discrete", 2)] * 3
    axes = np.abs(np.stack([s.axis for s in sugs]))
    np.testing.assert_allclose(np.sort(axes @ np.eye(3), axis=0).max(axis=0), 1.0, atol=1e-3)
    for s in sugs:
        assert s.transforms.shape == (1, 4, 4)
        np.testing.assert_allclose(s.offset, 0.0, atol=0.5)
        assert 0 < s.score_mm < 1.0
        _assert_is_symmetry(s, pts, 1.0)
    D, C = suggestions_to_symmetries(sugs)
    assert D.shape == (3, 4, 4) and C == []
    assert check_closure(D) == []
    assert elapsed < 3.0  # typically ~0.15 s; generous for loaded CI machines


def test_cylinder_gives_a_continuous_axis():
    pts = samples(trimesh.creation.cylinder(radius=40.0, height=120.0, sections=128))
    sugs = suggest_symmetries(pts)
    conts = [s for s in sugs if s.kind == "continuous"]
    assert len(conts) == 1
    assert abs(conts[0].axis @ Z) > 0.9999
    assert conts[0].n == 0 and conts[0].transforms.shape == (0, 4, 4)
    for s in sugs:
        if s.kind == "discrete":  # at most the perpendicular flip
            assert s.n == 2 and abs(s.axis @ Z) < 0.01
    assert len(sugs) <= 2
    _assert_is_symmetry(conts[0], pts, 1.0)
    D, C = suggestions_to_symmetries(sugs)
    assert check_closure(symmetry_transforms(D, C)) == []
    bop = to_bop(D, C)
    assert "symmetries_continuous" in bop


def test_box_with_two_equal_sides_gives_a_four_fold():
    pts = samples(trimesh.creation.box(extents=(60.0, 60.0, 100.0)))
    sugs = suggest_symmetries(pts)
    four = [s for s in sugs if s.kind == "discrete" and s.n == 4]
    assert len(four) == 1 and abs(four[0].axis @ Z) > 0.9999
    assert four[0].transforms.shape == (3, 4, 4)
    assert not any(s.kind == "continuous" for s in sugs)
    assert not any(s.n == 2 and abs(s.axis @ Z) > 0.9 for s in sugs)  # the 2-fold divisor is not repeated
    flips = [s for s in sugs if s.n == 2]
    assert all(abs(s.axis @ Z) < 0.01 for s in flips)  # dihedral flips: x, y and the two diagonals
    assert len(flips) == 4
    D, _ = suggestions_to_symmetries(sugs)
    assert D.shape == (7, 4, 4)
    assert check_closure(D, rot_tol_deg=0.01, trans_tol_mm=0.01) == []


def test_hexagonal_prism_is_six_fold_dihedral_not_continuous():
    # Round enough to pass a continuous test at 1 % tolerance; only 60-deg rotations fit at the floor.
    # Posed arbitrarily, so that neither the frame axes nor snapping help, and the suggested axes must be
    # made consistent for the set to close.
    T_obj_hex = np.eye(4)
    T_obj_hex[:3, :3] = random_rotation(np.random.default_rng(4))
    T_obj_hex[:3, 3] = [-15.0, 40.0, 8.0]
    mesh = trimesh.creation.cylinder(radius=40.0, height=30.0, sections=6)
    mesh.apply_transform(T_obj_hex)
    pts = samples(mesh)
    sugs = suggest_symmetries(pts)
    hex_axis = T_obj_hex[:3, 2]
    assert not any(s.kind == "continuous" for s in sugs)
    six = [s for s in sugs if s.n == 6]
    assert len(six) == 1 and abs(six[0].axis @ hex_axis) > 0.9999
    flips = [s for s in sugs if s.n == 2]
    assert len(flips) == 6 and all(abs(s.axis @ hex_axis) < 0.01 for s in flips)
    assert len(sugs) == 7
    for s in sugs:
        d = s.offset - T_obj_hex[:3, 3]
        assert np.linalg.norm(d - (d @ s.axis) * s.axis) < 0.5  # every axis passes through the centre
        _assert_is_symmetry(s, pts, 1.0)
    D, _ = suggestions_to_symmetries(sugs)
    assert check_closure(D, rot_tol_deg=0.01, trans_tol_mm=0.01) == []


def test_triangular_prism_axis_passes_through_the_centroid_not_the_box_centre():
    mesh = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=3)
    pts = samples(mesh)
    box_centre = 0.5 * (pts.min(0) + pts.max(0))
    assert np.linalg.norm(box_centre[:2]) > 5.0  # the bounding box is off the 3-fold axis
    sugs = suggest_symmetries(pts)
    three = [s for s in sugs if s.n == 3]
    assert len(three) == 1 and abs(three[0].axis @ Z) > 0.9999
    np.testing.assert_allclose(three[0].offset[:2], 0.0, atol=0.5)  # on the true axis
    assert three[0].offset[2] == pytest.approx(box_centre[2], abs=0.5)  # the point nearest the box centre
    assert sorted(s.n for s in sugs) == [2, 2, 2, 3]
    D, _ = suggestions_to_symmetries(sugs)
    assert check_closure(D) == []


def test_sphere_gives_two_continuous_axes_and_a_fixed_rotation():
    pts = samples(trimesh.creation.icosphere(subdivisions=4, radius=50.0), n=10000)
    sugs = suggest_symmetries(pts)
    assert _kinds(sugs) == [("continuous", 0), ("continuous", 0)]
    _, C = suggestions_to_symmetries(sugs)
    Rc, _ = canonical_pose(random_rotation(np.random.default_rng(0)), np.array([0.0, 0.0, 500.0]), None, C)
    np.testing.assert_allclose(Rc, np.eye(3), atol=1e-9)


def test_offset_rotated_box_still_works():
    rng = np.random.default_rng(2)
    T_obj_box = np.eye(4)
    T_obj_box[:3, :3] = random_rotation(rng)
    T_obj_box[:3, 3] = [30.0, -20.0, 50.0]
    mesh = trimesh.creation.box(extents=(40.0, 80.0, 120.0))
    mesh.apply_transform(T_obj_box)
    pts = samples(mesh)
    sugs = suggest_symmetries(pts)
    assert sorted(_kinds(sugs)) == [("discrete", 2)] * 3
    for s in sugs:
        assert np.max(np.abs(T_obj_box[:3, :3].T @ s.axis)) > 0.9995  # along one of the box's own axes
        np.testing.assert_allclose(s.offset, T_obj_box[:3, 3], atol=0.5)
        _assert_is_symmetry(s, pts, 1.0)


def test_suggestions_validate_inputs():
    with pytest.raises(ValueError, match=r"pts_mm: expected shape \(N, 3\), got \(5, 2\)"):
        suggest_symmetries(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="at least 10 points"):
        suggest_symmetries(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="max_n"):
        suggest_symmetries(np.random.default_rng(0).normal(size=(100, 3)), max_n=1)
    with pytest.raises(ValueError, match="tol_mm"):
        suggest_symmetries(np.random.default_rng(0).normal(size=(100, 3)), tol_mm=-1.0)


def _ycb(name: str) -> trimesh.Trimesh:
    folder = YCB / name
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    path = folder / "textured.obj" if (folder / "textured.obj").exists() else folder / "mesh.ply"
    mesh = trimesh.load(path, force="mesh")
    mesh.apply_scale(1000.0)  # YCB meshes are in metres; the core works in mm
    return mesh


def test_scanned_master_chef_can_gets_a_continuous_axis():
    mesh = _ycb("002_master_chef_can")
    pts = samples(mesh)
    sugs = suggest_symmetries(pts)
    conts = [s for s in sugs if s.kind == "continuous"]
    assert len(conts) == 1
    longest = np.eye(3)[int(np.argmax(np.ptp(pts, axis=0)))]  # the can stands along its longest extent
    assert abs(conts[0].axis @ longest) > 0.999
    _assert_is_symmetry(conts[0], pts, 1.5)


def test_scanned_mug_gets_no_rotational_symmetry():
    # The handle covers a few % of the surface: the mean distance alone would nearly pass a rotation about
    # the body's axis; the outlier rule must reject it.
    pts = samples(_ycb("025_mug"))
    assert suggest_symmetries(pts) == []
