"""Bundled demo objects: a textured box, a textured can and a vertex-coloured bowl, made procedurally.

The three objects cover the cases a keypoint tool meets: a box whose texture breaks its geometric
2-fold symmetries, a can whose label breaks its rotational symmetry, and a bowl that stays rotationally
symmetric (as YCB-V's bowl). They follow the BOP model conventions: millimetres, origin at the 3D
bounding-box centre, faces counter-clockwise seen from outside.

The meshes are built as arrays (``make_box``, ``make_can``, ``make_bowl``) and written by
``build_demo_meshes``; the files shipped under ``keypoint_sets/meshes/`` are its output and a test keeps
them in sync. Regenerate them with ``python -m kppaf_core.demo keypoint_sets/meshes``.

Everything is deterministic: textures are drawn with numpy alone (supersampled, then box-filtered) and
the writers use fixed number formats, so the same library versions give the same bytes.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

__all__ = [
    "BOX_SIZE_MM",
    "CAN_HEIGHT_MM",
    "CAN_RADIUS_MM",
    "BOWL_HEIGHT_MM",
    "BOWL_RADIUS_MM",
    "ColouredMesh",
    "TexturedMesh",
    "bowl_profile_mm",
    "build_demo_meshes",
    "demo_mesh_path",
    "demo_names",
    "make_bowl",
    "make_box",
    "make_can",
]

BOX_SIZE_MM: tuple[float, float, float] = (120.0, 80.0, 50.0)
CAN_RADIUS_MM: float = 33.0
CAN_HEIGHT_MM: float = 100.0
BOWL_RADIUS_MM: float = 80.0
BOWL_HEIGHT_MM: float = 55.0

# Mesh file of each demo object, relative to the meshes folder.
_MESH_FILES: dict[str, str] = {
    "box": "box/box.obj",
    "can": "can/can.obj",
    "bowl": "bowl/bowl.ply",
}

_ATLAS_PX = 512
_SUPERSAMPLE = 4  # texture drawn at 4x per axis, then averaged: anti-aliased edges without cv2
_BLEED_PX = 4  # texels copied beyond each UV island so that filtered lookups at seams stay in colour
_BOX_CELL_MM = 7.5  # target edge length of the box's grid triangles
_BOX_PX_PER_MM = 2.0
_CAN_SEGMENTS = 64
_CAN_SIDE_ROWS = 16
_CAN_CAP_RINGS = 3
_CAN_LABEL_PX = (_ATLAS_PX, 248)  # (width, height): the side's label fills the atlas' top rows
_CAN_CAP_PX_PER_MM = 3.4
_BOWL_SEGMENTS = 64

RGB = tuple[int, int, int]


# --------------------------------------------------------------------------------------------------
# Mesh containers


@dataclass(frozen=True)
class TexturedMesh:
    """A triangle mesh with one texture image, one UV per vertex (seams have duplicated vertices).

    vertices_mm: (V, 3) float64, faces: (F, 3) int64 counter-clockwise seen from outside,
    uv: (V, 2) float64 in [0, 1] with v pointing up (OBJ convention), texture: (H, W, 3) uint8 RGB.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray


