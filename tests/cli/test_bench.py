"""Tests for the benchmarks of kppaf_core/cli/ (bench_labels, bench_app): their inputs and entries.

The figures themselves are printed by `kppaf bench`; these tests only hold the benchmarks to what they
claim to measure (ratios > 1: the fast paths beat their baselines by far, not timing targets).
"""

from __future__ import annotations

import numpy as np
import pytest

from kppaf_core.cli.bench_labels import bench_input, bench_labels


@pytest.mark.slow  # about a second: the reference runs at 640 x 480
def test_bench_input_and_entry():
    uv, vis, edges = bench_input()
    assert uv.shape == (1, 8, 2) and vis.all() and edges.shape == (12, 2)
    assert np.all((uv >= 0) & (uv < [640, 480]))
    entry = bench_labels(quick=True)
    assert entry.unit == "ms" and entry.target == 1.0 and entry.value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert entry.ratio > 1  # vectorised beats the per-cell loop by far (not a timing target: machines are noisy)


@pytest.mark.parametrize("shared", [True, False])
def test_the_benchmark_mesh_has_100k_faces_with_or_without_shared(monkeypatch, tmp_path, shared):
    from kppaf_core.cli import bench_app as bench

    if not shared:
        monkeypatch.setattr(bench, "SHARED_CAN", tmp_path / "absent.obj")
    mesh = bench.mesh_100k()
    assert abs(len(mesh.faces) - 100_000) <= 2


def test_click_benchmark_meets_its_target():
    from kppaf_core.cli.bench_app import bench_click

    entry = bench_click(quick=True)
    assert entry.name.startswith("click_to_keypoint_100k") and entry.unit == "ms"
    assert entry.meets_target(), f"{entry.value:.1f} ms per click (target {entry.target} ms)"
    assert entry.ratio > 1, "Embree should beat trimesh's pure-numpy intersector"


@pytest.mark.slow  # a few seconds: 640 x 480 frames
def test_synth_benchmark_times_table_frames_against_lambert_frames_in_one_run():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_render import bench_synth_table

    assert "synth" in BENCHMARKS
    entry = bench_synth_table(quick=True)
    assert entry.name == "synth_table_frame_640x480" and entry.unit == "ms" and entry.target is None
    assert entry.value > 0 and entry.baseline_value > 0
    assert entry.baseline_name == "synth_floating_lambert_frame"
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)


def test_pnp_benchmark_times_a_first_call_after_warm_up_against_a_cold_one():
    from kppaf_core.cli.bench import BENCHMARKS

    entry = BENCHMARKS["pnp"](True)
    assert entry.name == "pnp_first_call_after_warm_up" and entry.baseline_name == "pnp_first_call_cold"
    assert 0 < entry.value < entry.baseline_value  # the cold call pays for OpenCV's import and set-up
