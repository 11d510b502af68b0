"""The inspection API against a real uvicorn server: what it returns (checked against the core computed
independently), its errors, its safety (ids not paths, traversal, the dataset root, the bind address), and
50 concurrent clients."""

from __future__ import annotations

import http.client
import io
import json
import os
import random
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from web_support import BOX_CHECKPOINT, box_dataset, one_torch_thread, scored_box_server, wait_for_url

from kppaf_web.api import create_app
from kppaf_web.server import ServerThread

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def png_array(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)))


@pytest.fixture(scope="module")
def box_root(tmp_path_factory) -> Path:
    return box_dataset(tmp_path_factory)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with scored_box_server(tmp_path_factory) as (srv, _app):
        yield srv


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def reference(box_root):
    """The core run on the same frames without the server: predictor, frames, models, per-GT scores."""
    from kppaf_core.data.bop import BopDataset
    from kppaf_core.evaluation.evaluate import evaluate_frames
    from kppaf_core.inference.predict import Predictor

    ds = BopDataset(box_root)
    predictor = Predictor.from_checkpoint(BOX_CHECKPOINT)
    frames = [f for s in ds.splits() for f in ds.frames(s)]
    with one_torch_thread():
        result = evaluate_frames(predictor, frames, ds)
    return {"ds": ds, "predictor": predictor, "frames": frames, "result": result}


def frame_ids(client) -> list[str]:
    return [f["id"] for f in client.get("/api/frames").json()["frames"]]


def frame_of(reference, frame_id: str):
    split, scene, im = frame_id.rsplit("-", 2)
    return next(f for f in reference["frames"] if (f.split, f.scene_id, f.im_id) == (split, int(scene), int(im)))


# ----------------------------------------------------------------------------------------------------------
# What it returns


def test_info_describes_the_session_without_paths(client, box_root):
    r = client.get("/api/info")
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    info = r.json()
    assert info["source"] == "checkpoints" and info["has_maps"] and info["num_frames"] == 6
    assert set(info["splits"]) == {"train", "test"}
    (obj,) = info["objects"]
    assert obj["obj_id"] == 1 and obj["name"] == "demo_box" and obj["num_keypoints"] == 8
    assert len(obj["edges"]) == 12 and len(obj["keypoint_names"]) == 8
    (model,) = info["models"]
    assert model["index"] == 0 and model["name"] == BOX_CHECKPOINT.name and model["obj_ids"] == [1]
    assert obj["model"] == 0 and len(obj["edge_colours"]) == 12 and len(set(map(tuple, obj["edge_colours"]))) == 12
    assert {s["name"] for s in model["sliders"]} == {"peak_threshold", "paf_score_threshold", "min_fraction",
                                                   "min_keypoints", "ransac_threshold_px"}
    # The decoder the checkpoint was shipped with (its own thresholds, not the library defaults).
    from kppaf_core.learning import checkpoint as ckpt

    stored = ckpt.load(BOX_CHECKPOINT).config.decode
    d = model["decode"]
    assert d["peak_threshold"] == stored.peaks.threshold != 0.1
    assert d["ransac_threshold_px"] == stored.pnp.reproj_threshold_px
    assert d["min_fraction"] == stored.group.min_fraction and d["keep"] == stored.keep
    # The frames' origin: kppaf synth's seed, and that the model was trained on another folder.
    assert "seed 1000" in info["note"] and "held out" in info["note"]
    assert str(box_root) not in r.text and "/tmp" not in r.text


def test_frame_list_filters_and_sorts_failures_first(client):
    listing = client.get("/api/frames").json()
    assert listing["total"] == listing["num_frames"] == listing["scored"] == 6
    ids = [f["id"] for f in listing["frames"]]
    assert all(re.fullmatch(r"(train|test)-\d{6}-\d{6}", i) for i in ids)
    assert client.get("/api/frames", params={"obj_id": 1}).json()["total"] == 6
    assert client.get("/api/frames", params={"obj_id": 77}).json()["total"] == 0
    page = client.get("/api/frames", params={"offset": 2, "limit": 3}).json()
    assert [f["id"] for f in page["frames"]] == ids[2:5]

    by_error = client.get("/api/frames", params={"sort": "error"}).json()["frames"]
    assert sorted(f["id"] for f in by_error) == sorted(ids)
    failing = [f["failed"] > 0 for f in by_error]
    assert failing == sorted(failing, reverse=True)  # every failing frame before every passing one
    passing_errors = [f["error"] for f in by_error if f["failed"] == 0 and f["error"] is not None]
    assert passing_errors == sorted(passing_errors, reverse=True)