@dataclass(frozen=True)
class ColouredMesh:
    """A triangle mesh with a colour per vertex.

    vertices_mm: (V, 3) float64, faces: (F, 3) int64 counter-clockwise seen from outside,
    colours: (V, 3) uint8 RGB.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    colours: np.ndarray


# --------------------------------------------------------------------------------------------------
# Drawing: a supersampled canvas addressed in millimetres (x right, y down)

# 5 x 7 block letters; each "#" becomes a filled cell, which also gives keypoint-friendly corners.
_GLYPHS: dict[str, tuple[str, ...]] = {
    "A": (".###.", "#...#", "#...#", "#####", "#...#", "#...#", "#...#"),
    "F": ("#####", "#....", "#....", "####.", "#....", "#....", "#...."),
    "G": (".###.", "#...#", "#....", "#.###", "#...#", "#...#", ".###."),
    "J": ("..###", "...#.", "...#.", "...#.", "...#.", "#..#.", ".##.."),
    "K": ("#...#", "#..#.", "#.#..", "##...", "#.#..", "#..#.", "#...#"),
    "P": ("####.", "#...#", "#...#", "####.", "#....", "#....", "#...."),
    "R": ("####.", "#...#", "#...#", "####.", "#.#..", "#..#.", "#...#"),
}

_Predicate = Callable[[np.ndarray, np.ndarray], np.ndarray]


class _Canvas:
    """An RGB drawing surface of ``width_mm x height_mm`` rendered to ``width_px x height_px``."""

    def __init__(
        self, width_mm: float, height_mm: float, width_px: int, height_px: int, background: RGB
    ) -> None:
        self.width_mm, self.height_mm = width_mm, height_mm
        self._sx = width_px * _SUPERSAMPLE / width_mm  # supersampled pixels per mm
        self._sy = height_px * _SUPERSAMPLE / height_mm
        self._rgb = np.empty((height_px * _SUPERSAMPLE, width_px * _SUPERSAMPLE, 3), np.uint8)
        self._rgb[:] = background

    def fill(
        self, bbox: tuple[float, float, float, float], inside: _Predicate, colour: RGB
    ) -> None:
        """Paint the pixels whose centres lie in ``bbox`` (x0, y0, x1, y1 mm) where ``inside`` holds.

        ``inside(x, y)`` gets pixel-centre coordinates in mm, x: (1, w), y: (h, 1), and returns (h, w) bool.
        """
        hs, ws = self._rgb.shape[:2]
        c0, c1 = max(math.floor(bbox[0] * self._sx), 0), min(math.ceil(bbox[2] * self._sx), ws)
        r0, r1 = max(math.floor(bbox[1] * self._sy), 0), min(math.ceil(bbox[3] * self._sy), hs)
        if c0 >= c1 or r0 >= r1:
            return
        x = ((np.arange(c0, c1) + 0.5) / self._sx)[None, :]  # (1, w)
        y = ((np.arange(r0, r1) + 0.5) / self._sy)[:, None]  # (h, 1)
        mask = np.broadcast_to(inside(x, y), (r1 - r0, c1 - c0))
        self._rgb[r0:r1, c0:c1][mask] = colour

    def rect(self, x0: float, y0: float, x1: float, y1: float, colour: RGB) -> None:
        self.fill((x0, y0, x1, y1), lambda x, y: (x >= x0) & (x < x1) & (y >= y0) & (y < y1), colour)

    def frame(self, width: float, colour: RGB) -> None:
        """A border of ``width`` mm along the canvas edges."""
        w, h = self.width_mm, self.height_mm
        self.rect(0, 0, w, width, colour)
        self.rect(0, h - width, w, h, colour)
        self.rect(0, 0, width, h, colour)
        self.rect(w - width, 0, w, h, colour)

    def disc(self, cx: float, cy: float, r: float, colour: RGB, r_in: float = 0.0) -> None:
        """A disc of radius ``r`` mm, or a ring when ``r_in > 0``."""

        def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            d2 = (x - cx) ** 2 + (y - cy) ** 2
            return (d2 < r * r) & (d2 >= r_in * r_in)

        self.fill((cx - r, cy - r, cx + r, cy + r), inside, colour)

    def polygon(self, points: Sequence[tuple[float, float]], colour: RGB) -> None:
        """A simple polygon (even-odd rule), ``points`` in mm."""
        pts = np.asarray(points, dtype=np.float64)  # (P, 2)

        def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            odd = np.zeros(np.broadcast_shapes(x.shape, y.shape), bool)
            for (xa, ya), (xb, yb) in zip(pts, np.roll(pts, -1, axis=0)):
                if ya == yb:
                    continue
                crosses = (ya > y) != (yb > y)
                x_cross = xa + (y - ya) * (xb - xa) / (yb - ya)
                odd ^= crosses & (x < x_cross)
            return odd

        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.fill((lo[0], lo[1], hi[0], hi[1]), inside, colour)

    def text(self, chars: str, x: float, y: float, height: float, colour: RGB) -> None:
        """Block letters ``height`` mm tall, top-left corner at (x, y) mm, one blank cell between."""
        cell = height / 7.0
        for k, char in enumerate(chars):
            x_char = x + 6 * cell * k
            for row, line in enumerate(_GLYPHS[char]):
                for col, bit in enumerate(line):
                    if bit == "#":
                        x0, y0 = x_char + col * cell, y + row * cell
                        self.rect(x0, y0, x0 + cell, y0 + cell, colour)

    def image(self) -> np.ndarray:
        """The canvas averaged down to its pixel size: (height_px, width_px, 3) uint8."""
        hs, ws = self._rgb.shape[:2]
        s = _SUPERSAMPLE
        blocks = self._rgb.reshape(hs // s, s, ws // s, s, 3).astype(np.uint32)  # (H, s, W, s, 3)
        total = blocks.sum(axis=(1, 3))  # (H, W, 3)
        return ((total + s * s // 2) // (s * s)).astype(np.uint8)


def _paste(atlas: np.ndarray, image: np.ndarray, x0: int, y0: int) -> None:
    """Copy ``image`` (h, w, 3) into ``atlas`` at top-left (x0, y0) px, with edge texels bled outwards."""
    b = _BLEED_PX
    padded = np.pad(image, ((b, b), (b, b), (0, 0)), mode="edge")  # (h + 2b, w + 2b, 3)
    h, w = padded.shape[:2]
    ya, xa = max(y0 - b, 0), max(x0 - b, 0)
    yb, xb = min(y0 - b + h, atlas.shape[0]), min(x0 - b + w, atlas.shape[1])
    atlas[ya:yb, xa:xb] = padded[ya - (y0 - b) : yb - (y0 - b), xa - (x0 - b) : xb - (x0 - b)]


# --------------------------------------------------------------------------------------------------
# Box


@dataclass(frozen=True)
class _BoxFace:
    """One box face: outward normal axis/sign, in-texture right and up axes, atlas position, design."""

    normal: tuple[int, int]  # (axis, sign)
    right: tuple[int, int]
    up: tuple[int, int]
    atlas_xy_px: tuple[int, int]  # top-left corner of the face's texture rectangle
    background: RGB
    paint: Callable[[_Canvas], None]


def _paint_top(c: _Canvas) -> None:  # +z, 120 x 80 mm
    c.frame(1.5, (20, 20, 20))
    c.text("K", 10, 14, 52, (20, 20, 20))
    c.disc(82, 27, 14, (220, 30, 30))
    c.polygon([(66, 70), (110, 70), (104, 46)], (30, 60, 200))
    c.fill((0, 0, 120, 80), lambda x, y: (x > 112) & (x < 118) & (((y // 6) % 2) == 0), (20, 20, 20))


def _paint_bottom(c: _Canvas) -> None:  # -z, 120 x 80 mm
    c.frame(1.5, (20, 20, 20))
    c.text("G", 12, 15, 49, (250, 250, 250))
    for k, r in enumerate((22.0, 16.0, 10.0, 4.0)):
        c.disc(84, 40, r, (250, 150, 30) if k % 2 == 0 else (250, 250, 250))
    c.rect(4, 4, 14, 12, (40, 200, 90))


def _paint_back(c: _Canvas) -> None:  # +y, 120 x 50 mm
    c.frame(1.5, (20, 20, 20))
    c.text("P", 8, 7.5, 35, (255, 220, 40))
    c.rect(40, 8, 112, 24, (250, 250, 250))
    c.fill((40, 8, 112, 24), lambda x, y: (((x // 4) + (y // 4)) % 2) == 0, (20, 20, 20))
    c.rect(40, 32, 112, 41, (220, 30, 30))
    c.disc(104, 36.5, 3, (250, 250, 250))


def _paint_front(c: _Canvas) -> None:  # -y, 120 x 50 mm
    c.frame(1.5, (20, 20, 20))
    c.text("R", 8, 7.5, 35, (20, 20, 20))
    c.fill((40, 8, 112, 42), lambda x, y: ((x + y) % 8) < 4, (20, 20, 20))
    c.disc(98, 25, 9, (250, 250, 250))
    c.disc(98, 25, 4, (30, 60, 200))


def _paint_right(c: _Canvas) -> None:  # +x, 80 x 50 mm
    c.frame(1.5, (20, 20, 20))
    c.text("F", 6, 7.5, 35, (250, 250, 250))
    for i in range(3):
        for j in range(3):
            colour = (255, 220, 40) if (i, j) == (2, 0) else (250, 250, 250)
            c.disc(44 + 12 * i, 13 + 12 * j, 3.5, colour)


def _paint_left(c: _Canvas) -> None:  # -x, 80 x 50 mm
    c.frame(1.5, (20, 20, 20))
    c.text("J", 6, 7.5, 35, (20, 20, 20))
    c.fill((38, 6, 74, 30), lambda x, y: ((y // 4) % 2) == 0, (250, 250, 250))
    c.polygon([(74, 44), (74, 32), (50, 44)], (20, 20, 20))


# Each face's right x up equals its outward normal, so its texture reads unmirrored from outside;
# the side faces have +z up.
_BOX_FACES: tuple[_BoxFace, ...] = (
    _BoxFace((2, +1), (0, +1), (1, +1), (8, 8), (250, 210, 40), _paint_top),
    _BoxFace((2, -1), (0, +1), (1, -1), (264, 8), (110, 40, 150), _paint_bottom),
    _BoxFace((1, +1), (0, -1), (2, +1), (8, 176), (30, 90, 210), _paint_back),
    _BoxFace((1, -1), (0, +1), (2, +1), (264, 176), (245, 130, 20), _paint_front),
    _BoxFace((0, +1), (1, +1), (2, +1), (8, 284), (215, 35, 45), _paint_right),
    _BoxFace((0, -1), (1, -1), (2, +1), (184, 284), (40, 170, 80), _paint_left),
)


def _symmetric_grid(length: float, cells: int) -> np.ndarray:
    """(cells + 1,) ascending coordinates from -length/2 to length/2 with grid[i] == -grid[-1 - i] exactly.

    Exact antisymmetry makes an edge shared by two faces get bit-identical vertices whichever way
    each face walks along it, so the written mesh closes up.
    """
    g = np.linspace(-0.5 * length, 0.5 * length, cells + 1)
    return (g - g[::-1]) / 2.0


def make_box() -> TexturedMesh:
    """The demo box: ``BOX_SIZE_MM`` (x, y, z), a grid of ~7.5 mm cells on each face, a 512 px atlas.

    Every face has its own colour, a block letter (K top, G bottom, P +y, R -y, F +x, J -x) and a pattern,
    none of them invariant under a half turn, so no rotation of the box maps its texture onto itself.
    """
    size = np.asarray(BOX_SIZE_MM)
    cells = [max(math.ceil(length / _BOX_CELL_MM), 1) for length in BOX_SIZE_MM]
    grids = [_symmetric_grid(length, n) for length, n in zip(BOX_SIZE_MM, cells)]
    atlas = np.empty((_ATLAS_PX, _ATLAS_PX, 3), np.uint8)
    atlas[:] = (128, 128, 128)
    vertices, uvs, faces = [], [], []
    n_vertices = 0
    for face in _BOX_FACES:
        (na, ns), (ra, rs), (ua, us) = face.normal, face.right, face.up
        axes = np.eye(3)
        assert np.allclose(np.cross(rs * axes[ra], us * axes[ua]), ns * axes[na])
        w_mm, h_mm = size[ra], size[ua]
        s_mm = grids[ra] + w_mm / 2  # (I,) distance from the texture's left edge
        t_mm = grids[ua] + h_mm / 2  # (J,) distance from the texture's bottom edge
        n_i, n_j = len(s_mm), len(t_mm)
        v = np.empty((n_j, n_i, 3))
        v[..., na] = ns * size[na] / 2
        v[..., ra] = rs * grids[ra][None, :]  # exact: a negated grid is the same grid reversed
        v[..., ua] = us * grids[ua][:, None]
        x0, y0 = face.atlas_xy_px
        x_px = x0 + s_mm * _BOX_PX_PER_MM  # (I,)
        y_px = y0 + (h_mm - t_mm) * _BOX_PX_PER_MM  # (J,)
        uv = np.empty((n_j, n_i, 2))
        uv[..., 0] = (x_px / _ATLAS_PX)[None, :]
        uv[..., 1] = (1.0 - y_px / _ATLAS_PX)[:, None]
        vertices.append(v.reshape(-1, 3))
        uvs.append(uv.reshape(-1, 2))
        faces.append(n_vertices + _grid_faces(n_i, n_j))
        n_vertices += n_i * n_j

        canvas = _Canvas(
            w_mm, h_mm, round(w_mm * _BOX_PX_PER_MM), round(h_mm * _BOX_PX_PER_MM), face.background
        )
        face.paint(canvas)
        _paste(atlas, canvas.image(), x0, y0)
    return TexturedMesh(
        vertices_mm=np.concatenate(vertices),
        faces=np.concatenate(faces),
        uv=np.concatenate(uvs),
        texture=atlas,
    )


def _grid_faces(n_i: int, n_j: int, wrap_i: bool = False) -> np.ndarray:
    """(2 (n_i - 1) (n_j - 1), 3) triangles of a grid of vertices ``j * n_i + i``.

    Counter-clockwise when i runs right and j runs up; with ``wrap_i`` the last column joins the first
    (2 n_i (n_j - 1) triangles).
    """
    i = np.arange(n_i if wrap_i else n_i - 1)
    j = np.arange(n_j - 1)
    i0, j0 = np.meshgrid(i, j)  # (n_j - 1, columns)
    i1 = (i0 + 1) % n_i
    a, b = j0 * n_i + i0, j0 * n_i + i1
    c, d = (j0 + 1) * n_i + i1, (j0 + 1) * n_i + i0
    tris = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2)  # (rows, cols, 2, 3)
    return tris.reshape(-1, 3).astype(np.int64)


# --------------------------------------------------------------------------------------------------
# Can


def _can_angles() -> np.ndarray:
    """(_CAN_SEGMENTS,) angles in radians; the x and y extremes fall on exact multiples of pi/2."""
    return 2.0 * np.pi * np.arange(_CAN_SEGMENTS) / _CAN_SEGMENTS


def _paint_label(c: _Canvas) -> None:
    """The can's label, x around the can from angle 0 (the +x side) counter-clockwise, y down from the top."""
    circ = c.width_mm
    rim = (165, 165, 172)
    c.rect(0, 0, circ, 4, rim)
    c.rect(0, 96, circ, 100, rim)
    c.rect(0, 88, circ, 90, (30, 140, 70))
    # Logo panel on one side: red with white block letters and a yellow triangle.
    c.rect(8, 14, 112, 84, (200, 20, 40))
    c.text("KPPAF", 23, 24, 18, (250, 250, 250))
    c.polygon([(46, 76), (74, 76), (60, 52)], (255, 215, 0))
    # A blue slanted stripe.
    c.polygon([(122, 84), (134, 84), (150, 14), (138, 14)], (30, 70, 200))
    # A barcode: bar widths in 0.75 mm units, alternating black and white.
    x = 160.0
    c.rect(156, 26, 203.5, 70, (250, 250, 250))
    for k, width in enumerate("21131221411231132131231131141212"):
        x_end = x + 0.75 * int(width)
        if k % 2 == 0:
            c.rect(x, 30, x_end, 60, (15, 15, 15))
        x = x_end
    c.rect(160, 62, 168, 66, (15, 15, 15))


