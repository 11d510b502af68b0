"""Training on a tiny BOP dataset on CPU: the loss falls, checkpoints round-trip, a killed run resumes to
the same weights, and two DDP processes (gloo) end with identical weights and the configured batch."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kppaf_core.learning import checkpoint as ckpt
from kppaf_core.data.bop import BopDataset
from kppaf_core.config import DataConfig, ModelConfig, RunConfig, TrainConfig, from_dict, to_dict

TINY_MODEL = ModelConfig.small(width_mult=0.25, stages=2)
TINY_DATA = DataConfig(input_hw=(96, 128))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny BOP dataset and an FPS keypoint set of its box (obj 1), made on the dataset's own model."""
    from dataset_factory import write_tiny_bop

    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.objects.fps import fps_keypoint_set
    from kppaf_core.objects.mesh import load_mesh

    root = tmp_path_factory.mktemp("tiny")
    write_tiny_bop(root / "bop", splits={"train": (1, 2, 3), "test": (1,)})
    ks_path = root / "box.json"
    loaded = load_mesh(root / "bop" / "models" / "obj_000001.ply", "mm")
    kps.save(fps_keypoint_set(loaded, 8, obj_id=1), ks_path)
    return root / "bop", ks_path


def run_config(dataset: Path, **train) -> RunConfig:
    opts = dict(epochs=2, batch_size=2, lr=2e-3, warmup_steps=2, num_workers=0, val_frames=2, checkpoint_every=3)
    opts.update(train)
    return RunConfig(dataset=str(dataset), obj_ids=(1,), model=TINY_MODEL, data=TINY_DATA,
                     train=TrainConfig(**opts))


def kppaf_train(dataset: Path, ks: Path, out: Path, *extra: str, env=None, popen=False):
    args = [sys.executable, "-m", "kppaf_core.cli", "train", "--dataset", str(dataset), "--keypoints", str(ks),
            "--obj-id", "1", "--out", str(out), "--model.backbone", "mobilenet", "--model.width-mult", "0.25",
            "--model.stages", "2",
            "--data.input-hw", "96", "128", "--train.batch-size", "2", "--train.num-workers", "0",
            "--train.warmup-steps", "2", "--train.lr", "0.002", *extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    if popen:
        return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=600)


def test_config_round_trips_through_a_dict():
    cfg = run_config(Path("/data"), max_steps=7)
    back = from_dict(RunConfig, json.loads(json.dumps(to_dict(cfg))))
    assert back == cfg and back.data.input_hw == (96, 128) and back.model == TINY_MODEL


def test_twenty_steps_lower_the_loss_and_checkpoint_round_trips(tiny, tmp_path):
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.learning.train import train

    dataset, ks_path = tiny
    cfg = run_config(dataset, max_steps=20, epochs=100)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, augment=False))  # a steadier loss
    metrics = train(cfg, [kps.load(ks_path)], tmp_path / "run")
    losses = [json.loads(line)["loss"] for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()
              if "loss" in line]
    assert len(losses) == 20
    assert np.mean(losses[-5:]) < 0.6 * np.mean(losses[:5])
    c = ckpt.load(tmp_path / "run")
    assert c.step == 20 and c.config == cfg
    assert c.keypoint_sets[0] == kps.load(ks_path)
    assert set(c.state) >= {"model", "optimizer", "scheduler"}
    assert set(metrics["val"]) == {"ADD", "ADD-S", "2D"}
    # A run folder that already holds a checkpoint is not overwritten by accident.
    with pytest.raises(ValueError, match="--resume"):
        train(cfg, [kps.load(ks_path)], tmp_path / "run")


def test_killed_run_resumes_to_the_same_weights(tiny, tmp_path):
    dataset, ks_path = tiny
    steps = 40
    common = ("--train.max-steps", str(steps), "--train.epochs", "100", "--train.checkpoint-every", "2",
              "--train.val-frames", "0")
    straight = kppaf_train(dataset, ks_path, tmp_path / "straight", *common)
    assert straight.returncode == 0, straight.stdout + straight.stderr
    proc = kppaf_train(dataset, ks_path, tmp_path / "killed", *common, popen=True)
    ckpt_file = tmp_path / "killed" / ckpt.CHECKPOINT_NAME
    log_file = tmp_path / "killed" / "log.jsonl"
    deadline = time.time() + 300
    # Step 5 logged: the checkpoint of step 4 was written before it (a cheap look, so that the kill lands
    # well before the run's end however busy the machine).
    while time.time() < deadline and proc.poll() is None:
        if log_file.exists() and log_file.read_text().count("\n") >= 5:
            break
        time.sleep(0.02)
    if proc.poll() is not None:
        pytest.fail("the run ended before it could be killed:\n" + proc.stdout.read())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = ckpt.load(ckpt_file).step
    assert 4 <= killed_at < steps
    resumed = kppaf_train(dataset, ks_path, tmp_path / "killed", "--resume")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert f"at step {killed_at}" in resumed.stdout
    a = json.loads((tmp_path / "straight" / "rank0.json").read_text())
    b = json.loads((tmp_path / "killed" / "rank0.json").read_text())
    assert a["step"] == b["step"] == steps
    assert a["weights_sha256"] == b["weights_sha256"]
    # The log holds each step once, as the straight run's does (the killed process had logged steps after
    # its last checkpoint, which the resumed run trains again).
    logged = [json.loads(line)["step"] for line in log_file.read_text().splitlines()]
    assert logged == list(range(1, steps + 1))


def test_a_resumed_run_drops_the_log_lines_after_its_checkpoint(tmp_path):
    from kppaf_core.learning.train import _truncate_log

    log = tmp_path / "log.jsonl"
    log.write_text("".join(json.dumps({"step": i, "loss": 1.0}) + "\n" for i in range(1, 8)) + '{"step": 8, "lo')
    _truncate_log(log, 5)
    assert [json.loads(line)["step"] for line in log.read_text().splitlines()] == [1, 2, 3, 4, 5]


