"""Path-traced colour images with Mitsuba 3: ``kppaf synth --render.engine mitsuba``.

Only the colour image changes engine. The scene sampler (table-top resting poses, distractors, camera), the
ground truth (masks, visible masks, depth: kppaf's ray caster at pixel centres) and the camera effects are the
default engine's, so a Mitsuba dataset and an Embree dataset drawn with the same seed and settings show the
same scenes frame by frame. What Mitsuba adds: light transport (soft shadows, contact darkening, indirect
light, 3 bounces by default), principled materials with random roughness, specular and metallic, an
environment light (a procedural sky or room, randomly turned) plus 1-3 rectangular area lights of random size,
colour temperature and place, and the other objects of the scene as textured clutter.

Mitsuba is an optional dependency (``pip install 'kppaf[render]'``), imported only here. Its CPU variant,
``llvm_ad_rgb``, compiles kernels with the system's LLVM library: LLVM 16 or newer (Debian:
``apt-get install libllvm19``); the library is looked up and handed to Dr.Jit before Mitsuba is imported.

Camera: Mitsuba's world is the OpenCV camera frame in metres. Its perspective sensor looks along +z with +y up
and +x left, so its ``to_world`` is a half turn about z. It has square pixels, a principal-point offset in
fractions of the film (opposite in sign to OpenCV's) and pixel centres at ``+0.5``; a focal length ``fy != fx``
is made by scaling the world's y axis by ``fy / fx`` (shapes, normals, lights), as the sensor refuses scaled
transforms. :func:`trace` casts Mitsuba's own rays through the pixel centres, for tests of that convention.
"""

from __future__ import annotations

import functools
import glob
import os
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["VARIANT", "Look", "Material", "AreaLight", "MitsubaRenderer", "mitsuba", "sample_look",
           "colour_temperature_rgb", "expose"]

VARIANT = "llvm_ad_rgb"
_MAX_TEXTURE = 2048  # texels a side; a YCB object at 0.5 m spans some 300 pixels
_MAX_PREPARED = 64  # models kept converted (targets and distractor meshes; planes are new each frame)
_LLVM_MIN = 16
_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib",
             "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib")
_INSTALL = ("pip install 'kppaf[render]' (Mitsuba 3); its CPU backend needs LLVM 16 or newer "
            "(Debian/Ubuntu: apt-get install libllvm19)")


def _llvm_version(path: str) -> int | None:
    name = os.path.basename(path)
    for sep in ("LLVM-", "LLVM.so.", "LLVM.", "llvm-"):
        if sep in name:
            digits = name.split(sep, 1)[1].split(".")[0].split("-")[0]
            if digits.isdigit():
                return int(digits)
    return None


def find_llvm() -> str | None:
    """The newest ``libLLVM`` of version 16 or more in the usual library folders, or None."""
    found = []
    for d in _LIB_DIRS:
        for path in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(os.path.join(d, "libLLVM*.dylib")):
            v = _llvm_version(path)
            if v is not None and v >= _LLVM_MIN:
                found.append((v, path))
    return max(found)[1] if found else None


class MitsubaUnavailable(RuntimeError):
    """Mitsuba or the LLVM library it needs is missing; the message says what to install."""


@functools.lru_cache(maxsize=1)
def mitsuba() -> Any:
    """The ``mitsuba`` module with its ``llvm_ad_rgb`` variant set.

    Raises:
        MitsubaUnavailable: Mitsuba is not installed, or no LLVM 16+ library is found (``DRJIT_LIBLLVM_PATH``
            names one explicitly); the message says what to install.
    """
    if not os.environ.get("DRJIT_LIBLLVM_PATH"):
        path = find_llvm()
        if path is None:
            raise MitsubaUnavailable(f"render.engine mitsuba: no LLVM library of version {_LLVM_MIN} or newer found "
                                     f"in {', '.join(_LIB_DIRS[:3])} (older ones abort on the first render); "
                                     f"{_INSTALL}, or set DRJIT_LIBLLVM_PATH to a libLLVM.so")
        os.environ["DRJIT_LIBLLVM_PATH"] = path  # read by Dr.Jit when its LLVM backend starts
    try:
        import mitsuba as mi
    except ImportError as e:
        raise MitsubaUnavailable(f"render.engine mitsuba needs Mitsuba 3, an optional dependency ({e}): "
                                 f"{_INSTALL}") from None
    try:
        mi.set_variant(VARIANT)
    except Exception as e:  # the variant's import fails with whatever the backend raises
        raise MitsubaUnavailable(f"render.engine mitsuba: Mitsuba's {VARIANT} variant cannot start ({e}); "
                                 f"{_INSTALL}, or set DRJIT_LIBLLVM_PATH") from None
    return mi


