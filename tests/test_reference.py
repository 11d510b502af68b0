"""kppaf_core/reference.py: the plain implementations the fast ones are held to (the comparisons themselves
live beside each fast module's tests: tests/inference/test_peaks.py, test_grouping.py,
tests/learning/test_labels.py, tests/objects/test_fps.py)."""

from __future__ import annotations

import ast
import doctest

import numpy as np

from conftest import REPO
from kppaf_core import reference
from kppaf_core.evaluation.metrics import ModelPoints, adds_many
from kppaf_core.reference import adds_reference


def test_doctests():
    assert doctest.testmod(reference, raise_on_error=False).failed == 0


def test_adds_reference_agrees_with_adds_many():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3)) * [60.0, 40.0, 25.0]
    R_gt = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(6)])
    R_gt[np.linalg.det(R_gt) < 0, :, 0] *= -1
    t_gt = rng.normal(size=(6, 3)) * 50 + [0, 0, 800]
    R_est = R_gt[::-1].copy()
    t_est = t_gt + rng.normal(size=(6, 3)) * 20
    want = adds_reference(R_est, t_est, R_gt, t_gt, pts)
    assert want.shape == (6,) and np.all(want > 0)
    np.testing.assert_allclose(adds_many(R_est, t_est, R_gt, t_gt, ModelPoints(pts)), want, rtol=0, atol=1e-9)
    # The same pose: every true point is an estimated point.
    np.testing.assert_allclose(adds_reference(R_gt, t_gt, R_gt, t_gt, pts), 0.0, atol=1e-9)


def _imports_reference(path) -> bool:
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module == "kppaf_core.reference":
            return True
        if isinstance(node, ast.ImportFrom) and node.module == "kppaf_core" and \
                any(a.name == "reference" for a in node.names):
            return True
        if isinstance(node, ast.Import) and any(a.name == "kppaf_core.reference" for a in node.names):
            return True
    return False


def test_only_tests_and_benchmarks_use_the_references():
    users = sorted(str(p.relative_to(REPO)) for folder in ("kppaf_core", "app", "web")
                   for p in (REPO / folder).rglob("*.py") if _imports_reference(p))
    assert users and all(u.startswith("kppaf_core/cli/bench") for u in users), users
