"""Synthetic BOP datasets: read back by the project's reader, annotations agreeing with the images, determinism,
resuming and refusals. Tiny frames (160 x 120, YCB-V's camera scaled) of the shipped demo objects."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.data import render
from kppaf_core.data.bop import BopDataset
from kppaf_core.objects.mesh import bounds_info, load_mesh
from kppaf_core.config import SynthConfig
from kppaf_core.data.synth import SynthError, frame_location, synthesize

REPO = Path(__file__).resolve().parents[2]
DEMO = [REPO / "keypoint_sets" / f"{name}.json" for name in ("box", "can", "bowl")]
HW = (120, 160)
FRAMES = 8
CFG = SynthConfig(test_fraction=0.25, frames_per_scene=3, repeat_fraction=0.5, distractors_per_frame=(1, 3),
                  save_every=2).scaled(HW)


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("synth") / "ds"
    summary = synthesize(DEMO, out, frames=FRAMES, seed=0, cfg=CFG)
    return out, summary


def _frames(root: Path) -> list:
    ds = BopDataset(root)
    return [f for split in ds.splits() for f in ds.frames(split)]


def test_layout_and_summary(dataset: tuple[Path, object]) -> None:
    out, summary = dataset
    ds = BopDataset(out)
    assert ds.splits() == ["test", "train"]
    n_test = sum(frame_location(i, CFG)[0] == "test" for i in range(FRAMES))
    assert n_test == 2
    assert summary.frames_written == FRAMES and summary.frames_skipped == 0
    assert dict(summary.frames_per_split) == {"train": FRAMES - n_test, "test": n_test}
    assert len(list(ds.frames("test"))) == n_test and len(list(ds.frames("train"))) == FRAMES - n_test
    assert ds.scene_ids("train") == [0, 1]  # 6 train frames, 3 per scene
    counts: dict[int, int] = {}
    for frame in _frames(out):
        for inst in frame.instances:
            counts[inst.obj_id] = counts.get(inst.obj_id, 0) + 1
    assert dict(summary.instances_per_obj) == {o: counts.get(o, 0) for o in (1, 2, 3)}
    cam = ds.camera()
    assert (cam.height, cam.width) == HW and cam.depth_scale == pytest.approx(0.1)
    np.testing.assert_allclose(cam.K, CFG.K)
    for frame in _frames(out):
        np.testing.assert_allclose(frame.K, CFG.K)
        assert frame.load_rgb().shape == (*HW, 3)
        assert 1 <= len(frame.instances) <= 3


def test_models_match_keypoint_sets(dataset: tuple[Path, object]) -> None:
    out, _ = dataset
    ds = BopDataset(out)
    infos = ds.models_info()
    assert sorted(infos) == [1, 2, 3]
    for path in DEMO:
        ks = kps.load(path)
        original = load_mesh(path.parent / ks.mesh.file, ks.mesh.units)
        written = load_mesh(ds.model_path(ks.object.obj_id), "mm")
        # The keypoint sets' frame is the model frame: the PLY holds the same vertices, in mm.
        np.testing.assert_allclose(written.vertices_mm, original.vertices_mm, atol=1e-3)
        assert written.mesh.visual.kind == "vertex"  # textures baked into vertex colours
        info = infos[ks.object.obj_id]
        ref = bounds_info(original.vertices_mm)
        assert info.diameter_mm == pytest.approx(ref["diameter"])
        np.testing.assert_allclose(info.min_mm, [ref["min_x"], ref["min_y"], ref["min_z"]])
        np.testing.assert_allclose(info.size_mm, [ref["size_x"], ref["size_y"], ref["size_z"]])
    bowl = infos[3]
    assert len(bowl.symmetries_continuous) == 1
    np.testing.assert_allclose(np.abs(bowl.symmetries_continuous[0].axis), [0, 0, 1], atol=1e-9)
    raw = json.loads((out / "models" / "models_info.json").read_text())
    assert "symmetries_continuous" not in raw["1"] and "symmetries_discrete" not in raw["1"]


def test_annotations_agree_with_images(dataset: tuple[Path, object]) -> None:
    out, _ = dataset
    ds = BopDataset(out)
    models = {o: render.RenderModel.from_file(ds.model_path(o), "mm") for o in ds.obj_ids()}
    verts = {o: load_mesh(ds.model_path(o), "mm").vertices_mm for o in ds.obj_ids()}
    h, w = HW
    checked_inside = 0
    for frame in _frames(out):
        depth = frame.load_depth_mm()
        for inst in frame.instances:
            mask, visib = frame.load_mask(inst.gt_id), frame.load_mask_visib(inst.gt_id)
            assert not (visib & ~mask).any(), "mask_visib must lie inside mask"
            assert inst.px_count_all == mask.sum() and inst.px_count_visib == visib.sum()
            assert inst.visib_fract == pytest.approx(visib.sum() / max(mask.sum(), 1))
            ys, xs = np.nonzero(visib)
            if len(xs):
                assert inst.bbox_visib == (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
            else:
                assert inst.bbox_visib == (-1, -1, -1, -1)
            ys, xs = np.nonzero(mask)
            x, y, bw, bh = inst.bbox_obj
            assert x <= xs.min() and y <= ys.min() and xs.max() < x + bw and ys.max() < y + bh

            # The pose projects the model onto its mask.
            p = verts[inst.obj_id] @ inst.R_cam_obj.T + inst.t_cam_obj_mm
            uv = p[:, :2] / p[:, 2:] * [frame.K[0, 0], frame.K[1, 1]] + [frame.K[0, 2], frame.K[1, 2]]
            px = np.rint(uv).astype(int)
            if (px >= 0).all() and (px[:, 0] < w).all() and (px[:, 1] < h).all():
                dilated = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
                assert dilated[px[:, 1], px[:, 0]].mean() > 0.98
                checked_inside += 1

            # Rendering the written model alone at the written pose gives the same silhouette, and the depth
            # image holds its depth wherever the instance is visible.
            alone = render.render([(models[inst.obj_id], inst.R_cam_obj, inst.t_cam_obj_mm)], frame.K, HW)
            iou = (alone.masks[0] & mask).sum() / (alone.masks[0] | mask).sum()
            assert iou > 0.99
            both = visib & alone.masks[0]
            assert both.sum() >= 0.99 * visib.sum()
            assert np.abs(depth[both] - alone.depth_mm[both]).max() <= 0.1
    assert checked_inside >= 5


def test_test_targets_and_repeats(dataset: tuple[Path, object]) -> None:
    out, summary = dataset
    ds = BopDataset(out)
    expected = []
    for frame in ds.frames("test"):
        counts: dict[int, int] = {}
        for inst in frame.instances:
            if inst.visib_fract >= CFG.min_visib_fract:
                counts[inst.obj_id] = counts.get(inst.obj_id, 0) + 1
        expected += [(frame.scene_id, frame.im_id, o, c) for o, c in sorted(counts.items())]
    assert [tuple(t) for t in ds.targets()] == expected and expected
    repeated = [f for f in _frames(out) if len({i.obj_id for i in f.instances}) < len(f.instances)]
    assert repeated and summary.repeat_frames == len(repeated)
    # Every frame shows at least one target that is reasonably visible.
    assert all(max(i.visib_fract for i in f.instances) >= CFG.min_visib_fract for f in _frames(out))


def test_resume_keeps_frames_and_equals_a_fresh_run(dataset: tuple[Path, object], tmp_path: Path) -> None:
    fresh, _ = dataset
    out = tmp_path / "ds"
    first = synthesize(DEMO, out, frames=4, seed=0, cfg=CFG)
    assert first.frames_written == 4
    images = [p for p in out.rglob("*.png") if p.parent.name in ("rgb", "depth", "mask", "mask_visib")]
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in images}
    # A frame left incomplete (a killed run, say) is drawn again.
    split, scene, im = frame_location(2, CFG)
    victim = out / split / f"{scene:06d}" / "mask_visib" / f"{im:06d}_000000.png"
    victim.unlink()
    again = synthesize(DEMO, out, frames=FRAMES, seed=0, cfg=CFG)
    assert (again.frames_written, again.frames_skipped) == (FRAMES - 3, 3)
    redrawn = out / split / f"{scene:06d}"
    for p, (mtime, data) in before.items():
        if not (p.parent.parent == redrawn and p.name.startswith(f"{im:06d}")):
            assert p.stat().st_mtime_ns == mtime and p.read_bytes() == data, p
    assert _files(out) == _files(fresh)  # same seed, same settings: the same bytes, JSON files included
    assert dict(again.instances_per_obj) == dict(dataset[1].instances_per_obj)
    # Asking again for the same frames writes nothing.
    assert synthesize(DEMO, out, frames=FRAMES, seed=0, cfg=CFG).frames_written == 0


def test_killed_run_leaves_valid_json_and_resumes(dataset: tuple[Path, object], tmp_path: Path) -> None:
    fresh, _ = dataset
    out = tmp_path / "ds"
    code = ("from kppaf_core.config import SynthConfig\nfrom kppaf_core.data.synth import synthesize\n"
            f"synthesize({[str(p) for p in DEMO]!r}, {str(out)!r}, frames=10_000, seed=0, cfg={CFG!r})\n")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        while not list(out.glob("train/*/scene_camera.json")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the run ended before it was killed"
            time.sleep(0.005)
    finally:
        proc.kill()
        proc.wait()
    for path in out.rglob("*.json"):
        json.loads(path.read_text())  # every JSON file is whole
    synthesize(DEMO, out, frames=FRAMES, seed=0, cfg=CFG)
    for frame in _frames(fresh):  # the frames asked for are those of an uninterrupted run
        rel = frame.rgb_path.relative_to(fresh)
        assert (out / rel).read_bytes() == frame.rgb_path.read_bytes()
        scene = f"{frame.split}/{frame.scene_id:06d}"
        for name in ("scene_gt", "scene_gt_info", "scene_camera"):
            entries = [json.loads((root / scene / f"{name}.json").read_text())[str(frame.im_id)]
                       for root in (fresh, out)]
            assert entries[0] == entries[1]
    assert len(_frames(out)) >= FRAMES


def test_another_seed_gives_other_frames(dataset: tuple[Path, object], tmp_path: Path) -> None:
    fresh, _ = dataset
    out = tmp_path / "ds"
    synthesize(DEMO, out, frames=1, seed=1, cfg=CFG)
    rgb = "train/000000/rgb/000000.png"
    assert (out / rgb).read_bytes() != (fresh / rgb).read_bytes()
    assert (out / "train/000000/scene_gt.json").read_text() != (fresh / "train/000000/scene_gt.json").read_text()


def test_refuses_to_resume_with_other_settings(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    cfg = SynthConfig(distractors_per_frame=(0, 0)).scaled(HW)
    synthesize(DEMO[:1], out, frames=1, seed=0, cfg=cfg, progress=True)
    snapshot = _files(out)
    with pytest.raises(SynthError, match=r"synth_config\.json.*config\.distance_mm"):
        synthesize(DEMO[:1], out, frames=2, seed=0, cfg=SynthConfig(distance_mm=(500, 800),
                                                                   distractors_per_frame=(0, 0)).scaled(HW))
    with pytest.raises(SynthError, match=r"synth_config\.json.*seed"):
        synthesize(DEMO[:1], out, frames=2, seed=3, cfg=cfg)
    with pytest.raises(SynthError, match=r"synth_config\.json.*objects"):
        synthesize(DEMO[:2], out, frames=2, seed=0, cfg=cfg)
    assert _files(out) == snapshot  # refused before touching anything
    stranger = tmp_path / "other"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    with pytest.raises(SynthError, match="not a dataset made by kppaf synth"):
        synthesize(DEMO[:1], stranger, frames=1, cfg=cfg)


def _copy_keypoint_set(src: Path, dst: Path, **object_changes: object) -> Path:
    data = json.loads(src.read_text())
    data["mesh"]["file"] = str((src.parent / data["mesh"]["file"]).resolve())
    data["object"].update(object_changes)
    data["object"] = {k: v for k, v in data["object"].items() if v is not None}
    dst.write_text(json.dumps(data))
    return dst


def test_edited_keypoints_resume_but_other_symmetries_do_not(tmp_path: Path) -> None:
    ks_path = _copy_keypoint_set(DEMO[0], tmp_path / "box.json")
    cfg = SynthConfig(distractors_per_frame=(0, 0)).scaled(HW)
    out = tmp_path / "ds"
    synthesize([ks_path], out, frames=1, cfg=cfg)
    ks = kps.load(ks_path)
    moved = [k.model_copy(update={"xyz": tuple(v + 0.5 for v in k.xyz), "face": None, "barycentric": None})
             for k in ks.keypoints]
    kps.save(ks.replace(keypoints=moved), ks_path)  # labels change, the images do not
    assert synthesize([ks_path], out, frames=2, cfg=cfg).frames_written == 1
    half_turn = [-1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]
    kps.save(kps.load(ks_path).replace(symmetries_discrete=[half_turn]), ks_path)
    with pytest.raises(SynthError, match=r"objects\[0\]\.symmetries_discrete differs"):
        synthesize([ks_path], out, frames=3, cfg=cfg)


def test_obj_id_missing_or_duplicated(tmp_path: Path, caplog) -> None:
    import logging

    # A set straight from `kppaf fps` has no obj_id: it gets the first id no other set uses, with a warning
    # that names the flag (synth refused it, naming a flag that does not exist).
    no_id = _copy_keypoint_set(DEMO[0], tmp_path / "no_id.json", obj_id=None)
    with caplog.at_level(logging.WARNING, logger="kppaf_core.data.synth"):
        summary = synthesize([DEMO[1], no_id], tmp_path / "a", frames=1, cfg=CFG)
    assert set(summary.instances_per_obj) == {1, 2}  # the can keeps its 2, the set without an id gets 1
    assert (tmp_path / "a" / "models" / "obj_000001.ply").is_file()
    assert any("no_id.json: no object.obj_id: obj_id 1" in r.getMessage() and "--obj-id" in r.getMessage()
               for r in caplog.records)
    twin = _copy_keypoint_set(DEMO[1], tmp_path / "twin.json", obj_id=1)
    with pytest.raises(SynthError, match=r"twin\.json: object\.obj_id 1 is also the obj_id of .*box\.json"):
        synthesize([DEMO[0], twin], tmp_path / "b", frames=1, cfg=CFG)
    with pytest.raises(SynthError, match="non-empty list"):
        synthesize([], tmp_path / "c", frames=1, cfg=CFG)
    assert not (tmp_path / "b").exists()


def test_backgrounds_from_a_folder(tmp_path: Path) -> None:
    folder = tmp_path / "bg"
    folder.mkdir()
    colour_bgr = (30, 200, 10)
    cv2.imwrite(str(folder / "green.png"), np.full((90, 300, 3), colour_bgr, np.uint8))
    cfg = SynthConfig(backgrounds_dir=str(folder), distractors_per_frame=(0, 0), noise_std=(0.0, 0.0),
                      blur_fraction=0.0).scaled(HW)
    out = tmp_path / "ds"
    synthesize(DEMO[:1], out, frames=2, cfg=cfg)
    for frame in _frames(out):
        rgb = frame.load_rgb()
        objects = np.zeros(HW, bool)
        for inst in frame.instances:
            objects |= frame.load_mask(inst.gt_id)
        assert objects.any() and (~objects).any()
        assert (rgb[~objects] == colour_bgr[::-1]).all()
    # Another image in the folder would change the frames: resuming is refused.
    cv2.imwrite(str(folder / "red.png"), np.full((90, 300, 3), (0, 0, 255), np.uint8))
    with pytest.raises(SynthError, match="backgrounds_sha256"):
        synthesize(DEMO[:1], out, frames=3, cfg=cfg)
    with pytest.raises(SynthError, match="not a folder"):
        synthesize(DEMO[:1], tmp_path / "x", frames=1,
                   cfg=SynthConfig(backgrounds_dir=str(tmp_path / "none")).scaled(HW))


def test_textured_ycb_mesh_in_metres(tmp_path: Path) -> None:
    from conftest import ycb_mesh
    from kppaf_core.objects.fps import fps_keypoint_set

    mesh_path = ycb_mesh("004_sugar_box")
    loaded = load_mesh(mesh_path)
    ks_path = tmp_path / "sugar.json"
    kps.save(fps_keypoint_set(loaded, 8, obj_id=3, mesh_file=str(mesh_path), num_samples=5000), ks_path)
    out = tmp_path / "ds"
    synthesize([ks_path], out, frames=2, cfg=SynthConfig(distractors_per_frame=(0, 0)).scaled(HW))
    ds = BopDataset(out)
    written = load_mesh(ds.model_path(3), "mm")
    np.testing.assert_allclose(written.vertices_mm, loaded.vertices_mm, atol=1e-3)  # mm, keypoint frame
    colours = np.asarray(written.mesh.visual.vertex_colors)[:, :3]
    assert colours.std() > 10  # the texture was baked, not a flat colour
    for frame in _frames(out):
        rgb = frame.load_rgb()
        for inst in frame.instances:
            visib = frame.load_mask_visib(inst.gt_id)
            assert visib.sum() > 50
            assert rgb[visib].std() > 10  # textured, not a flat grey


def test_config_checks_and_scaling() -> None:
    with pytest.raises(ValueError, match="distance_mm"):
        SynthConfig(distance_mm=(900, 300))
    with pytest.raises(ValueError, match="instances_per_frame"):
        SynthConfig(instances_per_frame=(0, 2))
    with pytest.raises(ValueError, match="test_fraction"):
        SynthConfig(test_fraction=1.0)
    with pytest.raises(ValueError, match="frames_per_scene"):
        SynthConfig(frames_per_scene=0)
    small = SynthConfig().scaled((240, 320))
    assert small.image_hw == (240, 320) and small.fx == pytest.approx(SynthConfig().fx / 2)
    # A point at the principal point stays at the same relative image position.
    assert (small.cx + 0.5) / 320 == pytest.approx((SynthConfig().cx + 0.5) / 640)
    with pytest.raises(ValueError, match="frames"):
        synthesize(DEMO, Path("unused"), frames=-1)


def test_frame_locations_are_unique_and_split_by_fraction() -> None:
    cfg = SynthConfig(test_fraction=0.2, frames_per_scene=7)
    places = [frame_location(i, cfg) for i in range(100)]
    assert len(set(places)) == 100
    assert sum(p[0] == "test" for p in places) == 20
    for split in ("train", "test"):
        ids = [(s, i) for sp, s, i in places if sp == split]
        assert ids == sorted(ids) and all(0 <= i < 7 for _, i in ids)


def test_datasets_begun_before_the_realism_fields_still_resume(dataset: tuple[Path, object], tmp_path: Path) -> None:
    # A dataset recorded without the fields added for table scenes (their defaults draw the same frames).
    root, _ = dataset
    copy = tmp_path / "old"
    import shutil

    shutil.copytree(root, copy)
    path = copy / "synth_config.json"
    recorded = json.loads(path.read_text())
    for key in ("scene", "camera_distance_mm", "camera_elevation_deg", "table_distractors", "distractor_meshes",
                "shadows", "specular", "white_balance", "motion_blur_fraction", "jpeg_fraction", "jpeg_quality"):
        del recorded["config"][key]
    path.write_text(json.dumps(recorded))
    again = synthesize(DEMO, copy, frames=FRAMES, seed=0, cfg=CFG)
    assert again.frames_written == 0 and again.frames_skipped == FRAMES
    # A real difference is still refused.
    with pytest.raises(SynthError, match="config.scene"):
        synthesize(DEMO, copy, frames=FRAMES, seed=0, cfg=dataclasses.replace(CFG, scene="table"))


def test_scene_json_files_get_the_permissions_of_a_plain_open(dataset: tuple[Path, object]) -> None:
    """synth wrote scene_gt.json & co. with mkstemp's 0600: other users of a shared dataset could not read them."""
    import os

    root, _ = dataset
    umask = os.umask(0)
    os.umask(umask)
    for name in ("scene_gt", "scene_gt_info", "scene_camera"):
        for path in root.glob(f"*/*/{name}.json"):
            assert path.stat().st_mode & 0o777 == 0o666 & ~umask, path


