"""Hostile and broken inputs, made by the tests themselves (issue 29): decompression bombs, tampered ONNX
graphs, results CSVs without end, NaN weights, ground truth that is not a pose. Every expected failure
exits 2 with one line naming the file (and the line or field), never a traceback, and memory stays bounded."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from dataset_factory import write_png_bomb, write_tiny_bop

DEMO_BOX = REPO / "keypoint_sets" / "demo_models" / "box.pt"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def kppaf(*args, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kppaf_core.cli", *map(str, args)], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=600)


def fails(result: subprocess.CompletedProcess, *names: str) -> str:
    """The run exited 2 with one line on stderr, no traceback, naming each of ``names``; returns the line."""
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "\x1b[" not in result.stderr, result.stderr
    lines = re.findall(r"error: .*", result.stderr)  # after any progress bar's last state
    assert len(lines) == 1, result.stderr
    assert all(str(n) in lines[0] for n in names), result.stderr
    return lines[0]


@pytest.fixture
def tiny(tmp_path) -> Path:
    write_tiny_bop(tmp_path / "bop")
    return tmp_path / "bop"


def box_set(root: Path, out: Path) -> Path:
    """An FPS keypoint set of the tiny dataset's box (obj 1), made on its own model."""
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.objects.fps import fps_keypoint_set
    from kppaf_core.objects.mesh import load_mesh

    kps.save(fps_keypoint_set(load_mesh(root / "models" / "obj_000001.ply", "mm"), 8, obj_id=1), out)
    return out


TRAIN = ("--obj-id", "1", "--model.backbone", "mobilenet", "--model.width-mult", "0.25", "--model.stages", "2",
         "--data.input-hw", "96", "128", "--train.batch-size", "2", "--train.warmup-steps", "1")


def first_rgb(root: Path, split: str = "test") -> Path:
    return sorted((root / split).glob("*/rgb/*.png"))[0]


# ----------------------------------------------------------------------------------------------------------
# Item 2: decompression bombs


def test_a_decompression_bomb_is_refused_by_eval_predict_and_train_from_its_header(tiny, tmp_path):
    """A 16000x16000 PNG of 250 KB as a frame's colour image: eval and train ended in PIL's
    DecompressionBombError traceback (exit 1) at 1.7-1.9 GB; now each refuses it from the header, exit 2."""
    bomb = write_png_bomb(first_rgb(tiny))
    said = "16000x16000 px, larger than kppaf reads (8192 px a side)"
    fails(kppaf("eval", "--dataset", tiny, "--checkpoint", DEMO_BOX, "--no-vsd", "--out", tmp_path / "e"), bomb, said)
    fails(kppaf("predict", bomb, "--checkpoint", DEMO_BOX, "--K", "600", "600", "320", "240"), bomb, said)
    gt = tmp_path / "gt.csv"
    from kppaf_core.data.bop import BopDataset, PoseResult, write_results_csv

    ds = BopDataset(tiny)
    write_results_csv(gt, [PoseResult(f.scene_id, f.im_id, i.obj_id, 1.0, i.R_cam_obj, i.t_cam_obj_mm, 0.05)
                           for f in ds.frames("test") for i in f.instances])
    fails(kppaf("eval", "--dataset", tiny, "--results", gt, "--no-vsd", "--out", tmp_path / "r"), bomb, said)
    fails(kppaf("train", "--dataset", tiny, "--split", "test", "--keypoints", box_set(tiny, tmp_path / "box.json"),
                *TRAIN, "--out", tmp_path / "run", "--train.max-steps", "2", "--val-split", ""), bomb, said)


