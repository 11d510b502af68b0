"""Tests of kppaf_core.data.bop on tiny BOP folders written into tmp_path."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dataset_factory import HEIGHT, K_TINY, SYM_X180, WIDTH, TinyBop, write_many_scenes, write_tiny_bop

from kppaf_core.data.bop import (
    RESULTS_CSV_HEADER,
    BopDataset,
    DatasetError,
    Frame,
    Instance,
    PoseResult,
    Target,
    read_results_csv,
    results_csv_name,
    write_results_csv,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> TinyBop:
    """Read-only tiny dataset shared by the tests that do not modify it."""
    return write_tiny_bop(tmp_path_factory.mktemp("bop") / "tiny", splits={"test": (1, 2), "train_pbr": (0,)})


@pytest.fixture()
def fresh(tmp_path: Path) -> TinyBop:
    """A tiny dataset of one's own, for tests that break files."""
    return write_tiny_bop(tmp_path / "tiny")


def _rewrite_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


# ----------------------------------------------------------------------------------------------------------
# Good data


def test_frames_match_what_was_written(tiny: TinyBop) -> None:
    ds = BopDataset(tiny.root)
    frames = list(ds.frames("test"))
    written = [f for f in tiny.frames if f.split == "test"]
    # scene by scene, images in numeric order (10 after 5 although "10" < "5" as strings)
    assert [(f.scene_id, f.im_id) for f in frames] == [(1, 1), (1, 5), (1, 10), (2, 0), (2, 2)]
    assert sorted((f.scene_id, f.im_id) for f in written) == [(f.scene_id, f.im_id) for f in frames]
    for frame in frames:
        truth = tiny.frame("test", frame.scene_id, frame.im_id)
        assert frame.split == "test"
        assert frame.K.dtype == np.float64 and frame.K.shape == (3, 3)
        np.testing.assert_array_equal(frame.K, truth.K)
        assert frame.depth_scale == truth.depth_scale
        assert frame.rgb_path is not None and frame.rgb_path.name == f"{frame.im_id:06d}.png"
        assert frame.depth_path is not None and frame.depth_path.parent.name == "depth"
        assert len(frame.instances) == len(truth.instances)
        for inst, w in zip(frame.instances, truth.instances):
            assert (inst.obj_id, inst.gt_id) == (w.obj_id, w.gt_id)
            assert inst.R_cam_obj.shape == (3, 3) and inst.t_cam_obj_mm.shape == (3,)
            np.testing.assert_array_equal(inst.R_cam_obj, w.R_cam_obj)  # JSON keeps float64 exactly
            np.testing.assert_array_equal(inst.t_cam_obj_mm, w.t_cam_obj_mm)
            assert 400 < inst.t_cam_obj_mm[2] < 1100  # millimetres
            assert inst.visib_fract == pytest.approx(w.visib_fract)
            assert inst.bbox_obj == w.bbox_obj and inst.bbox_visib == w.bbox_visib
            assert (inst.px_count_all, inst.px_count_visib) == (w.px_count_all, w.px_count_visib)
            assert inst.mask_visib_path == tiny.scene_dir("test", frame.scene_id) / "mask_visib" / (
                f"{frame.im_id:06d}_{inst.gt_id:06d}.png"
            )
            assert inst.mask_path is not None and inst.mask_path.parent.name == "mask"


def test_occlusion_and_two_instances_of_one_object(tiny: TinyBop) -> None:
    frames = {(f.scene_id, f.im_id): f for f in BopDataset(tiny.root).frames("test")}
    occluded = frames[(1, 1)].instance(1)
    assert occluded.obj_id == 2 and 0 < occluded.visib_fract < 1
    assert [i.obj_id for i in frames[(1, 10)].instances] == [1, 1, 2]


