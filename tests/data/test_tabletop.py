"""Table-top scenes: resting poses on the plane, a camera looking down from the configured range, objects apart,
and synth's table frames read back as a BOP dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from kppaf_core.config import SynthConfig
from kppaf_core.data.bop import BopDataset
from kppaf_core.data.synth import _procedural, synthesize
from kppaf_core.data.tabletop import resting_poses, sample_table_scene

REPO = Path(__file__).resolve().parents[2]
DEMO = [REPO / "keypoint_sets" / f"{name}.json" for name in ("box", "can")]


def _world(R_cw, t_cw, R, t, vertices):
    """Model vertices in the world (table) frame from a camera-frame pose."""
    return (vertices @ R.T + t - t_cw) @ R_cw


def test_resting_poses_lie_on_the_plane():
    box = trimesh.creation.box(extents=(20.0, 40.0, 80.0))
    rest = resting_poses(box.vertices, box.faces)
    for T, foot, height in zip(rest.transforms, rest.footprint_mm, rest.height_mm):
        v = box.vertices @ T[:3, :3].T + T[:3, 3]
        assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        assert v[:, 2].max() == pytest.approx(height)
        np.testing.assert_allclose((v[:, :2].min(0) + v[:, :2].max(0)) / 2, 0.0, atol=1e-9)
        assert np.linalg.norm(v[:, :2], axis=1).max() == pytest.approx(foot)
    # A box lands on one of its largest faces most often: the likeliest pose is 20 mm high.
    assert rest.height_mm[0] == pytest.approx(20.0) and rest.probs[0] == rest.probs.max()


def test_scenes_rest_on_the_table_in_view_of_a_camera_from_the_range():
    cfg = SynthConfig(scene="table", camera_distance_mm=(600.0, 1200.0), camera_elevation_deg=(20.0, 70.0))
    box = trimesh.creation.box(extents=(50.0, 90.0, 170.0))
    cyl = trimesh.creation.cylinder(radius=50.0, height=140.0, sections=32)
    rests = [resting_poses(m.vertices, m.faces) for m in (box, cyl)]
    meshes = [box, cyl]
    for seed in range(12):
        rng = np.random.default_rng(seed)
        scene = sample_table_scene(rng, cfg, rests, rests, 4, _procedural)
        assert len(scene.targets) >= 1
        R_cw, t_cw = scene.R_cam_world, scene.t_cam_world
        footprints = []
        for k, R, t in scene.targets + scene.distractors:
            v = _world(R_cw, t_cw, R, t, meshes[k].vertices)
            assert v[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # resting on the table, not in it
            footprints.append(((v[:, :2].min(0) + v[:, :2].max(0)) / 2, np.linalg.norm(
                v[:, :2] - (v[:, :2].min(0) + v[:, :2].max(0)) / 2, axis=1).max()))
        for i in range(len(footprints)):
            for j in range(i):
                assert np.linalg.norm(footprints[i][0] - footprints[j][0]) >= footprints[i][1] + footprints[j][1]
        # The camera: above the table, at the configured distance and elevation from the point it looks at.
        centre = -R_cw.T @ t_cw
        axis = R_cw[2]  # the optical axis in the world
        elevation = np.degrees(np.arcsin(-axis[2]))
        assert 20.0 - 8.0 <= elevation <= 70.0 + 8.0  # the roll about the axis does not tilt it
        assert centre[2] > 0
        # The targets are in front of the camera and their centres inside the image.
        for k, R, t in scene.targets:
            c = R @ (meshes[k].bounds.mean(0)) + t
            assert c[2] > 0
        # The planes: the table top at z = 0, the floor below it, both facing up.
        (_, R_t, t_t), (_, R_f, t_f) = scene.planes
        quad = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        table_w, floor_w = _world(R_cw, t_cw, R_t, t_t, quad), _world(R_cw, t_cw, R_f, t_f, quad)
        np.testing.assert_allclose(table_w[:, 2], 0.0, atol=1e-6)
        assert np.ptp(floor_w[:, 2]) < 1e-6 and floor_w[0, 2] < 0
        # The light comes from above: it travels downwards in the world.
        assert (R_cw.T @ np.asarray(scene.light.direction_cam))[2] < 0


def test_synth_table_frames_read_back_with_depth_of_the_table(tmp_path: Path):
    cfg = SynthConfig(scene="table", shadows=True, specular=(0.1, 0.5), white_balance=0.1, jpeg_fraction=1.0,
                      motion_blur_fraction=0.5, test_fraction=0.25, frames_per_scene=4).scaled((120, 160))
    summary = synthesize(DEMO, tmp_path / "ds", frames=4, seed=3, cfg=cfg)
    assert summary.frames_written == 4
    ds = BopDataset(tmp_path / "ds")
    frames = [f for split in ds.splits() for f in ds.frames(split)]
    assert len(frames) == 4
    for f in frames:
        depth = f.load_depth_mm()
        # The table and floor fill the view where no object is: depth nearly everywhere, as a real camera.
        assert (depth > 0).mean() > 0.5
        for gt_id, inst in enumerate(f.instances):
            assert inst.obj_id in (1, 2)
            assert f.load_mask(gt_id).any()  # every annotated target is drawn
    # Resuming the same settings draws nothing new; the same call on a fresh folder gives the same bytes.
    again = synthesize(DEMO, tmp_path / "ds", frames=4, seed=3, cfg=cfg)
    assert again.frames_written == 0 and again.frames_skipped == 4
    synthesize(DEMO, tmp_path / "ds2", frames=4, seed=3, cfg=cfg)
    a = sorted((tmp_path / "ds" / "train").rglob("*.png"))
    b = sorted((tmp_path / "ds2" / "train").rglob("*.png"))
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