def _paint_cap(c: _Canvas) -> None:
    """A plain metallic cap, drawn centred on its square."""
    cx, cy = c.width_mm / 2, c.height_mm / 2
    c.disc(cx, cy, CAN_RADIUS_MM + 2.0, (150, 150, 158), r_in=CAN_RADIUS_MM - 3.0)


def make_can() -> TexturedMesh:
    """The demo can: a closed cylinder of ``CAN_RADIUS_MM`` and ``CAN_HEIGHT_MM``, axis z, 64 segments.

    The side carries a label (a red "KPPAF" panel, a blue slanted stripe, a barcode) that breaks the
    rotational symmetry; the caps are plain grey, mapped flat onto two squares below the label in the atlas.
    """
    r, h, n = CAN_RADIUS_MM, CAN_HEIGHT_MM, _CAN_SEGMENTS
    theta = _can_angles()
    cos, sin = np.cos(theta), np.sin(theta)
    label_w_px, label_h_px = _CAN_LABEL_PX

    # Side: n + 1 columns (the last repeats the first with u = 1), rows bottom to top.
    z = np.linspace(-h / 2, h / 2, _CAN_SIDE_ROWS + 1)
    cos_seam, sin_seam = np.append(cos, cos[0]), np.append(sin, sin[0])
    side_v = np.stack(
        np.broadcast_arrays(r * cos_seam[None, :], r * sin_seam[None, :], z[:, None]), -1
    ).reshape(-1, 3)  # (rows * (n + 1), 3)
    y_px = (h / 2 - z) / h * label_h_px
    side_uv = np.stack(
        np.broadcast_arrays((np.arange(n + 1) / n)[None, :], (1.0 - y_px / _ATLAS_PX)[:, None]), -1
    ).reshape(-1, 2)
    parts_v, parts_uv, parts_f = [side_v], [side_uv], [_grid_faces(n + 1, len(z))]
    n_vertices = len(side_v)

    # Caps: a centre vertex and rings of n vertices; texture "up" is +y on the top, -y on the bottom.
    ring_r = r * np.arange(1, _CAN_CAP_RINGS + 1) / _CAN_CAP_RINGS  # (R,)
    cap_half_px = (_ATLAS_PX // 2 - 2 * _BLEED_PX) // 2
    for z_cap, up, centre_px in ((h / 2, 1.0, (128, 384)), (-h / 2, -1.0, (384, 384))):
        x = np.concatenate([[0.0], (ring_r[:, None] * cos[None, :]).ravel()])
        y = np.concatenate([[0.0], (ring_r[:, None] * sin[None, :]).ravel()])
        v = np.stack([x, y, np.full_like(x, z_cap)], -1)  # (1 + R n, 3)
        uv = np.stack(
            [
                (centre_px[0] + x * _CAN_CAP_PX_PER_MM) / _ATLAS_PX,
                1.0 - (centre_px[1] - up * y * _CAN_CAP_PX_PER_MM) / _ATLAS_PX,
            ],
            -1,
        )
        f = _cap_faces(_CAN_CAP_RINGS, n)
        if up < 0:
            f = f[:, ::-1]
        parts_v.append(v)
        parts_uv.append(uv)
        parts_f.append(n_vertices + f)
        n_vertices += len(v)

    atlas = np.empty((_ATLAS_PX, _ATLAS_PX, 3), np.uint8)
    atlas[:] = (165, 165, 172)
    label = _Canvas(2 * np.pi * r, h, label_w_px, label_h_px, (245, 244, 236))
    _paint_label(label)
    label_img = label.image()
    atlas[:label_h_px] = label_img
    atlas[label_h_px : label_h_px + _BLEED_PX] = label_img[-1]
    side_px = 2 * cap_half_px
    for centre_px in ((128, 384), (384, 384)):
        cap = _Canvas(
            side_px / _CAN_CAP_PX_PER_MM, side_px / _CAN_CAP_PX_PER_MM, side_px, side_px,
            (178, 178, 186),
        )
        _paint_cap(cap)
        _paste(atlas, cap.image(), centre_px[0] - cap_half_px, centre_px[1] - cap_half_px)
    return TexturedMesh(
        vertices_mm=np.concatenate(parts_v),
        faces=np.concatenate(parts_f),
        uv=np.concatenate(parts_uv),
        texture=atlas,
    )


def _cap_faces(rings: int, n: int) -> np.ndarray:
    """(n (2 rings - 1), 3) triangles of a disc: vertex 0 the centre, ring k (1-based) at 1 + (k-1) n + j.

    Counter-clockwise seen from +z when the ring vertices run counter-clockwise.
    """
    j = np.arange(n)
    fan = np.stack([np.zeros(n, np.int64), 1 + j, 1 + (j + 1) % n], -1)  # (n, 3)
    parts = [fan]
    for k in range(1, rings):
        inner, outer = 1 + (k - 1) * n, 1 + k * n
        a, b = inner + j, outer + j
        c, d = outer + (j + 1) % n, inner + (j + 1) % n
        parts.append(np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], 1).reshape(-1, 3))
    return np.concatenate(parts).astype(np.int64)


