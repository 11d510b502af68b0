"""What the page draws of a pose, projected on the server with the frame's exact ``K`` in image pixels:
the model's bounding box, its axes and the outline of its mesh. The browser only draws these polylines.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kppaf_core.geometry import box_corners, project
from kppaf_web import schemas as S

_LOG = logging.getLogger(__name__)

_CONTOUR_FACES = 4000  # meshes with more faces are decimated (vertex clustering) for the outline
_CONTOUR_MASK_PX = 256  # the outline is rasterised at most this large, then scaled back
_CONVEX_VOLUME_RATIO = 1.005  # a closed mesh within 0.5 % of its convex hull's volume is outlined by the hull


def points(uv: np.ndarray) -> list[S.Point | None]:
    """``(N, 2)`` -> JSON points, None where not finite."""
    return [(float(x), float(y)) if math.isfinite(x) and math.isfinite(y) else None for x, y in uv.tolist()]


def floats(values: np.ndarray) -> list[float | None]:
    """``(N,)`` -> JSON numbers, None where not finite."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=np.float64).tolist()]


def mesh_contour_px(vertices: np.ndarray, faces: np.ndarray, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray,
                    image_hw: tuple[int, int]) -> list[list[S.Point]]:
    """Outline of the mesh under a pose: the projected faces rasterised (at most ``_CONTOUR_MASK_PX``
    pixels across), their outer contours in image pixels. Empty when part of the mesh is behind the camera.

    Args:
        vertices: ``(V, 3)`` mm, object frame. faces: ``(F, 3)`` int.
        R, t_mm: ``T_cam_obj``. K: ``(3, 3)``. image_hw: ``(H, W)`` of the frame.
    """
    import cv2

    uv = project(vertices, R, t_mm, K)[0]  # (V, 2)
    if not np.isfinite(uv).all():
        return []
    h, w = image_hw
    lo = np.maximum(np.floor(uv.min(axis=0)), [-w, -h])
    hi = np.minimum(np.ceil(uv.max(axis=0)), [2 * w, 2 * h])
    size = hi - lo
    if (size <= 0).any():
        return []
    s = min(1.0, _CONTOUR_MASK_PX / float(size.max()))
    mw, mh = (np.ceil(size * s) + 3).astype(int)
    q = np.round(((np.clip(uv, lo, hi) - lo) * s + 1.0) * 4).astype(np.int32)  # 2 fractional bits (shift=2)
    mask = np.zeros((mh, mw), np.uint8)
    cv2.fillPoly(mask, q[faces], 1, lineType=cv2.LINE_8, shift=2)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        c = cv2.approxPolyDP(c, 0.5, True)[:, 0, :].astype(np.float64)  # (P, 2) mask pixels
        if len(c) >= 2:
            out.append([(float(x), float(y)) for x, y in ((c - 1.0) / s + lo).tolist()])
    return out


def hull_contour_px(hull_mm: np.ndarray, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray) -> list[list[S.Point]]:
    """Outline of a convex body under a pose: the convex hull of its projected hull vertices (the image of a
    convex body is the hull of its vertices' images). Empty when part of it is behind the camera."""
    import cv2

    uv = project(hull_mm, R, t_mm, K)[0]  # (V, 2)
    if not np.isfinite(uv).all():
        return []
    hull = cv2.convexHull(uv.astype(np.float32))[:, 0, :].astype(np.float64)
    return [[(float(x), float(y)) for x, y in hull.tolist()]] if len(hull) >= 2 else []


def convex_hull_vertices(vertices_mm: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """The vertices of the mesh's convex hull when the mesh is closed (every edge shared by two faces, once
    vertices at one position are merged) and
    within ``_CONVEX_VOLUME_RATIO`` of its hull's volume, i.e. convex up to scan noise; else None."""
    from scipy.spatial import ConvexHull, QhullError

    if len(faces) < 4:
        return None
    # Vertices at one position are one (texture seams split them), so that shared edges are seen shared.
    merged, same = np.unique(np.round(vertices_mm, 6), axis=0, return_inverse=True)
    faces = same.reshape(-1)[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if (counts != 2).any():
        return None  # open or non-manifold: its signed volume means nothing
    a, b, c = (merged[faces[:, i]] for i in range(3))
    volume = abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)
    try:
        hull = ConvexHull(vertices_mm)
    except QhullError:  # flat or degenerate
        return None
    if volume <= 0 or hull.volume > _CONVEX_VOLUME_RATIO * volume:
        return None
    return np.ascontiguousarray(vertices_mm[hull.vertices])


@dataclass(frozen=True, eq=False)
class ObjectGeometry:
    """What drawing an object needs: bounding-box corners ``(8, 3)``, axis length, a light mesh for outlines,
    and for a convex mesh its hull vertices ``(H, 3)`` (outlined by their projected hull, not rasterised)."""

    corners_mm: np.ndarray
    axis_mm: float
    vertices_mm: np.ndarray
    faces: np.ndarray
    hull_mm: np.ndarray | None = None

    @classmethod
    def from_mesh(cls, vertices_mm: np.ndarray, faces: np.ndarray) -> "ObjectGeometry":
        from kppaf_core.objects.mesh import decimate

        v, f, _ = decimate(vertices_mm, faces, _CONTOUR_FACES)
        return cls(box_corners(vertices_mm.min(axis=0), vertices_mm.max(axis=0)),
                   0.5 * float(np.ptp(vertices_mm, axis=0).min()), v, f,
                   convex_hull_vertices(np.asarray(vertices_mm, np.float64), np.asarray(faces)))

    def contour(self, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray, image_hw: tuple[int, int]
                ) -> list[list[S.Point]]:
        """The mesh's outline under a pose, in image pixels."""
        if self.hull_mm is not None:
            return hull_contour_px(self.hull_mm, R, t_mm, K)
        return mesh_contour_px(self.vertices_mm, self.faces, R, t_mm, K, image_hw)

    def pose(self, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray, image_hw: tuple[int, int]) -> S.PoseGeometry:
        box = project(self.corners_mm, R, t_mm, K)[0]
        axes = project(np.vstack([np.zeros(3), np.eye(3) * self.axis_mm]), R, t_mm, K)[0]
        in_front = bool(np.isfinite(box).all())
        contour = self.contour(R, t_mm, K, image_hw) if in_front else []
        return S.PoseGeometry(R_cam_obj=np.asarray(R, float).tolist(), t_cam_obj_mm=np.asarray(t_mm, float).tolist(),
                              in_front=in_front, box=points(box), axes=points(axes), contour=contour)


def unposed(R: np.ndarray, t_mm: np.ndarray) -> S.PoseGeometry:
    """A pose with nothing to draw (its object has no model file)."""
    return S.PoseGeometry(R_cam_obj=np.asarray(R, float).tolist(), t_cam_obj_mm=np.asarray(t_mm, float).tolist(),
                          in_front=False, box=[], axes=[], contour=[])


def load_geometry(dataset, obj_ids: Sequence[int], required: Sequence[int] = ()) -> dict[int, ObjectGeometry]:
    """The drawing geometry of each object with a model file. A missing model file raises for the
    ``required`` objects (those scored) and is only logged for the others (drawn without a pose)."""
    from kppaf_core.data.bop import DatasetError

    out = {}
    for oid in obj_ids:
        try:
            dataset.model_path(oid)
        except DatasetError:
            if oid in required:
                raise
            _LOG.warning("obj %d has no model file: its ground truth is drawn without a pose", oid)
            continue
        mesh = dataset.load_model_mm(oid)  # in mm whatever the layout (YCB-Video's files are in metres)
        out[oid] = ObjectGeometry.from_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    return out
