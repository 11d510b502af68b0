"""Training labels as OpenPose draws them: keypoint heatmaps with a background channel, and Part Affinity
Fields, on the network's output grid (stride 8).

Grid: an ``H x W`` input gives ``(H // stride, W // stride)`` maps; cell ``(i, j)`` is centred on input pixel
``x = j * stride + stride / 2 - 0.5``, ``y = i * stride + stride / 2 - 0.5`` (pixel centres at integer
coordinates, as OpenCV). In map units a pixel position ``x`` sits at ``(x + 0.5) / stride - 0.5``, so cell
``(i, j)`` is at map position ``(j, i)``.

- Heatmap of keypoint k: ``exp(-d^2 / (2 sigma^2))`` around every visible instance's keypoint (``d`` in input
  pixels from the cell centre), 0 where the exponent exceeds ``exp_cut``, maximum over instances. The last
  channel is the background ``max(1 - max_k H_k, 0)``.
- PAF of edge ``e = (A, B)``: channels ``2e, 2e + 1`` hold the (x, y) unit vector from A to B on every cell
  within ``paf_width_cells`` of the segment (measured in map units, only where the cell's projection onto
  the segment's line lies between its ends), for every instance with both ends visible. Where instances
  overlap on a channel the vectors are averaged.

``render_labels`` is the vectorised implementation; ``kppaf_core.reference.render_labels_reference`` is a
per-cell loop written for clarity, which the tests hold it to. ``keypoint_visibility`` and ``labels_from_poses``
(with ``geometry.project``) turn BOP poses (millimetres, OpenCV camera) into the keypoints the renderers take;
``label_visibility`` decides which of them the labels draw, for training (``dataset.PoseDataset``) and for
``labels_from_poses`` (the authoring app's preview) alike.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from kppaf_core.config import LabelConfig
from kppaf_core.geometry import project

# Cells exactly on the PAF band's border (e.g. an axis-aligned edge one cell away) are inside; the slack
# keeps float32 rounding from dropping them, and both implementations (kppaf_core.reference) use it.
_BAND_SLACK_CELLS = 1e-4
# Edges shorter than this (in cells) have no direction and are skipped.
_MIN_EDGE_CELLS = 1e-6


def map_shape(image_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    """``(Hm, Wm) = (H // stride, W // stride)`` for an ``H x W`` input; H and W must divide by stride."""
    if len(image_hw) != 2:
        raise ValueError(f"image_hw should be (H, W), got {image_hw!r}")
    h, w = (int(v) for v in image_hw)
    if h <= 0 or w <= 0 or h != image_hw[0] or w != image_hw[1]:
        raise ValueError(f"image_hw should be two positive integers, got {image_hw!r}")
    if h % stride or w % stride:
        raise ValueError(f"image size (H, W) = {(h, w)} should be divisible by the stride {stride}")
    return h // stride, w // stride


def to_map_coords(uv_px: np.ndarray, stride: int) -> np.ndarray:
    """``(..., 2)`` input pixel positions -> ``(..., 2)`` positions in map cells (cell (i, j) is at (j, i))."""
    return (np.asarray(uv_px, dtype=np.float64) + 0.5) / stride - 0.5


def cell_centres_px(map_hw: tuple[int, int], stride: int) -> tuple[np.ndarray, np.ndarray]:
    """``xs (Wm,)``, ``ys (Hm,)``: the input pixel each cell column / row is centred on."""
    hm, wm = map_hw
    off = stride / 2 - 0.5
    return np.arange(wm) * float(stride) + off, np.arange(hm) * float(stride) + off


def _check_class(
    uv_px: np.ndarray, visible: np.ndarray, edges: np.ndarray, *, where: str = ""
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    uv_px = np.asarray(uv_px)
    if uv_px.ndim != 3 or uv_px.shape[2] != 2:
        raise ValueError(f"{where}uv_px should be (I, K, 2), got {uv_px.shape}")
    n_inst, k = uv_px.shape[:2]
    visible = np.asarray(visible)
    if visible.shape != (n_inst, k):
        raise ValueError(f"{where}visible should be (I, K) = {(n_inst, k)}, got {visible.shape}")
    if visible.dtype != bool:
        if not np.issubdtype(visible.dtype, np.integer) or np.any((visible != 0) & (visible != 1)):
            raise ValueError(f"{where}visible should be boolean, got dtype {visible.dtype}")
        visible = visible.astype(bool)
    edges = np.asarray(edges)
    if edges.size == 0:
        edges = edges.reshape(0, 2)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ValueError(f"{where}edges should be (E, 2), got {edges.shape}")
    if edges.size and edges.dtype.kind not in "iu":
        raise ValueError(f"{where}edges should be integer keypoint indices, got dtype {edges.dtype}")
    edges = edges.astype(np.int64, copy=False)
    if edges.size:
        ends = edges.ravel().tolist()  # a dozen edges: Python's min and max are cheaper than numpy's here
        lo, hi = min(ends), max(ends)
        if lo < 0 or hi >= k:
            raise ValueError(f"{where}edges should index keypoints in [0, {k}), got values in [{lo}, {hi}]")
    uv_px = uv_px.astype(np.float64, copy=False)
    if n_inst and not np.isfinite(uv_px[visible]).all():
        raise ValueError(f"{where}uv_px of visible keypoints should be finite")
    return uv_px, visible, edges


# --- vectorised ---------------------------------------------------------------------------------------------


def _crop(lo: np.ndarray, hi: np.ndarray, size: int) -> tuple[int, int]:
    """The cell range ``[c0, c1)`` covering map positions ``lo.min() .. hi.max()``, clipped to the map."""
    c0 = max(int(np.floor(lo.min())), 0)
    c1 = min(int(np.ceil(hi.max())) + 1, size)
    return c0, max(c1, c0)


def _keypoint_maps(uv_px: np.ndarray, visible: np.ndarray, map_hw: tuple[int, int], cfg: LabelConfig) -> np.ndarray:
    """``(K, Hm, Wm) float32`` Gaussian blobs, maximum over instances (no background channel)."""
    n_inst, k = visible.shape
    hm, wm = map_hw
    out = np.zeros((k, hm, wm), np.float32)
    if not visible.any():
        return out
    # Work only on the cells some blob can reach (one window around all of them): beyond
    # sigma * sqrt(2 exp_cut) pixels every value is cut to 0. The cut itself is tested exactly below.
    reach = to_map_coords(uv_px[visible], cfg.stride)  # (V, 2)
    radius = cfg.sigma_px * math.sqrt(2.0 * cfg.exp_cut) / cfg.stride + 1.0
    c0, c1 = _crop(reach[:, 0] - radius, reach[:, 0] + radius, wm)
    r0, r1 = _crop(reach[:, 1] - radius, reach[:, 1] + radius, hm)
    if c0 == c1 or r0 == r1:
        return out
    xs, ys = cell_centres_px(map_hw, cfg.stride)
    xs, ys = xs[c0:c1], ys[r0:r1]
    inv = 1.0 / (2.0 * cfg.sigma_px**2)
    uv = np.where(visible[..., None], uv_px, 0.0)  # invisible ones may be NaN
    # The exponent is separable: d^2 / (2 sigma^2) = ex(x) + ey(y); invisible keypoints get +inf (value 0).
    ex = ((xs - uv[..., 0:1]) ** 2 * inv).astype(np.float32)  # (I, K, w)
    ey = ((ys - uv[..., 1:2]) ** 2 * inv).astype(np.float32)  # (I, K, h)
    ex[~visible] = np.inf
    expo = ey[..., :, None] + ex[..., None, :]  # (I, K, h, w)
    # max_i exp(-e_i) with a cut is exp(-min_i e_i) with the same cut: one exp instead of I.
    expo = expo[0] if n_inst == 1 else expo.min(axis=0)  # (K, h, w)
    keep = expo <= np.float32(cfg.exp_cut)
    np.negative(expo, out=expo)
    np.exp(expo, out=expo)
    expo *= keep
    out[:, r0:r1, c0:c1] = expo
    return out


def _paf_maps(
    uv_px: np.ndarray, visible: np.ndarray, edges: np.ndarray, map_hw: tuple[int, int], cfg: LabelConfig
) -> np.ndarray:
    """``(2E, Hm, Wm) float32`` PAFs, averaged over the instances that set each cell."""
    hm, wm = map_hw
    n_edges = len(edges)
    out = np.zeros((n_edges, 2, hm, wm), np.float32)
    if n_edges == 0 or visible.shape[0] == 0:
        return out.reshape(2 * n_edges, hm, wm)
    a, b = edges[:, 0], edges[:, 1]
    pos = to_map_coords(np.where(visible[..., None], uv_px, 0.0), cfg.stride)  # (I, K, 2)
    d = pos[:, b] - pos[:, a]  # (I, E, 2)
    length = np.hypot(d[..., 0], d[..., 1])  # (I, E)
    use = visible[:, a] & visible[:, b] & (length > _MIN_EDGE_CELLS)
    inst, edge = np.nonzero(use)  # the P (instance, edge) pairs that draw
    if len(edge) == 0:
        return out.reshape(2 * n_edges, hm, wm)
    start = pos[inst, a[edge]]  # (P, 2)
    end = pos[inst, b[edge]]  # (P, 2)
    # One window around all segments and their bands.
    width = cfg.paf_width_cells + _BAND_SLACK_CELLS
    lo, hi = np.minimum(start, end) - width, np.maximum(start, end) + width  # (P, 2)
    c0, c1 = _crop(lo[:, 0], hi[:, 0], wm)
    r0, r1 = _crop(lo[:, 1], hi[:, 1], hm)
    if c0 == c1 or r0 == r1:
        return out.reshape(2 * n_edges, hm, wm)
    unit = d[inst, edge] / length[inst, edge, None]  # (P, 2)
    half = length[inst, edge] / 2
    ux, uy = unit[:, 0:1], unit[:, 1:2]
    cols = np.arange(c0, c1, dtype=np.float64) - start[:, 0:1]  # (P, w)
    rows = np.arange(r0, r1, dtype=np.float64) - start[:, 1:2]  # (P, h)
    # Along the segment, centred on its midpoint: |t - L/2| <= L/2 <=> 0 <= t <= L.
    along_x = (cols * ux - half[:, None]).astype(np.float32)
    along_y = (rows * uy).astype(np.float32)
    across_x = (cols * uy).astype(np.float32)
    across_y = (rows * ux).astype(np.float32)
    along = along_y[:, :, None] + along_x[:, None, :]  # (P, h, w)
    np.abs(along, out=along)
    # The band runs past each end by its width too (as OpenPose's box around the segment): a decoder samples
    # the PAF at the keypoints themselves, which would otherwise sit on the band's rim.
    inside = along <= (half + width).astype(np.float32)[:, None, None]
    across = across_x[:, None, :] - across_y[:, :, None]  # (P, h, w)
    np.abs(across, out=across)
    inside &= across <= np.float32(width)
    n_pairs, h, w = inside.shape
    mask = inside.reshape(n_pairs, h * w).astype(np.float32)  # (P, h*w)
    if len(np.unique(edge)) == n_pairs:
        # Each edge drawn once (e.g. one instance): nothing to average.
        vec = unit.astype(np.float32)[:, :, None] * mask[:, None, :]  # (P, 2, h*w)
        out[edge, :, r0:r1, c0:c1] = vec.reshape(n_pairs, 2, h, w)
        return out.reshape(2 * n_edges, hm, wm)
    # Sum and count per edge channel in one product: a (3E, P) weight matrix, rows x-sum, y-sum, count.
    weights = np.zeros((3, n_edges, n_pairs), np.float32)
    pick = np.arange(n_pairs)
    weights[0, edge, pick] = unit[:, 0]
    weights[1, edge, pick] = unit[:, 1]
    weights[2, edge, pick] = 1.0
    acc = (weights.reshape(3 * n_edges, n_pairs) @ mask).reshape(3, n_edges, h, w)  # (3, E, h, w)
    count = acc[2]
    window = out[:, :, r0:r1, c0:c1].transpose(1, 0, 2, 3)  # (2, E, h, w) view
    np.divide(acc[:2], count, out=window, where=count > 0)
    return out.reshape(2 * n_edges, hm, wm)  # (2E, Hm, Wm)


def _with_background(keypoint_maps: np.ndarray) -> np.ndarray:
    k, hm, wm = keypoint_maps.shape
    heat = np.empty((k + 1, hm, wm), np.float32)
    heat[:k] = keypoint_maps
    if k:
        np.subtract(1.0, keypoint_maps.max(axis=0), out=heat[k])
        np.maximum(heat[k], 0.0, out=heat[k])
    else:
        heat[k] = 1.0
    return heat


def render_labels(
    uv_px: np.ndarray,
    visible: np.ndarray,
    edges: np.ndarray,
    *,
    image_hw: tuple[int, int],
    cfg: LabelConfig = LabelConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Heatmaps and PAFs of one object class with ``I >= 0`` instances in one image.

    Args:
        uv_px: ``(I, K, 2)`` keypoint positions in input pixels (x, y); may lie outside the image, and may
            be NaN where not visible.
        visible: ``(I, K) bool``; invisible keypoints draw no blob and no PAF on their edges.
        edges: ``(E, 2) int`` keypoint index pairs (A, B); the PAF points from A to B.
        image_hw: ``(H, W)`` input size, both divisible by ``cfg.stride``.

    Returns:
        ``heatmaps (K+1, Hm, Wm) float32`` (last channel: background) and ``pafs (2E, Hm, Wm) float32``
        (channels 2e, 2e + 1: x and y of edge e), with ``(Hm, Wm) = (H // stride, W // stride)``.

    >>> uv = np.array([[[99.5, 59.5], [163.5, 107.5]]])  # 1 instance, 2 keypoints on cells (7, 12), (13, 20)
    >>> heat, paf = render_labels(uv, np.ones((1, 2), bool), np.array([[0, 1]]), image_hw=(480, 640))
    >>> heat.shape, paf.shape, heat.dtype
    ((3, 60, 80), (2, 60, 80), dtype('float32'))
    >>> int(heat[0].argmax()) == 7 * 80 + 12, float(heat[0, 7, 12]), float(heat[2, 7, 12])
    (True, 1.0, 0.0)
    >>> paf[:, 10, 16].tolist(), paf[:, 0, 0].tolist()  # on the segment: unit vector from 0 to 1; far: 0
    ([0.800000011920929, 0.6000000238418579], [0.0, 0.0])
    """
    hm, wm = map_shape(image_hw, cfg.stride)
    uv_px, visible, edges = _check_class(uv_px, visible, edges)
    heat = _with_background(_keypoint_maps(uv_px, visible, (hm, wm), cfg))
    return heat, _paf_maps(uv_px, visible, edges, (hm, wm), cfg)


def render_labels_multi(
    per_class: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    *,
    image_hw: tuple[int, int],
    cfg: LabelConfig = LabelConfig(),
) -> tuple[np.ndarray, np.ndarray]:
    """Labels of several object classes in one image, stacked as the paper's multi-class model expects.

    The values are those of ``render_labels`` for each class, stacked (zeros may differ in sign). The maps are
    allocated once, zero, and only the classes the image shows are drawn into them: with 21 classes and a few
    in view most channels are never touched (``np.zeros`` gets pages the system zero-fills on first use).
    The classes seen once each, YCB-V's case, are drawn all together; a class with several instances is
    drawn on its own.

    Args:
        per_class: for each class c, ``(uv_px (I_c, K_c, 2), visible (I_c, K_c), edges (E_c, 2))`` as
            ``render_labels`` takes them.

    Returns:
        ``heatmaps (sum K_c + 1, Hm, Wm) float32``: the keypoint channels of all classes in order, then ONE
        background channel ``max(1 - max over all keypoint channels, 0)`` (8C + 1 channels for 8 keypoints);
        ``pafs (sum 2 E_c, Hm, Wm) float32``, the classes' PAFs in order (24C channels for 12 edges).
    """
    if len(per_class) == 0:
        raise ValueError("per_class should hold at least one class, got none")
    hm, wm = map_shape(image_hw, cfg.stride)
    classes = []
    for c, item in enumerate(per_class):
        if len(item) != 3:
            raise ValueError(f"per_class[{c}] should be (uv_px, visible, edges), got {len(item)} items")
        classes.append(_check_class(*item, where=f"class {c}: "))
    k0 = np.cumsum([0] + [vis.shape[1] for _, vis, _ in classes])  # (C + 1,) first heatmap channel of each
    e0 = np.cumsum([0] + [len(e) for _, _, e in classes])  # (C + 1,) first edge of each
    heat = np.zeros((k0[-1] + 1, hm, wm), np.float32)
    pafs = np.zeros((2 * e0[-1], hm, wm), np.float32)
    seen = [c for c, (_, vis, _) in enumerate(classes) if np.count_nonzero(vis)]
    once = [c for c in seen if len(classes[c][1]) == 1]
    top = np.zeros(hm * wm, np.float32)  # the maximum over all keypoint channels, of the drawn ones only
    if once:
        _draw_seen_once([classes[c] for c in once], k0[once], 2 * e0[once], heat, pafs, top, cfg)
    for c in seen:
        uv, vis, edges = classes[c]
        if len(vis) > 1:
            heat[k0[c]:k0[c + 1]] = maps = _keypoint_maps(uv, vis, (hm, wm), cfg)
            np.maximum(top, np.maximum.reduce(maps.reshape(len(maps), -1), axis=0), out=top)
            pafs[2 * e0[c]:2 * e0[c + 1]] = _paf_maps(uv, vis, edges, (hm, wm), cfg)
    background = heat[-1].reshape(-1)
    np.subtract(1.0, top, out=background)
    np.maximum(background, 0.0, out=background)
    return heat, pafs


def _draw_seen_once(classes: list[tuple[np.ndarray, np.ndarray, np.ndarray]], first_heatmap: np.ndarray,
                    first_paf: np.ndarray, heat: np.ndarray, pafs: np.ndarray, top: np.ndarray,
                    cfg: LabelConfig) -> None:
    """Draw classes of one instance each into their channels of ``heat (sum K + 1, Hm, Wm)`` and
    ``pafs (sum 2E, Hm, Wm)``, all classes in one pass: the values ``_keypoint_maps`` and ``_paf_maps``
    give each class alone. ``top (Hm Wm,)`` is raised to the blobs' values (the heatmaps' maximum).

    Args:
        classes: checked ``(uv_px (1, K_c, 2), visible (1, K_c), edges (E_c, 2))``.
        first_heatmap, first_paf: ``(C,)`` each class's first channel in ``heat`` and ``pafs``.
    """
    n_kp = np.array([len(vis[0]) for _, vis, _ in classes])
    n_edges = np.array([len(e) for _, _, e in classes])
    uv = np.concatenate([u[0] for u, _, _ in classes])  # (N, 2) every class's keypoints
    visible = np.concatenate([vis[0] for _, vis, _ in classes])  # (N,)
    # Keypoint index within the classes' keypoints, and heatmap channel.
    first_kp = np.cumsum(n_kp) - n_kp  # (C,)
    channel = np.repeat(first_heatmap - first_kp, n_kp) + np.arange(len(uv))  # (N,)
    _draw_blobs(heat, uv[visible], channel[visible], top, cfg)
    edges = np.concatenate([e for _, _, e in classes]) + np.repeat(first_kp, n_edges)[:, None]  # (E, 2)
    edge_in_class = np.arange(len(edges)) - np.repeat(np.cumsum(n_edges) - n_edges, n_edges)  # (E,)
    x_channel = np.repeat(first_paf, n_edges) + 2 * edge_in_class  # (E,)
    _draw_pafs_of_one_instance(pafs, uv, visible, edges, x_channel, np.repeat(np.arange(len(classes)), n_edges),
                               cfg)


def _draw_blobs(heat: np.ndarray, uv_px: np.ndarray, channel: np.ndarray, top: np.ndarray,
                cfg: LabelConfig) -> None:
    """Write the Gaussian blob of each keypoint ``uv_px (V, 2)`` into its own channel ``channel (V,)`` of
    ``heat (C, Hm, Wm)`` (no two in one channel), each over the square of cells it can reach: beyond
    ``sigma * sqrt(2 exp_cut)`` pixels every value is cut to 0, as in ``_keypoint_maps``, whose values
    these are. ``top (Hm Wm,)`` is raised to them cell by cell."""
    c, hm, wm = heat.shape
    if len(uv_px) == 0:
        return
    # In cells, with room for float32 rounding at the cut: [floor(x - reach), floor(x + reach)] holds
    # ceil(2 reach) + 1 cells at most.
    reach = cfg.sigma_px * math.sqrt(2.0 * cfg.exp_cut) / cfg.stride + 0.01
    side = math.ceil(2.0 * reach) + 1
    pw, ph = min(side, wm), min(side, hm)
    pos = to_map_coords(uv_px, cfg.stride)  # (V, 2)
    # Squares shifted inside the map, so that every index is valid; the cells they add are beyond the reach: 0.
    c0 = np.minimum(np.maximum(np.floor(pos[:, 0] - reach), 0), wm - pw).astype(np.intp)  # (V,)
    r0 = np.minimum(np.maximum(np.floor(pos[:, 1] - reach), 0), hm - ph).astype(np.intp)
    cols = c0[:, None] + np.arange(pw)  # (V, pw)
    rows = r0[:, None] + np.arange(ph)  # (V, ph)
    xs, ys = cell_centres_px((hm, wm), cfg.stride)
    inv = 1.0 / (2.0 * cfg.sigma_px**2)
    ex = ((xs[cols] - uv_px[:, 0:1]) ** 2 * inv).astype(np.float32)  # (V, pw), as _keypoint_maps computes it
    ey = ((ys[rows] - uv_px[:, 1:2]) ** 2 * inv).astype(np.float32)  # (V, ph)
    expo = ey[:, :, None] + ex[:, None, :]  # (V, ph, pw)
    keep = expo <= np.float32(cfg.exp_cut)
    np.negative(expo, out=expo)
    np.exp(expo, out=expo)
    expo *= keep
    cell = ((rows * wm)[:, :, None] + cols[:, None, :]).ravel()  # (V ph pw,) within a channel
    values = expo.ravel()
    heat.reshape(c * hm * wm)[np.repeat(channel * (hm * wm), ph * pw) + cell] = values
    np.maximum.at(top, cell, values)


def _draw_pafs_of_one_instance(pafs: np.ndarray, uv_px: np.ndarray, visible: np.ndarray, edges: np.ndarray,
                               x_channel: np.ndarray, owner: np.ndarray, cfg: LabelConfig) -> None:
    """Write the PAFs of classes seen once each into ``pafs (C, Hm, Wm)``, all their segments in one pass: the
    band cells ``_paf_maps`` sets for each class alone (inside the box around all of that class's segments,
    its window), with the same float32 arithmetic.

    Args:
        uv_px: ``(N, 2)``, visible: ``(N,)`` the keypoints of every class.
        edges: ``(E, 2)`` every class's edges, indexing ``uv_px``; x_channel: ``(E,)`` each edge's x channel
            in ``pafs`` (y follows); owner: ``(E,)`` each edge's class, non-decreasing.
    """
    _, hm, wm = pafs.shape
    a, b = edges[:, 0], edges[:, 1]
    pos = to_map_coords(np.where(visible[:, None], uv_px, 0.0), cfg.stride)  # (N, 2)
    d = pos[b] - pos[a]  # (E, 2)
    length = np.hypot(d[:, 0], d[:, 1])  # (E,)
    seg = (visible[a] & visible[b] & (length > _MIN_EDGE_CELLS)).nonzero()[0]  # (P,) the edges that draw
    if len(seg) == 0:
        return
    start, end = pos[a[seg]], pos[b[seg]]  # (P, 2)
    width = cfg.paf_width_cells + _BAND_SLACK_CELLS
    near, far = np.minimum(start, end), np.maximum(start, end)  # (P, 2)
    # Each class's window, as _crop gives it: the cells of all its segments' boxes grown by the width.
    new_class = np.concatenate([[True], owner[seg][1:] != owner[seg][:-1]])  # (P,)
    first = new_class.nonzero()[0]
    run = np.cumsum(new_class) - 1  # (P,) each segment's class among those that draw
    size = np.array([wm, hm])
    box_lo = np.maximum(np.floor(np.minimum.reduceat(near - width, first, axis=0)), 0)  # (C', 2)
    box_hi = np.maximum(np.minimum(np.ceil(np.maximum.reduceat(far + width, first, axis=0)) + 1, size), box_lo)
    # Each segment's own cells: its band's bounding box (the band's corners lie within width * (|ux| + |uy|)
    # of the segment's box; a little more for float32 rounding), inside its class's window.
    unit = d[seg] / length[seg, None]  # (P, 2)
    half = length[seg] / 2
    grow = (width * np.add.reduce(np.abs(unit), axis=1) + 0.01)[:, None]  # (P, 1)
    lo = np.maximum(np.floor(near - grow), box_lo[run]).astype(np.intp)  # (P, 2) as (x, y)
    hi = np.maximum(np.minimum(np.floor(far + grow) + 1, box_hi[run]).astype(np.intp), lo)
    (x0, y0), (w, h) = lo.T, (hi - lo).T  # (P,) each: the first cell and the size of each segment's box
    n_cells = w * h
    cell_seg = np.repeat(np.arange(len(seg)), n_cells)  # (Q,) the segment of each cell, boxes row by row
    local = np.arange(len(cell_seg)) - np.repeat(np.cumsum(n_cells) - n_cells, n_cells)
    di, dj = np.divmod(local, w[cell_seg])
    col, row = x0[cell_seg] + dj, y0[cell_seg] + di  # (Q,) each
    # _paf_maps' arithmetic cell by cell: along the segment from its midpoint, and across it.
    (ux, uy), (sx, sy) = unit.T, start.T  # (P,) each
    ux, uy, cx, cy = ux[cell_seg], uy[cell_seg], col - sx[cell_seg], row - sy[cell_seg]  # (Q,) each, float64
    along = (cy * uy).astype(np.float32) + (cx * ux - half[cell_seg]).astype(np.float32)
    np.abs(along, out=along)
    inside = along <= (half + width).astype(np.float32)[cell_seg]
    across = (cx * uy).astype(np.float32) - (cy * ux).astype(np.float32)
    np.abs(across, out=across)
    inside &= across <= np.float32(width)
    on = inside.nonzero()[0]
    owner_of = cell_seg[on]
    flat = x_channel[seg][owner_of] * (hm * wm) + row[on] * wm + col[on]  # (B,) into each band's x channel
    unit32 = unit.astype(np.float32)
    out = pafs.reshape(-1)
    out[flat] = unit32[owner_of, 0]
    out[flat + hm * wm] = unit32[owner_of, 1]


# --- from poses ---------------------------------------------------------------------------------------------


def _pixel_indices(uv_px: np.ndarray, image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``inside (I, K)``, ``col``, ``row`` (I, K) of the pixel each position falls in (clipped if outside)."""
    h, w = image_hw
    with np.errstate(invalid="ignore"):
        col = np.floor(uv_px[..., 0] + 0.5)
        row = np.floor(uv_px[..., 1] + 0.5)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    col = np.clip(np.nan_to_num(col), 0, w - 1).astype(np.int64)
    row = np.clip(np.nan_to_num(row), 0, h - 1).astype(np.int64)
    return inside, col, row


def keypoint_visibility(
    uv_px: np.ndarray,
    z_mm: np.ndarray,
    image_hw: tuple[int, int],
    *,
    mask_visib: Sequence[np.ndarray] | np.ndarray | None = None,
    depth_mm: np.ndarray | None = None,
    tol_mm: float = LabelConfig.occlusion_tol_mm,
) -> np.ndarray:
    """Which keypoints are visible: ``(I, K) bool``.

    A keypoint is visible when it is in front of the camera (``z > 0``), its pixel ``(round(u), round(v))``
    lies inside the image, and it is not occluded according to the evidence given:

    - ``mask_visib`` only: some pixel of the 3x3 neighbourhood lies in the instance's visible mask
      (keypoints often sit exactly on the silhouette, where the mask may miss them by a pixel);
    - ``depth_mm`` only: the depth image at the pixel is not closer than ``z - tol_mm``; depth 0 (or not
      finite) is unknown and does not count as occlusion;
    - both: visible when either says so, the mask test OR a known depth that is not closer than
      ``z - tol_mm`` (unknown depth is evidence neither way, so the mask decides there).

    A visible mask cannot reveal self-occlusion (a point on the far side projects into the object's own
    mask); the depth test can.

    Args:
        uv_px: ``(I, K, 2)`` projected keypoints (NaN allowed behind the camera).
        z_mm: ``(I, K)`` their camera depth, mm.
        image_hw: ``(H, W)``.
        mask_visib: I masks ``(H, W) bool`` (a list, or an ``(I, H, W)`` array), or None.
        depth_mm: ``(H, W)`` depth image in mm, or None.
    """
    uv_px = np.asarray(uv_px, dtype=np.float64)
    if uv_px.ndim != 3 or uv_px.shape[2] != 2:
        raise ValueError(f"uv_px should be (I, K, 2), got {uv_px.shape}")
    n_inst, k = uv_px.shape[:2]
    z_mm = np.asarray(z_mm, dtype=np.float64)
    if z_mm.shape != (n_inst, k):
        raise ValueError(f"z_mm should be (I, K) = {(n_inst, k)}, got {z_mm.shape}")
    if len(image_hw) != 2:
        raise ValueError(f"image_hw should be (H, W), got {image_hw!r}")
    h, w = int(image_hw[0]), int(image_hw[1])
    inside, col, row = _pixel_indices(uv_px, (h, w))
    with np.errstate(invalid="ignore"):
        visible = inside & (z_mm > 0)

    mask_ok = depth_known_ok = depth_not_occluded = None
    if mask_visib is not None:
        if len(mask_visib) != n_inst:
            raise ValueError(f"mask_visib should hold I = {n_inst} masks, got {len(mask_visib)}")
        masks = np.asarray(np.stack([np.asarray(m) for m in mask_visib]) if n_inst else np.zeros((0, h, w)),
                           dtype=bool)
        if masks.shape != (n_inst, h, w):
            raise ValueError(f"mask_visib should be I masks of (H, W) = {(h, w)}, got {masks.shape[1:]}")
        near = np.arange(-1, 2)
        rows = np.clip(row[..., None, None] + near[:, None], 0, h - 1)  # (I, K, 3, 1)
        cols = np.clip(col[..., None, None] + near[None, :], 0, w - 1)  # (I, K, 1, 3)
        inst = np.arange(n_inst)[:, None, None, None]
        mask_ok = masks[inst, rows, cols].any(axis=(2, 3))  # (I, K)
    if depth_mm is not None:
        depth = np.asarray(depth_mm, dtype=np.float64)
        if depth.shape != (h, w):
            raise ValueError(f"depth_mm should be (H, W) = {(h, w)}, got {depth.shape}")
        d = depth[row, col]  # (I, K)
        known = np.isfinite(d) & (d > 0)
        with np.errstate(invalid="ignore"):
            not_closer = d >= z_mm - tol_mm
        depth_known_ok = known & not_closer
        depth_not_occluded = ~known | not_closer
    if mask_ok is not None and depth_known_ok is not None:
        visible &= mask_ok | depth_known_ok
    elif mask_ok is not None:
        visible &= mask_ok
    elif depth_not_occluded is not None:
        visible &= depth_not_occluded
    return visible


def label_visibility(uv_px: np.ndarray, z_mm: np.ndarray, image_hw: tuple[int, int], cfg: LabelConfig = LabelConfig(),
                     *, mask_visib: Sequence[np.ndarray] | np.ndarray | None = None,
                     depth_mm: np.ndarray | None = None) -> np.ndarray:
    """Which keypoints the labels draw: ``(I, K) bool``. Training (``dataset.PoseDataset``) and
    ``labels_from_poses`` (the authoring app's label preview) both decide with this, so that the preview
    is what the network learns.

    - ``cfg.occluded == "keep"``: every keypoint in front of the camera. One outside the image is drawn
      too: the part of its blob and PAF segments that falls on the image.
    - ``"drop"``: only what the image shows, the keypoints ``keypoint_visibility`` finds visible: in front
      of the camera, inside the image, and not occluded according to ``mask_visib`` and/or ``depth_mm``
      (tolerance ``cfg.occlusion_tol_mm``). One of the two is needed.

    Args:
        uv_px: ``(I, K, 2)`` projected keypoints in the image's pixels (NaN allowed behind the camera).
        z_mm: ``(I, K)`` their camera depth, mm.
        image_hw: ``(H, W)`` of the image the masks and the depth belong to.
        mask_visib, depth_mm: as ``keypoint_visibility`` takes them; used only with ``"drop"``.
    """
    uv_px = np.asarray(uv_px, dtype=np.float64)
    z_mm = np.asarray(z_mm, dtype=np.float64)
    if uv_px.ndim != 3 or uv_px.shape[2] != 2:
        raise ValueError(f"uv_px should be (I, K, 2), got {uv_px.shape}")
    if z_mm.shape != uv_px.shape[:2]:
        raise ValueError(f"z_mm should be (I, K) = {uv_px.shape[:2]}, got {z_mm.shape}")
    with np.errstate(invalid="ignore"):
        visible = np.isfinite(uv_px).all(axis=-1) & (z_mm > 0)
    if cfg.occluded == "drop":
        if mask_visib is None and depth_mm is None:
            raise ValueError("occluded='drop' needs mask_visib or depth_mm to find occluded keypoints")
        visible &= keypoint_visibility(uv_px, z_mm, image_hw, mask_visib=mask_visib, depth_mm=depth_mm,
                                       tol_mm=cfg.occlusion_tol_mm)
    return visible


def labels_from_poses(
    pts_obj_mm: np.ndarray,
    R_cam_obj: np.ndarray,
    t_cam_obj_mm: np.ndarray,
    K: np.ndarray,
    edges: np.ndarray,
    *,
    image_hw: tuple[int, int],
    cfg: LabelConfig = LabelConfig(),
    mask_visib: Sequence[np.ndarray] | np.ndarray | None = None,
    depth_mm: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels of one class's ``I`` instances from their poses.

    The keypoints drawn are those training draws, decided by ``label_visibility``: with
    ``cfg.occluded == "keep"`` all in front of the camera (those outside the image draw the part of their
    blob and PAF segments that falls on it); with ``"drop"`` only those in front, inside the image and not
    occluded according to ``mask_visib`` and/or ``depth_mm``.

    Args:
        pts_obj_mm: ``(K, 3)`` keypoints in the object frame, mm.
        R_cam_obj: ``(I, 3, 3)``; t_cam_obj_mm: ``(I, 3)`` mm; K: ``(3, 3)``.
        edges: ``(E, 2)``.

    Returns:
        ``heatmaps (K+1, Hm, Wm)``, ``pafs (2E, Hm, Wm)`` as ``render_labels``, and ``visible (I, K) bool``.
    """
    R = np.asarray(R_cam_obj, dtype=np.float64)
    if R.ndim != 3:
        raise ValueError(f"R_cam_obj should be (I, 3, 3), got {R.shape}")
    uv, z = project(pts_obj_mm, R, t_cam_obj_mm, K)
    visible = label_visibility(uv, z, image_hw, cfg, mask_visib=mask_visib, depth_mm=depth_mm)
    heat, paf = render_labels(uv, visible, edges, image_hw=image_hw, cfg=cfg)
    return heat, paf, visible
