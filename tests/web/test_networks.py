"""The inspection page's networks (``web/networks.py``): an exported ``.onnx`` model loads as its checkpoint
does, with the same names and the same maps."""

from __future__ import annotations

import numpy as np

from kppaf_core.cli.demo import demo_model_path
from kppaf_core.inference.onnx_model import export_onnx
from kppaf_web.networks import load_net


def test_an_onnx_model_loads_as_its_checkpoint(tmp_path):
    src = demo_model_path("box")
    out, _ = export_onnx(src, tmp_path / "box.onnx")
    pt, ox = load_net(src, "cpu"), load_net(out, "cpu")
    assert ox.name == "box.onnx" and ox.predictor.backend.kind == "onnx"
    assert ox.object_names == pt.object_names and ox.keypoint_names == pt.keypoint_names
    assert ox.trained_on == pt.trained_on and ox.slices == pt.slices
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for a, b in zip(pt.predictor.network(rgb)[:3], ox.predictor.network(rgb)[:3]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)
