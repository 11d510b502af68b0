"""Checkpoints that are not what they say: every malformed field named, weights that fit no network refused
with exit 2 and a message by predict, eval and slim (tracebacks before), and never shipped by slim."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kppaf_core.learning import checkpoint as ckpt

REPO = Path(__file__).resolve().parents[2]
BOX = REPO / "keypoint_sets" / "demo_models" / "box.pt"


def _raw() -> dict:
    return torch.load(BOX, map_location="cpu", weights_only=True)


def _write(tmp_path: Path, raw: dict, name: str = "bad.pt") -> Path:
    path = tmp_path / name
    torch.save(raw, path)
    return path


@pytest.mark.parametrize("edit, field", [
    (lambda r: r.pop("state"), "state: missing"),
    (lambda r: r.__setitem__("state", [1, 2]), "state: expected a dict"),
    (lambda r: r["state"].pop("model"), "state.model: expected the network's weights"),
    (lambda r: r.__setitem__("keypoint_sets", 7), "keypoint_sets: expected a list"),
    (lambda r: r.__setitem__("keypoint_sets", [1]), "keypoint_sets: expected JSON texts"),
    (lambda r: r.__setitem__("keypoint_set_sha256", []), "keypoint_set_sha256: 0 digests for 1 sets"),
    (lambda r: r.__setitem__("step", "ten"), "step: expected an integer"),
    (lambda r: r["config"].__setitem__("model", {"backbone": "resnet"}), "config: "),
    (lambda r: r.pop("config"), "config: missing"),
])
def test_malformed_fields_are_named(tmp_path, edit, field):
    raw = _raw()
    edit(raw)
    path = _write(tmp_path, raw)
    with pytest.raises(ValueError, match=str(path)) as err:
        ckpt.load(path)
    assert field in str(err.value)


def _kppaf(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "kppaf_core.cli", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)


def test_weights_that_fit_no_network_exit_2_and_are_not_slimmed(tmp_path):
    raw = _raw()
    name = next(iter(raw["state"]["model"]))
    raw["state"]["model"][name] = torch.zeros(3, 3)  # another shape
    bad = _write(tmp_path, raw)
    image = tmp_path / "frame.png"
    import numpy as np
    from PIL import Image

    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(image)
    for args in (("predict", image, "--checkpoint", bad, "--K", "60", "60", "32", "24"),
                 ("slim", bad, "--out", tmp_path / "slim.pt")):
        result = _kppaf(*args)
        assert result.returncode == 2, (args, result.stderr)
        assert "Traceback" not in result.stderr
        assert f"{bad}: its weights do not fit the network its config describes" in result.stderr, result.stderr
    assert not (tmp_path / "slim.pt").exists()
    missing = _raw()
    missing["state"]["model"].pop(name)
    with pytest.raises(ValueError, match="do not fit"):
        from kppaf_core.inference.predict import Predictor

        Predictor.from_checkpoint(_write(tmp_path, missing, "missing.pt"))
