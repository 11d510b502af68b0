"""Grouping keypoint candidates into object instances with Part Affinity Fields, as OpenPose does.

For each edge ``(A, B)`` of the keypoint graph, every pair of candidates (a of type A, b of type B) is
scored by the PAF line integral: ``num_samples`` points on the segment a -> b (in map cells, nearest cell),
the PAF dotted with the segment's unit direction, averaged, plus the long-limb penalty
``min(0.5 * H / length_px - 1, 0)``. A pair is a connection candidate when more than ``min_fraction`` of
the samples exceed ``sample_threshold`` and its score is positive. All pairs of all edges are scored in one
vectorised pass; each edge is then matched one-to-one, greedily by descending score.

Instances are assembled from the connections, edge by edge in the given order: a connection joins the
instance that holds one of its endpoints, starts a new one when none does, and merges two instances that
hold its two endpoints if they have no keypoint type in common. Unlike OpenPose's body tree, the graph may
be any connected graph with cycles (the paper's two polygons and verticals): a connection whose free end
would take a keypoint type the instance already holds with another peak is dropped.

``heatmaps_only`` is the paper's ablation without PAFs. The same decoder written for clarity with per-pair
Python loops, which the tests hold ``group`` to, is ``kppaf_core.reference.group_reference``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kppaf_core.config import GroupConfig, PeakConfig
from kppaf_core.geometry import px_to_cell
from kppaf_core.inference.peaks import Peaks, global_maxima


@dataclass(frozen=True, eq=False)  # holds arrays: == is identity; compare the fields
class Instance:
    """One object instance: at most one candidate per keypoint type.

    Attributes:
        uv_px: ``(K, 2) float64`` keypoint positions in input pixels, NaN where missing.
        peak_score: ``(K,) float64`` heatmap value of each keypoint, NaN where missing.
        peak_index: ``(K,) int64`` index into the ``Peaks`` arrays, -1 where missing.
        score: sum of the peak scores and of the scores of the connections that built it (OpenPose).
        num_keypoints: how many keypoints are present.
    """

    uv_px: np.ndarray
    peak_score: np.ndarray
    peak_index: np.ndarray
    score: float
    num_keypoints: int

    @property
    def present(self) -> np.ndarray:
        """``(K,) bool``: which keypoints the instance holds."""
        return self.peak_index >= 0


def _make_instance(peaks: Peaks, slots: list[int], score: float) -> Instance:
    idx = np.asarray(slots, dtype=np.int64)  # (K,)
    have = idx >= 0
    uv = np.full((len(idx), 2), np.nan)
    uv[have] = peaks.uv_px[idx[have]]
    ps = np.full(len(idx), np.nan)
    ps[have] = peaks.score[idx[have]]
    return Instance(uv, ps, idx, float(score), int(have.sum()))


def _check_inputs(
    peaks: Peaks, pafs: np.ndarray, edges: np.ndarray, num_keypoints: int, cfg: GroupConfig,
    image_hw: tuple[int, int] | None,
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    pafs = np.asarray(pafs)
    edges = np.asarray(edges)
    if edges.size == 0:
        edges = edges.reshape(0, 2).astype(np.int64)  # also [] for a graph without edges
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"edges should be (E, 2), got shape {edges.shape}")
    if len(edges) and edges.dtype.kind not in "iu":
        raise ValueError(f"edges should hold integer keypoint indices, got dtype {edges.dtype}")
    edges = edges.astype(np.int64, copy=False)
    if num_keypoints < 1:
        raise ValueError(f"num_keypoints should be at least 1, got {num_keypoints}")
    if len(edges) and (edges.min() < 0 or edges.max() >= num_keypoints):
        raise ValueError(f"edges should index keypoints 0..{num_keypoints - 1}, got {edges.tolist()}")
    if np.any(edges[:, 0] == edges[:, 1]):
        raise ValueError(f"an edge should join two different keypoints, got {edges.tolist()}")
    if pafs.ndim != 3 or pafs.shape[0] != 2 * len(edges):
        raise ValueError(f"pafs should be (2E, Hm, Wm) = ({2 * len(edges)}, Hm, Wm), got shape {pafs.shape}")
    m = len(peaks.kp)
    if peaks.uv_px.shape != (m, 2) or peaks.score.shape != (m,):
        raise ValueError(f"peaks should hold kp (M,), uv_px (M, 2), score (M,); got {peaks.kp.shape}, "
                         f"{peaks.uv_px.shape}, {peaks.score.shape}")
    if m and (peaks.kp.min() < 0 or peaks.kp.max() >= num_keypoints):
        raise ValueError(f"peaks.kp should be in 0..{num_keypoints - 1}, got {peaks.kp.min()}..{peaks.kp.max()}")
    if image_hw is None:
        image_hw = (pafs.shape[1] * cfg.stride, pafs.shape[2] * cfg.stride)
    if len(image_hw) != 2:
        raise ValueError(f"image_hw should be (H, W), got {image_hw}")
    return pafs, edges, (int(image_hw[0]), int(image_hw[1]))


def _score_all_pairs(
    peaks: Peaks, pafs: np.ndarray, edges: np.ndarray, num_keypoints: int, cfg: GroupConfig, image_h: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every candidate pair of every edge, scored in one pass.

    Returns:
        ``edge (T,)``, ``a (T,)``, ``b (T,)`` peak indices and ``score (T,)`` of the accepted pairs, ordered by
        edge, then descending score, then a, then b.
    """
    _, hm, wm = pafs.shape
    order = np.argsort(peaks.kp, kind="stable")  # peaks grouped by type
    counts = np.bincount(peaks.kp, minlength=num_keypoints)
    starts = np.cumsum(counts) - counts
    ea, eb = edges[:, 0], edges[:, 1]
    n_a, n_b = counts[ea], counts[eb]
    n_pairs = n_a * n_b  # (E,)
    total = int(n_pairs.sum())
    if total == 0:
        z = np.zeros(0, np.int64)
        return z, z, z, np.zeros(0)
    eid = np.repeat(np.arange(len(edges)), n_pairs)  # (T,)
    local = np.arange(total) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    la, lb = np.divmod(local, n_b[eid])
    a = order[starts[ea[eid]] + la]
    b = order[starts[eb[eid]] + lb]

    cells = px_to_cell(peaks.uv_px, cfg.stride)  # (M, 2) as (x, y) in cells
    pa = cells[a]  # (T, 2)
    d = cells[b] - pa  # (T, 2)
    norm = np.hypot(d[:, 0], d[:, 1])  # (T,) cells
    ok_len = norm > 1e-9
    unit = d / np.where(ok_len, norm, 1.0)[:, None]  # (T, 2)
    t = np.arange(cfg.num_samples)[:, None] / (cfg.num_samples - 1)  # (S, 1) end points included
    xy = pa[:, None, :] + t * d[:, None, :]  # (T, S, 2) sample points in cells
    # Nearest cell. Truncating x + 0.5 differs from flooring only below 0, which the clip maps to 0 anyway.
    cr = np.clip((xy + 0.5).astype(np.intp), 0, np.array([wm - 1, hm - 1]))  # (T, S, 2)
    flat = cr @ np.array([1, wm]) + (2 * hm * wm) * eid[:, None]  # (T, S) into each edge's x channel
    pf = np.ascontiguousarray(pafs, dtype=np.float32).ravel()
    vec = pf[flat[..., None] + np.array([0, hm * wm])].astype(np.float64)  # (T, S, 2) PAF (x, y)
    dots = (vec @ unit[:, :, None])[..., 0]  # (T, S)
    score = dots.sum(axis=1) / cfg.num_samples
    if cfg.long_limb_penalty:
        score += np.minimum(0.5 * image_h / (np.where(ok_len, norm, 1.0) * cfg.stride) - 1.0, 0.0)
    support = np.count_nonzero(dots > cfg.sample_threshold, axis=1)
    keep = np.flatnonzero(ok_len & (support > cfg.min_fraction * cfg.num_samples) & (score > 0))
    eid, a, b, score = eid[keep], a[keep], b[keep], score[keep]
    o = np.lexsort((b, a, -score, eid))
    return eid[o], a[o], b[o], score[o]


