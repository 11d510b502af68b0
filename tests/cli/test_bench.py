"""Tests for the benchmarks of kppaf_core/cli/ (bench_labels, bench_app): their inputs and entries.

The figures themselves are printed by `kppaf bench`; these tests only hold the benchmarks to what they
claim to measure (ratios > 1: the fast paths beat their baselines by far, not timing targets).
"""

from __future__ import annotations

import os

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


def test_an_entry_with_a_ratio_target_misses_when_either_is_missed():
    from kppaf_core.cli.bench import BenchEntry

    def entry(value: float, ratio: float) -> BenchEntry:
        return BenchEntry("x", value, "ms", 50.0, "b", value * ratio, ratio, min_ratio=2.0)

    assert entry(40.0, 2.5).meets_target() and not entry(40.0, 1.9).meets_target()
    assert not entry(60.0, 3.0).meets_target()


@pytest.mark.slow  # about 15 s: renders a 640x480 frame, exports the demo box model, times both backends
def test_the_predict_benchmark_times_onnx_runtime_against_torch_on_one_thread():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_predict import bench_predict_one_scale

    assert {"predict", "predict1"} <= set(BENCHMARKS)
    entry = bench_predict_one_scale(quick=True)
    assert entry.name == "predict_640x480_onnx_1t_in240x320" and entry.unit == "ms"
    assert entry.target == 50.0 and entry.min_ratio == 2.0 and entry.baseline_name == "predict_torch_eager_1t"
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert entry.value > 0 and entry.baseline_value > 0  # which is faster is the benchmark's to say, not a test's
    assert "network input 240x320 (1 pass)" in entry.note
    for stage in ("read", "preprocess", "network", "peaks_grouping", "pnp"):
        assert f"{stage} " in entry.note


def test_the_native_predict_benchmark_times_the_whole_frame_against_todays_single_pass():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_predict import bench_predict_native

    assert "predict_native" in BENCHMARKS
    entry = bench_predict_native(quick=True)
    assert entry.name == "predict_640x480_onnx_1t_native_in480x640" and entry.unit == "ms" and entry.target == 50.0
    assert entry.baseline_name == "predict_onnx_1t_in240x320"
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert entry.value > 0 and entry.baseline_value > 0
    assert "480x640: read" in entry.note and "240x320: read" in entry.note


@pytest.mark.slow  # about 15 s, as the one-thread entry
def test_the_all_cores_predict_benchmark_keeps_the_one_thread_torch_baseline():
    import os

    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_predict import bench_predict_all_cores

    assert "predict_all" in BENCHMARKS
    entry = bench_predict_all_cores(quick=True)
    n = os.cpu_count()
    assert entry.name == f"predict_640x480_onnx_{n}t_in240x320" and entry.baseline_name == "predict_torch_eager_1t"
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert f"ONNX Runtime ({n} thread" in entry.note and "torch (1 thread)" in entry.note
    if n > 1:
        assert f"torch ({n} threads), total " in entry.note


def test_the_gpu_check_runs_end_to_end_with_small_sizes_on_a_cpu(tmp_path):
    """kppaf bench --gpu is the check to run whenever a GPU is lent; here it runs on the CPU with small sizes
    (fp32 only) so that it is known to work before a GPU is there: both networks' forward times, training
    images/s, and kppaf train under torchrun with two processes (gloo)."""
    from kppaf_core.cli.bench_gpu import format_report, gpu_report

    r = gpu_report("cpu", quick=True, out_dir=tmp_path)
    assert {(x["network"], x["batch"], x["precision"]) for x in r["forward"]} == {
        (n, b, "fp32") for n in ("paper", "lite0") for b in (1, 2)}
    assert all(x["ms"] > 0 for x in r["forward"]) and all(x["images_per_s"] > 0 for x in r["train"])
    assert r["ddp"]["returncode"] == 0 and r["ddp"]["processes"] == 2, r["ddp"]
    assert r["ddp"]["last_line"].startswith("done:")
    assert (tmp_path / "ddp_run" / "checkpoint.pt").is_file()
    text = format_report(r)
    assert "| paper | 1 | fp32 |" in text and "DDP: kppaf train under torchrun, 2 process(es)" in text


def test_the_gpu_check_without_a_gpu_is_a_clear_error(capsys):
    import torch

    from kppaf_core.cli.main import main

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    assert main(["bench", "--gpu"]) == 2
    assert "no CUDA device" in capsys.readouterr().err


def test_train_benchmark_times_one_thread_against_every_core():
    from kppaf_core.cli.bench import BENCHMARKS

    entry = BENCHMARKS["train"](True)
    assert entry.name == "train_ms_per_image_1_thread" and entry.baseline_name.startswith("train_ms_per_image_")
    assert entry.value > 0 and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)


def test_adds_benchmark_reports_ms_per_pose_against_the_rebuilt_tree():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_metrics import bench_adds

    assert "adds" in BENCHMARKS
    entry = bench_adds(quick=True)
    assert entry.name == "adds_per_pose_2600pts" and entry.unit == "ms" and entry.target == 0.5
    assert 0 < entry.value < 1000 and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert "poses" in entry.note


@pytest.mark.slow  # half a minute: 4 rendered 640x480 frames, evaluated five times
def test_eval_benchmark_times_batched_evaluation_against_the_per_image_path():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_eval import bench_eval
    from kppaf_core.config import EVAL_BATCH_SIZE

    assert "eval" in BENCHMARKS
    entry = bench_eval(quick=True)
    assert entry.name == f"eval_ms_per_frame_batch{EVAL_BATCH_SIZE}" and entry.unit == "ms"
    assert entry.value > 0 and entry.baseline_value > 0 and entry.baseline_name == "eval_per_image_path"
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert "4 frames" in entry.note and all(f"batch {b} " in entry.note for b in (1, 2, 4, 8))
    assert f"with torch on {os.cpu_count()} threads" in entry.note


@pytest.mark.slow  # about 20 s: 4 rendered frames scored six times
def test_scoring_benchmark_times_batched_background_scoring_against_one_frame_at_a_time():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_web import bench_inspect_scoring
    from kppaf_core.config import EVAL_BATCH_SIZE

    assert "scoring" in BENCHMARKS
    entry = bench_inspect_scoring(quick=True)
    assert entry.name == f"inspect_scoring_ms_per_frame_batch{EVAL_BATCH_SIZE}" and entry.unit == "ms"
    assert entry.baseline_name == "inspect_scoring_one_frame_at_a_time" and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert "4 frames" in entry.note and f"batches of {EVAL_BATCH_SIZE} " in entry.note


def test_the_author_start_benchmark_times_the_command_against_the_texture_first_start():
    from kppaf_core.cli.bench import BENCHMARKS

    entry = BENCHMARKS["author"](True)
    assert entry.name == "author_start_to_gui" and entry.unit == "s" and entry.target == 3.0
    assert entry.value > 0 and entry.baseline_value > 0 and entry.baseline_name == "texture_first_no_background"
    # Where the time goes, before the GUI and after it.
    assert "mesh load" in entry.note and "texture upload" in entry.note and "symmetries" in entry.note
