"""Keypoint candidates: local maxima of the heatmaps, refined below one cell, in input pixels.

The network predicts heatmaps at stride 8; cell ``(i, j)`` is centred on input pixel
``(x, y) = (j * stride + stride / 2 - 0.5, i * stride + stride / 2 - 0.5)``. A candidate is a 3x3 local
maximum above a threshold. Only the few cells above the threshold are looked at: their 3x3 neighbourhoods are
gathered from the flat maps at once, for every channel (a many-object model's maps are mostly near zero, and
are neither copied nor filtered whole). A neighbour outside the cell's channel reads the cell itself, which
leaves the maximum alone, and is marked as missing for the plateau rule and the refinement. A NaN cell is
never a peak, nor is a cell next to one.

Sub-cell refinement fits a parabola to the log of the peak and its two neighbours on each axis: a Gaussian
blob is a parabola in log space, so the fit is exact for the labels the network is trained on; the offset is
clipped to half a cell.

``kppaf_core.reference.find_peaks_reference`` is ``find_peaks`` written one cell at a time, which the tests
hold it to.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from kppaf_core.config import PeakConfig

# Values are clamped to this before the log, so that a zero neighbour gives a large but finite curvature.
_LOG_FLOOR = 1e-6


@dataclass(frozen=True, eq=False)  # holds arrays: == is identity; compare the fields
class Peaks:
    """Keypoint candidates of all channels as flat arrays, sorted by ``(kp, -score)``.

    Attributes:
        kp: ``(M,) int64`` keypoint channel of each candidate.
        uv_px: ``(M, 2) float64`` position ``(x, y)`` in input pixels.
        score: ``(M,) float32`` heatmap value at the peak cell.
    """

    kp: np.ndarray
    uv_px: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.kp)

    @staticmethod
    def empty() -> "Peaks":
        return Peaks(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.float32))

    def split(self, starts: Sequence[int]) -> list["Peaks"]:
        """The candidates of consecutive channel groups (each object's channels in a many-object model's
        heatmaps), with ``kp`` counted from the group's first channel.

        Args:
            starts: ``(G + 1,)`` ascending: the first channel of each of the ``G`` groups, then the end.
        """
        cut = np.searchsorted(self.kp, starts).tolist()  # kp is sorted
        return [Peaks(self.kp[a:b] - k0, self.uv_px[a:b], self.score[a:b])
                for k0, a, b in zip(starts, cut, cut[1:])]


def _check_heatmaps(heatmaps: np.ndarray) -> np.ndarray:
    heatmaps = np.asarray(heatmaps)
    if heatmaps.ndim != 3:
        raise ValueError(
            f"heatmaps should be (K, Hm, Wm) without the background channel, got shape {heatmaps.shape}")
    return heatmaps


# A cell's 3x3 neighbourhood in raster order: 0 upper left, 1 up, 2 upper right, 3 left, 4 the cell itself,
# 5 right, 6 lower left, 7 down, 8 lower right.
_DI = np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1])
_DJ = np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1])
_EARLIER = slice(0, 4)  # the neighbours before the cell in raster order
_CENTRE_LEFT_UP_RIGHT_DOWN = np.array([4, 3, 1, 5, 7])


@lru_cache(maxsize=8)
def _neighbour_tables(hm: int, wm: int) -> tuple[np.ndarray, np.ndarray]:
    """For every cell of an ``Hm x Wm`` map: ``(Hm Wm, 9)`` the flat offsets of its 3x3 neighbourhood (0 for a
    neighbour outside the map: the cell itself) and ``(Hm Wm, 9) bool`` which neighbours are inside. Read-only,
    kept for the few map sizes a model uses."""
    ii = np.arange(hm).repeat(wm)[:, None] + _DI  # (Hm Wm, 9) rows
    jj = np.tile(np.arange(wm), hm)[:, None] + _DJ  # (Hm Wm, 9) columns
    inside = (ii >= 0) & (ii < hm) & (jj >= 0) & (jj < wm)
    offset = np.where(inside, _DI * wm + _DJ, 0)
    offset.flags.writeable = inside.flags.writeable = False
    return offset, inside


def _neighbourhoods(flat: np.ndarray, hm: int, wm: int) -> tuple[np.ndarray, np.ndarray]:
    """``(C,)`` flat indices into ``(K, Hm, Wm)`` maps -> ``(C, 9)`` the flat indices of each cell's 3x3
    neighbourhood and ``(C, 9) bool`` which of them lie inside the cell's channel; an outside neighbour's
    index is the cell's own."""
    offset, inside = _neighbour_tables(hm, wm)
    cell = flat % (hm * wm)  # (C,) position within the channel
    return flat[:, None] + offset[cell], inside[cell]


