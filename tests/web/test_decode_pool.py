"""The decode debugger's requests in worker processes (``web/decoding.DecodePool``): the same answers as a
decode in the server's thread, and a full pool answers 503 with Retry-After at once instead of queueing."""

from __future__ import annotations

import time

import httpx
import pytest
from conftest import REPO
from dataset_factory import write_tiny_bop

from kppaf_web.api import create_app
from kppaf_web.server import ServerThread

DEMO_BOX = REPO / "keypoint_sets" / "demo_models" / "box.pt"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_bop(tmp_path_factory.mktemp("pool") / "bop").root


def decode(client, frame_id: str, body: dict):
    return client.post(f"/api/frames/{frame_id}/decode", json=body)


def test_decodes_in_worker_processes_answer_as_in_the_servers_thread_and_a_full_pool_says_503(tiny):
    frames = ["test-000001-000001", "test-000001-000010", "test-000002-000000"]
    bodies = [{"models": [None]}, {"models": [{"peak_threshold": 0.5, "min_keypoints": 5}]}]
    answers = {}
    for workers in (0, 1):
        app = create_app(tiny, checkpoints=[DEMO_BOX], splits=["test"], decode_workers=workers, precompute=False)
        insp = app.state.inspector
        assert (insp.decode_pool is None) == (workers == 0)
        with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=120) as client:
            for f in frames:
                for n, body in enumerate(bodies):
                    r = decode(client, f, body)
                    assert r.status_code == 200, r.text
                    doc = r.json()
                    answers.setdefault((f, n), []).append({k: doc[k] for k in ("instances", "peaks", "params")})
            if workers:
                pool = insp.decode_pool
                assert pool.capacity == 3  # one running, two waiting
                for _ in range(pool.capacity):  # every place taken, as by decodes under way
                    assert pool._slots.acquire(blocking=False)
                t0 = time.perf_counter()
                r = decode(client, frames[0], bodies[0])
                assert r.status_code == 503 and r.headers["Retry-After"] == "1", r.text
                assert "decoding 3 requests already" in r.json()["message"]
                assert time.perf_counter() - t0 < 5  # refused at once, not queued
                # The load benchmark's clients count a 503 as a refusal (time -1) when told to, else fail.
                from kppaf_core.cli.bench_web import _request, run_clients

                assert run_clients(srv.url, [_request("decode", frames[0])], 2, 1, busy_ok=True) == [(0, -1.0)] * 2
                with pytest.raises(RuntimeError, match="HTTP 503"):
                    run_clients(srv.url, [_request("decode", frames[0])], 1, 1)
                pool._slots.release()
                assert decode(client, frames[0], bodies[0]).status_code == 200  # a place free again
                for _ in range(pool.capacity - 1):
                    pool._slots.release()
    for key, (in_thread, in_pool) in answers.items():
        assert in_thread == in_pool, key