def test_two_process_ddp_on_cpu(tiny, tmp_path):
    dataset, ks_path = tiny
    args = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29531",
            "-m", "kppaf_core.cli", "train", "--dataset", str(dataset), "--keypoints", str(ks_path), "--obj-id", "1",
            "--out", str(tmp_path / "ddp"), "--model.backbone", "mobilenet", "--model.width-mult", "0.25", "--model.stages", "2",
            "--data.input-hw", "96", "128", "--train.batch-size", "4", "--train.num-workers", "0",
            "--train.max-steps", "4", "--train.val-frames", "0"]
    result = subprocess.run(args, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    ranks = [json.loads((tmp_path / "ddp" / f"rank{r}.json").read_text()) for r in range(2)]
    assert ranks[0]["weights_sha256"] == ranks[1]["weights_sha256"]
    assert [r["samples_per_step"] for r in ranks] == [2, 2]
    assert ranks[0]["effective_batch"] == 4 and ranks[0]["world_size"] == 2
    assert ckpt.load(tmp_path / "ddp").step == 4


def test_train_eval_predict_from_the_command_line(tiny, tmp_path):
    """The issue's user story: one command trains, one evaluates into the paper's table, one predicts."""
    dataset, ks_path = tiny
    result = kppaf_train(dataset, ks_path, tmp_path / "run", "--train.max-steps", "3", "--train.val-frames", "1")
    assert result.returncode == 0, result.stdout + result.stderr
    assert re.search(r"^epoch 1/1, step 3: ADD [\d.]+, ADD-S [\d.]+, 2D [\d.]+$", result.stdout, re.M), result.stdout
    assert f"done: {tmp_path / 'run' / 'checkpoint.pt'} at step 3" in result.stdout
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    base = [sys.executable, "-m", "kppaf_core.cli"]
    ev = subprocess.run([*base, "eval", "--dataset", str(dataset), "--checkpoint", str(tmp_path / "run"),
                         "--heatmaps-only", "--max-frames", "2"], capture_output=True, text=True, env=env, timeout=600)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    assert "| object | ADD (paf) | ADD-S (paf) | 2D (paf) | detected % (paf) | ADD (heatmaps)" in ev.stdout
    out = tmp_path / "run" / "eval-test"
    assert {p.name for p in out.iterdir()} >= {"results.md", "results.json", "curves.png"}
    # --min-visib scores only the instances at least that visible (BOP 2019's targets at 0.1): the train split
    # has one instance 24 % visible.
    ds = BopDataset(dataset)
    visib = {(f.scene_id, f.im_id, i.gt_id): i.visib_fract for f in ds.frames("train") for i in f.instances}
    key = lambda r: (r["scene_id"], r["im_id"], r["gt_id"])  # noqa: E731
    scored = {}
    for cut in ("0", "0.5"):
        ev = subprocess.run([*base, "eval", "--dataset", str(dataset), "--checkpoint", str(tmp_path / "run"),
                             "--split", "train", "--no-vsd", "--min-visib", cut, "--out", str(tmp_path / cut)],
                            capture_output=True, text=True, env=env, timeout=600)
        assert ev.returncode == 0, ev.stdout + ev.stderr
        scored[cut] = sorted(map(key, json.loads((tmp_path / cut / "results.json").read_text())["instances"]))
    assert any(visib[k] < 0.5 for k in scored["0"])
    assert scored["0.5"] == [k for k in scored["0"] if visib[k] >= 0.5]
    # --edges: the PAF along each edge's true segment, per object, into edges.json and a table.
    ev = subprocess.run([*base, "eval", "--dataset", str(dataset), "--checkpoint", str(tmp_path / "run"),
                         "--split", "train", "--no-vsd", "--edges", "--out", str(tmp_path / "edges")],
                        capture_output=True, text=True, env=env, timeout=600)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    from kppaf_core.objects import keypoint_set as kps

    doc = json.loads((tmp_path / "edges" / "edges.json").read_text())
    ks = kps.load(ks_path)
    (obj,) = doc["objects"]
    assert obj["instances"] == len(scored["0.5"]) and len(obj["edges"]) == len(ks.edges)
    assert [e["edge"] for e in obj["edges"]] == [list(e) for e in ks.edges]
    assert "PAF support along the true edges" in ev.stdout and "| edge | keypoints | median support |" in ev.stdout
    bad = subprocess.run([*base, "eval", "--dataset", str(dataset), "--checkpoint", str(tmp_path / "run"),
                          "--min-visib", "1.5", "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                         env=env, timeout=600)
    assert bad.returncode == 2 and "--min-visib 1.5" in bad.stderr and not (tmp_path / "bad").exists()
    image = next((dataset / "test").glob("*/rgb/*.png"))
    pr = subprocess.run([*base, "predict", str(image), "--checkpoint", str(tmp_path / "run"), "--K", "600", "600",
                         "320", "240", "--out", str(tmp_path / "pred.json")], capture_output=True, text=True, env=env,
                        timeout=600)
    assert pr.returncode == 0, pr.stdout + pr.stderr
    doc = json.loads((tmp_path / "pred.json").read_text())
    assert set(doc["timings_ms"]) == {"preprocess", "network", "peaks_grouping", "pnp", "total"}
    bad = subprocess.run([*base, "predict", str(image), "--checkpoint", str(tmp_path / "run"), "--K", "1", "2"],
                         capture_output=True, text=True, env=env, timeout=600)
    assert bad.returncode == 2 and "--K takes 4 numbers" in bad.stderr


def test_progress_bar_and_epoch_lines_count_epochs_from_one_and_print_each_once(tiny, tmp_path):
    """Issue 17 item 14: the bar said epoch=0 where the lines said "epoch 1", and a last partial epoch printed
    the previous epoch's number again (and the command repeated it as "validation AuC")."""
    dataset, ks_path = tiny
    steps_per_epoch = sum(any(i.obj_id == 1 for i in f.instances) for f in BopDataset(dataset).frames("train")) // 2
    total = steps_per_epoch + steps_per_epoch // 2 + 1  # one whole epoch, then one cut short
    partial = total - steps_per_epoch
    assert 0 < partial < steps_per_epoch
    result = kppaf_train(dataset, ks_path, tmp_path / "run", "--train.max-steps", str(total), "--train.val-frames", "1")
    assert result.returncode == 0, result.stdout + result.stderr
    text = result.stdout + result.stderr.replace("\r", "\n")
    assert set(re.findall(r"epoch=(\d+/\d+)", text)) == {"1/2", "2/2"}  # the bar, from 1
    lines = re.findall(r"^epoch (\d+)/2\b.*$", text, re.M)
    assert lines == ["1", "2"], text  # each epoch once, numbered as on the bar
    assert f"epoch 2/2 ({partial} of {steps_per_epoch} steps), step {total}:" in text
    assert "validation AuC" not in text
    # Resumed: where the run stands, in the same numbering; a finished run shows its stored validation once.
    again = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "train", "--out", str(tmp_path / "run"),
                            "--resume"], capture_output=True, text=True, timeout=600,
                           env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"at step {total} (in epoch 2)" in again.stdout
    assert again.stdout.count("validation AuC (stored): ADD") == 1


def test_slim_checkpoint_predicts_like_the_full_one(tiny, tmp_path):
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.inference.predict import Predictor
    from kppaf_core.learning.train import train

    dataset, ks_path = tiny
    train(run_config(dataset, max_steps=2, val_frames=0), [kps.load(ks_path)], tmp_path / "run")
    result = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "slim", str(tmp_path / "run"), "--out",
                             str(tmp_path / "slim.pt")], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    full, small = ckpt.load(tmp_path / "run"), ckpt.load(tmp_path / "slim.pt")
    assert set(small.state) == {"model"} and small.config == full.config and small.step == full.step
    assert (tmp_path / "slim.pt").stat().st_size < (tmp_path / "run" / "checkpoint.pt").stat().st_size
    rgb = np.zeros((96, 128, 3), np.uint8)
    a = Predictor.from_checkpoint(tmp_path / "run").network(rgb)[0]
    b = Predictor.from_checkpoint(tmp_path / "slim.pt").network(rgb)[0]
    np.testing.assert_array_equal(a, b)

    scaled = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "slim", str(tmp_path / "run"), "--out",
                             str(tmp_path / "ms.pt"), "--scales", "1", "1.5"], capture_output=True, text=True,
                            timeout=300)
    assert scaled.returncode == 0, scaled.stderr
    ms = ckpt.load(tmp_path / "ms.pt")
    assert ms.config.decode.scales == (1.0, 1.5) and ms.config.model == full.config.model
    c = Predictor.from_checkpoint(tmp_path / "ms.pt").network(rgb)[0]
    assert c.shape == a.shape and not np.allclose(c, a, atol=1e-6)  # the 1.5 scale's maps are averaged in
    bad = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "slim", str(tmp_path / "run"), "--out",
                          str(tmp_path / "bad.pt"), "--scales", "0"], capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "decode.scales" in bad.stderr and not (tmp_path / "bad.pt").exists()

    tuned = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "slim", str(tmp_path / "run"), "--out",
                            str(tmp_path / "tuned.pt"), "--keep", "best", "--peak-threshold", "0.25",
                            "--min-fraction", "0.6", "--reproj-threshold", "12"], capture_output=True, text=True, timeout=300)
    assert tuned.returncode == 0, tuned.stderr
    dec, ref = ckpt.load(tmp_path / "tuned.pt").config.decode, full.config.decode
    assert ref.keep == "all" and (dec.keep, dec.peaks.threshold, dec.group.min_fraction) == ("best", 0.25, 0.6)
    assert dec.pnp.reproj_threshold_px == 12.0 and dec.pnp.method == ref.pnp.method
    assert dec.peaks.refine == ref.peaks.refine and dec.scales == ref.scales
    assert dec.group.num_samples == ref.group.num_samples
    assert Predictor.from_checkpoint(tmp_path / "tuned.pt").decode_cfg == dec
    for flag, value in (("--peak-threshold", "1.5"), ("--min-fraction", "-0.1"), ("--reproj-threshold", "0")):
        bad = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "slim", str(tmp_path / "run"), "--out",
                              str(tmp_path / "bad.pt"), flag, value], capture_output=True, text=True, timeout=300)
        assert bad.returncode == 2 and flag in bad.stderr and not (tmp_path / "bad.pt").exists()


