"""CPU ray-cast renderer: RGB, depth, BOP masks and instance ids of posed meshes seen by a pinhole camera.

Conventions (BOP): millimetres; OpenCV camera (x right, y down, z forward); a pose maps model points into
the camera, ``p_cam = R_cam_obj @ p_obj + t_cam_obj``. Pixel ``(u, v)`` has its centre at ``(u, v)`` and is
sampled by one ray through that centre (no anti-aliasing). Depth is the camera-frame ``z`` of the nearest hit
(not the ray length), 0 where nothing is hit.

How it is fast: a :class:`RenderModel` builds its Embree BVH once, in the model frame. Each frame the rays,
not the mesh, are moved into the model frame, and only pixels inside the projection of the object's bounding
box are cast, in one batched ``intersects_first`` call per object. Embree only says *which* triangle a ray
hits; the hit itself is recomputed in float64 from that triangle's plane, so depth does not suffer from
Embree's float32 arithmetic.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from kppaf_core.geometry import BOX_EDGES, box_corners, project_cam

log = logging.getLogger(__name__)

Wrap = Literal["clamp", "repeat"]
DEFAULT_RGB = (0.7, 0.7, 0.7)  # albedo of meshes without texture or colours
_NEAR_MM = 1e-3  # bounding boxes are clipped at this camera z before projection
_ORTHO_TOL = 1e-3


@dataclass(frozen=True)
class Light:
    """A directional light in the camera frame, with Blinn-Phong shading::

        colour * (albedo * (ambient + lit * diffuse * max(0, n.l)) + lit * specular * max(0, n.h) ** shininess)

    where ``l = -direction_cam`` points to the light, ``h`` is the half vector of ``l`` and the direction to
    the camera, and ``lit`` is 0 in shadow (``render(..., shadows=True)``), else 1. The highlight is not
    tinted by the albedo (a dielectric's). With ``specular = 0`` this is plain Lambert shading.

    Attributes:
        direction_cam: ``(3,)`` direction the light travels along (normalised on construction); the default,
            ``(0, 0, 1)``, is a head light: faces looking at the camera are fully lit.
        ambient: light every visible surface receives, the floor of the shading.
        diffuse: weight of the Lambert term.
        colour: ``(3,)`` RGB multiplier in [0, 1].
        specular: weight of the Blinn-Phong highlight (0: none).
        shininess: Blinn-Phong exponent; larger is a smaller, sharper highlight (a smoother surface).
    """

    direction_cam: tuple[float, float, float] = (0.0, 0.0, 1.0)
    ambient: float = 0.35
    diffuse: float = 0.65
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    specular: float = 0.0
    shininess: float = 30.0

    def __post_init__(self) -> None:
        d = np.asarray(self.direction_cam, dtype=np.float64)
        if d.shape != (3,) or not np.isfinite(d).all():
            raise ValueError(f"direction_cam should be a finite (3,) vector, got shape {d.shape}")
        norm = float(np.linalg.norm(d))
        if norm < 1e-12:
            raise ValueError("direction_cam should not be the zero vector")
        c = np.asarray(self.colour, dtype=np.float64)
        if c.shape != (3,) or not np.isfinite(c).all():
            raise ValueError(f"colour should be a finite (3,) vector, got shape {c.shape}")
        if self.ambient < 0 or self.diffuse < 0:
            raise ValueError(f"ambient and diffuse should be >= 0, got {self.ambient} and {self.diffuse}")
        if self.specular < 0 or not self.shininess > 0:
            raise ValueError(f"specular should be >= 0 and shininess > 0, got {self.specular} and {self.shininess}")
        object.__setattr__(self, "direction_cam", tuple(float(x) for x in d / norm))
        object.__setattr__(self, "colour", tuple(float(x) for x in c))


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render` returns; ``I`` is the number of items rendered.

    Attributes:
        rgb: ``(H, W, 3) uint8``; the background (or black) where nothing is hit.
        depth_mm: ``(H, W) float32`` camera-frame z of the nearest hit, 0 where none.
        masks: ``(I, H, W) bool`` each object's full silhouette, as if it were alone (BOP ``mask/``).
        masks_visib: ``(I, H, W) bool`` where that object is the nearest surface (BOP ``mask_visib/``).
        instance_ids: ``(H, W) int16`` index into the items of the nearest object, -1 for background.
    """

    rgb: np.ndarray
    depth_mm: np.ndarray
    masks: np.ndarray
    masks_visib: np.ndarray
    instance_ids: np.ndarray


def _make_intersector(mesh: "trimesh.Trimesh"):  # noqa: F821
    """Embree when embreex is installed, else trimesh's pure-numpy intersector (much slower)."""
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh), True
    except ImportError:
        from trimesh.ray.ray_triangle import RayMeshIntersector

        log.warning("embreex is not installed: rendering falls back to trimesh's slow ray_triangle intersector")
        return RayMeshIntersector(mesh), False