# --------------------------------------------------------------------------------------------------
# Bowl


def _with_edges(uniform: np.ndarray, edges: np.ndarray, scale_mm: float) -> np.ndarray:
    """Curve parameters: ``uniform`` (monotonic, its ends kept) merged with ``edges``, in the same order.

    Interior uniform parameters closer than 1 mm (parameter step x ``scale_mm``) to an edge are dropped so
    that no ring sits a hair's breadth from another.
    """
    near = np.abs(uniform[:, None] - edges[None, :]).min(axis=1) * scale_mm < 1.0  # (U,)
    near[[0, -1]] = False
    merged = np.sort(np.concatenate([uniform[~near], edges]))
    return merged if uniform[-1] > uniform[0] else merged[::-1]


def _bowl_profile() -> tuple[np.ndarray, np.ndarray]:
    """The bowl's profile with z from 0 (the foot) up, and a colour for each point.

    Returns (P, 2) (r, z) mm from the outer pole (r = 0 under the bowl) along the underside, up the outer
    wall, over the rounded rim and down the inner wall to the inner pole; and (P, 3) uint8 colours.
    """
    rim_z, rim_half = BOWL_HEIGHT_MM - 2.0, 2.0  # rim: a half circle of radius 2 mm, 4 mm thick wall
    pts: list[tuple[float, float]] = []
    colours: list[RGB] = []
    clay, rim_brown, cream = (196, 150, 110), (110, 60, 35), (242, 232, 208)

    def glaze(z: float) -> RGB:
        if 36.0 <= z <= 44.0:
            return (240, 238, 230)
        t = z / rim_z
        lo, hi = np.array([20.0, 45.0, 110.0]), np.array([70.0, 125.0, 200.0])
        rgb = np.round(lo + t * (hi - lo)).astype(int)
        return (int(rgb[0]), int(rgb[1]), int(rgb[2]))

    # Recessed base at z = 2 and a foot ring at z = 0 between r = 38 and 44.
    for r in (0.0, 12.0, 24.0, 36.0):
        pts.append((r, 2.0))
        colours.append(clay)
    for r in (38.0, 41.0, 44.0):
        pts.append((r, 0.0))
        colours.append(clay)
    # Outer wall: a quarter ellipse from (46, 2) to (80, rim_z), vertical at the top; extra rings 1 mm
    # apart at the white band's edges keep them sharp (vertex colours blend across a triangle).
    a_out, b_out = BOWL_RADIUS_MM - 46.0, rim_z - 2.0
    band_edges = np.arccos((rim_z - np.array([35.5, 36.5, 43.5, 44.5])) / b_out)
    for th in _with_edges(np.linspace(0.0, np.pi / 2, 19), band_edges, b_out):
        p = (46.0 + a_out * np.sin(th), rim_z - b_out * np.cos(th))
        pts.append(p)
        colours.append(glaze(p[1]))
    # Rim: half circle over the top, from the outer wall to the inner wall.
    rim_r = BOWL_RADIUS_MM - rim_half
    for al in np.linspace(0.0, np.pi, 7)[1:]:
        pts.append((rim_r + rim_half * np.cos(al), rim_z + rim_half * np.sin(al)))
        colours.append(rim_brown)
    # Inner wall: a quarter ellipse from (76, rim_z) down to the inner bottom (0, 6), flat at the pole,
    # with sharp edges for a blue ring between r = 16 and 26 mm. Rings closer than 8 mm to the axis are
    # skipped: they would only add slivers.
    a_in, b_in = rim_r - rim_half, rim_z - 6.0
    ring_edges = np.arcsin(np.array([26.5, 25.5, 16.5, 15.5]) / a_in)
    for ph in _with_edges(np.linspace(np.pi / 2, 0.0, 27)[1:], ring_edges, a_in):
        p = (a_in * np.sin(ph), rim_z - b_in * np.cos(ph))
        if 0.0 < p[0] < 8.0:
            continue
        pts.append((float(p[0]), float(p[1])))
        on_ring = 16.0 <= p[0] <= 26.0 or p[0] == 0.0
        colours.append((40, 80, 160) if on_ring else cream)
    profile = np.asarray(pts, dtype=np.float64)
    profile[0, 0] = profile[-1, 0] = 0.0
    return profile, np.asarray(colours, dtype=np.uint8)


