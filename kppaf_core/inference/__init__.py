"""Inference: heatmap peaks, PAF grouping, PnP-RANSAC, and ``predict`` composing them behind the network."""