def test_a_decompression_bomb_gets_413_from_inspect_and_the_server_stays_small(tiny):
    """In kppaf inspect the bomb's thumbnail took 6.2 s and 1.5 GB, its overlay and decode answered 500:
    now image, thumbnail, overlay and decode answer 413 naming the frame, and the other frames still load."""
    import resource

    import httpx

    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    write_png_bomb(first_rgb(tiny))
    app = create_app(tiny, checkpoints=[DEMO_BOX], splits=["test"])
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=120) as client:
        frames = [f["id"] for f in client.get("/api/frames").json()["frames"]]
        bomb_id = [f for f in frames if f.endswith("-000001")][0]
        assert bomb_id.startswith("test-000001")
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        for method, path in (("GET", "image"), ("GET", "thumbnail"), ("GET", "overlay"), ("POST", "decode")):
            r = client.request(method, f"/api/frames/{bomb_id}/{path}", **({"json": {}} if method == "POST" else {}))
            assert r.status_code == 413, (path, r.status_code, r.text)
            msg = r.json()["message"]
            assert bomb_id in msg and "16000x16000 px" in msg and str(tiny) not in msg, msg
        assert (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) < 200_000  # kB: nothing decoded
        other = [f for f in frames if f != bomb_id][0]
        assert client.get(f"/api/frames/{other}/thumbnail").status_code == 200
        assert client.get(f"/api/frames/{other}/overlay").status_code == 200


# ----------------------------------------------------------------------------------------------------------
# Item 5: NaN and inf


def strict_json(text: str):
    """JSON as the standard has it: Python's json reads NaN and Infinity, which no other reader does."""
    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


def broken_weights(src: Path, dst: Path, value: float, keys: str = "") -> Path:
    """A copy of checkpoint ``src`` with every float weight whose name contains ``keys`` set to ``value``."""
    import torch

    d = torch.load(src, weights_only=True)
    for k, v in d["state"]["model"].items():
        if keys in k and v.is_floating_point():
            v.fill_(value)
    torch.save(d, dst)
    return dst


def test_training_stops_at_the_first_non_finite_loss_and_keeps_the_last_good_checkpoint(tiny, tmp_path):
    """A run whose loss became NaN went on to exit 0, saved NaN weights and wrote "loss": NaN into
    log.jsonl; train --init from NaN weights did the same. Now the run stops with exit 2 at that step."""
    import torch

    ks = box_set(tiny, tmp_path / "box.json")
    run = tmp_path / "run"
    line = fails(kppaf("train", "--dataset", tiny, "--split", "test", "--keypoints", ks, *TRAIN, "--out", run,
                       "--train.max-steps", "6", "--train.checkpoint-every", "1", "--train.lr", "1e30",
                       "--val-split", "", "--train.num-workers", "0"),
                 "the loss is", "not finite", f"the last good checkpoint is kept: {run / 'checkpoint.pt'}")
    c = torch.load(run / "checkpoint.pt", weights_only=True)
    assert 1 <= c["step"] < 6 and f"step {c['step'] + 1}:" in line
    assert all(torch.isfinite(v).all() for v in c["state"]["model"].values() if v.is_floating_point())
    logged = [strict_json(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
    assert [d["step"] for d in logged] == list(range(1, c["step"] + 1))
    nan_ckpt = broken_weights(run / "checkpoint.pt", tmp_path / "nan.pt", float("nan"))
    run2 = tmp_path / "run2"
    fails(kppaf("train", "--dataset", tiny, "--split", "test", "--init", nan_ckpt, "--out", run2,
                "--train.batch-size", "2", "--train.max-steps", "2", "--val-split", "", "--train.num-workers", "0",
                "--data.input-hw", "96", "128"), "step 1: the loss is nan", "no checkpoint was written")
    assert not (run2 / "checkpoint.pt").exists()


def test_predict_refuses_a_model_whose_maps_are_not_finite(tiny, tmp_path):
    """A model giving inf PAFs wrote "score": Infinity into predict's JSON (not JSON); now it is refused,
    naming the model, and nothing is written."""
    inf_box = broken_weights(DEMO_BOX, tmp_path / "inf.pt", float("inf"), keys="stages.2.pafs.6.bias")  # the last stage's PAFs only
    out = tmp_path / "p.json"
    fails(kppaf("predict", first_rgb(tiny), "--checkpoint", inf_box, "--K", "600", "600", "320", "240", "--out", out),
          "inf.pt", "PAFs hold", "NaN or infinite")
    assert not out.exists()
    fails(kppaf("eval", "--dataset", tiny, "--checkpoint", inf_box, "--no-vsd", "--out", tmp_path / "e"), "inf.pt")
    assert kppaf("predict", first_rgb(tiny), "--checkpoint", DEMO_BOX, "--K", "600", "600", "320", "240", "--out",
                 out).returncode == 0
    strict_json(out.read_text())