def test_overlay_geometry_uses_the_frames_exact_K(client, reference):
    from kppaf_core.geometry import box_corners
    from kppaf_core.objects.mesh import load_mesh

    verts = load_mesh(reference["ds"].model_path(1), "mm").mesh.vertices
    corners = box_corners(np.asarray(verts).min(axis=0), np.asarray(verts).max(axis=0))
    for fid in frame_ids(client):
        ov = client.get(f"/api/frames/{fid}/overlay").json()
        frame = frame_of(reference, fid)
        assert (ov["width"], ov["height"]) == (640, 480)
        np.testing.assert_array_equal(np.array(ov["K"]), frame.K)
        assert len(ov["prediction"]["ground_truth"]) == len(frame.instances)
        for gt, inst in zip(ov["prediction"]["ground_truth"], frame.instances):
            assert gt["gt_id"] == inst.gt_id
            p = corners @ inst.R_cam_obj.T + inst.t_cam_obj_mm
            uv = (p @ frame.K.T)[:, :2] / p[:, 2:]
            np.testing.assert_allclose(np.array(gt["pose"]["box"]), uv, atol=1e-9)
            assert gt["pose"]["contour"] and len(gt["keypoints"]) == 8
            xy = np.concatenate([np.array(c) for c in gt["pose"]["contour"]])
            lo, hi = uv.min(axis=0) - 3, uv.max(axis=0) + 3  # the outline lies inside the projected box
            assert ((xy >= lo) & (xy <= hi)).all()
        (m,) = ov["maps"]
        assert m["obj_id"] == 1 and m["map_hw"] == [30, 40]
        # Letterbox 640x480 -> 320x240 is a factor 2; a map cell is 8 input pixels: 16 image pixels.
        np.testing.assert_allclose(m["A_img_map"], [[16, 0, 7.5], [0, 16, 7.5]])


def test_overlay_predictions_and_metrics_match_the_core(client, reference):
    """The server's cached path and a plain Predictor + evaluate_frames run agree on every number."""
    result = reference["result"]
    scored, rest = {}, iter(result.scores)  # evaluate_frames scores frame by frame, ground truths in order
    for f in reference["frames"]:
        for inst in f.instances:
            s = next(rest)
            assert (s.scene_id, s.im_id, s.gt_id) == (f.scene_id, f.im_id, inst.gt_id)
            scored[(f.split, f.scene_id, f.im_id, inst.gt_id)] = s
    predictor = reference["predictor"]
    n_posed = 0
    for fid in frame_ids(client):
        frame = frame_of(reference, fid)
        pred = predictor(frame.load_rgb(), frame.K)
        ov = client.get(f"/api/frames/{fid}/overlay").json()["prediction"]
        assert len(ov["instances"]) == len(pred.instances)
        for got, want in zip(ov["instances"], pred.instances):
            kp = np.array([p if p is not None else [np.nan, np.nan] for p in got["keypoints"]], dtype=float)
            np.testing.assert_allclose(kp, want.uv_px, atol=1e-9)
            if want.has_pose:
                n_posed += 1
                np.testing.assert_allclose(got["pose"]["t_cam_obj_mm"], want.t_cam_obj_mm, atol=1e-6)
            else:
                assert got["pose"] is None
        for gt in ov["ground_truth"]:
            s = scored[(frame.split, frame.scene_id, frame.im_id, gt["gt_id"])]
            values = {m["name"]: m["value"] for m in gt["metrics"]}
            if not s.matched:
                assert values["ADD(-S)"] is None and gt["matched"] is None
                continue
            assert values["ADD(-S)"] == pytest.approx(s.add_mm) and values["ADD-S"] == pytest.approx(s.adds_mm)
            assert values["2D"] == pytest.approx(s.proj2d_px) and values["MSSD"] == pytest.approx(s.mssd_mm)
            assert values["MSPD"] == pytest.approx(s.mspd_px)
            add = next(m for m in gt["metrics"] if m["name"] == "ADD(-S)")
            assert add["passed"] == (s.add_mm < 0.1 * result.models[1].diameter_mm)
        assert set(ov["timings_ms"]) == {"preprocess", "network", "peaks_grouping", "pnp", "total"}
    assert n_posed >= 3  # the demo model finds the box on most of these frames


def test_summary_is_the_papers_table_of_kppaf_eval(client, reference):
    sm = client.get("/api/summary").json()
    assert sm["complete"] and sm["scored"] == 6
    want = reference["result"].table()
    row = next(r for r in sm["table"] if r["key"] == "1")
    assert row["name"] == "demo_box" and row["n"] == want["1"]["n"]
    assert row["add"] == pytest.approx(want["1"]["ADD"]) and row["adds"] == pytest.approx(want["1"]["ADD-S"])
    assert row["proj2d"] == pytest.approx(want["1"]["2D"])
    # One scale: the BOP recalls in % like the AuC columns (kppaf eval's table gives them as 0..1).
    assert row["mssd"] == pytest.approx(100 * want["1"]["MSSD"]) and row["mspd"] == pytest.approx(100 * want["1"]["MSPD"])
    assert "| demo_box |" in sm["markdown"] and "| object | ADD | ADD-S | 2D | detected % | n |" in sm["markdown"]
    assert [p["metric"] for p in sm["curves"]] == ["ADD(-S)", "ADD-S", "2D"]
    for panel in sm["curves"]:
        (curve,) = panel["curves"]
        acc = np.array(curve["accuracy"])
        assert curve["threshold"][0] == 0 and curve["threshold"][-1] == panel["max_threshold"]
        assert (np.diff(acc) >= 0).all() and 0 <= acc[-1] <= 1


