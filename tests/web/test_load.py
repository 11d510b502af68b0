"""The inspection server under load, for correctness (the speed is `kppaf bench --only inspect50`): the
response bodies it keeps (overlays of scored frames, map PNGs) are the ones it would build per request, its
cache stays within its byte budget, nothing that can still change is kept, frame images are the files with
FileResponse's headers and ranges, and 50 clients at once get the answers that one client gets."""

from __future__ import annotations

import json
import random
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from web_support import BOX_CHECKPOINT, box_dataset, one_torch_thread, scored_box_server

from kppaf_web import encode
from kppaf_web.api import create_app
from kppaf_web.map_cache import ResponseCache
from kppaf_web.server import ServerThread


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """(server, app) of the session's demo-box set, every frame scored."""
    with scored_box_server(tmp_path_factory) as (srv, app):
        yield srv, app


@pytest.fixture(scope="module")
def client(served):
    with httpx.Client(base_url=served[0].url, timeout=120) as c:
        yield c


def frame_ids(client) -> list[str]:
    return [f["id"] for f in client.get("/api/frames").json()["frames"]]


def without_timings(overlay: dict) -> dict:
    """An overlay or a prediction without its timings (measured anew whenever the network or decoder runs)."""
    out = json.loads(json.dumps(overlay))
    (out["prediction"] if "prediction" in out else out).pop("timings_ms")
    return out


# ----------------------------------------------------------------------------------------------------------
# Kept bodies are the ones built per request


def test_a_kept_overlay_is_the_overlay_built_again_and_the_one_of_an_uncached_server(served, client, tmp_path_factory):
    _, app = served
    insp = app.state.inspector
    ids = frame_ids(client)
    served_bodies = {fid: client.get(f"/api/frames/{fid}/overlay").content for fid in ids}
    for fid in ids:
        kept = insp.cached("overlay", fid)
        assert kept is not None, fid  # scored: kept
        assert served_bodies[fid] == kept == insp.overlay(fid).model_dump_json().encode()

    # Nothing cached: the network, decoder and scoring run per request; the same overlays but for the timings
    # and the frame's line in the list (such a server keeps no score: its frames count as unscored).
    root = box_dataset(tmp_path_factory)
    bare = create_app(root, checkpoints=[BOX_CHECKPOINT], splits=insp.splits, cache=False, precompute=False)
    assert bare.state.inspector.responses is None
    with one_torch_thread(), ServerThread(bare) as srv, httpx.Client(base_url=srv.url, timeout=120) as c:
        for fid in ids:
            fresh, kept = without_timings(c.get(f"/api/frames/{fid}/overlay").json()), without_timings(
                json.loads(served_bodies[fid]))
            assert fresh.pop("frame")["scored"] is False and kept.pop("frame")["scored"] is True
            assert fresh == kept, fid
            assert bare.state.inspector.cached("overlay", fid) is None


def test_kept_map_pngs_are_the_encodings_of_the_frames_maps(served, client):
    _, app = served
    insp = app.state.inspector
    fid = frame_ids(client)[0]
    hm, pf = insp.networks.of_object(insp.ref(fid), 1)  # (K, Hm, Wm), (2E, Hm, Wm)
    for keypoint in (None, 0, hm.shape[0] - 1):
        params = {"obj_id": 1} if keypoint is None else {"obj_id": 1, "keypoint": keypoint}
        body = client.get(f"/api/frames/{fid}/heatmap", params=params).content
        assert body == encode.heatmap_png(hm, keypoint, obj_id=1) == insp.cached("heatmap", fid, 1, keypoint)
    for edge in (None, 0, pf.shape[0] // 2 - 1):
        params = {"obj_id": 1} if edge is None else {"obj_id": 1, "edge": edge}
        body = client.get(f"/api/frames/{fid}/paf", params=params).content
        assert body == encode.paf_png(pf, edge, obj_id=1) == insp.cached("paf", fid, 1, edge)
    # Errors are answered every time, and nothing is kept for them.
    for _ in range(2):
        r = client.get(f"/api/frames/{fid}/heatmap", params={"obj_id": 1, "keypoint": hm.shape[0]})
        assert r.status_code == 404 and f"0..{hm.shape[0] - 1}" in r.json()["message"]
    assert insp.cached("heatmap", fid, 1, hm.shape[0]) is None
    assert client.get(f"/api/frames/{fid}/heatmap", params={"obj_id": 7}).status_code == 404
    assert insp.cached("heatmap", fid, 7, None) is None


def test_an_overlay_that_is_never_scored_is_not_kept(tmp_path):
    from dataset_factory import write_tiny_bop

    tiny = write_tiny_bop(tmp_path / "bop")
    app = create_app(tiny.root, splits=["test"])  # ground truth only: the board keeps no frame
    insp = app.state.inspector
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url) as c:
        fid = frame_ids(c)[0]
        first = c.get(f"/api/frames/{fid}/overlay")
        assert first.status_code == 200 and first.json()["frame"]["scored"] is False
        assert insp.cached("overlay", fid) is None and len(insp.responses) == 0
        assert c.get(f"/api/frames/{fid}/overlay").content == first.content
        assert c.get("/api/frames/test-000099-000001/overlay").status_code == 404  # unknown ids still 404


