"""Benchmark: training throughput on a CPU, one torch thread per process (``OMP_NUM_THREADS=1``, what the README
runs) against torch's default thread count (every core), in the same run: ms per training image of the default network
(EfficientNet-Lite0, 3 stages, 240x320 input, batch 8; forward, the training loss, backward and an AdamW
step; the data loader is not in it). Each setting runs in a fresh process so that neither inherits the
other's thread pool."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from kppaf_core.cli.bench import BenchEntry

_CHILD = """
import json, time, torch
torch.set_num_threads({threads})
from kppaf_core.config import ModelConfig
from kppaf_core.learning.model import OpenPoseNet
from kppaf_core.learning.train import stage_loss
net = OpenPoseNet(ModelConfig.lite0(num_keypoints=8, num_edges=12, num_classes=1, pretrained=False)).train()
opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
x = torch.rand(8, 3, 240, 320)
with torch.no_grad():
    hm, pf = net(x)
hm_gt, paf_gt = torch.zeros_like(hm[-1]), torch.zeros_like(pf[-1])
times = []
for n in range({steps} + 1):
    t0 = time.perf_counter()
    h, p = net(x)
    loss = stage_loss(h, p, hm_gt, paf_gt, fg_weight=10.0)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    if n:
        times.append(time.perf_counter() - t0)
times.sort()
print(json.dumps({{"ms_per_image": times[len(times) // 2] / 8 * 1e3, "threads": torch.get_num_threads()}}))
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