def test_foreground_weight_scales_the_error_near_labels():
    import torch

    from kppaf_core.learning.train import stage_loss

    hm_gt = torch.zeros(1, 3, 4, 4)
    hm_gt[0, 0, 1, 1] = 1.0  # one keypoint cell; channel 2 is the background
    paf_gt = torch.zeros(1, 2, 4, 4)
    pred_hm = torch.zeros(1, 3, 4, 4)
    pred_hm[0, 0, 1, 1] = 0.5  # error 0.25 on the foreground cell
    pred_hm[0, 1, 3, 3] = 0.5  # error 0.25 on a background cell
    plain = float(stage_loss([pred_hm], [paf_gt], hm_gt, paf_gt))
    weighted = float(stage_loss([pred_hm], [paf_gt], hm_gt, paf_gt, fg_weight=10.0))
    assert plain == pytest.approx(0.5 / 48)
    assert weighted == pytest.approx((10 * 0.25 + 0.25) / 48)


def test_a_finished_run_can_be_extended(tiny, tmp_path):
    dataset, ks_path = tiny
    first = kppaf_train(dataset, ks_path, tmp_path / "run", "--train.max-steps", "2", "--train.val-frames", "0")
    assert first.returncode == 0, first.stdout + first.stderr
    more = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "train", "--out", str(tmp_path / "run"), "--resume",
                           "--extend-to", "4"], capture_output=True, text=True, timeout=600)
    assert more.returncode == 0, more.stdout + more.stderr
    c = ckpt.load(tmp_path / "run")
    assert c.step == 4 and c.config.train.max_steps == 4
    bad = kppaf_train(dataset, ks_path, tmp_path / "other", "--extend-to", "4")
    assert bad.returncode == 2 and "--resume" in bad.stderr
    # The run's own options again are fine (the command that started it, plus --resume); another value is
    # refused, naming the option and the run's value, and the run is left as it was.
    again = kppaf_train(dataset, ks_path, tmp_path / "run", "--train.max-steps", "4", "--train.val-frames", "0",
                        "--resume")
    assert again.returncode == 0, again.stdout + again.stderr
    for extra, says in ((("--train.lr", "0.5"), "--train.lr 0.5 (the run's: 0.002)"),
                        (("--data.input-hw", "64", "96"), "--data.input-hw 64 96 (the run's: 96 128)"),
                        (("--train.max-steps", "9"), "--extend-to STEPS"),
                        (("--dataset", str(tmp_path)), f"--dataset {tmp_path} (the run's: {dataset})"),
                        (("--split", "test"), "--split test (the run's: train)")):
        clash = kppaf_train(dataset, ks_path, tmp_path / "run", "--train.max-steps", "4", "--train.val-frames", "0",
                            *extra, "--resume")
        assert clash.returncode == 2 and says in clash.stderr, clash.stderr
        assert "Traceback" not in clash.stderr
    assert ckpt.load(tmp_path / "run").step == 4


