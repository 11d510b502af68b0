"""Prediction: image + K -> network -> peaks -> grouping -> PnP, with per-stage timings.

``decode`` is the CPU half on its own (maps in, poses out), so that a caller holding cached network
output (the inspection page's decode debugger) can re-run it with other settings.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from kppaf_core.config import DecodeConfig
from kppaf_core.geometry import apply_affine, cell_centre_px, invert, px_to_cell
from kppaf_core.learning.dataset import ObjectSpec, channel_slices, letterbox
from kppaf_core.inference.grouping import Instance, group_many, maxima_instance
from kppaf_core.inference.peaks import Peaks, find_peaks, global_maxima
from kppaf_core.inference.backend import LETTERBOX_FILL, TorchNetwork, to_input
from kppaf_core.inference.pnp import solve_instances


@dataclass(frozen=True)
class PredictedInstance:
    """One detected object instance.

    Attributes:
        obj_id: its class.
        uv_px: ``(K, 2)`` keypoints in the ORIGINAL image's pixels, NaN where missing.
        keypoint_score: ``(K,)`` heatmap value of each keypoint, NaN where missing.
        score: grouping score (sum of peak and edge scores).
        R_cam_obj, t_cam_obj_mm: the PnP pose, or None when PnP failed (fewer than 4 keypoints...).
        inliers: ``(K,) bool`` PnP inliers (all False without a pose).
        reproj_error_px: mean reprojection error of the inliers (NaN without a pose).
    """

    obj_id: int
    uv_px: np.ndarray
    keypoint_score: np.ndarray
    score: float
    R_cam_obj: np.ndarray | None
    t_cam_obj_mm: np.ndarray | None
    inliers: np.ndarray
    reproj_error_px: float

    @property
    def has_pose(self) -> bool:
        return self.R_cam_obj is not None

    def to_dict(self) -> dict:
        """Plain lists and numbers for JSON, which has no NaN: null where a value is missing."""
        def lst(a):
            return None if a is None else np.where(np.isfinite(a), a, None).tolist()

        def num(v):
            return float(v) if np.isfinite(v) else None

        return {"obj_id": self.obj_id, "score": num(self.score), "uv_px": lst(self.uv_px),
                "keypoint_score": lst(self.keypoint_score), "R_cam_obj": lst(self.R_cam_obj),
                "t_cam_obj_mm": lst(self.t_cam_obj_mm), "inliers": self.inliers.tolist(),
                "reproj_error_px": num(self.reproj_error_px)}


@dataclass(frozen=True)
class Prediction:
    instances: list[PredictedInstance]
    timings_ms: dict[str, float] = field(default_factory=dict)
    """``preprocess``, ``network``, ``peaks_grouping``, ``pnp`` (and ``total``)."""

    def to_dict(self) -> dict:
        return {"instances": [i.to_dict() for i in self.instances], "timings_ms": self.timings_ms}


def decode(
    heatmaps: np.ndarray,
    pafs: np.ndarray,
    objects: Sequence[ObjectSpec],
    K: np.ndarray,
    *,
    A_in_img: np.ndarray,
    input_hw: tuple[int, int],
    cfg: DecodeConfig = DecodeConfig(),
    peaks: Sequence[Peaks] | None = None,
) -> tuple[list[PredictedInstance], dict[str, float]]:
    """Network maps -> instances with poses.

    Args:
        heatmaps: ``(sum K_c + 1, Hm, Wm)`` float32, classes in ``objects`` order, background last.
        pafs: ``(sum 2 E_c, Hm, Wm)`` float32.
        objects: the classes, in channel order.
        K: ``(3, 3)`` intrinsics of the ORIGINAL image.
        A_in_img: the 2x3 affine from original image pixels to network-input pixels (``letterbox``).
        input_hw: the network input's ``(H, W)``.
        peaks: each object's ``find_peaks`` candidates with ``cfg.peaks`` (``peak_candidates``), when the
            caller has them already (the inspection page shows them): not searched for again.

    Returns:
        The instances (keypoints in original image pixels) and timings ``peaks_grouping``, ``pnp`` in ms.
    """
    n_kp = sum(o.num_keypoints for o in objects)
    n_paf = sum(2 * len(o.edges) for o in objects)
    if heatmaps.shape[0] != n_kp + 1 or pafs.shape[0] != n_paf:
        raise ValueError(f"maps should have {n_kp + 1} heatmap and {n_paf} PAF channels for these objects, "
                         f"got {heatmaps.shape[0]} and {pafs.shape[0]}")
    A_img_in = invert(A_in_img)
    shifts = _keypoint_shifts(cfg, objects)
    t0 = time.perf_counter()
    grouped = _group_objects(heatmaps[:n_kp], pafs, objects, input_hw, cfg, peaks)
    t1 = time.perf_counter()
    out: list[PredictedInstance] = []
    for obj, insts, shift in zip(objects, grouped, shifts):
        if insts:
            if shift is not None:
                insts = [Instance(shift_from_centre(i.uv_px, shift), i.peak_score, i.peak_index, i.score,
                                  i.num_keypoints) for i in insts]
            out.extend(_posed(obj, insts, K, A_img_in, cfg))
    t2 = time.perf_counter()
    return out, {"peaks_grouping": (t1 - t0) * 1e3, "pnp": (t2 - t1) * 1e3}


def _keypoint_shifts(cfg: DecodeConfig, objects: Sequence[ObjectSpec]) -> list[np.ndarray | None]:
    """Each object's ``(K,)`` slice of ``cfg.keypoint_shift_px`` (None where there is none)."""
    if not cfg.keypoint_shift_px:
        return [None] * len(objects)
    n_kp = sum(o.num_keypoints for o in objects)
    if len(cfg.keypoint_shift_px) != n_kp:
        raise ValueError(f"decode.keypoint_shift_px has {len(cfg.keypoint_shift_px)} values; these objects have "
                         f"{n_kp} keypoints")
    shift = np.asarray(cfg.keypoint_shift_px, np.float64)
    return [shift[hs] for hs, _ in channel_slices(objects)]