def test_decode_reruns_grouping_and_pnp_on_the_cached_maps(client, server):
    fid = frame_ids(client)[1]
    (model,) = client.get("/api/info").json()["models"]
    stored = model["decode"]

    def decode(**changes):
        return client.post(f"/api/frames/{fid}/decode", json={"models": [{**stored, **changes}]}).json()

    default = client.get(f"/api/frames/{fid}/overlay").json()["prediction"]
    same = decode()
    assert same["instances"] == default["instances"] and same["peaks"] == default["peaks"]
    assert same["params"] == default["params"] == [stored]
    assert client.post(f"/api/frames/{fid}/decode", json={"models": [None]}).json()["instances"] == default["instances"]

    top = next(s for s in model["sliders"] if s["name"] == "peak_threshold")["max"]  # 0.99: below 1, the open end
    high = decode(peak_threshold=top)
    assert high["instances"] == [] and all(p["xy"] == [] for p in high["peaks"])
    assert high["params"][0]["peak_threshold"] == top
    low = decode(peak_threshold=0.02)
    assert sum(len(p["xy"]) for p in low["peaks"]) > sum(len(p["xy"]) for p in default["peaks"])
    strict = decode(min_keypoints=8)
    assert all(i["num_keypoints"] == 8 for i in strict["instances"])
    everything = decode(keep="all", min_fraction=0.0, min_keypoints=1)
    assert len(everything["instances"]) >= len(default["instances"])
    # The network is not run again: its timings are the cached ones; the decoding itself is fast.
    assert same["timings_ms"]["network"] == default["timings_ms"]["network"]
    walls = []
    for thr in np.linspace(0.05, 0.5, 10):
        t0 = time.perf_counter()
        r = client.post(f"/api/frames/{fid}/decode", json={"models": [{**stored, "peak_threshold": float(thr)}]})
        walls.append(time.perf_counter() - t0)
        assert r.status_code == 200
    assert np.median(walls) < 0.1, walls


def test_heatmap_and_paf_images_hold_the_network_output(client, reference):
    fid = frame_ids(client)[0]
    frame = frame_of(reference, fid)
    hm, pf, _, _ = reference["predictor"].network(frame.load_rgb())
    r = client.get(f"/api/frames/{fid}/heatmap", params={"obj_id": 1})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    np.testing.assert_array_equal(png_array(r.content), np.round(np.clip(hm[:8].max(0), 0, 1) * 255))
    one = png_array(client.get(f"/api/frames/{fid}/heatmap", params={"obj_id": 1, "keypoint": 5}).content)
    np.testing.assert_array_equal(one, np.round(np.clip(hm[5], 0, 1) * 255))
    edge = png_array(client.get(f"/api/frames/{fid}/paf", params={"obj_id": 1, "edge": 3}).content)
    assert edge.shape == (30, 40, 3)
    np.testing.assert_array_equal(edge[..., 0], np.round(128 + 127 * np.clip(pf[6], -1, 1)))
    np.testing.assert_array_equal(edge[..., 1], np.round(128 + 127 * np.clip(pf[7], -1, 1)))
    both = png_array(client.get(f"/api/frames/{fid}/paf", params={"obj_id": 1}).content)
    vec = pf.reshape(12, 2, 30, 40)
    best = np.hypot(vec[:, 0], vec[:, 1]).argmax(axis=0)  # (Hm, Wm) the strongest edge per cell
    v = np.clip(np.take_along_axis(vec, best[None, None], axis=0)[0], -1, 1)  # (2, Hm, Wm)
    np.testing.assert_array_equal(both[..., 0], np.round(128 + 127 * v[0]))
    # B: the edge each cell shows, so that the page colours its arrow by edge.
    np.testing.assert_array_equal(both[..., 2], best)
    assert (edge[..., 2] == 3).all()


def test_images_are_the_dataset_files(client, reference):
    from PIL import Image

    for fid in frame_ids(client)[:2]:
        frame = frame_of(reference, fid)
        r = client.get(f"/api/frames/{fid}/image")
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.content == Path(frame.rgb_path).read_bytes()
        t = client.get(f"/api/frames/{fid}/thumbnail")
        assert t.headers["content-type"] == "image/jpeg"
        assert Image.open(io.BytesIO(t.content)).size == (160, 120)


def test_page_modules_are_served_as_javascript(client):
    """index.html loads the entry module; every ES module it imports (static/js/) is served with a
    JavaScript type (browsers refuse module scripts of any other) and nothing else of the package is."""
    from kppaf_web.api import STATIC

    page = client.get("/").text
    assert '<script type="module" src="/static/app.js"></script>' in page
    modules = sorted(p.name for p in (STATIC / "js").glob("*.js"))
    assert {"main.js", "state.js", "api.js", "heatmap.js", "paf.js", "peaks.js", "skeleton.js", "pose.js",
            "ground_truth.js", "metrics.js", "timings.js"} <= set(modules)
    imported = set()
    for name in ["app.js"] + [f"js/{m}" for m in modules]:
        r = client.get(f"/static/{name}")
        assert r.status_code == 200 and r.headers["content-type"] == "text/javascript; charset=utf-8", name
        assert r.headers["x-content-type-options"] == "nosniff"
        imported |= {m for m in re.findall(r'from "\./([a-z_]+\.js)"|import "\./js/([a-z_]+\.js)"', r.text)
                     for m in m if m}
    assert imported == set(modules)  # every module is used, and every import is served


