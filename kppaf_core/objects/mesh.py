"""Object meshes: loading (PLY, OBJ + MTL + texture, STL, GLB) into millimetres, surface sampling,
diameter and centre.

Every mesh inside kppaf is in millimetres. A file's units are declared (``units="mm"`` or ``"m"``) or
detected: a mesh whose largest extent is under 2 units is taken to be in metres (no real object of 2 mm is
modelled; every YCB object in metres is under 0.5), logged, and scaled by 1000.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from kppaf_core.objects.keypoint_set import sha256_file

log = logging.getLogger(__name__)

Units = Literal["mm", "m"]
METRES_IF_EXTENT_BELOW = 2.0


class MeshError(ValueError):
    """A mesh file that cannot be used; the message names the file."""

    def __init__(self, path: Path | str, message: str):
        self.path = Path(path)
        super().__init__(f"{self.path}: {message}")


@dataclass(frozen=True)
class LoadedMesh:
    """A mesh in millimetres together with where it came from.

    Attributes:
        mesh: ``trimesh.Trimesh`` in mm, visuals (texture or vertex colours) kept.
        path: the file it was read from.
        file_units: the file's units, declared or detected.
        detected: True when ``file_units`` was detected rather than declared.
        sha256: hash of the file's bytes.
    """

    mesh: "trimesh.Trimesh"  # noqa: F821
    path: Path
    file_units: Units
    detected: bool
    sha256: str

    @property
    def vertices_mm(self) -> np.ndarray:
        """``(V, 3) float64`` vertices in mm."""
        return np.asarray(self.mesh.vertices, dtype=np.float64)


def _check_obj_textures(path: Path) -> None:
    """trimesh drops a texture it cannot find without a word; a user needs to know. Material libraries and
    textures must lie in the mesh's folder (or below it): an OBJ naming ``../../etc/passwd`` is refused, and
    a texture must be an image."""
    from PIL import Image, UnidentifiedImageError

    folder = path.parent.resolve()
    text = path.read_text(errors="replace")
    for mtl_name in re.findall(r"^\s*mtllib\s+(.+?)\s*$", text, flags=re.M):
        mtl = path.parent / mtl_name
        if not mtl.resolve().is_relative_to(folder):
            raise MeshError(path, f"material library {mtl_name!r} lies outside the mesh's folder {folder}")
        if not mtl.is_file():
            raise MeshError(path, f"material library {mtl_name!r} not found (looked for {mtl})")
        for tex in re.findall(r"^\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", mtl.read_text(errors="replace"), flags=re.M):
            image = mtl.parent / tex
            if not image.resolve().is_relative_to(folder):
                raise MeshError(path, f"texture {tex!r} named in {mtl.name} lies outside the mesh's folder {folder}")
            if not image.is_file():
                raise MeshError(path, f"texture {tex!r} named in {mtl.name} not found (looked for {image})")
            try:
                with Image.open(image) as im:
                    im.verify()
            except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as err:
                raise MeshError(path, f"texture {tex!r} named in {mtl.name} is not a readable image "
                                      f"({type(err).__name__}: {err})") from None


def load_mesh(path: Path | str, units: Units | Literal["auto"] = "auto", *,
              geometry_only: bool = False) -> LoadedMesh:
    """Load a mesh file into millimetres.

    Args:
        path: PLY, OBJ (with its MTL and texture), STL, GLB/GLTF or OFF file.
        units: the file's units; ``"auto"`` detects them from the extent (under 2 units: metres).
        geometry_only: read the shape alone, ignoring materials and textures (an OBJ whose MTL is missing
            loads).

    Raises:
        MeshError: the file is missing, not a mesh, empty, has NaN or infinite vertices, or names a
            texture file that does not exist.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshError(path, "file not found")
    if units not in ("auto", "mm", "m"):
        raise ValueError(f"units should be 'auto', 'mm' or 'm', got {units!r}")
    if path.suffix.lower() == ".obj" and not geometry_only:
        _check_obj_textures(path)
    try:
        loaded = trimesh.load(path, force="mesh", process=False, skip_materials=geometry_only)
    except Exception as err:  # trimesh raises many kinds of errors on bad files
        raise MeshError(path, f"cannot be read as a mesh ({type(err).__name__}: {err})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(path, f"does not contain a triangle mesh (got {type(loaded).__name__})")
    if len(loaded.vertices) == 0 or len(loaded.faces) == 0:
        raise MeshError(path, "mesh is empty (no vertices or no faces)")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise MeshError(path, f"{bad} vertices are NaN or infinite")
    if int(loaded.faces.max()) >= len(vertices):
        raise MeshError(path, "faces index vertices that do not exist")
    extent = float(np.ptp(vertices, axis=0).max())
    if extent <= 0:
        raise MeshError(path, "mesh is degenerate (all vertices coincide)")
    detected = units == "auto"
    if detected:
        units = "m" if extent < METRES_IF_EXTENT_BELOW else "mm"
        if units == "m":
            log.info("%s: largest extent %.4g < %g, taking the file to be in metres and converting to mm",
                        path, extent, METRES_IF_EXTENT_BELOW)
    if units == "m":
        loaded.apply_scale(1000.0)
    return LoadedMesh(mesh=loaded, path=path, file_units=units, detected=detected, sha256=sha256_file(path))


def sample_surface(mesh: "trimesh.Trimesh", n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:  # noqa: F821
    """Area-weighted uniform samples on the surface, deterministic for a seed.

    Returns:
        ``pts_mm (N, 3) float64`` and ``face_idx (N,) int64``.
    """
    if n < 1:
        raise ValueError(f"n should be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    tris = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]  # (F, 3, 3)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)  # (F,)
    if area.sum() <= 0:
        raise ValueError("mesh has zero surface area")
    cdf = np.cumsum(area)
    face_idx = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right").clip(max=len(area) - 1)
    # Uniform in a triangle: fold the unit square's upper half back into the lower triangle.
    uv = rng.random((n, 2))
    flip = uv.sum(axis=1) > 1
    uv[flip] = 1 - uv[flip]
    e1 = b[face_idx] - a[face_idx]
    e2 = c[face_idx] - a[face_idx]
    pts = a[face_idx] + uv[:, :1] * e1 + uv[:, 1:] * e2
    return pts, face_idx.astype(np.int64)


def barycentric(mesh: "trimesh.Trimesh", pts: np.ndarray, face_idx: np.ndarray) -> np.ndarray:  # noqa: F821
    """Barycentric coordinates ``(N, 3)`` of points ``(N, 3)`` in the faces ``(N,)`` they lie on."""
    tris = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)[face_idx]]  # (N, 3, 3)
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    v0, v1, v2 = b - a, c - a, np.asarray(pts, dtype=np.float64) - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    denom = d00 * d11 - d01 * d01
    denom = np.where(np.abs(denom) < 1e-300, 1.0, denom)
    v = (d11 * d20 - d01 * d21) / denom
    w = (d00 * d21 - d01 * d20) / denom
    bary = np.stack([1 - v - w, v, w], axis=1).clip(0, 1)
    return bary / bary.sum(axis=1, keepdims=True)


def diameter(vertices_mm: np.ndarray, *, exact_up_to: int = 20_000) -> float:
    """Largest distance between two vertices ``(N, 3)``, as BOP defines an object's diameter.

    The farthest pair lies on the convex hull, so only hull vertices are compared: exact when the hull has
    at most ``exact_up_to`` vertices. Beyond that (a finely tessellated sphere has almost every vertex on
    its hull) the candidates are the extreme
    vertices along 512 directions (both ways), and the best pair among them is refined by alternating
    farthest-point searches over all vertices; the result is a lower bound, within 0.1 % on the shapes
    the tests try. Memory stays at a few hundred MB, where comparing all hull vertices at once (as
    blocks of 2,048) would need ``2048 x H`` distances.

    >>> cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 2)], float)
    >>> diameter(cube)
    3.0
    """
    from scipy.spatial import ConvexHull, QhullError

    pts = np.asarray(vertices_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError(f"vertices should be (N, 3) with N >= 2, got {pts.shape}")

    def extremes(p: np.ndarray) -> np.ndarray:
        from kppaf_core.geometry import view_sphere

        dirs = view_sphere(512)  # the extremes along -d come with those along d
        idx = []
        for start in range(0, len(dirs), 64):
            proj = dirs[start:start + 64] @ p.T  # (64, N)
            idx.append(proj.argmax(axis=1))
            idx.append(proj.argmin(axis=1))
        return np.unique(np.concatenate(idx))

    if len(pts) > 200_000:
        cand = pts[extremes(pts)]
    else:
        try:
            cand = pts[ConvexHull(pts).vertices]
        except QhullError:  # flat or degenerate
            cand = pts
    exact = len(cand) <= exact_up_to
    if not exact:
        cand = cand[extremes(cand)]
    sq = (cand * cand).sum(axis=1)
    best, pair = -1.0, (0, 0)
    for start in range(0, len(cand), 512):
        block = cand[start:start + 512]
        d2 = sq[start:start + 512, None] + sq[None, :] - 2.0 * block @ cand.T  # (b, C)
        i, j = np.unravel_index(int(np.argmax(d2)), d2.shape)
        if d2[i, j] > best:
            best, pair = float(d2[i, j]), (start + i, j)
    a, b = cand[pair[0]], cand[pair[1]]
    best = float(np.sum((a - b) ** 2))
    if not exact:
        for _ in range(8):  # a double normal: each end the farthest vertex from the other
            b = pts[int(np.argmax(((pts - a) ** 2).sum(axis=1)))]
            a = pts[int(np.argmax(((pts - b) ** 2).sum(axis=1)))]
            d = float(np.sum((a - b) ** 2))
            if d <= best + 1e-12:
                break
            best = d
    return float(np.sqrt(best))


def decimate(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-clustering decimation to at most ``max_faces`` faces, for display and outlines (never for
    picking or metrics).

    Vertices are merged per cell of a cubic grid (each becomes the mean of its cell; the cell size is found
    by bisection) and faces that collapse are dropped.

    Args:
        vertices: ``(V, 3)``; faces: ``(F, 3)`` vertex indices.

    Returns:
        ``vertices (V', 3)``, ``faces (F', 3)`` and ``inverse (V,)``, the new vertex of each old one (to carry
        per-vertex data such as colours). Unchanged (``inverse`` the identity) when ``F <= max_faces``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) <= max_faces:
        return v, f, np.arange(len(v))
    lo = v.min(axis=0)
    tris = v[f]
    area = 0.5 * float(np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum())

    def cluster(cell: float) -> tuple[np.ndarray, np.ndarray]:
        key = np.floor((v - lo) / cell).astype(np.int64)  # (V, 3)
        dims = key.max(axis=0) + 1
        flat = key[:, 0] + dims[0] * (key[:, 1] + dims[1] * key[:, 2])  # (V,) one integer per cell
        _, inverse = np.unique(flat, return_inverse=True)
        nf = inverse.reshape(-1)[f]  # (F, 3) faces in cell indices
        nf = nf[(nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])]
        _, first = np.unique(np.sort(nf, axis=1), axis=0, return_index=True)
        return inverse.reshape(-1), nf[np.sort(first)]

    # A grid of cell c gives about 2 * area / c^2 faces; start there and bisect (log scale) to the largest
    # count not above the target.
    guess = float(np.sqrt(2 * area / max_faces))
    small, large = guess / 8, guess * 8
    best = None
    cell = guess
    for _ in range(12):
        inverse, kept = cluster(cell)
        if len(kept) > max_faces:
            small = cell
        else:
            large = cell
            best = (inverse, kept)
            if len(kept) > 0.75 * max_faces:
                break
        cell = float(np.sqrt(small * large))
    if best is None:
        best = cluster(large)
    inverse, new_f = best
    n = int(inverse.max()) + 1
    counts = np.bincount(inverse, minlength=n).astype(np.float64)
    new_v = np.stack([np.bincount(inverse, weights=v[:, i], minlength=n) for i in range(3)], axis=1) / counts[:, None]
    return new_v, new_f, inverse


def bbox_centre(vertices_mm: np.ndarray) -> np.ndarray:
    """Centre of the axis-aligned bounding box, ``(3,)``; BOP model frames have their origin here."""
    pts = np.asarray(vertices_mm, dtype=np.float64)
    return (pts.min(axis=0) + pts.max(axis=0)) / 2


def bounds_info(vertices_mm: np.ndarray) -> dict[str, float]:
    """BOP ``models_info.json`` fields of a model: diameter, ``min_x/y/z`` and ``size_x/y/z``, in mm."""
    pts = np.asarray(vertices_mm, dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    info = {"diameter": diameter(pts)}
    for i, ax in enumerate("xyz"):
        info[f"min_{ax}"] = float(lo[i])
    for i, ax in enumerate("xyz"):
        info[f"size_{ax}"] = float(hi[i] - lo[i])
    return info


def surface_distance(mesh: "trimesh.Trimesh", pts_mm: np.ndarray) -> np.ndarray:  # noqa: F821
    """Unsigned distance ``(N,)`` in mm from points ``(N, 3)`` to the nearest point of the surface."""
    import trimesh

    _, dist, _ = trimesh.proximity.closest_point(mesh, np.asarray(pts_mm, dtype=np.float64).reshape(-1, 3))
    return np.asarray(dist, dtype=np.float64)


def keypoint_problems(ks: "KeypointSet", loaded: LoadedMesh, *, tol_mm: float = 1.0) -> list[str]:  # noqa: F821
    """Problems of a keypoint set against its mesh, each with its JSON path.

    Checks the mesh file's SHA-256 and declared units, that every keypoint lies within ``tol_mm`` of the
    surface, and that a keypoint's face and barycentric coordinates give back its ``xyz``.
    """
    problems = []
    if ks.mesh.sha256 is not None and ks.mesh.sha256 != loaded.sha256:
        problems.append(f"mesh.sha256: {ks.mesh.sha256[:12]}... does not match {loaded.path.name} "
                        f"({loaded.sha256[:12]}...): the mesh changed since the keypoints were placed")
    if ks.mesh.units != loaded.file_units:
        how = "detected" if loaded.detected else "given"
        problems.append(f"mesh.units: the set says {ks.mesh.units!r}, the mesh file is in {loaded.file_units!r} ({how})")
    xyz = ks.xyz()
    dist = surface_distance(loaded.mesh, xyz)
    n_faces = len(loaded.mesh.faces)
    tris = np.asarray(loaded.mesh.vertices, dtype=np.float64)[np.asarray(loaded.mesh.faces)]
    for i, kp in enumerate(ks.keypoints):
        if dist[i] > tol_mm:
            problems.append(f"keypoints[{i}].xyz: {dist[i]:.3g} mm from the surface (tolerance {tol_mm:g} mm)")
        if kp.face is not None:
            if kp.face >= n_faces:
                problems.append(f"keypoints[{i}].face: index {kp.face} out of range ({n_faces} faces)")
            else:
                p = np.asarray(kp.barycentric) @ tris[kp.face]
                off = float(np.linalg.norm(p - xyz[i]))
                if off > tol_mm:
                    problems.append(f"keypoints[{i}].barycentric: gives a point {off:.3g} mm from xyz "
                                    f"(tolerance {tol_mm:g} mm)")
    return problems


def check_textures(path: Path | str) -> None:
    """The texture checks of :func:`load_mesh` alone (an OBJ's MTL names images that exist and are
    readable; other formats pass), for a caller that loads the geometry first and the texture later.
    Raises MeshError naming the file."""
    path = Path(path)
    if path.suffix.lower() == ".obj" and path.is_file():  # a missing file is load_mesh's error
        _check_obj_textures(path)