def test_the_response_cache_stays_within_its_byte_budget_and_keeps_serving(served, client):
    srv, app = served
    insp = app.state.inspector
    ids = frame_ids(client)
    want = {fid: (client.get(f"/api/frames/{fid}/overlay").content,
                  client.get(f"/api/frames/{fid}/paf", params={"obj_id": 1}).content) for fid in ids}
    largest = max(sum(map(len, bodies)) for bodies in want.values())
    before = insp.responses
    insp.responses = ResponseCache(2 * largest)  # room for two frames' bodies at least, not for all
    try:
        for _ in range(2):
            for fid in random.Random(0).sample(ids, len(ids)):
                got = (client.get(f"/api/frames/{fid}/overlay").content,
                       client.get(f"/api/frames/{fid}/paf", params={"obj_id": 1}).content)
                assert got == want[fid]
                assert insp.responses.nbytes <= insp.responses.max_bytes
        assert 2 <= len(insp.responses) < 2 * len(ids)  # the least recently used were dropped
    finally:
        insp.responses = before


def test_response_cache_least_recently_used_first_and_one_shared_copy():
    cache = ResponseCache(30)
    cache.put(("overlay", "a"), b"a" * 10)
    cache.put(("overlay", "b"), b"b" * 10)
    first = cache.put(("overlay", "c"), b"c" * 10)
    assert cache.put(("overlay", "c"), b"C" * 10) is first  # a racing request built it again: one copy
    assert cache.get(("overlay", "a")) is not None  # now the most recently used
    cache.put(("paf", "d", 1, None), b"d" * 10)
    assert cache.get(("overlay", "b")) is None and cache.nbytes == 30 and len(cache) == 3
    cache.put(("overlay", "e"), b"e" * 100)  # larger than the budget: kept alone
    assert len(cache) == 1 and cache.nbytes == 100
    with pytest.raises(ValueError, match="cache_bytes"):
        ResponseCache(-1)


# ----------------------------------------------------------------------------------------------------------
# Frame images


def test_frame_images_are_the_files_with_the_file_response_headers_and_ranges(served, client):
    _, app = served
    insp = app.state.inspector
    fid = frame_ids(client)[0]
    data = insp.ref(fid).frame.rgb_path.read_bytes()
    assert len(data) > 64 * 1024  # more than one of starlette's chunks
    r = client.get(f"/api/frames/{fid}/image")
    assert r.status_code == 200 and r.content == data and r.headers["content-type"] == "image/png"
    assert r.headers["content-length"] == str(len(data)) and r.headers["accept-ranges"] == "bytes"
    assert r.headers["etag"] and r.headers["last-modified"]
    assert r.headers["cache-control"] == "private, max-age=3600"
    part = client.get(f"/api/frames/{fid}/image", headers={"Range": "bytes=100-70099"})
    assert part.status_code == 206 and part.content == data[100:70100]
    assert part.headers["content-range"] == f"bytes 100-70099/{len(data)}"


# ----------------------------------------------------------------------------------------------------------
# 50 clients at once


def page_requests(fid: str, stored: dict) -> dict[str, tuple[str, str, dict | None]]:
    """What the page asks for a frame: name -> (method, path, JSON body)."""
    base = f"/api/frames/{fid}"
    return {"overlay": ("GET", f"{base}/overlay", None),
            "heatmap": ("GET", f"{base}/heatmap?obj_id=1", None),
            "heatmap_k0": ("GET", f"{base}/heatmap?obj_id=1&keypoint=0", None),
            "paf": ("GET", f"{base}/paf?obj_id=1", None),
            "paf_e3": ("GET", f"{base}/paf?obj_id=1&edge=3", None),
            "decode": ("POST", f"{base}/decode", {"models": [None]}),
            "decode_low": ("POST", f"{base}/decode", {"models": [{**stored, "peak_threshold": 0.05}]}),
            "thumbnail": ("GET", f"{base}/thumbnail", None),
            "image": ("GET", f"{base}/image", None)}


def comparable(name: str, r: httpx.Response):
    """A response's body as compared: JSON without timings for overlays and decodes, else the bytes."""
    assert r.status_code == 200, (name, r.status_code, r.text[:300])
    return without_timings(r.json()) if name.startswith(("overlay", "decode")) else r.content


def test_fifty_clients_at_once_get_the_answers_of_one_client(served, client):
    srv, _ = served
    ids = frame_ids(client)
    (model,) = client.get("/api/info").json()["models"]
    requests = {fid: page_requests(fid, model["decode"]) for fid in ids}
    want = {(fid, name): comparable(name, client.request(m, p, json=body))
            for fid in ids for name, (m, p, body) in requests[fid].items()}

    def browse(seed: int) -> int:
        rng = random.Random(seed)
        todo = [(fid, name) for fid in rng.sample(ids, 2) for name in requests[fid]]
        rng.shuffle(todo)
        with httpx.Client(base_url=srv.url, timeout=300) as c:
            for fid, name in todo:
                m, p, body = requests[fid][name]
                assert comparable(name, c.request(m, p, json=body)) == want[(fid, name)], (fid, name)
        return len(todo)

    with ThreadPoolExecutor(max_workers=50) as pool:
        done = list(pool.map(browse, range(50)))
    assert done == [2 * len(requests[ids[0]])] * 50
