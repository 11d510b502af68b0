"""The network as an ONNX file that predicts on its own: export from a checkpoint, and its metadata.

The graph is the network only: ``image (B, 3, H, W) float32`` RGB in ``[0, 1]`` (the letterboxed uint8
image / 255, as ``Predictor.preprocess`` feeds it; the ImageNet or Lite0 mean and std are applied inside the
graph, as inside the torch network) -> ``heatmaps (B, sum K + 1, H/8, W/8)`` and ``pafs (B, sum 2E, H/8,
W/8)`` of the last stage. Everything else a prediction needs is one JSON text under the key ``kppaf`` of the
model's ``metadata_props``: the keypoint sets (the JSON texts a checkpoint stores, with their sha256), the
obj_ids in channel order, the decoder config, the input size, the normalisation, the stride, and whether the
input's height and width may change (checked at export by running the file at a second size).

The file is read back by ONNX Runtime alone (``read_info`` takes a session's metadata): running an exported
model needs neither torch nor the ``onnx`` package.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from kppaf_core.atomic import atomic_open
from kppaf_core.config import MAX_CLASSES, MAX_INPUT_SIDE, STRIDE, DecodeConfig, from_dict, to_dict
from kppaf_core.inference.backend import LETTERBOX_FILL, default_threads, providers_for
from kppaf_core.objects import keypoint_set as kps

log = logging.getLogger(__name__)

FORMAT = "kppaf-onnx"
FORMAT_VERSION = 1
METADATA_KEY = "kppaf"
INPUT_NAME = "image"
OUTPUT_NAMES = ("heatmaps", "pafs")
OPSET = 17


@dataclass(frozen=True)
class OnnxModelInfo:
    """What an exported file says about itself (its ``kppaf`` metadata), checked.

    Attributes:
        keypoint_sets: one per object, in channel order (as the checkpoint stored them).
        obj_ids: the objects' ids, in channel order.
        decode: the decoder config the model predicts with (the checkpoint's).
        input_hw: the network input's ``(H, W)`` at scale 1 (``data.input_hw``).
        stride: input pixels per map cell (8).
        dynamic_hw: whether the graph runs at other input sizes (multiples of ``stride``); False: only at
            ``input_hw``.
        normalisation: how the input is made (``scale``, ``letterbox_fill``, the mean and std the graph applies).
        source: where it came from (checkpoint file name, step, epoch, training dataset and split, the model
            config), for information.
    """

    keypoint_sets: tuple[kps.KeypointSet, ...]
    obj_ids: tuple[int, ...]
    decode: DecodeConfig
    input_hw: tuple[int, int]
    stride: int
    dynamic_hw: bool
    normalisation: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    def check_input_hw(self, hw: tuple[int, int], where: str) -> None:
        """A ValueError naming the file when the graph cannot run at ``hw``."""
        if tuple(hw) != tuple(self.input_hw) and not self.dynamic_hw:
            raise ValueError(f"{where}: exported for the input {self.input_hw[0]}x{self.input_hw[1]} only (its "
                             f"network did not run at another size when exported), asked for {hw[0]}x{hw[1]}; "
                             f"use decode scales (1.0,) or export again")
        if any(n <= 0 or n % self.stride for n in hw):
            raise ValueError(f"{where}: input {hw[0]}x{hw[1]} should be a positive multiple of {self.stride}")


def metadata_text(info: OnnxModelInfo) -> str:
    """The ``kppaf`` metadata JSON of ``info``."""
    sets = [kps.dumps(ks) for ks in info.keypoint_sets]
    return json.dumps({
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "keypoint_sets": sets,
        "keypoint_set_sha256": [hashlib.sha256(s.encode()).hexdigest() for s in sets],
        "obj_ids": list(info.obj_ids),
        "decode": to_dict(info.decode),
        "input_hw": list(info.input_hw),
        "stride": info.stride,
        "dynamic": {"batch": True, "hw": info.dynamic_hw, "hw_multiple_of": info.stride},
        "normalisation": info.normalisation,
        "inputs": {INPUT_NAME: "(B, 3, H, W) float32 RGB in [0, 1], letterboxed"},
        "outputs": {"heatmaps": "(B, sum K + 1, H/stride, W/stride) float32, background last",
                    "pafs": "(B, sum 2E, H/stride, W/stride) float32"},
        "source": info.source,
    }, allow_nan=False)


def parse_metadata(text: str | None, where: str) -> OnnxModelInfo:
    """The ``kppaf`` metadata JSON -> ``OnnxModelInfo``; a ValueError naming ``where`` for anything amiss."""
    if text is None:
        raise ValueError(f"{where}: an ONNX model without kppaf metadata (not written by kppaf export-model)")
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{where}: its kppaf metadata is not JSON ({err})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{where}: its kppaf metadata is not of the format {FORMAT!r}")
    if raw.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{where}: kppaf ONNX format version {raw.get('format_version')!r}; this kppaf reads "
                         f"version {FORMAT_VERSION}: export the model again")
    try:
        texts, digests = list(raw["keypoint_sets"]), list(raw["keypoint_set_sha256"])
        obj_ids = tuple(int(o) for o in raw["obj_ids"])
        input_hw = tuple(int(n) for n in raw["input_hw"])
        stride = int(raw["stride"])
        dynamic_hw = bool(raw["dynamic"]["hw"])
        decode_raw = raw["decode"]
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{where}: its kppaf metadata lacks or mangles a field ({type(err).__name__}: {err})"
                         ) from None
    if len(texts) != len(digests) or len(texts) != len(obj_ids) or not texts:
        raise ValueError(f"{where}: {len(texts)} keypoint sets, {len(digests)} digests and {len(obj_ids)} obj_ids "
                         "in its metadata: they should be as many, at least one")
    # The limits a checkpoint's config has (config.py), so that a file cannot ask for more memory than a .pt.
    if stride != STRIDE:
        raise ValueError(f"{where}: stride {stride}: kppaf networks have stride {STRIDE}")
    if len(input_hw) != 2 or any(n <= 0 or n % stride or n > MAX_INPUT_SIDE for n in input_hw):
        raise ValueError(f"{where}: input_hw {list(input_hw)}: expected (H, W), multiples of the stride {stride} "
                         f"up to {MAX_INPUT_SIDE}")
    if len(obj_ids) > MAX_CLASSES:
        raise ValueError(f"{where}: {len(obj_ids)} obj_ids: at most {MAX_CLASSES} objects in one network")
    sets = []
    for i, (t, d) in enumerate(zip(texts, digests)):
        if not isinstance(t, str) or hashlib.sha256(t.encode()).hexdigest() != d:
            raise ValueError(f"{where}: keypoint_sets[{i}] does not match its sha256: the file is corrupt")
        sets.append(kps.loads(t, f"{where}:keypoint_sets[{i}]"))
    try:
        decode = from_dict(DecodeConfig, decode_raw)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{where}: decode: {err}") from None
    return OnnxModelInfo(tuple(sets), obj_ids, decode, input_hw, stride, dynamic_hw,
                         dict(raw.get("normalisation") or {}), dict(raw.get("source") or {}))


def read_info(session, where: str) -> OnnxModelInfo:
    """The checked metadata of an ONNX Runtime session's model."""
    try:
        text = session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)
    except (UnicodeDecodeError, RuntimeError) as err:  # a damaged file: its metadata is not even text
        raise ValueError(f"{where}: not a readable kppaf ONNX model: its metadata cannot be read ({err}); the "
                         "file is damaged: export it again") from None
    return parse_metadata(text, where)