def test_T_cam_obj_maps_model_points_into_the_camera(tiny: TinyBop) -> None:
    inst = next(iter(BopDataset(tiny.root).frames("test"))).instances[0]
    pts_obj_mm = np.array([[0.0, 0.0, 0.0], [25.0, -20.0, 15.0]])
    T = inst.T_cam_obj
    assert T.shape == (4, 4)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    pts_cam = (T @ np.c_[pts_obj_mm, np.ones(2)].T).T[:, :3]
    np.testing.assert_allclose(pts_cam, pts_obj_mm @ inst.R_cam_obj.T + inst.t_cam_obj_mm)


def test_images_depth_and_masks_load_as_written(tiny: TinyBop) -> None:
    for frame in BopDataset(tiny.root).frames("test"):
        truth = tiny.frame("test", frame.scene_id, frame.im_id)
        rgb = frame.load_rgb()
        assert rgb.dtype == np.uint8 and rgb.shape == (HEIGHT, WIDTH, 3)
        np.testing.assert_array_equal(rgb, truth.rgb)  # RGB order, not OpenCV's BGR
        depth = frame.load_depth_mm()
        assert depth.dtype == np.float32 and depth.shape == (HEIGHT, WIDTH)
        np.testing.assert_allclose(depth, truth.depth_mm, rtol=1e-6)
        for inst, w in zip(frame.instances, truth.instances):
            # the object's own depth is where it is visible (the factory gives each instance one depth)
            assert np.allclose(depth[w.mask_visib], np.round(w.t_cam_obj_mm[2]), atol=frame.depth_scale)
            visib = frame.load_mask_visib(inst.gt_id)
            assert visib.dtype == bool and visib.shape == (HEIGHT, WIDTH)
            np.testing.assert_array_equal(visib, w.mask_visib)
            np.testing.assert_array_equal(frame.load_mask(inst.gt_id), w.mask)


def test_world_pose_is_read_when_present(tiny: TinyBop) -> None:
    frames = {(f.scene_id, f.im_id): f for f in BopDataset(tiny.root).frames("test")}
    assert frames[(1, 1)].T_cam_world is None
    T = frames[(2, 0)].T_cam_world
    assert T is not None and T.shape == (4, 4)
    np.testing.assert_allclose(T[:3, 3], [10.0, -20.0, 300.0])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_gray_images_expand_to_three_channels(tmp_path: Path) -> None:
    tiny = write_tiny_bop(tmp_path / "gray", image_folder="gray")
    frame = next(iter(BopDataset(tiny.root).frames("test")))
    assert frame.rgb_path is not None and frame.rgb_path.parent.name == "gray"
    rgb = frame.load_rgb()
    assert rgb.shape == (HEIGHT, WIDTH, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb, tiny.frame("test", 1, 1).rgb)
    assert np.array_equal(rgb[..., 0], rgb[..., 2])


def test_jpg_images_are_found(tmp_path: Path) -> None:
    tiny = write_tiny_bop(tmp_path / "jpg", image_ext=".jpg")
    frame = next(iter(BopDataset(tiny.root).frames("test")))
    assert frame.rgb_path is not None and frame.rgb_path.suffix == ".jpg"
    rgb = frame.load_rgb()
    assert rgb.shape == (HEIGHT, WIDTH, 3)
    assert np.abs(rgb.astype(int) - tiny.frame("test", 1, 1).rgb).mean() < 12  # lossy, but the same picture


def test_listing_1000_scenes_reads_no_image(tmp_path: Path) -> None:
    # Every rgb file is garbage: had listing decoded one, it would have failed.
    ids = write_many_scenes(tmp_path / "many", 1000)
    frames = list(BopDataset(tmp_path / "many").frames("test"))
    assert [(f.scene_id, f.im_id) for f in frames] == ids
    assert all(f.rgb_path is not None and f.rgb_path.is_file() for f in frames)
    with pytest.raises(DatasetError, match=re.escape(str(frames[0].rgb_path)) + ".*cannot decode"):
        frames[0].load_rgb()


