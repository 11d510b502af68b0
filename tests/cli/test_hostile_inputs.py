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


def test_a_decompression_bomb_gets_413_from_inspect_and_the_server_stays_small(tiny, caplog):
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
        import time

        insp = app.state.inspector
        deadline = time.monotonic() + 120
        while insp.num_scored() < insp.num_frames - 1 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert insp.num_scored() == insp.num_frames - 1  # every frame but the bomb, which the log names
    assert not [r.getMessage() for r in caplog.records if r.exc_info], "a traceback in the server's log"
    assert any("not scored" in r.getMessage() and "16000x16000" in r.getMessage() for r in caplog.records)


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


# ----------------------------------------------------------------------------------------------------------
# Item 3: ONNX models checked at load


@pytest.fixture(scope="module")
def box_onnx(tmp_path_factory) -> Path:
    from kppaf_core.inference.onnx_model import export_onnx

    return export_onnx(DEMO_BOX, tmp_path_factory.mktemp("onnx") / "box.onnx")[0]


def tampered(src: Path, dst: Path, *, nodes=None, metadata=None) -> Path:
    """A copy of the exported ``src`` with ``nodes(name) -> [NodeProto]`` put after each output (the graph's
    own output renamed ``NAME_raw``; ``nodes`` must produce ``NAME`` from it), and/or the kppaf metadata
    changed by ``metadata(dict)`` in place (its keypoint-set digests left as they are)."""
    import onnx

    model = onnx.load(str(src))
    if nodes is not None:
        for out in model.graph.output:
            for node in model.graph.node:
                node.output[:] = [f"{o}_raw" if o == out.name else o for o in node.output]
            model.graph.node.extend(nodes(out.name))
            out.type.tensor_type.ClearField("shape")
    if metadata is not None:
        (entry,) = [e for e in model.metadata_props if e.key == "kppaf"]
        doc = json.loads(entry.value)
        metadata(doc)
        entry.value = json.dumps(doc)
    onnx.save(model, str(dst))
    return dst


def test_onnx_models_that_do_not_fit_their_metadata_are_refused_at_load_naming_the_file(box_onnx, tiny, tmp_path):
    """A graph whose outputs had the wrong channel count started kppaf inspect (then 500s) and stopped predict
    and eval without naming the file; H and W swapped gave exit 0 and garbage poses; unbounded metadata ended
    in memory errors with tracebacks. Each is now refused when the file loads, exit 2, naming it."""
    import onnx
    from onnx import TensorProto, helper

    def sliced(name):  # the first 4 channels only
        consts = [helper.make_node("Constant", [], [f"{name}_{k}"], value=helper.make_tensor(
            f"{name}_{k}_v", TensorProto.INT64, [1], [v])) for k, v in (("s", 0), ("e", 4), ("a", 1))]
        return consts + [helper.make_node("Slice", [f"{name}_raw", f"{name}_s", f"{name}_e", f"{name}_a"], [name])]

    def swapped(name):
        return [helper.make_node("Transpose", [f"{name}_raw"], [name], perm=[0, 1, 3, 2])]

    def bomb(name):  # a tensor of 1e15 floats (4 PB), added to the maps as 0
        shape = helper.make_node("Constant", [], [f"{name}_shape"], value=helper.make_tensor(
            f"{name}_shape_v", TensorProto.INT64, [1], [10**15]))
        big = helper.make_node("ConstantOfShape", [f"{name}_shape"], [f"{name}_big"])
        total = helper.make_node("ReduceSum", [f"{name}_big"], [f"{name}_sum"], keepdims=0)
        return [shape, big, total, helper.make_node("Add", [f"{name}_raw", f"{name}_sum"], [name])]

    def meta(path, key, value):
        def edit(doc):
            *outer, last = key
            for k in outer:
                doc = doc[k]
            doc[last] = value
        return lambda d: edit(d)

    cases = {
        "channels.onnx": (dict(nodes=sliced), "gives heatmaps of shape [1, 4, 30, 40]"),
        "swapped.onnx": (dict(nodes=swapped), "gives heatmaps of shape [1, 9, 40, 30]"),
        "bomb.onnx": (dict(nodes=bomb), "its graph fails on an input of 240x320"),
        "samples.onnx": (dict(metadata=meta(None, ("decode", "group", "num_samples"), 10**9)), "num_samples"),
        "hw8000.onnx": (dict(metadata=meta(None, ("input_hw",), [8000, 8000])), "input_hw [8000, 8000]"),
        "hw80000.onnx": (dict(metadata=meta(None, ("input_hw",), [80000])), "input_hw [80000]"),
    }
    image = first_rgb(tiny)
    for name, (how, said) in cases.items():
        bad = tampered(box_onnx, tmp_path / name, **how)
        fails(kppaf("predict", image, "--checkpoint", bad, "--K", "600", "600", "320", "240"), bad, said)
        if name in ("channels.onnx", "swapped.onnx"):
            fails(kppaf("eval", "--dataset", tiny, "--checkpoint", bad, "--no-vsd", "--out", tmp_path / "e"), bad, said)
            from kppaf_web.api import create_app

            with pytest.raises(ValueError, match=re.escape(str(bad))):
                create_app(tiny, checkpoints=[bad], splits=["test"])
    # One byte of the metadata flipped: ONNX Runtime's "'utf-8' codec can't decode byte 0xc7" named no file.
    data = bytearray(box_onnx.read_bytes())
    data[data.find(b'"format": "kppaf-onnx"') + 1] = 0xC7
    flipped = tmp_path / "flipped.onnx"
    flipped.write_bytes(bytes(data))
    fails(kppaf("predict", image, "--checkpoint", flipped, "--K", "600", "600", "320", "240"), flipped,
          "metadata cannot be read")
    assert onnx.load(str(box_onnx)) is not None  # the fixture itself is untouched and still loads
    assert kppaf("predict", image, "--checkpoint", box_onnx, "--K", "600", "600", "320", "240", "--out",
                 tmp_path / "ok.json").returncode == 0


