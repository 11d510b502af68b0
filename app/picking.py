"""The mesh on the server: exact picking on the full mesh, and what the browser is sent to display.

Picking never uses what the browser shows: a click's ray (viser world frame) is moved into the object
frame through the scene node's transform (position, rotation, uniform scale) and cast against the full
mesh with Embree (``kppaf_core.data.render.RenderModel``, which recomputes the hit in float64 on the face's
plane). Meshes of ``DECIMATE_FROM_FACES`` faces or more are decimated for display only, by vertex
clustering, their texture baked into vertex colours.

Frames: ``T_world_obj`` maps object (model) points, mm, into the viser world: the object is shown centred
(its bounding-box centre at the world origin), so with the identity rotation ``t = -centre * scale``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from kppaf_core.objects.mesh import LoadedMesh, barycentric, bbox_centre, diameter, sample_surface
from kppaf_core.objects.mesh import decimate as decimate_arrays
from kppaf_core.data.render import RenderModel

log = logging.getLogger(__name__)

DECIMATE_FROM_FACES = 500_000
DISPLAY_TARGET_FACES = 250_000
# The display copy's texture, at most this many pixels a side (the YCB textures are 4096 px; the view seldom
# shows the object over 1000 px wide), as JPEG: viser re-encodes anything else as PNG on every start.
DISPLAY_TEXTURE_PX = 2048


@dataclass(frozen=True)
class Hit:
    """Where a ray meets the full mesh: ``xyz_obj`` (3,) mm, the face, its barycentric coordinates (3,) and
    the distance along the (unit) world ray, in world units."""

    xyz_obj: np.ndarray
    face: int
    barycentric: np.ndarray
    distance: float


def transform_from_node(position: np.ndarray, wxyz: np.ndarray, scale: float | np.ndarray = 1.0) -> np.ndarray:
    """``T_world_obj (4, 4)`` of a scene node from its position ``(3,)``, quaternion ``(4,)`` (w, x, y, z)
    and uniform scale, as viser composes them: ``p_world = position + R(wxyz) @ (scale * p)``."""
    s = np.asarray(scale, dtype=np.float64).reshape(-1)
    if s.size == 3:
        if not np.allclose(s, s[0]):
            raise ValueError(f"picking supports uniform scale only, got {s.tolist()}")
        s = s[:1]
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    T = np.eye(4)
    T[:3, :3] = R * float(s[0])
    T[:3, 3] = np.asarray(position, dtype=np.float64).reshape(3)
    return T


def _ray_to_object(origin_world: np.ndarray, dir_world: np.ndarray, T_world_obj: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """Ray into the object frame: origin (3,), direction (3,) scaled so that its parameter is the world
    distance along the unit world ray, and the scale."""
    T = np.asarray(T_world_obj, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_obj should be (4, 4), got {T.shape}")
    o = np.asarray(origin_world, dtype=np.float64).reshape(3)
    d = np.asarray(dir_world, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"ray direction should be a finite non-zero vector, got {d.tolist()}")
    d = d / n
    M = T[:3, :3]
    scale = float(np.cbrt(np.linalg.det(M)))
    R = M / scale
    o_obj = R.T @ (o - T[:3, 3]) / scale
    d_obj = R.T @ d / scale  # a world distance s moves s / scale in the object frame
    return o_obj, d_obj, scale


class Picker:
    """Ray casts against the full mesh (Embree BVH built once).

    Args:
        model: a ``RenderModel`` of the full mesh in mm (the preview renders with the same one).
    """

    def __init__(self, model: RenderModel, mesh: "trimesh.Trimesh"):  # noqa: F821
        self.model = model
        self.mesh = mesh

    def pick(self, origin_world: np.ndarray, dir_world: np.ndarray, T_world_obj: np.ndarray) -> Hit | None:
        """The nearest hit of the ray ``origin_world + s * dir_world`` (s > 0) on the surface, or None."""
        o_obj, d_obj, _ = _ray_to_object(origin_world, dir_world, T_world_obj)
        ray_idx, tri, s = self.model.first_hits(o_obj, d_obj[None, :])
        if len(ray_idx) == 0:
            return None
        xyz = o_obj + s[0] * d_obj
        face = int(tri[0])
        bary = barycentric(self.mesh, xyz[None, :], np.array([face]))[0]
        return Hit(xyz_obj=xyz, face=face, barycentric=bary, distance=float(s[0]))


def pick_sphere(origin_world: np.ndarray, dir_world: np.ndarray, centres_obj: np.ndarray, radius_obj: float,
                T_world_obj: np.ndarray) -> tuple[int, float] | None:
    """The first of the spheres (centres ``(K, 3)`` and radius in object mm) the ray enters: ``(index,
    world distance)``, or None. Used to tell a click on a keypoint from a click on the surface."""
    c = np.asarray(centres_obj, dtype=np.float64).reshape(-1, 3)
    if len(c) == 0:
        return None
    o_obj, d_obj, scale = _ray_to_object(origin_world, dir_world, T_world_obj)
    u = d_obj / np.linalg.norm(d_obj)  # unit in the object frame; object distance = world distance / scale
    oc = c - o_obj  # (K, 3)
    along = oc @ u  # (K,)
    perp2 = (oc * oc).sum(axis=1) - along**2
    inside = perp2 <= radius_obj**2
    if not inside.any():
        return None
    t_obj = along - np.sqrt(np.maximum(radius_obj**2 - perp2, 0.0))
    t_obj = np.where(inside & (along > 0), np.maximum(t_obj, 0.0), np.inf)
    i = int(np.argmin(t_obj))
    if not np.isfinite(t_obj[i]):
        return None
    return i, float(t_obj[i] * scale)


# ----------------------------------------------------------------------------------------------------------
# Display
# ----------------------------------------------------------------------------------------------------------


def vertex_rgb(mesh: "trimesh.Trimesh") -> np.ndarray | None:  # noqa: F821
    """Per-vertex colours ``(V, 3) uint8`` from a texture (sampled at the vertices' UVs) or vertex colours;
    None for a mesh without colour."""
    import trimesh

    from kppaf_core.data.render import sample_texture

    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        image = getattr(visual.material, "image", None) if visual.material is not None else None
        if visual.uv is not None and image is not None and len(visual.uv) == len(mesh.vertices):
            rgb = sample_texture(np.asarray(image.convert("RGB")), np.asarray(visual.uv, dtype=np.float64))
            return np.rint(rgb * 255).astype(np.uint8)
        return None
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        return np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
    return None


def decimate(mesh: "trimesh.Trimesh", target_faces: int) -> "trimesh.Trimesh":  # noqa: F821
    """:func:`kppaf_core.objects.mesh.decimate` to at most ``target_faces`` faces (for display only), colour
    (texture or vertex colours) kept as the mean vertex colour of each cell."""
    import trimesh

    if len(mesh.faces) <= target_faces:
        return mesh
    rgb = vertex_rgb(mesh)
    new_v, new_f, inverse = decimate_arrays(mesh.vertices, mesh.faces, target_faces)
    colours = None
    if rgb is not None:
        n = len(new_v)
        counts = np.bincount(inverse, minlength=n).astype(np.float64)
        colours = np.stack([np.bincount(inverse, weights=rgb[:, i].astype(np.float64), minlength=n)
                            for i in range(3)], axis=1) / counts[:, None]
        colours = np.concatenate([np.rint(colours), np.full((n, 1), 255.0)], axis=1).astype(np.uint8)
    out = trimesh.Trimesh(vertices=new_v, faces=new_f, vertex_colors=colours, process=False)
    log.info("decimated %d faces to %d for display (picking uses the full mesh)", len(mesh.faces), len(new_f))
    return out


def light_texture(mesh: "trimesh.Trimesh", max_px: int) -> "trimesh.Trimesh":  # noqa: F821
    """A display copy of a textured mesh whose texture is at most ``max_px`` a side and held as a JPEG
    image (the glTF export viser sends then copies JPEG bytes instead of encoding a PNG). Meshes without a
    texture are returned as they are."""
    import io

    import trimesh
    from PIL import Image

    visual = mesh.visual
    image = getattr(getattr(visual, "material", None), "image", None)
    if not isinstance(visual, trimesh.visual.TextureVisuals) or image is None or visual.uv is None:
        return mesh
    rgb = image.convert("RGB")
    if max(rgb.size) > max_px:
        f = max_px / max(rgb.size)
        rgb = rgb.resize((max(1, round(rgb.size[0] * f)), max(1, round(rgb.size[1] * f))), Image.BILINEAR)
    buf = io.BytesIO()
    rgb.save(buf, format="JPEG", quality=90)
    buf.seek(0)
    jpeg = Image.open(buf)  # format "JPEG": trimesh's glTF export keeps it JPEG
    material = trimesh.visual.material.SimpleMaterial(image=jpeg)
    return trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=visual.uv, image=jpeg, material=material))


def see_through(mesh: "trimesh.Trimesh", alpha: float = 0.4) -> "trimesh.Trimesh":  # noqa: F821
    """A copy of a display mesh drawn semi-transparent (glTF alpha blending), so that the PAF edges
    inside the object (most join keypoints on different faces) show; its texture is kept."""
    import trimesh

    a = int(round(255 * alpha))
    visual = mesh.visual
    image = getattr(getattr(visual, "material", None), "image", None)
    if isinstance(visual, trimesh.visual.TextureVisuals) and image is not None and visual.uv is not None:
        material = trimesh.visual.material.PBRMaterial(baseColorTexture=image, baseColorFactor=[255, 255, 255, a],
                                                       alphaMode="BLEND", doubleSided=True)
        new_visual = trimesh.visual.TextureVisuals(uv=visual.uv, material=material)
    elif isinstance(visual, trimesh.visual.ColorVisuals) and visual.kind == "vertex":
        rgba = np.asarray(visual.vertex_colors).copy()
        rgba[:, 3] = a
        new_visual = trimesh.visual.ColorVisuals(vertex_colors=rgba)
    else:
        material = trimesh.visual.material.PBRMaterial(baseColorFactor=[200, 200, 200, a], alphaMode="BLEND",
                                                       doubleSided=True)
        new_visual = trimesh.visual.TextureVisuals(material=material)
    return trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=False, visual=new_visual)


@dataclass
class MeshScene:
    """A loaded mesh prepared for the app.

    Attributes:
        loaded: the mesh in mm, as ``load_mesh`` returned it (full resolution, used for picking and saving).
        model: ``RenderModel`` of the full mesh (picking, preview, quality report).
        picker: the ray caster.
        display: the mesh the browser is sent (decimated when the full one has >= 500k faces).
        decimated: whether ``display`` is decimated.
        centre_mm: ``(3,)`` bounding-box centre; the display shows the object centred on it.
        diameter_mm: the object's diameter.
        axis: ``(3,)`` principal axis of the surface (the default graph's split direction).
    """

    loaded: LoadedMesh
    model: RenderModel
    picker: Picker
    display: "trimesh.Trimesh"  # noqa: F821
    decimated: bool
    centre_mm: np.ndarray
    diameter_mm: float
    axis: np.ndarray

    @classmethod
    def prepare(cls, loaded: LoadedMesh, *, decimate_from: int = DECIMATE_FROM_FACES,
                display_faces: int = DISPLAY_TARGET_FACES,
                display_texture_px: int | None = DISPLAY_TEXTURE_PX) -> "MeshScene":
        """``display_texture_px``: the display copy's texture at most this many pixels a side, as JPEG
        (None: the texture as it is, which viser sends as PNG: 2.5 s to encode a 4096 px one)."""
        from kppaf_core.objects.keypoint_set import principal_axis

        mesh = loaded.mesh
        model = RenderModel.from_mesh(mesh)
        big = len(mesh.faces) >= decimate_from
        display = decimate(mesh, display_faces) if big else mesh
        if not big and display_texture_px is not None:
            display = light_texture(mesh, display_texture_px)
        pts, _ = sample_surface(mesh, 20_000, seed=0)
        return cls(loaded=loaded, model=model, picker=Picker(model, mesh), display=display, decimated=big,
                   centre_mm=bbox_centre(loaded.vertices_mm), diameter_mm=diameter(loaded.vertices_mm),
                   axis=principal_axis(pts))