def test_shadows_and_highlights_apply_to_floating_scenes_too(tmp_path: Path) -> None:
    """--render.shadows and --render.specular were read by table scenes only: floating frames ignored them."""
    import dataclasses

    from kppaf_core.data.synth import _distractor_pool, _draw_frame, _load_targets

    targets, pool = _load_targets(DEMO), _distractor_pool()
    plain = [_draw_frame(i, 0, CFG, targets, pool, []) for i in range(4)]
    shadowed = [_draw_frame(i, 0, dataclasses.replace(CFG, shadows=True), targets, pool, []) for i in range(4)]
    assert any(not np.array_equal(a.rgb, b.rgb) for a, b in zip(plain, shadowed))
    for a, b in zip(plain, shadowed):  # the same scenes: only the shading differs
        assert a.gt == b.gt and np.array_equal(a.masks_visib, b.masks_visib)
    # The floating scenes' light gets a highlight in the range asked for (none by default).
    from kppaf_core.data.synth import _light

    shiny = _light(np.random.default_rng(0), dataclasses.replace(CFG, specular=(0.5, 0.9)))
    assert 0.5 <= shiny.specular <= 0.9 and 4.0 <= shiny.shininess <= 200.0
    assert _light(np.random.default_rng(0), CFG).specular == 0.0


