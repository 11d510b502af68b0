"""The ONNX export and its ONNX Runtime backend: the same maps and poses as the torch network (real and
synthetic frames), dynamic batch and size, metadata that round-trips, and clear errors for other files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from kppaf_core.cli.demo import demo_model_path
from kppaf_core.config import DecodeConfig
from kppaf_core.inference import onnx_model as om
from kppaf_core.inference.backend import default_threads, providers_for
from kppaf_core.inference.predict import Predictor

YCBV_MODEL = REPO / "keypoint_sets" / "ycbv" / "ycbv4_synth.pt"
REAL_YCBV = REPO.parent / "shared" / "ycbv_real_dev"
ATOL = 1e-4


@pytest.fixture(scope="module")
def box(tmp_path_factory) -> tuple[Path, Path, om.OnnxModelInfo]:
    """The shipped demo box model (two decode scales) and its export."""
    src = demo_model_path("box")
    out, info = om.export_onnx(src, tmp_path_factory.mktemp("onnx") / "box.onnx")
    return src, out, info


@pytest.fixture(scope="module")
def box_frames(tmp_path_factory) -> list:
    """Two 640x480 synthetic frames of the demo box (seed 1000, never seen in training)."""
    from kppaf_core.cli.bench_web import make_bench_dataset
    from kppaf_core.data.bop import BopDataset

    ds = BopDataset(make_bench_dataset(tmp_path_factory.mktemp("box640") / "ds", 2))
    return [f for split in ds.splits() for f in ds.frames(split)]


def assert_same_prediction(a, b) -> None:
    """Two predictions of one image: the same instances, keypoints and poses (to float32 noise)."""
    assert len(a.instances) == len(b.instances)
    for x, y in zip(a.instances, b.instances):
        assert x.obj_id == y.obj_id and x.has_pose == y.has_pose
        np.testing.assert_allclose(x.uv_px, y.uv_px, atol=1e-3)
        np.testing.assert_array_equal(x.inliers, y.inliers)
        if x.has_pose:
            np.testing.assert_allclose(x.R_cam_obj, y.R_cam_obj, atol=1e-5)
            # Relative too: float32 noise in the keypoints moves a far pose's depth by more (the ycbv model
            # poses a false gelatin box at 2.8 m, 0.01 mm apart).
            np.testing.assert_allclose(x.t_cam_obj_mm, y.t_cam_obj_mm, rtol=1e-5, atol=1e-3)


def assert_same_maps(torch_pred: Predictor, onnx_pred: Predictor, rgb: np.ndarray) -> None:
    ht, pt, At, _ = torch_pred.network(rgb)
    ho, po, Ao, _ = onnx_pred.network(rgb)
    assert ht.shape == ho.shape and pt.shape == po.shape
    np.testing.assert_allclose(ho, ht, rtol=0, atol=ATOL)
    np.testing.assert_allclose(po, pt, rtol=0, atol=ATOL)
    np.testing.assert_array_equal(Ao, At)


def test_onnx_maps_and_poses_equal_torch_on_synthetic_frames(box, box_frames):
    src, out, _ = box
    torch_pred, onnx_pred = Predictor.from_checkpoint(src), Predictor.load(out)
    assert onnx_pred.backend.kind == "onnx" and onnx_pred.decode_cfg.scales == (1.0, 1.5)  # both scales run
    posed = 0
    for frame in box_frames:
        rgb = frame.load_rgb()
        assert_same_maps(torch_pred, onnx_pred, rgb)
        a, b = torch_pred(rgb, frame.K), onnx_pred(rgb, frame.K)
        assert_same_prediction(a, b)
        posed += sum(i.has_pose for i in a.instances)
    assert posed > 0  # the comparison covers poses, not only empty results


@pytest.mark.skipif(not REAL_YCBV.is_dir(), reason=f"{REAL_YCBV} is absent")
def test_onnx_maps_and_poses_equal_torch_on_real_frames(tmp_path):
    from kppaf_core.data.layout import open_dataset

    out, info = om.export_onnx(YCBV_MODEL, tmp_path / "ycbv4.onnx")
    assert info.obj_ids == (1, 3, 8, 9) and info.dynamic_hw  # Lite0's SAME padding runs at any multiple of 8
    torch_pred, onnx_pred = Predictor.from_checkpoint(YCBV_MODEL), Predictor.from_onnx(out)
    ds = open_dataset(REAL_YCBV)
    frames = list(ds.frames(ds.default_split))[:2]
    assert frames
    for frame in frames:
        rgb = frame.load_rgb()
        assert_same_maps(torch_pred, onnx_pred, rgb)
        assert_same_prediction(torch_pred(rgb, frame.K), onnx_pred(rgb, frame.K))


def test_the_metadata_round_trips(box):
    src, out, info = box
    from kppaf_core.learning import checkpoint as ckpt
    from kppaf_core.learning.model import OpenPoseNet

    c = ckpt.load(src)
    net = om.OnnxNetwork(out, threads=1)
    read = net.info
    assert read == info
    assert read.keypoint_sets == c.keypoint_sets and read.obj_ids == tuple(c.config.obj_ids)
    assert read.decode == c.config.decode and read.input_hw == tuple(c.config.data.input_hw)
    assert read.stride == 8 and read.dynamic_hw
    model = OpenPoseNet(c.config.model)
    assert read.normalisation["inside_graph"]["mean"] == pytest.approx(model.mean.flatten().tolist())
    assert read.normalisation["inside_graph"]["std"] == pytest.approx(model.std.flatten().tolist())
    assert read.normalisation["letterbox_fill"] == 114 and read.normalisation["scale"] == pytest.approx(1 / 255)
    assert read.source["checkpoint"] == "box.pt" and read.source["step"] == c.step
    assert om.parse_metadata(om.metadata_text(read), "x") == read
    # The file alone predicts: the predictor's objects are the checkpoint's.
    a, b = Predictor.from_checkpoint(src), Predictor.from_onnx(out)
    assert b.input_hw == a.input_hw and b.decode_cfg == a.decode_cfg
    for x, y in zip(a.objects, b.objects):
        assert x.obj_id == y.obj_id
        np.testing.assert_array_equal(x.xyz_mm, y.xyz_mm)
        np.testing.assert_array_equal(x.edges, y.edges)


def test_a_batch_of_two_equals_two_single_runs_and_other_sizes_run(box):
    src, out, _ = box
    net = om.OnnxNetwork(out, threads=1)
    torch_net = Predictor.from_checkpoint(src).backend
    x = np.random.default_rng(1).random((2, 3, 240, 320), dtype=np.float32)
    hb, pb = net(x)
    assert hb.shape == (2, 9, 30, 40) and pb.shape == (2, 24, 30, 40)
    for i in range(2):
        h1, p1 = net(x[i : i + 1])
        np.testing.assert_allclose(hb[i : i + 1], h1, rtol=0, atol=1e-5)
        np.testing.assert_allclose(pb[i : i + 1], p1, rtol=0, atol=1e-5)
    ht, pt = torch_net(x)
    np.testing.assert_allclose(hb, ht, rtol=0, atol=ATOL)
    np.testing.assert_allclose(pb, pt, rtol=0, atol=ATOL)
    y = np.random.default_rng(2).random((1, 3, 136, 200), dtype=np.float32)  # 17 x 25 cells
    for got, want in zip(net(y), torch_net(y)):
        assert got.shape[2:] == (17, 25)
        np.testing.assert_allclose(got, want, rtol=0, atol=ATOL)
    with pytest.raises(ValueError, match="multiple of 8"):
        net(np.zeros((1, 3, 100, 100), np.float32))


def test_a_static_graph_says_which_size_it_takes(box):
    _, _, info = box
    static = dataclasses.replace(info, dynamic_hw=False)
    static.check_input_hw((240, 320), "m.onnx")
    with pytest.raises(ValueError, match=r"m.onnx: exported for the input 240x320 only .* asked for 360x480"):
        static.check_input_hw((360, 480), "m.onnx")
    raw = json.loads(om.metadata_text(info))
    raw["dynamic"]["hw"] = False
    assert not om.parse_metadata(json.dumps(raw), "m.onnx").dynamic_hw


def _write_with_metadata(src: Path, dst: Path, text: str | None) -> Path:
    import onnx

    proto = onnx.load(str(src))
    del proto.metadata_props[:]
    if text is not None:
        entry = proto.metadata_props.add()
        entry.key, entry.value = om.METADATA_KEY, text
    onnx.save(proto, str(dst))
    return dst


def test_corrupt_and_foreign_files_are_clear_errors(box, tmp_path):
    _, out, info = box
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model\x00\x01" * 50)
    with pytest.raises(ValueError, match=r"garbage.onnx: not a readable ONNX model"):
        Predictor.load(garbage)
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(out.read_bytes()[: 5000])
    with pytest.raises(ValueError, match=r"cut.onnx: not a readable ONNX model"):
        Predictor.load(cut)
    with pytest.raises(ValueError, match=r"foreign.onnx: an ONNX model without kppaf metadata"):
        Predictor.load(_write_with_metadata(out, tmp_path / "foreign.onnx", None))
    raw = json.loads(om.metadata_text(info))
    raw["keypoint_sets"][0] = raw["keypoint_sets"][0].replace('"name"', '"name" ', 1)
    with pytest.raises(ValueError, match=r"tampered.onnx: keypoint_sets\[0\] does not match its sha256"):
        Predictor.load(_write_with_metadata(out, tmp_path / "tampered.onnx", json.dumps(raw)))
    raw = json.loads(om.metadata_text(info))
    raw["format_version"] = 99
    with pytest.raises(ValueError, match=r"newer.onnx: kppaf ONNX format version 99"):
        Predictor.load(_write_with_metadata(out, tmp_path / "newer.onnx", json.dumps(raw)))
    with pytest.raises(FileNotFoundError, match="absent.onnx"):
        Predictor.load(tmp_path / "absent.onnx")


def test_a_static_export_refuses_the_scales_it_cannot_run(box, tmp_path):
    _, out, info = box
    raw = json.loads(om.metadata_text(info))
    raw["dynamic"]["hw"] = False
    static = _write_with_metadata(out, tmp_path / "static.onnx", json.dumps(raw))
    with pytest.raises(ValueError, match=r"static.onnx \(decode scale 1.5\): exported for the input 240x320 only"):
        Predictor.from_onnx(static)
    assert Predictor.from_onnx(static, decode_cfg=DecodeConfig()).decode_cfg.scales == (1.0,)


def test_threads_follow_torch_or_the_argument(box):
    import torch

    _, out, _ = box
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        assert default_threads() == 1 and om.OnnxNetwork(out).threads == 1
    finally:
        torch.set_num_threads(before)
    assert om.OnnxNetwork(out, threads=2).threads == 2
    with pytest.raises(ValueError, match="threads 0"):
        om.OnnxNetwork(out, threads=0)


def test_cuda_without_a_gpu_provider_is_a_clear_error():
    with pytest.raises(ValueError, match="--device cuda: this onnxruntime offers no GPU provider"):
        providers_for("cuda", ["CPUExecutionProvider"])
    assert providers_for("cuda", ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]) == [
        ("TensorrtExecutionProvider", {"device_id": 0}), ("CUDAExecutionProvider", {"device_id": 0}),
        "CPUExecutionProvider"]
    with pytest.raises(ValueError, match="expected cpu, cuda or cuda:N"):
        providers_for("gpu", ["CPUExecutionProvider"])


def test_export_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        om.export_onnx(tmp_path / "missing.pt", tmp_path / "m.onnx")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(ValueError, match="text.pt: not a readable kppaf checkpoint"):
        om.export_onnx(tmp_path / "text.pt", tmp_path / "m.onnx")
    with pytest.raises(FileNotFoundError, match=r"m.onnx: cannot be written: .*text.pt is not a folder"):
        om.export_onnx(demo_model_path("box"), tmp_path / "text.pt" / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()


@pytest.mark.slow
def test_the_dynamo_exporter_gives_the_same_maps(box, box_frames, tmp_path):
    src, _, _ = box
    out, info = om.export_onnx(src, tmp_path / "dynamo.onnx", exporter="dynamo")
    assert info.dynamic_hw and info.source["exporter"] == "dynamo"
    assert_same_maps(Predictor.from_checkpoint(src), Predictor.from_onnx(out), box_frames[0].load_rgb())