def shift_from_centre(uv_px: np.ndarray, shift_px: np.ndarray) -> np.ndarray:
    """``(K, 2)`` keypoints (NaN where missing) each moved ``shift_px[k]`` pixels away from their mean (the
    instance's centre in the image; towards it where negative).

    >>> shift_from_centre(np.array([[0.0, 0], [10, 0], [np.nan, np.nan]]), np.array([1.0, 2.0, 5.0])).tolist()
    [[-1.0, 0.0], [12.0, 0.0], [nan, nan]]
    """
    ok = np.isfinite(uv_px).all(axis=1)
    if ok.sum() < 2:
        return uv_px
    d = uv_px - uv_px[ok].mean(axis=0)  # (K, 2)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    unit = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
    return uv_px + unit * np.asarray(shift_px, np.float64)[:, None]


def peak_candidates(heatmaps: np.ndarray, objects: Sequence[ObjectSpec], cfg: DecodeConfig) -> list[Peaks]:
    """Each object's heatmap peaks (``find_peaks`` with ``cfg.peaks``), found in one pass over all the
    objects' keypoint channels of ``heatmaps`` (``(sum K_c [+ 1], Hm, Wm)``; a background channel after
    them is ignored) and split by object."""
    starts = [hs.start for hs, _ in channel_slices(objects)] + [sum(o.num_keypoints for o in objects)]
    return find_peaks(heatmaps[: starts[-1]], cfg=cfg.peaks).split(starts)


def _group_objects(keypoint_maps: np.ndarray, pafs: np.ndarray, objects: Sequence[ObjectSpec],
                   input_hw: tuple[int, int], cfg: DecodeConfig,
                   peaks: Sequence[Peaks] | None = None) -> list[list[Instance]]:
    """Each object's instances (keypoints in network-input pixels), in ``objects`` order.

    The peaks of all objects' channels are found in one pass and split by object, and the objects with peaks
    are grouped in one pass too (``group_many``): in a frame of a many-object model most objects are absent
    and their channels hold no peak, and the few present have a handful of candidates each.

    Args:
        keypoint_maps: ``(sum K_c, Hm, Wm)`` the heatmaps without the background channel.
        pafs: ``(sum 2 E_c, Hm, Wm)``.
    """
    slices = channel_slices(objects)
    starts = [hs.start for hs, _ in slices] + [len(keypoint_maps)]
    if cfg.mode == "heatmaps":
        maxima = global_maxima(keypoint_maps, cfg=cfg.peaks).split(starts)
        return [_heatmap_instances(m, obj, cfg) for m, obj in zip(maxima, objects)]
    if peaks is None:
        peaks = peak_candidates(keypoint_maps, objects, cfg)
    elif len(peaks) != len(objects):
        raise ValueError(f"peaks: {len(peaks)} objects' candidates for {len(objects)} objects")
    seen = [o for o, p in enumerate(peaks) if len(p)]
    found = group_many([peaks[o] for o in seen], pafs, [objects[o].edges for o in seen],
                       [objects[o].num_keypoints for o in seen], [slices[o][1].start for o in seen],
                       cfg=cfg.group, image_hw=input_hw)
    grouped: list[list[Instance]] = [[] for _ in objects]
    for o, insts in zip(seen, found):
        grouped[o] = insts
    if cfg.mode == "paf+heatmaps" and not all(grouped):
        # An object the grouping finds no instance of falls back to its heatmaps' global maxima.
        maxima = global_maxima(keypoint_maps, cfg=cfg.peaks).split(starts)
        grouped = [insts or _heatmap_instances(m, obj, cfg) for insts, m, obj in zip(grouped, maxima, objects)]
    return grouped