def test_a_pickle_payload_is_refused_in_one_plain_line_saying_what_was_refused(tmp_path):
    """torch's refusal ran on for paragraphs, advising to load the file unsafely, with ANSI colour codes."""
    import pickle

    class Payload:
        def __reduce__(self):
            return (print, ("ran",))

    for protocol in (2, 4):
        evil = tmp_path / f"evil{protocol}.pt"
        evil.write_bytes(pickle.dumps({"state": Payload()}, protocol=protocol))
        line = fails(kppaf("eval", "--dataset", tmp_path, "--checkpoint", evil), evil, "not a readable kppaf checkpoint",
                     "Weights only load failed: ")
        assert "weights_only" not in line and "trust" not in line and "ran" not in line.split(": ", 1)[0]


# ----------------------------------------------------------------------------------------------------------
# Item 4: results CSVs bounded, every row checked as it is read


def gt_csv(root: Path, path: Path) -> Path:
    from kppaf_core.data.bop import PoseResult, write_results_csv
    from kppaf_core.data.layout import open_dataset

    ds = open_dataset(root)
    return write_results_csv(path, [PoseResult(f.scene_id, f.im_id, g.obj_id, 1.0, g.R_cam_obj, g.t_cam_obj_mm, 0.05)
                                    for f in ds.frames(ds.default_split) for g in f.instances])