def bowl_profile_mm() -> np.ndarray:
    """(P, 2) the bowl's (r, z) profile in mm, z centred as in the mesh; revolving it about z gives the bowl.

    Points run from the outer pole over the rim to the inner pole; the polygon closes along the axis.
    """
    profile, _ = _bowl_profile()
    return profile - np.array([0.0, BOWL_HEIGHT_MM / 2])


def make_bowl() -> ColouredMesh:
    """The demo bowl: the profile of ``bowl_profile_mm`` revolved in 64 segments, watertight.

    The colour depends only on the position along the profile (clay foot, blue glaze with a white band
    outside, brown rim, cream inside with a blue ring), so the bowl stays rotationally symmetric.
    """
    profile, profile_colours = _bowl_profile()
    profile[:, 1] -= BOWL_HEIGHT_MM / 2
    n = _BOWL_SEGMENTS
    theta = 2.0 * np.pi * np.arange(n) / n
    rings, ring_colours = profile[1:-1], profile_colours[1:-1]  # (P - 2, 2): the poles are single vertices
    n_rings = len(rings)
    ring_v = np.stack(
        np.broadcast_arrays(
            rings[:, :1] * np.cos(theta)[None, :],
            rings[:, :1] * np.sin(theta)[None, :],
            rings[:, 1:],
        ),
        -1,
    ).reshape(-1, 3)  # (n_rings * n, 3), ring k at k * n + j
    vertices = np.concatenate([[[0.0, 0.0, profile[0, 1]]], ring_v + 0.0, [[0.0, 0.0, profile[-1, 1]]]])
    colours = np.concatenate(
        [profile_colours[:1], np.repeat(ring_colours, n, axis=0), profile_colours[-1:]]
    )
    # Walking the profile outwards then around +z: (k, j), (k, j+1), (k+1, j+1) faces away from the solid.
    # _grid_faces builds (a, b, c) with b one step along i (around) and c one ring on, which is that order.
    bands = 1 + _grid_faces(n, n_rings, wrap_i=True)
    j = np.arange(n)
    first, last, top = 1 + j, 1 + (n_rings - 1) * n + j, 1 + n_rings * n
    start_fan = np.stack([np.zeros(n, np.int64), first[(j + 1) % n], first], -1)
    end_fan = np.stack([np.full(n, top), last, last[(j + 1) % n]], -1)
    faces = np.concatenate([start_fan, bands, end_fan]).astype(np.int64)
    return ColouredMesh(vertices_mm=vertices, faces=faces, colours=colours)


