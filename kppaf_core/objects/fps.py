"""Farthest-point sampling of keypoints on a mesh surface, as PVNet does it.

Start from the object centre (bounding-box centre by default, vertex mean as an option), pick the surface
point farthest from it, then repeatedly the point farthest from everything picked so far; the centre itself
is dropped. Points come from area-weighted surface samples (PVNet samples vertices, which biases the result
towards densely tessellated regions), so the result is deterministic for a seed.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.mesh import LoadedMesh, barycentric, bbox_centre, sample_surface

CentreRule = Literal["bbox", "mean"]


def farthest_point_sampling(pts: np.ndarray, k: int, *, start: np.ndarray) -> np.ndarray:
    """Indices of ``k`` points of ``pts`` chosen by farthest-point sampling from ``start``.

    The first pick is the point farthest from ``start``; ``start`` is not itself returned. Runs in float32
    on separate coordinate arrays with in-place updates (one pass over N per pick, no temporaries of N x 3).

    Args:
        pts: ``(N, 3)`` candidate points.
        k: number of points to pick, ``1 <= k <= N``.
        start: ``(3,)`` the seed position, e.g. the object centre.

    Returns:
        ``(k,) int64`` indices into ``pts``; ties go to the lowest index.

    >>> pts = np.array([[0, 0, 0], [1, 0, 0], [5, 0, 0], [-3, 0, 0.]])
    >>> farthest_point_sampling(pts, 2, start=np.zeros(3)).tolist()
    [2, 3]
    """
    pts = np.asarray(pts)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts should be (N, 3), got {pts.shape}")
    if not 1 <= k <= len(pts):
        raise ValueError(f"k should be in [1, {len(pts)}], got {k}")
    start = np.asarray(start, dtype=np.float32).reshape(3)
    xs, ys, zs = (np.ascontiguousarray(pts[:, i], dtype=np.float32) for i in range(3))
    min_d2 = np.full(len(pts), np.inf, dtype=np.float32)
    d2 = np.empty_like(min_d2)
    tmp = np.empty_like(min_d2)
    chosen = np.empty(k, dtype=np.int64)
    p = start
    for i in range(k + 1):
        np.subtract(xs, p[0], out=d2)
        np.multiply(d2, d2, out=d2)
        np.subtract(ys, p[1], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d2, tmp, out=d2)
        np.subtract(zs, p[2], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d2, tmp, out=d2)
        if i == 0:
            # Distances to the centre only choose the first point; the centre is not a keypoint.
            idx = int(np.argmax(d2))
        else:
            np.minimum(min_d2, d2, out=min_d2)
            if i == k:
                break
            idx = int(np.argmax(min_d2))
        chosen[i] = idx
        p = np.array([xs[idx], ys[idx], zs[idx]], dtype=np.float32)
    return chosen


def centre_of(vertices_mm: np.ndarray, rule: CentreRule) -> np.ndarray:
    """The FPS start point: bounding-box centre (``"bbox"``, PVNet) or vertex mean (``"mean"``, GDRNPP)."""
    if rule == "bbox":
        return bbox_centre(vertices_mm)
    if rule == "mean":
        return np.asarray(vertices_mm, dtype=np.float64).mean(axis=0)
    raise ValueError(f"centre rule should be 'bbox' or 'mean', got {rule!r}")


def fps_keypoints(
    mesh: "trimesh.Trimesh",  # noqa: F821
    k: int = 8,
    *,
    seed: int = 0,
    num_samples: int = 100_000,
    centre: CentreRule = "bbox",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """FPS keypoints on the surface of a mesh in mm.

    Returns:
        ``xyz_mm (k, 3)``, ``face_idx (k,)`` and ``barycentric (k, 3)`` of each keypoint.
    """
    pts, faces = sample_surface(mesh, num_samples, seed=seed)
    idx = farthest_point_sampling(pts, k, start=centre_of(mesh.vertices, centre))
    xyz = pts[idx]
    return xyz, faces[idx], barycentric(mesh, xyz, faces[idx])


def fps_keypoint_set(
    loaded: LoadedMesh,
    k: int = 8,
    *,
    seed: int = 0,
    num_samples: int = 100_000,
    centre: CentreRule = "bbox",
    name: str | None = None,
    obj_id: int | None = None,
    mesh_file: str | None = None,
) -> kps.KeypointSet:
    """A complete, valid keypoint set from FPS, with the default ring graph (upper polygon, lower polygon,
    verticals) split along the mesh's principal axis.

    Args:
        loaded: the mesh, from ``load_mesh``.
        mesh_file: how the set refers to the mesh file; default its file name (the set is expected to be
            saved beside the mesh, or the caller passes a relative path).
    """
    if not kps.MIN_KEYPOINTS <= k <= kps.MAX_KEYPOINTS:
        raise ValueError(f"k should be in [{kps.MIN_KEYPOINTS}, {kps.MAX_KEYPOINTS}] (the paper uses 8), got {k}")
    xyz, faces, bary = fps_keypoints(loaded.mesh, k, seed=seed, num_samples=num_samples, centre=centre)
    pts, _ = sample_surface(loaded.mesh, 20_000, seed=seed)
    edges = kps.ring_edges(xyz, kps.principal_axis(pts))
    stamp = kps.now()
    return kps.KeypointSet(
        object=kps.ObjectInfo(name=name or loaded.path.stem, obj_id=obj_id),
        mesh=kps.MeshRef(file=mesh_file or loaded.path.name, sha256=loaded.sha256, units=loaded.file_units),
        keypoints=[
            kps.Keypoint(name=f"kp{i}", xyz=tuple(map(float, xyz[i])), face=int(faces[i]),
                         barycentric=tuple(map(float, bary[i])))
            for i in range(k)
        ],
        edges=edges,
        provenance=kps.Provenance(method="fps", seed=seed, centre=centre, num_samples=num_samples,
                                  created=stamp, modified=stamp),
    )