def test_absent_images_give_none_paths_and_clear_errors(tmp_path: Path) -> None:
    write_many_scenes(tmp_path / "noimg", 2, rgb_bytes=None)
    frame = next(iter(BopDataset(tmp_path / "noimg").frames("test")))
    assert frame.rgb_path is None and frame.depth_path is None
    assert frame.instances[0].mask_visib_path is None
    with pytest.raises(DatasetError, match="scene 0 image 0: no rgb/ or gray/ image"):
        frame.load_rgb()
    with pytest.raises(DatasetError, match="no depth/ image"):
        frame.load_depth_mm()
    with pytest.raises(DatasetError, match="gt_id 0: no mask_visib file"):
        frame.load_mask_visib(0)


def test_frames_are_read_scene_by_scene(fresh: TinyBop) -> None:
    # Scene 2 is broken: the frames of scene 1 still come out before its error.
    (fresh.scene_dir("test", 2) / "scene_gt.json").write_text("{broken")
    frames = BopDataset(fresh.root).frames("test")
    assert [next(frames).im_id for _ in range(3)] == [1, 5, 10]
    with pytest.raises(DatasetError, match="000002/scene_gt.json: not valid JSON"):
        next(frames)


def test_json_nested_too_deeply_is_named_not_a_recursion_traceback(fresh: TinyBop, tmp_path) -> None:
    import subprocess
    import sys

    deep = "[" * 100_000 + "]" * 100_000
    (fresh.scene_dir("test", 1) / "scene_gt.json").write_text(deep)
    with pytest.raises(DatasetError, match="000001/scene_gt.json: JSON nested too deeply"):
        next(BopDataset(fresh.root).frames("test"))
    (tmp_path / "deep.json").write_text(deep)
    from kppaf_core.objects import keypoint_set as kps

    with pytest.raises(kps.KeypointSetError, match="nested too deeply"):
        kps.load(tmp_path / "deep.json")
    result = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "dataset", str(fresh.root)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "nested too deeply" in result.stderr and "Traceback" not in result.stderr


def test_obj_id_keeps_that_objects_instances_and_their_gt_ids(tiny: TinyBop) -> None:
    frames = list(BopDataset(tiny.root).frames("test", obj_id=2))
    expected = [
        (f.scene_id, f.im_id)
        for f in tiny.frames
        if f.split == "test" and any(i.obj_id == 2 for i in f.instances)
    ]
    assert [(f.scene_id, f.im_id) for f in frames] == sorted(expected)
    assert all(i.obj_id == 2 for f in frames for i in f.instances)
    first = frames[0]
    assert [i.gt_id for i in first.instances] == [1]  # scene 1 image 1: object 2 is the second entry
    np.testing.assert_array_equal(first.load_mask_visib(1), tiny.frame("test", 1, 1).instances[1].mask_visib)
    with pytest.raises(ValueError, match="no instance with gt_id 0"):
        first.load_mask_visib(0)


def test_scene_ids_select_scenes(tiny: TinyBop) -> None:
    ds = BopDataset(tiny.root)
    assert ds.scene_ids("test") == [1, 2]
    assert [f.scene_id for f in ds.frames("test", scene_ids=[2])] == [2, 2]
    with pytest.raises(DatasetError, match=r"test/000007: no such scene folder"):
        ds.frames("test", scene_ids=[7])
    with pytest.raises(DatasetError, match=r"val: no such split folder; splits: \['test', 'train_pbr'\]"):
        ds.frames("val")
    with pytest.raises(ValueError, match="split"):
        ds.scene_ids("../test")


def test_splits_are_folders_with_scene_folders(tiny: TinyBop) -> None:
    (tiny.root / "notes").mkdir(exist_ok=True)  # no scene folders inside: not a split
    assert BopDataset(tiny.root).splits() == ["test", "train_pbr"]


