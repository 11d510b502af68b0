"""Table-top scenes: objects resting in stable poses on a table, seen from above by a hand-held camera.

What real frames of YCB-Video, and of most robots, show: objects standing or lying on a support plane, a
camera 0.5-1.5 m away looking down at them, a floor beyond the table, shadows under the objects. This module
samples such scenes; ``kppaf_core.data.synth`` renders and writes them (``SynthConfig.scene = "table"``).

World frame: the table top is the plane ``z = 0`` (mm), ``+z`` up. Resting poses come from
``trimesh.poses.compute_stable_poses`` (the faces of the convex hull an object can rest on, with the
probability that a dropped object lands on each); they are drawn with probability ``p ** 0.5`` so that the
less likely poses (a box standing on its end, as people put them) are not rare.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from kppaf_core.config import SynthConfig
from kppaf_core.geometry import look_at, project_cam

__all__ = ["Resting", "TableScene", "resting_poses", "sample_table_scene"]

_LOG = logging.getLogger(__name__)

_FLOOR_HALF_MM = 2500.0  # the floor is a square this far out from the scene's centre; beyond it, the background


@dataclass(frozen=True, eq=False)
class Resting:
    """The stable poses of one mesh on the plane ``z = 0``.

    Attributes:
        transforms: ``(P, 4, 4)`` model -> world (mm): the mesh rests on ``z = 0``, centred on the z axis.
        probs: ``(P,)`` the probability of each pose for a dropped object (sums to about 1).
        footprint_mm: ``(P,)`` radius of the pose's shadow on the table about the z axis.
        height_mm: ``(P,)`` height of the resting mesh.
        centre_obj_mm: ``(3,)`` the mesh's bounding-box centre in its model frame.
    """

    transforms: np.ndarray
    probs: np.ndarray
    footprint_mm: np.ndarray
    height_mm: np.ndarray
    centre_obj_mm: np.ndarray


def resting_poses(vertices_mm: np.ndarray, faces: np.ndarray, max_poses: int = 12) -> Resting:
    """The stable poses of a mesh (model frame, mm), the ``max_poses`` likeliest.

    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(20.0, 40.0, 80.0))
    >>> r = resting_poses(box.vertices, box.faces)
    >>> sorted(set(np.round(r.height_mm).astype(int).tolist()))
    [20, 40, 80]
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices=np.asarray(vertices_mm, np.float64), faces=np.asarray(faces), process=False)
    try:
        transforms, probs = trimesh.poses.compute_stable_poses(mesh)
    except Exception as err:  # a degenerate hull (a flat mesh): let it lie as it is
        _LOG.debug("no stable poses (%s): the mesh rests in its model orientation", err)
        transforms, probs = np.eye(4)[None], np.ones(1)
    if len(transforms) == 0:
        transforms, probs = np.eye(4)[None], np.ones(1)
    order = np.argsort(-np.asarray(probs))[:max_poses]
    out, foot, height = [], [], []
    for T in np.asarray(transforms)[order]:
        v = mesh.vertices @ T[:3, :3].T + T[:3, 3]
        centre = (v[:, :2].min(axis=0) + v[:, :2].max(axis=0)) / 2
        T = T.copy()
        T[:2, 3] -= centre
        T[2, 3] -= v[:, 2].min()  # exactly on the plane
        v = v - np.array([centre[0], centre[1], v[:, 2].min()])
        out.append(T)
        foot.append(float(np.linalg.norm(v[:, :2], axis=1).max()))
        height.append(float(v[:, 2].max()))
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    return Resting(transforms=np.stack(out), probs=np.asarray(probs, np.float64)[order],
                   footprint_mm=np.asarray(foot), height_mm=np.asarray(height), centre_obj_mm=(lo + hi) / 2)


