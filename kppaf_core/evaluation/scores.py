"""What scoring reads and writes: an object's model (:class:`ObjectModel`) and one ground-truth instance's
errors (:class:`InstanceScore`).

In a module of their own so that both ``evaluate`` (which fills them) and ``registry`` (which reads them)
can import them without an import cycle; ``evaluate`` re-exports both. Pure dataclasses, numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DETECTION_MIN_VISIB", "MIN_DETECTION_INLIERS", "InstanceScore", "ObjectModel", "detection_rate"]


@dataclass(frozen=True)
class ObjectModel:
    """What scoring one object needs: dense model points, their KD-tree, diameter and symmetries."""

    obj_id: int
    pts_mm: np.ndarray  # (N, 3)
    tree: object
    diameter_mm: float
    symmetries: np.ndarray  # (S, 4, 4) identity first
    symmetric: bool  # the ADD(-S) column scores this object with ADD-S
    render_model: object | None = None  # render.RenderModel, for VSD
    keypoints_mm: np.ndarray | None = None  # (K, 3) the keypoint set's keypoints, for the keypoints' 2D errors
    keypoint_symmetries: np.ndarray | None = None  # (S, 4, 4) the keypoint set's symmetries, identity first

    @property
    def rotation_symmetries(self) -> np.ndarray:
        """(S, 4, 4) what the rotation error is minimised over: the identity alone for an object the
        convention does not call symmetric; else the model's symmetries (models_info), or, where those
        are unknown (the original YCB-Video layout has no models_info), the keypoint set's."""
        if not self.symmetric:
            return np.eye(4)[None]
        if len(self.symmetries) > 1 or self.keypoint_symmetries is None:
            return self.symmetries
        return self.keypoint_symmetries


@dataclass(frozen=True)
class InstanceScore:
    """One ground-truth instance and the estimate matched to it (errors inf when none was)."""

    scene_id: int
    im_id: int
    obj_id: int
    gt_id: int
    matched: bool
    add_mm: float
    adds_mm: float
    proj2d_px: float
    mssd_mm: float
    mspd_px: float
    vsd: tuple[float, ...] | None = None  # VSD error per tau (vsd.VSD_TAU_FRACTIONS), None when not scored
    est_index: int | None = None  # the matched estimate's index in the instances given to score_frame
    detected: bool = False  # matched to an estimate whose pose rests on at least MIN_DETECTION_INLIERS keypoints
    visib_fract: float | None = None  # of the ground truth (scene_gt_info.json), None when unknown
    # Why a pose is off (None when no estimate was matched): see ``evaluate.pose_diagnostics``.
    score: float | None = None  # the matched estimate's score (grouping score)
    inliers: int | None = None  # its PnP inlier keypoints (None for a results file's poses: no keypoints)
    depth_ratio: float | None = None  # estimated / true distance of the object origin from the camera centre
    lateral_mm: float | None = None  # the translation error perpendicular to the true viewing ray
    rotation_deg: float | None = None  # rotation error, the minimum over ObjectModel.rotation_symmetries
    keypoint_err_px: tuple[float, ...] | None = None  # (K,) each keypoint's 2D error, NaN where not predicted


MIN_DETECTION_INLIERS = 4
"""An estimate detects its ground truth when its PnP pose has at least this many inlier keypoints (a results
file's poses, which carry no keypoints, detect when matched)."""
DETECTION_MIN_VISIB = 0.1
"""The detection rate counts the ground truths at least this visible (BOP 2019's test targets)."""


def detection_rate(rows) -> float:
    """Percent of the ground truths at least ``DETECTION_MIN_VISIB`` visible (unknown visibility counts) that
    an estimate detects; NaN when there are none."""
    counted = [r for r in rows if r.visib_fract is None or r.visib_fract >= DETECTION_MIN_VISIB]
    return 100.0 * float(np.mean([r.detected for r in counted])) if counted else float("nan")