def check_outputs(info: OnnxModelInfo, heatmaps: np.ndarray, pafs: np.ndarray, hw: tuple[int, int],
                  where: str) -> None:
    """A ValueError naming ``where`` unless the maps are what ``info`` says for a batch-1 input of ``hw``:
    ``heatmaps (1, sum K + 1, H/stride, W/stride)``, ``pafs (1, sum 2E, ...)`` float32, finite."""
    map_hw = (hw[0] // info.stride, hw[1] // info.stride)
    K = sum(len(ks.keypoints) for ks in info.keypoint_sets)
    E = sum(len(ks.edges) for ks in info.keypoint_sets)
    for name, got, want in (("heatmaps", heatmaps, (1, K + 1, *map_hw)), ("pafs", pafs, (1, 2 * E, *map_hw))):
        shape = tuple(getattr(got, "shape", ()))
        if shape != want:
            raise ValueError(f"{where}: its graph gives {name} of shape {list(shape)} for an input of "
                             f"{hw[0]}x{hw[1]}; its metadata ({len(info.keypoint_sets)} keypoint sets, "
                             f"input_hw {list(info.input_hw)}) says {list(want)}: the graph and the metadata "
                             "disagree (export the model again)")
        if got.dtype != np.float32:
            raise ValueError(f"{where}: its graph gives {name} of {got.dtype}, expected float32")


def _last_stage(model):
    """The network with its last stage's maps as the only outputs."""
    import torch

    class LastStage(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x):
            heatmaps, pafs = self.net(x)
            return heatmaps[-1], pafs[-1]  # (B, sum K + 1, H/8, W/8), (B, sum 2E, H/8, W/8)

    return LastStage(model).eval()


Exporter = Literal["torchscript", "dynamo"]


def _export_bytes(net, example, *, dynamic_hw: bool, exporter: Exporter) -> bytes:
    """The ONNX bytes of ``net`` (dynamic batch; dynamic H and W when asked)."""
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings():
        # The TorchScript exporter is deprecated in favour of dynamo; the tracer's warning is about the
        # network's input check, which the graph drops (the backend checks the input instead).
        warnings.simplefilter("ignore")
        if exporter == "dynamo":
            batch = torch.export.Dim("batch", min=1, max=4096)
            dims: dict[int, Any] = {0: batch}
            if dynamic_hw:
                dims[2] = 8 * torch.export.Dim("h8", min=1, max=1024)
                dims[3] = 8 * torch.export.Dim("w8", min=1, max=1024)
            said = io.StringIO()
            with contextlib.redirect_stdout(said):  # its progress lines: the library logs, never prints
                program = torch.onnx.export(net, (example,), dynamo=True, input_names=[INPUT_NAME],
                                            output_names=list(OUTPUT_NAMES), dynamic_shapes={"x": dims},
                                            opset_version=18, verbose=False)
            log.debug("torch.onnx (dynamo): %s", said.getvalue())
            program.save(buf)
        else:
            axes = {0: "batch", 2: "height", 3: "width"} if dynamic_hw else {0: "batch"}
            out_axes = {0: "batch", 2: "map_height", 3: "map_width"} if dynamic_hw else {0: "batch"}
            torch.onnx.export(net, (example,), buf, dynamo=False, input_names=[INPUT_NAME],
                              output_names=list(OUTPUT_NAMES), opset_version=OPSET,
                              dynamic_axes={INPUT_NAME: axes, **{n: out_axes for n in OUTPUT_NAMES}})
    return buf.getvalue()


def _max_diff(net, session, hw: tuple[int, int], batch: int) -> float:
    """Largest |ONNX - torch| over both maps on a random input of ``batch`` x ``hw``, relative to the maps'
    scale when that is above 1."""
    import torch

    x = np.random.default_rng(0).random((batch, 3, *hw), dtype=np.float32)
    with torch.inference_mode():
        ref = [t.numpy() for t in net(torch.from_numpy(x))]
    got = session.run(list(OUTPUT_NAMES), {INPUT_NAME: x})
    return max(float(np.abs(g - r).max() / max(1.0, np.abs(r).max())) for g, r in zip(got, ref))


def export_onnx(checkpoint: Path | str, out: Path | str, *, exporter: Exporter = "torchscript",
                tolerance: float = 1e-4) -> tuple[Path, OnnxModelInfo]:
    """Write a checkpoint's network as an ONNX file that predicts on its own (see the module doc).

    The exported graph is run with ONNX Runtime against the torch network at the input size, and, with
    batch 2, at another size (3 and 5 cells more): when the second run fails or differs by more than
    ``tolerance`` (absolute, relative above 1), the graph is exported again for the input size only, and
    its metadata says so.

    Args:
        checkpoint: run folder or checkpoint file.
        out: the ``.onnx`` file, written atomically.
        exporter: torch's TorchScript-based exporter (fast) or its dynamo exporter (needs onnxscript).

    Returns:
        The path written and its metadata.
    """
    import onnx
    import onnxruntime as ort

    from kppaf_core import __version__
    from kppaf_core.learning import checkpoint as ckpt
    from kppaf_core.learning.model import OpenPoseNet

    if exporter not in ("torchscript", "dynamo"):
        raise ValueError(f"exporter {exporter!r}: expected torchscript or dynamo")
    out = Path(out)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out}: cannot be written: {out.parent} is not a folder")
    if out.is_dir():
        raise IsADirectoryError(f"{out}: cannot be written: a folder of that name is there")
    c = ckpt.load(checkpoint)
    model = OpenPoseNet(c.config.model)
    ckpt.load_weights(model, c)
    net = _last_stage(model)
    # The input it predicts at: the decoder's (native-crop models: the whole frame), else the training input.
    input_hw = tuple(c.config.decode.input_hw or c.config.data.input_hw)
    other_hw = (input_hw[0] + 3 * STRIDE, input_hw[1] + 5 * STRIDE)  # odd cell counts: a hard case
    example = _example_input(input_hw)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.log_severity_level = 3

    def session(data: bytes):
        return ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])

    data = _export_bytes(net, example, dynamic_hw=True, exporter=exporter)
    sess = session(data)
    diff = _max_diff(net, sess, input_hw, 1)
    if diff > tolerance:
        raise ValueError(f"{c.path}: the exported network differs from the torch one by {diff:.2g} (> {tolerance:g}) "
                         f"at its input size {input_hw[0]}x{input_hw[1]}: try --exporter "
                         f"{'dynamo' if exporter == 'torchscript' else 'torchscript'}")
    try:
        diff_other = _max_diff(net, sess, other_hw, 2)
    except Exception as err:  # noqa: BLE001 - ONNX Runtime's errors have no common base; any means static
        log.info("%s: the dynamic-size graph fails at %s (%s)", c.path, other_hw, err)
        diff_other = float("inf")
    dynamic_hw = diff_other <= tolerance
    if not dynamic_hw:
        log.warning("%s: the exported network does not run at input sizes other than %dx%d (diff %.2g at %dx%d): "
                    "exported for %dx%d only", c.path, *input_hw, diff_other, *other_hw, *input_hw)
        data = _export_bytes(net, example, dynamic_hw=False, exporter=exporter)
        sess = session(data)
        diff_other = _max_diff(net, sess, input_hw, 2)
        if diff_other > tolerance:
            raise ValueError(f"{c.path}: the exported network differs from the torch one by {diff_other:.2g} at "
                             f"batch 2")
    cfg = c.config
    info = OnnxModelInfo(
        keypoint_sets=tuple(c.keypoint_sets), obj_ids=tuple(int(o) for o in cfg.obj_ids), decode=cfg.decode,
        input_hw=input_hw, stride=STRIDE, dynamic_hw=dynamic_hw,
        normalisation={"input": "letterboxed uint8 RGB / 255", "scale": 1 / 255, "letterbox_fill": LETTERBOX_FILL,
                       "inside_graph": {"mean": [float(v) for v in model.mean.flatten()],
                                        "std": [float(v) for v in model.std.flatten()]}},
        source={"checkpoint": c.path.name, "step": c.step, "epoch": c.epoch,
                "dataset": str(cfg.dataset) if getattr(cfg, "dataset", None) else None,
                "train_split": str(cfg.train_split) if getattr(cfg, "train_split", None) else None,
                "model": to_dict(cfg.model), "exporter": exporter, "kppaf_version": __version__,
                "checked": {"hw": [list(input_hw)] + ([list(other_hw)] if dynamic_hw else []),
                            "max_abs_diff": max(diff, diff_other)}})
    proto = onnx.load_from_string(data)
    del proto.metadata_props[:]
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, metadata_text(info)
    proto.producer_name, proto.doc_string = "kppaf", f"kppaf network of obj_ids {list(info.obj_ids)}"
    try:
        with atomic_open(out, "wb") as f:
            f.write(proto.SerializeToString())
    except OSError as err:
        raise OSError(f"{out}: cannot be written ({err.strerror or err})") from None
    return out, info