def test_hard_negative_distractors_wear_cuts_of_the_targets_textures() -> None:
    from kppaf_core.data.synth import _colour_distractors

    rgb = np.full((40, 60, 3), 200.0, np.float32)  # rendered white, shaded to 200
    ids = np.full((40, 60), -1)
    ids[:, :20], ids[:, 20:40], ids[:, 40:] = 0, 1, 2  # a target (0), then two distractors
    # A texture atlas: half unused black space, half pure red print.
    atlas = np.zeros((64, 64, 3), np.uint8)
    atlas[:, 32:] = (255, 0, 0)
    cfg = dataclasses.replace(CFG, target_texture_distractor_fraction=1.0)
    red = []
    for seed in range(30):
        out = _colour_distractors(np.random.default_rng(seed), cfg, rgb, ids, 1, 2, (atlas,))
        assert np.array_equal(out[:, :20], rgb[:, :20])  # the target is left as rendered
        dis = out[:, 20:]
        assert np.all(dis[..., 1:] == 0)  # the print's colours, never a procedural pattern or a random colour
        red.append((dis[..., 0] > 0).mean())
    # Cuts that are mostly black space are drawn again: a cut at random would be half red on average.
    assert np.mean(red) > 0.65
    # Off (the default), or with no textures: the frames drawn before the option, the random stream included.
    for textures in ((), (atlas,)):
        a, b = np.random.default_rng(3), np.random.default_rng(3)
        before = _colour_distractors(a, CFG, rgb, ids, 1, 2)
        off = _colour_distractors(b, CFG, rgb, ids, 1, 2, textures)
        assert np.array_equal(before, off) and a.random() == b.random()
    with pytest.raises(ValueError, match="target_texture_distractor_fraction.*embree"):
        SynthConfig(engine="mitsuba", target_texture_distractor_fraction=0.5)
    with pytest.raises(ValueError, match="target_texture_distractor_fraction"):
        SynthConfig(target_texture_distractor_fraction=1.5)