def _offsets(g: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """``(M, 5)`` values of peaks and their left, up, right, down neighbours (``inside``: ``(M, 5)`` which
    neighbours exist) -> ``(M, 2)`` sub-cell offsets ``(dx, dy)`` in cells, from a parabola through the log
    values; 0 where a neighbour is missing (map border) or the log is not concave."""
    lg = np.maximum(g, _LOG_FLOOR, dtype=np.float64)  # (M, 5), the log taken in float64
    np.log(lg, out=lg)
    lo, hi = lg[:, 1:3], lg[:, 3:5]  # (M, 2) each, (x, y)
    curv = lo + hi - 2.0 * lg[:, :1]
    ok = inside[:, 1:3] & inside[:, 3:5] & (curv < 0)  # both neighbours on the axis, concave
    d = (0.5 * (lo - hi)) / np.where(ok, curv, -1.0)
    return np.where(ok, np.minimum(np.maximum(d, -0.5), 0.5), 0.0)  # clipped to half a cell


def _to_peaks(flat: np.ndarray, g: np.ndarray, inside: np.ndarray, hm: int, wm: int, cfg: PeakConfig) -> Peaks:
    """Ascending flat indices into ``(K, Hm, Wm)`` maps, with their ``(M, 9)`` neighbourhood values ``g`` and
    ``inside`` masks (``_neighbourhoods``) -> ``Peaks`` sorted by ``(kp, -score)``, ties in raster order."""
    score = g[:, 4]
    ci, j = np.divmod(flat, wm)
    kp, i = np.divmod(ci, hm)  # (M,) each: channel (non-decreasing as flat ascends), row
    order = np.lexsort((-score, kp))  # by channel, then score; ties raster. kp[order] == kp
    ji = np.empty((len(flat), 2))  # (M, 2) as (x, y) in cells
    ji[:, 0] = j[order]
    ji[:, 1] = i[order]
    if cfg.refine and len(flat):
        five = order[:, None], _CENTRE_LEFT_UP_RIGHT_DOWN
        ji += _offsets(g[five], inside[five])
    ji *= cfg.stride
    ji += cfg.stride / 2 - 0.5  # cell centres in input pixels, as geometry.cell_centre_px
    return Peaks(kp, ji, score[order])


def _flat_float32(heatmaps: np.ndarray) -> np.ndarray:
    """``(K, Hm, Wm)`` -> ``(K Hm Wm,) float32``: the values peaks are compared in; no copy of float32 maps."""
    return np.ascontiguousarray(heatmaps, dtype=np.float32).reshape(-1)


def find_peaks(heatmaps: np.ndarray, *, cfg: PeakConfig = PeakConfig()) -> Peaks:
    """Local maxima of every keypoint heatmap, in input pixels.

    Args:
        heatmaps: ``(K, Hm, Wm)`` float, the keypoint channels only (slice the background channel off).
        cfg: threshold, refinement and stride.

    Returns:
        ``Peaks`` with ``M`` candidates: cells that are >= their 8 neighbours and > ``cfg.threshold``. On a
        plateau (equal neighbouring maxima) only the first cell in raster order is kept.

    >>> h = np.zeros((2, 6, 8), np.float32); h[0, 2, 3] = 1.0; h[1, 4, 5] = 0.05
    >>> p = find_peaks(h, cfg=PeakConfig(refine=False))
    >>> p.kp.tolist(), p.uv_px.tolist()
    ([0], [[27.5, 19.5]])
    """
    heatmaps = _check_heatmaps(heatmaps)
    k, hm, wm = heatmaps.shape
    vals = _flat_float32(heatmaps)
    flat = (vals > cfg.threshold).nonzero()[0]  # (C,) the few cells above the threshold
    nb, inside = _neighbourhoods(flat, hm, wm)
    g = vals[nb]  # (C, 9)
    peak = g[:, 4] >= np.maximum.reduce(g, axis=1)
    # Plateaus: drop a maximum if an earlier neighbour in raster order is an equal maximum.
    same = (g[:, _EARLIER] == g[:, 4:5]) & inside[:, _EARLIER] & peak[:, None]  # (C, 4)
    if np.count_nonzero(same):
        rows, cols = same.nonzero()
        nb2, _ = _neighbourhoods(nb[rows, cols], hm, wm)
        equal_max = np.maximum.reduce(vals[nb2], axis=1) == g[rows, 4]
        peak[rows[equal_max]] = False
    return _to_peaks(flat[peak], g[peak], inside[peak], hm, wm, cfg)


def global_maxima(heatmaps: np.ndarray, *, cfg: PeakConfig = PeakConfig()) -> Peaks:
    """The single highest cell of each channel (first in raster order on ties), refined as ``find_peaks``
    does; channels whose maximum is not above ``cfg.threshold`` have none.

    Args:
        heatmaps: ``(K, Hm, Wm)`` float, the keypoint channels only.

    Returns:
        ``Peaks`` with at most one candidate per channel.
    """
    heatmaps = _check_heatmaps(heatmaps)
    k, hm, wm = heatmaps.shape
    if heatmaps.size == 0:
        return Peaks.empty()
    best = heatmaps.reshape(k, -1).argmax(axis=1)  # (K,) in the maps' own dtype
    vals = _flat_float32(heatmaps)
    flat = np.arange(k) * (hm * wm) + best
    flat = flat[vals[flat] > cfg.threshold]  # compared in float32, as the peaks; not NaN
    nb, inside = _neighbourhoods(flat, hm, wm)
    return _to_peaks(flat, vals[nb], inside, hm, wm, cfg)