# --------------------------------------------------------------------------------------------------
# Writers


def _numbers(values: np.ndarray, decimals: int) -> list[str]:
    """Rows of ``values`` (N, C) as space-separated decimals without trailing zeros; -0 written as 0."""
    rounded = np.round(np.asarray(values, dtype=np.float64), decimals) + 0.0
    fmt = f"{{:.{decimals}f}}"

    def one(x: float) -> str:
        s = fmt.format(x).rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s

    return [" ".join(one(x) for x in row) for row in rounded.tolist()]


def _write_obj(folder: Path, name: str, mesh: TexturedMesh) -> Path:
    """Write ``name.obj``, ``name.mtl`` and ``name_texture.png`` into ``folder``; return the OBJ path."""
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    texture_name, mtl_name, material = f"{name}_texture.png", f"{name}.mtl", f"{name}_material"
    header = (
        f"# kppaf demo object '{name}': millimetres, origin at the bounding-box centre.\n"
        "# Generated by kppaf_core.demo; regenerate with `python -m kppaf_core.demo OUT_DIR`.\n"
    )
    mtl = (
        header
        + f"newmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nNs 10\nd 1\nillum 1\nmap_Kd {texture_name}\n"
    )
    (folder / mtl_name).write_bytes(mtl.encode("ascii"))
    lines = [header.rstrip("\n"), f"mtllib {mtl_name}", f"o {name}"]
    lines += ["v " + s for s in _numbers(mesh.vertices_mm, 4)]
    lines += ["vt " + s for s in _numbers(mesh.uv, 6)]
    lines.append(f"usemtl {material}")
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in (mesh.faces + 1).tolist()]
    obj_path = folder / f"{name}.obj"
    obj_path.write_bytes(("\n".join(lines) + "\n").encode("ascii"))
    Image.fromarray(mesh.texture).save(folder / texture_name, format="PNG", compress_level=9)
    return obj_path


def _write_ply(path: Path, name: str, mesh: ColouredMesh) -> Path:
    """Write a binary little-endian PLY with float x, y, z and uchar red, green, blue, as BOP models."""
    path.parent.mkdir(parents=True, exist_ok=True)
    n_v, n_f = len(mesh.vertices_mm), len(mesh.faces)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment kppaf demo object '{name}': millimetres, origin at the bounding-box centre\n"
        "comment generated by kppaf_core.demo\n"
        f"element vertex {n_v}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {n_f}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    vertex = np.empty(n_v, dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)])
    vertex["xyz"] = np.round(mesh.vertices_mm, 4) + 0.0
    vertex["rgb"] = mesh.colours
    face = np.empty(n_f, dtype=[("n", "u1"), ("idx", "<i4", 3)])
    face["n"] = 3
    face["idx"] = mesh.faces
    path.write_bytes(header.encode("ascii") + vertex.tobytes() + face.tobytes())
    return path


