"""The configuration of a training run: one frozen dataclass per stage, nested in ``RunConfig``, saved
inside every checkpoint as plain types (so that checkpoints load with ``weights_only=True``).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

from kppaf_core.learning.dataset import DataConfig
from kppaf_core.inference.grouping import GroupConfig
from kppaf_core.learning.labels import LabelConfig
from kppaf_core.learning.model import ModelConfig
from kppaf_core.inference.peaks import PeakConfig
from kppaf_core.inference.pnp import PnPConfig


@dataclass(frozen=True)
class DecodeConfig:
    """Turning network maps into poses."""

    mode: Literal["paf", "heatmaps"] = "paf"
    """``paf``: peaks grouped into instances with the PAFs; ``heatmaps``: the global maximum of each
    heatmap, one instance per class (the paper's ablation)."""
    keep: Literal["best", "all"] = "all"
    """``all``: every instance that gave a pose (several objects of a class in one image; evaluation then
    scores the n highest-scored of a class with n ground truths); ``best``: one instance per class, the
    best PnP (datasets that show each object at most once, such as YCB-V)."""
    peaks: PeakConfig = field(default_factory=PeakConfig)
    group: GroupConfig = field(default_factory=GroupConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)
    scales: tuple[float, ...] = (1.0,)
    """Input scales the network runs at, relative to ``data.input_hw``. The maps of every scale are
    resampled onto the grid of ``data.input_hw`` and averaged before decoding (OpenPose's multi-scale
    search); each scale costs one network pass."""

    def __post_init__(self) -> None:
        if not self.scales or any(not (0.25 <= float(s) <= 4.0) for s in self.scales):
            raise ValueError(f"decode.scales {self.scales!r}: give one or more scales in [0.25, 4]")


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation."""

    epochs: int = 20
    """Passes over the training frames."""
    batch_size: int = 8
    """Effective (global) batch: split evenly over the processes of a distributed run."""
    lr: float = 1e-3
    """Peak learning rate of AdamW."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    warmup_steps: int = 50
    """Linear warm-up steps before the schedule."""
    schedule: Literal["cosine", "constant"] = "cosine"
    """Learning-rate schedule after warm-up."""
    amp: bool = True
    """Mixed precision (bfloat16 autocast) on CUDA; ignored on CPU."""
    num_workers: int = 2
    """Data-loading worker processes per training process."""
    seed: int = 0
    """Seed of initialisation, shuffling and augmentation."""
    max_steps: int | None = None
    """Stop after this many optimiser steps (default: epochs x steps per epoch)."""
    val_frames: int = 32
    """Validation frames scored (AuC) after each epoch; 0 turns validation off."""
    checkpoint_every: int = 100
    """Also write the checkpoint every this many steps (and always at the end of each epoch)."""
    max_train_frames: int | None = None
    """Use at most this many training frames (a quick look at a large dataset)."""
    fg_weight: float = 1.0
    """Weight of the squared error on cells near keypoints and edges (label non-zero) against 1 elsewhere;
    1 is OpenPose's plain MSE. Larger values learn the sparse blobs sooner on a small budget."""


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs, apart from the keypoint sets (saved beside it in the checkpoint)."""

    dataset: str
    """BOP dataset root."""
    obj_ids: tuple[int, ...]
    """Object classes the model learns, in channel order."""
    train_split: str = "train"
    val_split: str | None = "test"
    model: ModelConfig = field(default_factory=ModelConfig.small)
    data: DataConfig = field(default_factory=DataConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A nested config as plain dicts, lists and scalars."""
    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return plain(cfg)


def from_dict(cls: type, data: Mapping[str, Any]) -> Any:
    """Rebuild a (nested) config dataclass from ``to_dict``'s output; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {unknown}; known: {sorted(names)}")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _coerce(hints[name], value)
    return cls(**kwargs)


def _coerce(tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
        return from_dict(tp, value)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        return tuple(_coerce(a, v) for a, v in zip(args, value))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        for arg in typing.get_args(tp):
            if arg is type(None) and value is None:
                return None
        for arg in typing.get_args(tp):
            if arg is not type(None):
                return _coerce(arg, value)
    return value