def test_colours_come_from_the_overlay_module(client):
    """One palette for the overlay images and the page: /api/info carries kppaf_core's, the JS has none."""
    from kppaf_core.evaluation.overlay import AXIS_COLOURS, GT_COLOUR, PALETTE
    from kppaf_web.api import STATIC

    colours = client.get("/api/info").json()["colours"]
    assert colours["palette"] == [list(c) for c in PALETTE] and colours["ground_truth"] == list(GT_COLOUR)
    assert colours["axes"] == [list(c) for c in AXIS_COLOURS]
    for path in [STATIC / "app.js", *(STATIC / "js").glob("*.js")]:
        text = path.read_text()
        for c in [*PALETTE, *AXIS_COLOURS]:
            assert not re.search(r"\[\s*%d\s*,\s*%d\s*,\s*%d\s*\]" % c, text), (path.name, c)
        assert "PALETTE" not in text and "#3080ff" not in text, path.name


def test_openapi_schema_lists_every_endpoint(client):
    schema = client.get("/openapi.json").json()
    paths = schema["paths"]
    for p in ("/api/info", "/api/frames", "/api/frames/{frame_id}/overlay", "/api/frames/{frame_id}/decode",
              "/api/frames/{frame_id}/image", "/api/frames/{frame_id}/heatmap", "/api/frames/{frame_id}/paf",
              "/api/summary"):
        assert p in paths
    ok = paths["/api/frames/{frame_id}/overlay"]["get"]["responses"]["200"]["content"]["application/json"]
    assert ok["schema"]["$ref"].endswith("/Overlay")
    assert "ErrorResponse" in schema["components"]["schemas"]


# ----------------------------------------------------------------------------------------------------------
# Errors and safety


