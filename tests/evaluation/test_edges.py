"""kppaf eval --edges: the PAF along each edge's true segment tells which edges a network has learnt."""

from __future__ import annotations

import numpy as np

from kppaf_core.config import LabelConfig
from kppaf_core.evaluation.edges import EdgeSupport, format_edge_support, segment_support
from kppaf_core.learning.labels import render_labels

HW = (240, 320)
# A box's eight corners, seen a little from above: two rings joined by verticals (the paper's graph).
UV = np.array([[100, 60], [180, 55], [200, 110], [120, 115], [105, 150], [185, 145], [205, 200], [125, 205.0]])
EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


def _pafs(uv: np.ndarray) -> np.ndarray:
    _, pafs = render_labels(uv[None], np.ones((1, len(uv)), bool), EDGES, image_hw=HW, cfg=LabelConfig())
    return pafs


def test_the_labels_support_every_edge_fully_and_a_reversed_field_negatively():
    pafs = _pafs(UV)
    np.testing.assert_allclose(segment_support(pafs, UV, EDGES, stride=8), 1.0, atol=1e-6)
    flipped = pafs.copy()
    flipped[6:8] *= -1  # edge 3's x and y
    flipped[10:12] = 0  # edge 5
    s = segment_support(flipped, UV, EDGES, stride=8)
    np.testing.assert_allclose(s, [1, 1, 1, -1, 1, 0, 1, 1, 1, 1, 1, 1], atol=1e-6)
    # An edge with an end off the map is not scored.
    off = UV.copy()
    off[0] = [-40, 60]
    s = segment_support(_pafs(off), off, EDGES, stride=8)
    assert np.isnan(s[[0, 3, 8]]).all() and np.isfinite(np.delete(s, [0, 3, 8])).all()


def test_a_network_that_cannot_tell_two_sides_apart_loses_exactly_the_edges_the_swap_reverses():
    """The mean of the labels of a view and of the same view with the keypoints of a symmetry swapped (what a
    network learns when it cannot tell which is which) keeps the PAF of every edge but those the swap maps
    onto themselves reversed: those average to zero, and only those are reported as not learnt."""
    perm = np.array([1, 0, 3, 2, 5, 4, 7, 6])  # a half turn that swaps 0-1, 2-3, ...: edges 0, 2, 4, 6 reverse
    reversed_edges = [e for e, (a, b) in enumerate(EDGES) if perm[a] == b and perm[b] == a]
    assert reversed_edges == [0, 2, 4, 6]
    mean = 0.5 * (_pafs(UV) + _pafs(UV[perm]))
    s = segment_support(mean, UV, EDGES, stride=8)
    es = EdgeSupport(1, EDGES, [f"kp{i}" for i in range(8)], s[None])
    assert es.dead() == reversed_edges
    np.testing.assert_allclose(s[reversed_edges], 0.0, atol=1e-6)
    assert np.all(np.delete(s, reversed_edges) > 0.2)
    text = format_edge_support({1: es}, {1: "box"})
    assert "| 0 | kp0 -> kp1 | 0.00 (not learnt) |" in text and "| 1 | kp1 -> kp2 |" in text
    assert "4 of 12 edges not learnt" in text and "kppaf symmetries" in text
    assert es.to_dict()["dead"] == reversed_edges
