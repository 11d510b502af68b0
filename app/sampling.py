"""Farthest-point sampling in the authoring app: replace the set (exactly ``kppaf fps``), or fill it up,
keeping the keypoints already placed and adding the surface points farthest from them."""

from __future__ import annotations

import numpy as np

from kppaf_core.objects.fps import CentreRule, centre_of, fps_keypoints
from kppaf_core.objects.mesh import barycentric, sample_surface


def fps_replace(mesh: "trimesh.Trimesh", k: int, *, seed: int = 0, num_samples: int = 100_000,  # noqa: F821
                centre: CentreRule = "bbox") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``k`` new keypoints, the same as ``kppaf fps`` gives for the seed: ``xyz (k, 3)`` mm, ``faces (k,)``,
    ``barycentric (k, 3)``."""
    if k < 1:
        raise ValueError(f"the number of keypoints should be at least 1, got {k}")
    return fps_keypoints(mesh, k, seed=seed, num_samples=num_samples, centre=centre)


def fps_fill(mesh: "trimesh.Trimesh", existing_xyz: np.ndarray, k_total: int, *, seed: int = 0,  # noqa: F821
             num_samples: int = 100_000, centre: CentreRule = "bbox") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keypoints to add so that the set has ``k_total``: each the surface sample farthest from the
    keypoints so far (existing ones included). With no existing keypoints this is :func:`fps_replace`.

    Returns ``xyz (m, 3)``, ``faces (m,)``, ``barycentric (m, 3)`` with ``m = k_total - len(existing)``
    (``m`` may be 0).
    """
    existing = np.asarray(existing_xyz, dtype=np.float64).reshape(-1, 3)
    m = int(k_total) - len(existing)
    if m <= 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    if len(existing) == 0:
        return fps_replace(mesh, m, seed=seed, num_samples=num_samples, centre=centre)
    centre_of(mesh.vertices, centre)  # checks the rule
    pts, faces = sample_surface(mesh, num_samples, seed=seed)
    min_d2 = np.full(len(pts), np.inf)
    for p in existing:
        np.minimum(min_d2, ((pts - p) ** 2).sum(axis=1), out=min_d2)
    chosen = []
    for _ in range(m):
        i = int(np.argmax(min_d2))
        chosen.append(i)
        np.minimum(min_d2, ((pts - pts[i]) ** 2).sum(axis=1), out=min_d2)
    idx = np.array(chosen, dtype=np.int64)
    xyz = pts[idx]
    return xyz, faces[idx], barycentric(mesh, xyz, faces[idx])