# ----------------------------------------------------------------------------------------------------------
# Appearance: what is drawn at random, as plain data (numpy only)


@dataclass(frozen=True, eq=False)
class Material:
    """A principled material.

    Attributes:
        base: ``"model"`` (the mesh's texture or vertex colours), ``"rgb"`` (``rgb``) or ``"pattern"``
            (``pattern``, mapped by the faces' dominant axis every ``pattern_mm``).
        rgb: ``(3,)`` sRGB colour in [0, 1] for ``"rgb"``.
        pattern: ``(h, w, 3) uint8`` sRGB texture for ``"pattern"``.
    """

    base: str
    roughness: float
    specular: float
    metallic: float
    rgb: np.ndarray | None = None
    pattern: np.ndarray | None = None
    pattern_mm: float = 80.0


@dataclass(frozen=True, eq=False)
class AreaLight:
    """A one-sided rectangular emitter in the camera frame (mm), facing along ``normal``."""

    centre_mm: np.ndarray  # (3,)
    normal: np.ndarray  # (3,) unit, the side it emits to
    size_mm: tuple[float, float]
    radiance: np.ndarray  # (3,) linear RGB


@dataclass(frozen=True, eq=False)
class Look:
    """Everything but the geometry: materials (one per item), the environment and the area lights."""

    materials: list[Material]
    env: np.ndarray  # (h, w, 3) float32 linear, latitude-longitude, row 0 at the zenith
    env_up_cam: np.ndarray  # (3,) the environment's zenith in the camera frame
    env_azimuth: float  # radians about env_up_cam
    env_scale: float
    lights: list[AreaLight]
    exposure_key: float  # the log-average luminance the image is exposed to


def colour_temperature_rgb(kelvin: float) -> np.ndarray:
    """``(3,)`` linear sRGB of a black body at ``kelvin`` (1,667-25,000 K), brightest channel 1.

    Kim et al.'s cubic fit of the Planckian locus in CIE xy (2002), then XYZ -> linear sRGB.
    """
    t = float(np.clip(kelvin, 1667.0, 25000.0))
    if t <= 4000:
        x = -0.2661239e9 / t**3 - 0.2343589e6 / t**2 + 0.8776956e3 / t + 0.179910
    else:
        x = -3.0258469e9 / t**3 + 2.1070379e6 / t**2 + 0.2226347e3 / t + 0.240390
    if t <= 2222:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif t <= 4000:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    xyz = np.array([x / y, 1.0, (1.0 - x - y) / y])
    m = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
    rgb = np.clip(m @ xyz, 1e-3, None)
    return (rgb / rgb.max()).astype(np.float64)


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _environment(rng: np.random.Generator, h: int = 32, w: int = 64) -> np.ndarray:
    """A procedural latitude-longitude environment: a sky or ceiling gradient over a darker ground, with 0-3
    soft bright patches (windows, lamps) in the upper half."""
    theta = (np.arange(h) + 0.5) / h * np.pi  # 0 at the zenith
    phi = (np.arange(w) + 0.5) / w * 2 * np.pi
    zen = _srgb_to_linear(rng.uniform([0.45, 0.5, 0.55], [0.95, 0.95, 1.0]))
    hor = _srgb_to_linear(rng.uniform(0.55, 1.0, 3))
    gnd = _srgb_to_linear(rng.uniform(0.1, 0.5, 3))
    up = np.clip(np.cos(theta), 0, 1)[:, None]  # (h, 1)
    sky = hor[None] * (1 - up) + zen[None] * up  # (h, 3)
    col = np.where((theta < np.pi / 2)[:, None], sky, gnd[None] * (0.6 + 0.4 * np.sin(theta))[:, None])
    env = np.broadcast_to(col[:, None, :], (h, w, 3)).copy()
    for _ in range(int(rng.integers(0, 4))):
        t0, p0 = rng.uniform(0.1, 1.3), rng.uniform(0, 2 * np.pi)
        size = rng.uniform(0.15, 0.5)
        dp = np.angle(np.exp(1j * (phi[None, :] - p0)))
        blob = np.exp(-((theta[:, None] - t0) ** 2 + (dp * np.sin(t0 + 0.2)) ** 2) / (2 * size**2))
        env += blob[:, :, None] * rng.uniform(1.0, 6.0) * _srgb_to_linear(rng.uniform(0.8, 1.0, 3))[None, None]
    return env.astype(np.float32)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / max(float(np.linalg.norm(v)), 1e-12)