def test_summary_counts_scenes_frames_and_instances(tiny: TinyBop) -> None:
    summary = BopDataset(tiny.root).summary()
    assert [s.name for s in summary.splits] == ["test", "train_pbr"]
    for s in summary.splits:
        written = [f for f in tiny.frames if f.split == s.name]
        assert s.num_scenes == len({f.scene_id for f in written})
        assert s.num_frames == len(written)
        assert dict(s.instances_per_obj) == dict(Counter(i.obj_id for f in written for i in f.instances))
        assert s.num_instances == sum(len(f.instances) for f in written)
    assert summary.split("test").instances_per_obj == {1: 5, 2: 4}
    assert BopDataset(tiny.root).summary("train_pbr").splits == (summary.split("train_pbr"),)

    table = summary.format()
    lines = table.splitlines()
    assert str(tiny.root) in lines[0]
    assert lines[1].split() == ["test", "train_pbr"]
    rows = {" ".join(line.split()[:-2]): line.split()[-2:] for line in lines[2:]}
    assert rows == {
        "scenes": ["2", "1"],
        "frames": ["5", "2"],
        "instances": ["9", "3"],
        "obj 1": ["5", "2"],
        "obj 2": ["4", "1"],
    }


def test_targets_are_read(tiny: TinyBop) -> None:
    targets = BopDataset(tiny.root).targets()
    assert targets == [Target(*t) for t in tiny.targets]
    assert targets[2] == (1, 10, 1, 2)  # two instances of object 1
    assert targets[2].inst_count == 2


def test_models_info_and_model_paths(tiny: TinyBop) -> None:
    ds = BopDataset(tiny.root)
    info = ds.models_info()
    assert list(info) == ds.obj_ids() == [1, 2]
    box = info[1]
    assert box.diameter_mm == pytest.approx(np.linalg.norm([50.0, 40.0, 30.0]))
    np.testing.assert_allclose(box.min_mm, [-25.0, -20.0, -15.0])
    np.testing.assert_allclose(box.size_mm, [50.0, 40.0, 30.0])
    assert box.symmetries_discrete.shape == (0, 4, 4) and not box.is_symmetric
    can = info[2]
    assert can.symmetries_discrete.shape == (1, 4, 4)
    np.testing.assert_allclose(can.symmetries_discrete[0], np.diag([1.0, -1.0, -1.0, 1.0]), atol=1e-12)
    assert len(can.symmetries_continuous) == 1 and can.is_symmetric
    np.testing.assert_array_equal(can.symmetries_continuous[0].axis, [0, 0, 1])
    np.testing.assert_array_equal(can.symmetries_continuous[0].offset, [0, 0, 0])

    import trimesh

    path = ds.model_path(2)
    assert path == tiny.root / "models" / "obj_000002.ply"
    mesh = trimesh.load(path, force="mesh")
    np.testing.assert_allclose(mesh.extents, [30.0, 30.0, 80.0], atol=1e-4)
    with pytest.raises(DatasetError, match=r"models/obj_000003.ply: file not found"):
        ds.model_path(3)
    with pytest.raises(DatasetError, match=r"models_eval/obj_000001.ply: file not found.*found in: \['models'\]"):
        ds.model_path(1, folder="models_eval")


def test_camera_json(tiny: TinyBop) -> None:
    cam = BopDataset(tiny.root).camera()
    assert cam is not None and (cam.width, cam.height) == (WIDTH, HEIGHT)
    np.testing.assert_array_equal(cam.K, K_TINY)
    assert cam.depth_scale == 1.0


def test_depth_scale_falls_back_to_camera_json(fresh: TinyBop) -> None:
    path = fresh.scene_dir("test", 1) / "scene_camera.json"
    _rewrite_json(path, lambda d: [cam.pop("depth_scale") for cam in d.values()])
    frame = next(iter(BopDataset(fresh.root).frames("test")))
    assert frame.depth_scale == 1.0  # camera.json's
    (fresh.root / "camera.json").unlink()
    frame = next(iter(BopDataset(fresh.root).frames("test")))
    assert frame.depth_scale is None
    with pytest.raises(DatasetError, match="depth_scale unknown"):
        frame.load_depth_mm()