def raw_get(server, path: str, headers: dict | None = None) -> tuple[int, str, bytes]:
    """A request with the path sent exactly as written (no client-side normalisation of '..')."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:
        conn.request("GET", path, headers=headers or {})
        r = conn.getresponse()
        return r.status, r.getheader("content-type", ""), r.read()
    finally:
        conn.close()


TRAVERSALS = [
    "/../../../../etc/passwd",
    "/static/../api.py",
    "/static/../../kppaf_core/cli.py",
    "/static/%2e%2e/api.py",
    "/static/..%2Fapi.py",
    "/static/app.js/../../api.py",
    "/static/js/../../api.py",
    "/static/js/%2e%2e/%2e%2e/api.py",
    "/static/js/..%2F..%2Finspector.py",
    "/static/js/../../../kppaf_core/hosts.py",
    "/api/frames/../../../etc/passwd/image",
    "/api/frames/..%2F..%2F..%2Fetc%2Fpasswd/image",
    "/api/frames/%2e%2e%2f%2e%2e%2fetc%2fpasswd/image",
    "/api/frames/train-000000-000000/../../../../etc/passwd",
    "/api/frames/train-000000-000000%2F..%2F..%2Fcamera.json/image",
    "/api/frames/camera.json/image",
    "/api/frames/train-000000-000000%00/image",
    "/api/frames/train-000000-000000\\..\\..\\camera.json/image",
    "/vendor/../../../etc/passwd",
    "/vendor/plotly.min.js/..%2F..%2F__init__.py",
    "/%2e%2e/%2e%2e/etc/passwd",
]


@pytest.mark.parametrize("path", TRAVERSALS)
def test_path_traversal_is_rejected_with_json(server, path):
    status, ctype, body = raw_get(server, path)
    assert 400 <= status < 500, (status, body[:200])
    assert ctype.startswith("application/json"), (path, ctype)
    msg = json.loads(body)
    assert msg["status"] == status and msg["message"]
    assert b"root:" not in body and b"import" not in body and b'"cam_K"' not in body


MALFORMED = [
    ("/api/frames/test", 422), ("/api/frames/-1/overlay", 422), ("/api/frames/" + "a" * 5000 + "/overlay", 422),
    ("/api/frames/train-1-1/overlay", 422), ("/api/frames/tr%C3%A4in-000000-000000/overlay", 422),
    ("/api/frames/train-000000-999999/overlay", 404), ("/api/frames/val-000000-000000/image", 404),
    ("/api/frames/train-000000-000000/heatmap", 422), ("/api/frames/train-000000-000000/heatmap?obj_id=x", 422),
    ("/api/frames/train-000000-000000/heatmap?obj_id=-1", 422),
    ("/api/frames/train-000000-000000/heatmap?obj_id=99999999999999999999", 422),
    ("/api/frames/train-000000-000000/heatmap?obj_id=2", 404),
    ("/api/frames/train-000000-000000/heatmap?obj_id=1&keypoint=8", 404),
    ("/api/frames/train-000000-000000/paf?obj_id=1&edge=12", 404),
    ("/api/frames/train-000000-000000/paf?obj_id=1&edge=-3", 422),
    ("/api/frames?sort=worst", 422), ("/api/frames?limit=0", 422), ("/api/frames?offset=-5", 422),
    ("/static/secret.txt", 422), ("/static/missing.js", 404), ("/api/nothing", 404),
    ("/static/js/missing.js", 404), ("/static/js/main.py", 422), ("/static/JS/main.js", 422),
    ("/static/css/style.css", 422), ("/static/js/sub/main.js", 422),
]


@pytest.mark.parametrize("path,status", MALFORMED)
def test_malformed_ids_and_queries_are_rejected_with_json(server, path, status):
    got, ctype, body = raw_get(server, path)
    assert got == status, (path, got, body[:300])
    assert ctype.startswith("application/json")
    assert json.loads(body)["message"]


@pytest.mark.parametrize("body,status", [
    # A peak must be strictly above the threshold and heatmap labels are at most 1: the library's range of
    # peaks.threshold is [0, 1), and the API's is the same (it allowed 1, which the decoder then refused).
    ({"peak_threshold": 1.0}, 422), ({"paf_score_threshold": 1.0}, 422), ({"min_fraction": 1.0}, 422),
    ({"ransac_threshold_px": "Infinity"}, 422), ({"min_keypoints": 2.5}, 422),
    ({"peak_threshold": 2.0}, 422), ({"peak_threshold": "NaN"}, 422), ({"min_keypoints": 0}, 422),
    ({"ransac_threshold_px": 0}, 422), ({"ransac_threshold_px": -1}, 422), ({"mode": "magic"}, 422),
    ({"path": "/etc/passwd"}, 422), ([], 422), ("not json", 422),
])
def test_bad_decode_settings_are_rejected(client, body, status):
    fid = frame_ids(client)[0]
    if isinstance(body, str):
        r = client.post(f"/api/frames/{fid}/decode", content=body, headers={"content-type": "application/json"})
    else:
        r = client.post(f"/api/frames/{fid}/decode", json={"models": [body]})
    assert r.status_code == status and r.json()["message"].startswith("invalid request")


def test_decode_settings_name_their_models(client):
    """Settings go per model (Info.models); settings at the top level or for models the session lacks are
    refused with a message, not applied to some model."""
    fid = frame_ids(client)[0]
    r = client.post(f"/api/frames/{fid}/decode", json={"peak_threshold": 0.5})
    assert r.status_code == 422 and "peak_threshold" in r.json()["message"]
    r = client.post(f"/api/frames/{fid}/decode", json={"models": [None, {"peak_threshold": 0.5}]})
    assert r.status_code == 400 and "2 models" in r.json()["message"] and "has 1" in r.json()["message"]


def test_request_bodies_over_the_limit_are_refused_before_they_are_read(client, server):
    """A 400 MB POST to /decode added 1.2 GB of memory: a body over MAX_BODY_BYTES is refused with 413, by its
    Content-Length before reading it, or as it arrives when it has none (chunked)."""
    import socket

    from kppaf_web.api import MAX_BODY_BYTES

    fid = frame_ids(client)[0]
    r = client.post(f"/api/frames/{fid}/decode", content=b" " * (MAX_BODY_BYTES + 1),
                    headers={"content-type": "application/json"})
    assert r.status_code == 413 and f"at most {MAX_BODY_BYTES}" in r.json()["message"]
    # A Content-Length of 400 MB with no body sent: answered at once, nothing is waited for or kept.
    host, port = server.url.split("//")[1].rstrip("/").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as s:
        s.sendall(f"POST /api/frames/{fid}/decode HTTP/1.1\r\nHost: {host}:{port}\r\n"
                  f"Content-Type: application/json\r\nContent-Length: {400 << 20}\r\n\r\n".encode())
        status_line = s.recv(4096).split(b"\r\n", 1)[0]
        assert b" 413 " in status_line, status_line
    chunks = (b" " * 8192 for _ in range(MAX_BODY_BYTES // 8192 + 2))
    r = client.post(f"/api/frames/{fid}/decode", content=chunks, headers={"content-type": "application/json"})
    assert r.status_code == 413
    # Small bodies are read as before.
    assert client.post(f"/api/frames/{fid}/decode", json={}).status_code == 200


def test_decode_settings_are_the_library_decoder_knobs():
    """The API's decoder settings are the knobs of kppaf_core.config, with their defaults and ranges: the
    schema, the sliders and the decoder agree on what is allowed."""
    from kppaf_core.config import DECODE_KNOBS, DecodeConfig, knob_range, knob_values
    from kppaf_web.decoding import apply_params, params_of, sliders
    from kppaf_web.schemas import DecodeParams

    schema = DecodeParams.model_json_schema()["properties"]
    assert set(schema) == set(DECODE_KNOBS) | {"mode", "keep"}
    names = {"ge": "minimum", "gt": "exclusiveMinimum", "le": "maximum", "lt": "exclusiveMaximum"}
    for name in DECODE_KNOBS:
        rng = knob_range(name)
        bounds = {names[k]: v for k, v in rng.pydantic_kwargs().items()}
        assert {k: schema[name][k] for k in names.values() if k in schema[name]} == bounds, name
        assert schema[name]["default"] == knob_values(DecodeConfig())[name]
    cfg = DecodeConfig()
    for s in sliders(cfg, 8):  # every slider position is a valid setting
        assert knob_range(s.name).contains(s.min) and knob_range(s.name).contains(s.max), s
        lo, hi = DecodeParams(**{s.name: s.min}), DecodeParams(**{s.name: s.max})
        assert knob_values(apply_params(cfg, lo))[s.name] == s.min
        assert knob_values(apply_params(cfg, hi))[s.name] == s.max
    custom = DecodeParams(peak_threshold=0.3, paf_score_threshold=-0.1, min_fraction=0.5, min_keypoints=6,
                          ransac_threshold_px=12.0, mode="heatmaps", keep="best")
    assert params_of(apply_params(cfg, custom)) == custom


def test_other_host_names_are_refused(server):
    status, ctype, body = raw_get(server, "/api/info", headers={"Host": "attacker.example:80"})
    assert status == 400 and ctype.startswith("application/json") and b"not allowed" in body
    assert raw_get(server, "/api/info", headers={"Host": f"localhost:{server.port}"})[0] == 200


@pytest.mark.parametrize("origin", [
    "http://attacker.example", "https://attacker.example:{port}", "http://localhost.attacker.example:{port}",
    "http://127.0.0.1:1", "null", "file://", "http://127.0.0.1:{port}@attacker.example", "not a url",
])
def test_requests_from_other_pages_are_refused(server, origin):
    """A web page elsewhere (or on another local port) that makes the browser call this server is refused:
    its Origin names another site. The page's own requests (module scripts, the decode POST) name this one."""
    origin = origin.format(port=server.port)
    for path in ("/api/info", "/", "/static/app.js"):
        status, ctype, body = raw_get(server, path, headers={"Origin": origin})
        assert status == 403 and ctype.startswith("application/json"), (path, status, body[:200])
        assert b"not allowed" in body and json.loads(body)["status"] == 403
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:  # the decoder too: a POST from another page does not even reach it
        conn.request("POST", "/api/frames/train-000000-000000/decode", body="{}",
                     headers={"Origin": origin, "Content-Type": "application/json"})
        r = conn.getresponse()
        assert r.status == 403 and b"not allowed" in r.read()
    finally:
        conn.close()


