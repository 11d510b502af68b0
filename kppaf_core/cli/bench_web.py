"""Benchmarks of the inspection server: how fast a frame's overlay data comes back from a real uvicorn
server, with the network output cached (what browsing is) against the same requests with nothing cached
(the network, decoding, scoring and projections run on every request); and the same overlays with 50 clients
asking at once, against one client (``bench_inspect_concurrent``).

640x480 frames of the demo box rendered by ``kppaf_core.data.synth`` (seed 1000, never seen in training) and
the shipped demo box model; requests over keep-alive connections (one per client), timed end to end
(request sent to body read).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry, torch_threads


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
    with torch_threads(1), tempfile.TemporaryDirectory(prefix="kppaf-bench-inspect-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", 4 if quick else 8)
        value, base = _overlay_p95_ms(root, quick)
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


# -- 50 clients at once ------------------------------------------------------------------------------------

CLIENTS = 50
MIX = ("overlay", "heatmap", "paf", "decode", "thumbnail", "image")
"""The requests of the mixed load, in the order each client sends them (what the page asks for a frame)."""
_JSON = {"Content-Type": "application/json"}


def _request(kind: str, frame_id: str) -> tuple[str, str, bytes | None]:
    """(method, path, body) of one request of the page's for a frame (``kind`` one of ``MIX``)."""
    base = f"/api/frames/{frame_id}/"
    if kind in ("heatmap", "paf"):
        return "GET", f"{base}{kind}?obj_id=1", None
    if kind == "decode":
        return "POST", base + "decode", b'{"models": [null]}'
    return "GET", base + kind, None