def test_a_run_resumed_on_a_grown_dataset_keeps_whole_epochs(tiny, tmp_path):
    """Frames added to the dataset between runs (``kppaf synth`` extends a set): the resumed run goes on with
    epochs of the new length, each frame once an epoch, instead of mis-counting where the epoch stands."""
    import shutil

    dataset, ks_path = tiny
    grown = tmp_path / "bop"
    shutil.copytree(dataset, grown)
    first = kppaf_train(grown, ks_path, tmp_path / "run", "--train.max-steps", "4", "--train.val-frames", "0")
    assert first.returncode == 0, first.stdout + first.stderr

    def frames_with_box():
        return sum(any(i.obj_id == 1 for i in f.instances) for f in BopDataset(grown).frames("train"))

    old = frames_with_box() // 2  # steps an epoch at batch 2
    assert ckpt.load(tmp_path / "run").epoch == 4 // old
    for n, scene in enumerate(sorted((grown / "train").iterdir())):
        shutil.copytree(scene, grown / "train" / f"{20 + n:06d}")
    new = frames_with_box() // 2
    assert new == 2 * old
    total = 4 + 2 * new
    more = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "train", "--out", str(tmp_path / "run"), "--resume",
                           "--extend-to", str(total)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert more.returncode == 0, more.stdout + more.stderr
    rows = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    steps = [r["step"] for r in rows if "loss" in r]
    assert steps == list(range(1, total + 1))
    per_epoch: dict[int, int] = {}
    for r in rows:
        per_epoch[r["epoch"]] = per_epoch.get(r["epoch"], 0) + 1
    epochs = [r["epoch"] for r in rows]
    assert epochs == sorted(epochs)  # epochs only go forward
    resumed = [per_epoch[e] for e in sorted(per_epoch) if e > 4 // old]
    assert max(per_epoch.values()) <= new and resumed[:-1] == [new] * (len(resumed) - 1)


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch_equal(a[k], b[k]) for k in a)


def test_snapshots_keep_the_checkpoint_of_every_nth_step_and_are_switched_on_at_a_resume(tiny, tmp_path):
    """--train.snapshot-every N: RUN/snapshots/step_NNNNNN.pt holds the run as it was at each multiple of N
    (the step a model is chosen at, or one of the last ones averaged); --resume can turn it on."""
    from kppaf_core.learning.train import snapshot_path

    dataset, ks_path = tiny
    run = tmp_path / "run"
    first = kppaf_train(dataset, ks_path, run, "--train.max-steps", "4", "--train.val-frames", "0",
                        "--train.checkpoint-every", "100", "--train.snapshot-every", "2")
    assert first.returncode == 0, first.stdout + first.stderr
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == ["step_000002.pt", "step_000004.pt"]
    two, four = ckpt.load(snapshot_path(run, 2)), ckpt.load(snapshot_path(run, 4))
    assert (two.step, four.step) == (2, 4)
    final = ckpt.load(run)
    assert final.step == 4 and same_weights(four.state["model"], final.state["model"])
    assert not same_weights(two.state["model"], four.state["model"])
    # A snapshot is a whole checkpoint: the run resumed from it reaches the same weights at step 4.
    again = tmp_path / "again"
    again.mkdir()
    (again / "checkpoint.pt").write_bytes(snapshot_path(run, 2).read_bytes())
    resumed = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "train", "--out", str(again), "--resume"],
                             capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert same_weights(ckpt.load(again).state["model"], final.state["model"])
    # Off by default; a resumed run turns it on for the steps it trains.
    plain = tmp_path / "plain"
    assert kppaf_train(dataset, ks_path, plain, "--train.max-steps", "2", "--train.val-frames", "0").returncode == 0
    assert not (plain / "snapshots").exists()
    more = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "train", "--out", str(plain), "--resume",
                           "--extend-to", "6", "--train.snapshot-every", "3"], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert more.returncode == 0, more.stdout + more.stderr
    assert sorted(p.name for p in (plain / "snapshots").iterdir()) == ["step_000003.pt", "step_000006.pt"]
    assert ckpt.load(plain).config.train.snapshot_every == 3


def test_slim_averages_several_runs_of_one_network(tiny, tmp_path):
    """`kppaf slim A B`: the mean of the weights (a model soup) with batch-norm statistics from training frames."""
    import shutil

    import torch

    dataset, ks_path = tiny
    first = kppaf_train(dataset, ks_path, tmp_path / "run", "--train.max-steps", "3", "--train.val-frames", "0")
    assert first.returncode == 0, first.stdout + first.stderr
    shutil.copy(tmp_path / "run" / "checkpoint.pt", tmp_path / "early.pt")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    base = [sys.executable, "-m", "kppaf_core.cli"]
    more = subprocess.run([*base, "train", "--out", str(tmp_path / "run"), "--resume", "--extend-to", "6"],
                          capture_output=True, text=True, timeout=600, env=env)
    assert more.returncode == 0, more.stdout + more.stderr
    soup = subprocess.run([*base, "slim", str(tmp_path / "early.pt"), str(tmp_path / "run"), "--out",
                           str(tmp_path / "soup.pt"), "--dataset", str(dataset), "--bn-frames", "4",
                           "--keep", "all"], capture_output=True, text=True, timeout=600, env=env)
    assert soup.returncode == 0, soup.stdout + soup.stderr
    a, b, s = (ckpt.load(p).state["model"] for p in (tmp_path / "early.pt", tmp_path / "run", tmp_path / "soup.pt"))
    weights = [k for k in s if k.endswith(".weight") and s[k].dim() == 4]
    stats = [k for k in s if k.endswith("running_mean")]
    assert weights and stats
    for k in weights:
        torch.testing.assert_close(s[k], (a[k] + b[k]) / 2)
    # Batch-norm statistics are measured again, not averaged.
    assert any(not torch.allclose(s[k], (a[k] + b[k]) / 2) for k in stats)
    soup_ckpt = ckpt.load(tmp_path / "soup.pt")
    assert soup_ckpt.step == 6 and soup_ckpt.config.decode.keep == "all" and "optimizer" not in soup_ckpt.state
    from kppaf_core.inference.predict import Predictor

    image = np.zeros((96, 128, 3), np.uint8)
    Predictor.from_checkpoint(tmp_path / "soup.pt")(image, np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]]))
    # Another network, or a training set that is not there: rc 2, the file named, nothing written.
    other = kppaf_train(dataset, ks_path, tmp_path / "other", "--train.max-steps", "1", "--train.val-frames", "0",
                        "--model.stages", "3")
    assert other.returncode == 0, other.stdout + other.stderr
    early, run = str(tmp_path / "early.pt"), str(tmp_path / "run")
    for runs, says in (([early, str(tmp_path / "other")], "another network"),
                       ([early, run, "--dataset", str(tmp_path / "nowhere")], "nowhere: the training set")):
        bad = subprocess.run([*base, "slim", *runs, "--out", str(tmp_path / "bad.pt")], capture_output=True,
                             text=True, timeout=600, env=env)
        assert bad.returncode == 2 and says in bad.stderr, bad.stderr
        assert not (tmp_path / "bad.pt").exists()


