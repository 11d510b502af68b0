"""Benchmark of the inspection server: how fast a frame's overlay data comes back from a real uvicorn
server, with the network output cached (what browsing is) against the same requests with nothing cached
(the network, decoding, scoring and projections run on every request).

640x480 frames of the demo box rendered by ``kppaf_core.data.synth`` (seed 1000, never seen in training) and
the shipped demo box model; requests over one keep-alive connection, timed end to end (request sent to JSON
read).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry


def _p95_ms(client, urls: list[str], repeats: int) -> float:
    times = []
    for n in range(repeats):
        url = urls[n % len(urls)]
        t0 = time.perf_counter()
        r = client.get(url)
        r.raise_for_status()
        r.json()
        times.append(time.perf_counter() - t0)
    return float(np.percentile(times, 95) * 1e3)


def make_bench_dataset(out: Path, frames: int) -> Path:
    """A 640x480 BOP test set of the demo box (``frames`` frames), rendered once into ``out``."""
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.config import SynthConfig
    from kppaf_core.data.synth import synthesize

    box_set = demo_model_path("box").parents[1] / "box.json"  # keypoint_sets/box.json beside demo_models/
    synthesize([box_set], out, frames=frames, seed=1000,
               cfg=SynthConfig(image_hw=(480, 640)))
    return out


def bench_inspect(quick: bool = False) -> BenchEntry:
    """p95 of GET /api/frames/{id}/overlay on 640x480 frames, predictions cached (target: at most 100 ms);
    baseline: the same requests with nothing cached (network per request), measured in the same run."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # single-threaded as the other benchmarks (threadpoolctl does not reach torch)
    try:
        with tempfile.TemporaryDirectory(prefix="kppaf-bench-inspect-") as tmp:
            root = make_bench_dataset(Path(tmp) / "box640", 4 if quick else 8)
            value, base = _overlay_p95_ms(root, quick)
    finally:
        torch.set_num_threads(threads)
    return BenchEntry("inspect_overlay_p95_640x480", value, "ms", 100.0, "overlay_uncached_network_per_request",
                      base, base / value)


def _overlay_p95_ms(root: Path, quick: bool) -> tuple[float, float]:
    """(cached, uncached) p95 in ms of the overlay requests of every frame of ``root``."""
    import httpx

    from kppaf_core.data.bop import BopDataset
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    ckpt = [demo_model_path("box")]
    splits = BopDataset(root).splits()
    app = create_app(root, checkpoints=ckpt, splits=splits)
    insp = app.state.inspector
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=60) as client:
        if not insp.wait_scored(timeout=300):
            raise RuntimeError("the inspection server did not score its frames within 300 s")
        ids = [f["id"] for f in client.get("/api/frames").json()["frames"]]
        if insp.image_hw(insp.ref(ids[0])) != (480, 640):
            raise AssertionError("the benchmark frames are not 640x480")
        urls = [f"/api/frames/{i}/overlay" for i in ids]
        _p95_ms(client, urls, len(urls))  # warm up
        value = _p95_ms(client, urls, 50 if quick else 200)

    base_app = create_app(root, checkpoints=ckpt, splits=splits, cache=False, precompute=False)
    with ServerThread(base_app) as srv, httpx.Client(base_url=srv.url, timeout=60) as client:
        _p95_ms(client, urls, 2)  # warm up
        base = _p95_ms(client, urls, 12 if quick else 40)
    return value, base