def _example_input(hw: tuple[int, int]):
    """An example input ``(1, 3, H, W)`` for tracing."""
    import torch

    return torch.rand(1, 3, *hw, generator=torch.Generator().manual_seed(0))


class OnnxNetwork:
    """An exported ``.onnx`` file run by ONNX Runtime; ``info`` is its checked metadata.

    Args:
        path: the ``.onnx`` file.
        device: ``cpu`` (CPUExecutionProvider), ``cuda`` or ``cuda:N`` (TensorRT / CUDA providers first).
        threads: intra-op threads (default ``default_threads()``).
    """

    kind = "onnx"

    def __init__(self, path: Path | str, *, device: str = "cpu", threads: int | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no ONNX model here")
        if threads is not None and threads < 1:
            raise ValueError(f"threads {threads}: expected at least 1")
        self.threads = threads or default_threads()
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.log_severity_level = 3  # ONNX Runtime's own warnings would go to stderr unasked
        providers = providers_for(device, ort.get_available_providers())
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=providers)
        except Exception as err:  # noqa: BLE001 - onnxruntime's errors share no public base class
            first = (str(err).strip().splitlines() or [type(err).__name__])[0][:300]
            raise ValueError(f"{self.path}: not a readable ONNX model ({first})") from None
        self.info = read_info(self.session, str(self.path))
        names_in = [i.name for i in self.session.get_inputs()]
        names_out = [o.name for o in self.session.get_outputs()]
        if names_in != [INPUT_NAME] or names_out != list(OUTPUT_NAMES):
            raise ValueError(f"{self.path}: inputs {names_in} and outputs {names_out}; a kppaf model has "
                             f"[{INPUT_NAME!r}] and {list(OUTPUT_NAMES)}")
        self.device = device
        self.providers = self.session.get_providers()
        self._input, self._outputs = INPUT_NAME, list(OUTPUT_NAMES)
        self._run_options = ort.RunOptions()
        self._run_options.log_severity_level = 4  # a failing node's error is raised, not also logged in colour
        self._probe()

    def _probe(self) -> None:
        """Run the graph once at its metadata's input size, now: a graph that does not fit its metadata
        (other channel counts, H and W swapped, a node asking for more memory than there is) is refused at
        load, naming the file, not at the first frame."""
        hw = tuple(self.info.input_hw)
        x = np.full((1, 3, *hw), LETTERBOX_FILL / 255.0, np.float32)  # a letterboxed empty image
        try:
            heatmaps, pafs = self.session.run(self._outputs, {self._input: x}, self._run_options)
        except Exception as err:  # noqa: BLE001 - onnxruntime's errors share no public base class
            first = (str(err).strip().splitlines() or [type(err).__name__])[0][:300]
            raise ValueError(f"{self.path}: its graph fails on an input of {hw[0]}x{hw[1]}, the size its metadata "
                             f"gives ({first})") from None
        check_outputs(self.info, heatmaps, pafs, hw, str(self.path))

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if x.ndim != 4 or x.shape[1] != 3:
            raise ValueError(f"input should be (B, 3, H, W), got {x.shape}")
        self.info.check_input_hw(x.shape[2:], str(self.path))
        heatmaps, pafs = self.session.run(self._outputs, {self._input: np.ascontiguousarray(x, np.float32)},
                                          self._run_options)
        return heatmaps, pafs
