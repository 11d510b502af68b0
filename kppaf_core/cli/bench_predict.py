"""Benchmark: the whole prediction of one object on a 640x480 image (read the PNG, letterbox, network, decode,
PnP) with the network exported to ONNX and run by ONNX Runtime on one thread, against torch eager on one
thread, in the same run (the calls alternate, so that the load of a shared machine falls on both alike).

The shipped demo box model on a rendered 640x480 frame of its held-out test set (seed 1000). Three entries: the
model as shipped (decode scales 1.0 and 1.5: network inputs 240x320 and 360x480, two passes), one scale
(240x320, one pass), and one scale on all cores (ONNX Runtime and torch with as many threads as the machine has
CPUs, against the same baseline: torch eager on one thread). Each entry's note gives the median cost of every
stage.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry, torch_threads

STAGES = ("read", "preprocess", "network", "peaks_grouping", "pnp")


def _one_call(predictor, image: Path, K: np.ndarray) -> tuple[float, dict[str, float], list]:
    import cv2

    t0 = time.perf_counter()
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    t1 = time.perf_counter()
    pred = predictor(rgb, K)
    total = (time.perf_counter() - t0) * 1e3
    return total, {"read": (t1 - t0) * 1e3, **pred.timings_ms}, pred.instances


def _compare(a, b) -> None:
    """The benchmark times equal work: both backends find the same instances and poses."""
    if len(a) != len(b) or any(x.has_pose != y.has_pose for x, y in zip(a, b)):
        raise AssertionError("torch and ONNX Runtime predict different instances on the benchmark frame")
    for x, y in zip(a, b):
        if x.has_pose and not np.allclose(x.t_cam_obj_mm, y.t_cam_obj_mm, atol=1e-2):
            raise AssertionError("torch and ONNX Runtime predict different poses on the benchmark frame")


def _stages(timings: list[dict[str, float]]) -> dict[str, float]:
    return {s: float(np.median([t.get(s, 0.0) for t in timings])) for s in STAGES}


def _entry(quick: bool, *, one_scale: bool, threads: int = 1) -> BenchEntry:
    """ONNX Runtime on ``threads`` threads against torch eager on one thread (and, for ``threads > 1``, torch
    on ``threads`` threads, in the note), the calls alternating."""
    import torch

    from kppaf_core.cli.bench_web import make_bench_dataset
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.data.bop import BopDataset
    from kppaf_core.inference.onnx_model import export_onnx
    from kppaf_core.inference.predict import Predictor, scaled_hw

    repeats = 5 if quick else 21
    with tempfile.TemporaryDirectory(prefix="kppaf-bench-predict-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", 1)
        ds = BopDataset(root)
        frame = next(f for split in ds.splits() for f in ds.frames(split))
        image = root / frame.split / f"{frame.scene_id:06d}" / "rgb" / f"{frame.im_id:06d}.png"
        onnx_file, _ = export_onnx(demo_model_path("box"), Path(tmp) / "box.onnx")
        torch_pred = Predictor.from_checkpoint(demo_model_path("box"))
        onnx_pred = Predictor.from_onnx(onnx_file, threads=threads)
        if one_scale:
            torch_pred.decode_cfg = onnx_pred.decode_cfg = dataclasses.replace(torch_pred.decode_cfg, scales=(1.0,))
        cfg = torch_pred.decode_cfg
        sizes = "+".join("x".join(map(str, scaled_hw(torch_pred.input_hw, s, cfg.peaks.stride))) for s in cfg.scales)
        _compare(_one_call(torch_pred, image, frame.K)[2], _one_call(onnx_pred, image, frame.K)[2])  # and warm-up
        arms = [("onnx", onnx_pred, threads), ("torch", torch_pred, 1)]
        if threads > 1:
            arms.append(("torch_all", torch_pred, threads))
        totals: dict[str, list[float]] = {name: [] for name, _, _ in arms}
        stages: dict[str, list[dict[str, float]]] = {name: [] for name, _, _ in arms}
        for _ in range(repeats):
            for name, pred, n in arms:
                torch.set_num_threads(n)
                total, timings, _ = _one_call(pred, image, frame.K)
                totals[name].append(total)
                stages[name].append(timings)
        torch.set_num_threads(1)
    value, base = float(np.median(totals["onnx"])), float(np.median(totals["torch"]))
    st = {name: _stages(t) for name, t in stages.items()}
    passes = len(cfg.scales)
    label = {"onnx": f"ONNX Runtime ({threads} thread{'s' if threads > 1 else ''})", "torch": "torch (1 thread)",
             "torch_all": f"torch ({threads} threads), total {np.median(totals.get('torch_all', [0])):.1f}"}
    note = (f"demo box model, network input {sizes} ({passes} pass{'es' if passes > 1 else ''}); stages (ms), "
            + "; ".join(f"{label[name]}: " + ", ".join(f"{s} {st[name][s]:.1f}" for s in STAGES) for name in st))
    return BenchEntry(f"predict_640x480_onnx_{threads}t_in{sizes}", value, "ms", 50.0, "predict_torch_eager_1t",
                      base, base / value, note=note, min_ratio=2.0)


def bench_predict(quick: bool = False) -> BenchEntry:
    """The whole prediction of one object per 640x480 image with the demo box model as shipped (two scales),
    ONNX Runtime on one thread (target: at most 50 ms and at least 2x faster than the baseline); baseline:
    torch eager on one thread, the same calls, alternating."""
    with torch_threads(1):
        return _entry(quick, one_scale=False)


def bench_predict_one_scale(quick: bool = False) -> BenchEntry:
    """As ``bench_predict``, at one scale (network input 240x320, one pass)."""
    with torch_threads(1):
        return _entry(quick, one_scale=True)


def bench_predict_all_cores(quick: bool = False) -> BenchEntry:
    """As ``bench_predict_one_scale`` with ONNX Runtime on every CPU of the machine (torch too, in the note);
    the baseline is still torch on one thread."""
    with torch_threads(1):
        return _entry(quick, one_scale=True, threads=os.cpu_count() or 1)


def bench_predict_native(quick: bool = False) -> BenchEntry:
    """The whole prediction of one object per 640x480 image on the whole frame at its own resolution (network
    input 480x640, one pass: what a model trained with --data.native-crops runs), ONNX Runtime on one thread;
    baseline: today's single pass, the same ONNX model at the training input 240x320, the calls alternating
    (target: at most 50 ms)."""
    from kppaf_core.cli.bench_web import make_bench_dataset
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.data.bop import BopDataset
    from kppaf_core.inference.onnx_model import export_onnx
    from kppaf_core.inference.predict import Predictor

    repeats = 5 if quick else 21
    with torch_threads(1), tempfile.TemporaryDirectory(prefix="kppaf-bench-native-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", 1)
        ds = BopDataset(root)
        frame = next(f for split in ds.splits() for f in ds.frames(split))
        image = root / frame.split / f"{frame.scene_id:06d}" / "rgb" / f"{frame.im_id:06d}.png"
        onnx_file, info = export_onnx(demo_model_path("box"), Path(tmp) / "box.onnx")
        if not info.dynamic_hw:
            raise AssertionError(f"{onnx_file}: exported for {info.input_hw} only; the native benchmark needs any size")
        one = dataclasses.replace(info.decode, scales=(1.0,))
        arms = {"native": Predictor.from_onnx(onnx_file, threads=1,
                                              decode_cfg=dataclasses.replace(one, input_hw=(480, 640))),
                "single": Predictor.from_onnx(onnx_file, threads=1, decode_cfg=one)}
        for pred in arms.values():  # warm-up
            _one_call(pred, image, frame.K)
        totals: dict[str, list[float]] = {name: [] for name in arms}
        stages: dict[str, list[dict[str, float]]] = {name: [] for name in arms}
        for _ in range(repeats):
            for name, pred in arms.items():
                total, timings, _ = _one_call(pred, image, frame.K)
                totals[name].append(total)
                stages[name].append(timings)
    value, base = float(np.median(totals["native"])), float(np.median(totals["single"]))
    st = {name: _stages(t) for name, t in stages.items()}
    label = {"native": "480x640", "single": "240x320"}
    note = ("demo box model, ONNX Runtime (1 thread), one pass; stages (ms), "
            + "; ".join(f"{label[n]}: " + ", ".join(f"{s} {st[n][s]:.1f}" for s in STAGES) for n in st))
    return BenchEntry("predict_640x480_onnx_1t_native_in480x640", value, "ms", 50.0, "predict_onnx_1t_in240x320",
                      base, base / value, note=note)