def test_requests_from_the_servers_own_pages_are_answered(server):
    for name in ("127.0.0.1", "localhost"):
        headers = {"Host": f"{name}:{server.port}", "Origin": f"http://{name}:{server.port}"}
        assert raw_get(server, "/api/info", headers=headers)[0] == 200
    assert raw_get(server, "/api/info")[0] == 200  # no Origin: not a cross-site request


def test_binds_127_0_0_1_by_default(server):
    import inspect

    from kppaf_core.cli.main import demo, inspect_

    assert server.sock.getsockname()[0] == "127.0.0.1"
    assert inspect.signature(inspect_).parameters["host"].default == "127.0.0.1"
    assert inspect.signature(demo).parameters["host"].default == "127.0.0.1"


def test_only_files_under_the_dataset_root_are_served(tmp_path):
    """A frame image that is a symbolic link leading out of the dataset root is refused, not served."""
    from dataset_factory import write_tiny_bop

    tiny = write_tiny_bop(tmp_path / "bop")
    secret = tmp_path / "secret.png"
    target = tiny.scene_dir("test", 1) / "rgb" / "000001.png"
    secret.write_bytes(target.read_bytes())
    target.unlink()
    target.symlink_to(secret)
    app = create_app(tiny.root, splits=["test"])
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url) as c:
        r = c.get("/api/frames/test-000001-000001/image")
        assert r.status_code == 403 and "outside the dataset root" in r.json()["message"]
        assert secret.read_bytes() not in r.content
        assert c.get("/api/frames/test-000001-000001/thumbnail").status_code == 403
        ok = c.get("/api/frames/test-000001-000010/image")
        assert ok.status_code == 200 and ok.content == (tiny.scene_dir("test", 1) / "rgb" / "000010.png").read_bytes()
    # With a network, the maps are computed from no file outside the root either (they read the image first).
    app = create_app(tiny.root, splits=["test"], checkpoints=[BOX_CHECKPOINT], precompute=False)
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=60) as c:
        for what in ("heatmap", "paf"):
            r = c.get(f"/api/frames/test-000001-000001/{what}", params={"obj_id": 1})
            assert r.status_code == 403 and "outside the dataset root" in r.json()["message"], what
        assert c.get("/api/frames/test-000001-000001/overlay").status_code == 403
        assert c.get("/api/frames/test-000001-000010/heatmap", params={"obj_id": 1}).status_code == 200


def test_an_unreadable_image_is_a_404_naming_the_frame_not_a_500_with_paths(tmp_path):
    from dataset_factory import write_tiny_bop

    tiny = write_tiny_bop(tmp_path / "bop")
    rgb = tiny.scene_dir("test", 1) / "rgb"
    (rgb / "000001.png").write_text("not an image")
    app = create_app(tiny.root, splits=["test"], checkpoints=[BOX_CHECKPOINT], precompute=False)
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=60) as c:
        for what in ("thumbnail", "overlay"):
            r = c.get(f"/api/frames/test-000001-000001/{what}")
            assert r.status_code == 404, (what, r.status_code, r.text)
            message = r.json()["message"]
            assert "test-000001-000001" in message and "not a readable image" in message
            assert str(tmp_path) not in r.text
        assert c.get("/api/frames/test-000001-000010/thumbnail").status_code == 200


def test_test_split_is_limited_to_the_bop19_targets(tmp_path):
    from dataset_factory import write_tiny_bop

    tiny = write_tiny_bop(tmp_path / "bop")  # its targets leave out scene 1 image 5
    ids = [r.id for r in create_app(tiny.root).state.inspector.refs]
    assert "test-000001-000005" not in ids and "test-000001-000010" in ids
    (tiny.root / "test_targets_bop19.json").unlink()
    assert "test-000001-000005" in [r.id for r in create_app(tiny.root).state.inspector.refs]