# --------------------------------------------------------------------------------------------------
# Public entry points


def demo_names() -> tuple[str, ...]:
    """Names of the bundled demo objects.

    >>> demo_names()
    ('box', 'can', 'bowl')
    """
    return tuple(_MESH_FILES)


def _default_root() -> Path:
    return Path(__file__).resolve().parents[1] / "keypoint_sets"


def demo_mesh_path(name: str, root: Path | None = None) -> Path:
    """Path of the shipped mesh of demo object ``name`` under ``root/meshes/``.

    ``root`` defaults to the repository's ``keypoint_sets/`` folder. Raises ``ValueError`` for an unknown
    name and ``FileNotFoundError`` if the file has not been generated.

    >>> demo_mesh_path("bowl").name
    'bowl.ply'
    """
    if name not in _MESH_FILES:
        raise ValueError(f"unknown demo object {name!r}; expected one of {', '.join(demo_names())}")
    path = (Path(root) if root is not None else _default_root()) / "meshes" / _MESH_FILES[name]
    if not path.is_file():
        raise FileNotFoundError(
            f"demo mesh {path} is missing; regenerate it with `python -m kppaf_core.demo {path.parents[1]}`"
        )
    return path


def build_demo_meshes(out_dir: Path) -> dict[str, Path]:
    """Write the demo objects into ``out_dir`` and return name -> mesh file.

    Files: ``box/box.obj|.mtl``, ``box/box_texture.png``, the same for ``can``, and ``bowl/bowl.ply``.
    """
    out_dir = Path(out_dir)
    paths = {
        "box": _write_obj(out_dir / "box", "box", make_box()),
        "can": _write_obj(out_dir / "can", "can", make_can()),
        "bowl": _write_ply(out_dir / _MESH_FILES["bowl"], "bowl", make_bowl()),
    }
    for name, path in paths.items():
        logger.info("wrote demo object %s to %s", name, path)
    return paths


# Demo keypoint sets: obj_id, how the keypoints are placed, and the symmetries the object really has
# (texture included: the box's and the can's textures break their geometric symmetries; the bowl's colours
# depend only on height and radius, so it keeps its continuous symmetry about z).
DEMO_OBJ_IDS = {"box": 1, "can": 2, "bowl": 3}


def demo_keypoint_set(name: str, root: Path | None = None) -> "KeypointSet":  # noqa: F821
    """The shipped keypoint set of a demo object, built from its shipped mesh.

    - box: the 8 corners, placed by hand (the paper found hand-placed keypoints on distinctive corners
      better than FPS), with the box's 12 edges as the PAF graph (top and bottom rectangles, verticals).
    - can: 8 FPS keypoints (seed 0) with the default ring graph; no symmetry (the label breaks it).
    - bowl: 8 FPS keypoints (seed 0) with the default ring graph and a continuous symmetry about z.
    """
    from kppaf_core import keypoint_set as kps
    from kppaf_core.fps import fps_keypoint_set
    from kppaf_core.mesh import barycentric, load_mesh

    root = Path(root) if root is not None else _default_root()
    mesh_path = demo_mesh_path(name, root)
    loaded = load_mesh(mesh_path, "mm")
    mesh_file = mesh_path.relative_to(root).as_posix()
    if name == "box":
        import trimesh

        hx, hy, hz = BOX_SIZE_MM[0] / 2, BOX_SIZE_MM[1] / 2, BOX_SIZE_MM[2] / 2
        # Bottom rectangle then top rectangle, counter-clockwise seen from +z.
        ring = [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]
        xyz = np.array([[x, y, z] for z in (-hz, hz) for x, y in ring], dtype=np.float64)
        _, _, faces = trimesh.proximity.closest_point(loaded.mesh, xyz)
        bary = barycentric(loaded.mesh, xyz, faces)
        sign = lambda v: "+" if v > 0 else "-"  # noqa: E731
        names = [f"{'top' if z > 0 else 'bottom'}_{sign(x)}x{sign(y)}y" for x, y, z in xyz]
        edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
        stamp = kps.now()
        return kps.KeypointSet(
            object=kps.ObjectInfo(name="demo_box", obj_id=DEMO_OBJ_IDS[name]),
            mesh=kps.MeshRef(file=mesh_file, sha256=loaded.sha256, units="mm"),
            keypoints=[kps.Keypoint(name=names[i], xyz=tuple(map(float, xyz[i])), face=int(faces[i]),
                                    barycentric=tuple(map(float, bary[i]))) for i in range(8)],
            edges=edges,
            provenance=kps.Provenance(method="manual", created=stamp, modified=stamp),
        )
    ks = fps_keypoint_set(loaded, 8, seed=0, name=f"demo_{name}", obj_id=DEMO_OBJ_IDS[name], mesh_file=mesh_file)
    if name == "bowl":
        sym = kps.ContinuousSymmetry(axis=(0.0, 0.0, 1.0), offset=(0.0, 0.0, 0.0))
        ks = ks.replace(symmetries_continuous=[sym.model_dump(mode="json")],
                        edges=kps.ring_edges(ks.xyz(), np.array([0.0, 0.0, 1.0])))
    return ks