def test_results_csvs_are_bounded_and_each_bad_row_named_by_its_line(tiny, tmp_path, capsys):
    """eval --results /dev/zero grew to 5.4 GB and ended in MemoryError; a 1e6-row file took 4.5 min and
    2.2 GB; R_zero, R_notrot, R_1e300 passed the reader; ids such as '²' or of 5000 digits got Python's
    message. Each is now refused with exit 2, naming the file and the line (and column)."""
    import time

    from kppaf_core.cli.main import main
    from kppaf_core.config import MAX_RESULTS_CSV_BYTES, MAX_RESULTS_ROWS

    def err(results) -> str:
        assert main(["eval", "--dataset", str(tiny), "--results", str(results), "--no-vsd",
                     "--out", str(tmp_path / "out")]) == 2
        return capsys.readouterr().err

    t0 = time.perf_counter()
    assert "/dev/zero: line 1: longer than 4096 characters" in err("/dev/zero")
    assert time.perf_counter() - t0 < 30  # refused at once, not after reading gigabytes
    gt = gt_csv(tiny, tmp_path / "gt.csv")
    header, first, *rest = gt.read_text().splitlines()
    cols = first.split(",")

    def row(**changes) -> str:
        c = dict(zip(("scene_id", "im_id", "obj_id", "score", "R", "t", "time"), cols))
        c.update(changes)
        return ",".join(c.values())

    bad = {
        "R_zero": (row(R=" ".join(["0"] * 9)), "column 5 (R): not a rotation"),
        "R_notrot": (row(R="1 0 0 0 2 0 0 0 1"), "column 5 (R): not a rotation"),
        "R_reflect": (row(R="1 0 0 0 1 0 0 0 -1"), "column 5 (R): not a rotation (a reflection"),
        "R_1e300": (row(R=" ".join(["1e300"] * 9)), "column 5 (R): not a rotation"),
        "t_1e300": (row(t="0 0 1e300"), "column 6 (t): expected finite coordinates within 1e+07 mm"),
        "id_super": (row(im_id="²"), "column 2 (im_id): expected a non-negative integer, got '²'"),
        "id_2000": (row(scene_id="9" * 2000), "column 1 (scene_id): expected a non-negative integer, got '99999"),
    }
    for name, (line, said) in bad.items():
        path = tmp_path / f"{name}.csv"
        path.write_text("\n".join([header, *rest[:2], line, *rest[2:]]) + "\n", encoding="utf-8")
        assert f"{path}: line 4, {said}" in err(path), name
    big = tmp_path / "big.csv"
    with open(big, "w") as f:
        f.write(header + "\n")
        f.truncate(MAX_RESULTS_CSV_BYTES + 1)  # refused by its size before a line is read
    assert f"{big}: 64 MiB, larger than kppaf reads as a results CSV" in err(big)
    many = tmp_path / "many.csv"
    many.write_text(header + "\n" + (first + "\n") * (MAX_RESULTS_ROWS + 1))
    t0 = time.perf_counter()
    assert f"{many}: line {MAX_RESULTS_ROWS + 2}: more than {MAX_RESULTS_ROWS:,} rows" in err(many)
    assert time.perf_counter() - t0 < 60
    # kppaf inspect --results answered 500 on a frame whose estimate was no rotation: refused when it starts.
    from kppaf_web.api import create_app

    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'R_notrot.csv'}: line 4, column 5 (R)")):
        create_app(tiny, results=tmp_path / "R_notrot.csv", splits=["test"])


# ----------------------------------------------------------------------------------------------------------
# Item 6: one reader of each frame, the same checks for every command


def test_ground_truth_that_is_no_pose_is_refused_by_every_command_naming_file_and_field(tiny, tmp_path):
    """Poses that are not rotations were refused by eval (without the file) but accepted by inspect and
    train: the reader now refuses them for every command, naming scene_gt.json and the field."""
    import httpx

    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    gt_path = tiny / "test" / "000001" / "scene_gt.json"
    table = json.loads(gt_path.read_text())
    table["1"][0]["cam_R_m2c"] = [1, 0, 0, 0, 2, 0, 0, 0, 1]
    gt_path.write_text(json.dumps(table))
    field = "'1'[0].cam_R_m2c: not a rotation"
    fails(kppaf("eval", "--dataset", tiny, "--checkpoint", DEMO_BOX, "--no-vsd", "--out", tmp_path / "e"),
          gt_path, field)
    fails(kppaf("train", "--dataset", tiny, "--split", "test", "--keypoints", box_set(tiny, tmp_path / "box.json"),
                *TRAIN, "--out", tmp_path / "run", "--train.max-steps", "1", "--val-split", ""), gt_path, field)
    assert not (tmp_path / "run").exists()
    app = create_app(tiny, splits=["test"])
    with ServerThread(app) as srv, httpx.Client(base_url=srv.url, timeout=60) as client:
        r = client.get("/api/frames/test-000001-000001/overlay")
        assert r.status_code == 404 and "malformed" in r.json()["message"], r.text
        assert client.get("/api/frames/test-000001-000010/overlay").status_code == 200