def test_ground_truth_only_session(tmp_path):
    from dataset_factory import K_TINY, write_tiny_bop

    tiny = write_tiny_bop(tmp_path / "bop")
    app = create_app(tiny.root, splits=["test"])
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url) as c:
        info = c.get("/api/info").json()
        assert info["source"] == "ground_truth" and not info["has_maps"] and info["models"] == []
        assert {o["obj_id"] for o in info["objects"]} == {1, 2}
        fid = c.get("/api/frames").json()["frames"][0]["id"]
        ov = c.get(f"/api/frames/{fid}/overlay").json()
        assert ov["maps"] == [] and ov["prediction"]["instances"] == []
        assert all(g["pose"]["in_front"] and g["pose"]["contour"] for g in ov["prediction"]["ground_truth"])
        np.testing.assert_array_equal(ov["K"], K_TINY)
        for path in (f"/api/frames/{fid}/heatmap?obj_id=1", f"/api/frames/{fid}/paf?obj_id=1"):
            r = c.get(path)
            assert r.status_code == 409 and "--checkpoint" in r.json()["message"]
        r = c.post(f"/api/frames/{fid}/decode", json={})
        assert r.status_code == 409
        sm = c.get("/api/summary").json()
        assert sm["complete"] and sm["table"] == []


def test_results_csv_session_scores_the_csv_poses(tmp_path, box_root, reference):
    from kppaf_core.data.bop import PoseResult, write_results_csv
    from kppaf_core.evaluation.evaluate import evaluate_frames

    train = [f for f in reference["frames"] if f.split == "train"]
    want = evaluate_frames(reference["predictor"], train, reference["ds"])
    csv = tmp_path / "kppaf_box-train.csv"
    write_results_csv(csv, want.estimates)
    # BOP results name no split: a row for a frame id that two splits share is ambiguous.
    ids = {s: {(f.scene_id, f.im_id) for f in reference["frames"] if f.split == s} for s in ("train", "test")}
    scene_id, im_id = min(ids["train"] & ids["test"])
    ambiguous = tmp_path / "ambiguous.csv"
    write_results_csv(ambiguous, [PoseResult(scene_id, im_id, 1, 1.0, np.eye(3), np.array([0.0, 0.0, 500.0]))])
    with pytest.raises(ValueError, match="choose the split"):
        create_app(box_root, results=ambiguous, splits=["train", "test"])
    app = create_app(box_root, results=csv, splits=["train"])
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url) as c:
        assert app.state.inspector.wait_scored(timeout=120)
        info = c.get("/api/info").json()
        assert info["source"] == "results" and not info["has_maps"] and info["models"] == []
        table = want.table()["1"]
        row = next(r for r in c.get("/api/summary").json()["table"] if r["key"] == "1")
        assert row["add"] == pytest.approx(table["ADD"]) and row["proj2d"] == pytest.approx(table["2D"])
        assert row["n"] == table["n"]
        fid = c.get("/api/frames").json()["frames"][0]["id"]
        assert c.get(f"/api/frames/{fid}/heatmap?obj_id=1").status_code == 409
        pred = c.get(f"/api/frames/{fid}/overlay").json()["prediction"]
        assert all(i["keypoints"] == [] and i["pose"]["contour"] for i in pred["instances"])


# ----------------------------------------------------------------------------------------------------------
# Concurrency


def test_fifty_concurrent_clients_all_get_correct_answers(box_root, client, reference):
    """50 clients browse a fresh server at once (nothing computed yet: they race to run the network on the
    same frames) and every answer equals the one of the module's warmed-up server."""
    ids = frame_ids(client)
    want = {}
    for fid in ids:
        frame = frame_of(reference, fid)
        ov = client.get(f"/api/frames/{fid}/overlay").json()
        ov["prediction"].pop("timings_ms")
        want[fid] = {"image": Path(frame.rgb_path).read_bytes(), "overlay": ov,
                     "heatmap": client.get(f"/api/frames/{fid}/heatmap", params={"obj_id": 1}).content}

    app = create_app(box_root, checkpoints=[BOX_CHECKPOINT], splits=reference["ds"].splits(), precompute=False)

    def browse(seed: int) -> int:
        rng = random.Random(seed)
        checked = 0
        with httpx.Client(base_url=srv.url, timeout=300) as c:
            listing = c.get("/api/frames", params={"sort": rng.choice(["id", "error"])}).json()
            assert sorted(f["id"] for f in listing["frames"]) == sorted(ids)
            for fid in rng.sample(ids, 3):
                ov = c.get(f"/api/frames/{fid}/overlay").json()
                assert ov["frame"]["id"] == fid
                assert ov["prediction"].pop("timings_ms")["network"] > 0
                assert ov == want[fid]["overlay"]
                assert c.get(f"/api/frames/{fid}/image").content == want[fid]["image"]
                assert c.get(f"/api/frames/{fid}/heatmap", params={"obj_id": 1}).content == want[fid]["heatmap"]
                assert c.get(f"/api/frames/{fid}/thumbnail").content[:2] == b"\xff\xd8"
                checked += 1
        return checked

    with ServerThread(app) as srv, ThreadPoolExecutor(max_workers=50) as pool:
        results = list(pool.map(browse, range(50)))
    assert results == [3] * 50
    assert app.state.inspector.num_scored() == len(ids)


