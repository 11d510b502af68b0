"""Benchmark: the throughput of ``kppaf eval`` (read, predict, score every frame of a split) with frames
batched through the network and the next batch's images read in the background, against the per-image path
(read a frame, predict it, score it, then the next) in the same run.

The shipped demo box model (torch, one thread) on rendered 640x480 frames of its held-out test set (seed
1000); VSD off, so that the figure is of the network and the pipeline around it, not of VSD's rendering.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry, torch_threads

BATCH_SIZES = (1, 2, 4, 8)


def _per_image(predictor, frames, ds):
    """The path before batching: each frame read, predicted and scored in turn."""
    from kppaf_core.evaluation.evaluate import _score_frames, object_models

    models = object_models(ds, [o.obj_id for o in predictor.objects],
                           specs={o.obj_id: o for o in predictor.objects})

    def estimate(frame):
        rgb = frame.load_rgb()
        pred = predictor(rgb, frame.K)
        return pred.instances, pred.timings_ms["total"] / 1e3, rgb.shape[1], pred.timings_ms

    return _score_frames(frames, map(estimate, frames), models, progress=False, vsd=False, min_visib=0.0)


def _ms_per_frame(fn, n_frames: int, repeats: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / n_frames * 1e3, result


def bench_eval(quick: bool = False) -> BenchEntry:
    """Milliseconds per frame of an evaluation at the default batch size of ``kppaf eval``, torch on one
    thread; baseline: the per-image path. The note gives frames/s at each batch size, and at the default
    batch size with torch on every CPU."""
    from kppaf_core.cli.bench_web import make_bench_dataset
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.config import EVAL_BATCH_SIZE
    from kppaf_core.data.bop import BopDataset
    from kppaf_core.evaluation.evaluate import evaluate_frames
    from kppaf_core.inference.predict import Predictor

    n_frames, repeats = (4, 1) if quick else (16, 3)
    cpus = os.cpu_count() or 1
    with torch_threads(1), tempfile.TemporaryDirectory(prefix="kppaf-bench-eval-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", n_frames)
        ds = BopDataset(root)
        frames = [f for split in ds.splits() for f in ds.frames(split)]
        predictor = Predictor.from_checkpoint(demo_model_path("box"))
        _per_image(predictor, frames[:1], ds)  # warm-up
        base, want = _ms_per_frame(lambda: _per_image(predictor, frames, ds), len(frames), repeats)
        rates = {}
        for b in sorted({*BATCH_SIZES, EVAL_BATCH_SIZE}):
            rates[b], got = _ms_per_frame(lambda b=b: evaluate_frames(predictor, frames, ds, batch_size=b),
                                          len(frames), repeats)
            _same_table(got, want, b)
        with torch_threads(cpus):
            all_cores, _ = _ms_per_frame(lambda: evaluate_frames(predictor, frames, ds), len(frames), repeats)
    value = rates[EVAL_BATCH_SIZE]
    note = (f"{len(frames)} frames, demo box model (inputs {predictor.input_hw} at scales "
            f"{'+'.join(f'{s:g}' for s in predictor.decode_cfg.scales)}); frames/s per-image path "
            f"{1e3 / base:.1f}, batched: " + ", ".join(f"batch {b} {1e3 / ms:.1f}" for b, ms in rates.items())
            + f"; batch {EVAL_BATCH_SIZE} with torch on {cpus} threads {1e3 / all_cores:.1f}")
    return BenchEntry(f"eval_ms_per_frame_batch{EVAL_BATCH_SIZE}", value, "ms", None, "eval_per_image_path",
                      base, base / value, note=note)


def _same_table(got, want, batch_size: int) -> None:
    """The benchmark times equal work: batching changes no score beyond float noise."""
    a, b = got.table(), want.table()
    for obj, row in b.items():
        for col, v in row.items():
            if not np.isclose(a[obj][col], v, rtol=0, atol=0.05, equal_nan=True):
                raise AssertionError(f"batch size {batch_size}: obj {obj} {col} {a[obj][col]} != {v} per image")
