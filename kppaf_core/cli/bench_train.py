"""Benchmark: training throughput on a CPU, one torch thread per process (``OMP_NUM_THREADS=1``, what the
README runs) against torch's default thread count (every core), in the same run: ms per training image of the
default network (EfficientNet-Lite0, 3 stages, 240x320 input, batch 8; forward, the training loss, backward and
an AdamW step, timed as ``kppaf bench --gpu`` times it; the data loader is not in it). Each setting runs in a
fresh process so that neither inherits the other's thread pool."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from kppaf_core.cli.bench import BenchEntry

_CHILD = """
import json, torch
torch.set_num_threads({threads})
from kppaf_core.cli.bench_gpu import training_rates
(row,) = training_rates("cpu", input_hw=(240, 320), batch=8, steps={steps}, precisions=("fp32",), networks=("lite0",))
print(json.dumps({{"ms_per_image": 1e3 / row["images_per_s"]}}))
"""


def _ms_per_image(threads: int, steps: int) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", _CHILD.format(threads=threads, steps=steps)], capture_output=True,
                         text=True, check=True, env=env)
    return float(json.loads(out.stdout.strip().splitlines()[-1])["ms_per_image"])


def bench_train(quick: bool = False) -> BenchEntry:
    """ms per training image with one thread (value) and with torch's default, every core (baseline)."""
    steps = 3 if quick else 8
    value = _ms_per_image(1, steps)
    base = _ms_per_image(os.cpu_count() or 1, steps)
    return BenchEntry("train_ms_per_image_1_thread", value, "ms", None, f"train_ms_per_image_{os.cpu_count()}_threads",
                      base, base / value)
