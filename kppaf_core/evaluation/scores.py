"""What scoring reads and writes: an object's model (:class:`ObjectModel`) and one ground-truth instance's
errors (:class:`InstanceScore`).

In a module of their own so that both ``evaluate`` (which fills them) and ``registry`` (which reads them)
can import them without an import cycle; ``evaluate`` re-exports both. Pure dataclasses, numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ObjectModel", "InstanceScore"]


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
