"""The depth-bias experiment (issue 25 section 1): keypoint scale ratio and depth ratio of a model's
estimates on a synthetic dataset, one decoder or input variant at a time, the network maps computed once
per input size.

    OMP_NUM_THREADS=1 python docs/experiments/depth_bias.py --dataset DIR --checkpoint MODEL [--split test]
        [--variants labels base norefine ...] [--json OUT.json]

Each row: per object, the median keypoint scale ratio (predicted vs true distance from the projected centre
of the keypoints, over the instances matched), the median depth ratio (estimated vs true distance, posed
instances matched within half the object's projected size), the number of instances in each, and the mean
2D error of the matched keypoints. ``labels`` decodes the training labels of each frame (the geometry of
labels and decoder alone: it must give 1.000).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from kppaf_core.config import DataConfig, DecodeConfig, LabelConfig, PeakConfig
from kppaf_core.data.layout import frame_index, open_dataset
from kppaf_core.evaluation.bias import depth_ratio, keypoint_scale_ratio, nearest
from kppaf_core.geometry import project
from kppaf_core.inference.predict import Predictor, decode, keypoint_distance, scaled_hw
from kppaf_core.learning.dataset import PoseDataset, frame_keypoints, letterbox

VARIANTS = {
    # name: (input scale, decoder change); the maps of a scale are decoded on that scale's own grid.
    "labels": (1.0, None),
    "base": (1.0, None),
    "norefine": (1.0, "norefine"),
    "dark": (1.0, "dark"),
    "x1.5": (1.5, None),
    "x2": (2.0, None),
    "x2-resampled": (2.0, "resample"),
    "shifted": (1.0, "shift"),  # base with --shift's keypoint_shift_px
}


def _dark(heatmaps: np.ndarray, sigma_cells: float) -> np.ndarray:
    """DARK's modulation (Zhang et al. 2020): each channel smoothed by a Gaussian of the label's width, so
    that the log-parabola refinement reads a Gaussian-like peak; the maximum per channel kept."""
    import cv2

    out = np.empty_like(heatmaps)
    for c, h in enumerate(heatmaps):
        m = float(h.max())
        b = cv2.GaussianBlur(np.maximum(h, 0).astype(np.float32), (0, 0), sigma_cells)
        out[c] = b * (m / b.max()) if b.max() > 0 else h
    return out


def run(dataset_root: str, checkpoint: str, split: str, variants: list[str], max_frames: int | None,
        shift: tuple[float, ...] = ()) -> dict:
    dataset = open_dataset(dataset_root)
    pred = Predictor.load(checkpoint)
    objs = pred.objects
    frames = list(frame_index(dataset, split))[:max_frames]
    base_cfg = pred.decode_cfg
    lab_cfg = LabelConfig()
    labels_ds = PoseDataset(frames, objs, train=False, labels=lab_cfg,
                            data=DataConfig(input_hw=pred.input_hw, augment=False))
    stats = {v: defaultdict(lambda: {"scale": [], "depth": [], "err": []}) for v in variants}
    for fi, frame in enumerate(frames):
        rgb = frame.load_rgb()
        maps: dict = {}
        for v in variants:
            scale, change = VARIANTS[v]
            cfg = base_cfg
            if change == "shift":
                cfg = DecodeConfig(**{**base_cfg.__dict__, "keypoint_shift_px": shift})
            if change == "norefine":
                cfg = DecodeConfig(**{**base_cfg.__dict__, "peaks": PeakConfig(
                    **{**base_cfg.peaks.__dict__, "refine": False})})
            if v == "labels":
                item = labels_ds[fi]
                hm, pf = item["heatmaps"], item["pafs"]
                A, hw = letterbox(rgb.shape[:2], pred.input_hw), pred.input_hw
            elif change == "resample":
                cfg2 = DecodeConfig(**{**base_cfg.__dict__, "scales": (scale,)})
                pred.decode_cfg = cfg2
                hm, pf, A, _ = pred.network(rgb)
                pred.decode_cfg = base_cfg
                hw = pred.input_hw
            else:
                hw = pred.input_hw if scale == 1.0 else scaled_hw(pred.input_hw, scale, 8)
                if hw not in maps:
                    x, A_s = pred.preprocess(rgb, hw)
                    h, p = pred.backend(x)
                    maps[hw] = (h[0], p[0], A_s)
                hm, pf, A = maps[hw]
            if change == "dark":
                hm = np.concatenate([_dark(hm[:-1], lab_cfg.sigma_px / 8), hm[-1:]])
            insts, _ = decode(hm, pf, objs, frame.K, A_in_img=A, input_hw=hw, cfg=cfg)
            for spec in objs:
                uv_t, _, gt_ids = frame_keypoints(frame, spec)
                mine = [i for i in insts if i.obj_id == spec.obj_id]
                for n, gid in enumerate(gt_ids):
                    inst = frame.instance(gid)
                    if inst.visib_fract is not None and inst.visib_fract < 0.5:
                        continue
                    c, _ = project(spec.xyz_mm.mean(0, keepdims=True), inst.R_cam_obj, inst.t_cam_obj_mm, frame.K)
                    size = np.linalg.norm(uv_t[n] - c, axis=1).mean()
                    m = nearest([i.uv_px for i in mine], uv_t[n], max_px=size, min_shared=4)
                    if m is None:
                        continue
                    best = mine[m]
                    best_d = keypoint_distance(best.uv_px, uv_t[n])
                    s = stats[v][spec.obj_id]
                    s["scale"].append(keypoint_scale_ratio(best.uv_px, uv_t[n], c[0]))
                    s["err"].append(best_d)
                    if best.has_pose:
                        s["depth"].append(depth_ratio(best.t_cam_obj_mm, inst.t_cam_obj_mm))
    out = {}
    for v in variants:
        out[v] = {str(o): {"scale_ratio": float(np.median(s["scale"])) if s["scale"] else None,
                           "depth_ratio": float(np.median(s["depth"])) if s["depth"] else None,
                           "n_matched": len(s["scale"]), "n_posed": len(s["depth"]),
                           "mean_err_px": float(np.mean(s["err"])) if s["err"] else None}
                  for o, s in sorted(stats[v].items())}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--variants", nargs="+", default=["labels", "base", "norefine", "dark", "x1.5", "x2",
                                                      "x2-resampled"], choices=list(VARIANTS))
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--shift", default=None, help="a .npy of keypoint_shift_px for the 'shifted' variant")
    a = ap.parse_args()
    shift = tuple(np.load(a.shift).tolist()) if a.shift else ()
    out = run(a.dataset, a.checkpoint, a.split, a.variants, a.max_frames, shift)
    print("| variant | object | keypoint scale ratio | depth ratio | matched / posed | mean 2D err px |")
    print("|---|---|---:|---:|---:|---:|")
    for v, per in out.items():
        for o, r in per.items():
            f = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
            print(f"| {v} | {o} | {f(r['scale_ratio'])} | {f(r['depth_ratio'])} | {r['n_matched']} / "
                  f"{r['n_posed']} | {f(r['mean_err_px'])} |")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
