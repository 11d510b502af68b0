"""Tests of kppaf_core.data.ycbv on a tiny original-layout YCB-Video folder written into tmp_path."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from dataset_factory import HEIGHT, WIDTH, YCB_CLASSES, TinyYcbv, write_tiny_ycbv

import kppaf_core.data.ycbv as ycbv
from kppaf_core.data.bop import DatasetError
from kppaf_core.data.ycbv import MODEL_FRAME_WARNING, YCBV_CLASS_NAMES, YcbVideoDataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> TinyYcbv:
    return write_tiny_ycbv(tmp_path_factory.mktemp("ycbv") / "YCB_Video_Dataset")


@pytest.fixture()
def fresh(tmp_path: Path) -> TinyYcbv:
    return write_tiny_ycbv(tmp_path / "YCB_Video_Dataset")


def _rewrite_meta(path: Path, edit) -> None:
    import scipy.io

    meta = {k: v for k, v in scipy.io.loadmat(str(path)).items() if not k.startswith("__")}
    edit(meta)
    scipy.io.savemat(str(path), meta)


def test_frames_in_mm_with_one_based_ids(tiny: TinyYcbv) -> None:
    frames = list(YcbVideoDataset(tiny.root).frames())
    assert [(f.scene_id, f.im_id) for f in frames] == [(0, 1), (0, 2), (1, 1)]
    for frame in frames:
        truth = tiny.frame(frame.scene_id, frame.im_id)
        assert frame.split == "data"
        np.testing.assert_array_equal(frame.K, truth.K)
        assert frame.depth_scale == pytest.approx(0.1)  # 1000 / factor_depth 10000: mm per png unit
        assert [i.obj_id for i in frame.instances] == [w.obj_id for w in truth.instances]
        assert [i.gt_id for i in frame.instances] == list(range(len(truth.instances)))
        for inst, w in zip(frame.instances, truth.instances):
            np.testing.assert_array_equal(inst.R_cam_obj, w.R_cam_obj)
            np.testing.assert_allclose(inst.t_cam_obj_mm, w.t_cam_obj_m * 1000.0, rtol=1e-15)
            assert 500 < inst.t_cam_obj_mm[2] < 1000  # millimetres, not metres
            assert inst.visib_fract is None and inst.bbox_obj is None
    assert [i.obj_id for i in frames[1].instances] == [1, 15, 21]  # class ids as in the file, 1-based


def test_single_instance_frame(tiny: TinyYcbv) -> None:
    # MATLAB drops the trailing singleton dimension: poses of one instance load as (3, 4)
    import scipy.io

    assert scipy.io.loadmat(str(tiny.meta_path(1, 1)))["poses"].shape == (3, 4)
    frame = YcbVideoDataset(tiny.root).read_frame(1, 1)
    assert [i.obj_id for i in frame.instances] == [15]
    np.testing.assert_allclose(frame.instances[0].t_cam_obj_mm, tiny.frame(1, 1).instances[0].t_cam_obj_mm)


def test_images_depth_and_label_masks(tiny: TinyYcbv) -> None:
    for frame in YcbVideoDataset(tiny.root).frames():
        truth = tiny.frame(frame.scene_id, frame.im_id)
        rgb = frame.load_rgb()
        assert rgb.shape == (HEIGHT, WIDTH, 3) and rgb.dtype == np.uint8
        np.testing.assert_array_equal(rgb, truth.rgb)
        depth = frame.load_depth_mm()
        assert depth.dtype == np.float32
        np.testing.assert_allclose(depth, truth.depth_mm, rtol=1e-6)
        for inst, w in zip(frame.instances, truth.instances):
            assert inst.mask_visib_path is not None and inst.mask_visib_path.name.endswith("-label.png")
            assert inst.mask_label == inst.obj_id
            mask = frame.load_mask_visib(inst.gt_id)
            assert mask.dtype == bool and mask.any()
            np.testing.assert_array_equal(mask, w.mask_visib)
            assert np.allclose(depth[mask], w.t_cam_obj_mm[2], atol=0.1)
            with pytest.raises(DatasetError, match="no full \\(amodal\\) mask"):
                frame.load_mask(inst.gt_id)


def test_image_sets(tiny: TinyYcbv) -> None:
    ds = YcbVideoDataset(tiny.root)
    assert ds.image_sets() == ["keyframe", "train", "val"]
    assert ds.frame_ids("train") == tiny.image_sets["train"]
    frames = list(ds.frames("keyframe"))
    assert [(f.split, f.scene_id, f.im_id) for f in frames] == [("keyframe", 1, 1)]
    assert [f.im_id for f in ds.frames("train.txt")] == [1, 2]
    assert [f.scene_id for f in ds.frames(video_ids=[1])] == [1]
    with pytest.raises(DatasetError, match=r"image_sets/test.txt: file not found; image sets: \['keyframe'"):
        ds.frames("test")


def test_obj_id_keeps_that_class(tiny: TinyYcbv) -> None:
    frames = list(YcbVideoDataset(tiny.root).frames(obj_id=21))
    assert [(f.scene_id, f.im_id) for f in frames] == [(0, 2)]
    (inst,) = frames[0].instances
    assert (inst.obj_id, inst.gt_id) == (21, 2)
    np.testing.assert_array_equal(frames[0].load_mask_visib(2), tiny.frame(0, 2).label == 21)


def test_summary(tiny: TinyYcbv) -> None:
    ds = YcbVideoDataset(tiny.root)
    (s,) = ds.summary().splits
    assert (s.name, s.num_scenes, s.num_frames) == ("data", 2, 3)
    assert dict(s.instances_per_obj) == dict(Counter(w.obj_id for f in tiny.frames for w in f.instances))
    assert dict(s.instances_per_obj) == {1: 2, 15: 3, 21: 1}
    (train,) = ds.summary("train").splits
    assert (train.name, train.num_scenes, train.num_frames, train.num_instances) == ("train", 1, 2, 5)
    assert "obj 15" in ds.summary().format()


def test_models_are_in_the_original_frame(tiny: TinyYcbv) -> None:
    ds = YcbVideoDataset(tiny.root)
    assert ds.class_names()[1] == "002_master_chef_can" == YCBV_CLASS_NAMES[0]
    assert tuple(ds.class_names().values()) == YCB_CLASSES == YCBV_CLASS_NAMES
    pts = ds.model_points_mm(1)
    assert pts.shape[1] == 3
    # points.xyz is in metres: 0.08 m high can -> 80 mm
    np.testing.assert_allclose(np.ptp(pts, axis=0), [30.0, 30.0, 80.0], atol=0.01)
    with pytest.raises(DatasetError, match=re.escape(MODEL_FRAME_WARNING)):
        ds.model_points_mm(3)  # no models/004_sugar_box/points.xyz
    # no mesh file: points.xyz, enough for the metrics
    assert ds.model_path(1).name == "points.xyz"
    cloud = ds.load_model_mm(1)
    assert len(cloud.faces) == 0
    np.testing.assert_allclose(cloud.vertices, pts)
    with pytest.raises(DatasetError, match=r"004_sugar_box: no model file .*class 3.*" + re.escape(MODEL_FRAME_WARNING)):
        ds.model_path(3)
    with pytest.raises(DatasetError, match="no class 22"):
        ds.model_path(22)
    # the module says so up front
    assert "NOT those of BOP's ``ycbv`` models" in (ycbv.__doc__ or "")


def test_model_path_finds_a_mesh(fresh: TinyYcbv) -> None:
    import trimesh

    path = fresh.root / "models" / "061_foam_brick" / "textured.obj"
    trimesh.creation.box(extents=(0.05, 0.075, 0.05)).export(path)
    assert YcbVideoDataset(fresh.root).model_path(21) == path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.pop("poses"), "poses: missing"),
        (lambda m: m.pop("factor_depth"), "factor_depth: missing"),
        (lambda m: m.pop("intrinsic_matrix"), "intrinsic_matrix: missing"),
        (lambda m: m.update(poses=m["poses"][:, :3]), "poses: expected shape (3, 4, N), got (3, 3, 3)"),
        (
            lambda m: m.update(cls_indexes=m["cls_indexes"][:2]),
            "cls_indexes: expected 3 class ids (one per pose), got 2",
        ),
        (
            lambda m: m.update(cls_indexes=m["cls_indexes"] - 1),
            "cls_indexes: expected 1-based integer class ids",
        ),
        (lambda m: m.update(intrinsic_matrix=np.eye(4)), "intrinsic_matrix: expected shape (3, 3), got (4, 4)"),
        (lambda m: m.update(factor_depth=np.array([[0.0]])), "factor_depth: expected one positive number"),
    ],
)
def test_malformed_meta(fresh: TinyYcbv, edit, message: str) -> None:
    path = fresh.meta_path(0, 2)
    _rewrite_meta(path, edit)
    with pytest.raises(DatasetError) as err:
        list(YcbVideoDataset(fresh.root).frames())
    assert str(err.value).startswith(f"{path}: {message}")


def test_broken_meta_file(fresh: TinyYcbv) -> None:
    path = fresh.meta_path(0, 1)
    path.write_bytes(b"not a mat file")
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: cannot read as a MATLAB file"):
        list(YcbVideoDataset(fresh.root).frames())


def test_image_set_naming_a_missing_frame(fresh: TinyYcbv) -> None:
    (fresh.root / "image_sets" / "val.txt").write_text("0001/000001\n0003/000009\n")
    missing = fresh.meta_path(3, 9)
    frames = YcbVideoDataset(fresh.root).frames("val")
    assert next(frames).im_id == 1
    with pytest.raises(DatasetError, match=f"^{re.escape(str(missing))}: file not found"):
        next(frames)


def test_malformed_image_set_line(fresh: TinyYcbv) -> None:
    path = fresh.root / "image_sets" / "val.txt"
    path.write_text("0001/000001\n\n0001-000002\n")
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}: line 3: expected 'NNNN/NNNNNN'"):
        YcbVideoDataset(fresh.root).frame_ids("val")


def test_missing_data_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="data: not a folder"):
        YcbVideoDataset(tmp_path)
