"""Tests of kppaf_core.data.ycbv_to_bop (``kppaf dataset DIR --to-bop OUT``): the BOP copy reads back with
the same frames, poses in mm, depth, masks and models in mm, in the original YCB-Video model frame."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dataset_factory import BOX_EXTENTS_MM, write_tiny_ycbv, write_ycbv_drill_obj

from kppaf_core.data.bop import BopDataset, DatasetError
from kppaf_core.data.ycbv import YcbVideoDataset
from kppaf_core.data.ycbv_to_bop import MODEL_FRAME_NOTE, write_bop_copy


@pytest.fixture()
def tiny(tmp_path: Path):
    tiny = write_tiny_ycbv(tmp_path / "YCB_Video_Dataset")
    write_ycbv_drill_obj(tiny)
    return tiny


def test_bop_copy_reads_back_the_same(tiny, tmp_path: Path) -> None:
    out = tmp_path / "bop"
    done = write_bop_copy(YcbVideoDataset(tiny.root), out)
    assert done == {"split": "data", "frames": 3, "instances": 6, "obj_ids": [1, 15, 21]}
    bop = BopDataset(out)
    assert bop.splits() == ["data"]
    src = list(YcbVideoDataset(tiny.root).frames())
    copy = list(bop.frames("data"))
    assert [(f.scene_id, f.im_id) for f in copy] == [(f.scene_id, f.im_id) for f in src]
    for a, b in zip(src, copy):
        np.testing.assert_array_equal(b.K, a.K)
        np.testing.assert_array_equal(b.load_rgb(), a.load_rgb())
        np.testing.assert_array_equal(b.load_depth_mm(), a.load_depth_mm())
        assert [i.obj_id for i in b.instances] == [i.obj_id for i in a.instances]
        for ia, ib in zip(a.instances, b.instances):
            np.testing.assert_allclose(ib.R_cam_obj, ia.R_cam_obj, atol=1e-12)
            np.testing.assert_allclose(ib.t_cam_obj_mm, ia.t_cam_obj_mm, atol=1e-9)  # mm, as the reader gives
            visib = b.load_mask_visib(ib.gt_id)
            np.testing.assert_array_equal(visib, a.load_mask_visib(ia.gt_id))
            assert ib.px_count_visib == visib.sum()
            if ib.obj_id == 15:  # the class with a mesh: full silhouette rendered, visible part inside it
                full = b.load_mask(ib.gt_id)
                assert ib.px_count_all == full.sum() and 0 < ib.visib_fract <= 1
                # the tiny label masks are the filled hulls of the projected vertices, pixels on the outline
                # included: the rendered silhouette (pixel centres inside) lies within them
                assert (visib & full).sum() >= 0.95 * full.sum() > 0
            else:
                assert ib.mask_path is None and ib.visib_fract is None
    # models in mm, in the release's frame (not re-centred), and said so
    info = bop.models_info()
    assert list(info) == [1, 15, 21]
    np.testing.assert_allclose(info[15].size_mm, BOX_EXTENTS_MM, atol=1e-6)
    raw = json.loads((out / "models" / "models_info.json").read_text())
    assert raw["15"]["model_frame"] == MODEL_FRAME_NOTE
    assert [p.name for p in sorted((out / "models").glob("*.ply"))] == ["obj_000015.ply"]  # 1, 21: points only
    np.testing.assert_allclose(np.ptp(bop.load_model_mm(15).vertices, axis=0), BOX_EXTENTS_MM, atol=1e-6)
    assert "ORIGINAL YCB-Video model frame" in (out / "README.md").read_text()
    # an image set, and a folder that is not empty
    assert write_bop_copy(YcbVideoDataset(tiny.root), tmp_path / "kf", split="keyframe")["frames"] == 1
    assert BopDataset(tmp_path / "kf").splits() == ["keyframe"]
    with pytest.raises(DatasetError, match="not empty"):
        write_bop_copy(YcbVideoDataset(tiny.root), out)


def test_to_bop_from_the_command_line(tiny, tmp_path: Path) -> None:
    run = lambda *a: subprocess.run([sys.executable, "-m", "kppaf_core.cli", "dataset", *map(str, a)],  # noqa: E731
                                    capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"},
                                    timeout=300)
    result = run(tiny.root, "--split", "train", "--to-bop", tmp_path / "bop")
    assert result.returncode == 0, result.stderr
    assert "split train, 2 frames, 5 instances" in result.stdout and "original YCB-Video model frame" in result.stdout
    again = run(tmp_path / "bop")  # the copy is a BOP dataset to kppaf too
    assert again.returncode == 0 and "train" in again.stdout
    bad = run(tmp_path / "bop", "--to-bop", tmp_path / "x")
    assert bad.returncode != 0 and "already a BOP dataset" in bad.stdout + bad.stderr
