"""The many-object benchmark entries (kppaf bench --only decode21 labels21): quick runs, checked for what they
report (names, units, targets, ratios of the baselines measured in the same run), not for their speed."""

from __future__ import annotations

import pytest

from kppaf_core.cli.bench import BENCHMARKS


@pytest.mark.parametrize("key, name, target, baseline", [
    ("decode21", "decode_pnp_21obj_9inst_60x80", 5.0, "per_object_decode_loop"),
    ("labels21", "labels_21obj_9inst_640x480", 1.0, "render_labels_per_class_stacked"),
])
def test_the_many_object_entries_report_value_baseline_and_ratio(key, name, target, baseline):
    entry = BENCHMARKS[key](True)
    assert entry.name == name and entry.unit == "ms" and entry.target == target
    assert entry.baseline_name == baseline
    assert entry.value > 0 and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert entry.meets_target() == (entry.value <= target)
    # The note gives the frames with 3 and 6 objects in view beside the 9 of the figure.
    assert "9 of 21" in entry.note and "3 in view" in entry.note and "6 in view" in entry.note
    assert entry.as_dict()["note"] == entry.note


def test_the_decode_entry_says_where_its_time_goes():
    entry = BENCHMARKS["decode21"](True)
    assert "peaks+grouping" in entry.note and "PnP" in entry.note


def test_the_decode_entry_refuses_results_that_differ_from_the_per_object_loop():
    """What the decode entry checks before it times anything: the same objects, keypoints and poses as the
    per-object loop, and each object in view found near its true pose."""
    import numpy as np

    from kppaf_core.cli.bench_decode import _check_many, decode_per_object, many_objects_frame, many_objects_maps
    from kppaf_core.config import DecodeConfig
    from kppaf_core.inference.predict import decode

    objects, K, present, uv, poses = many_objects_frame(0, num_present=4)
    heat, pafs = many_objects_maps(objects, uv)
    cfg = DecodeConfig(keep="best")
    found, _ = decode(heat, pafs, objects, K, A_in_img=np.array([[1.0, 0, 0], [0, 1, 0]]), input_hw=(480, 640),
                      cfg=cfg)
    loop = decode_per_object(heat, pafs, objects, K, input_hw=(480, 640), cfg=cfg)
    _check_many(found, loop, present, poses)  # agrees
    with pytest.raises(AssertionError, match="per-object loop"):
        _check_many(found[1:], loop, present, poses)  # an object missed
    wrong = dict(poses)
    wrong[present[0]] = (poses[present[0]][0], poses[present[0]][1] + 50.0)
    with pytest.raises(AssertionError, match="miss the pose"):
        _check_many(found, loop, present, wrong)  # a pose 50 mm off the truth