def sample_look(rng: np.random.Generator, kinds: Sequence[str], R_cam_world: np.ndarray, t_cam_world: np.ndarray,
                aim_world_mm: np.ndarray, procedural: Callable[[np.random.Generator, int, int], np.ndarray],
                *, textured_clutter: Sequence[bool] = ()) -> Look:
    """Random materials for ``kinds`` (``"target"``, ``"distractor"``, ``"plane"``, one per item), an
    environment and 1-3 area lights above the table (the world's z axis is up; ``R_cam_world, t_cam_world``
    map world to camera, mm).

    ``textured_clutter[j]`` says whether the j-th distractor has its own texture (another object of the
    dataset), kept for most of them; the others get a random colour or a procedural pattern.
    """
    materials = []
    d = 0
    for kind in kinds:
        if kind == "target":
            metallic = float(rng.uniform(0.1, 0.4)) if rng.random() < 0.3 else 0.0
            materials.append(Material("model", float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.2, 0.7)), metallic))
        elif kind == "plane":
            materials.append(Material("model", float(rng.uniform(0.35, 1.0)), float(rng.uniform(0.1, 0.5)), 0.0))
        elif kind == "distractor":
            own = d < len(textured_clutter) and textured_clutter[d]
            d += 1
            rough, spec = float(rng.uniform(0.2, 1.0)), float(rng.uniform(0.0, 0.8))
            metallic = float(rng.uniform(0.5, 1.0)) if rng.random() < 0.15 else 0.0
            u = rng.random()
            if own and u < 0.7:
                materials.append(Material("model", rough, spec, metallic))
            elif u < 0.5 or (own and u < 0.85):
                materials.append(Material("rgb", rough, spec, metallic, rgb=rng.uniform(0.05, 1.0, 3)))
            else:
                pattern = np.clip(procedural(rng, 64, 64), 0, 255).astype(np.uint8)
                materials.append(Material("pattern", rough, spec, metallic, pattern=pattern,
                                          pattern_mm=float(rng.uniform(30.0, 150.0))))
        else:
            raise ValueError(f"kind {kind!r}: expected 'target', 'distractor' or 'plane'")

    R = np.asarray(R_cam_world, dtype=np.float64)
    t = np.asarray(t_cam_world, dtype=np.float64)
    aim = np.asarray(aim_world_mm, dtype=np.float64)
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        height = rng.uniform(700.0, 2500.0)
        ang, rad = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 1.2) * height
        pos = aim + np.array([rad * np.cos(ang), rad * np.sin(ang), height])
        normal_w = _unit(aim + np.append(rng.normal(0, 150.0, 2), 0.0) - pos)
        size = (float(rng.uniform(100.0, 1000.0)), float(rng.uniform(100.0, 1000.0)))
        dist = float(np.linalg.norm(aim - pos))
        irradiance = rng.uniform(1.0, 6.0)  # at the aim point, against the environment's 0.5-2.5
        radiance = irradiance * dist**2 / (size[0] * size[1]) * colour_temperature_rgb(rng.uniform(2700.0, 7000.0))
        lights.append(AreaLight(centre_mm=R @ pos + t, normal=R @ normal_w, size_mm=size, radiance=radiance))
    return Look(materials=materials, env=_environment(rng), env_up_cam=R @ np.array([0.0, 0.0, 1.0]),
                env_azimuth=float(rng.uniform(0, 2 * np.pi)), env_scale=float(rng.uniform(0.15, 0.8)),
                lights=lights, exposure_key=float(rng.uniform(0.12, 0.3)))


