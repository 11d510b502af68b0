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

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from kppaf_core.config import GroupConfig, PeakConfig
from kppaf_core.geometry import px_to_cell
from kppaf_core.inference.peaks import Peaks, global_maxima

_MISSING_UV = [math.nan, math.nan]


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


def _instances(peaks: Peaks, assembled: list[tuple[list[int], float]]) -> list[Instance]:
    """``(slots, score)`` of each instance (``slots``: a peak index per keypoint type, -1 where missing) ->
    ``Instance``s, in the same order."""
    if not assembled:
        return []
    # A handful of keypoints: built from Python lists (exact float64 copies), cheaper than numpy gathers.
    uv, ps = peaks.uv_px.tolist(), peaks.score.tolist()
    out = []
    for slots, score in assembled:
        out.append(Instance(np.array([uv[p] if p >= 0 else _MISSING_UV for p in slots], dtype=np.float64),
                            np.array([ps[p] if p >= 0 else math.nan for p in slots], dtype=np.float64),
                            np.array(slots, dtype=np.int64), float(score), sum(p >= 0 for p in slots)))
    return out


def _make_instance(peaks: Peaks, slots: list[int], score: float) -> Instance:
    return _instances(peaks, [(slots, score)])[0]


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
    pairs = edges.tolist()  # a dozen edges: checked in Python, cheaper than numpy calls on tiny arrays
    if not all(0 <= a < num_keypoints and 0 <= b < num_keypoints for a, b in pairs):
        raise ValueError(f"edges should index keypoints 0..{num_keypoints - 1}, got {pairs}")
    if any(a == b for a, b in pairs):
        raise ValueError(f"an edge should join two different keypoints, got {pairs}")
    if pafs.ndim != 3 or pafs.shape[0] != 2 * len(edges):
        raise ValueError(f"pafs should be (2E, Hm, Wm) = ({2 * len(edges)}, Hm, Wm), got shape {pafs.shape}")
    m = len(peaks.kp)
    if peaks.uv_px.shape != (m, 2) or peaks.score.shape != (m,):
        raise ValueError(f"peaks should hold kp (M,), uv_px (M, 2), score (M,); got {peaks.kp.shape}, "
                         f"{peaks.uv_px.shape}, {peaks.score.shape}")
    if m:
        lo, hi = np.minimum.reduce(peaks.kp), np.maximum.reduce(peaks.kp)
        if lo < 0 or hi >= num_keypoints:
            raise ValueError(f"peaks.kp should be in 0..{num_keypoints - 1}, got {lo}..{hi}")
    if image_hw is None:
        image_hw = (pafs.shape[1] * cfg.stride, pafs.shape[2] * cfg.stride)
    if len(image_hw) != 2:
        raise ValueError(f"image_hw should be (H, W), got {image_hw}")
    return pafs, edges, (int(image_hw[0]), int(image_hw[1]))