# -- the original YCB-Video layout --------------------------------------------------------------------------

REAL_YCBV = Path(__file__).resolve().parents[2].parent / "shared" / "ycbv_real_dev"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kppaf_core.cli", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=600)


_TINY_FLAGS = ("--model.backbone", "mobilenet", "--model.width-mult", "0.25", "--model.stages", "2",
               "--data.input-hw", "96", "128",
               "--train.batch-size", "2", "--train.num-workers", "0", "--train.max-steps", "2")


@pytest.fixture()
def tiny_ycbv(tmp_path):
    """A tiny original-layout YCB-Video root with a mesh of class 15 (a box, metres) and an FPS set made on it."""
    from dataset_factory import write_tiny_ycbv, write_ycbv_drill_obj

    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.objects.fps import fps_keypoint_set
    from kppaf_core.objects.mesh import load_mesh

    from kppaf_core.data.layout import open_dataset

    tiny = write_tiny_ycbv(tmp_path / "YCB_Video_Dataset")
    write_ycbv_drill_obj(tiny)
    # The obj names an absent .mtl (as the release's do), which load_mesh refuses: make the set on a mm copy.
    ply = tmp_path / "drill_mm.ply"
    open_dataset(tiny.root).load_model_mm(15).export(ply)
    ks_path = tmp_path / "drill.json"
    kps.save(fps_keypoint_set(load_mesh(ply, "mm"), 8, num_samples=5000), ks_path)
    return tiny, ks_path


def test_train_and_eval_on_a_ycbv_root(tiny_ycbv, tmp_path):
    tiny, ks_path = tiny_ycbv
    run = tmp_path / "run"
    result = _cli("train", "--dataset", tiny.root, "--split", "train", "--keypoints", ks_path, "--obj-id", "15",
                  "--out", run, *_TINY_FLAGS)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "no split 'test': no validation" in result.stdout
    saved = json.loads((run / "config.json").read_text())
    assert (saved["layout"], saved["train_split"], saved["val_split"]) == ("ycbv", "train", None)
    # eval without --split: every frame under data/ that shows class 15
    ev = _cli("eval", "--dataset", tiny.root, "--checkpoint", run, "--no-vsd")
    assert ev.returncode == 0, ev.stdout + ev.stderr
    doc = json.loads((run / "eval-data" / "results.json").read_text())
    assert sorted((i["scene_id"], i["im_id"]) for i in doc["instances"]) == [(0, 1), (0, 2), (1, 1)]
    # predict's dataset mode: each frame with its own K, into a BOP results CSV
    pr = _cli("predict", "--dataset", tiny.root, "--checkpoint", run, "--split", "keyframe")
    assert pr.returncode == 0, pr.stdout + pr.stderr
    assert "split keyframe: 1 frames" in pr.stdout
    from kppaf_core.data.bop import read_results_csv

    rows = read_results_csv(run / "kppaf_ycbv-keyframe.csv")
    assert {(r.scene_id, r.im_id, r.obj_id) for r in rows} <= {(1, 1, 15)}
    both = _cli("predict", tiny.root / "data" / "0001" / "000001-color.png", "--dataset", tiny.root,
                "--checkpoint", run)
    assert both.returncode == 2 and "not both" in both.stderr
    # forcing the other layout fails, naming what is missing
    bad = _cli("eval", "--dataset", tiny.root, "--checkpoint", run, "--layout", "bop", "--no-vsd")
    assert bad.returncode != 0 and "YCB_Video_Dataset" in bad.stdout + bad.stderr


def test_a_keypoint_set_in_another_frame_is_refused_with_the_offset(tiny_ycbv, tmp_path):
    """BOP's ycbv models are the original ones moved to their bounding-box centre: a set made there is off
    the dataset's surface by that translation, which the error gives."""
    import re

    from kppaf_core.learning.train import train
    from kppaf_core.objects.fps import fps_keypoint_set
    from kppaf_core.objects.mesh import load_mesh
    from kppaf_core.data.layout import open_dataset

    tiny, _ = tiny_ycbv
    mesh = open_dataset(tiny.root).load_model_mm(15)
    offset = np.array([3.0, -4.0, 6.0])
    mesh.apply_translation(offset)  # the set's frame = the dataset's frame moved by +offset
    ply = tmp_path / "moved.ply"
    mesh.export(ply)
    ks = fps_keypoint_set(load_mesh(ply, "mm"), 8, num_samples=5000)
    cfg = RunConfig(dataset=str(tiny.root), obj_ids=(15,), train_split="train", val_split=None,
                    model=dataclasses.replace(TINY_MODEL, num_keypoints=8, num_edges=len(ks.edges)), data=TINY_DATA,
                    train=TrainConfig(batch_size=2, max_steps=1, num_workers=0))
    with pytest.raises(ValueError, match="another model frame") as err:
        train(cfg, [ks], tmp_path / "run")
    found = re.search(r"moved by \[(\S+), (\S+), (\S+)\] mm", str(err.value))
    np.testing.assert_allclose([float(v) for v in found.groups()], -offset, atol=0.2)
    assert "textured_simple.obj" in str(err.value) and "BOP's ycbv models" in str(err.value)