def _greedy(eid: list[int], a: list[int], b: list[int], s: list[float]) -> list[tuple[int, int, int, float]]:
    """One-to-one matching per edge, taking pairs in the given (descending score) order."""
    out = []
    cur = -1
    used_a: set[int] = set()
    used_b: set[int] = set()
    for e, ia, ib, sc in zip(eid, a, b, s):
        if e != cur:
            cur, used_a, used_b = e, set(), set()
        if ia in used_a or ib in used_b:
            continue
        used_a.add(ia)
        used_b.add(ib)
        out.append((e, ia, ib, sc))
    return out


def _assemble(
    connections: list[tuple[int, int, int, float]], edges: list[list[int]], peak_score: list[float],
    num_peaks: int, num_keypoints: int,
) -> list[tuple[list[int], float]]:
    """Connections in processing order -> ``(slots, score)`` of each instance, in creation order."""
    slots: list[list[int] | None] = []  # per instance: peak index per keypoint type, -1 empty; None merged
    score: list[float] = []
    owner = [-1] * num_peaks
    for e, a, b, s in connections:
        ka, kb = edges[e]
        i, j = owner[a], owner[b]
        if i < 0 and j < 0:
            new = [-1] * num_keypoints
            new[ka], new[kb] = a, b
            owner[a] = owner[b] = len(slots)
            slots.append(new)
            score.append(peak_score[a] + peak_score[b] + s)
        elif i == j:  # closes a cycle inside one instance
            score[i] += s
        elif j < 0 or i < 0:
            inst, free, kfree = (i, b, kb) if j < 0 else (j, a, ka)
            if slots[inst][kfree] < 0:  # type: ignore[index]
                slots[inst][kfree] = free  # type: ignore[index]
                owner[free] = inst
                score[inst] += peak_score[free] + s
            # else: the instance already has this keypoint type with another peak; drop the connection
        else:
            i, j = min(i, j), max(i, j)  # the older instance absorbs the newer one
            si, sj = slots[i], slots[j]
            if all(x < 0 or y < 0 for x, y in zip(si, sj)):  # type: ignore[arg-type]
                for k, p in enumerate(sj):  # type: ignore[arg-type]
                    if p >= 0:
                        si[k] = p  # type: ignore[index]
                        owner[p] = i
                score[i] += score[j] + s
                slots[j] = None
            # else: a keypoint type in both; drop the connection
    return [(sl, sc) for sl, sc in zip(slots, score) if sl is not None]


