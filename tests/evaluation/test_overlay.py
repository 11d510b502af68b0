"""Tests for kppaf_core/evaluation/overlay.py: the heatmap lands where the network's grid puts it."""

from __future__ import annotations

import numpy as np
import pytest

from kppaf_core.evaluation.overlay import heatmap_overlay, prediction_overlay
from kppaf_core.geometry import cell_centre_px


def _blend_weight(heatmaps: np.ndarray, hw: tuple[int, int], stride: int) -> np.ndarray:
    """``(H, W)`` the overlay's blend weight per image pixel: black and white images differ by 255 (1 - w)."""
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # the image is the network input
    black = heatmap_overlay(np.zeros((*hw, 3), np.uint8), heatmaps, A, stride=stride, alpha=1.0)
    white = heatmap_overlay(np.full((*hw, 3), 255, np.uint8), heatmaps, A, stride=stride, alpha=1.0)
    return 1.0 - (white.astype(float) - black.astype(float)).mean(axis=2) / 255.0


@pytest.mark.parametrize("stride", [4, 8, 16])
def test_a_hot_cell_is_drawn_at_its_cell_centre_for_the_networks_stride(stride):
    heatmaps = np.zeros((2, 6, 8), np.float32)  # one keypoint channel + background
    heatmaps[0, 2, 3] = 1.0  # cell (j=3, i=2)
    w = _blend_weight(heatmaps, (6 * stride, 8 * stride), stride)
    y, x = np.unravel_index(np.argmax(w), w.shape)
    centre = cell_centre_px(np.array([3.0, 2.0]), stride)
    assert abs(x - centre[0]) <= 0.5 and abs(y - centre[1]) <= 0.5
    assert w.max() > 0.5 and w[w > 0].size <= (2 * stride + 1) ** 2  # a blob of about one cell, not a smear


def test_heatmaps_without_the_stride_are_refused():
    rgb = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="stride"):
        prediction_overlay(rgb, np.eye(3), [], [], heatmaps=np.zeros((2, 6, 8), np.float32),
                           A_in_img=np.array([[1.0, 0, 0], [0, 1.0, 0]]))