def run_clients(url: str, requests: list[tuple[str, str, bytes | None]], clients: int, per_client: int,
                *, busy_ok: bool = False) -> list[tuple[int, float]]:
    """``clients`` threads, each with its own keep-alive connection to ``url`` (opened before any of them
    starts, not timed), each sending ``per_client`` requests, the next when the previous has answered (client
    ``c`` starts at ``requests[c]`` and goes on in turn). Returns (index in ``requests``, seconds from
    sending to the whole body read) per request; ``RuntimeError`` for an answer other than 200. With
    ``busy_ok`` a 503 (a full decode pool) is no failure: its time is given as -1 and the client waits the
    answer's Retry-After before its next request, as the page does.

    stdlib ``http.client``: httpx costs 0.8 ms of CPU per request alone and 2.5 to 5 ms with 50 threads, more
    than the server spends, so the figure would be the client's. Run it in a process of its own
    (``_clients_in_child``) so that its threads do not take the server's GIL.
    """
    import http.client
    import threading
    from urllib.parse import urlsplit

    u = urlsplit(url)
    out: list[tuple[int, float]] = []
    errors: list[str] = []
    start = threading.Barrier(clients)

    def client(c: int) -> None:
        conn = http.client.HTTPConnection(u.hostname, u.port, timeout=300)
        try:
            conn.connect()
            start.wait()
            for k in range(per_client):
                i = (c + k) % len(requests)
                method, path, body = requests[i]
                headers = _JSON if body is not None else {}
                t0 = time.perf_counter()
                conn.request(method, path, body=body, headers=headers)
                r = conn.getresponse()
                data = r.read()
                dt = time.perf_counter() - t0
                if busy_ok and r.status == 503:
                    out.append((i, -1.0))
                    time.sleep(float(r.getheader("Retry-After") or 1))
                    continue
                if r.status != 200 or not data:
                    errors.append(f"{method} {path}: HTTP {r.status} {data[:200]!r}")
                    return
                out.append((i, dt))
        except (OSError, threading.BrokenBarrierError) as err:
            errors.append(f"client {c}: {err!r}")
            start.abort()
        finally:
            conn.close()

    threads = [threading.Thread(target=client, args=(c,)) for c in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise RuntimeError(f"{len(errors)} of {clients} clients failed, e.g. {errors[0]}")
    return out


def _load_process() -> None:
    """The load process's main: ``run_clients`` on the JSON arguments of stdin, its result as JSON on stdout
    (``{"error": message}`` on failure)."""
    import json
    import sys

    url, requests, clients, per_client, busy_ok = json.load(sys.stdin)
    requests = [(m, p, b.encode() if b is not None else None) for m, p, b in requests]
    try:
        result = {"times": run_clients(url, requests, clients, per_client, busy_ok=busy_ok)}
    except RuntimeError as err:
        result = {"error": str(err)}
    json.dump(result, sys.stdout)


def _clients_in_child(url: str, requests: list, clients: int, per_client: int, *, busy_ok: bool = False,
                      ) -> list[tuple[int, float]]:
    """``run_clients`` in a fresh Python process (so that its threads do not take the server's GIL)."""
    import json
    import subprocess
    import sys

    args = [url, [(m, p, b.decode() if b is not None else None) for m, p, b in requests], clients, per_client,
            busy_ok]
    proc = subprocess.run([sys.executable, "-c", "from kppaf_core.cli.bench_web import _load_process; "
                           "_load_process()"], input=json.dumps(args), capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(f"the load process exited with {proc.returncode}: {proc.stderr.strip()[-500:]}")
    result = json.loads(proc.stdout)
    if "error" in result:
        raise RuntimeError(f"the load process failed: {result['error']}")
    return [(int(i), float(t)) for i, t in result["times"]]


def _p95(seconds: list[float]) -> float:
    return float(np.percentile(seconds, 95) * 1e3)


def bench_inspect_concurrent(quick: bool = False) -> BenchEntry:
    """p95 of GET /api/frames/{id}/overlay with 50 clients at once, warm (every frame scored; target: at
    most 100 ms); baseline: one client's overlay p95 in the same run. The note gives the p95 of the mixed
    requests (``MIX``, each kind's too) and of a cold server's overlays (the network runs for each frame
    while 50 clients wait for them)."""
    with torch_threads(1), tempfile.TemporaryDirectory(prefix="kppaf-bench-inspect50-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", 4 if quick else 8)
        m = _concurrent_p95_ms(root, quick)
    kinds = ", ".join(f"{k} {m['mix_' + k]:.0f}" for k in MIX)
    note = (f"{CLIENTS} clients, each sending its next request when the previous answered, over {m['frames']} "
            f"frames; mixed requests p95 {m['mix']:.0f} ms ({kinds}); cold server (nothing computed yet) "
            f"overlay p95 {m['cold']:.0f} ms; one client {m['single']:.1f} ms")
    return BenchEntry(f"inspect_overlay_p95_{CLIENTS}_clients", m["overlay"], "ms", 100.0,
                      "overlay_p95_one_client", m["single"], m["single"] / m["overlay"], note=note)


def _concurrent_p95_ms(root: Path, quick: bool) -> dict[str, float]:
    """The p95s (ms) of one server on ``root``: ``cold``, ``single``, ``overlay``, ``mix`` and ``mix_KIND``."""
    import httpx

    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.data.bop import BopDataset
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    app = create_app(root, checkpoints=[demo_model_path("box")], splits=BopDataset(root).splits())
    insp = app.state.inspector
    ids = [r.id for r in insp.refs]
    if insp.image_hw(insp.ref(ids[0])) != (480, 640):
        raise AssertionError("the benchmark frames are not 640x480")
    overlays = [_request("overlay", i) for i in ids]
    mix = [_request(k, i) for i in ids for k in MIX]
    per_client = 6 if quick else 40
    out: dict[str, float] = {"frames": len(ids)}
    with ServerThread(app) as srv:
        cold = _clients_in_child(srv.url, overlays, CLIENTS, len(ids))  # the background scoring runs too
        out["cold"] = _p95([t for _, t in cold])
        if not insp.wait_scored(timeout=300):
            raise RuntimeError("the inspection server did not score its frames within 300 s")
        with httpx.Client(base_url=srv.url, timeout=60) as client:  # every map PNG made once: warm
            for method, path, body in mix:
                client.request(method, path, content=body, headers=_JSON if body else None).raise_for_status()
        out["single"] = _p95([t for _, t in _clients_in_child(srv.url, overlays, 1, 30 if quick else 200)])
        out["overlay"] = _p95([t for _, t in _clients_in_child(srv.url, overlays, CLIENTS, per_client)])
        mixed = _clients_in_child(srv.url, mix, CLIENTS, per_client)
    out["mix"] = _p95([t for _, t in mixed])
    for n, kind in enumerate(MIX):
        out["mix_" + kind] = _p95([t for i, t in mixed if i % len(MIX) == n])
    return out


def bench_inspect_scoring(quick: bool = False) -> BenchEntry:
    """Milliseconds per frame of the inspection page's background scoring (every frame predicted, decoded and
    scored, from the board's start to its last frame) with frames batched through the network as ``kppaf
    eval`` batches them, the next batch's pass run while this one is scored; baseline: one frame at a time
    with nothing ahead (the path before batching), in the same run."""
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.config import EVAL_BATCH_SIZE
    from kppaf_core.data.bop import BopDataset
    from kppaf_web.inspector import Inspector

    n_frames, rounds = (4, 2) if quick else (32, 3)
    with torch_threads(1), tempfile.TemporaryDirectory(prefix="kppaf-bench-scoring-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", n_frames)
        splits = BopDataset(root).splits()
        ms: dict[int | None, list[float]] = {}
        for batch in (None, 1, EVAL_BATCH_SIZE) * rounds:  # alternating: the load falls on all alike
            insp = Inspector(root, checkpoints=[demo_model_path("box")], splits=splits, score_batch=batch)
            t0 = time.perf_counter()
            insp.start()
            if not insp.wait_scored(timeout=600):
                raise RuntimeError("the background scoring did not finish within 600 s")
            ms.setdefault(batch, []).append((time.perf_counter() - t0) / insp.num_frames * 1e3)
            insp.stop()
    value, base, one = min(ms[EVAL_BATCH_SIZE]), min(ms[None]), min(ms[1])
    return BenchEntry(f"inspect_scoring_ms_per_frame_batch{EVAL_BATCH_SIZE}", value, "ms", None,
                      "inspect_scoring_one_frame_at_a_time", base, base / value,
                      note=f"{n_frames} frames of 640x480, demo box model (two scales), torch on one thread; "
                           f"frames/s one at a time {1e3 / base:.1f}, batches of 1 with the next one's network "
                           f"pass ahead {1e3 / one:.1f}, batches of {EVAL_BATCH_SIZE} {1e3 / value:.1f}; "
                           f"the best of {rounds} runs each")


DECODE_LOAD = ("decode", "overlay")
"""The decode load's requests, in the order each client sends them: the decode debugger and the browsing."""


def bench_inspect_decode_load(quick: bool = False) -> BenchEntry:
    """p95 of POST /api/frames/{id}/decode with 50 clients sending decodes and overlays in turn, every frame's
    maps cached (target: at most 500 ms), decoded in ``decoding.DecodePool``'s processes (one per core, as
    ``kppaf inspect``); baseline: the same load on the server that decodes in one thread, in the same run.
    The note gives the overlays' p95 of both (target: at most 100 ms) and the decodes refused with 503."""
    from kppaf_web.decoding import default_decode_workers

    workers = max(1, default_decode_workers())
    with torch_threads(1), tempfile.TemporaryDirectory(prefix="kppaf-bench-decode-load-") as tmp:
        root = make_bench_dataset(Path(tmp) / "box640", 4 if quick else 8)
        base = _decode_load_p95_ms(root, 0, quick)
        pool = _decode_load_p95_ms(root, workers, quick)
    note = (f"{CLIENTS} clients, each sending decode then overlay of the next frame, over {pool['frames']} frames "
            f"with their maps cached; {workers} decode processes: overlay p95 {pool['overlay']:.0f} ms, "
            f"{pool['refused']} of {pool['decodes']} decodes answered 503; one decode thread: decode p95 "
            f"{base['decode']:.0f} ms, overlay p95 {base['overlay']:.0f} ms")
    return BenchEntry(f"inspect_decode_p95_{CLIENTS}_clients", pool["decode"], "ms", 500.0,
                      "decode_p95_one_thread", base["decode"], base["decode"] / pool["decode"], note=note)


def _decode_load_p95_ms(root: Path, workers: int, quick: bool) -> dict[str, float]:
    """The decode and overlay p95s (ms) of one server on ``root`` with ``workers`` decode processes (0: the
    single decode thread), warm; ``refused``: the decodes answered 503, ``decodes`` all sent."""
    import httpx

    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.data.bop import BopDataset
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    app = create_app(root, checkpoints=[demo_model_path("box")], splits=BopDataset(root).splits(),
                     decode_workers=workers)
    insp = app.state.inspector
    ids = [r.id for r in insp.refs]
    load = [_request(k, i) for i in ids for k in DECODE_LOAD]
    with ServerThread(app) as srv:
        if not insp.wait_scored(timeout=300):
            raise RuntimeError("the inspection server did not score its frames within 300 s")
        with httpx.Client(base_url=srv.url, timeout=120) as client:  # every overlay made, every worker started
            for method, path, body in load:
                client.request(method, path, content=body, headers=_JSON if body else None).raise_for_status()
        times = _clients_in_child(srv.url, load, CLIENTS, 6 if quick else 30, busy_ok=True)
    decodes = [t for i, t in times if i % len(DECODE_LOAD) == 0]
    answered = [t for t in decodes if t >= 0]
    return {"frames": len(ids), "decode": _p95(answered) if answered else float("inf"),
            "overlay": _p95([t for i, t in times if i % len(DECODE_LOAD) == 1]),
            "refused": len(decodes) - len(answered), "decodes": len(decodes)}
