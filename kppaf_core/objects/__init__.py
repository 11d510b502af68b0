"""Objects: keypoint sets, meshes, symmetries, farthest-point sampling, the quality report and export."""