@dataclass(frozen=True, eq=False)
class TableScene:
    """A sampled table-top scene, in the camera frame.

    Attributes:
        targets: ``(index into the chosen targets' list, R_cam_obj, t_cam_obj_mm)`` of the targets placed.
        distractors: ``(index into the distractor list, R, t)``.
        planes: ``(RenderModel, R, t)`` of the table top and the floor (textured, rendered as they are).
        light: the ``render.Light`` (its direction in the camera frame), from above the table.
        R_cam_world, t_cam_world: the camera pose.
    """

    targets: list[tuple[int, np.ndarray, np.ndarray]]
    distractors: list[tuple[int, np.ndarray, np.ndarray]]
    planes: list[tuple[Any, np.ndarray, np.ndarray]]
    light: Any
    R_cam_world: np.ndarray
    t_cam_world: np.ndarray


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pick_pose(rng: np.random.Generator, rest: Resting) -> int:
    w = np.sqrt(np.maximum(rest.probs, 1e-9))
    return int(rng.choice(len(w), p=w / w.sum()))


def _place_on_table(rng: np.random.Generator, rests: Sequence[Resting], spread_mm: float,
                    placed: list[tuple[np.ndarray, float]], tries: int = 30) -> list[tuple[int, np.ndarray]]:
    """A world pose (4, 4) for each of ``rests`` that fits, as (position in the list, pose); objects touch
    no other (footprint circles apart)."""
    out = []
    for k, rest in enumerate(rests):
        for _ in range(tries):
            p = _pick_pose(rng, rest)
            r = float(rest.footprint_mm[p])
            rad = spread_mm * np.sqrt(rng.random())
            ang = rng.uniform(0, 2 * np.pi)
            xy = np.array([rad * np.cos(ang), rad * np.sin(ang)])
            if any(np.linalg.norm(xy - c) < r + rc + 5.0 for c, rc in placed):
                continue
            T = np.eye(4)
            Rz = _rot_z(rng.uniform(0, 2 * np.pi))
            T[:3, :3] = Rz @ rest.transforms[p][:3, :3]
            T[:3, 3] = Rz @ rest.transforms[p][:3, 3] + np.array([xy[0], xy[1], 0.0])
            placed.append((xy, r))
            out.append((k, T))
            break
    return out


def _plane(texture: np.ndarray, half_x: float, half_y: float, tile_mm: float | None) -> Any:
    """A textured rectangle on z = 0 (model frame), ``2 half_x`` by ``2 half_y`` mm; UVs span the rectangle
    once (``tile_mm`` None) or repeat every ``tile_mm``."""
    from kppaf_core.data.render import RenderModel

    v = np.array([[-half_x, -half_y, 0.0], [half_x, -half_y, 0.0], [half_x, half_y, 0.0], [-half_x, half_y, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if tile_mm is None:
        uv = (v[:, :2] + [half_x, half_y]) / [2 * half_x, 2 * half_y]
    else:
        uv = v[:, :2] / tile_mm
    return RenderModel(v, faces, uv=uv, texture_rgb=texture, wrap="repeat" if tile_mm else "clamp")


def _table_texture(rng: np.random.Generator, procedural: Callable, size: int = 256) -> np.ndarray:
    """Half of the tables are light and nearly plain (paper, laminate, a white board), half patterned."""
    import cv2

    if rng.random() < 0.5:
        hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0, 60), rng.uniform(170, 255)]]], np.uint8)
        base = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)
        grain = procedural(rng, size, size)
        amount = rng.uniform(0.0, 0.15)
        img = base * (1 - amount) + grain * amount
    else:
        img = procedural(rng, size, size)
    return np.clip(img, 0, 255).astype(np.uint8)


