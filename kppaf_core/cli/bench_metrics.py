"""Benchmark: ADD-S per pose with a 2,600-point model (target: at most 0.5 ms), over a batch of poses of one
object as an evaluation scores them.

Ours: one :class:`~kppaf_core.evaluation.metrics.ModelPoints` (KD-tree built once on the model frame points) and
:func:`~kppaf_core.evaluation.metrics.adds_many` over the batch. Baseline: the bop_toolkit recipe, a KD-tree built on
the estimated-posed points at every call (:func:`~kppaf_core.reference.adds_reference`). Both are medians of
whole batches divided by the batch size; the tree build is inside the timed call. Run it through
``kppaf.bench.run`` (single-threaded).
"""

from __future__ import annotations

import numpy as np

from kppaf_core.cli.bench import BenchEntry, median_ms
from kppaf_core.evaluation.metrics import ModelPoints, adds_many
from kppaf_core.reference import adds_reference

N_POINTS = 2600


def _model_points(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) mm: points on an ellipsoid surface with semi-axes 60, 40, 25 mm (a box-sized object)."""
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True) * np.array([60.0, 40.0, 25.0])


def _random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) uniformly random rotations (QR of Gaussian matrices with the sign fixed)."""
    Q, Rr = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    Q = Q * np.sign(np.diagonal(Rr, axis1=1, axis2=2))[:, None, :]
    Q[np.linalg.det(Q) < 0, :, 0] *= -1
    return Q


def _small_rotations(n: int, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) rotations by Rodrigues' formula from Gaussian rotation vectors."""
    w = rng.normal(size=(n, 3)) * sigma_rad
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    k = w / np.maximum(theta[:, :, 0], 1e-12)
    Kx = np.zeros((n, 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - Kx.transpose(0, 2, 1)
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * (Kx @ Kx)


def _poses(B: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """B estimate / truth pairs: 90 % near the truth (~6 deg, ~20 mm), 10 % failures (random rotation)."""
    R_gt = _random_rotations(B, rng)
    t_gt = rng.normal(size=(B, 3)) * 50.0 + [0.0, 0.0, 800.0]
    R_est = _small_rotations(B, 0.1, rng) @ R_gt
    t_est = t_gt + rng.normal(size=(B, 3)) * 20.0
    fail = rng.random(B) < 0.1
    R_est[fail] = _random_rotations(int(fail.sum()), rng)
    t_est[fail] += rng.normal(size=(int(fail.sum()), 3)) * 200.0
    return R_est, t_est, R_gt, t_gt


def bench_adds(quick: bool = False) -> BenchEntry:
    """Milliseconds of ADD-S per pose with a 2,600-point model (target 0.5 ms)."""
    rng = np.random.default_rng(0)
    pts = _model_points(N_POINTS, rng)
    B_ours, B_base, repeats = (200, 100, 3) if quick else (5000, 1000, 3)
    R_est, t_est, R_gt, t_gt = _poses(B_ours, rng)

    # Exactness first: the tree-once path must give the rebuild-per-call numbers.
    ours = adds_many(R_est[:B_base], t_est[:B_base], R_gt[:B_base], t_gt[:B_base], ModelPoints(pts))
    ref = adds_reference(R_est[:B_base], t_est[:B_base], R_gt[:B_base], t_gt[:B_base], pts)
    if not np.allclose(ours, ref, rtol=0.0, atol=1e-9):
        raise AssertionError(f"ADD-S tree-once and rebuild-per-call disagree by {np.abs(ours - ref).max():.3g} mm")

    # The tree build is inside the timed call: one per object, as an evaluation would do it.
    ms = median_ms(lambda: adds_many(R_est, t_est, R_gt, t_gt, ModelPoints(pts)), repeats)
    base_ms = median_ms(
        lambda: adds_reference(R_est[:B_base], t_est[:B_base], R_gt[:B_base], t_gt[:B_base], pts), repeats
    )
    value, base = ms / B_ours, base_ms / B_base
    return BenchEntry(
        "adds_per_pose_2600pts",
        value,
        "ms",
        0.5,
        "adds_kdtree_rebuilt_per_call_bop_toolkit",
        base,
        base / value,
        note=f"{B_ours} poses in one batch (90 % near the truth, 10 % failures), one KD-tree; "
             f"the baseline {B_base} poses",
    )