def test_scenes_without_ground_truth_have_no_instances(fresh: TinyBop) -> None:
    (fresh.scene_dir("test", 2) / "scene_gt.json").unlink()
    (fresh.scene_dir("test", 2) / "scene_gt_info.json").unlink()
    frames = list(BopDataset(fresh.root).frames("test", scene_ids=[2]))
    assert [f.instances for f in frames] == [(), ()]


def test_without_gt_info_the_info_fields_are_none(tmp_path: Path) -> None:
    tiny = write_tiny_bop(tmp_path / "noinfo", with_gt_info=False)
    inst = next(iter(BopDataset(tiny.root).frames("test"))).instances[0]
    info = (inst.visib_fract, inst.bbox_obj, inst.bbox_visib, inst.px_count_all, inst.px_count_visib)
    assert info == (None,) * 5


def test_frames_pickle_for_data_loader_workers(tiny: TinyBop) -> None:
    frame = next(iter(BopDataset(tiny.root).frames("test")))
    copy = pickle.loads(pickle.dumps(frame))
    np.testing.assert_array_equal(copy.instances[1].R_cam_obj, frame.instances[1].R_cam_obj)
    np.testing.assert_array_equal(copy.load_mask_visib(1), frame.load_mask_visib(1))


def test_records_are_frozen_and_validated(tiny: TinyBop) -> None:
    frame = next(iter(BopDataset(tiny.root).frames("test")))
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.im_id = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        frame.instances[0].t_cam_obj_mm[0] = 0.0
    with pytest.raises(ValueError, match=r"K: expected shape \(3, 3\), got \(9,\)"):
        Frame("test", 1, 1, K_TINY.ravel(), 1.0, None, None)
    with pytest.raises(ValueError, match=r"t_cam_obj_mm: expected shape \(3,\)"):
        Instance(1, 0, np.eye(3), np.zeros(4))


# ----------------------------------------------------------------------------------------------------------
# Broken datasets: each error names the file and the field


def test_missing_scene_camera(fresh: TinyBop) -> None:
    path = fresh.scene_dir("test", 1) / "scene_camera.json"
    path.unlink()
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: file not found$"):
        list(BopDataset(fresh.root).frames("test"))


def test_rotation_with_six_numbers(fresh: TinyBop) -> None:
    path = fresh.scene_dir("test", 1) / "scene_gt.json"
    _rewrite_json(path, lambda d: d["10"][2].update(cam_R_m2c=d["10"][2]["cam_R_m2c"][:6]))
    with pytest.raises(DatasetError) as err:
        list(BopDataset(fresh.root).frames("test"))
    assert str(err.value) == f"{path}: '10'[2].cam_R_m2c: expected 9 numbers, got 6"


@pytest.mark.parametrize(
    ("file", "edit", "message"),
    [
        ("scene_gt.json", lambda d: d["5"][0].pop("obj_id"), "'5'[0].obj_id: missing"),
        (
            "scene_gt.json", lambda d: d["5"][0].update(obj_id="2"),
            "'5'[0].obj_id: expected an integer, got '2'",
        ),
        (
            "scene_gt.json", lambda d: d["5"][0].update(cam_t_m2c=[1, None, 3]),
            "'5'[0].cam_t_m2c: expected 3 numbers, got None at index 1",
        ),
        ("scene_gt.json", lambda d: d.pop("5"), "'5': missing (the image is listed in scene_camera.json)"),
        ("scene_gt.json", lambda d: d.update({"77": []}), "'77': image not listed in scene_camera.json"),
        ("scene_camera.json", lambda d: d["1"].pop("cam_K"), "'1'.cam_K: missing"),
        (
            "scene_camera.json", lambda d: d["1"].update(depth_scale=-1),
            "'1'.depth_scale: expected a positive number",
        ),
        ("scene_gt_info.json", lambda d: d["10"].pop(), "'10': expected 3 entries as in scene_gt.json, got 2"),
        (
            "scene_gt_info.json", lambda d: d["1"][0].update(bbox_visib=[1, 2, 3]),
            "'1'[0].bbox_visib: expected 4 numbers, got 3",
        ),
        (
            "scene_gt_info.json", lambda d: d["1"][1].update(visib_fract="high"),
            "'1'[1].visib_fract: expected a finite number, got 'high'",
        ),
    ],
)
def test_malformed_scene_fields(fresh: TinyBop, file: str, edit, message: str) -> None:
    path = fresh.scene_dir("test", 1) / file
    _rewrite_json(path, edit)
    with pytest.raises(DatasetError) as err:
        list(BopDataset(fresh.root).frames("test"))
    assert str(err.value).startswith(f"{path}: {message}")


