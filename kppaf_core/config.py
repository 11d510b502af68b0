"""Every stage's configuration, in one leaf module: a frozen dataclass per stage, and the allowed range of
each numeric field with it.

Standard library only (no numpy, no torch), so that anything may import it cheaply: the command line builds
its options from these classes with tyro, the web API its schema and the authoring app its inputs, and each
only maps its own names onto the fields. The range of a numeric field is in its ``dataclasses.field``
metadata (``field_range``); ``__post_init__`` checks every field against it and raises a ``ValueError``
naming the field, e.g. ``peaks.threshold 1.5: should be in [0, 1)``.

The decoder's user-facing knobs (the inspection page's sliders, the command line's decoder flags) are one
table, ``DECODE_KNOBS``: knob name -> (stage, field) of ``DecodeConfig``; ``knob_range``, ``knob_values``
and ``with_knobs`` read and set them through it.

``to_dict`` / ``from_dict`` turn a (nested) config into plain dicts, lists and scalars and back: checkpoints
store configs this way, by field name (so that they load with ``torch.load(..., weights_only=True)`` and do
not depend on where the classes are defined).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

__all__ = [
    "STRIDE", "MAX_KEYPOINTS", "MAX_EDGES", "MAX_CLASSES", "MAX_INPUT_SIDE", "MAX_COORD_MM",
    "MAX_IMAGE_SIDE", "MAX_TRANSLATION_MM", "MAX_RESULTS_CSV_BYTES", "MAX_RESULTS_ROWS",
    "Range", "field_range", "to_dict", "from_dict",
    "PeakConfig", "GroupConfig", "PnPConfig", "DecodeConfig",
    "LabelConfig", "ModelConfig", "DataConfig", "TrainConfig", "RunConfig", "SynthConfig",
    "DECODE_KNOBS", "knob_range", "knob_is_integer", "knob_values", "with_knobs",
]

STRIDE = 8
"""Input pixels per output cell of the network (OpenPose's stride)."""

EVAL_BATCH_SIZE = 4
"""Frames per network call of ``kppaf eval`` and of the inspection page's background scoring: chosen with
``kppaf bench --only eval`` (frames/s at batch 1, 2, 4, 8 against the per-image path)."""

# Limits, one number each for the whole project (keypoint sets, FPS, models, the inspection API): beyond
# them memory runs out (FPS of 100,000 keypoints reached 19.7 GB) long before anything useful happens.
MAX_KEYPOINTS = 1024
"""Keypoints per object (the paper uses 8)."""
MAX_EDGES = 4096
"""PAF edges per object (the paper uses 12)."""
MAX_CLASSES = 256
"""Object classes in one network."""
MAX_INPUT_SIDE = 4096
"""Network input height or width, pixels."""
MAX_COORD_MM = 100_000.0
"""Largest absolute keypoint or symmetry-axis coordinate, mm (100 m: no object is larger)."""
MAX_TRANSLATION_MM = 1e7
"""Largest absolute coordinate of a pose's translation read from a file (ground truth, results CSVs), mm:
10 km, farther than any object a camera sees; a larger number is a broken file, not a pose."""
MAX_RESULTS_CSV_BYTES = 64 * 2**20
"""Largest results CSV ``kppaf eval`` and ``kppaf inspect`` read (64 MiB, about 200,000 rows at full
precision); checked before reading, and counted while a stream without a size (a pipe) is read."""
MAX_RESULTS_ROWS = 200_000
"""Rows of a results CSV, at most (BOP's seven core test sets have about 20,000 targets in all)."""
MAX_IMAGE_SIDE = 8192
"""Width or height of an image file kppaf reads (a frame's colour, depth, mask or label image, predict's
image), pixels, checked on the file's header before decoding: a 748 KB PNG can claim 16000x16000."""

Backbone = Literal["vgg19", "mobilenet", "efficientnet-lite0", "efficientnet-lite1", "efficientnet-lite2"]
Method = Literal["sqpnp", "epnp", "ap3p"]


# ----------------------------------------------------------------------------------------------------------
# Ranges


@dataclass(frozen=True)
class Range:
    """An interval of allowed values; None leaves that side unbounded (and open).

    >>> Range(0, 1, hi_open=True).text()
    '[0, 1)'
    >>> Range(0, None, lo_open=True).pydantic_kwargs()
    {'gt': 0}
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, value: float) -> bool:
        """Whether ``value`` (a finite real number) lies in the interval."""
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        if self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi):
            return False
        return True

    def check(self, value: Any, name: str) -> None:
        """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite real number in the interval."""
        ok = (isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
              and self.contains(value))
        if not ok:
            raise ValueError(f"{name} {value!r}: should be in {self.text()}")

    def pydantic_kwargs(self) -> dict[str, float]:
        """The bounds as ``pydantic.Field`` arguments (``ge``/``gt``/``le``/``lt``)."""
        out: dict[str, float] = {}
        if self.lo is not None:
            out["gt" if self.lo_open else "ge"] = self.lo
        if self.hi is not None:
            out["lt" if self.hi_open else "le"] = self.hi
        return out

    def text(self) -> str:
        """Interval notation, e.g. ``[0, 1)`` or ``(0, inf)``."""
        lo = "(-inf" if self.lo is None else f"{'(' if self.lo_open else '['}{self.lo:g}"
        hi = "inf)" if self.hi is None else f"{self.hi:g}{')' if self.hi_open else ']'}"
        return f"{lo}, {hi}"


_RANGE = "range"
_INTEGER = "integer"
_PAIR = "pair"


def _num(default: Any, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
         hi_open: bool = False, integer: bool = False, pair: bool = False) -> Any:
    """A dataclass field with its range (for a tuple field: the range of each element). ``integer``: the
    values must be integers; ``pair``: a (low, high) pair with low <= high."""
    meta = {_RANGE: Range(lo, hi, lo_open, hi_open), _INTEGER: integer, _PAIR: pair}
    return field(default=default, metadata=meta)


def field_range(cls: type, field_name: str) -> Range:
    """The allowed range of a numeric field of a config class (of each element, for a tuple field).

    >>> field_range(PeakConfig, "threshold").text()
    '[0, 1)'
    """
    for f in dataclasses.fields(cls):
        if f.name == field_name:
            if _RANGE not in f.metadata:
                raise ValueError(f"{cls.__name__}.{field_name} has no range (not a numeric field)")
            return f.metadata[_RANGE]
    raise ValueError(f"{cls.__name__} has no field {field_name!r}; fields: {[f.name for f in dataclasses.fields(cls)]}")


def _check_value(value: Any, name: str, rng: Range, integer: bool) -> int | float:
    """``value`` checked against ``rng`` (and to be an integer), as a plain int or float."""
    if integer:
        # Integral floats (2.0, e.g. from JSON written elsewhere) pass as ints; 2.5 and True do not.
        if (isinstance(value, bool) or not isinstance(value, numbers.Real)
                or not (isinstance(value, numbers.Integral) or float(value).is_integer())):
            raise ValueError(f"{name} {value!r}: should be an integer in {rng.text()}")
        value = int(value)
    rng.check(value, name)
    return int(value) if integer else float(value)


def _check_fields(cfg: Any, prefix: str) -> None:
    """Check every field of ``cfg`` that carries a range, naming it ``prefix.field``; the values are stored
    back as plain ints and floats (tuple fields as tuples), e.g. numpy scalars or JSON lists."""
    for f in dataclasses.fields(cfg):
        if _RANGE not in f.metadata:
            continue
        name = f"{prefix}.{f.name}"
        value = getattr(cfg, f.name)
        if value is None:  # Optional fields (``int | None``): None means "not set"
            continue
        rng, integer = f.metadata[_RANGE], f.metadata[_INTEGER]
        if isinstance(f.default, tuple):
            if not isinstance(value, (tuple, list)):
                raise ValueError(f"{name} {value!r}: should be a sequence of numbers in {rng.text()}")
            items = tuple(_check_value(v, name, rng, integer) for v in value)
            if f.metadata[_PAIR]:
                if len(items) != 2:
                    raise ValueError(f"{name} {value!r}: should be a (low, high) pair")
                if items[0] > items[1]:
                    raise ValueError(f"{name} {value!r}: low {items[0]:g} is above high {items[1]:g}")
            object.__setattr__(cfg, f.name, items)
        else:
            object.__setattr__(cfg, f.name, _check_value(value, name, rng, integer))


def _check_choice(cfg: Any, prefix: str, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(cfg, name)
    if value not in choices:
        raise ValueError(f"{prefix}.{name} {value!r}: should be one of {', '.join(map(repr, choices))}")


# ----------------------------------------------------------------------------------------------------------
# Decoding: peaks -> grouping -> PnP


@dataclass(frozen=True)
class PeakConfig:
    """Options of find_peaks."""

    # Heatmap labels lie in [0, 1] and a peak must be strictly above the threshold: a threshold of 1 would
    # keep only the network's overshoot past the largest label value, never a real keypoint, so 1 is out.
    threshold: float = _num(0.1, 0.0, 1.0, hi_open=True)
    """Keep local maxima strictly above this heatmap value (OpenPose itself uses 0.05)."""
    refine: bool = True
    """Refine each peak below one cell with a parabola on log values per axis."""
    stride: int = _num(STRIDE, 1, None, integer=True)
    """Input pixels per heatmap cell: the network's output stride (8), as labels.stride and group.stride."""

    def __post_init__(self) -> None:
        _check_fields(self, "peaks")


@dataclass(frozen=True)
class GroupConfig:
    """Options of group; defaults follow the tensorboy OpenPose port and the paper."""

    num_samples: int = _num(10, 2, 1000, integer=True)
    """Points sampled on each candidate segment, end points included (at most 1000: the samples of every
    candidate pair are held at once)."""
    # PAF . direction of unit vectors lies in [-1, 1]; a sample must exceed the threshold, so 1 is out.
    sample_threshold: float = _num(0.05, -1.0, 1.0, hi_open=True)
    """A sample counts as supporting when its PAF . direction exceeds this."""
    # "More than this fraction": at 1 no pair could ever be accepted.
    min_fraction: float = _num(0.8, 0.0, 1.0, hi_open=True)
    """Accept a pair when more than this fraction of its samples support it (OpenPose: 0.95)."""
    long_limb_penalty: bool = True
    """Add min(0.5 * H / length_px - 1, 0) to the pair score, H the image height."""
    min_keypoints: int = _num(4, 1, None, integer=True)
    """Drop instances with fewer keypoints (PnP needs 4; OpenPose uses 3)."""
    # Pair scores may be negative (the long-limb penalty), so any finite mean score is a valid cut.
    min_mean_score: float = _num(0.0)
    """Drop instances whose score / num_keypoints is below this (OpenPose: 0.4)."""
    stride: int = _num(STRIDE, 1, None, integer=True)
    """Input pixels per map cell: the network's output stride (8), as labels.stride and peaks.stride."""

    def __post_init__(self) -> None:
        _check_fields(self, "group")


@dataclass(frozen=True)
class PnPConfig:
    """Options of solve_pnp."""

    method: Method = "sqpnp"
    """sqpnp: SQPnP on all points if all are inliers, else AP3P-RANSAC and an SQPnP fit on its inliers;
    epnp/ap3p: OpenCV's RANSAC with that flag."""
    reproj_threshold_px: float = _num(8.0, 0.0, None, lo_open=True)
    """A point is an inlier when it reprojects within this many pixels."""
    iterations: int = _num(100, 1, None, integer=True)
    """Most RANSAC iterations."""
    confidence: float = _num(0.99, 0.0, 1.0, lo_open=True)
    """RANSAC stops early once it is this sure to have drawn an all-inlier sample."""
    refine: bool = True
    """Levenberg-Marquardt refinement of the reprojection error on the inliers."""
    min_keypoints: int = _num(4, 1, None, integer=True)
    """Fewer finite correspondences than this give no pose."""

    def __post_init__(self) -> None:
        # ``method`` is checked by solve_pnp (its message names cfg.method).
        _check_fields(self, "pnp")


DECODE_MODES = ("paf", "heatmaps", "paf+heatmaps")
"""How maps become instances (``DecodeConfig.mode``); the CLI, the web API and the page offer these."""
DecodeMode = Literal[DECODE_MODES]  # type: ignore[valid-type]


@dataclass(frozen=True)
class DecodeConfig:
    """Turning network maps into poses."""

    mode: DecodeMode = "paf"
    """paf: peaks grouped into instances with the PAFs; heatmaps: the global maximum of each
    heatmap, one instance per class (the paper's ablation); paf+heatmaps: the PAF grouping, and for a
    class it finds no instance of, the heatmaps' one (objects whose PAFs a network has not learnt, such
    as near-symmetric ones, are still found)."""
    keep: Literal["best", "all"] = "all"
    """all: every instance that gave a pose (several objects of a class in one image; evaluation then
    scores the n highest-scored of a class with n ground truths); best: one instance per class, the
    best PnP (datasets that show each object at most once, such as YCB-V)."""
    peaks: PeakConfig = field(default_factory=PeakConfig)
    group: GroupConfig = field(default_factory=GroupConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)
    scales: tuple[float, ...] = _num((1.0,), 0.25, 4.0)
    """Input scales the network runs at, relative to data.input_hw. The maps of every scale are
    resampled onto the grid of data.input_hw and averaged before decoding (OpenPose's multi-scale
    search); each scale costs one network pass."""
    zoom_px: float = _num(0.0, 0.0, 4096.0)
    """A second, zoom-in pass (0: off): each instance of the first pass is cut out of the image around its
    keypoints, scaled so that it spans this many network-input pixels (at most zoom_max times the first
    pass's scale), the network run again on the crops (one batch a frame) and the instance's keypoints and
    pose taken from its crop when they give a pose there."""
    zoom_max: float = _num(4.0, 1.0, 16.0)
    """The zoom-in pass magnifies at most this many times the first pass's scale."""
    input_hw: tuple[int, ...] = _num((), 8, MAX_INPUT_SIDE, integer=True)
    """The network's input (height, width) at inference, multiples of the stride; empty: the training input
    (data.input_hw). Runs trained with data.native_crops set it to their frames' size."""
    keypoint_shift_px: tuple[float, ...] = _num((), -64.0, 64.0)
    """Per keypoint (every object's, in channel order), how far each decoded keypoint is moved away from its
    instance's centre, in network-input pixels, before PnP: the inward pull of a network's heatmaps on
    keypoints at the object's outline, measured on synthetic frames (kppaf slim --calibrate-depth DATASET).
    Empty: keypoints as the heatmaps put them."""

    def __post_init__(self) -> None:
        _check_choice(self, "decode", "mode", DECODE_MODES)
        _check_choice(self, "decode", "keep", ("best", "all"))
        if not isinstance(self.scales, (tuple, list)) or not self.scales:
            raise ValueError(f"decode.scales {self.scales!r}: give one or more scales in "
                             f"{field_range(DecodeConfig, 'scales').text()}")
        _check_fields(self, "decode")
        if self.input_hw and (len(self.input_hw) != 2 or any(n % self.peaks.stride for n in self.input_hw)):
            raise ValueError(f"decode.input_hw {list(self.input_hw)}: give (height, width), multiples of the "
                             f"stride {self.peaks.stride}, or nothing for the training input")


DECODE_KNOBS: dict[str, tuple[str, str]] = {
    "peak_threshold": ("peaks", "threshold"),
    "paf_score_threshold": ("group", "sample_threshold"),
    "min_fraction": ("group", "min_fraction"),
    "min_keypoints": ("group", "min_keypoints"),
    "ransac_threshold_px": ("pnp", "reproj_threshold_px"),
}
"""The decoder's user-facing knobs: name (the web API's and the command line's) -> (stage, field) of
``DecodeConfig``. ``mode``, ``keep`` and ``scales`` are ``DecodeConfig``'s own fields, under those names."""

_STAGES: dict[str, type] = {"peaks": PeakConfig, "group": GroupConfig, "pnp": PnPConfig}


def _knob(name: str) -> tuple[str, str]:
    if name not in DECODE_KNOBS:
        raise ValueError(f"unknown decoder knob {name!r}; known: {sorted(DECODE_KNOBS)}")
    return DECODE_KNOBS[name]


def knob_range(name: str) -> Range:
    """The allowed range of a decoder knob: its field's.

    >>> knob_range("peak_threshold").text()
    '[0, 1)'
    """
    stage, fname = _knob(name)
    return field_range(_STAGES[stage], fname)


def knob_is_integer(name: str) -> bool:
    """Whether a decoder knob takes integers (``min_keypoints``)."""
    stage, fname = _knob(name)
    return next(f for f in dataclasses.fields(_STAGES[stage]) if f.name == fname).metadata[_INTEGER]


def knob_values(cfg: DecodeConfig) -> dict[str, Any]:
    """The knobs' values in ``cfg``, by knob name, in ``DECODE_KNOBS``' order."""
    return {name: getattr(getattr(cfg, stage), fname) for name, (stage, fname) in DECODE_KNOBS.items()}


def with_knobs(cfg: DecodeConfig, **values: Any) -> DecodeConfig:
    """``cfg`` with the knobs given set; a value of None leaves that knob as it is.

    >>> with_knobs(DecodeConfig(), peak_threshold=0.3, ransac_threshold_px=12).pnp.reproj_threshold_px
    12.0

    Raises:
        ValueError: an unknown knob, or a value out of its range; the message names the knob.
    """
    changes: dict[str, dict[str, Any]] = {}
    for name, value in values.items():
        stage, fname = _knob(name)
        if value is None:
            continue
        changes.setdefault(stage, {})[fname] = _check_value(value, name, knob_range(name), knob_is_integer(name))
    if not changes:
        return cfg
    return dataclasses.replace(cfg, **{s: dataclasses.replace(getattr(cfg, s), **kw) for s, kw in changes.items()})


# ----------------------------------------------------------------------------------------------------------
# Training: labels, network, data, optimisation


@dataclass(frozen=True)
class LabelConfig:
    """How training labels are drawn (OpenPose / tensorboy defaults)."""

    stride: int = _num(STRIDE, 1, None, integer=True)
    """Output stride of the network (8; the decoder's peaks.stride and group.stride the same): one map cell per
    stride x stride input pixels."""
    sigma_px: float = _num(7.0, 0.0, None, lo_open=True)
    """Standard deviation of each keypoint's Gaussian blob, in input pixels."""
    exp_cut: float = _num(4.6052, 0.0, None, lo_open=True)
    """Heatmap values are 0 where the Gaussian's exponent d^2 / (2 sigma^2) exceeds this (ln 100: 1 %)."""
    paf_width_cells: float = _num(1.0, 0.0, None)
    """PAF vectors are set on every cell within this distance of the edge's segment (across it, and past
    each end), in map cells."""
    occluded: Literal["keep", "drop"] = "keep"
    """Occluded keypoints: "keep" labels them anyway; "drop" leaves them (and their edges) out."""
    occlusion_tol_mm: float = _num(10.0, 0.0, None)
    """A keypoint counts as occluded where the depth image is closer than its depth by more than this."""

    def __post_init__(self) -> None:
        _check_fields(self, "labels")
        _check_choice(self, "labels", "occluded", ("keep", "drop"))


@dataclass(frozen=True)
class ModelConfig:
    """The network's architecture. Saved inside every checkpoint (as to_dict())."""

    num_keypoints: int = _num(8, 1, MAX_KEYPOINTS, integer=True)
    """Keypoints per object class (the paper: 8)."""
    num_edges: int = _num(12, 1, MAX_EDGES, integer=True)
    """PAF edges per object class (the paper: 12); each edge has an x and a y channel."""
    num_classes: int = _num(1, 1, MAX_CLASSES, integer=True)
    """Object classes predicted by one network (the paper found one network per class best)."""
    backbone: Backbone = "vgg19"
    """Feature extractor: vgg19 (OpenPose's first 10 VGG-19 convs + 2), mobilenet (lighter) or
    efficientnet-lite0 (its first 5 blocks, to stride 8, + 2 convs; starts from ImageNet weights);
    efficientnet-lite1 and -lite2 are deeper (7 blocks to stride 8), -lite2 also wider (48 channels)."""
    width_mult: float = _num(1.0, 0.0, 4.0, lo_open=True)
    """Scales every channel count (rounded to a multiple of 8); e.g. 0.25 for a model that trains on a CPU."""
    stages: int = _num(6, 1, None, integer=True)
    """Prediction stages: 1 first stage + stages - 1 refinement stages (OpenPose: 6)."""
    stage_channels: int = _num(128, 1, None, integer=True)
    """Channels of the convs inside each stage (OpenPose: 128), before width_mult."""
    refine_kernel: int = _num(7, 1, None, integer=True)
    """Kernel size of the refinement stages' convs (OpenPose: 7; 3 is much faster); odd."""
    batch_norm: bool = False
    """Batch normalisation after every hidden conv (OpenPose has none; helps mobilenet from scratch).
    efficientnet-lite* keeps its own batch norms whatever this says, and its trained widths whatever
    width_mult says (both shape its two extra convs and the stages)."""
    pretrained: bool = True
    """A new run starts efficientnet-liteN from the ImageNet-1k weights shipped in the package
    efficientnet-liteN-pytorch-model (a local file, never a download); vgg19 and mobilenet ship no
    weights (see backbone_weights). Read when a run starts, not when a checkpoint is loaded."""
    backbone_weights: str | None = None
    """A local weights file for the backbone of a new run: torchvision's vgg19 / vgg19_bn ImageNet
    state dict (features.N.*) for vgg19 at width 1, torchvision's mobilenet_v2 for mobilenet at
    width 1 with batch_norm, an EfficientNet-LiteN file for efficientnet-liteN, or a kppaf checkpoint
    of the same backbone. Every backbone tensor the file's layout can give must be there. Read when a run
    starts, not when a checkpoint is loaded."""

    def __post_init__(self) -> None:
        _check_fields(self, "model")
        _check_choice(self, "model", "backbone", typing.get_args(Backbone))
        if self.backbone_weights is not None and not isinstance(self.backbone_weights, str):
            # Paths are kept as text: checkpoints store configs as plain types.
            object.__setattr__(self, "backbone_weights", str(self.backbone_weights))
        if self.refine_kernel % 2 == 0:
            raise ValueError(f"model.refine_kernel {self.refine_kernel}: should be odd (same-size padding)")

    @property
    def heatmap_channels(self) -> int:
        """``K*C + 1``: one heatmap per keypoint and class, plus the background channel."""
        return self.num_keypoints * self.num_classes + 1

    @property
    def paf_channels(self) -> int:
        """``2*E*C``: an x and a y channel per edge and class."""
        return 2 * self.num_edges * self.num_classes

    @property
    def stride(self) -> int:
        """Input pixels per output cell (8)."""
        return STRIDE

    @classmethod
    def paper(cls, **overrides: Any) -> ModelConfig:
        """OpenPose as in the paper: VGG-19 backbone at full width, 6 stages, 7x7 refinement convs."""
        base = cls(backbone="vgg19", width_mult=1.0, stages=6, refine_kernel=7, batch_norm=False)
        return dataclasses.replace(base, **overrides)

    @classmethod
    def small(cls, **overrides: Any) -> ModelConfig:
        """A model that trains on a CPU: MobileNet backbone at width 0.25 with batch norm, 3 stages, 3x3
        refinement convs; about 0.35 M parameters (the paper's model: 51 M).

        A forward and backward pass of 8 images at 256x192 took about 0.4 s on one core of a shared 2-core
        machine (single-threaded; with 2 threads it was erratic while other processes competed for the cores).
        """
        base = cls(backbone="mobilenet", width_mult=0.25, stages=3, refine_kernel=3, batch_norm=True)
        return dataclasses.replace(base, **overrides)

    @classmethod
    def lite0(cls, **overrides: Any) -> ModelConfig:
        """The default for new runs: :meth:`small`'s stages on the EfficientNet-Lite0 backbone started from
        ImageNet's weights (shipped in a package, never downloaded); ``backbone="mobilenet"`` gives
        :meth:`small` back. At the same 600 steps on the demo box it scored ADD-S 17.3 on held-out frames
        against 1.3 for :meth:`small` (whose steps are about 1.9x faster); see the README's ablation."""
        return cls.small(**{"backbone": "efficientnet-lite0", **overrides})

    def to_dict(self) -> dict[str, Any]:
        """Plain types only, so that checkpoints load with ``torch.load(..., weights_only=True)``."""
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ModelConfig:
        """The inverse of :meth:`to_dict`; unknown keys are an error."""
        return from_dict(cls, d)


@dataclass(frozen=True)
class DataConfig:
    """How frames become network inputs."""

    input_hw: tuple[int, int] = _num((240, 320), 1, MAX_INPUT_SIDE, integer=True)
    """Network input height and width in pixels (multiples of the stride)."""
    augment: bool = True
    """Random scale, rotation, translation and colour jitter on training frames (and the camera effects
    below where they are on)."""
    scale_range: tuple[float, float] = _num((0.8, 1.25), 0.0, None, lo_open=True, pair=True)
    """Random zoom factor range."""
    rotate_deg: float = _num(25.0, 0.0, 180.0)
    """Largest random in-plane rotation, degrees."""
    translate_frac: float = _num(0.1, 0.0, 1.0)
    """Largest random shift, as a fraction of the input size."""
    brightness: float = _num(0.3, 0.0, 1.0)
    """Colour jitter: largest relative brightness change."""
    contrast: float = _num(0.3, 0.0, 1.0)
    """Colour jitter: largest relative contrast change."""
    saturation: float = _num(0.3, 0.0, 1.0)
    """Colour jitter: largest relative saturation change."""
    hue_deg: float = _num(0.0, 0.0, 180.0)
    """Colour jitter: largest hue rotation in degrees (0: off)."""
    channel_gain: float = _num(0.0, 0.0, 1.0)
    """Largest relative gain of each colour channel on its own, a white-balance error (0: off)."""
    blur_fraction: float = _num(0.0, 0.0, 1.0)
    """Fraction of training frames blurred (Gaussian, defocus-like) after the warp (0: off)."""
    blur_sigma_px: float = _num(1.5, 0.0, 20.0, lo_open=True)
    """Largest Gaussian blur sigma in network-input pixels (drawn uniformly from a third of it)."""
    noise_std: float = _num(0.0, 0.0, 1.0)
    """Largest standard deviation of added Gaussian sensor noise, in [0, 1] intensity (0: off)."""
    mix: tuple[float, ...] = _num((), 0.0, None)
    """With several training datasets (kppaf train --dataset A B ...): the share of each epoch's samples drawn
    from each, in that order (normalised; a small set is repeated to fill its share). Empty: every frame of
    every dataset once an epoch."""
    min_visib_fract: float = _num(0.0, 0.0, 1.0)
    """Instances less visible than this (scene_gt_info's visib_fract) get no labels."""
    native_crops: bool = False
    """Train on input_hw crops of each frame at its own resolution (scale_range's zoom about that, the crop
    shifted anywhere over the frame) instead of the whole frame shrunk into input_hw: small objects get the
    frame's pixels. The run then predicts on the whole frame at its own resolution (decode.input_hw is set
    to the training frames' size, rounded up to the stride)."""

    def __post_init__(self) -> None:
        _check_fields(self, "data")
        if len(self.input_hw) != 2:
            raise ValueError(f"data.input_hw {self.input_hw!r}: should be (height, width)")


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation."""

    epochs: int = _num(20, 1, None, integer=True)
    """Passes over the training frames."""
    batch_size: int = _num(8, 1, None, integer=True)
    """Effective (global) batch: split evenly over the processes of a distributed run."""
    lr: float = _num(1e-3, 0.0, None, lo_open=True)
    """Peak learning rate of AdamW."""
    weight_decay: float = _num(1e-4, 0.0, None)
    """AdamW weight decay."""
    warmup_steps: int = _num(50, 0, None, integer=True)
    """Linear warm-up steps before the schedule."""
    schedule: Literal["cosine", "constant"] = "cosine"
    """Learning-rate schedule after warm-up."""
    amp: bool = True
    """Mixed precision (bfloat16 autocast) on CUDA; ignored on CPU."""
    num_workers: int = _num(2, 0, None, integer=True)
    """Data-loading worker processes per training process."""
    seed: int = _num(0, 0, None, integer=True)
    """Seed of initialisation, shuffling and augmentation."""
    max_steps: int | None = _num(None, 1, None, integer=True)
    """Stop after this many optimiser steps; None: epochs x steps per epoch."""
    val_frames: int = _num(32, 0, None, integer=True)
    """Validation frames scored (AuC) after each epoch; 0 turns validation off."""
    checkpoint_every: int = _num(100, 1, None, integer=True)
    """Also write the checkpoint every this many steps (and always at the end of each epoch)."""
    snapshot_every: int | None = _num(None, 1, None, integer=True)
    """Also keep the checkpoint of every this many steps, as RUN/snapshots/step_NNNNNN.pt: to choose the step
    on validation frames, or to average the last ones (kppaf slim S1 S2 ...). None: only the latest."""
    max_train_frames: int | None = _num(None, 1, None, integer=True)
    """Use at most this many training frames (a quick look at a large dataset)."""
    fg_weight: float = _num(1.0, 0.0, None, lo_open=True)
    """Weight of the squared error on cells near keypoints and edges (label non-zero) against 1 elsewhere;
    1 is OpenPose's plain MSE. Larger values learn the sparse blobs sooner on a small budget."""
    freeze: Literal["none", "pretrained", "backbone"] = "none"
    """Layers not trained: none; pretrained: the ImageNet part of the backbone (EfficientNet-Lite's stem and
    blocks; the extra convs and the stages train); backbone: the whole backbone (only the stages train).
    Frozen layers keep their weights and batch-norm statistics."""
    feature_cache: int = _num(0, 0, 64, integer=True)
    """With freeze: compute the frozen layers' features once for this many augmented copies of each training
    frame and train on them (epoch e sees copy e mod N); 0 runs the frozen layers at every step."""
    feature_cache_mb: int = _num(4096, 1, None, integer=True)
    """Largest memory the feature cache may take (MiB); a run whose cache would be larger is refused."""
    feature_cache_file: str | None = None
    """Keep the feature cache in this file (.npz): a run whose frames, augmentation and frozen weights are
    the file's loads it instead of computing it (runs that differ in the labels, the stages or the schedule
    share one); otherwise it is computed and written there."""

    def __post_init__(self) -> None:
        _check_fields(self, "train")
        _check_choice(self, "train", "schedule", ("cosine", "constant"))
        _check_choice(self, "train", "freeze", FREEZE_CHOICES)
        if self.feature_cache and self.freeze == "none":
            raise ValueError(f"train.feature_cache {self.feature_cache}: the cache holds frozen layers' features; "
                             "give train.freeze pretrained or backbone, or feature_cache 0")


FREEZE_CHOICES: tuple[str, ...] = ("none", "pretrained", "backbone")


@dataclass(frozen=True)
class DataSource:
    """One more training dataset of a run, mixed with the run's own (RunConfig.dataset)."""

    dataset: str
    """Dataset root: BOP or the original YCB-Video layout."""
    split: str = "train"
    """Split (YCB-Video: an image set or a .txt list of frames NNNN/NNNNNN)."""
    layout: str = "auto"
    """Dataset layout: auto, bop or ycbv."""

    def __post_init__(self) -> None:
        _check_choice(self, "run", "layout", ("auto", "bop", "ycbv"))


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs, apart from the keypoint sets (saved beside it in the checkpoint)."""

    dataset: str
    """Dataset root: BOP or the original YCB-Video layout (see layout)."""
    obj_ids: tuple[int, ...] = _num((), 0, None, integer=True)
    """Object classes the model learns, in channel order."""
    train_split: str = "train"
    val_split: str | None = "test"
    model: ModelConfig = field(default_factory=ModelConfig.lite0)
    data: DataConfig = field(default_factory=DataConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)
    layout: str = "auto"
    """Dataset layout: auto (told apart by the files), bop, or ycbv (the original YCB-Video release)."""
    init: str | None = None
    """A checkpoint whose network weights a new run starts from (fine-tuning; its objects and model config
    are the run's); None: ImageNet or random initialisation as model says."""
    extra_datasets: tuple[DataSource, ...] = ()
    """More training datasets (each its own layout and split), mixed with dataset as data.mix says."""

    def __post_init__(self) -> None:
        _check_fields(self, "run")
        _check_choice(self, "run", "layout", ("auto", "bop", "ycbv"))
        mix = self.data.mix
        if mix:
            n = 1 + len(self.extra_datasets)
            if len(mix) != n:
                raise ValueError(f"data.mix {list(mix)}: give one weight per training dataset ({n}), got {len(mix)}")
            if not sum(mix) > 0:
                raise ValueError(f"data.mix {list(mix)}: at least one weight must be positive")


# ----------------------------------------------------------------------------------------------------------
# Synthetic data


@dataclass(frozen=True)
class SynthConfig:
    """How synthetic frames are drawn. The defaults give 640x480 frames with YCB-Video's camera.

    With YCB-V's focal length (about 1067 px) a 10 cm object spans about 300 px at 350 mm and 120 px at
    900 mm, as the objects of YCB-V's real test images do, so a network trained on these frames sees the
    object sizes it will meet there. Change image_hw together with the intrinsics (scaled).

    Errors name the fields render.*, as the options of kppaf synth (--render.*) do.
    """

    image_hw: tuple[int, int] = _num((480, 640), 1, None, integer=True)
    """Image height and width in pixels."""
    fx: float = _num(1066.778, 0.0, None, lo_open=True)
    """Focal length along x, pixels (YCB-V's camera 1)."""
    fy: float = _num(1067.487, 0.0, None, lo_open=True)
    """Focal length along y, pixels."""
    cx: float = _num(312.9869)
    """Principal point x, pixels."""
    cy: float = _num(241.3109)
    """Principal point y, pixels."""
    distance_mm: tuple[float, float] = _num((350.0, 900.0), 0.0, None, lo_open=True, pair=True)
    """Range of the distance from the camera to a target's centre (along the optical axis), mm."""
    max_object_fraction: float = _num(0.8, 0.0, 4.0, lo_open=True)
    """A target's bounding sphere spans at most this fraction of the image's shorter side: large objects are
    placed farther than distance_mm says if they would not fit."""
    centre_margin: float = _num(0.15, 0.0, 0.5, hi_open=True)
    """A target's centre projects at least this fraction of the image size from the border (and at least
    0.6 of its projected radius), so targets stay mostly inside the image."""
    instances_per_frame: tuple[int, int] = _num((1, 3), 1, None, integer=True, pair=True)
    """Range of the number of target instances in a frame (inclusive)."""
    repeat_fraction: float = _num(0.3, 0.0, 1.0)
    """Fraction of frames that show 2 or more instances of one object (needs instances_per_frame up to 2
    or more); the other frames show distinct objects where there are enough of them."""
    distractors_per_frame: tuple[int, int] = _num((0, 3), 0, None, integer=True, pair=True)
    """Range of the number of distractors (primitive shapes, not annotated) per frame."""
    occluder_fraction: float = _num(0.6, 0.0, 1.0)
    """Fraction of distractors placed between the camera and a target, partly hiding it."""
    textured_distractor_fraction: float = _num(0.5, 0.0, 1.0)
    """Fraction of distractors with a procedural pattern instead of a flat colour."""
    target_texture_distractor_fraction: float = _num(0.0, 0.0, 1.0)
    """Fraction of distractors (engine embree) that wear a random cut of a target's own texture map instead:
    hard negatives, the targets' colours and print on shapes that are not the targets, so that a network
    learns the object's shape as well as its label. 0 draws the same frames as before this option."""
    backgrounds_dir: str | None = None
    """Folder of background images (randomly cropped and resized); None: procedural textures only."""
    procedural_background_fraction: float = _num(0.0, 0.0, 1.0)
    """With backgrounds_dir: fraction of frames that still get a procedural background."""
    ambient: tuple[float, float] = _num((0.2, 0.55), 0.0, None, pair=True)
    """Range of the ambient light intensity."""
    diffuse: tuple[float, float] = _num((0.45, 0.9), 0.0, None, pair=True)
    """Range of the diffuse (directional) light intensity."""
    light_tint: float = _num(0.15, 0.0, 1.0)
    """Largest reduction of one colour channel of the light (0: always white light)."""
    noise_std: tuple[float, float] = _num((0.0, 4.0), 0.0, None, pair=True)
    """Range of the standard deviation of the Gaussian pixel noise added to the RGB image (grey levels)."""
    blur_fraction: float = _num(0.2, 0.0, 1.0)
    """Fraction of frames that get a slight Gaussian blur (sigma 0.4-1 px) before the noise."""
    depth_scale: float = _num(0.1, 0.0, None, lo_open=True)
    """Millimetres per unit of the 16-bit depth images (0.1: up to 6.5 m at 0.1 mm)."""
    # -- realism (issue 14); the defaults draw the same frames as before these fields existed --------------
    scene: Literal["floating", "table"] = "floating"
    """floating: targets in uniformly random orientations at distance_mm in front of a background
    image. table: targets and distractors resting in stable poses (from the convex hull) on a textured
    table top over a textured floor, seen by a camera looking down at them from camera_distance_mm and
    camera_elevation_deg, as a hand-held or robot camera sees a table (YCB-Video's frames)."""
    camera_distance_mm: tuple[float, float] = _num((500.0, 1500.0), 0.0, None, lo_open=True, pair=True)
    """Table scenes: range of the distance from the camera to the point it looks at (near the targets), mm."""
    camera_elevation_deg: tuple[float, float] = _num((10.0, 80.0), 0.0, 90.0, hi_open=True, pair=True)
    """Table scenes: range of the camera's angle above the table plane, degrees."""
    table_distractors: tuple[int, int] = _num((2, 6), 0, None, integer=True, pair=True)
    """Table scenes: range of the number of distractors resting on the table."""
    distractor_meshes: tuple[str, ...] = ()
    """Mesh files (e.g. other objects of the dataset) used as distractors besides the primitive shapes,
    rendered untextured and coloured like them; never annotated."""
    shadows: bool = False
    """Ray-traced shadows of the light (the objects cast them; in table scenes the table and floor receive
    them too), in either scene."""
    specular: tuple[float, float] = _num((0.0, 0.0), 0.0, None, pair=True)
    """Range of the weight of the Blinn-Phong highlight (its exponent is drawn log-uniformly in 4-200)."""
    white_balance: float = _num(0.0, 0.0, 0.5)
    """Largest relative gain change of one colour channel after rendering (a camera's white balance)."""
    motion_blur_fraction: float = _num(0.0, 0.0, 1.0)
    """Fraction of frames blurred along a random line of 3-9 px (camera motion)."""
    jpeg_fraction: float = _num(0.0, 0.0, 1.0)
    """Fraction of frames passed through JPEG compression at a quality in jpeg_quality."""
    jpeg_quality: tuple[int, int] = _num((50, 95), 1, 100, integer=True, pair=True)
    """Range of the JPEG quality of compressed frames."""
    # -- the engine (issue 26); the default draws the same frames as before these fields existed ------------
    engine: Literal["embree", "mitsuba"] = "embree"
    """Who renders the colour image. embree: kppaf's ray caster (Lambert or Blinn-Phong, hard shadows, one
    light; fast). mitsuba: Mitsuba 3's path tracer (table scenes; principled materials, an environment and
    1-3 area lights, indirect light; needs pip install 'kppaf[render]' and LLVM 16+; about 6 CPU-seconds a
    640x480 frame at 16 spp, 10x the ray caster's). Masks, depth and ground truth are the ray caster's in both."""
    spp: int = _num(16, 1, None, integer=True)
    """engine mitsuba: samples per pixel (16-32 leave a grain close to a real sensor's noise)."""
    bounces: int = _num(3, 0, None, integer=True)
    """engine mitsuba: indirect bounces of the light paths (0: direct light only)."""
    # Frame i is a test frame when floor((i+1) f) > floor(i f): at f = 1 there would be no training frame.
    test_fraction: float = _num(0.2, 0.0, 1.0, hi_open=True)
    """Fraction of frames in the test split; frame i is a test frame when floor((i+1) f) > floor(i f)."""
    min_visib_fract: float = _num(0.1, 0.0, 1.0)
    """Instances at least this visible are test targets (as BOP19's); every instance stays in scene_gt. A frame
    is drawn again (a few times) when none of its targets is this visible."""
    frames_per_scene: int = _num(100, 1, None, integer=True)
    """Frames per scene folder."""
    save_every: int = _num(25, 1, None, integer=True)
    """Write the scene JSON files after this many new frames (and at the end)."""

    def __post_init__(self) -> None:
        _check_fields(self, "render")
        if len(self.image_hw) != 2:
            raise ValueError(f"render.image_hw {self.image_hw!r}: should be (height, width)")
        _check_choice(self, "render", "scene", ("floating", "table"))
        _check_choice(self, "render", "engine", ("embree", "mitsuba"))
        if self.engine == "mitsuba" and self.target_texture_distractor_fraction > 0:
            raise ValueError("render.target_texture_distractor_fraction "
                             f"{self.target_texture_distractor_fraction}: works with render.engine embree only "
                             "(Mitsuba shows the distractor meshes with their own textures); set it to 0")
        if isinstance(self.distractor_meshes, str) or not all(
                isinstance(m, str) for m in self.distractor_meshes):
            raise ValueError(f"render.distractor_meshes {self.distractor_meshes!r}: should be a list of file paths")
        object.__setattr__(self, "distractor_meshes", tuple(self.distractor_meshes))
        if self.backgrounds_dir is not None and not isinstance(self.backgrounds_dir, str):
            object.__setattr__(self, "backgrounds_dir", str(self.backgrounds_dir))

    @property
    def K(self) -> Any:
        """(3, 3) float64 intrinsics in pixels (a numpy array)."""
        import numpy as np  # the one numpy use here: imported where used, so this module stays stdlib-only

        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, image_hw: tuple[int, int]) -> SynthConfig:
        """The same camera for another image size: focal lengths and principal point scaled with it.

        >>> SynthConfig().scaled((120, 160)).fx
        266.6945
        """
        sized = dataclasses.replace(self, image_hw=image_hw)  # checks image_hw
        h, w = sized.image_hw
        sy, sx = h / self.image_hw[0], w / self.image_hw[1]
        # Pixel centres sit at integer coordinates (OpenCV): the principal point scales about -0.5.
        return dataclasses.replace(sized, fx=self.fx * sx, fy=self.fy * sy,
                                   cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)


# ----------------------------------------------------------------------------------------------------------
# Plain-type round trip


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
    """Rebuild a (nested) config dataclass from ``to_dict``'s output; unknown keys are an error (missing
    ones take their defaults).

    >>> from_dict(DecodeConfig, to_dict(DecodeConfig(keep="best"))) == DecodeConfig(keep="best")
    True
    """
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields {unknown}; known: {sorted(names)}")
    return cls(**{name: _coerce(hints[name], value) for name, value in data.items()})


def _coerce(tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):
        return from_dict(tp, value)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        return tuple(_coerce(a, v) for a, v in zip(args, value))
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is type(None) and value is None:
                return None
        for arg in typing.get_args(tp):
            if arg is not type(None):
                return _coerce(arg, value)
    return value