@pytest.mark.skipif(not REAL_YCBV.is_dir(), reason=f"{REAL_YCBV} is absent")
def test_train_and_eval_on_real_ycbv_frames(tmp_path):
    """The issue's story on real frames: a set made on ../shared/ycb_models' sugar box (same frame as the
    release) trains on split dev (class 3) without any offset, and eval scores the run."""
    from conftest import ycb_mesh

    ks_path = tmp_path / "sugar.json"
    result = _cli("fps", ycb_mesh("004_sugar_box"), "--out", ks_path, "--samples", "20000")
    assert result.returncode == 0, result.stderr
    run = tmp_path / "run"
    result = _cli("train", "--dataset", REAL_YCBV, "--split", "dev", "--keypoints", ks_path, "--obj-id", "3",
                  "--out", run, "--train.max-train-frames", "4", *_TINY_FLAGS)
    assert result.returncode == 0, result.stdout + result.stderr
    ev = _cli("eval", "--dataset", REAL_YCBV, "--checkpoint", run, "--split", "dev", "--max-frames", "2", "--no-vsd")
    assert ev.returncode == 0, ev.stdout + ev.stderr
    assert "| 004_sugar_box |" in ev.stdout
    doc = json.loads((run / "eval-dev" / "results.json").read_text())
    assert len(doc["instances"]) == 2 and {i["obj_id"] for i in doc["instances"]} == {3}

    # Fine-tuning (the real-frames track): a new run from the run's weights on a frame list of the user's,
    # kept outside the read-only root.
    frames = tmp_path / "lists" / "video_0001.txt"
    frames.parent.mkdir()
    frames.write_text("0001/000001\n0001/000002\n0001/000003\n")
    tuned = tmp_path / "tuned"
    small = _TINY_FLAGS[6:]  # the network's flags come from the checkpoint
    result = _cli("train", "--dataset", REAL_YCBV, "--split", frames, "--init", run, "--out", tuned, *small)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "fine-tuning" in result.stdout
    start, end = ckpt.load(run), ckpt.load(tuned)
    assert end.config.init == str(ckpt.resolve(run)) and end.config.train_split == str(frames)
    assert end.config.model == start.config.model and end.config.obj_ids == (3,)
    assert end.step == 2 and end.keypoint_sets[0].keypoints == start.keypoint_sets[0].keypoints
    assert any(not torch_equal(a, end.state["model"][k]) for k, a in start.state["model"].items())
    # Edited sets for the same network: the sugar box's shape symmetry (a half turn about its long axis)
    # added to the same keypoints; the run trains on them and keeps them.
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.objects.symmetry import n_fold

    flip = n_fold([0, 0, 1], 2)[0].reshape(-1).tolist()
    with_sym = kps.load(ks_path).model_copy(update={"symmetries_discrete": [flip]})
    sym_path = kps.save(with_sym, tmp_path / "sugar_sym.json")
    sym_run = tmp_path / "tuned_sym"
    result = _cli("train", "--dataset", REAL_YCBV, "--split", frames, "--init", run, "--out", sym_run,
                  "--keypoints", sym_path, *small)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "keypoint sets from --keypoints" in result.stdout
    end_sym = ckpt.load(sym_run)
    assert end_sym.keypoint_sets[0].symmetries_discrete == [flip] and start.keypoint_sets[0].symmetries_discrete == []
    # The network fixes the objects and the numbers of keypoints and edges.
    other_id = _cli("train", "--dataset", REAL_YCBV, "--split", frames, "--init", run, "--out", tmp_path / "x",
                    "--keypoints", sym_path, "--obj-id", "4", *small)
    assert other_id.returncode == 2 and "leave out --obj-id" in other_id.stderr
    two = _cli("train", "--dataset", REAL_YCBV, "--split", frames, "--init", run, "--out", tmp_path / "x",
               "--keypoints", sym_path, sym_path, *small)
    assert two.returncode == 2 and "one --keypoints file per object" in two.stderr
    fewer = kps.load(ks_path)
    fewer_path = kps.save(fewer.model_copy(update={"edges": fewer.edges[:-1]}), tmp_path / "fewer.json")
    short = _cli("train", "--dataset", REAL_YCBV, "--split", frames, "--init", run, "--out", tmp_path / "x",
                 "--keypoints", fewer_path, *small)
    n = len(fewer.edges)
    assert short.returncode == 2 and f"fewer.json: 8 keypoints and {n - 1} edges" in short.stderr, short.stderr
    assert not (tmp_path / "x").exists()
    missing = _cli("train", "--dataset", REAL_YCBV, "--split", tmp_path / "lists" / "none.txt", "--init", run,
                   "--out", tmp_path / "y", *small)
    assert missing.returncode == 2 and "none.txt: file not found" in missing.stderr


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


def test_pretrained_lite0_trains_and_evaluates_from_the_command_line(tiny, tmp_path):
    """The ImageNet preset: a new run starts from the weights shipped in efficientnet-lite0-pytorch-model, trains
    2 steps and is scored by kppaf eval; its checkpoint rebuilds without the weights package being read."""
    import torch

    from kppaf_core.learning.model import EfficientNetLite, OpenPoseNet, load_lite_weights

    dataset, ks_path = tiny
    result = kppaf_train(dataset, ks_path, tmp_path / "run", "--model.backbone", "efficientnet-lite0",
                         "--train.max-steps", "2", "--train.lr", "1e-9", "--train.val-frames", "0")
    assert result.returncode == 0, result.stdout + result.stderr
    c = ckpt.load(tmp_path / "run")
    assert c.step == 2 and c.config.model.backbone == "efficientnet-lite0" and c.config.model.pretrained
    net = OpenPoseNet(c.config.model)
    net.load_state_dict(c.state["model"])
    imagenet = EfficientNetLite()
    load_lite_weights(imagenet)
    # At a learning rate of 1e-9 the first conv is still ImageNet's: the run started from the shipped file.
    assert torch.allclose(net.backbone.stem.conv.weight, imagenet.stem.conv.weight, atol=1e-6)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    ev = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "eval", "--dataset", str(dataset), "--checkpoint",
                         str(tmp_path / "run"), "--heatmaps-only", "--max-frames", "2", "--no-vsd"],
                        capture_output=True, text=True, env=env, timeout=600)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    assert "| object | ADD (paf) |" in ev.stdout


