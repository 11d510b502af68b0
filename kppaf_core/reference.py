"""Plain reference implementations: the fast code of the pipeline written again for clarity, one cell, one
pair or one pose at a time.

They exist for the tests and the benchmarks only: the tests hold each fast implementation to its reference
(same inputs, same outputs, same rules), and ``kppaf bench`` times the fast one against it in the same run.
Nothing in the pipeline calls them. They are allowed to be slow and plain; keep them obvious rather than
quick, and change a rule here and in the fast code together.

- ``find_peaks_reference``: ``inference.peaks.find_peaks``, a loop over cells.
- ``group_reference``: ``inference.grouping.group``, a loop over candidate pairs and samples.
- ``render_labels_reference``: ``learning.labels.render_labels``, a loop over cells in float64.
- ``fps_reference``: ``objects.fps.farthest_point_sampling`` in float64, a fresh temporary per pick.
- ``adds_reference``: ``evaluation.metrics.adds_many`` as bop_toolkit computes ADD-S, a KD-tree on the
  estimated-posed points at every pose.

Arrays in, arrays out, as the rest of the library; each takes its fast twin's inputs, checked by the same
input checks, so both reject the same inputs.
"""

from __future__ import annotations

import math

import numpy as np

from kppaf_core.config import GroupConfig, LabelConfig, PeakConfig
from kppaf_core.inference.grouping import Instance, _check_inputs, _make_instance
from kppaf_core.inference.peaks import _LOG_FLOOR, Peaks, _check_heatmaps
from kppaf_core.learning.labels import _BAND_SLACK_CELLS, _MIN_EDGE_CELLS, _check_class, map_shape

__all__ = ["adds_reference", "find_peaks_reference", "fps_reference", "group_reference", "render_labels_reference"]


# --- peaks ---------------------------------------------------------------------------------------------------


