"""What runs the network behind ``Predictor``: torch (``TorchNetwork``, a checkpoint's ``OpenPoseNet``) or ONNX
Runtime (``onnx_model.OnnxNetwork``, a file of ``kppaf export-model``). Both take the same input and give the
same maps, so that letterboxing, decoding, PnP and scoring do not know which ran.

``backend(x)``: ``x (B, 3, H, W) float32`` RGB in ``[0, 1]`` (``to_input``) -> ``heatmaps (B, sum K + 1, H/8,
W/8)`` and ``pafs (B, sum 2E, H/8, W/8)`` float32 numpy arrays, the last stage's.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)


LETTERBOX_FILL = 114
"""The grey of the letterbox border around the image in the network input (``Predictor.preprocess``)."""


def to_input(images_rgb: np.ndarray) -> np.ndarray:
    """``(B, H, W, 3) uint8`` -> the network input ``(B, 3, H, W) float32`` in ``[0, 1]``: the one
    normalisation of every backend (the mean and std are inside the network)."""
    return images_rgb.transpose(0, 3, 1, 2).astype(np.float32) / np.float32(255)  # (B, 3, H, W)


def run_info(backend) -> dict:
    """What ran a network, for a results file: ``{"backend": "torch" | "onnxruntime"..., "device", "threads"}``
    (torch's intra-op threads, or ONNX Runtime's): figures are compared between runs of the same
    settings."""
    import torch

    threads = getattr(backend, "threads", None) or torch.get_num_threads()
    return {"backend": backend.kind, "device": str(getattr(backend, "device", "cpu")), "threads": int(threads)}


class TorchNetwork:
    """A torch ``OpenPoseNet`` on ``device``."""

    kind = "torch"

    def __init__(self, model, *, device: str = "cpu"):
        self.model = model.to(device).eval()
        self.device = device

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import torch

        with torch.inference_mode():
            heatmaps, pafs = self.model(torch.from_numpy(x).to(self.device))
            return heatmaps[-1].float().cpu().numpy(), pafs[-1].float().cpu().numpy()


def default_threads() -> int:
    """Intra-op threads for ONNX Runtime: the process's torch thread count when torch is loaded (so one
    ``torch.set_num_threads`` sets both backends), else ``OMP_NUM_THREADS`` when set, else the CPUs."""
    torch = sys.modules.get("torch")
    if torch is not None:
        return int(torch.get_num_threads())
    try:
        return max(1, int(os.environ.get("OMP_NUM_THREADS", "")))
    except ValueError:
        return max(1, os.cpu_count() or 1)


def providers_for(device: str, available: list[str]) -> list[str | tuple[str, dict]]:
    """ONNX Runtime's execution providers for a ``--device``: CPU for ``cpu``; for ``cuda`` / ``cuda:N``
    TensorRT, then CUDA, each where onnxruntime offers it, then CPU. A ValueError when cuda is asked and
    neither is there.

    >>> providers_for("cpu", ["CUDAExecutionProvider", "CPUExecutionProvider"])
    ['CPUExecutionProvider']
    >>> providers_for("cuda:1", ["CUDAExecutionProvider", "CPUExecutionProvider"])
    [('CUDAExecutionProvider', {'device_id': 1}), 'CPUExecutionProvider']
    """
    if device == "cpu":
        return ["CPUExecutionProvider"]
    if device != "cuda" and not (device.startswith("cuda:") and device[5:].isdigit()):
        raise ValueError(f"--device {device!r}: expected cpu, cuda or cuda:N")
    index = int(device[5:]) if ":" in device else 0
    gpu = [(p, {"device_id": index}) for p in ("TensorrtExecutionProvider", "CUDAExecutionProvider")
           if p in available]
    if not gpu:
        raise ValueError(f"--device {device}: this onnxruntime offers no GPU provider (only {', '.join(available)}); "
                         "install onnxruntime-gpu, or use --device cpu")
    return [*gpu, "CPUExecutionProvider"]