def sample_table_scene(rng: np.random.Generator, cfg: SynthConfig, target_rests: Sequence[Resting],
                       distractor_rests: Sequence[Resting], n_distractors: int,
                       procedural: Callable[[np.random.Generator, int, int], np.ndarray]) -> TableScene:
    """Targets (``target_rests``, in the order given) and ``n_distractors`` distractors drawn from
    ``distractor_rests`` resting on a table, a camera looking at the targets, a light from above.

    Targets that find no free place are left out (the caller sees fewer in ``TableScene.targets``); the first
    one always fits (the table is empty then). ``procedural(rng, h, w)`` makes ``(h, w, 3)`` float textures.
    """
    from kppaf_core.data import render

    spread = float(rng.uniform(120.0, 350.0))
    placed: list[tuple[np.ndarray, float]] = []
    targets_w = _place_on_table(rng, target_rests, spread, placed)
    kinds = [int(rng.integers(len(distractor_rests))) for _ in range(n_distractors)] if distractor_rests else []
    dis = _place_on_table(rng, [distractor_rests[k] for k in kinds], spread * 1.3, placed)
    distractors_w = [(kinds[j], T) for j, T in dis]

    # The camera looks at a point among the targets, from above the table.
    h, w = cfg.image_hw
    centres = np.array([T[:3, :3] @ target_rests[k].centre_obj_mm + T[:3, 3] for k, T in targets_w])
    aim = centres.mean(axis=0) + np.array([*rng.normal(0.0, 40.0, 2), 0.0])
    for _ in range(10):
        dist = float(rng.uniform(*cfg.camera_distance_mm))
        elev = np.radians(rng.uniform(*cfg.camera_elevation_deg))
        azim = rng.uniform(0, 2 * np.pi)
        pos = aim + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
        R_cw, t_cw = look_at(pos, aim)
        roll = _rot_z(rng.normal(0.0, np.radians(8.0)))
        R_cw, t_cw = roll @ R_cw, roll @ t_cw
        # Every target's centre in front of the camera and inside the image.
        cam = centres @ R_cw.T + t_cw
        if (cam[:, 2] > 50).all():
            uv = project_cam(cam, cfg.K)
            if ((uv[:, 0] > 0) & (uv[:, 0] < w - 1) & (uv[:, 1] > 0) & (uv[:, 1] < h - 1)).all():
                break

    def to_cam(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return R_cw @ T[:3, :3], R_cw @ T[:3, 3] + t_cw

    # Table top (a sheet or a table, sometimes rotated against the objects) and the floor below it.
    half_x, half_y = float(rng.uniform(300, 900)), float(rng.uniform(250, 700))
    table_T = np.eye(4)
    table_T[:3, :3] = _rot_z(rng.uniform(0, 2 * np.pi))
    table_T[:2, 3] = rng.uniform(-0.5, 0.5, 2) * np.array([half_x, half_y]) * 0.5
    drop = float(rng.uniform(2.0, 30.0)) if rng.random() < 0.5 else float(rng.uniform(500.0, 800.0))
    floor_T = np.eye(4)
    floor_T[:3, :3] = _rot_z(rng.uniform(0, 2 * np.pi))
    floor_T[:3, 3] = [*rng.uniform(-200, 200, 2), -drop]
    floor_tex = np.clip(procedural(rng, 256, 256), 0, 255).astype(np.uint8)
    planes = [
        (_plane(_table_texture(rng, procedural), half_x, half_y, None), *to_cam(table_T)),
        (_plane(floor_tex, _FLOOR_HALF_MM, _FLOOR_HALF_MM, float(rng.uniform(300, 2000))), *to_cam(floor_T)),
    ]

    # A light from above the table (the sun through a window, a ceiling lamp).
    el, az = np.radians(rng.uniform(25.0, 90.0)), rng.uniform(0, 2 * np.pi)
    travel_world = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    tint = 1.0 - rng.uniform(0, cfg.light_tint, 3)
    spec = float(rng.uniform(*cfg.specular)) if cfg.specular[1] > 0 else 0.0
    light = render.Light(direction_cam=tuple(float(x) for x in R_cw @ travel_world),
                         ambient=float(rng.uniform(*cfg.ambient)), diffuse=float(rng.uniform(*cfg.diffuse)),
                         colour=tuple(float(c) for c in tint / tint.max()), specular=spec,
                         shininess=float(np.exp(rng.uniform(np.log(4.0), np.log(200.0)))))
    return TableScene(targets=[(k, *to_cam(T)) for k, T in targets_w],
                      distractors=[(k, *to_cam(T)) for k, T in distractors_w],
                      planes=planes, light=light, R_cam_world=R_cw, t_cam_world=t_cw)