def _pairs(kp: np.ndarray, edges: np.ndarray, num_keypoints: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``edge (T,)``, ``a (T,)``, ``b (T,)``: every pair of candidates of each edge's two keypoint types."""
    order = np.argsort(kp, kind="stable")  # peaks grouped by type
    counts = np.bincount(kp, minlength=num_keypoints)
    starts = np.cumsum(counts) - counts
    ea, eb = edges[:, 0], edges[:, 1]
    n_b = counts[eb]
    n_pairs = counts[ea] * n_b  # (E,)
    eid = np.repeat(np.arange(len(edges)), n_pairs)  # (T,)
    local = np.arange(len(eid)) - (np.cumsum(n_pairs) - n_pairs)[eid]  # pair number within its edge
    la, lb = np.divmod(local, n_b[eid])
    return eid, order[starts[ea[eid]] + la], order[starts[eb[eid]] + lb]


def paf_line_samples(pafs: np.ndarray, start: np.ndarray, end: np.ndarray, x_channel: np.ndarray,
                     num_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """The PAF along segments, as the grouping reads it: ``num_samples`` points from ``start`` to ``end``
    (map cells, end points included), each at its nearest cell (clipped into the map), dotted with the
    segment's unit direction.

    Args:
        pafs: ``(C, Hm, Wm)``; start, end: ``(T, 2)`` cells as (x, y); x_channel: ``(T,)`` each segment's x
            channel in ``pafs`` (y follows it).

    Returns:
        ``dots (T, S)`` and the segments' lengths ``(T,)`` in cells (a zero-length segment's dots are 0).
    """
    _, hm, wm = pafs.shape
    d = end - start  # (T, 2)
    norm = np.hypot(d[:, 0], d[:, 1])  # (T,) cells
    unit = d / np.where(norm > 1e-9, norm, 1.0)[:, None]  # (T, 2)
    t = np.arange(num_samples)[:, None] / (num_samples - 1)  # (S, 1) end points included
    xy = start[:, None, :] + t * d[:, None, :]  # (T, S, 2) sample points in cells
    # Nearest cell. Truncating x + 0.5 differs from flooring only below 0, which the clip maps to 0 anyway.
    cr = (xy + 0.5).astype(np.intp)  # (T, S, 2)
    np.maximum(cr, 0, out=cr)
    np.minimum(cr, np.array([wm - 1, hm - 1]), out=cr)
    flat = cr[..., 0] + wm * cr[..., 1] + (hm * wm) * x_channel[:, None]  # (T, S) into each edge's x channel
    pf = np.ascontiguousarray(pafs, dtype=np.float32).ravel()
    vec = pf[flat[..., None] + np.array([0, hm * wm])].astype(np.float64)  # (T, S, 2) PAF (x, y)
    return (vec @ unit[:, :, None])[..., 0], norm


def _score_all_pairs(
    peaks: Peaks, pafs: np.ndarray, edges: np.ndarray, num_keypoints: int, cfg: GroupConfig, image_h: int,
    channel: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every candidate pair of every edge, scored in one pass.

    Args:
        channel: ``(E,)`` the PAF channel of each edge's x component (y follows it); default ``2e``.

    Returns:
        ``edge (T,)``, ``a (T,)``, ``b (T,)`` peak indices and ``score (T,)`` of the accepted pairs, ordered by
        edge, then descending score, then a, then b.
    """
    eid, a, b = _pairs(peaks.kp, edges, num_keypoints)
    if len(eid) == 0:
        z = np.zeros(0, np.int64)
        return z, z, z, np.zeros(0)

    cells = px_to_cell(peaks.uv_px, cfg.stride)  # (M, 2) as (x, y) in cells
    x_channel = 2 * eid if channel is None else channel[eid]  # (T,)
    dots, norm = paf_line_samples(pafs, cells[a], cells[b], x_channel, cfg.num_samples)
    ok_len = norm > 1e-9
    safe_norm = np.where(ok_len, norm, 1.0)
    score = np.add.reduce(dots, axis=1) / cfg.num_samples
    if cfg.long_limb_penalty:
        score += np.minimum(0.5 * image_h / (safe_norm * cfg.stride) - 1.0, 0.0)
    support = np.add.reduce(dots > cfg.sample_threshold, axis=1)
    keep = (ok_len & (support > cfg.min_fraction * cfg.num_samples) & (score > 0)).nonzero()[0]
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
    kept = []
    for sl, sc in assembled:
        n = sum(p >= 0 for p in sl)
        if not (n < cfg.min_keypoints or sc / n < cfg.min_mean_score):  # a NaN score is kept, as ever
            kept.append((sl, sc))
    out = _instances(peaks, kept)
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
    return _instances_of(peaks, edges, num_keypoints, (eid.tolist(), a.tolist(), b.tolist(), s.tolist()), cfg)


def _instances_of(peaks: Peaks, edges: np.ndarray, num_keypoints: int,
                  pairs: tuple[list[int], list[int], list[int], list[float]], cfg: GroupConfig) -> list[Instance]:
    """One object's scored pairs (``_score_all_pairs``' output as lists) -> its instances."""
    if not pairs[0]:
        return []
    connections = _greedy(*pairs)
    # float32 scores as Python floats: exact, the same numbers as in float64.
    assembled = _assemble(connections, edges.tolist(), peaks.score.tolist(), len(peaks), num_keypoints)
    return _finish(peaks, assembled, cfg)


def group_many(
    peaks: Sequence[Peaks],
    pafs: np.ndarray,
    edges: Sequence[np.ndarray],
    num_keypoints: Sequence[int],
    paf_start: Sequence[int],
    *,
    cfg: GroupConfig = GroupConfig(),
    image_hw: tuple[int, int] | None = None,
) -> list[list[Instance]]:
    """``group`` for several objects at once: ``[group(peaks[o], pafs[paf_start[o]:][:2 E_o], edges[o],
    num_keypoints[o]) for o]``, with the candidate pairs of all objects scored in one vectorised pass (a few
    candidates per object: the fixed cost of each numpy call is what a per-object loop pays for).

    Args:
        peaks: each object's candidates, ``kp`` counted in its own keypoint types (``Peaks.split``).
        pafs: ``(C, Hm, Wm)`` float, the PAFs of all objects (a many-object model's output).
        edges, num_keypoints: each object's graph, as ``group`` takes them.
        paf_start: each object's first PAF channel in ``pafs``: its edge ``e`` is at channels
            ``paf_start[o] + 2e, + 2e + 1``.

    Returns:
        Each object's instances, as ``group`` gives them.
    """
    if not len(peaks) == len(edges) == len(num_keypoints) == len(paf_start):
        raise ValueError(f"peaks, edges, num_keypoints and paf_start should have one entry per object, got "
                         f"{len(peaks)}, {len(edges)}, {len(num_keypoints)} and {len(paf_start)}")
    pafs = np.asarray(pafs)
    if pafs.ndim != 3:
        raise ValueError(f"pafs should be (C, Hm, Wm), got shape {pafs.shape}")
    checked = []
    for p, e, k, s in zip(peaks, edges, num_keypoints, paf_start):
        n_e = len(e) if np.ndim(e) == 2 else 0  # a malformed graph is reported by _check_inputs
        _, e, hw = _check_inputs(p, pafs[s:s + 2 * n_e], e, k, cfg, image_hw)
        checked.append(e)
    if not checked:
        return []
    image_h = hw[0]
    # All objects as one graph: keypoint types, peaks and edges numbered on from the previous object's.
    n_peaks = np.array([len(p) for p in peaks])
    n_edges = np.array([len(e) for e in checked])
    k0 = np.cumsum(num_keypoints) - num_keypoints  # (O,)
    m0, e0 = np.cumsum(n_peaks) - n_peaks, np.cumsum(n_edges) - n_edges  # (O,) each
    every = Peaks(np.concatenate([p.kp for p in peaks]) + np.repeat(k0, n_peaks),
                  np.concatenate([p.uv_px for p in peaks]), np.concatenate([p.score for p in peaks]))
    graph = np.concatenate(checked) + np.repeat(k0, n_edges)[:, None]  # (sum E, 2)
    local_edge = np.arange(len(graph)) - np.repeat(e0, n_edges)  # (sum E,)
    channel = np.repeat(np.asarray(paf_start, np.int64), n_edges) + 2 * local_edge
    eid, a, b, s = _score_all_pairs(every, pafs, graph, int(k0[-1] + num_keypoints[-1]), cfg, image_h, channel)
    # Back to each object's own numbering; the pairs are ordered by edge, so by object.
    obj = np.repeat(np.arange(len(checked)), n_edges)[eid]  # (T,)
    cut = np.searchsorted(eid, e0.tolist() + [len(graph)]).tolist()
    lists = [x.tolist() for x in (local_edge[eid], a - m0[obj], b - m0[obj], s)]
    return [_instances_of(p, e, k, tuple(x[lo:hi] for x in lists), cfg)
            for p, e, k, lo, hi in zip(peaks, checked, num_keypoints, cut, cut[1:])]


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
    return maxima_instance(global_maxima(heatmaps, cfg=cfg), k)


def maxima_instance(peaks: Peaks, num_keypoints: int) -> list[Instance]:
    """``heatmaps_only`` from the global maxima already found (at most one candidate per channel, as
    ``global_maxima`` gives them): a list of one instance of ``num_keypoints`` types, none without peaks."""
    if len(peaks) == 0:
        return []
    slots = [-1] * num_keypoints
    for p, kp in enumerate(peaks.kp.tolist()):
        slots[kp] = p
    return [_make_instance(peaks, slots, float(peaks.score.astype(np.float64).sum()))]
