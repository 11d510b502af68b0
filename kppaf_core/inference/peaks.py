"""Keypoint candidates: local maxima of the heatmaps, refined below one cell, in input pixels.

The network predicts heatmaps at stride 8; cell ``(i, j)`` is centred on input pixel
``(x, y) = (j * stride + stride / 2 - 0.5, i * stride + stride / 2 - 0.5)``. A candidate is a 3x3 local
maximum above a threshold. All channels are stacked into one image, separated by rows and a column of
``-inf``, so that a single ``cv2.dilate`` does the non-maximum suppression of every channel at once and a
neighbour of any cell is a fixed offset in the flat array (no border special cases).

Sub-cell refinement fits a parabola to the log of the peak and its two neighbours on each axis: a Gaussian
blob is a parabola in log space, so the fit is exact for the labels the network is trained on; the offset is
clipped to half a cell.

``kppaf_core.reference.find_peaks_reference`` is ``find_peaks`` written one cell at a time, which the tests
hold it to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kppaf_core.config import PeakConfig
from kppaf_core.geometry import cell_centre_px

# Values are clamped to this before the log, so that a zero neighbour gives a large but finite curvature.
_LOG_FLOOR = 1e-6
_KERNEL_3X3 = np.ones((3, 3), np.uint8)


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


def _check_heatmaps(heatmaps: np.ndarray) -> np.ndarray:
    heatmaps = np.asarray(heatmaps)
    if heatmaps.ndim != 3:
        raise ValueError(
            f"heatmaps should be (K, Hm, Wm) without the background channel, got shape {heatmaps.shape}")
    return heatmaps


def _stacked(heatmaps: np.ndarray) -> np.ndarray:
    """``(K, Hm, Wm)`` -> ``(1 + K (Hm + 1), Wm + 1) float32``: channels one below the other, each followed
    by a row of ``-inf``, with a leading ``-inf`` row and a trailing ``-inf`` column."""
    k, hm, wm = heatmaps.shape
    buf = np.empty((1 + k * (hm + 1), wm + 1), dtype=np.float32)
    chan = buf[1:].reshape(k, hm + 1, wm + 1)  # (K, Hm + 1, Wm + 1) view into the stack
    chan[:, :hm, :wm] = heatmaps
    chan[:, hm, :] = -np.inf
    chan[:, :hm, wm] = -np.inf
    buf[0] = -np.inf
    return buf


def _offsets(flat: np.ndarray, vals: np.ndarray, w1: int) -> np.ndarray:
    """``(M,)`` flat indices of peaks in the stacked ``vals`` (row length ``w1``) -> ``(M, 2)`` sub-cell
    offsets ``(dx, dy)`` in cells, from a parabola through the log values; 0 where a neighbour is
    missing (map border) or the log is not concave."""
    g = vals[flat[:, None] + np.array([0, -1, -w1, 1, w1])].astype(np.float64)  # (M, 5) c, left, up, right, down
    inside = g > -np.inf  # (M, 5); -inf marks the outside of the map
    ok = inside[:, 1:3] & inside[:, 3:5]  # (M, 2) both neighbours on that axis
    lg = np.log(np.maximum(g, _LOG_FLOOR))  # (M, 5)
    lo, hi = lg[:, 1:3], lg[:, 3:5]  # (M, 2) each, (x, y)
    curv = lo + hi - 2.0 * lg[:, :1]
    ok = ok & (curv < 0)
    d = (0.5 * (lo - hi)) / np.where(ok, curv, -1.0)
    return np.where(ok, np.clip(d, -0.5, 0.5), 0.0)


def _to_peaks(buf: np.ndarray, flat: np.ndarray, hm: int, cfg: PeakConfig) -> Peaks:
    """Flat indices into the stacked buffer -> ``Peaks`` sorted by ``(kp, -score)``, ties in raster order."""
    w1 = buf.shape[1]
    vals = buf.ravel()
    score = vals[flat]
    order = np.lexsort((-score, (flat - w1) // (w1 * (hm + 1))))  # by channel, then score; ties raster
    flat = flat[order]
    row, col = np.divmod(flat, w1)
    kp, i = np.divmod(row - 1, hm + 1)
    ji = np.stack([col, i], axis=1).astype(np.float64)  # (M, 2) as (x, y) in cells
    if cfg.refine and len(flat):
        ji += _offsets(flat, vals, w1)
    return Peaks(kp, cell_centre_px(ji, cfg.stride), score[order])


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
    if heatmaps.size == 0:
        return Peaks.empty()
    import cv2

    buf = _stacked(heatmaps)
    vals = buf.ravel()
    # 3x3 maximum of every channel in one call. An explicit kernel: with kernel=None, OpenCV 5.1 was about
    # 3x slower on maps holding -inf.
    dil = cv2.dilate(buf, _KERNEL_3X3).ravel()
    flat = np.flatnonzero(vals > cfg.threshold)  # few cells, so compare with the dilation only there
    flat = flat[vals[flat] >= dil[flat]]
    if len(flat):
        # Plateaus: drop a maximum if an earlier neighbour in raster order is an equal maximum.
        w1 = buf.shape[1]
        v = vals[flat][:, None]  # (M, 1)
        nb = flat[:, None] - np.array([1, w1 - 1, w1, w1 + 1])  # (M, 4) left, upper right, up, upper left
        dup = ((vals[nb] == v) & (dil[nb] == v)).any(axis=1)
        flat = flat[~dup]
    return _to_peaks(buf, flat, hm, cfg)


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
    best = heatmaps.reshape(k, -1).argmax(axis=1)  # (K,)
    i, j = np.divmod(best, wm)
    buf = _stacked(heatmaps)
    flat = (1 + np.arange(k) * (hm + 1) + i) * buf.shape[1] + j
    flat = flat[buf.ravel()[flat] > cfg.threshold]
    return _to_peaks(buf, flat, hm, cfg)

