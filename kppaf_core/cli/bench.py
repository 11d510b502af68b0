"""Benchmarks: each figure is measured together with a baseline in the same run, and reported with the
ratio, because the machines this runs on are shared and noisy (absolute times mean little). The baselines
are the plain implementations in ``kppaf_core.reference``, which each benchmark first checks agree with the
fast code on its input.

Run with ``kppaf bench [--quick] [--json FILE]``. Timings are single-threaded medians.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Callable, Iterator

import numpy as np


@dataclass(frozen=True)
class BenchEntry:
    name: str
    value: float
    unit: str
    target: float | None
    baseline_name: str
    baseline_value: float
    ratio: float  # baseline / value: how many times faster than the baseline
    note: str = ""
    """What the figure is of, in words (input sizes, the cost of each stage), printed beneath it."""
    min_ratio: float | None = None
    """A second target: at least this many times faster than the baseline."""

    def as_dict(self) -> dict:
        return asdict(self)

    def meets_target(self) -> bool | None:
        if self.target is None and self.min_ratio is None:
            return None
        return ((self.target is None or self.value <= self.target)
                and (self.min_ratio is None or self.ratio >= self.min_ratio))


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` inside, restored after (threadpoolctl does not reach torch's
    pool): the benchmarks that run a network hold it to one thread, as the others are."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm up caches and lazy imports
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def bench_fps(quick: bool = False) -> BenchEntry:
    """8 keypoints from 1,000,000 surface samples (target: at most 50 ms on one core)."""
    import trimesh

    from kppaf_core.objects.fps import farthest_point_sampling
    from kppaf_core.objects.mesh import sample_surface
    from kppaf_core.reference import fps_reference

    mesh = trimesh.creation.box(extents=(120.0, 80.0, 50.0))
    pts, _ = sample_surface(mesh.subdivide().subdivide(), 1_000_000, seed=0)
    pts32 = pts.astype(np.float32)
    start = np.zeros(3)
    ours = farthest_point_sampling(pts32, 8, start=start)
    if not np.array_equal(ours, fps_reference(pts, 8, start)):
        # Both pick by exact argmax; float32 vs float64 can only differ on near-ties.
        raise AssertionError("FPS and its reference disagree on the benchmark points")
    repeats = 3 if quick else 11
    value = median_ms(lambda: farthest_point_sampling(pts32, 8, start=start), repeats)
    base = median_ms(lambda: fps_reference(pts, 8, start), max(2, repeats // 3))
    return BenchEntry("fps_8_of_1M", value, "ms", 50.0, "fps_reference_float64", base, base / value)


def _lazy(module: str, name: str) -> Callable[[bool], BenchEntry]:
    """A benchmark defined in another module (which imports this one for BenchEntry)."""
    def run(quick: bool) -> BenchEntry:
        import importlib

        return getattr(importlib.import_module(module), name)(quick)

    return run


# A benchmark gives one entry, or several measured in one run (synth: the table frame and Mitsuba's).
BENCHMARKS: dict[str, Callable[[bool], BenchEntry | list[BenchEntry]]] = {
    "decode": _lazy("kppaf_core.cli.bench_decode", "bench_decode"),
    "decode21": _lazy("kppaf_core.cli.bench_decode", "bench_decode21"),
    "labels": _lazy("kppaf_core.cli.bench_labels", "bench_labels"),
    "labels21": _lazy("kppaf_core.cli.bench_labels", "bench_labels21"),
    "adds": _lazy("kppaf_core.cli.bench_metrics", "bench_adds"),
    "fps": bench_fps,
    "render": _lazy("kppaf_core.cli.bench_render", "bench_render"),
    "synth": _lazy("kppaf_core.cli.bench_render", "bench_synth"),  # the table frame, and Mitsuba's
    "synth_mitsuba": _lazy("kppaf_core.cli.bench_render", "bench_synth_mitsuba"),
    "click": _lazy("kppaf_core.cli.bench_app", "bench_click"),
    "author": _lazy("kppaf_core.cli.bench_app", "bench_author_start"),
    "inspect": _lazy("kppaf_core.cli.bench_web", "bench_inspect"),
    "inspect50": _lazy("kppaf_core.cli.bench_web", "bench_inspect_concurrent"),
    "inspect_decode": _lazy("kppaf_core.cli.bench_web", "bench_inspect_decode_load"),
    "scoring": _lazy("kppaf_core.cli.bench_web", "bench_inspect_scoring"),
    "pnp": _lazy("kppaf_core.cli.bench_pnp", "bench_pnp_first_call"),
    "train": _lazy("kppaf_core.cli.bench_train", "bench_train"),
    "train_frozen": _lazy("kppaf_core.cli.bench_train", "bench_train_frozen"),
    "predict": _lazy("kppaf_core.cli.bench_predict", "bench_predict"),
    "predict1": _lazy("kppaf_core.cli.bench_predict", "bench_predict_one_scale"),
    "predict_native": _lazy("kppaf_core.cli.bench_predict", "bench_predict_native"),
    "scale": _lazy("kppaf_core.cli.bench_scale", "bench_scale"),
    "predict_all": _lazy("kppaf_core.cli.bench_predict", "bench_predict_all_cores"),
    "eval": _lazy("kppaf_core.cli.bench_eval", "bench_eval"),
}


def run(names: list[str] | None = None, *, quick: bool = False) -> list[BenchEntry]:
    """Run the named benchmarks (all by default) on one thread."""
    from threadpoolctl import threadpool_limits

    selected = names or list(BENCHMARKS)
    unknown = [n for n in selected if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmarks {unknown}; choose from {list(BENCHMARKS)}")
    out: list[BenchEntry] = []
    with threadpool_limits(1):
        for n in selected:
            entry = BENCHMARKS[n](quick)
            out += entry if isinstance(entry, list) else [entry]
    return out
