"""Geometry shared by every stage: rigid transforms, the pinhole projection, 2x3 image affines, the
network's pixel-to-cell grid, bounding-box corners and edges, and camera placement.

Each rule here is written once and used by all: the labels, the metrics, PnP, the renderer, the overlays,
the quality report and the inspection page project with :func:`project`; peaks, grouping, predict and the
overlays map between input pixels and map cells with :func:`cell_centre_px` / :func:`px_to_cell`.

Conventions: poses are ``T_cam_obj`` (``p_cam = R_cam_obj @ p_obj + t_cam_obj``, mm), cameras are OpenCV
(x right, y down, z forward), pixel ``(x, y)`` has its centre at integer coordinates.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "BOX_EDGES",
    "apply_affine",
    "are_rotations",
    "box_corners",
    "cell_centre_px",
    "cell_to_px_affine",
    "compose",
    "invert",
    "look_at",
    "project",
    "project_cam",
    "px_to_cell",
    "rigid",
    "rotation_problem",
    "view_sphere",
]


# --- rigid transforms ---------------------------------------------------------------------------------------


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(4, 4)`` homogeneous transform from a rotation ``(3, 3)`` and a translation ``(3,)``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


ROTATION_TOL = 1e-4
"""Largest ``|R^T R - I|`` of a rotation read from a file: BOP files store about 6 decimals (a deviation of
about 1e-6); the metrics (ADD-S inverts R by transposing it) hold estimates to the same bound."""


def are_rotations(R: np.ndarray) -> np.ndarray:
    """``(...)`` bool of ``R (..., 3, 3)``: each finite, orthonormal to ``ROTATION_TOL``, determinant +1."""
    R = np.asarray(R, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):  # entries of 1e300: an infinite deviation
        dev = np.abs(np.einsum("...ji,...jk->...ik", R, R) - np.eye(3)).max(axis=(-2, -1))
        return np.isfinite(R).all(axis=(-2, -1)) & (dev <= ROTATION_TOL) & (np.linalg.det(R) > 0)


def rotation_problem(R: np.ndarray) -> str | None:
    """None when ``R (3, 3)`` is a rotation (:func:`are_rotations`); else what is wrong with it, in words."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        return f"expected a 3x3 matrix, got shape {R.shape}"
    if not np.isfinite(R).all():
        return "not finite"
    if are_rotations(R):
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        dev = float(np.abs(R.T @ R - np.eye(3)).max())
    if not dev <= ROTATION_TOL:
        return f"not a rotation (|R^T R - I| = {dev:.3g} > {ROTATION_TOL:g})"
    return "not a rotation (a reflection: determinant -1)"


# --- the pinhole projection ---------------------------------------------------------------------------------