def write_demo_keypoint_sets(root: Path | None = None) -> dict[str, Path]:
    """Write ``<root>/<name>.json`` for every demo object (previous versions kept as ``.bak``)."""
    from kppaf_core import keypoint_set as kps

    root = Path(root) if root is not None else _default_root()
    return {name: kps.save(demo_keypoint_set(name, root), root / f"{name}.json") for name in demo_names()}


def _main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m kppaf_core.demo", description="Write kppaf's demo meshes (box, can, bowl)."
    )
    parser.add_argument(
        "out_dir", type=Path, nargs="?", default=_default_root() / "meshes",
        help="output folder (default: the repository's keypoint_sets/meshes)",
    )
    parser.add_argument("--keypoint-sets", action="store_true",
                        help="also write the demo keypoint sets into the folder above OUT_DIR")
    args = parser.parse_args(argv)
    for name, path in build_demo_meshes(args.out_dir).items():
        print(f"{name}: {path}")
    if args.keypoint_sets:
        for name, path in write_demo_keypoint_sets(args.out_dir.parent).items():
            print(f"{name} keypoint set: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())


# --------------------------------------------------------------------------------------------------
# The demo run: a held-out synthetic test set, the shipped models, the table and overlay images.

DEMO_TEST_SEED = 1000  # the shipped models were trained on seed 0: these frames were never seen
DEMO_TEST_FRAMES = 36
DEMO_MIN_VISIB = 0.1
"""The demo scores the instances at least this visible: BOP 2019's rule for test targets (the synthetic sets'
test_targets_bop19.json follow it); less visible ones are neither scored nor matched."""


def demo_model_path(name: str, root: Path | None = None) -> Path:
    """The shipped demo model (a kppaf checkpoint) of a demo object."""
    if name not in _MESH_FILES:
        raise ValueError(f"unknown demo object {name!r}; expected one of {', '.join(demo_names())}")
    return (Path(root) if root is not None else _default_root()) / "demo_models" / f"{name}.pt"


def demo_synth_config() -> "SynthConfig":  # noqa: F821
    """The synthetic-data settings of the demo's test set (the defaults; its seed keeps it held out)."""
    from kppaf_core.synth import SynthConfig

    return SynthConfig()


def build_demo_test_set(out_dir: Path, *, frames: int = DEMO_TEST_FRAMES, progress: bool = False):
    """Render (or complete) the demo's held-out test set: all three demo objects, seed ``DEMO_TEST_SEED``
    (the demo models were trained on seed 0), ``frames`` frames over its train and test splits."""
    from kppaf_core.synth import synthesize

    root = _default_root()
    sets = [root / f"{name}.json" for name in demo_names()]
    return synthesize(sets, out_dir, frames=frames, seed=DEMO_TEST_SEED, cfg=demo_synth_config(), progress=progress)


def run_demo(out_dir: Path, *, frames: int = DEMO_TEST_FRAMES, overlays: int = 8, device: str = "cpu",
             progress: bool = False, min_visib: float = DEMO_MIN_VISIB) -> dict:
    """Build the test set if absent, evaluate every shipped demo model on it and write overlay images.

    Scores the instances at least ``min_visib`` visible (``evaluate.score_frame``).

    Returns ``{"table": {obj_id: {ADD, ADD-S, 2D, n}}, "names": {obj_id: name}, "overlays": [paths],
    "dataset": path, "left_out": {obj_id: annotated instances less visible than min_visib}}``.
    """
    import cv2

    from kppaf_core import checkpoint as ckpt
    from kppaf_core.bop import BopDataset
    from kppaf_core.evaluate import evaluate_frames
    from kppaf_core.mesh import load_mesh
    from kppaf_core.overlay import prediction_overlay
    from kppaf_core.predict import Predictor

    out_dir = Path(out_dir)
    dataset_dir = out_dir / "dataset"
    build_demo_test_set(dataset_dir, frames=frames, progress=progress)
    ds = BopDataset(dataset_dir)
    # Every frame of this dataset is held out (a seed the demo models never saw): both of its splits count.
    all_frames = [f for split in ds.splits() for f in ds.frames(split)]
    table, names, written, left_out = {}, {}, [], {}
    overlay_dir = out_dir / "overlays"
    overlay_dir.mkdir(parents=True, exist_ok=True)
    for name in demo_names():
        path = demo_model_path(name)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the shipped demo model is missing (see the README for how it is made)")
        predictor = Predictor.from_checkpoint(path, device=device)
        obj = predictor.objects[0]
        names[obj.obj_id] = ckpt.load(path).keypoint_sets[0].object.name
        frames_obj = [f for f in all_frames if any(i.obj_id == obj.obj_id for i in f.instances)]
        result = evaluate_frames(predictor, frames_obj, ds, min_visib=min_visib)
        table[obj.obj_id] = result.table()[str(obj.obj_id)]
        annotated = sum(i.obj_id == obj.obj_id for f in frames_obj for i in f.instances)
        left_out[obj.obj_id] = annotated - len(result.scores)
        vertices = {obj.obj_id: load_mesh(ds.model_path(obj.obj_id), "mm").vertices_mm}
        for frame in frames_obj[:overlays]:
            rgb = frame.load_rgb()
            hm, pf, A, _ = predictor.network(rgb)
            pred = predictor(rgb, frame.K)
            img = prediction_overlay(rgb, frame.K, pred.instances, predictor.objects, heatmaps=hm, A_in_img=A,
                                     ground_truth=[g for g in frame.instances if g.obj_id == obj.obj_id],
                                     vertices_mm=vertices)
            p = overlay_dir / f"{name}_{frame.scene_id:06d}_{frame.im_id:06d}.png"
            cv2.imwrite(str(p), img[:, :, ::-1])
            written.append(p)
    return {"table": table, "names": names, "overlays": written, "dataset": dataset_dir, "left_out": left_out}