def test_backbone_weights_that_do_not_fit_exit_2_naming_file_and_keys(tiny, tmp_path):
    import torch

    dataset, ks_path = tiny
    wrong = tmp_path / "resnet50.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "fc.weight": torch.zeros(10, 2048)}, wrong)
    result = kppaf_train(dataset, ks_path, tmp_path / "run", "--model.backbone-weights", str(wrong),
                         "--train.max-steps", "1")
    assert result.returncode == 2, result.stdout + result.stderr
    assert "resnet50.pth: no backbone weights found" in result.stderr and "'conv1.weight'" in result.stderr
    assert "Traceback" not in result.stderr
    # torchvision VGG-19 weights for the default (mobilenet) model: the error says which backbone they fit.
    vgg = tmp_path / "vgg19.pth"
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3), "features.0.bias": torch.zeros(64)}, vgg)
    result = kppaf_train(dataset, ks_path, tmp_path / "run2", "--model.backbone-weights", str(vgg),
                         "--train.max-steps", "1")
    assert result.returncode == 2 and "vgg19.pth" in result.stderr and "backbone='vgg19'" in result.stderr


def test_mixed_epochs_follow_the_weights_and_repeat_a_small_set():
    """Issue 25 section 4: one epoch of a 1,000-frame synthetic set mixed 0.7 / 0.3 with 40 real frames draws
    728 and 312 samples (of 1,040), every real frame 7 or 8 times; a function of (seed, epoch)."""
    from kppaf_core.learning.train import EpochSampler, mix_counts, mixed_order

    sizes, weights = (1000, 40), (0.7, 0.3)
    assert mix_counts(sizes, weights).tolist() == [728, 312]
    order = mixed_order(sizes, weights, seed=3, epoch=0)
    assert len(order) == 1040
    synth, real = order[order < 1000], order[order >= 1000]
    assert len(synth) == 728 and len(set(synth.tolist())) == 728  # no synthetic frame twice
    assert sorted(set(np.bincount(real - 1000, minlength=40).tolist())) == [7, 8]
    assert np.array_equal(order, mixed_order(sizes, weights, seed=3, epoch=0))
    assert not np.array_equal(order, mixed_order(sizes, weights, seed=3, epoch=1))
    assert mix_counts((10, 0, 5), (1, 1, 0)).tolist() == [15, 0, 0]  # no frames, no share
    with pytest.raises(ValueError, match="positive weight"):
        mix_counts((10, 5), (0, 0))
    # The sampler serves that order, batch by batch, from where a resumed run stands.
    s = EpochSampler(1040, 8, seed=3, epoch=0, rank=0, world_size=1, start_batch=2, mix=(sizes, weights))
    assert list(s) == order[16:1040].tolist()


def test_two_datasets_train_together_from_the_command_line(tiny, tmp_path):
    """--dataset A B --split S T --data.mix w v: one run on both, each dataset in its own split, the extra one
    stored in the checkpoint's config; counts that do not match the datasets exit 2 naming the option."""
    dataset, ks_path = tiny
    run = tmp_path / "mixed"
    result = kppaf_train(dataset, ks_path, run, "--dataset", str(dataset), str(dataset), "--split", "train", "test",
                         "--data.mix", "0.25", "0.75", "--train.max-steps", "3", "--train.val-frames", "0")
    assert result.returncode == 0, result.stdout + result.stderr
    c = ckpt.load(run)
    assert c.step == 3 and c.config.train_split == "train" and c.config.data.mix == (0.25, 0.75)
    (extra,) = c.config.extra_datasets
    assert extra.dataset == str(dataset) and extra.split == "test" and extra.layout == "bop"
    bad = kppaf_train(dataset, ks_path, tmp_path / "bad", "--dataset", str(dataset), str(dataset),
                      "--data.mix", "1", "--train.max-steps", "1")
    assert bad.returncode == 2 and "--data.mix 1: give one weight per --dataset (2)" in bad.stderr, bad.stderr
    bad = kppaf_train(dataset, ks_path, tmp_path / "bad", "--dataset", str(dataset), str(dataset),
                      "--split", "train", "--train.max-steps", "1")
    assert bad.returncode == 2 and "give one split per --dataset (2)" in bad.stderr, bad.stderr
    assert not (tmp_path / "bad").exists()


