"""Keypoint candidates: local maxima of the heatmaps, refined below one cell, in input pixels.

The network predicts heatmaps at stride 8; cell ``(i, j)`` is centred on input pixel
``(x, y) = (j * stride + stride / 2 - 0.5, i * stride + stride / 2 - 0.5)``. A candidate is a 3x3 local
maximum above a threshold. All channels are stacked into one image, separated by rows and a column of
``-inf``, so that a single ``cv2.dilate`` does the non-maximum suppression of every channel at once and a
neighbour of any cell is a fixed offset in the flat array (no border special cases).

Sub-cell refinement fits a parabola to the log of the peak and its two neighbours on each axis: a Gaussian
blob is a parabola in log space, so the fit is exact for the labels the network is trained on; the offset is
clipped to half a cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kppaf_core.geometry import cell_centre_px

# Values are clamped to this before the log, so that a zero neighbour gives a large but finite curvature.
_LOG_FLOOR = 1e-6
_KERNEL_3X3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class PeakConfig:
    """Options of ``find_peaks``."""

    threshold: float = 0.1
    """Keep local maxima strictly above this heatmap value (OpenPose itself uses 0.05)."""
    refine: bool = True
    """Refine each peak below one cell with a parabola on log values per axis."""
    stride: int = 8
    """Input pixels per heatmap cell."""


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


def find_peaks_reference(heatmaps: np.ndarray, *, cfg: PeakConfig = PeakConfig()) -> Peaks:
    """``find_peaks`` written for clarity, one cell at a time (the benchmark's baseline and the test oracle).

    Same inputs, outputs and rules: a cell is a candidate when it is above the threshold and no neighbour is
    higher; on a plateau the first maximum in raster order wins; each axis is refined by a parabola on the
    log values of the peak and its two neighbours.
    """
    heatmaps = _check_heatmaps(heatmaps)
    k_count, hm, wm = heatmaps.shape
    h = np.asarray(heatmaps, dtype=np.float32)

    def value(k: int, i: int, j: int) -> float:
        return float(h[k, i, j]) if 0 <= i < hm and 0 <= j < wm else float("-inf")

    def is_max(k: int, i: int, j: int) -> bool:
        v = value(k, i, j)
        return all(value(k, i + di, j + dj) <= v for di in (-1, 0, 1) for dj in (-1, 0, 1))

    def offset(lo: float, c: float, hi: float) -> float:
        if lo == float("-inf") or hi == float("-inf"):
            return 0.0
        l_lo, l_c, l_hi = (float(np.log(max(x, _LOG_FLOOR))) for x in (lo, c, hi))
        curv = l_lo - 2 * l_c + l_hi
        if not curv < 0:
            return 0.0
        return min(max(0.5 * (l_lo - l_hi) / curv, -0.5), 0.5)

    threshold = float(np.float32(cfg.threshold))  # compared in float32, as find_peaks does
    found = []
    for k in range(k_count):
        for i in range(hm):
            for j in range(wm):
                v = value(k, i, j)
                if not v > threshold or not is_max(k, i, j):
                    continue
                earlier = [(i - 1, j - 1), (i - 1, j), (i - 1, j + 1), (i, j - 1)]
                if any(value(k, a, b) == v and is_max(k, a, b) for a, b in earlier):
                    continue
                x, y = float(j), float(i)
                if cfg.refine:
                    x += offset(value(k, i, j - 1), v, value(k, i, j + 1))
                    y += offset(value(k, i - 1, j), v, value(k, i + 1, j))
                found.append((k, -v, i, j, x, y, v))
    found.sort(key=lambda f: (f[0], f[1], f[2], f[3]))
    if not found:
        return Peaks.empty()
    s = cfg.stride / 2 - 0.5
    return Peaks(
        np.array([f[0] for f in found], dtype=np.int64),
        np.array([[f[4] * cfg.stride + s, f[5] * cfg.stride + s] for f in found], dtype=np.float64),
        np.array([f[6] for f in found], dtype=np.float32),
    )