def test_non_json_file(fresh: TinyBop) -> None:
    path = fresh.scene_dir("test", 2) / "scene_gt_info.json"
    path.write_text('{"0": [\n  {"visib_fract": 1.0,}\n]}')
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: not valid JSON \\(line 2, column"):
        list(BopDataset(fresh.root).frames("test"))


def test_top_level_of_the_wrong_type(fresh: TinyBop) -> None:
    path = fresh.scene_dir("test", 1) / "scene_gt.json"
    path.write_text("[]")
    expected = f"^{re.escape(str(path))}: top level: expected a JSON object, got list"
    with pytest.raises(DatasetError, match=expected):
        list(BopDataset(fresh.root).frames("test"))


def test_missing_models_info(fresh: TinyBop) -> None:
    path = fresh.root / "models" / "models_info.json"
    path.unlink()
    ds = BopDataset(fresh.root)  # the frames need no models
    assert len(list(ds.frames("test"))) == 5
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: file not found"):
        ds.models_info()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["1"].pop("diameter"), "'1'.diameter: missing"),
        (lambda d: d["1"].update(size_y="40"), "'1'.size_y: expected a finite number, got '40'"),
        (
            lambda d: d["2"]["symmetries_discrete"][0].pop(),
            "'2'.symmetries_discrete[0]: expected 16 numbers, got 15",
        ),
        (
            lambda d: d["2"]["symmetries_continuous"][0].pop("axis"),
            "'2'.symmetries_continuous[0]: missing 'axis'",
        ),
        (lambda d: d.update(two={}), "'two': expected an object id"),
        (lambda d: d["2"].update(symmetries_discrete=[[2.0] + SYM_X180[1:]]), "'2'.symmetries_discrete[0]: "),
    ],
)
def test_malformed_models_info(fresh: TinyBop, edit, message: str) -> None:
    path = fresh.root / "models" / "models_info.json"
    _rewrite_json(path, edit)
    with pytest.raises(DatasetError) as err:
        BopDataset(fresh.root).models_info()
    assert str(err.value).startswith(f"{path}: {message}")


def test_malformed_targets(fresh: TinyBop) -> None:
    path = fresh.root / "test_targets_bop19.json"
    _rewrite_json(path, lambda d: d[3].update(inst_count=0))
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: \\[3\\].inst_count: expected a positive"):
        BopDataset(fresh.root).targets()
    _rewrite_json(path, lambda d: d[1].pop("im_id"))
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: \\[1\\].im_id: missing"):
        BopDataset(fresh.root).targets()


def test_unreadable_mask(fresh: TinyBop) -> None:
    frame = next(iter(BopDataset(fresh.root).frames("test")))
    path = frame.instances[0].mask_visib_path
    assert path is not None
    path.write_bytes(b"\x89PNG broken")
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: cannot decode image"):
        frame.load_mask_visib(0)


def test_missing_root() -> None:
    with pytest.raises(DatasetError, match="not a folder"):
        BopDataset("/nonexistent/bop/ycbv")


# ----------------------------------------------------------------------------------------------------------
# Results CSV


