"""Checkpoints: self-describing files that hold the weights, the optimiser state, the step, the full run
config and the keypoint sets (with their hashes) the model was trained for.

Written atomically (a temporary file beside the target, flushed, then renamed), so a run killed while
saving leaves the previous checkpoint intact. Loaded with ``torch.load(..., weights_only=True)``: a
checkpoint holds only tensors and plain types.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.atomic import atomic_open
from kppaf_core.config import DecodeConfig, RunConfig, from_dict, to_dict

CHECKPOINT_NAME = "checkpoint.pt"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint. ``state`` holds ``model``, and for resuming ``optimizer``, ``scheduler``,
    ``scaler``; ``step``/``epoch`` count optimiser steps and finished epochs."""

    path: Path
    config: RunConfig
    keypoint_sets: tuple[kps.KeypointSet, ...]
    step: int
    epoch: int
    state: dict[str, Any]
    metrics: dict[str, Any]


def resolve(path: Path | str) -> Path:
    """A run folder or a checkpoint file -> the checkpoint file."""
    path = Path(path)
    return path / CHECKPOINT_NAME if path.is_dir() else path


def save(path: Path | str, *, config: RunConfig, keypoint_sets: list[kps.KeypointSet], step: int, epoch: int,
         state: dict[str, Any], metrics: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint atomically; returns its path."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sets = [kps.dumps(ks) for ks in keypoint_sets]
    payload = {
        "format_version": FORMAT_VERSION,
        "config": to_dict(config),
        "keypoint_sets": sets,
        "keypoint_set_sha256": [hashlib.sha256(s.encode()).hexdigest() for s in sets],
        "step": int(step),
        "epoch": int(epoch),
        "state": state,
        "metrics": metrics or {},
    }
    with atomic_open(path, "wb") as f:
        torch.save(payload, f)
    return path


def load(path: Path | str, *, map_location: str = "cpu") -> Checkpoint:
    """Read a checkpoint (a file, or a run folder holding ``checkpoint.pt``); clear errors name the file."""
    import torch

    path = resolve(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint here (expected a run folder or a .pt file)")
    try:
        raw = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise ValueError(f"{path}: not a readable kppaf checkpoint ({type(err).__name__}: {one_line(err)})"
                         ) from None
    if not isinstance(raw, dict) or raw.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: not a kppaf checkpoint of format {FORMAT_VERSION}")
    _check_fields(path, raw)
    sets = []
    for i, (text, digest) in enumerate(zip(raw["keypoint_sets"], raw["keypoint_set_sha256"])):
        if hashlib.sha256(text.encode()).hexdigest() != digest:
            raise ValueError(f"{path}: keypoint_sets[{i}] does not match its sha256: the checkpoint is corrupt")
        sets.append(kps.loads(text, f"{path}:keypoint_sets[{i}]"))
    try:
        config = from_dict(RunConfig, raw["config"])
    except (ValueError, TypeError) as err:
        raise ValueError(f"{path}: config: {err}") from None
    if len(sets) != len(config.obj_ids):
        raise ValueError(f"{path}: {len(sets)} keypoint sets for the {len(config.obj_ids)} obj_ids of its config")
    return Checkpoint(path=path, config=config, keypoint_sets=tuple(sets), step=int(raw["step"]),
                      epoch=int(raw["epoch"]), state=raw["state"], metrics=dict(raw.get("metrics", {})))


def one_line(err: BaseException) -> str:
    """An error's message on one line: its first line, cut after the first sentence when that runs long
    (torch's unpickling errors run on for paragraphs)."""
    text = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", str(err)).strip()  # torch colours parts of its messages
    first = text.splitlines()[0] if text else repr(err)
    if len(first) > 160 and ". " in first:
        first = first[: first.index(". ") + 1]
    reason = re.search(r"(?:WeightsUnpickler error:|Unsupported global:)\s*(\S[^\n]*)", text)
    if reason is None:
        return first
    # torch's advice (load it unsafely, allowlist the global) is not for a file of unknown origin: the
    # refusal's first sentence and what the unpickler refused, only.
    said = reason.group(1).strip()
    said = said[: said.index(". ") + 1] if ". " in said else said
    return f"{first.split('. ')[0].rstrip('.')}: {said}"


def _check_fields(path: Path, raw: dict) -> None:
    """The checkpoint's fields, each of the type it must have, or a ValueError naming the field."""
    import torch

    def fail(field: str, what: str) -> None:
        raise ValueError(f"{path}: {field}: {what}; the file is not a complete kppaf checkpoint")

    for field, kind in (("config", dict), ("keypoint_sets", list), ("keypoint_set_sha256", list), ("state", dict)):
        if field not in raw:
            fail(field, "missing")
        if not isinstance(raw[field], kind):
            fail(field, f"expected a {kind.__name__}, got {type(raw[field]).__name__}")
    for field in ("step", "epoch"):
        if isinstance(raw.get(field), bool) or not isinstance(raw.get(field), int):
            fail(field, f"expected an integer, got {raw.get(field)!r}")
    if not all(isinstance(t, str) for t in raw["keypoint_sets"]) or not all(
            isinstance(d, str) for d in raw["keypoint_set_sha256"]):
        fail("keypoint_sets", "expected JSON texts with their sha256 digests")
    if len(raw["keypoint_sets"]) != len(raw["keypoint_set_sha256"]):
        fail("keypoint_set_sha256", f"{len(raw['keypoint_set_sha256'])} digests for {len(raw['keypoint_sets'])} sets")
    weights = raw["state"].get("model")
    if not isinstance(weights, dict) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        fail("state.model", "expected the network's weights (a dict of tensors)")
    if "metrics" in raw and not isinstance(raw["metrics"], dict):
        fail("metrics", f"expected a dict, got {type(raw['metrics']).__name__}")


def load_weights(model, c: Checkpoint) -> None:
    """Load ``c``'s network weights into ``model`` (built from ``c.config.model``); weights that do not fit
    it (missing, unexpected, of another shape) are a ValueError naming the file, not a traceback."""
    try:
        model.load_state_dict(c.state["model"])
    except (RuntimeError, KeyError, TypeError) as err:
        first = str(err).strip().splitlines()
        raise ValueError(f"{c.path}: its weights do not fit the network its config describes "
                         f"({' '.join(line.strip() for line in first[:3])[:400]})") from None


def slim(src: Path | str, dst: Path | str, *, decode: DecodeConfig | None = None, weights: dict | None = None
         ) -> Path:
    """A copy of a checkpoint with the weights only (no optimiser or scheduler state): what a trained
    model is shipped as. It predicts and evaluates like the original (with ``decode``: with that decoder,
    stored as its config's ``decode``: input scales, peak threshold...); it cannot be resumed. ``weights``: a
    state dict of the same network to store instead of ``src``'s (``train.average_checkpoints``)."""
    import dataclasses

    from kppaf_core.learning.model import OpenPoseNet

    c = load(src)
    if weights is None:
        load_weights(OpenPoseNet(c.config.model), c)  # never ship weights that fit no network
    config = c.config if decode is None else dataclasses.replace(c.config, decode=decode)
    return save(dst, config=config, keypoint_sets=list(c.keypoint_sets), step=c.step, epoch=c.epoch,
                state={"model": c.state["model"] if weights is None else weights}, metrics=c.metrics)
