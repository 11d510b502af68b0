"""Which PAF edges a model has learnt: the PAF along each edge's ground-truth segment.

For every ground-truth instance at least ``min_visib`` visible, the network's PAF of each edge is sampled
along the segment between the edge's two projected keypoints, as the grouping samples a candidate pair
(``num_samples`` points, nearest map cell, dotted with the segment's unit direction) and averaged. A
learnt edge scores near 1 (the label's value on its band); an edge the grouping cannot use scores near 0.

The keypoints are those the labels are drawn from: the canonical pose of a symmetric object
(``frame_keypoints``). An edge that a symmetry of the object's *appearance the network cannot resolve* maps
onto itself reversed (a box seen from the front or the back, a can's label) gets both directions in
training and learns their mean, zero: the remedy is to declare that symmetry (``kppaf symmetries``) or to
train on until the network tells the two sides apart. This is what found the sugar box's four dead edges
(README, "Models of four YCB objects").
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from kppaf_core.geometry import apply_affine, px_to_cell
from kppaf_core.inference.grouping import paf_line_samples

DEAD_EDGE = 0.1
"""Median support under which an edge is reported as not learnt (the grouping's default sample threshold
is 0.05; a learnt edge scores 0.2-1)."""


@dataclass
class EdgeSupport:
    """One object's edge support: ``support (N, E)`` for its N scored instances (NaN where an end point is
    outside the map), and the edges as keypoint-index pairs with the keypoints' names."""

    obj_id: int
    edges: np.ndarray  # (E, 2)
    names: Sequence[str]
    support: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (N, E)

    @property
    def median(self) -> np.ndarray:
        """``(E,)`` median support per edge over the instances (NaN without any)."""
        if len(self.support) == 0:
            return np.full(len(self.edges), np.nan)
        with warnings.catch_warnings():  # an edge never scored: NaN, without numpy's warning
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(self.support, axis=0)

    def dead(self, threshold: float = DEAD_EDGE) -> list[int]:
        """Indices of the edges whose median support is under ``threshold``."""
        return [int(e) for e in np.nonzero(self.median < threshold)[0]]

    def to_dict(self) -> dict:
        med = self.median
        return {"obj_id": self.obj_id, "instances": int(len(self.support)),
                "edges": [{"edge": [int(a), int(b)], "names": [self.names[a], self.names[b]],
                           "median_support": None if not np.isfinite(m) else float(m)}
                          for (a, b), m in zip(self.edges, med)],
                "dead": self.dead()}


def segment_support(pafs: np.ndarray, uv_in_px: np.ndarray, edges: np.ndarray, *, stride: int,
                    num_samples: int = 10) -> np.ndarray:
    """``(E,)`` mean PAF along each edge's segment for one instance.

    Args:
        pafs: ``(2E, Hm, Wm)`` one object's PAFs (x then y channel per edge).
        uv_in_px: ``(K, 2)`` the instance's keypoints in network-input pixels.
        edges: ``(E, 2)``.

    Returns NaN for an edge with an end outside the map or of zero length.
    """
    _, hm, wm = pafs.shape
    cells = px_to_cell(np.asarray(uv_in_px, dtype=np.float64), stride)  # (K, 2) x, y
    a, b = cells[edges[:, 0]], cells[edges[:, 1]]  # (E, 2)
    dots, length = paf_line_samples(pafs, a, b, 2 * np.arange(len(edges)), num_samples)
    # The grouping clips samples into the map; an edge with an end point outside it is not scored here.
    ends = np.floor(np.concatenate([a, b]) + 0.5).reshape(2, -1, 2)  # (2, E, 2) nearest cells
    inside = ((ends >= 0) & (ends < [wm, hm])).all(axis=(0, 2))
    return np.where(inside & (length > 1e-9), dots.mean(axis=1), np.nan)


def edge_support(predictor, frames: Sequence, *, min_visib: float = 0.5,
                 batch_size: int = 4) -> dict[int, EdgeSupport]:
    """Edge support of every object of ``predictor`` over the ground truths of ``frames``.

    Instances without a ``visib_fract`` (the original YCB-Video layout) are all scored."""
    from kppaf_core.evaluation.evaluate import prefetched_images
    from kppaf_core.learning.dataset import channel_slices, frame_keypoints

    objects = list(predictor.objects)
    slices = channel_slices(objects)
    stride = predictor.decode_cfg.peaks.stride
    num_samples = predictor.decode_cfg.group.num_samples
    names = [ks.names() for ks in predictor.keypoint_sets]
    rows: list[list[np.ndarray]] = [[] for _ in objects]
    for batch, images in prefetched_images(list(frames), batch_size):
        for frame, (_, pafs, A, _) in zip(batch, predictor.networks(images)):
            for o, spec in enumerate(objects):
                uv, _, gt_ids = frame_keypoints(frame, spec)
                visib = {i.gt_id: i.visib_fract for i in frame.instances if i.obj_id == spec.obj_id}
                for n, gid in enumerate(gt_ids):
                    v = visib.get(gid)
                    if v is not None and v < min_visib:
                        continue
                    rows[o].append(segment_support(pafs[slices[o][1]], apply_affine(A, uv[n]), spec.edges,
                                                   stride=stride, num_samples=num_samples))
    out = {}
    for o, spec in enumerate(objects):
        support = np.array(rows[o]) if rows[o] else np.zeros((0, len(spec.edges)))
        out[spec.obj_id] = EdgeSupport(spec.obj_id, np.asarray(spec.edges), names[o], support)
    return out


def format_edge_support(found: dict[int, EdgeSupport], names: dict[int, str] | None = None) -> str:
    """A Markdown table per object: each edge's median support, the dead ones marked."""
    lines = []
    for oid, es in found.items():
        name = (names or {}).get(oid, f"obj {oid}")
        lines += [f"PAF support along the true edges: {name} ({len(es.support)} instances)", "",
                  "| edge | keypoints | median support |", "|---|---|---:|"]
        for e, ((a, b), m) in enumerate(zip(es.edges, es.median)):
            mark = " (not learnt)" if np.isfinite(m) and m < DEAD_EDGE else ""
            val = "-" if not np.isfinite(m) else f"{m:.2f}"
            lines.append(f"| {e} | {es.names[a]} -> {es.names[b]} | {val}{mark} |")
        dead = es.dead()
        if dead:
            lines.append("")
            lines.append(f"{len(dead)} of {len(es.edges)} edges not learnt (median under {DEAD_EDGE}): the grouping "
                         "cannot join their keypoints. Usually the network cannot tell the object's sides apart "
                         "and a symmetry maps these edges onto themselves reversed: declare it (kppaf symmetries "
                         "MESH --apply SET) or train on.")
        lines.append("")
    return "\n".join(lines)