def _heatmap_instances(maxima: Peaks, obj: ObjectSpec, cfg: DecodeConfig) -> list[Instance]:
    """The heatmaps-only instance of one class (each keypoint at its heatmap's global maximum, from
    ``global_maxima``), if it has at least ``cfg.group.min_keypoints`` keypoints."""
    return [i for i in maxima_instance(maxima, obj.num_keypoints) if i.num_keypoints >= cfg.group.min_keypoints]


def _posed(obj: ObjectSpec, insts: list[Instance], K: np.ndarray, A_img_in: np.ndarray,
           cfg: DecodeConfig) -> list[PredictedInstance]:
    """One object's instances with their PnP poses, keypoints mapped back into the original image (where K
    holds) by ``A_img_in``; with ``cfg.keep == "all"`` the instances without a pose too (the inspection page
    explains why they failed), with ``"best"`` the best pose, or the first instance when none has one."""
    mapped = [Instance(apply_affine(A_img_in, i.uv_px), i.peak_score, i.peak_index, i.score, i.num_keypoints)
              for i in insts]
    solved = solve_instances(mapped, obj.xyz_mm, K, cfg=cfg.pnp, keep=cfg.keep)
    out = [PredictedInstance(obj.obj_id, inst.uv_px, inst.peak_score, float(inst.score), res.R_cam_obj,
                             res.t_cam_obj_mm, res.inliers, float(res.reproj_error_px)) for inst, res in solved]
    if cfg.keep == "all" or not solved:
        posed = {id(inst) for inst, _ in solved}
        for inst in mapped if cfg.keep == "all" else mapped[:1]:
            if id(inst) not in posed:
                out.append(PredictedInstance(obj.obj_id, inst.uv_px, inst.peak_score, float(inst.score),
                                             None, None, np.zeros(obj.num_keypoints, bool), float("nan")))
    return out


def keypoint_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between two instances' keypoints ``(K, 2)`` where both have them (inf: none shared)."""
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    return float(np.linalg.norm(a[ok] - b[ok], axis=1).mean()) if ok.any() else float("inf")


def scaled_hw(input_hw: tuple[int, int], scale: float, stride: int) -> tuple[int, int]:
    """``input_hw`` times ``scale``, rounded to multiples of ``stride``."""
    return tuple(max(stride, int(round(n * scale / stride)) * stride) for n in input_hw)