def project_cam(p_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(..., 3)`` camera-frame points -> ``(..., 2)`` pixels, pinhole (OpenCV, no distortion).

    No check of the depth: points at ``z <= 0`` give meaningless (or infinite) pixels; :func:`project` marks
    them NaN.

    >>> project_cam(np.array([[10.0, -20.0, 1000.0]]), np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    array([[325., 230.]])
    """
    uvw = np.asarray(p_cam, dtype=np.float64) @ np.asarray(K, dtype=np.float64).T  # (..., 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[..., :2] / uvw[..., 2:3]


def project(
    pts_obj_mm: np.ndarray, R_cam_obj: np.ndarray, t_cam_obj_mm: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Project object points with an OpenCV camera: ``p_cam = R_cam_obj @ p_obj + t_cam_obj``.

    Args:
        pts_obj_mm: ``(K, 3)`` points in the object frame, mm.
        R_cam_obj: ``(3, 3)``, or ``(I, 3, 3)`` for I instances.
        t_cam_obj_mm: ``(3,)``, or ``(I, 3)``, mm.
        K: ``(3, 3)`` intrinsics.

    Returns:
        ``uv_px (K, 2)`` and ``z_mm (K,)`` (``(I, K, 2)`` and ``(I, K)`` when batched). Points with
        ``z <= 0`` (behind the camera) get NaN ``uv``; callers mark them not visible.

    >>> uv, z = project(np.zeros((1, 3)), np.eye(3), np.array([0.0, 0.0, 500.0]), np.diag([600.0, 600.0, 1.0]))
    >>> uv.tolist(), z.tolist()
    ([[0.0, 0.0]], [500.0])
    """
    pts = np.asarray(pts_obj_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts_obj_mm should be (K, 3), got {pts.shape}")
    R = np.asarray(R_cam_obj, dtype=np.float64)
    t = np.asarray(t_cam_obj_mm, dtype=np.float64)
    batched = R.ndim == 3
    if R.shape[-2:] != (3, 3) or R.ndim not in (2, 3):
        raise ValueError(f"R_cam_obj should be (3, 3) or (I, 3, 3), got {R.shape}")
    expected_t = (R.shape[0], 3) if batched else (3,)
    if t.shape != expected_t:
        raise ValueError(f"t_cam_obj_mm should be {expected_t} to match R_cam_obj {R.shape}, got {t.shape}")
    Km = np.asarray(K, dtype=np.float64)
    if Km.shape != (3, 3):
        raise ValueError(f"K should be (3, 3), got {Km.shape}")
    R3 = R.reshape(-1, 3, 3)
    t3 = t.reshape(-1, 3)
    p_cam = np.einsum("nij,kj->nki", R3, pts) + t3[:, None, :]  # (I, K, 3)
    z = p_cam[..., 2]
    uv = project_cam(p_cam, Km)  # (I, K, 2)
    uv[z <= 0] = np.nan
    if not batched:
        return uv[0], z[0]
    return uv, z


# --- 2x3 image affines --------------------------------------------------------------------------------------


def compose(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The 2x3 affine ``A o B`` (B first)."""
    A3 = np.vstack([A, [0, 0, 1]])
    B3 = np.vstack([B, [0, 0, 1]])
    return (A3 @ B3)[:2]


def invert(A: np.ndarray) -> np.ndarray:
    """The inverse of a 2x3 affine."""
    return np.linalg.inv(np.vstack([A, [0, 0, 1]]))[:2]


def apply_affine(A: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``(..., 2)`` points through a 2x3 affine."""
    return uv @ A[:, :2].T + A[:, 2]


# --- the network's output grid ------------------------------------------------------------------------------
# Map cell (j, i) covers input pixels [j*stride, (j+1)*stride); its centre is at j*stride + (stride-1)/2.


def cell_to_px_affine(stride: int) -> np.ndarray:
    """The 2x3 affine from continuous map cells ``(j, i)`` to network-input pixels ``(x, y)``.

    >>> cell_to_px_affine(8).tolist()
    [[8.0, 0.0, 3.5], [0.0, 8.0, 3.5]]
    """
    s = float(stride)
    return np.array([[s, 0.0, s / 2 - 0.5], [0.0, s, s / 2 - 0.5]])


def cell_centre_px(ij: np.ndarray, stride: int) -> np.ndarray:
    """``(..., 2)`` continuous cell coordinates ``(j, i)`` -> ``(..., 2)`` input pixels ``(x, y)``."""
    return np.asarray(ij, dtype=np.float64) * stride + (stride / 2 - 0.5)


def px_to_cell(uv_px: np.ndarray, stride: int) -> np.ndarray:
    """``(..., 2)`` input pixels ``(x, y)`` -> ``(..., 2)`` continuous cell coordinates ``(j, i)``.

    >>> px_to_cell(cell_centre_px(np.array([2.0, 5.0]), 8), 8).tolist()
    [2.0, 5.0]
    """
    return (np.asarray(uv_px, dtype=np.float64) - (stride / 2 - 0.5)) / stride


# --- bounding boxes -----------------------------------------------------------------------------------------

BOX_EDGES: np.ndarray = np.array(
    [(a, b) for a in range(8) for b in range(8) if a < b and bin(a ^ b).count("1") == 1]
)
"""``(12, 2)`` the edges of a box whose corner ``c`` takes axis ``k``'s upper bound where bit ``k`` of ``c``
is set (:func:`box_corners`): corners one bit apart."""


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``(8, 3)`` corners of the axis-aligned box ``[lo, hi]``; corner ``c`` takes ``hi[k]`` where bit ``k``
    of ``c`` is set (so :data:`BOX_EDGES` joins corners one bit apart).

    >>> box_corners(np.zeros(3), np.array([1.0, 2.0, 3.0]))[[0, 1, 2, 4, 7]].tolist()
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [1.0, 2.0, 3.0]]
    """
    bounds = np.stack([np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)])  # (2, 3)
    idx = np.arange(8)
    return np.stack([bounds[(idx >> k) & 1, k] for k in range(3)], axis=1)  # (8, 3)


# --- camera placement ---------------------------------------------------------------------------------------


def view_sphere(n: int) -> np.ndarray:
    """``(n, 3)`` unit directions spread evenly over the sphere (Fibonacci lattice), deterministic.

    >>> d = view_sphere(200)
    >>> d.shape, bool(np.allclose(np.linalg.norm(d, axis=1), 1.0)), bool(abs(d.mean(axis=0)).max() < 0.01)
    ((200, 3), True, True)
    """
    if n < 1:
        raise ValueError(f"n should be >= 1, got {n}")
    i = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))  # golden angle
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def look_at(cam_pos_obj: np.ndarray, target_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``R_cam_obj (3, 3)``, ``t_cam_obj (3,)`` of an OpenCV camera at ``cam_pos_obj`` looking at
    ``target_obj`` (both ``(3,)`` in the object frame, mm), its image x axis as level as possible with the
    object's z axis pointing up in the image."""
    c = np.asarray(cam_pos_obj, dtype=np.float64).reshape(3)
    z = np.asarray(target_obj, dtype=np.float64).reshape(3) - c
    norm = float(np.linalg.norm(z))
    if norm < 1e-12:
        raise ValueError("the camera position and the target coincide")
    z /= norm
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)  # image x: right when the object's up is the image's up (y down)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in the object frame
    return R, -R @ c