def test_ycb_video_intrinsics_and_label_images_are_checked_as_bop_ones(tmp_path, capsys):
    """An all-zero intrinsic_matrix gave exit 0 and no pose in eval; a 320x240 -label.png gave "mask_visib
    should be ... got (240, 320)" without the file; a 3-channel label trained silently; a missing colour
    image said BOP's "no rgb/ or gray/ image"."""
    import cv2
    import scipy.io
    from dataset_factory import write_tiny_ycbv

    from kppaf_core.cli.main import main
    from kppaf_core.data.bop import DatasetError
    from kppaf_core.data.layout import open_dataset

    tiny = write_tiny_ycbv(tmp_path / "ycbv")
    gt = gt_csv(tiny.root, tmp_path / "gt.csv")
    (video, frame), *_ = [(f.video_id, f.frame_id) for f in tiny.frames]
    meta_path = tiny.meta_path(video, frame)
    meta = scipy.io.loadmat(str(meta_path))
    meta["intrinsic_matrix"] = np.zeros((3, 3))
    scipy.io.savemat(str(meta_path), meta)
    assert main(["eval", "--dataset", str(tiny.root), "--results", str(gt), "--no-vsd",
                 "--out", str(tmp_path / "out")]) == 2
    assert f"{meta_path}: intrinsic_matrix: not a pinhole camera matrix" in capsys.readouterr().err
    meta["intrinsic_matrix"] = tiny.frames[0].K
    scipy.io.savemat(str(meta_path), meta)
    label = meta_path.with_name(f"{frame:06d}-label.png")
    ds = open_dataset(tiny.root)
    f0 = next(f for f in ds.frames(ds.default_split) if (f.scene_id, f.im_id) == (video, frame))
    cv2.imwrite(str(label), np.zeros((240, 320), np.uint8))
    with pytest.raises(DatasetError, match=re.escape(f"{label}: mask of 320x240 px, but the colour image")):
        f0.load_mask_visib(f0.instances[0].gt_id)
    cv2.imwrite(str(label), np.zeros((tiny.frames[0].label.shape) + (3,), np.uint8))
    with pytest.raises(DatasetError, match=re.escape(f"{label}: a label image of 3 channels")):
        f0.load_mask_visib(f0.instances[0].gt_id)
    meta_path.with_name(f"{frame:06d}-color.png").unlink()
    f0 = next(f for f in ds.frames(ds.default_split) if (f.scene_id, f.im_id) == (video, frame))
    with pytest.raises(DatasetError, match=f"video {video:04d} frame {frame:06d}: no {frame:06d}-color.png"):
        f0.load_rgb()


# ----------------------------------------------------------------------------------------------------------
# Item 7: messages, not tracebacks


def test_a_connection_without_http_is_one_line_in_kppaf_authors_log(tmp_path):
    """A TCP connection that sent no HTTP made kppaf author log a three-part websockets traceback."""
    import signal
    import socket
    import time

    from web_support import wait_for_url

    can = REPO / "keypoint_sets" / "meshes" / "can" / "can.obj"
    proc = subprocess.Popen([sys.executable, "-m", "kppaf_core.cli", "author", str(can), "--port", "0",
                             "--keypoints", str(tmp_path / "kp.json")], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        url, lines = wait_for_url(proc, r"kppaf author: .* on (http://\S+/)", 120)
        assert url, lines
        host, port = url.removeprefix("http://").rstrip("/").split(":")
        for payload in (b"\x16\x03\x01 not http at all\r\n\r\n", b""):
            with socket.create_connection((host, int(port))) as s:
                s.sendall(payload)
                time.sleep(0.5)
        time.sleep(1)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err
    refused = [ln for ln in err.splitlines() if "no websocket handshake was refused" in ln]
    assert len(refused) == 2 and all(ln.startswith("WARNING: ") for ln in refused), err


def test_a_refused_init_run_leaves_no_out_folder(tiny, tmp_path):
    """train --init with a checkpoint of another object was refused but left an empty --out folder."""
    out = tmp_path / "run"
    fails(kppaf("train", "--dataset", tiny, "--split", "test", "--init", DEMO_BOX, "--out", out,
                "--train.max-steps", "1", "--val-split", ""), "from the surface")
    assert not out.exists()
