"""The start-up-at-scale benchmark (kppaf_core/cli/bench_scale.py): its generated datasets are real BOP
datasets of the size asked for, with image files that are links to a few real PNGs, and its entry holds the
figures it names (the figures themselves are printed by ``kppaf bench --only scale``)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from kppaf_core.cli.bench import BENCHMARKS
from kppaf_core.cli.bench_scale import bench_scale, make_scale_dataset
from kppaf_core.data.bop import BopDataset


def test_the_generated_dataset_has_the_frames_asked_for_and_readable_linked_images(tmp_path):
    root = make_scale_dataset(tmp_path / "d", 1_234, frames_per_scene=500, instances=4)
    ds = BopDataset(root)
    summary = ds.summary("test").split("test")
    assert (summary.num_scenes, summary.num_frames, summary.num_instances) == (3, 1_234, 4 * 1_234)
    assert len(ds.models_info()) == 21 and ds.model_path(21).is_file()
    index = ds.frame_index("test")
    last = index[len(index) - 1]
    assert (last.scene_id, last.im_id, len(last.instances)) == (2, 234, 4)
    rgb, depth = last.load_rgb(), last.load_depth_mm()
    assert rgb.shape == (480, 640, 3) and rgb.std() > 10 and depth.shape == (480, 640) and (depth > 0).all()
    assert last.load_mask_visib(3).any()
    # Hard links: every frame's image is one of a few files.
    assert os.stat(last.rgb_path).st_nlink > 50 and os.path.samefile(last.rgb_path, index[len(index) - 5].rgb_path)
    np.testing.assert_allclose(last.K, [[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
    with pytest.raises(FileExistsError):
        make_scale_dataset(root, 10)
    with pytest.raises(ValueError, match="positive"):
        make_scale_dataset(tmp_path / "e", 0)


def test_the_quick_entry_reports_both_sizes():
    assert "scale" in BENCHMARKS
    entry = bench_scale(quick=True)
    assert entry.name == "inspect_first_page_5k_frames" and entry.baseline_name == "inspect_first_page_500_frames"
    assert entry.unit == "s" and entry.target == 2.0 and 0 < entry.value < 60 and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    for words in ("500 frames: inspect first page", "5,000 frames: inspect first page", "kppaf dataset",
                  "loader", "peak", "MiB", "after the process's launch", "frames of one object"):
        assert words in entry.note, words
