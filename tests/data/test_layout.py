"""Tests of kppaf_core.data.layout: one way in to a BOP root or an original-layout YCB-Video root, with the
same interface (splits, frames, models in mm) for train, eval and inspect."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from dataset_factory import BOX_EXTENTS_MM, TinyYcbv, write_tiny_bop, write_tiny_ycbv, write_ycbv_drill_obj

from kppaf_core.data.bop import BopDataset, DatasetError
from kppaf_core.data.layout import detect_layout, open_dataset
from kppaf_core.data.ycbv import YcbVideoDataset

REAL_YCBV = Path(__file__).resolve().parents[2].parent / "shared" / "ycbv_real_dev"


@pytest.fixture()
def roots(tmp_path: Path) -> tuple[Path, TinyYcbv]:
    bop = tmp_path / "bop"
    write_tiny_bop(bop)
    return bop, write_tiny_ycbv(tmp_path / "YCB_Video_Dataset")


def test_auto_detection_and_forced_layouts(roots) -> None:
    bop, tiny = roots
    assert detect_layout(bop) == "bop" and detect_layout(tiny.root) == "ycbv"
    b, y = open_dataset(bop), open_dataset(tiny.root)
    assert isinstance(b, BopDataset) and b.layout == "bop"
    assert isinstance(y, YcbVideoDataset) and y.layout == "ycbv" and y.name == "ycbv"
    assert isinstance(open_dataset(tiny.root, layout="ycbv"), YcbVideoDataset)
    with pytest.raises(DatasetError, match=re.escape(f"{bop / 'data'}: not a folder")):
        open_dataset(bop, layout="ycbv")
    with pytest.raises(ValueError, match="layout: expected one of auto, bop, ycbv, got 'posecnn'"):
        open_dataset(bop, layout="posecnn")
    with pytest.raises(DatasetError, match="nowhere: not a folder"):
        open_dataset(bop.parent / "nowhere")


def test_ycbv_offers_what_train_eval_and_inspect_use(roots) -> None:
    _, tiny = roots
    ds = open_dataset(tiny.root)
    assert ds.splits() == ["data", "keyframe", "train", "val"]
    assert ds.default_split == "data"
    # split "data": every frame under data/; an image set: its lines
    assert [(f.scene_id, f.im_id) for f in ds.frames("data")] == [(0, 1), (0, 2), (1, 1)]
    assert [(f.split, f.scene_id, f.im_id) for f in ds.frames("train")] == [("train", 0, 1), ("train", 0, 2)]
    with pytest.raises(DatasetError, match=re.escape(str(tiny.root / "image_sets" / "test.txt")) + ": file not found"):
        list(ds.frames("test"))
    assert ds.models_info() == {} and ds.camera() is None
    assert ds.obj_ids() == [1, 15, 21]  # class folders present under models/


def test_ycbv_models_load_in_mm(roots) -> None:
    _, tiny = roots
    ds = open_dataset(tiny.root)
    # only points.xyz: a point cloud (no faces), metres -> mm
    cloud = ds.load_model_mm(15)
    assert len(cloud.faces) == 0
    np.testing.assert_allclose(np.ptp(cloud.vertices, axis=0), BOX_EXTENTS_MM, atol=1e-3)
    # textured_simple.obj (in metres, its .mtl absent) is preferred to points.xyz
    path = write_ycbv_drill_obj(tiny)
    assert ds.model_path(15) == path
    mesh = ds.load_model_mm(15)
    assert len(mesh.faces) == 12
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), BOX_EXTENTS_MM, atol=1e-9)
    # textured.obj before textured_simple.obj
    import trimesh

    textured = path.with_name("textured.obj")
    trimesh.creation.box(extents=(0.01, 0.01, 0.01)).export(textured)
    assert ds.model_path(15) == textured
    np.testing.assert_allclose(np.ptp(ds.load_model_mm(15).vertices, axis=0), 10.0, atol=1e-9)
    # a class index whose folder has no model file, and one beyond classes.txt
    with pytest.raises(DatasetError, match=r"004_sugar_box: no model file .*class 3"):
        ds.load_model_mm(3)
    with pytest.raises(DatasetError, match=r"classes.txt: no class 22"):
        ds.load_model_mm(22)


def test_bop_models_load_in_mm(roots) -> None:
    bop, _ = roots
    mesh = open_dataset(bop).load_model_mm(1)
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), BOX_EXTENTS_MM, atol=1e-9)


def test_depth_of_another_size_names_both_files(roots) -> None:
    import cv2

    _, tiny = roots
    frame = next(open_dataset(tiny.root).frames("keyframe"))
    cv2.imwrite(str(frame.depth_path), np.zeros((10, 12), np.uint16))
    with pytest.raises(DatasetError, match=re.escape(f"{frame.depth_path}: depth image of 12x10 px, but the colour image "
                                                     f"{frame.rgb_path} is")):
        frame.load_depth_mm()


@pytest.mark.skipif(not REAL_YCBV.is_dir(), reason=f"{REAL_YCBV} is absent")
def test_real_ycbv_frames_with_their_models() -> None:
    """The 60 real frames: split dev, the sugar box's mesh (textured_simple.obj, metres) in mm, and the pose
    puts its depth where the sensor saw it."""
    from kppaf_core.geometry import project_cam

    ds = open_dataset(REAL_YCBV)
    assert ds.layout == "ycbv" and "dev" in ds.splits()
    frames = list(ds.frames("dev", obj_id=3))
    assert len(frames) == 20 and {f.scene_id for f in frames} == {1}
    frame = frames[0]
    mesh = ds.load_model_mm(3)
    assert 150 < np.ptp(mesh.vertices, axis=0).max() < 200  # the sugar box is 175 mm high
    (inst,) = frame.instances
    mask = frame.load_mask_visib(inst.gt_id)
    depth = frame.load_depth_mm()
    assert depth.shape == mask.shape == (480, 640) and mask.sum() > 1000
    # the model's centre projects inside the visible mask, at about the sensor's depth
    centre_cam = inst.R_cam_obj @ mesh.bounds.mean(axis=0) + inst.t_cam_obj_mm
    u, v = np.round(project_cam(centre_cam[None], frame.K)[0]).astype(int)
    assert mask[v, u]
    assert abs(np.median(depth[mask & (depth > 0)]) - centre_cam[2]) < 40