def expose(hdr: np.ndarray, key: float) -> np.ndarray:
    """``(H, W, 3) float32`` sRGB grey levels in [0, 255] of a linear image: its log-average luminance scaled
    to ``key`` (auto exposure), clipped at white, then the sRGB transfer curve."""
    hdr = np.maximum(np.asarray(hdr, dtype=np.float64), 0.0)
    lum = hdr @ np.array([0.2126, 0.7152, 0.0722])
    avg = float(np.exp(np.mean(np.log(lum + 1e-4))))
    v = np.clip(hdr * (key / max(avg, 1e-6)), 0.0, 1.0)
    srgb = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    return (srgb * 255.0).astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# Scenes


@dataclass(frozen=True, eq=False)
class _Prepared:
    """A RenderModel's arrays as Mitsuba meshes want them (in the model frame, mm)."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) uint32
    normals: np.ndarray  # (V, 3) float64
    texcoords: np.ndarray | None  # (V, 2) float32, Mitsuba's v (row 0 of the image at v = 0)
    colours: np.ndarray | None  # (V, 3) float32 linear
    texture: Any  # a Mitsuba bitmap texture, or None


def _texture_image(rgb: np.ndarray, max_side: int = _MAX_TEXTURE) -> np.ndarray:
    """A writable copy of a texture (Mitsuba takes no read-only arrays), at most ``max_side`` texels a side:
    Mitsuba keeps textures as float32 (a 4096^2 scan texture is 200 MB so); area-averaged when shrunk."""
    import cv2

    rgb = np.asarray(rgb)
    f = max_side / max(rgb.shape[:2])
    if f < 1:
        size = (max(1, round(rgb.shape[1] * f)), max(1, round(rgb.shape[0] * f)))
        return np.ascontiguousarray(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA))
    return np.array(rgb, copy=True, order="C")


def _frame(normal: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is ``normal``."""
    z = _unit(normal)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = _unit(np.cross(a, z))
    return np.stack([x, np.cross(z, x), z], axis=1)


