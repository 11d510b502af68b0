"""The metric registry: every pose metric the tables, reports and the inspection page show, once.

Adding a metric is one :class:`Metric` entry in :data:`METRICS` (its per-instance error, pass threshold
and table aggregation), plus, when it needs a new per-instance error, a field of
:class:`~kppaf_core.evaluation.scores.InstanceScore` filled by ``evaluate.score_frame``. The results
table (``evaluate.EvalResult.table``), ``evaluate.format_table``, the results JSON, the accuracy curves and
the web page's metric list all iterate :data:`METRICS` in its order.

Two kinds of table value: ``"auc"``, the area (%) under the accuracy-threshold curve on
``[0, curve_max]`` (PoseCNN / YCB-Video toolbox, :func:`metrics.auc_posecnn`), and ``"recall"``, BOP's
average recall in [0, 1] over its thresholds. ``AR`` (BOP's average recall) is the mean of the metrics
with ``in_ar``, NaN when one of them is (VSD is NaN when depth was not scored).

The per-instance pass rule (``error < threshold``, :meth:`Metric.passes`) is what the inspection page
colours an instance by: 10 % of the diameter for ADD(-S), ADD-S and MSSD, 5 px for 2D, and 10 px at
640 px width for MSPD (BOP's MSPD thresholds scale with the image width, ``x width / 640``). VSD has no
per-instance rule (``per_instance`` False): it is a recall over 10 x 10 (tau, theta) pairs.

numpy only (no torch, no web packages).

>>> [m.column for m in METRICS]
['ADD', 'ADD-S', '2D', 'MSSD', 'MSPD', 'VSD']
>>> metric("MSPD").threshold_text
'10 px x width / 640'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from kppaf_core.evaluation import metrics as M
from kppaf_core.evaluation import vsd as V
from kppaf_core.evaluation.scores import InstanceScore, ObjectModel

__all__ = [
    "Metric",
    "METRICS",
    "AR_COLUMN",
    "UnknownMetricError",
    "metric",
    "ar_metrics",
    "average_recall",
    "table_columns",
    "PASS_DIAMETER_FRACTION",
    "PROJ2D_PASS_PX",
    "MSPD_PASS_PX_AT_640",
]

# Per-instance pass thresholds (error < threshold passes), as the inspection page shows them.
PASS_DIAMETER_FRACTION: float = 0.1  # ADD(-S), ADD-S, MSSD: the usual 10 % of the diameter rule
PROJ2D_PASS_PX: float = 5.0  # the 2D projection metric's usual 5 px rule
MSPD_PASS_PX_AT_640: float = 10.0  # bop_toolkit's single-threshold default for MSPD; x width / 640 as BOP

AR_COLUMN = "AR"

ErrorFn = Callable[[InstanceScore, ObjectModel], float]
ThresholdFn = Callable[[ObjectModel, int], float]
AggregateFn = Callable[[np.ndarray, ObjectModel, int], float]
ErrorsFn = Callable[[Sequence[InstanceScore], ObjectModel], np.ndarray]


@dataclass(frozen=True)
class Metric:
    """One pose metric: its names, unit, per-instance error and pass rule, and its table aggregation.

    Build entries with keyword arguments; read them through the methods (the ``*_fn`` fields are the
    entry's functions).
    """

    name: str
    """Display name (tables' headings on the page, the inspector's metric list): e.g. ``"ADD(-S)"``."""
    column: str
    """Key of the value in ``EvalResult.table()`` rows and the results JSON: e.g. ``"ADD"``."""
    unit: str
    """Unit of the per-instance error: ``"mm"``, ``"px"`` or ``""`` (unitless)."""
    description: str
    threshold_text: str
    """The per-instance pass rule for people, e.g. ``"0.1 x diameter"``."""
    kind: Literal["auc", "recall"]
    """``"auc"``: table value is the AuC in % on [0, curve_max]; ``"recall"``: BOP recall in [0, 1]."""
    error_fn: ErrorFn
    threshold_fn: ThresholdFn
    aggregate_fn: AggregateFn
    curve_max: float | None = None
    """The AuC range (in ``unit``) for ``"auc"`` metrics, also the accuracy curves' x range; else None."""
    in_ar: bool = False
    """Averaged into BOP's AR (VSD, MSSD, MSPD)."""
    per_instance: bool = True
    """Has a per-instance pass rule (False for VSD: ``threshold`` is NaN, nothing passes)."""
    errors_fn: ErrorsFn | None = None
    """The array :meth:`aggregate` takes, when it is not the (n,) stack of :meth:`error` (VSD: (n, T))."""

    def __post_init__(self) -> None:
        if self.kind not in ("auc", "recall"):
            raise ValueError(f"kind: expected 'auc' or 'recall', got {self.kind!r}")
        if self.unit not in ("mm", "px", ""):
            raise ValueError(f"unit: expected 'mm', 'px' or '', got {self.unit!r}")
        if self.kind == "auc" and not (self.curve_max is not None and self.curve_max > 0):
            raise ValueError(f"curve_max: an 'auc' metric needs a positive AuC range, got {self.curve_max!r}")

    def error(self, score: InstanceScore, model: ObjectModel) -> float:
        """The instance's error in ``unit`` (inf when no estimate was matched, NaN when not scored)."""
        return float(self.error_fn(score, model))

    def errors(self, scores: Sequence[InstanceScore], model: ObjectModel) -> np.ndarray:
        """The errors of one object's instances, as :meth:`aggregate` takes them: (n,) (VSD: (n, T))."""
        if self.errors_fn is not None:
            return self.errors_fn(scores, model)
        return np.array([self.error(s, model) for s in scores], dtype=np.float64)  # (n,)

    def threshold(self, model: ObjectModel, image_width: int) -> float:
        """The per-instance pass threshold in ``unit`` (NaN when the metric has none)."""
        return float(self.threshold_fn(model, image_width))

    @staticmethod
    def passes(error: float, threshold: float) -> bool:
        """``error < threshold`` (strict, as BOP); inf and NaN errors (and NaN thresholds) never pass."""
        return bool(math.isfinite(error) and error < threshold)

    def aggregate(self, errors: np.ndarray, model: ObjectModel, image_width: int) -> float:
        """The table value of one object from its instances' ``errors`` (see :meth:`errors`)."""
        return float(self.aggregate_fn(errors, model, image_width))


# --------------------------------------------------------------------------------------------------------
# The entries' functions
# --------------------------------------------------------------------------------------------------------


def _diameter_threshold(model: ObjectModel, image_width: int) -> float:
    return PASS_DIAMETER_FRACTION * model.diameter_mm


def _mspd_threshold(model: ObjectModel, image_width: int) -> float:
    return MSPD_PASS_PX_AT_640 * M.mspd_scale(image_width)


def _add_auc(errors: np.ndarray, model: ObjectModel, image_width: int) -> float:
    return M.auc_posecnn(errors, M.ADD_AUC_MAX_MM)


def _vsd_error(score: InstanceScore, model: ObjectModel) -> float:
    """A summary for display only: the mean VSD error over BOP's taus (NaN when not scored)."""
    return math.nan if score.vsd is None else float(np.mean(score.vsd))


def _vsd_errors(scores: Sequence[InstanceScore], model: ObjectModel) -> np.ndarray:
    """(n, T) VSD errors per tau, a row of NaN for an instance whose VSD was not scored."""
    T = len(V.VSD_TAU_FRACTIONS)
    return np.array([s.vsd if s.vsd is not None else (math.nan,) * T for s in scores],
                    dtype=np.float64).reshape(len(scores), T)


def _vsd_recall(errors: np.ndarray, model: ObjectModel, image_width: int) -> float:
    # Over the instances VSD was scored for (their frames have depth); none: no AR_VSD rather than a wrong
    # one. The table's ``n_vsd`` says how many that was.
    scored = errors[~np.isnan(errors).all(axis=1)] if errors.size else errors
    if scored.size == 0:
        return math.nan
    return V.bop_recall_vsd(scored)


# --------------------------------------------------------------------------------------------------------
# The registry
# --------------------------------------------------------------------------------------------------------

def _add_family(name: str, column: str, description: str, error_fn: ErrorFn) -> Metric:
    """ADD(-S) and ADD-S differ only in which distance they take: same unit, pass rule and AuC range."""
    return Metric(name=name, column=column, unit="mm", kind="auc", curve_max=M.ADD_AUC_MAX_MM,
                  description=description, threshold_text=f"{PASS_DIAMETER_FRACTION:g} x diameter",
                  error_fn=error_fn, threshold_fn=_diameter_threshold, aggregate_fn=_add_auc)


METRICS: tuple[Metric, ...] = (
    _add_family("ADD(-S)", "ADD", "ADD, or ADD-S for symmetric objects (PoseCNN's ADD(-S))",
                lambda s, m: s.adds_mm if m.symmetric else s.add_mm),
    _add_family("ADD-S", "ADD-S", "ADD-S for every object", lambda s, m: s.adds_mm),
    Metric(name="2D", column="2D", unit="px", kind="auc", curve_max=M.PROJ_AUC_MAX_PX,
           description="2D projection error", threshold_text=f"{PROJ2D_PASS_PX:g} px",
           error_fn=lambda s, m: s.proj2d_px, threshold_fn=lambda m, w: PROJ2D_PASS_PX,
           aggregate_fn=lambda e, m, w: M.auc_posecnn(e, M.PROJ_AUC_MAX_PX)),
    Metric(name="MSSD", column="MSSD", unit="mm", kind="recall", in_ar=True, description="BOP MSSD",
           threshold_text=f"{PASS_DIAMETER_FRACTION:g} x diameter", error_fn=lambda s, m: s.mssd_mm,
           threshold_fn=_diameter_threshold, aggregate_fn=lambda e, m, w: M.bop_recall_mssd(e, m.diameter_mm)),
    Metric(name="MSPD", column="MSPD", unit="px", kind="recall", in_ar=True, description="BOP MSPD",
           threshold_text=f"{MSPD_PASS_PX_AT_640:g} px x width / {M.BOP_REFERENCE_WIDTH_PX:g}",
           error_fn=lambda s, m: s.mspd_px, threshold_fn=_mspd_threshold,
           aggregate_fn=lambda e, m, w: M.bop_recall_mspd(e, w)),
    Metric(name="VSD", column="VSD", unit="", kind="recall", in_ar=True, per_instance=False,
           description="BOP VSD (needs depth images; the per-instance value is the mean error over the taus)",
           threshold_text="none per instance: recall of e_VSD < 0.05..0.50 at tau 0.05..0.50 x diameter",
           error_fn=_vsd_error, errors_fn=_vsd_errors, threshold_fn=lambda m, w: math.nan,
           aggregate_fn=_vsd_recall),
)


class UnknownMetricError(KeyError, ValueError):
    """A metric name not in :data:`METRICS` (both a KeyError and a ValueError), naming the known ones."""

    def __str__(self) -> str:  # KeyError's own str() would quote the whole message
        return str(self.args[0]) if self.args else ""


def metric(name: str) -> Metric:
    """The entry called ``name``: its display ``name`` or its table ``column`` (``"ADD(-S)"`` or ``"ADD"``).

    Raises:
        UnknownMetricError: (a KeyError and a ValueError) for any other name; the message lists the known.
    """
    for m in METRICS:
        if name in (m.name, m.column):
            return m
    known = ", ".join(dict.fromkeys(n for m in METRICS for n in (m.name, m.column)))
    raise UnknownMetricError(f"metric: unknown name {name!r}; known: {known}")


def ar_metrics() -> tuple[Metric, ...]:
    """The metrics BOP's AR averages (VSD, MSSD, MSPD), in :data:`METRICS` order."""
    return tuple(m for m in METRICS if m.in_ar)


def average_recall(row: Mapping[str, float]) -> float:
    """BOP's AR of a table row (by column): the mean of the :func:`ar_metrics` values, NaN if one is NaN."""
    values = [float(row[m.column]) for m in ar_metrics()]
    return float(np.mean(values)) if all(math.isfinite(v) for v in values) else math.nan


def table_columns() -> tuple[str, ...]:
    """The value keys of a table row, in order: every metric's column, then ``AR`` (``n`` is not a value)."""
    return tuple(m.column for m in METRICS) + (AR_COLUMN,)