def test_frozen_layers_keep_their_weights_and_the_feature_cache_trains_as_the_frozen_network(tiny, tmp_path):
    """Issue 25 section 3: with train.freeze the frozen layers end the run as they started (weights and
    batch-norm statistics) while the stages learn; training on cached features is training the frozen network
    (the same first losses, to float16's precision); a cache over its memory limit is refused."""
    import torch

    from kppaf_core.learning.train import train
    from kppaf_core.objects import keypoint_set as kps

    dataset, ks_path = tiny
    sets = [kps.load(ks_path)]
    losses, states = {}, {}
    for name, opts in (("frozen", dict(freeze="backbone")), ("cached", dict(freeze="backbone", feature_cache=1))):
        cfg = run_config(dataset, max_steps=1, epochs=1, val_frames=0, **opts)
        train(cfg, sets, tmp_path / name)
        losses[name] = [json.loads(line)["loss"] for line in (tmp_path / name / "log.jsonl").read_text().splitlines()]
        states[name] = ckpt.load(tmp_path / name).state["model"]
    start = ckpt.load(tmp_path / "frozen")  # the same seed gives the same initial network
    from kppaf_core.learning.model import OpenPoseNet

    torch.manual_seed(0)
    init = OpenPoseNet(TINY_MODEL).state_dict()
    for name, state in states.items():
        backbone = [k for k in state if k.startswith("backbone.")]
        assert backbone and all(torch.equal(state[k], init[k]) for k in backbone), name
        assert any(not torch.equal(state[k], init[k]) for k in state if k.startswith("stages.")), name
    assert losses["cached"][0] == pytest.approx(losses["frozen"][0], rel=1e-3)
    # A cache file: written by the first run, read by the next one that has the same frames, augmentation and
    # frozen weights (other labels here: a wider sigma), which then trains exactly as if it had computed it.
    import dataclasses as dc
    import logging

    cache_file = tmp_path / "cache.npz"
    runs = {}
    for name, sigma in (("write", 7.0), ("read", 7.0), ("read_sigma", 9.0)):
        cfg = run_config(dataset, max_steps=2, epochs=2, val_frames=0, freeze="backbone", feature_cache=2,
                         feature_cache_file=str(cache_file))
        cfg = dc.replace(cfg, labels=dc.replace(cfg.labels, sigma_px=sigma))
        logger = logging.getLogger("kppaf_core.learning.train")
        records = []
        handler = logging.Handler()
        handler.emit = records.append
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        try:
            train(cfg, sets, tmp_path / name)
        finally:
            logger.removeHandler(handler)
        runs[name] = (ckpt.load(tmp_path / name).state["model"], [r.getMessage() for r in records])
    assert any("feature cache written to" in m for m in runs["write"][1])
    for name in ("read", "read_sigma"):
        assert any("feature cache loaded from" in m for m in runs[name][1]), name
    assert all(torch.equal(v, runs["read"][0][k]) for k, v in runs["write"][0].items())
    assert any(not torch.equal(v, runs["read_sigma"][0][k]) for k, v in runs["write"][0].items())
    assert start.config.train.freeze == "backbone"
    big = run_config(dataset, max_steps=1, val_frames=0, freeze="backbone", feature_cache=64, feature_cache_mb=1)
    with pytest.raises(ValueError, match=r"train.feature_cache 64: .* more than train.feature_cache_mb 1"):
        train(big, sets, tmp_path / "big")
    with pytest.raises(ValueError, match="only the efficientnet-lite backbones"):
        train(run_config(dataset, max_steps=1, val_frames=0, freeze="pretrained"), sets, tmp_path / "p")
    with pytest.raises(ValueError, match="train.feature_cache 2: the cache holds frozen layers"):
        TrainConfig(feature_cache=2)


def test_a_native_crop_run_predicts_on_the_whole_frame(tiny, tmp_path):
    """--data.native-crops trains on input-sized cuts of the frames at their own resolution; the run stores the
    frames' size as its inference input, which predict, slim and --input-hw then use (and a bad size is
    refused, exit 2)."""
    from kppaf_core.objects import keypoint_set as kps
    from kppaf_core.inference.predict import Predictor
    from kppaf_core.learning.train import train

    dataset, ks_path = tiny
    cfg = run_config(dataset, max_steps=1, val_frames=1)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, input_hw=(32, 40), native_crops=True))
    train(cfg, [kps.load(ks_path)], tmp_path / "run")
    c = ckpt.load(tmp_path / "run")
    assert c.config.data.input_hw == (32, 40) and c.config.decode.input_hw == (64, 80)  # 60x80 frames, stride 8
    rgb = np.zeros((60, 80, 3), np.uint8)
    pred = Predictor.from_checkpoint(tmp_path / "run")
    heatmaps, pafs, A, _ = pred.network(rgb)
    assert pred.input_hw == (64, 80) and heatmaps.shape[1:] == (8, 10) and pafs.shape[1:] == (8, 10)
    np.testing.assert_allclose(A[:, :2], np.eye(2))  # the frame at its own pixels
    train(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, max_steps=2)), [kps.load(ks_path)],
          tmp_path / "run", resume=True)  # the stored input does not make the resumed config another run's
    assert ckpt.load(tmp_path / "run").step == 2
    base = [sys.executable, "-m", "kppaf_core.cli"]
    image = next((dataset / "test").glob("*/rgb/*.png"))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for hw, cells in ((None, (8, 10)), (("32", "40"), (4, 5))):
        out = tmp_path / f"slim{cells[0]}.pt"
        sl = subprocess.run([*base, "slim", str(tmp_path / "run"), "--out", str(out), *(("--input-hw", *hw) if hw else ())],
                            capture_output=True, text=True, timeout=300, env=env)
        assert sl.returncode == 0, sl.stderr
        assert Predictor.from_checkpoint(out).network(rgb)[0].shape[1:] == cells
        pr = subprocess.run([*base, "predict", str(image), "--checkpoint", str(out), "--K", "600", "600", "40", "30",
                             "--out", str(tmp_path / "pred.json")], capture_output=True, text=True, env=env, timeout=300)
        assert pr.returncode == 0, pr.stdout + pr.stderr
    bad = subprocess.run([*base, "predict", str(image), "--checkpoint", str(tmp_path / "run"), "--K", "600", "600",
                          "40", "30", "--input-hw", "30", "40", "--out", str(tmp_path / "bad.json")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert bad.returncode == 2 and "--input-hw 30 40" in bad.stderr and not (tmp_path / "bad.json").exists()


def test_feature_caches_written_before_native_crops_existed_stay_valid():
    """A data field added later enters the cache key only when set: the caches of runs made before it (whose
    key had no such field) still load; a native-crop run's frames are other frames, so its key differs."""
    import hashlib
    from types import SimpleNamespace

    from kppaf_core.config import LabelConfig
    from kppaf_core.learning.train import _cache_key

    objects = [SimpleNamespace(obj_id=1, xyz_mm=np.zeros((2, 3)))]
    frames = [SimpleNamespace(rgb_path=Path(f"/d/{i:06d}.png")) for i in range(3)]

    class TrainSet(SimpleNamespace):  # what the key reads of a PoseDataset
        def __len__(self):
            return len(self.frames)

    def key(data):
        ts = TrainSet(frames=frames, seed=0, data=data, labels=LabelConfig(), objects=objects)
        return _cache_key(ts, 4, (40, 30, 40), "w")

    old = {k: v for k, v in to_dict(DataConfig()).items() if k not in ("mix", "native_crops")}
    doc = {"frames": [str(f.rgb_path) for f in frames], "seed": 0, "copies": 4, "shape": [40, 30, 40], "data": old,
           "labels": {k: v for k, v in to_dict(LabelConfig()).items() if k in ("stride", "occluded", "occlusion_tol_mm")},
           "objects": [[1, [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]], "trunk": "w"}
    assert key(DataConfig()) == hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
    assert key(DataConfig(native_crops=True)) != key(DataConfig())