def _random_results(n: int, seed: int = 0) -> list[PoseResult]:
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R = q * np.sign(np.linalg.det(q))  # a rotation whose entries have all 17 significant digits
        t = rng.normal(size=3) * [100, 100, 1000] + [0, 0, 1000]
        t[0] = [0.1 + 0.2, 1 / 3, 1e-300, -0.0][i % 4]  # awkward floats survive the round trip
        time_s = -1.0 if i < 2 else 0.05 + (i // 2) / 7
        rows.append(
            PoseResult(
                scene_id=48 + i // 4, im_id=i // 2, obj_id=1 + i % 3, score=float(rng.random()), R=R, t_mm=t,
                time_s=time_s,
            )
        )
    return rows


def test_results_csv_round_trip_is_exact(tmp_path: Path) -> None:
    rows = _random_results(12)
    path = tmp_path / results_csv_name("kppaf", "ycbv", "test")
    assert write_results_csv(path, rows) == path
    assert path.read_text().splitlines()[0] == RESULTS_CSV_HEADER == "scene_id,im_id,obj_id,score,R,t,time"
    back = read_results_csv(path)
    assert len(back) == len(rows)
    for a, b in zip(rows, back):
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id)
        assert (a.score, a.time_s) == (b.score, b.time_s)
        assert np.array_equal(a.R, b.R) and np.array_equal(a.t_mm, b.t_mm)
        assert np.signbit(a.t_mm[0]) == np.signbit(b.t_mm[0])
    # written over: the old content is replaced and no temporary file is left behind
    write_results_csv(path, rows[:3])
    assert len(read_results_csv(path)) == 3
    assert os.listdir(tmp_path) == [path.name]


def test_results_csv_format(tmp_path: Path) -> None:
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    path = write_results_csv(tmp_path / "a_b-c.csv", [PoseResult(1, 2, 3, 0.5, R, np.array([1.5, -2.0, 700.0]))])
    assert path.read_text() == (
        "scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,0.0 -1.0 0.0 1.0 0.0 0.0 0.0 0.0 1.0,1.5 -2.0 700.0,-1.0\n"
    )
    T = PoseResult(1, 2, 3, 0.5, R, [1.5, -2.0, 700.0]).T_cam_obj
    np.testing.assert_array_equal(T[:3], np.c_[R, [1.5, -2.0, 700.0]])


def test_results_csv_needs_one_time_per_image(tmp_path: Path) -> None:
    a = PoseResult(1, 2, 1, 0.9, np.eye(3), np.zeros(3), time_s=0.05)
    b = PoseResult(1, 2, 2, 0.8, np.eye(3), np.zeros(3), time_s=0.06)
    with pytest.raises(ValueError, match="rows\\[1\\]: time_s 0.06 differs from 0.05.*scene 1 image 2"):
        write_results_csv(tmp_path / "x.csv", [a, b])
    assert not any(tmp_path.iterdir())  # nothing written


def test_results_csv_name() -> None:
    assert results_csv_name("kppaf-hm", "ycbv", "test") == "kppaf-hm_ycbv-test.csv"
    assert results_csv_name("kppaf", "tless", "test-primesense") == "kppaf_tless-test-primesense.csv"
    with pytest.raises(ValueError, match="method: 'kppaf_v2' contains '_'"):
        results_csv_name("kppaf_v2", "ycbv", "test")
    with pytest.raises(ValueError, match="dataset"):
        results_csv_name("kppaf", "ycb-v", "test")
    with pytest.raises(ValueError, match="method"):
        results_csv_name("", "ycbv", "test")