class RenderModel:
    """A mesh prepared for rendering: BVH, face planes, barycentric solvers and a colour source.

    Build it once per mesh with :meth:`from_mesh` or :meth:`from_file` and reuse it for every frame; it keeps
    its own copy of the geometry, so later edits of the source mesh do not reach it.

    Attributes:
        vertices_mm: ``(V, 3) float64`` in the model frame.
        faces: ``(F, 3) int64``.
        face_normals: ``(F, 3) float64`` unit normals (0 for degenerate faces, which are never hit).
        bounds_mm: ``(2, 3) float64`` axis-aligned bounding box (min, max).
        colour_source: ``"texture"``, ``"vertex"``, ``"face"`` or ``"flat"``.
        texture_rgb: ``(Ht, Wt, 3) uint8`` texture, row 0 at the top (UV v = 1), or None.
        uv: ``(V, 2) float64`` texture coordinates of the vertices (with ``texture_rgb``), or None.
        vertex_rgb: ``(V, 3) float32`` vertex colours in [0, 1] (colour source ``"vertex"``), or None.
        face_rgb: ``(F, 3) float32`` face colours in [0, 1] (colour source ``"face"``), or None.
        flat_rgb: ``(3,) float32`` the colour of a ``"flat"`` mesh.
        uses_embree: whether the intersector is Embree's.
    """

    def __init__(self, vertices_mm: np.ndarray, faces: np.ndarray, *, uv: np.ndarray | None = None,
                 texture_rgb: np.ndarray | None = None, vertex_rgb: np.ndarray | None = None,
                 face_rgb: np.ndarray | None = None, flat_rgb: Sequence[float] = DEFAULT_RGB,
                 wrap: Wrap = "clamp"):
        """Prefer :meth:`from_mesh`. Colour inputs: ``uv (V, 2)`` with ``texture_rgb (Ht, Wt, 3) uint8``,
        or ``vertex_rgb (V, 3)`` / ``face_rgb (F, 3)`` in [0, 1], else ``flat_rgb (3,)``."""
        import trimesh

        vertices = np.asarray(vertices_mm, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"vertices_mm should be (V, 3) with V >= 1, got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError(f"faces should be (F, 3) with F >= 1, got {faces.shape}")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"faces index vertices outside [0, {len(vertices)})")
        if not np.isfinite(vertices).all():
            raise ValueError("vertices_mm contain NaN or infinite values")
        if wrap not in ("clamp", "repeat"):
            raise ValueError(f"wrap should be 'clamp' or 'repeat', got {wrap!r}")
        self.vertices_mm = vertices
        self.faces = faces
        self.bounds_mm = np.stack([vertices.min(axis=0), vertices.max(axis=0)])
        self.wrap: Wrap = wrap

        tris = vertices[faces]  # (F, 3, 3)
        a = tris[:, 0]
        e1 = tris[:, 1] - a
        e2 = tris[:, 2] - a
        cross = np.cross(e1, e2)  # (F, 3)
        norm = np.linalg.norm(cross, axis=1, keepdims=True)
        self.face_normals = np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)
        self._plane_offset = (self.face_normals * a).sum(axis=1)  # (F,) n . x = offset on the face's plane
        self._a = a
        # (v, w) = solver @ (p - a) gives the barycentric weights of vertices 1 and 2 of a point p on the face.
        g00, g01, g11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        det = g00 * g11 - g01 * g01
        ok = np.abs(det) > 1e-18 * np.maximum(g00 * g11, 1e-300)
        inv_det = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        row_v = (g11[:, None] * e1 - g01[:, None] * e2) * inv_det[:, None]
        row_w = (g00[:, None] * e2 - g01[:, None] * e1) * inv_det[:, None]
        self._bary_solver = np.stack([row_v, row_w], axis=1)  # (F, 2, 3)

        self.texture_rgb: np.ndarray | None = None
        self.uv: np.ndarray | None = None
        self.vertex_rgb: np.ndarray | None = None
        self.face_rgb: np.ndarray | None = None
        self._face_uv: np.ndarray | None = None
        self._vertex_rgb: np.ndarray | None = None
        self._face_rgb: np.ndarray | None = None
        self.flat_rgb = self._flat_rgb = np.asarray(flat_rgb, dtype=np.float32).reshape(3)
        if uv is not None and texture_rgb is not None:
            uv = np.asarray(uv, dtype=np.float64)
            tex = np.asarray(texture_rgb)
            if uv.shape != (len(vertices), 2):
                raise ValueError(f"uv should be ({len(vertices)}, 2), got {uv.shape}")
            if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8 or tex.shape[0] * tex.shape[1] == 0:
                raise ValueError(f"texture_rgb should be (Ht, Wt, 3) uint8, got {tex.shape} {tex.dtype}")
            # Kept as uint8: a 4096 x 4096 texture is 48 MiB so, 192 MiB as float32; the four texels of
            # each bilinear sample are converted after the gather instead.
            self.texture_rgb = np.ascontiguousarray(tex)
            self.uv = uv
            self._face_uv = uv[faces]  # (F, 3, 2)
            self.colour_source = "texture"
        elif vertex_rgb is not None:
            vrgb = np.asarray(vertex_rgb, dtype=np.float32)
            if vrgb.shape != (len(vertices), 3):
                raise ValueError(f"vertex_rgb should be ({len(vertices)}, 3), got {vrgb.shape}")
            self.vertex_rgb = vrgb
            self._vertex_rgb = vrgb[faces]  # (F, 3, 3)
            self.colour_source = "vertex"
        elif face_rgb is not None:
            frgb = np.asarray(face_rgb, dtype=np.float32)
            if frgb.shape != (len(faces), 3):
                raise ValueError(f"face_rgb should be ({len(faces)}, 3), got {frgb.shape}")
            self.face_rgb = self._face_rgb = frgb
            self.colour_source = "face"
        else:
            self.colour_source = "flat"

        # Geometry-only copy in the model frame: the BVH is built here, once, and never again.
        self._mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        self._intersector, self.uses_embree = _make_intersector(self._mesh)
        self._intersector.intersects_first(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))  # builds the BVH

    @classmethod
    def from_mesh(cls, mesh: "trimesh.Trimesh", *, wrap: Wrap = "clamp",  # noqa: F821
                  default_rgb: Sequence[float] = DEFAULT_RGB) -> "RenderModel":
        """Prepare a ``trimesh.Trimesh`` in mm (model frame) for rendering.

        Colour, in order of preference: a texture (``TextureVisuals`` with per-vertex UVs and an image; the
        UV v axis points up, as in OBJ: v = 1 is the image's top row), vertex colours, face colours, the
        material's main colour, else ``default_rgb``. ``wrap`` handles UVs outside [0, 1]: ``"clamp"`` to
        the edge texels, or ``"repeat"`` (tile).
        """
        import trimesh

        if not isinstance(mesh, trimesh.Trimesh):
            raise TypeError(f"mesh should be a trimesh.Trimesh, got {type(mesh).__name__}")
        visual = mesh.visual
        kwargs: dict = {}
        flat = default_rgb
        if isinstance(visual, trimesh.visual.TextureVisuals):
            image = getattr(visual.material, "image", None) if visual.material is not None else None
            if visual.uv is not None and image is not None and len(visual.uv) == len(mesh.vertices):
                kwargs = {"uv": np.asarray(visual.uv), "texture_rgb": np.asarray(image.convert("RGB"))}
            else:
                main = getattr(visual.material, "main_color", None)
                if main is not None:
                    flat = np.asarray(main, dtype=np.float64)[:3] / 255.0
                log.info("texture without usable UVs or image: rendering flat colour %s", flat)
        elif isinstance(visual, trimesh.visual.ColorVisuals):
            if visual.kind == "vertex":
                kwargs = {"vertex_rgb": np.asarray(visual.vertex_colors)[:, :3] / 255.0}
            elif visual.kind == "face":
                kwargs = {"face_rgb": np.asarray(visual.face_colors)[:, :3] / 255.0}
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), flat_rgb=flat, wrap=wrap, **kwargs)

    @classmethod
    def from_file(cls, path: Path | str, units: Literal["auto", "mm", "m"] = "auto", *,
                  wrap: Wrap = "clamp") -> "RenderModel":
        """Load a mesh file with :func:`kppaf_core.objects.mesh.load_mesh` (into mm) and prepare it."""
        from kppaf_core.objects.mesh import load_mesh

        return cls.from_mesh(load_mesh(path, units=units).mesh, wrap=wrap)

    # -- per-frame work ---------------------------------------------------------------------------------

    def first_hits(self, origin_obj: np.ndarray, dirs_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of each ray ``origin_obj + s * dirs_obj`` (model frame), ``s > 0``.

        Args:
            origin_obj: ``(3,)`` common ray origin.
            dirs_obj: ``(N, 3)`` directions, not necessarily unit.

        Returns:
            ``ray_idx (M,) int64`` of the rays that hit, ``tri (M,) int64`` their faces and ``s (M,) float64``
            the ray parameter in units of ``dirs_obj`` (with camera rays scaled to z = 1 this is depth).
        """
        n = len(dirs_obj)
        if n == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, np.zeros(0)
        tri = np.asarray(self._intersector.intersects_first(np.broadcast_to(origin_obj, (n, 3)), dirs_obj))
        ray_idx = np.flatnonzero(tri >= 0)
        tri = tri[ray_idx].astype(np.int64)
        normals = self.face_normals[tri]  # (M, 3)
        dn = np.einsum("ij,ij->i", dirs_obj[ray_idx], normals)
        num = self._plane_offset[tri] - normals @ origin_obj
        ok = np.abs(dn) > 1e-12
        s = np.divide(num, dn, out=np.zeros_like(num), where=ok)
        ok &= s > 0
        return ray_idx[ok], tri[ok], s[ok]

    def any_hits(self, origins_obj: np.ndarray, dirs_obj: np.ndarray) -> np.ndarray:
        """``(N,) bool``: whether each ray ``origins_obj[i] + s * dirs_obj[i]``, ``s > 0``, hits the mesh
        (model frame; shadow rays)."""
        if len(dirs_obj) == 0:
            return np.zeros(0, dtype=bool)
        return np.asarray(self._intersector.intersects_any(np.ascontiguousarray(origins_obj, dtype=np.float64),
                                                           np.ascontiguousarray(dirs_obj, dtype=np.float64)))

    def albedo(self, tri: np.ndarray, pts_obj: np.ndarray) -> np.ndarray:
        """``(M, 3) float32`` surface colour in [0, 1] at points ``pts_obj (M, 3)`` on faces ``tri (M,)``."""
        if self.colour_source == "flat":
            return np.broadcast_to(self._flat_rgb, (len(tri), 3)).copy()
        if self.colour_source == "face":
            return self._face_rgb[tri]
        vw = np.einsum("mij,mj->mi", self._bary_solver[tri], pts_obj - self._a[tri])  # (M, 2)
        bary = np.concatenate([1.0 - vw.sum(axis=1, keepdims=True), vw], axis=1).clip(0.0, 1.0)  # (M, 3)
        bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
        if self.colour_source == "vertex":
            return np.einsum("mk,mkc->mc", bary.astype(np.float32), self._vertex_rgb[tri])
        uv = np.einsum("mk,mkc->mc", bary, self._face_uv[tri])  # (M, 2)
        return sample_texture(self.texture_rgb, uv, wrap=self.wrap)


def sample_texture(texture_rgb: np.ndarray, uv: np.ndarray, *, wrap: Wrap = "clamp") -> np.ndarray:
    """Bilinear texture lookup.

    Args:
        texture_rgb: ``(Ht, Wt, 3) uint8``, row 0 at the top.
        uv: ``(M, 2)`` texture coordinates, v pointing up (OBJ/OpenGL): ``(0, 0)`` is the bottom-left
            corner of the image, texel centres at ``((i + 0.5) / Wt, 1 - (j + 0.5) / Ht)``.
        wrap: ``"clamp"`` to the edge texels, or ``"repeat"``.

    Returns:
        ``(M, 3) float32`` in [0, 1].
    """
    texture_rgb = np.asarray(texture_rgb)
    uv = np.asarray(uv, dtype=np.float64)
    if texture_rgb.ndim != 3 or texture_rgb.shape[2] != 3 or texture_rgb.dtype != np.uint8:
        raise ValueError(f"texture_rgb should be (Ht, Wt, 3) uint8, got {texture_rgb.shape} {texture_rgb.dtype}")
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv should be (M, 2), got {uv.shape}")
    if wrap not in ("clamp", "repeat"):
        raise ValueError(f"wrap should be 'clamp' or 'repeat', got {wrap!r}")
    ht, wt = texture_rgb.shape[:2]
    x = uv[:, 0] * wt - 0.5
    y = (1.0 - uv[:, 1]) * ht - 0.5
    if wrap == "repeat":
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0).astype(np.float32)[:, None]
        fy = (y - y0).astype(np.float32)[:, None]
        x0 = x0.astype(np.int64) % wt
        y0 = y0.astype(np.int64) % ht
        x1 = (x0 + 1) % wt
        y1 = (y0 + 1) % ht
    else:
        x = np.clip(x, 0.0, wt - 1)
        y = np.clip(y, 0.0, ht - 1)
        x0 = np.floor(x).astype(np.int64)
        y0 = np.floor(y).astype(np.int64)
        fx = (x - x0).astype(np.float32)[:, None]
        fy = (y - y0).astype(np.float32)[:, None]
        x1 = np.minimum(x0 + 1, wt - 1)
        y1 = np.minimum(y0 + 1, ht - 1)
    flat = texture_rgb.reshape(ht * wt, 3)
    row0, row1 = y0 * wt, y1 * wt
    # np.take on the flat texture is several times faster than 2D fancy indexing for scattered lookups.
    top = np.take(flat, row0 + x0, axis=0) * (1 - fx) + np.take(flat, row0 + x1, axis=0) * fx  # (M, 3) f32
    bottom = np.take(flat, row1 + x0, axis=0) * (1 - fx) + np.take(flat, row1 + x1, axis=0) * fx
    return (top * (1 - fy) + bottom * fy) * np.float32(1 / 255)


# -- input checks and geometry -------------------------------------------------------------------------------

def _check_camera(K: np.ndarray, image_hw: Sequence[int]) -> tuple[np.ndarray, int, int]:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K should be (3, 3), got {K.shape}")
    if not np.isfinite(K).all() or abs(np.linalg.det(K)) < 1e-12:
        raise ValueError("K should be finite and invertible")
    hw = tuple(image_hw)
    if len(hw) != 2 or not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in hw) \
            or min(hw) < 1:
        raise ValueError(f"image_hw should be (H, W) with two positive integers, got {image_hw!r}")
    return K, int(hw[0]), int(hw[1])


def _check_items(items: Sequence) -> list[tuple[RenderModel, np.ndarray, np.ndarray]]:
    checked = []
    if len(items) > np.iinfo(np.int16).max:
        raise ValueError(f"at most {np.iinfo(np.int16).max} items per image, got {len(items)}")
    for i, item in enumerate(items):
        if len(item) != 3:
            raise ValueError(f"items[{i}] should be (RenderModel, R_cam_obj (3, 3), t_cam_obj_mm (3,)), "
                             f"got {len(item)} elements")
        model, R, t = item
        if not isinstance(model, RenderModel):
            raise TypeError(f"items[{i}][0] should be a RenderModel, got {type(model).__name__}")
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        if R.shape != (3, 3):
            raise ValueError(f"items[{i}]: R_cam_obj should be (3, 3), got {R.shape}")
        if t.shape != (3,):
            # BOP's cam_t_m2c is often kept as a (3, 1) column; accept it, nothing else.
            if t.shape == (3, 1):
                t = t[:, 0]
            else:
                raise ValueError(f"items[{i}]: t_cam_obj_mm should be (3,), got {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise ValueError(f"items[{i}]: the pose contains NaN or infinite values")
        if np.abs(R @ R.T - np.eye(3)).max() > _ORTHO_TOL or np.linalg.det(R) < 0:
            raise ValueError(f"items[{i}]: R_cam_obj is not a rotation (orthonormal with det +1)")
        checked.append((model, R, t))
    return checked


def _pixel_window(bounds_mm: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray, h: int, w: int
                  ) -> tuple[int, int, int, int] | None:
    """``(u0, u1, v0, v1)`` inclusive pixel range covering the projection of the posed bounding box, clipped
    to the image, or None when it lies behind the camera or outside the image.

    The box is first cut at z = ``_NEAR_MM``: its corners in front plus the crossings of its 12 edges with
    that plane span the visible part, so boxes that reach behind the camera still project correctly.
    """
    corners_obj = box_corners(bounds_mm[0], bounds_mm[1])  # (8, 3)
    corners = corners_obj @ R.T + t  # (8, 3) camera frame
    z = corners[:, 2]
    pts = [corners[z >= _NEAR_MM]]
    za, zb = z[BOX_EDGES[:, 0]], z[BOX_EDGES[:, 1]]
    cross = (za - _NEAR_MM) * (zb - _NEAR_MM) < 0
    if cross.any():
        a, b = corners[BOX_EDGES[cross, 0]], corners[BOX_EDGES[cross, 1]]
        f = ((_NEAR_MM - a[:, 2]) / (b[:, 2] - a[:, 2]))[:, None]
        pts.append(a + f * (b - a))
    pts = np.concatenate(pts)
    if len(pts) == 0:
        return None
    uv = project_cam(pts, K)
    # One pixel of margin against rounding; the window only has to contain every pixel that can hit.
    u0, v0 = np.floor(uv.min(axis=0)) - 1
    u1, v1 = np.ceil(uv.max(axis=0)) + 1
    u0, v0 = max(int(u0), 0), max(int(v0), 0)
    u1, v1 = min(int(u1), w - 1), min(int(v1), h - 1)
    if u0 > u1 or v0 > v1:
        return None
    return u0, u1, v0, v1


@dataclass(frozen=True)
class _Hits:
    pix: np.ndarray  # (M,) flat pixel index v * W + u
    tri: np.ndarray  # (M,) face index
    depth: np.ndarray  # (M,) camera z, mm
    pts_obj: np.ndarray  # (M, 3) hit points, model frame
    dirs_obj: np.ndarray  # (M, 3) ray directions, model frame


def _cast(model: RenderModel, R: np.ndarray, t: np.ndarray, K_inv: np.ndarray, window, w: int) -> _Hits:
    """Cast one ray per pixel centre of ``window`` into ``model`` posed at ``(R, t)``."""
    u0, u1, v0, v1 = window
    # Ray through pixel (u, v) in the model frame: origin = camera centre, direction R^T K^-1 [u, v, 1],
    # whose camera z is 1, so the ray parameter of a hit is its depth.
    M = R.T @ K_inv  # (3, 3)
    us = np.arange(u0, u1 + 1, dtype=np.float64)
    vs = np.arange(v0, v1 + 1, dtype=np.float64)
    dirs = (us[None, :, None] * M[:, 0] + vs[:, None, None] * M[:, 1] + M[:, 2]).reshape(-1, 3)  # (Nv*Nu, 3)
    origin = -R.T @ t
    ray_idx, tri, s = model.first_hits(origin, dirs)
    nu = u1 - u0 + 1
    pix = (v0 + ray_idx // nu) * w + (u0 + ray_idx % nu)
    d = dirs[ray_idx]
    return _Hits(pix=pix, tri=tri, depth=s, pts_obj=origin + s[:, None] * d, dirs_obj=d)


def _cast_all(items, K: np.ndarray, image_hw) -> tuple[list, list[_Hits], np.ndarray, np.ndarray, int, int]:
    """Checked items, hits of every item, and the z-buffer ``(H*W,) float64`` (inf where empty) with its
    owners ``(H*W,) int16``."""
    K, h, w = _check_camera(K, image_hw)
    checked = _check_items(items)
    K_inv = np.linalg.inv(K)
    zbuf = np.full(h * w, np.inf)
    owner = np.full(h * w, -1, dtype=np.int16)
    all_hits = []
    for i, (model, R, t) in enumerate(checked):
        window = _pixel_window(model.bounds_mm, R, t, K, h, w)
        if window is None:
            e = np.zeros(0, dtype=np.int64)
            hits = _Hits(pix=e, tri=e, depth=np.zeros(0), pts_obj=np.zeros((0, 3)), dirs_obj=np.zeros((0, 3)))
        else:
            hits = _cast(model, R, t, K_inv, window, w)
        # Pixels are unique within one item, so a plain masked assignment is a correct z-test.
        closer = hits.depth < zbuf[hits.pix]
        zbuf[hits.pix[closer]] = hits.depth[closer]
        owner[hits.pix[closer]] = i
        all_hits.append(hits)
    return checked, all_hits, zbuf, owner, h, w


# -- public entry points -----------------------------------------------------------------------------------

def _in_shadow(checked, pts_cam: np.ndarray, normals_cam: np.ndarray, to_light_cam: np.ndarray) -> np.ndarray:
    """``(M,) bool``: whether the ray from each point towards the light hits any item.

    Only the rays that pass through an item's bounding sphere are cast into its BVH. Origins are lifted
    0.5 mm off the surface along its (camera-facing) normal, so that a face does not shadow itself.
    """
    origins = pts_cam + 0.5 * normals_cam
    shadow = np.zeros(len(pts_cam), dtype=bool)
    for model, R, t in checked:
        lo, hi = model.bounds_mm
        centre = R @ ((lo + hi) / 2) + t
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        v = centre - origins  # (M, 3)
        along = v @ to_light_cam  # (M,) ray parameter of the closest approach
        dist2 = np.einsum("ij,ij->i", v, v) - np.maximum(along, 0.0) ** 2
        cand = np.flatnonzero(~shadow & (dist2 < radius * radius) & (along > -radius))
        if len(cand) == 0:
            continue
        o_obj = (origins[cand] - t) @ R  # R^T (o - t), row-wise
        d_obj = np.broadcast_to(R.T @ to_light_cam, (len(cand), 3))
        shadow[cand[model.any_hits(o_obj, d_obj)]] = True
    return shadow


def render(items: Sequence[tuple[RenderModel, np.ndarray, np.ndarray]], K: np.ndarray, image_hw: tuple[int, int],
           *, light: Light | None = None, background: np.ndarray | None = None,
           shadows: bool = False, casters: Sequence[int] | None = None) -> RenderResult:
    """Render posed meshes: colour, depth, BOP masks and instance ids.

    Args:
        items: ``I`` tuples ``(model, R_cam_obj (3, 3), t_cam_obj_mm (3,))``; the same model may appear
            several times (several instances).
        K: ``(3, 3)`` camera matrix, OpenCV convention.
        image_hw: ``(H, W)``.
        light: a directional :class:`Light` in the camera frame; default ``Light()`` (a head light).
        background: ``(H, W, 3) uint8`` image shown where nothing is hit; black if None.
        shadows: cast a shadow ray from every visible surface point towards the light: points whose ray hits
            any item (itself included) get only the ambient term. The directional light is at infinity.
        casters: with ``shadows``, the indices of the items that cast shadows (default: all); leaving out
            large planes that can shadow nothing saves their rays.

    Returns:
        A :class:`RenderResult`. Faces are lit two-sided with their flat normal turned towards the camera.

    Example: a 100 mm cube 500 mm in front of the camera; its front face lies at z = 450 mm.

    >>> import numpy as np, trimesh
    >>> cube = RenderModel.from_mesh(trimesh.creation.box(extents=(100.0, 100.0, 100.0)))
    >>> K = np.array([[50.0, 0, 7.5], [0, 50.0, 5.5], [0, 0, 1]])
    >>> out = render([(cube, np.eye(3), np.array([0.0, 0.0, 500.0]))], K, (12, 16))
    >>> float(out.depth_mm[5, 7]), out.masks_visib.shape, int(out.instance_ids[0, 0])
    (450.0, (1, 12, 16), -1)
    """
    light = Light() if light is None else light
    if not isinstance(light, Light):
        raise TypeError(f"light should be a Light, got {type(light).__name__}")
    checked, all_hits, zbuf, owner, h, w = _cast_all(items, K, image_hw)
    if background is None:
        rgb = np.zeros((h * w, 3), dtype=np.uint8)
    else:
        bg = np.asarray(background)
        if bg.shape != (h, w, 3) or bg.dtype != np.uint8:
            raise ValueError(f"background should be ({h}, {w}, 3) uint8, got {bg.shape} {bg.dtype}")
        rgb = bg.reshape(h * w, 3).copy()

    n_items = len(all_hits)
    masks = np.zeros((n_items, h * w), dtype=bool)
    if shadows:
        picked = range(len(checked)) if casters is None else [int(c) for c in casters]
        if any(c < 0 or c >= len(checked) for c in picked):
            raise ValueError(f"casters should index the {len(checked)} items, got {list(casters)}")
        shadow_items = [checked[c] for c in picked]
    to_light_cam = -np.asarray(light.direction_cam)
    light_rgb = np.asarray(light.colour, dtype=np.float32)
    for i, ((model, R, t), hits) in enumerate(zip(checked, all_hits)):
        masks[i, hits.pix] = True
        win = owner[hits.pix] == i
        if not win.any():
            continue
        tri = hits.tri[win]
        albedo = model.albedo(tri, hits.pts_obj[win])  # (M, 3)
        n = model.face_normals[tri]  # (M, 3)
        ray = hits.dirs_obj[win]
        # Two-sided: turn each normal towards the camera, i.e. against the ray. (Lambert's term is computed
        # in this order so that unshadowed, highlight-free frames keep their exact pixel values.)
        facing = np.where(np.einsum("ij,ij->i", n, ray) > 0, -1.0, 1.0)
        to_light = R.T @ to_light_cam
        lambert = np.maximum(0.0, -(n @ -to_light) * facing).astype(np.float32)  # (M,)
        n = n * facing[:, None]
        lit = np.ones(len(tri), dtype=np.float32)
        if shadows:
            # Only faces turned to the light can be shadowed: the others get the ambient term whatever
            # lies between them and the light (and no highlight), so no ray is cast for them.
            facing = np.flatnonzero(lambert > 0)
            pts_cam = hits.pts_obj[win][facing] @ R.T + t
            lit[facing[_in_shadow(shadow_items, pts_cam, n[facing] @ R.T, to_light_cam)]] = 0.0
        shade = light.ambient + light.diffuse * (lambert * lit if shadows else lambert)
        colour = albedo * light_rgb * shade[:, None]
        if light.specular > 0:
            view = -ray / np.linalg.norm(ray, axis=1, keepdims=True)
            half = view + to_light
            half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
            blinn = np.maximum(0.0, np.einsum("ij,ij->i", n, half)) ** light.shininess
            colour = colour + (light.specular * lit * (lambert > 0) * blinn).astype(np.float32)[:, None] * light_rgb
        rgb[hits.pix[win]] = np.rint(np.clip(colour, 0.0, 1.0) * 255).astype(np.uint8)

    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32).reshape(h, w)
    masks_visib = (owner[None, :] == np.arange(n_items, dtype=np.int16)[:, None]).reshape(n_items, h, w)
    return RenderResult(rgb=rgb.reshape(h, w, 3), depth_mm=depth, masks=masks.reshape(n_items, h, w),
                        masks_visib=masks_visib, instance_ids=owner.reshape(h, w))


def render_depth(items: Sequence[tuple[RenderModel, np.ndarray, np.ndarray]], K: np.ndarray,
                 image_hw: tuple[int, int]) -> np.ndarray:
    """``(H, W) float32`` depth in mm (camera z of the nearest hit, 0 where none) of posed meshes.

    The same as ``render(items, K, image_hw).depth_mm`` without shading or masks; arguments as :func:`render`.
    """
    _items, _hits, zbuf, _owner, h, w = _cast_all(items, K, image_hw)
    return np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32).reshape(h, w)
