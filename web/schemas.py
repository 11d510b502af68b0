"""What the inspection API sends and accepts: pydantic models, frozen, ``extra="forbid"``.

Everything geometric is in the frame's own image pixels (``x`` right, ``y`` down, pixel centres at
integers), projected with the frame's exact ``K`` on the server; the page only draws it. A point is
``[x, y]``, or ``null`` where it is missing (a keypoint not found, a point behind the camera). Poses are
``T_cam_obj`` (BOP's ``cam_R_m2c`` / ``cam_t_m2c``, t in mm). Network maps are sent as small PNG images
(``/heatmap``, ``/paf``) at map resolution, with the affine that puts map cells on image pixels
(``MapInfo.A_img_map``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from kppaf_core.config import DecodeConfig, DecodeMode, knob_range, knob_values
from kppaf_core.evaluation.registry import METRICS

SCHEMA_VERSION = 2

# The metrics of the registry that the page shows per instance (with a pass rule), and those with an
# accuracy-threshold curve (the AuC metrics), in the registry's order.
PER_INSTANCE_METRICS = tuple(m for m in METRICS if m.per_instance)
CURVE_METRICS = tuple(m for m in METRICS if m.kind == "auc")
PerInstanceMetric = Literal[tuple(m.name for m in PER_INSTANCE_METRICS)]  # type: ignore[valid-type]
CurveMetric = Literal[tuple(m.name for m in CURVE_METRICS)]  # type: ignore[valid-type]
MetricUnit = Literal[tuple(dict.fromkeys(m.unit for m in PER_INSTANCE_METRICS + CURVE_METRICS))]  # type: ignore[valid-type]

Point = tuple[float, float]


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class ErrorResponse(_Model):
    """Every error: a status and a one-line message (what was wrong, and with what)."""

    status: int
    message: str


_DECODE_DEFAULTS = knob_values(DecodeConfig())


def _knob(name: str, description: str):
    """A ``DecodeParams`` field for a decoder knob of ``kppaf_core.config.DECODE_KNOBS``: the library's
    default and allowed range (the config dataclass field's), finite values only."""
    return Field(_DECODE_DEFAULTS[name], **knob_range(name).pydantic_kwargs(), allow_inf_nan=False,
                 description=description)


class DecodeParams(_Model):
    """Decoder settings of the decode debugger: grouping and PnP re-run on the cached network output."""

    # The numeric fields are the decoder knobs of kppaf_core.config.DECODE_KNOBS, under their names, with
    # the config fields' defaults and ranges (tests/web/test_api.py checks that they stay the same set).

    peak_threshold: float = _knob("peak_threshold", "Heatmap peaks strictly above this.")
    paf_score_threshold: float = _knob(
        "paf_score_threshold", "A PAF sample supports an edge when PAF . direction exceeds this.")
    min_fraction: float = _knob(
        "min_fraction", "Accept an edge when more than this fraction of its samples support it.")
    min_keypoints: int = _knob("min_keypoints", "Drop instances with fewer keypoints.")
    ransac_threshold_px: float = _knob(
        "ransac_threshold_px", "PnP-RANSAC inlier threshold, input pixels of the original image.")
    mode: DecodeMode | None = Field(
        None, description="paf: peaks grouped with the PAFs; heatmaps: global maximum per keypoint; "
        "paf+heatmaps: the PAF grouping, the heatmaps' instance for an object it finds none of. None: the "
        "checkpoint's setting.")
    keep: Literal["best", "all"] | None = Field(
        None, description="best: one instance per object; all: every instance. None: the checkpoint's setting.")


class DecodeRequest(_Model):
    """What the decode debugger sends: settings per network of the session (``Info.models``, in order)."""

    models: list[DecodeParams | None] = Field(
        [], description="One entry per model of Info.models: its settings; null (or a shorter list): that model "
        "decodes with its stored settings.")


class SliderSpec(_Model):
    """One slider of the decode debugger; ``name`` is a ``DecodeParams`` field."""

    name: str
    label: str
    min: float
    max: float
    step: float
    value: float


class MetricThreshold(_Model):
    """When a per-instance metric counts as passed: ``value < threshold`` (``unit`` says in what)."""

    name: str
    threshold: str
    description: str


class ModelInfo(_Model):
    """One network of the session (a checkpoint): its objects and its own stored decoder settings."""

    index: int = Field(description="Its place in Info.models and in DecodeRequest.models.")
    name: str = Field(description="The checkpoint's file (or run folder) name.")
    obj_ids: list[int]
    decode: DecodeParams = Field(description="The decoder settings stored in the checkpoint.")
    sliders: list[SliderSpec] = Field(description="The decode debugger's sliders, at the stored settings.")


class ObjectInfo(_Model):
    obj_id: int
    name: str
    diameter_mm: float | None
    symmetric: bool
    num_keypoints: int = Field(description="0 when no keypoint set is known (results or ground truth only).")
    keypoint_names: list[str]
    edges: list[tuple[int, int]] = Field(description="PAF edges as keypoint index pairs.")
    has_maps: bool = Field(description="A network predicts this object: heatmaps, PAFs and peaks exist.")
    model: int | None = Field(description="Index in Info.models of the network that predicts it.")
    edge_colours: list[tuple[int, int, int]] = Field(
        description="RGB colour of each PAF edge: the skeleton's edges and the PAF arrows.")


RGB = tuple[int, int, int]


class Colours(_Model):
    """The colours of the page, those of ``kppaf_core.evaluation.overlay``'s images (RGB 0..255)."""

    palette: list[RGB] = Field(description="Predicted instance i (and the i-th curve of a plot): palette[i % len]; "
                               "no red or green, which mean fail and pass.")
    ground_truth: RGB = Field(description="A ground truth without a matched estimate (matched ones take their "
                              "estimate's colour).")
    passed: RGB
    failed: RGB
    axes: list[RGB] = Field(description="A pose's x, y and z axes.")


class Info(_Model):
    schema_version: int = SCHEMA_VERSION
    title: str
    dataset: str = Field(description="The dataset's folder name (BOP's dataset name); never a path.")
    source: Literal["checkpoints", "results", "ground_truth"]
    splits: list[str]
    num_frames: int
    objects: list[ObjectInfo]
    note: str = Field(description="What the frames are, and which of them (if any) the networks were trained on.")
    has_maps: bool
    models: list[ModelInfo] = Field(description="The session's networks, each with its own decoder settings.")
    thresholds: list[MetricThreshold]
    box_edges: list[tuple[int, int]] = Field(description="Corner pairs of PoseGeometry.box.")
    colours: Colours


class FrameSummary(_Model):
    id: str = Field(description="The frame's id in every /api/frames/{frame_id} URL.")
    split: str
    scene_id: int
    im_id: int
    obj_ids: list[int] = Field(description="Objects of the frame's ground truth.")
    num_gt: int
    scored: bool = Field(description="Predictions were made and scored (the default decoder settings).")
    num_pred: int | None
    failed: int | None = Field(description="Ground-truth instances whose ADD(-S) fails (no estimate included).")
    missed: int | None = Field(description="Ground-truth instances without any estimate.")
    error: float | None = Field(
        description="Worst ADD(-S) of the frame in units of its threshold (10 % of the diameter): >= 1 fails; "
        "null when no instance has an estimate or nothing was scored.")


class FrameList(_Model):
    total: int = Field(description="Frames that pass the filter.")
    scored: int = Field(description="Frames of the whole dataset scored so far.")
    num_frames: int
    offset: int
    frames: list[FrameSummary]


class PoseGeometry(_Model):
    """A pose and what to draw of it, projected with the frame's K."""

    R_cam_obj: list[list[float]]
    t_cam_obj_mm: list[float]
    in_front: bool = Field(description="The whole bounding box is in front of the camera.")
    box: list[Point | None] = Field(description="8 corners of the model's bounding box (Info.box_edges).")
    axes: list[Point | None] = Field(description="Origin, then the ends of the x, y and z axes.")
    contour: list[list[Point]] = Field(description="Outline of the projected mesh, closed polylines.")


class MetricValue(_Model):
    # One per-instance metric of the registry (kppaf_core.evaluation.registry): passed when value < threshold.
    name: PerInstanceMetric
    value: float | None = Field(description="null: no estimate matched this ground truth.")
    unit: MetricUnit
    threshold: float
    passed: bool


class Diagnostics(_Model):
    """Why the estimate matched to a ground truth is off (``kppaf_core.evaluation.evaluate.pose_diagnostics``,
    the figures of ``kppaf eval``'s results.json)."""

    depth_ratio: float = Field(description="Estimated / true distance of the object origin from the camera centre.")
    lateral_mm: float = Field(description="Translation error perpendicular to the true viewing ray.")
    rotation_deg: float = Field(description="Rotation error, the minimum over the object's symmetries where "
                                "the convention calls it symmetric.")
    score: float = Field(description="The estimate's score.")
    inliers: int | None = Field(description="Its PnP inlier keypoints (null: a results file's pose).")
    keypoint_err_px: list[float | None] = Field(
        description="Each keypoint's 2D error, true projection to prediction; null where not predicted; empty "
        "without keypoints.")
    keypoint_truth: list[Point | None] = Field(
        description="The true projections those errors are measured from (the symmetry-equivalent pose nearest "
        "the estimate for a symmetric keypoint set).")


class GroundTruth(_Model):
    obj_id: int
    gt_id: int
    visib_fract: float | None
    covered: bool = Field(description="A model (or results file) of the session predicts this object: it is "
                          "scored. False: not a trained object, never a miss.")
    keypoints: list[Point | None] = Field(
        description="The keypoint set projected under the ground-truth pose (the canonical pose for symmetric "
        "objects, as the network is trained); empty without a keypoint set.")
    pose: PoseGeometry
    matched: int | None = Field(description="Index of the predicted instance matched to it.")
    metrics: list[MetricValue]
    diagnostics: Diagnostics | None = Field(None, description="null: no estimate matched it.")


class PredictedInstance(_Model):
    index: int
    obj_id: int
    score: float
    keypoints: list[Point | None]
    keypoint_scores: list[float | None]
    num_keypoints: int
    pose: PoseGeometry | None = Field(description="null: PnP failed (fewer than 4 keypoints, or no inliers).")
    inliers: list[bool]
    reproj_error_px: float | None
    matched_gt_id: int | None
    metrics: list[MetricValue]


class PeakList(_Model):
    """Keypoint candidates of one object: parallel lists."""

    obj_id: int
    keypoint: list[int]
    xy: list[Point]
    score: list[float]


class MapInfo(_Model):
    """The network maps of one object: ``/heatmap`` and ``/paf`` images are ``map_hw`` cells."""

    obj_id: int
    map_hw: tuple[int, int]
    A_img_map: list[list[float]] = Field(
        description="2x3 affine from map cell coordinates (x = column, y = row, cell centres at integers) to "
        "image pixels.")


class Prediction(_Model):
    params: list[DecodeParams] = Field(
        description="The decoder settings each model of Info.models used, in order (empty: results CSV).")
    instances: list[PredictedInstance]
    ground_truth: list[GroundTruth]
    peaks: list[PeakList]
    timings_ms: dict[str, float] = Field(
        description="preprocess and network (when the maps were computed), peaks_grouping, pnp, total.")


class Overlay(_Model):
    frame: FrameSummary
    width: int
    height: int
    K: list[list[float]]
    maps: list[MapInfo]
    prediction: Prediction


class AucRow(_Model):
    """One row of the paper's table, every figure in %: AuC (PoseCNN's VOC-style) and BOP recalls."""

    key: str = Field(description="The obj_id, or 'mean'.")
    name: str
    add: float = Field(description="ADD(-S) AuC to 10 cm: ADD-S for symmetric objects.")
    adds: float = Field(description="ADD-S AuC to 10 cm.")
    proj2d: float = Field(description="2D projection AuC to 40 px.")
    mssd: float | None = Field(description="BOP MSSD recall in %.")
    mspd: float | None = Field(description="BOP MSPD recall in %.")
    detected: float | None = Field(description="Detected %, as kppaf eval's column: targets at least 10 % visible "
                                   "given a pose on at least 4 keypoints.")
    n: int = Field(description="Ground-truth instances.")
    depth_ratio: float | None = Field(description="Median estimated / true distance over the matched instances.")
    keypoint_err_px: list[float | None] = Field(
        description="Each keypoint's median 2D error over the matched instances that predicted it (empty for "
        "'mean' and without keypoints).")


class Curve(_Model):
    obj_id: int
    name: str
    threshold: list[float]
    accuracy: list[float] = Field(description="Fraction (0..1) of instances with an error <= each threshold.")


class CurvePanel(_Model):
    metric: CurveMetric
    unit: MetricUnit
    max_threshold: float
    curves: list[Curve]


class InstanceRef(_Model):
    """One scored ground truth behind a figure of the summary."""

    frame_id: str
    gt_id: int
    error: float | None = Field(description="The metric's error (null: no estimate matched, a miss).")


class SummaryFrames(_Model):
    """The instances behind a cell of the summary's table or a point of a curve, worst first."""

    obj_id: int
    metric: str
    max_error: float | None = Field(description="A curve point's threshold: the instances counted there "
                                    "(error <= it); null: all of the object's instances.")
    instances: list[InstanceRef]


class Summary(_Model):
    complete: bool = Field(description="Every frame is scored; until then the table covers the frames so far.")
    scored: int
    num_frames: int
    table: list[AucRow] = Field(description="AuC (PoseCNN's VOC-style) and MSSD and MSPD BOP recalls, all in %.")
    markdown: str
    curves: list[CurvePanel]
