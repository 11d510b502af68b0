"""Tests for `kppaf bench --only inspect50` (kppaf_core/cli/bench_web.py): its load clients and its entry.

The figures themselves are printed by `kppaf bench`; these tests hold the benchmark to what it claims to
measure (every request answered and counted, the fields of the entry consistent), not to a speed.
"""

from __future__ import annotations

import pytest

from kppaf_core.cli.bench_web import MIX, _request, run_clients


@pytest.fixture(scope="module")
def ground_truth_server(tmp_path_factory):
    """A real uvicorn server of a tiny ground-truth-only set (no network): fast to start and to answer."""
    from dataset_factory import write_tiny_bop

    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    tiny = write_tiny_bop(tmp_path_factory.mktemp("load") / "bop")
    app = create_app(tiny.root, splits=["test"])
    with ServerThread(app) as srv:
        yield srv, [r.id for r in app.state.inspector.refs]


def test_the_load_clients_time_every_request_of_every_client(ground_truth_server):
    srv, ids = ground_truth_server
    requests = [_request("overlay", i) for i in ids] + [_request("thumbnail", i) for i in ids]
    times = run_clients(srv.url, requests, clients=7, per_client=5)
    assert len(times) == 7 * 5
    assert all(0 <= i < len(requests) and 0 < t < 60 for i, t in times)
    # Client c starts at requests[c] and goes on in turn: each request index is sent this many times.
    sent = [(c + k) % len(requests) for c in range(7) for k in range(5)]
    assert sorted(i for i, _ in times) == sorted(sent)


def test_the_load_clients_fail_on_an_answer_other_than_200(ground_truth_server):
    srv, ids = ground_truth_server
    requests = [_request("overlay", ids[0]), ("GET", "/api/frames/test-000099-000001/overlay", None)]
    with pytest.raises(RuntimeError, match="HTTP 404"):
        run_clients(srv.url, requests, clients=3, per_client=2)
    with pytest.raises(RuntimeError, match="409"):  # no network: decode is refused
        run_clients(srv.url, [_request("decode", ids[0])], clients=2, per_client=1)


def test_the_mix_is_what_the_page_asks_for_a_frame():
    assert MIX == ("overlay", "heatmap", "paf", "decode", "thumbnail", "image")
    method, path, body = _request("decode", "test-000001-000005")
    assert (method, path) == ("POST", "/api/frames/test-000001-000005/decode") and body == b'{"models": [null]}'
    assert _request("paf", "x-000001-000002") == ("GET", "/api/frames/x-000001-000002/paf?obj_id=1", None)


@pytest.mark.slow  # about 15 s: renders 4 frames, starts a server, five rounds of requests from child processes
def test_the_inspect50_entry_holds_the_overlay_p95_of_50_clients_against_one():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_web import bench_inspect_concurrent

    assert "inspect50" in BENCHMARKS
    entry = bench_inspect_concurrent(quick=True)
    assert entry.name == "inspect_overlay_p95_50_clients" and entry.unit == "ms" and entry.target == 100.0
    assert entry.baseline_name == "overlay_p95_one_client"
    assert entry.value > 0 and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert "50 clients" in entry.note and "over 4 frames" in entry.note
    assert "mixed requests p95" in entry.note and all(f"{kind} " in entry.note for kind in MIX)
    assert "cold server" in entry.note and f"one client {entry.baseline_value:.1f} ms" in entry.note


@pytest.mark.slow  # about a minute: renders 4 frames, starts two servers, 50 clients on each
def test_the_decode_load_entry_holds_the_pools_decode_p95_against_one_decode_thread():
    from kppaf_core.cli.bench import BENCHMARKS
    from kppaf_core.cli.bench_web import bench_inspect_decode_load

    assert "inspect_decode" in BENCHMARKS
    entry = bench_inspect_decode_load(quick=True)
    assert entry.name == "inspect_decode_p95_50_clients" and entry.unit == "ms" and entry.target == 500.0
    assert entry.baseline_name == "decode_p95_one_thread"
    assert entry.value > 0 and entry.baseline_value > 0
    assert entry.ratio == pytest.approx(entry.baseline_value / entry.value)
    assert "decode processes: overlay p95" in entry.note and "one decode thread: decode p95" in entry.note
