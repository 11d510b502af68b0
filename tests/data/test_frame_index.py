"""``BopDataset.frame_index`` (kppaf_core/data/frame_index.py, the lazy index in kppaf_core/data/bop.py) against
the plain reader ``BopDataset.frames``: the same frames, fields and errors; and the training loader, which
starts from the index without reading any frame's files."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
from dataset_factory import write_tiny_bop

from kppaf_core.cli.bench_scale import make_scale_dataset
from kppaf_core.data.bop import BopDataset, DatasetError
from kppaf_core.data.frame_index import FrameIndex
from kppaf_core.data.layout import frame_index, open_dataset
from kppaf_core.learning.dataset import ObjectSpec, PoseDataset, training_frames


def same_frame(a, b) -> bool:
    """Every field of two frames and their instances equal."""
    fields = ("split", "scene_id", "im_id", "depth_scale", "rgb_path", "depth_path")
    if [getattr(a, f) for f in fields] != [getattr(b, f) for f in fields] or not np.array_equal(a.K, b.K):
        return False
    if (a.T_cam_world is None) != (b.T_cam_world is None) or (
            a.T_cam_world is not None and not np.array_equal(a.T_cam_world, b.T_cam_world)):
        return False
    inst = ("obj_id", "gt_id", "visib_fract", "bbox_obj", "bbox_visib", "px_count_all", "px_count_visib", "mask_path",
            "mask_visib_path", "mask_label")
    return len(a.instances) == len(b.instances) and all(
        [getattr(x, f) for f in inst] == [getattr(y, f) for f in inst] and np.array_equal(x.R_cam_obj, y.R_cam_obj)
        and np.array_equal(x.t_cam_obj_mm, y.t_cam_obj_mm) for x, y in zip(a.instances, b.instances))


def assert_index_is_the_reader(ds: BopDataset, split: str) -> FrameIndex:
    want = list(ds.frames(split))
    index = ds.frame_index(split)
    assert len(index) == len(want)
    assert [(f.scene_id, f.im_id) for f in want] == list(zip(index.scene_ids.tolist(), index.im_ids.tolist()))
    for n, f in enumerate(want):
        assert same_frame(index[n], f), (f.scene_id, f.im_id)
        assert index.objects(n).tolist() == [i.obj_id for i in f.instances]
    return index


@pytest.mark.parametrize("folder", ["rgb", "gray"])
def test_the_index_gives_the_readers_frames(tmp_path, folder):
    tiny = write_tiny_bop(tmp_path / "bop", splits={"test": (1, 2), "train_pbr": (0,)}, image_folder=folder)
    ds = BopDataset(tiny.root)
    for split in ("test", "train_pbr"):
        index = assert_index_is_the_reader(ds, split)
    assert index[-1].im_id == index[len(index) - 1].im_id and len(index[1:]) == len(index) - 1
    with pytest.raises(IndexError):
        index[len(index)]


def test_tables_of_another_kind_are_parsed_in_full_and_give_the_same_frames(tmp_path):
    """Indented JSON, obj_ids written as floats, an image listed twice in scene_gt_info.json's keys order,
    upper-case image extensions: the scan defers to the full parse or to the folder listing."""
    tiny = write_tiny_bop(tmp_path / "bop", splits={"test": (1, 2, 3)})
    s1, s2 = tiny.scene_dir("test", 1), tiny.scene_dir("test", 2)
    for name in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"):
        path = s1 / name
        path.write_text(json.dumps(json.loads(path.read_text()), indent=4))
    gt = json.loads((s2 / "scene_gt.json").read_text())
    for entries in gt.values():
        for e in entries:
            e["obj_id"] = float(e["obj_id"])
    (s2 / "scene_gt.json").write_text(json.dumps(gt))
    rgb = tiny.scene_dir("test", 3) / "rgb"
    first = sorted(rgb.iterdir())[0]
    first.rename(first.with_suffix(".PNG"))
    assert_index_is_the_reader(BopDataset(tiny.root), "test")


def test_a_malformed_entry_is_the_readers_error_when_its_frame_is_built(tmp_path):
    tiny = write_tiny_bop(tmp_path / "bop", splits={"test": (1, 2)})
    info = tiny.scene_dir("test", 1) / "scene_gt_info.json"
    table = json.loads(info.read_text())
    table["5"][0]["visib_fract"] = "most"
    info.write_text(json.dumps(table))
    ds = BopDataset(tiny.root)
    with pytest.raises(DatasetError) as want:
        list(ds.frames("test"))
    index = ds.frame_index("test")  # starts: the entry is read when its frame is built
    assert len(index) == 5
    bad = index.position(1, 5)
    for n in range(len(index)):
        if n != bad:
            index[n]
    with pytest.raises(DatasetError) as got:
        index[bad]
    assert str(got.value) == str(want.value) and "visib_fract" in str(got.value) and str(info) in str(got.value)


def test_an_image_the_camera_table_does_not_list_is_an_error_at_once(tmp_path):
    tiny = write_tiny_bop(tmp_path / "bop", splits={"test": (1,)})
    gt_path = tiny.scene_dir("test", 1) / "scene_gt.json"
    gt = json.loads(gt_path.read_text())
    gt["77"] = gt["1"]
    gt_path.write_text(json.dumps(gt))
    with pytest.raises(DatasetError, match=r"scene_gt.json: '77': image not listed in scene_camera.json"):
        BopDataset(tiny.root).frame_index("test")


def test_the_loader_starts_without_reading_any_frames_files(tmp_path):
    """Every image of a scene removed and one frame's entry broken: the loader still starts and lists the
    same frames; only drawing those frames fails, with the reader's errors."""
    root = make_scale_dataset(tmp_path / "big", 1_200, frames_per_scene=400, masks=False)
    ds = open_dataset(root)
    obj = int(ds.frame_index("test").objects(0)[0])
    want = [(f.scene_id, f.im_id) for f in ds.frames("test") if any(i.obj_id == obj for i in f.instances)]
    shutil.rmtree(root / "test" / "000001" / "rgb")
    cam_path = root / "test" / "000002" / "scene_camera.json"
    cam_path.write_text(cam_path.read_text().replace('"5": {"cam_K": [', '"5": {"cam_K": [null, ', 1))

    frames = training_frames(open_dataset(root), "test", [obj])
    box = np.array([[x, y, z] for x in (-20, 20) for y in (-20, 20) for z in (-20, 20)], dtype=float)
    data = PoseDataset(frames, [ObjectSpec(obj, box, np.array([[0, 1], [1, 3]]))])
    assert isinstance(data.frames, FrameIndex) and len(data) == len(want) > 0
    assert list(zip(frames.scene_ids.tolist(), frames.im_ids.tolist())) == want
    sample = data[0]  # scene 0: its files are there
    assert sample["image"].shape == (3, 240, 320) and sample["heatmaps"].shape[0] == 9
    in_scene_1 = next(n for n, (s, _) in enumerate(want) if s == 1)
    with pytest.raises(DatasetError, match="no rgb/ or gray/ image"):
        data[in_scene_1]
    if (2, 5) in want:
        with pytest.raises(DatasetError, match=r"scene_camera.json: '5'.cam_K"):
            data[want.index((2, 5))]
    # Worker processes get the index pickled: the same frames come back.
    again = pickle.loads(pickle.dumps(frames))
    assert same_frame(again[0], frames[0]) and len(again) == len(frames)


def test_layout_frame_index_of_a_ycbv_root_is_its_frames(tmp_path):
    from dataset_factory import write_tiny_ycbv

    root = write_tiny_ycbv(tmp_path / "ycbv").root
    ds = open_dataset(root)
    index = frame_index(ds, ds.default_split)
    want = list(ds.frames(ds.default_split))
    assert len(index) == len(want) and all(same_frame(index[n], f) for n, f in enumerate(want))
    assert len(index.having([want[0].instances[0].obj_id])) >= 1