def find_peaks_reference(heatmaps: np.ndarray, *, cfg: PeakConfig = PeakConfig()) -> Peaks:
    """``find_peaks`` written for clarity, one cell at a time (the benchmark's baseline and the test oracle).

    Same inputs, outputs and rules: a cell is a candidate when it is above the threshold and no neighbour is
    higher; on a plateau the first maximum in raster order wins; each axis is refined by a parabola on the
    log values of the peak and its two neighbours.

    Args:
        heatmaps: ``(K, Hm, Wm)`` float, the keypoint channels only.

    Returns:
        ``Peaks`` as ``find_peaks`` returns them.

    >>> from kppaf_core.inference.peaks import find_peaks
    >>> h = np.random.default_rng(0).random((3, 12, 16)).astype(np.float32)
    >>> slow, fast = find_peaks_reference(h), find_peaks(h)
    >>> bool(len(slow) > 0 and (slow.kp == fast.kp).all() and np.allclose(slow.uv_px, fast.uv_px))
    True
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


# --- grouping ------------------------------------------------------------------------------------------------


def group_reference(peaks: Peaks, pafs: np.ndarray, edges: np.ndarray, num_keypoints: int, *,
                    cfg: GroupConfig = GroupConfig(), image_hw: tuple[int, int] | None = None) -> list[Instance]:
    """``group`` written for clarity, one candidate pair and one sample at a time (the benchmark's baseline
    and the test oracle). Same inputs, outputs and rules.

    Args:
        peaks: ``M`` candidates; pafs: ``(2E, Hm, Wm)``; edges: ``(E, 2)``; num_keypoints: ``K``.

    Returns:
        Instances by descending score, as ``group`` returns them.
    """
    pafs, edges, (image_h, _) = _check_inputs(peaks, pafs, edges, num_keypoints, cfg, image_hw)
    _, hm, wm = pafs.shape
    n = cfg.num_samples
    half = cfg.stride / 2 - 0.5

    def candidates(k: int) -> list[int]:
        return [p for p in range(len(peaks)) if int(peaks.kp[p]) == k]

    connections = []
    for e, (ka, kb) in enumerate(edges.tolist()):
        scored = []
        for a in candidates(ka):
            for b in candidates(kb):
                xa, ya = ((float(v) - half) / cfg.stride for v in peaks.uv_px[a])
                xb, yb = ((float(v) - half) / cfg.stride for v in peaks.uv_px[b])
                length = math.hypot(xb - xa, yb - ya)
                if length <= 1e-9:
                    continue
                ux, uy = (xb - xa) / length, (yb - ya) / length
                dots = []
                for step in range(n):
                    t = step / (n - 1)
                    col = min(max(math.floor(xa + t * (xb - xa) + 0.5), 0), wm - 1)
                    row = min(max(math.floor(ya + t * (yb - ya) + 0.5), 0), hm - 1)
                    dots.append(float(pafs[2 * e, row, col]) * ux + float(pafs[2 * e + 1, row, col]) * uy)
                score = sum(dots) / n
                if cfg.long_limb_penalty:
                    score += min(0.5 * image_h / (length * cfg.stride) - 1.0, 0.0)
                support = sum(1 for v in dots if v > cfg.sample_threshold)
                if support > cfg.min_fraction * n and score > 0:
                    scored.append((score, a, b))
        scored.sort(key=lambda c: (-c[0], c[1], c[2]))
        taken_a: set[int] = set()
        taken_b: set[int] = set()
        for score, a, b in scored:
            if a not in taken_a and b not in taken_b:
                taken_a.add(a)
                taken_b.add(b)
                connections.append((ka, kb, a, b, score))

    # Each instance: {keypoint type: peak index} and its score.
    instances: list[dict] = []
    for ka, kb, a, b, score in connections:
        holders = [inst for inst in instances if a in inst["parts"].values() or b in inst["parts"].values()]
        if not holders:
            instances.append({"parts": {ka: a, kb: b},
                              "score": float(peaks.score[a]) + float(peaks.score[b]) + score})
        elif len(holders) == 1:
            inst = holders[0]
            parts = inst["parts"]
            if parts.get(ka) == a and parts.get(kb) == b:
                inst["score"] += score
            else:
                k_free, p_free = (kb, b) if parts.get(ka) == a else (ka, a)
                if k_free not in parts:
                    parts[k_free] = p_free
                    inst["score"] += float(peaks.score[p_free]) + score
        else:
            first, second = sorted(holders, key=lambda inst: instances.index(inst))
            if not set(first["parts"]) & set(second["parts"]):
                first["parts"].update(second["parts"])
                first["score"] += second["score"] + score
                instances.remove(second)

    out = []
    for inst in instances:
        count = len(inst["parts"])
        if count < cfg.min_keypoints or inst["score"] / count < cfg.min_mean_score:
            continue
        slots = [inst["parts"].get(k, -1) for k in range(num_keypoints)]
        out.append(_make_instance(peaks, slots, inst["score"]))
    out.sort(key=lambda inst: -inst.score)
    return out


# --- labels --------------------------------------------------------------------------------------------------


def render_labels_reference(uv_px: np.ndarray, visible: np.ndarray, edges: np.ndarray, *, image_hw: tuple[int, int],
                            cfg: LabelConfig = LabelConfig()) -> tuple[np.ndarray, np.ndarray]:
    """``render_labels`` written as a plain loop over cells, in float64, for the tests to compare against.

    Same arguments and return values as ``render_labels``: ``uv_px (I, K, 2)``, ``visible (I, K) bool``,
    ``edges (E, 2)`` in; ``heatmaps (K+1, Hm, Wm) float32``, ``pafs (2E, Hm, Wm) float32`` out.
    """
    hm, wm = map_shape(image_hw, cfg.stride)
    uv_arr, vis_arr, edges_arr = _check_class(uv_px, visible, edges)
    n_inst, k = vis_arr.shape
    # Plain Python numbers: a loop over numpy scalars would be ten times slower and no clearer.
    uv_px, visible, edges = uv_arr.tolist(), vis_arr.tolist(), edges_arr.tolist()
    s = cfg.stride
    heat = np.zeros((k + 1, hm, wm))
    for kp in range(k):
        for i in range(hm):
            for j in range(wm):
                x = j * s + s / 2 - 0.5
                y = i * s + s / 2 - 0.5
                best = 0.0
                for n in range(n_inst):
                    if not visible[n][kp]:
                        continue
                    u, v = uv_px[n][kp]
                    d2 = (x - u) ** 2 + (y - v) ** 2
                    exponent = d2 / (2 * cfg.sigma_px**2)
                    if exponent <= cfg.exp_cut:
                        best = max(best, math.exp(-exponent))
                heat[kp, i, j] = best
    for i in range(hm):
        for j in range(wm):
            heat[k, i, j] = max(1.0 - max((heat[kp, i, j] for kp in range(k)), default=0.0), 0.0)

    paf = np.zeros((2 * len(edges), hm, wm))
    for e, (a, b) in enumerate(edges):
        for i in range(hm):
            for j in range(wm):
                sum_x = sum_y = 0.0
                count = 0
                for n in range(n_inst):
                    if not (visible[n][a] and visible[n][b]):
                        continue
                    ax, ay = ((c + 0.5) / s - 0.5 for c in uv_px[n][a])  # in map cells
                    bx, by = ((c + 0.5) / s - 0.5 for c in uv_px[n][b])
                    length = math.hypot(bx - ax, by - ay)
                    if length <= _MIN_EDGE_CELLS:
                        continue
                    ux, uy = (bx - ax) / length, (by - ay) / length
                    along = (j - ax) * ux + (i - ay) * uy  # projection of the cell onto the segment
                    across = abs((j - ax) * uy - (i - ay) * ux)  # distance from the segment's line
                    reach = cfg.paf_width_cells + _BAND_SLACK_CELLS  # the band also runs past each end
                    on_segment = -reach <= along <= length + reach
                    if on_segment and across <= cfg.paf_width_cells + _BAND_SLACK_CELLS:
                        sum_x += ux
                        sum_y += uy
                        count += 1
                if count:
                    paf[2 * e, i, j] = sum_x / count
                    paf[2 * e + 1, i, j] = sum_y / count
    return heat.astype(np.float32), paf.astype(np.float32)


# --- farthest-point sampling ---------------------------------------------------------------------------------


def fps_reference(pts: np.ndarray, k: int, start: np.ndarray) -> np.ndarray:
    """Farthest-point sampling written for clarity: float64, a fresh ``(N, 3)`` temporary per pick.

    Args:
        pts: ``(N, 3)`` points; k: how many to pick; start: ``(3,)`` the point the first pick is farthest
            from (not itself picked).

    Returns:
        ``(k,) int`` indices into ``pts``, as ``farthest_point_sampling(pts, k, start=start)`` returns them.

    >>> fps_reference(np.array([[0.0, 0, 0], [10, 0, 0], [-4, 0, 0], [0, 7, 0]]), 3, np.zeros(3)).tolist()
    [1, 2, 3]
    """
    pts = np.asarray(pts, dtype=np.float64)
    min_d = np.linalg.norm(pts - start, axis=1)
    chosen = [int(np.argmax(min_d))]
    min_d = np.full(len(pts), np.inf)
    for _ in range(k - 1):
        d = np.linalg.norm(pts - pts[chosen[-1]], axis=1)
        min_d = np.minimum(min_d, d)
        chosen.append(int(np.argmax(min_d)))
    return np.array(chosen)


# --- metrics -------------------------------------------------------------------------------------------------


def adds_reference(R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray,
                   pts: np.ndarray) -> np.ndarray:
    """ADD-S of ``B`` poses as bop_toolkit computes it: a KD-tree on the estimated-posed points at every pose.

    Args:
        R_est, R_gt: ``(B, 3, 3)``; t_est, t_gt: ``(B, 3)`` mm; pts: ``(N, 3)`` model points, mm.

    Returns:
        ``(B,) float64`` mean distance (mm) from each true-posed point to the nearest estimated-posed one.
    """
    from scipy.spatial import cKDTree

    out = np.empty(len(R_est))
    for i in range(len(R_est)):
        est = pts @ R_est[i].T + t_est[i]
        gt = pts @ R_gt[i].T + t_gt[i]
        d, _ = cKDTree(est).query(gt, k=1)
        out[i] = d.mean()
    return out