class MitsubaRenderer:
    """Renders posed :class:`kppaf_core.data.render.RenderModel` items with Mitsuba's path tracer.

    Meshes are converted once per model (and textures uploaded once); each frame builds a scene of them.

    Args:
        K: ``(3, 3)`` intrinsics, image_hw: ``(H, W)``.
        spp: samples per pixel; bounces: indirect bounces of the path tracer (3: direct light plus 3).
    """

    def __init__(self, K: np.ndarray, image_hw: tuple[int, int], *, spp: int = 16, bounces: int = 3) -> None:
        self.mi = mitsuba()
        self.K = np.asarray(K, dtype=np.float64)
        self.h, self.w = (int(x) for x in image_hw)
        self.spp, self.bounces = int(spp), int(bounces)
        fx, fy = self.K[0, 0], self.K[1, 1]
        self.scale = np.array([1.0, fy / fx, 1.0]) * 1e-3  # mm -> m, and the y stretch that makes fy
        # The last models converted, the objects' for the whole run (they come back every frame), a table's
        # for its frame (each frame draws new ones, so the cache is bounded).
        self._prepared: OrderedDict[int, tuple[Any, _Prepared]] = OrderedDict()

    # -- conversion ------------------------------------------------------------------------------------

    def _prepare(self, model: Any) -> _Prepared:
        key = id(model)
        hit = self._prepared.get(key)
        if hit is not None and hit[0] is model:
            self._prepared.move_to_end(key)
            return hit[1]
        mi = self.mi
        v, f = model.vertices_mm, model.faces
        normals = np.asarray(model._mesh.vertex_normals, dtype=np.float64)
        texcoords = colours = texture = None
        if model.colour_source == "texture":
            texcoords = np.stack([model.uv[:, 0], 1.0 - model.uv[:, 1]], axis=1).astype(np.float32)
            wrap = "repeat" if model.wrap == "repeat" else "clamp"
            texture = mi.load_dict({"type": "bitmap", "bitmap": mi.Bitmap(_texture_image(model.texture_rgb)),
                                    "wrap_mode": wrap, "filter_type": "bilinear"})
        elif model.colour_source == "vertex":
            colours = _srgb_to_linear(model.vertex_rgb).astype(np.float32)
        elif model.colour_source == "face":  # one colour per face: the faces get their own vertices
            v, normals = v[f].reshape(-1, 3), normals[f].reshape(-1, 3)
            colours = np.repeat(_srgb_to_linear(model.face_rgb), 3, axis=0).astype(np.float32)
            f = np.arange(len(v)).reshape(-1, 3)
        prep = _Prepared(np.asarray(v, np.float64), np.asarray(f, np.uint32), normals, texcoords, colours, texture)
        self._prepared[key] = (model, prep)
        while len(self._prepared) > _MAX_PREPARED:
            self._prepared.popitem(last=False)
        return prep

    def _bsdf(self, prep: _Prepared, m: Material) -> tuple[Any, np.ndarray | None]:
        """The BSDF dict and, for a pattern, the texture coordinates it needs."""
        mi = self.mi
        uv = None
        if m.base == "model":
            if prep.texture is not None:
                base = prep.texture
            elif prep.colours is not None:
                base = {"type": "mesh_attribute", "name": "vertex_color"}
            else:
                base = {"type": "rgb", "value": [0.5, 0.5, 0.5]}
        elif m.base == "rgb":
            base = {"type": "rgb", "value": [float(x) for x in _srgb_to_linear(m.rgb)]}
        else:
            base = {"type": "bitmap", "bitmap": mi.Bitmap(_texture_image(m.pattern)), "wrap_mode": "repeat"}
            uv = self._box_uv(prep, m.pattern_mm)
        bsdf = {"type": "twosided", "bsdf": {"type": "principled", "base_color": base, "roughness": m.roughness,
                                             "specular": m.specular, "metallic": m.metallic}}
        return bsdf, uv

    @staticmethod
    def _box_uv(prep: _Prepared, period_mm: float) -> np.ndarray:
        """Texture coordinates from the two model axes across each vertex's dominant normal axis."""
        axis = np.abs(prep.normals).argmax(axis=1)
        pick = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # (V, 2)
        return (np.take_along_axis(prep.vertices, pick, axis=1) / period_mm).astype(np.float32)

    def _mesh(self, name: str, model: Any, R: np.ndarray, t: np.ndarray, material: Material | None) -> Any:
        mi = self.mi
        prep = self._prepare(model)
        if material is None:
            bsdf, uv = {"type": "diffuse"}, None
        else:
            bsdf, uv = self._bsdf(prep, material)
        tex = uv if uv is not None else prep.texcoords
        verts = (prep.vertices @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)) * self.scale
        normals = (prep.normals @ np.asarray(R, np.float64).T) / self.scale
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
        mesh = mi.Mesh(name, len(verts), len(prep.faces), props=props, has_vertex_normals=True,
                       has_vertex_texcoords=tex is not None)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(verts.astype(np.float32).ravel())
        params["faces"] = mi.UInt32(prep.faces.ravel())
        params["vertex_normals"] = mi.Float(normals.astype(np.float32).ravel())
        if tex is not None:
            params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(tex, np.float32).ravel())
        if material is not None and material.base == "model" and prep.texture is None and prep.colours is not None:
            mesh.add_attribute("vertex_color", 3, mi.Float(prep.colours.ravel()))
        params.update()
        return mesh

    def _sensor(self) -> dict[str, Any]:
        mi = self.mi
        fx, cx, cy = self.K[0, 0], self.K[0, 2], self.K[1, 2]
        return {
            "type": "perspective",
            "fov": float(np.degrees(2 * np.arctan(self.w / (2 * fx)))), "fov_axis": "x",
            "principal_point_offset_x": float(-(cx + 0.5 - self.w / 2) / self.w),
            "principal_point_offset_y": float(-(cy + 0.5 - self.h / 2) / self.h),
            "near_clip": 1e-3, "far_clip": 1e3,
            "to_world": mi.ScalarTransform4f([[-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
            "film": {"type": "hdrfilm", "width": self.w, "height": self.h, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": self.spp},
        }

    def _emitters(self, look: Look) -> dict[str, Any]:
        mi = self.mi
        up = _unit(look.env_up_cam * self.scale)
        # The environment's local +y is its zenith (row 0); turned by the azimuth about it.
        fr = _frame(up)  # columns x, y, z=up
        c, s = np.cos(look.env_azimuth), np.sin(look.env_azimuth)
        x_axis = c * fr[:, 0] + s * fr[:, 1]
        z_axis = np.cross(x_axis, up)
        M = np.eye(4)
        M[:3, 0], M[:3, 1], M[:3, 2] = x_axis, up, z_axis
        out: dict[str, Any] = {"environment": {"type": "envmap", "bitmap": mi.Bitmap(np.array(look.env, np.float32, order="C")),
                                               "to_world": mi.ScalarTransform4f(M.tolist()),
                                               "scale": float(look.env_scale)}}
        for j, light in enumerate(look.lights):
            T = np.eye(4)
            T[:3, :3] = _frame(light.normal / self.scale) @ np.diag([light.size_mm[0] / 2e3, light.size_mm[1] / 2e3,
                                                                     1.0])
            T[:3, 3] = light.centre_mm * self.scale
            out[f"light_{j}"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f(T.tolist()),
                                 "emitter": {"type": "area",
                                             "radiance": {"type": "rgb", "value": [float(x) for x in light.radiance]}}}
        return out

    def scene(self, items: Sequence[tuple[Any, np.ndarray, np.ndarray]], look: Look | None) -> Any:
        """A Mitsuba scene of ``items`` (``(RenderModel, R_cam_obj, t_cam_obj_mm)``); with ``look`` None,
        plain diffuse shapes under a constant light (for tests of the geometry)."""
        mi = self.mi
        d: dict[str, Any] = {"type": "scene", "integrator": {"type": "path", "max_depth": self.bounces + 1},
                             "sensor": self._sensor()}
        if look is None:
            d["environment"] = {"type": "constant"}
        else:
            if len(look.materials) != len(items):
                raise ValueError(f"{len(look.materials)} materials for {len(items)} items")
            d.update(self._emitters(look))
        for i, (model, R, t) in enumerate(items):
            d[f"item_{i:04d}"] = self._mesh(f"item_{i:04d}", model, R, t, None if look is None else look.materials[i])
        return mi.load_dict(d)

    def render(self, items: Sequence[tuple[Any, np.ndarray, np.ndarray]], look: Look | None,
               seed: int = 0) -> np.ndarray:
        """``(H, W, 3) float32`` linear radiance of ``items`` under ``look`` (None: grey diffuse shapes under
        a constant white environment); ``seed`` seeds the sampler."""
        scene = self.scene(items, look)
        img = self.mi.render(scene, seed=int(seed) & 0x7FFFFFFF, spp=self.spp)
        return np.array(img, dtype=np.float32)[:, :, :3]

    def trace(self, items: Sequence[tuple[Any, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        """Mitsuba's camera rays through the pixel centres: ``(H, W) int16`` index of the item hit first
        (-1: none) and ``(H, W) float32`` its camera-frame depth in mm (0: none)."""
        mi = self.mi
        import drjit as dr

        scene = self.scene(items, None)
        sensor = scene.sensors()[0]
        v, u = np.mgrid[0:self.h, 0:self.w]
        pos = mi.Point2f(mi.Float(((u.ravel() + 0.5) / self.w).astype(np.float32)),
                         mi.Float(((v.ravel() + 0.5) / self.h).astype(np.float32)))
        ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
        si = scene.ray_intersect(ray)
        valid = np.array(si.is_valid(), dtype=bool)
        # The rays start on the near clipping plane: the depth is the hit's z, not t along the ray.
        depth = np.where(valid, np.array(ray.o.z) + np.array(si.t) * np.array(ray.d.z), 0.0) * 1e3
        ptr = np.array(dr.reinterpret_array(mi.UInt32, si.shape))
        keys = np.array([int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s)))[0]) for s in scene.shapes()])
        items_of = np.array([int(s.id().split("_")[1]) for s in scene.shapes()])
        order = np.argsort(keys)
        at = np.clip(np.searchsorted(keys[order], ptr), 0, len(keys) - 1)
        ids = np.where(valid & (keys[order][at] == ptr), items_of[order][at], -1).astype(np.int16)
        return ids.reshape(self.h, self.w), depth.reshape(self.h, self.w).astype(np.float32)
