"""Evaluation: pose-error metrics, VSD, scoring frames against ground truth, and overlay drawing."""