def resample_maps(maps: np.ndarray, A_src: np.ndarray, A_dst: np.ndarray, dst_hw: tuple[int, int],
                  stride: int) -> np.ndarray:
    """Maps on the grid of one network input -> the grid of another input of the same image.

    Args:
        maps: ``(C, Hs, Ws)`` float32 on the source input's grid (cell ``(i, j)`` centred at input pixel
            ``j * stride + stride / 2 - 0.5``).
        A_src, A_dst: the 2x3 image-to-input affines of the source and destination inputs.
        dst_hw: the destination input's ``(H, W)`` in pixels.

    Returns:
        ``(C, H / stride, W / stride)``: the source maps sampled (bilinear, edges replicated) at the
        destination cells' centres.
    """
    import cv2

    hd, wd = dst_hw[0] // stride, dst_hw[1] // stride
    jj, ii = np.meshgrid(np.arange(wd), np.arange(hd))
    centres = cell_centre_px(np.stack([jj.ravel(), ii.ravel()], axis=1), stride)  # destination input px
    src = px_to_cell(apply_affine(A_src, apply_affine(invert(A_dst), centres)), stride)  # source cells
    map_x = src[:, 0].reshape(hd, wd).astype(np.float32)
    map_y = src[:, 1].reshape(hd, wd).astype(np.float32)
    return np.stack([cv2.remap(m, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                     for m in np.asarray(maps, dtype=np.float32)])


class Predictor:
    """A trained network with its objects and decoder: ``predictor(image_rgb, K) -> Prediction``.

    ``network``: a backend (``backend.TorchNetwork``, ``onnx_model.OnnxNetwork``: any object with a ``kind``
    and ``backend(x) -> (heatmaps, pafs)``) or a torch module, run as a ``TorchNetwork`` on ``device``.
    Letterboxing, scales, decoding and PnP are the same for every backend.
    ``keypoint_sets``: the objects' keypoint sets (names of objects and keypoints), where known.
    ``source``: the model's file, named in errors (``load`` sets it). Maps that are not finite (NaN or inf:
    broken weights) are refused with a ``ValueError``, never decoded into poses and scores.
    """

    def __init__(self, network, objects: Sequence[ObjectSpec], *, input_hw: tuple[int, int],
                 decode_cfg: DecodeConfig = DecodeConfig(), device: str = "cpu", keypoint_sets: Sequence = (),
                 source: str | None = None):
        self.source = source or "the network"
        self.backend = network if hasattr(network, "kind") else TorchNetwork(network, device=device)
        self.objects = list(objects)
        # The network's input: the decoder's own (a model trained on native crops), else the training input.
        self.input_hw = tuple(decode_cfg.input_hw) if decode_cfg.input_hw else tuple(input_hw)
        self.decode_cfg = decode_cfg
        self.device = device
        self.keypoint_sets = tuple(keypoint_sets)
        from kppaf_core.inference.pnp import warm_up

        warm_up()  # OpenCV's lazy set-up now, not in the first frame's PnP

    @property
    def model(self):
        """The torch network (torch backend only)."""
        if self.backend.kind != "torch":
            raise AttributeError(f"a predictor of the {self.backend.kind} backend has no torch model")
        return self.backend.model

    @classmethod
    def load(cls, path: Path | str, *, device: str = "cpu", decode_cfg: DecodeConfig | None = None,
             threads: int | None = None) -> "Predictor":
        """A ``.onnx`` file (``from_onnx``) or a run folder / checkpoint file (``from_checkpoint``).
        ``threads``: ONNX Runtime's intra-op threads (torch's are the process's)."""
        if Path(path).suffix.lower() == ".onnx":
            return cls.from_onnx(path, device=device, decode_cfg=decode_cfg, threads=threads)
        return cls.from_checkpoint(path, device=device, decode_cfg=decode_cfg)

    @classmethod
    def from_checkpoint(cls, path: Path | str, *, device: str = "cpu",
                        decode_cfg: DecodeConfig | None = None) -> "Predictor":
        from kppaf_core.learning import checkpoint as ckpt
        from kppaf_core.learning.model import OpenPoseNet, fuse_batch_norm

        c = ckpt.load(path)
        model = OpenPoseNet(c.config.model)
        ckpt.load_weights(model, c)
        fuse_batch_norm(model)  # inference only: this model is the predictor's own
        objects = [ObjectSpec.from_keypoint_set(ks, oid) for ks, oid in zip(c.keypoint_sets, c.config.obj_ids)]
        return cls(model, objects, input_hw=c.config.data.input_hw, device=device,
                   decode_cfg=decode_cfg or c.config.decode, keypoint_sets=c.keypoint_sets, source=str(c.path))

    @classmethod
    def from_onnx(cls, path: Path | str, *, device: str = "cpu", decode_cfg: DecodeConfig | None = None,
                  threads: int | None = None) -> "Predictor":
        """An exported ``.onnx`` file (``kppaf export-model``) run by ONNX Runtime; its metadata gives the
        objects, the input size and the decoder."""
        from kppaf_core.inference.onnx_model import OnnxNetwork

        net = OnnxNetwork(path, device=device, threads=threads)
        info = net.info
        objects = [ObjectSpec.from_keypoint_set(ks, oid) for ks, oid in zip(info.keypoint_sets, info.obj_ids)]
        decode_cfg = decode_cfg or info.decode
        if decode_cfg.peaks.stride != info.stride:
            raise ValueError(f"{path}: decode.peaks.stride {decode_cfg.peaks.stride}, the network's stride is "
                             f"{info.stride}")
        base_hw = tuple(decode_cfg.input_hw) if decode_cfg.input_hw else info.input_hw
        for scale in decode_cfg.scales:  # fail at load, not at the first image
            hw = base_hw if scale == 1.0 else scaled_hw(base_hw, scale, info.stride)
            info.check_input_hw(hw, f"{path} (decode scale {scale:g})")
        return cls(net, objects, input_hw=info.input_hw, device=device, decode_cfg=decode_cfg,
                   keypoint_sets=info.keypoint_sets, source=str(path))

    def preprocess(self, image_rgb: np.ndarray, input_hw: tuple[int, int] | None = None,
                   ) -> tuple[np.ndarray, np.ndarray]:
        """``(H, W, 3) uint8`` -> input ``(1, 3, Hi, Wi) float32`` in ``[0, 1]`` and the image-to-input
        affine (``input_hw``: default the predictor's)."""
        import cv2

        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
            raise ValueError(f"image should be (H, W, 3) uint8 RGB, got {image_rgb.shape} {image_rgb.dtype}")
        hi, wi = input_hw or self.input_hw
        A = letterbox(image_rgb.shape[:2], (hi, wi))
        img = cv2.warpAffine(image_rgb, A, (wi, hi), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=(LETTERBOX_FILL,) * 3)
        return to_input(img[None]), A  # (1, 3, Hi, Wi)

    def network(self, image_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
        """The last stage's maps for an image: ``heatmaps``, ``pafs`` (numpy), the affine, timings.

        With several ``decode_cfg.scales`` the maps are the mean over the scales on the grid of
        ``input_hw`` (the affine is ``input_hw``'s); ``preprocess`` and ``network`` sum over the scales."""
        return self.networks([image_rgb])[0]

    def networks(self, images_rgb: Sequence[np.ndarray],
                 ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]]:
        """``network`` of several images (of any sizes) with one network call per scale for all of them:
        the network's throughput rather than its per-image latency. Each image's ``network`` time is its
        share (the batch's time over the batch size)."""
        if not len(images_rgb):
            return []
        stride = self.decode_cfg.peaks.stride
        B = len(images_rgb)
        A = [letterbox(im.shape[:2], self.input_hw) for im in images_rgb]
        hm: list = [None] * B
        pf: list = [None] * B
        t_pre = [0.0] * B
        t_net = 0.0
        for scale in self.decode_cfg.scales:
            hw = self.input_hw if scale == 1.0 else scaled_hw(self.input_hw, scale, stride)
            xs, A_s = [], []
            for i, im in enumerate(images_rgb):
                t0 = time.perf_counter()
                x, a = self.preprocess(im, hw)
                xs.append(x)
                A_s.append(a)
                t_pre[i] += time.perf_counter() - t0
            t1 = time.perf_counter()
            heatmaps, pafs = self.backend(np.concatenate(xs))  # (B, sum K + 1, Hm, Wm), (B, sum 2E, Hm, Wm)
            for name, maps in (("heatmaps", heatmaps), ("PAFs", pafs)):
                if not np.isfinite(maps).all():
                    raise ValueError(f"{self.source}: the network's {name} hold {int((~np.isfinite(maps)).sum())} "
                                     "values that are NaN or infinite: its weights are broken (no pose is "
                                     "decoded from them)")
            for i in range(B):
                h, p = heatmaps[i], pafs[i]
                if hw != self.input_hw:  # heatmaps and PAFs share one sampling grid
                    both = resample_maps(np.concatenate([h, p]), A_s[i], A[i], self.input_hw, stride)
                    h, p = both[: len(h)], both[len(h) :]
                hm[i], pf[i] = (h, p) if hm[i] is None else (hm[i] + h, pf[i] + p)
            t_net += time.perf_counter() - t1
        n = len(self.decode_cfg.scales)
        out = []
        for i in range(B):
            h, p = (hm[i] / n, pf[i] / n) if n > 1 else (hm[i], pf[i])
            out.append((h, p, A[i], {"preprocess": t_pre[i] * 1e3, "network": t_net / B * 1e3}))
        return out

    def __call__(self, image_rgb: np.ndarray, K: np.ndarray) -> Prediction:
        return self.predict_many([image_rgb], [K])[0]

    def predict_many(self, images_rgb: Sequence[np.ndarray], Ks: Sequence[np.ndarray]) -> list[Prediction]:
        """``self(image, K)`` of several images, their network run as one batch (``networks``)."""
        if len(images_rgb) != len(Ks):
            raise ValueError(f"{len(images_rgb)} images but {len(Ks)} intrinsics")
        Ks = [np.asarray(K, dtype=np.float64) for K in Ks]
        for K in Ks:
            if K.shape != (3, 3):
                raise ValueError(f"K should be (3, 3), got {K.shape}")
        preds = []
        for (hm, pf, A, timings), K, image in zip(self.networks(images_rgb), Ks, images_rgb):
            instances, t_dec = decode(hm, pf, self.objects, K, A_in_img=A, input_hw=self.input_hw,
                                      cfg=self.decode_cfg)
            timings.update(t_dec)
            if self.decode_cfg.zoom_px > 0:
                t0 = time.perf_counter()
                instances = self.zoom_in(image, K, A, instances)
                timings["zoom"] = (time.perf_counter() - t0) * 1e3
            timings["total"] = sum(timings.values())
            preds.append(Prediction(instances, timings))
        return preds

    def zoom_in(self, image_rgb: np.ndarray, K: np.ndarray, A_first: np.ndarray,
                instances: Sequence[PredictedInstance]) -> list[PredictedInstance]:
        """The second, zoom-in pass (``decode_cfg.zoom_px``): each instance with enough keypoints is cut out
        around them (and around its posed keypoints' projections), scaled to ``zoom_px`` network-input pixels
        across, and predicted again on that crop (all crops of the image in one network call); the crop's
        instance of the same object nearest the first one replaces it when it has a pose. Keypoints stay in
        the original image's pixels, so PnP keeps ``K``: the crop is only another image-to-input affine."""
        import cv2

        from kppaf_core.geometry import project

        cfg = self.decode_cfg
        hi, wi = self.input_hw
        s0 = float(A_first[0, 0])
        by_id = {o.obj_id: (n, o) for n, o in enumerate(self.objects)}
        jobs = []  # (instance index, A_crop)
        for n, inst in enumerate(instances):
            ok = np.isfinite(inst.uv_px).all(axis=1)
            if ok.sum() < cfg.group.min_keypoints:
                continue
            pts = inst.uv_px[ok]
            if inst.has_pose:
                uv, z = project(by_id[inst.obj_id][1].xyz_mm, inst.R_cam_obj, inst.t_cam_obj_mm, K)
                pts = np.concatenate([pts, uv[z > 0]])
            lo, hi_ = pts.min(axis=0), pts.max(axis=0)
            size = float(max(hi_ - lo))
            s = min(cfg.zoom_px / max(size, 1.0), cfg.zoom_max * s0)
            if s <= 1.05 * s0:  # already as large as the zoom would make it
                continue
            c = (lo + hi_) / 2
            jobs.append((n, np.array([[s, 0, (wi - 1) / 2 - s * c[0]], [0, s, (hi - 1) / 2 - s * c[1]]])))
        if not jobs:
            return list(instances)
        crops = [cv2.warpAffine(image_rgb, A, (wi, hi), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=(LETTERBOX_FILL,) * 3) for _, A in jobs]
        heatmaps, pafs = self.backend(to_input(np.stack(crops)))  # (J, sum K + 1, Hm, Wm), (J, sum 2E, Hm, Wm)
        single = dataclasses.replace(cfg, keep="all", keypoint_shift_px=())  # the shifts are first-pass pixels
        out = list(instances)
        slices = channel_slices(self.objects)
        for j, (n, A) in enumerate(jobs):
            first = instances[n]
            o, spec = by_id[first.obj_id]
            hs, ps = slices[o]
            hm = np.concatenate([heatmaps[j, hs], heatmaps[j, -1:]])
            found, _ = decode(hm, pafs[j, ps], [spec], K, A_in_img=A, input_hw=self.input_hw, cfg=single)
            posed = [f for f in found if f.has_pose]
            if not posed:
                continue
            out[n] = min(posed, key=lambda f: keypoint_distance(f.uv_px, first.uv_px))
        return out