# ----------------------------------------------------------------------------------------------------------
# The command


def test_inspect_command_serves_the_page_on_localhost(box_root):
    proc = subprocess.Popen([sys.executable, "-m", "kppaf_core.cli", "inspect", "--dataset", str(box_root),
                             "--checkpoint", str(BOX_CHECKPOINT), "--split", "test", "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV)
    try:
        url, lines = wait_for_url(proc, r"serving the inspection page on (http://127\.0\.0\.1:\d+/)", 120)
        assert url, "".join(lines)
        from kppaf_core.data.bop import BopDataset

        n_test = len(list(BopDataset(box_root).frames("test")))  # one split, as kppaf eval's --split
        assert f"{n_test} frames of split(s) test;" in "".join(lines) and "demo_box (1)" in "".join(lines)
        page = httpx.get(url, timeout=30).text
        assert "<title>kppaf inspect</title>" in page and "/static/app.js" in page
        assert httpx.get(url + "static/app.js", timeout=30).text.startswith("// kppaf inspection page")
        js = httpx.get(url + "vendor/plotly.min.js", timeout=30)
        assert js.status_code == 200 and "plotly" in js.text[:2000].lower() and len(js.content) > 1_000_000
        assert httpx.get(url + "api/info", timeout=30).json()["num_frames"] == n_test
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.mark.parametrize("args,needle", [
    (["--dataset", "{tmp}/missing"], "{tmp}/missing: not a folder"),
    (["--dataset", "{box}", "--checkpoint", "{tmp}/none.pt"], "{tmp}/none.pt: no checkpoint here"),
    (["--dataset", "{box}", "--checkpoint", "{tmp}/bad.pt"], "{tmp}/bad.pt: not a readable kppaf checkpoint"),
    (["--dataset", "{box}", "--checkpoint", "{tmp}/bad.onnx"], "{tmp}/bad.onnx: not a readable ONNX model"),
    (["--dataset", "{box}", "--results", "{tmp}/none.csv"], "{tmp}/none.csv: file not found"),
    (["--dataset", "{box}", "--split", "nope"], "no split 'nope'"),
    (["--dataset", "{box}", "--checkpoint", "{ckpt}", "--results", "{tmp}/x.csv"], "not both"),
])
def test_inspect_command_errors_are_one_line_naming_the_input(tmp_path, box_root, args, needle):
    (tmp_path / "bad.pt").write_text("not a checkpoint")
    (tmp_path / "bad.onnx").write_text("not an ONNX model")
    subs = {"tmp": str(tmp_path), "box": str(box_root), "ckpt": str(BOX_CHECKPOINT)}
    argv = [a.format(**subs) for a in args]
    r = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "inspect", *argv, "--port", "0"],
                       capture_output=True, text=True, env=ENV, timeout=300)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and needle.format(**subs) in err, err


# ----------------------------------------------------------------------------------------------------------
# The original YCB-Video layout


def test_inspect_serves_a_ycbv_root(tmp_path):
    """kppaf inspect on an original-layout YCB-Video root: every frame under data/ once, its images, and the
    ground truth drawn with each frame's K from the poses in metres (converted to mm)."""
    from dataset_factory import write_tiny_ycbv, write_ycbv_drill_obj

    from kppaf_core.data.ycbv import YcbVideoDataset
    from kppaf_core.geometry import box_corners

    tiny = write_tiny_ycbv(tmp_path / "YCB_Video_Dataset")
    write_ycbv_drill_obj(tiny)
    app = create_app(tiny.root)
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=60) as client:
        info = client.get("/api/info").json()
        assert info["dataset"] == "ycbv" and info["splits"] == ["data"]
        ids = frame_ids(client)
        assert ids == ["data-000000-000001", "data-000000-000002", "data-000001-000001"]
        ds = YcbVideoDataset(tiny.root)
        verts = ds.load_model_mm(15).vertices
        corners = box_corners(verts.min(axis=0), verts.max(axis=0))
        for fid, frame in zip(ids, ds.frames()):
            image = png_array(client.get(f"/api/frames/{fid}/image").content)
            np.testing.assert_array_equal(image[..., :3], tiny.frame(frame.scene_id, frame.im_id).rgb)
            ov = client.get(f"/api/frames/{fid}/overlay").json()
            np.testing.assert_array_equal(np.array(ov["K"]), frame.K)
            gts = ov["prediction"]["ground_truth"]
            assert [g["obj_id"] for g in gts] == [i.obj_id for i in frame.instances]
            (gt,) = [g for g in gts if g["obj_id"] == 15]
            inst = next(i for i in frame.instances if i.obj_id == 15)
            p = corners @ inst.R_cam_obj.T + inst.t_cam_obj_mm
            np.testing.assert_allclose(np.array(gt["pose"]["box"]), (p @ frame.K.T)[:, :2] / p[:, 2:], atol=1e-9)
    # --layout bop on it: an error naming the root
    with pytest.raises(ValueError, match="YCB_Video_Dataset"):
        create_app(tiny.root, layout="bop")