def test_hard_negatives_in_a_dataset_of_a_textured_target(tmp_path: Path) -> None:
    from conftest import ycb_mesh
    from kppaf_core.objects.fps import fps_keypoint_set

    mesh_path = ycb_mesh("009_gelatin_box")
    ks_path = tmp_path / "gelatin.json"
    kps.save(fps_keypoint_set(load_mesh(mesh_path), 8, obj_id=8, mesh_file=str(mesh_path), num_samples=2000),
             ks_path)
    base = SynthConfig(distractors_per_frame=(3, 3), occluder_fraction=0.0, textured_distractor_fraction=0.0,
                       noise_std=(0.0, 0.0), blur_fraction=0.0).scaled(HW)
    hard = dataclasses.replace(base, target_texture_distractor_fraction=1.0)
    synthesize([ks_path], tmp_path / "plain", frames=2, cfg=base)
    synthesize([ks_path], tmp_path / "hard", frames=2, cfg=hard)
    recorded = json.loads((tmp_path / "hard" / "synth_config.json").read_text())
    assert recorded["config"]["target_texture_distractor_fraction"] == 1.0
    changed = 0
    for p, h in zip(_frames(tmp_path / "plain"), _frames(tmp_path / "hard")):
        a, b = p.load_rgb().astype(int), h.load_rgb().astype(int)
        target = np.zeros(a.shape[:2], bool)
        for inst in p.instances:
            target |= p.load_mask_visib(inst.gt_id)
        # The same scene: the target's pixels are the same; the distractors' are not.
        assert np.abs(a[target] - b[target]).max() <= 1
        changed += int((np.abs(a - b).max(axis=2) > 8).sum())
    assert changed > 100
    with pytest.raises(SynthError, match="target_texture_distractor_fraction"):
        synthesize([ks_path], tmp_path / "hard", frames=3, cfg=base)  # resuming with another fraction