def _finish(peaks: Peaks, assembled: list[tuple[list[int], float]], cfg: GroupConfig) -> list[Instance]:
    out = []
    for sl, sc in assembled:
        n = sum(p >= 0 for p in sl)
        if n < cfg.min_keypoints or sc / n < cfg.min_mean_score:
            continue
        out.append(_make_instance(peaks, sl, sc))
    out.sort(key=lambda inst: -inst.score)  # stable: ties keep creation order
    return out


def group(
    peaks: Peaks,
    pafs: np.ndarray,
    edges: np.ndarray,
    num_keypoints: int,
    *,
    cfg: GroupConfig = GroupConfig(),
    image_hw: tuple[int, int] | None = None,
) -> list[Instance]:
    """Group keypoint candidates into object instances with the PAFs.

    Args:
        peaks: ``M`` candidates from ``find_peaks``, positions in input pixels.
        pafs: ``(2E, Hm, Wm)`` float; channels ``(2e, 2e + 1)`` are the ``(x, y)`` unit vector from keypoint
            ``A`` to ``B`` of ``edges[e]``.
        edges: ``(E, 2)`` int, ``(A, B)`` keypoint pairs of any connected graph, in any order.
        num_keypoints: ``K``, the number of keypoint types.
        cfg: scoring and filtering options.
        image_hw: input image ``(H, W)`` for the long-limb penalty; default the map size times the stride.

    Returns:
        Instances with at least ``cfg.min_keypoints`` keypoints, by descending score.

    >>> pafs = np.zeros((4, 6, 8), np.float32); pafs[0::2] = 1.0  # both edges point along +x
    >>> peaks = Peaks(np.array([0, 1, 2]), np.array([[3.5, 19.5], [27.5, 19.5], [51.5, 19.5]]),
    ...               np.ones(3, np.float32))
    >>> out = group(peaks, pafs, np.array([[0, 1], [1, 2]]), 3, cfg=GroupConfig(min_keypoints=3),
    ...             image_hw=(48, 64))
    >>> [(inst.peak_index.tolist(), inst.score) for inst in out]
    [([0, 1, 2], 5.0)]
    """
    pafs, edges, (image_h, _) = _check_inputs(peaks, pafs, edges, num_keypoints, cfg, image_hw)
    eid, a, b, s = _score_all_pairs(peaks, pafs, edges, num_keypoints, cfg, image_h)
    connections = _greedy(eid.tolist(), a.tolist(), b.tolist(), s.tolist())
    assembled = _assemble(connections, edges.tolist(), peaks.score.astype(np.float64).tolist(), len(peaks),
                          num_keypoints)
    return _finish(peaks, assembled, cfg)


def heatmaps_only(heatmaps: np.ndarray, *, cfg: PeakConfig = PeakConfig()) -> list[Instance]:
    """The paper's ablation without PAFs: one instance made of the global maximum of every channel.

    Args:
        heatmaps: ``(K, Hm, Wm)`` float, keypoint channels only.
        cfg: threshold (channels whose maximum is not above it are missing), refinement, stride.

    Returns:
        A list of one instance (none when no channel is above the threshold); its ``peak_index`` indexes
        ``global_maxima(heatmaps, cfg=cfg)``, and its score is the sum of its peak scores.
    """
    k = np.asarray(heatmaps).shape[0] if np.ndim(heatmaps) == 3 else 0
    peaks = global_maxima(heatmaps, cfg=cfg)
    if len(peaks) == 0:
        return []
    slots = [-1] * k
    for p, kp in enumerate(peaks.kp.tolist()):
        slots[kp] = p
    return [_make_instance(peaks, slots, float(peaks.score.astype(np.float64).sum()))]