@pytest.mark.parametrize(
    ("line", "message"),
    [
        (
            "1,2,3,0.5,1 0 0 0 1 0 0 0,0 0 1,-1",
            "line 3, column 5 (R): expected 9 numbers separated by spaces, got 8",
        ),
        (
            "1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 x 1,-1",
            "line 3, column 6 (t): expected 3 numbers separated by spaces, got '0 x 1'",
        ),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 1", "line 3: expected 7 columns, got 6"),
        (
            "1,two,3,0.5,1 0 0 0 1 0 0 0 1,0 0 1,-1",
            "line 3, column 2 (im_id): expected a non-negative integer, got 'two'",
        ),
        ("1,2,3,nan,1 0 0 0 1 0 0 0 1,0 0 1,-1", "line 3, column 4 (score): expected finite numbers"),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 1,-3", "line 3, column 7 (time): expected seconds >= 0 or -1"),
    ],
)
def test_malformed_results_csv(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "m_ycbv-test.csv"
    path.write_text(f"{RESULTS_CSV_HEADER}\n1,2,1,0.9,1 0 0 0 1 0 0 0 1,0 0 500,0.1\n{line}\n")
    with pytest.raises(DatasetError) as err:
        read_results_csv(path)
    assert str(err.value).startswith(f"{path}: {message}")


def test_results_csv_header_is_checked(tmp_path: Path) -> None:
    path = tmp_path / "m_ycbv-test.csv"
    path.write_text("scene,image,obj,score,R,t,time\n")
    with pytest.raises(DatasetError, match="line 1: expected the header"):
        read_results_csv(path)


def test_a_missing_scene_gt_is_warned_about_once_per_split(fresh: TinyBop, caplog) -> None:
    import logging

    (fresh.scene_dir("test", 1) / "scene_gt.json").unlink()
    (fresh.scene_dir("test", 2) / "scene_gt.json").unlink()
    with caplog.at_level(logging.WARNING, logger="kppaf_core.data.bop"):
        frames = list(BopDataset(fresh.root).frames("test"))
    assert frames and all(f.instances == () for f in frames)
    warnings = [r.getMessage() for r in caplog.records if "scene_gt.json: absent" in r.getMessage()]
    assert len(warnings) == 1 and "no ground truth" in warnings[0]


def test_a_zero_camera_matrix_and_a_negative_object_id_are_named_with_their_file(fresh: TinyBop) -> None:
    cam_path = fresh.scene_dir("test", 1) / "scene_camera.json"
    original = cam_path.read_text()
    cams = json.loads(original)
    key = next(iter(cams))
    cams[key]["cam_K"] = [0.0] * 9
    cam_path.write_text(json.dumps(cams))
    with pytest.raises(DatasetError, match=rf"000001/scene_camera.json: '{key}'.cam_K: not a pinhole camera matrix"):
        list(BopDataset(fresh.root).frames("test"))
    cam_path.write_text(original)
    gt_path = fresh.scene_dir("test", 2) / "scene_gt.json"
    gts = json.loads(gt_path.read_text())
    key = next(iter(gts))
    gts[key][0]["obj_id"] = -5
    gt_path.write_text(json.dumps(gts))
    with pytest.raises(DatasetError, match=rf"000002/scene_gt.json: '{key}'\[0\].obj_id: expected a non-negative"):
        list(BopDataset(fresh.root).frames("test"))


def test_image_sizes_come_from_the_header_and_bombs_are_refused_before_decoding(tmp_path: Path) -> None:
    """PNG and JPEG headers are read without decoding (PIL for the rest); a header claiming more than
    MAX_IMAGE_SIDE a side is refused, a broken JPEG header ends the scan instead of looping."""
    import cv2
    from dataset_factory import write_png_bomb

    from kppaf_core.data.bop import ImageTooLarge, image_size, read_image

    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".jpg", ".tif"):
        cv2.imwrite(str(tmp_path / f"a{ext}"), img)
        assert image_size(tmp_path / f"a{ext}") == (53, 37)
    with pytest.raises(ImageTooLarge, match="16000x16000 px, larger than kppaf reads"):
        read_image(write_png_bomb(tmp_path / "bomb.png"))
    jpeg = tmp_path / "bomb.jpg"  # a start-of-frame segment claiming 32000 x 32000 px, no data
    jpeg.write_bytes(b"\xff\xd8\xff\xc0\x00\x11\x08\x7d\x00\x7d\x00\x03" + bytes(20))
    with pytest.raises(ImageTooLarge, match="32000x32000 px"):
        image_size(jpeg)
    broken = tmp_path / "broken.jpg"  # a segment length of 0 (it counts its own two bytes)
    broken.write_bytes(b"\xff\xd8\xff\xe0\x00\x00" + b"x" * 100)
    with pytest.raises(DatasetError, match="cannot decode image"):
        image_size(broken)
