"""Benchmark: the first PnP of a process, after ``pnp.warm_up`` (what ``Predictor`` runs when it loads),
against the first PnP of a process without it; each in a fresh interpreter, the median of several."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from kppaf_core.cli.bench import BenchEntry

_CHILD = """
import json, time, numpy as np
from kppaf_core.inference import pnp
rng = np.random.default_rng(0)
K = np.array([[1066.0, 0, 320], [0, 1066, 240], [0, 0, 1]])
X = rng.uniform(-50, 50, (8, 3))
p = X + [10.0, 20.0, 800.0]
uv = p[:, :2] / p[:, 2:] * 1066 + [320, 240] + rng.normal(0, 0.5, (8, 2))
uv[2] += 30.0
if {warm}:
    pnp.warm_up()
times = []
for _ in range(11):
    t0 = time.perf_counter()
    pnp.solve_pnp(uv, X, K)
    times.append((time.perf_counter() - t0) * 1e3)
print(json.dumps({{"first": times[0], "warm": float(np.median(times[1:]))}}))
"""


def _first_call_ms(warm: bool, runs: int) -> tuple[float, float]:
    firsts, warms = [], []
    for _ in range(runs):
        out = subprocess.run([sys.executable, "-c", _CHILD.format(warm=warm)], capture_output=True, text=True,
                             check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        r = json.loads(out.stdout.strip().splitlines()[-1])
        firsts.append(r["first"])
        warms.append(r["warm"])
    return float(np.median(firsts)), float(np.median(warms))


def bench_pnp_first_call(quick: bool = False) -> BenchEntry:
    """The first PnP (8 keypoints, one outlier) of a process whose predictor warmed OpenCV up, in ms; baseline:
    the first PnP of a process that did not (it pays for importing and initialising OpenCV). Target: 1 ms (a
    warm call costs about 0.5-0.8 ms here)."""
    runs = 3 if quick else 7
    value, _ = _first_call_ms(True, runs)
    base, _ = _first_call_ms(False, runs)
    return BenchEntry("pnp_first_call_after_warm_up", value, "ms", 1.0, "pnp_first_call_cold", base, base / value)
