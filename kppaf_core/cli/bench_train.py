"""Benchmark: training throughput on a CPU, one torch thread per process (``OMP_NUM_THREADS=1``, what the
README runs) against torch's default thread count (every core), in the same run: ms per training image of the
default network (EfficientNet-Lite0, 3 stages, 240x320 input, batch 8; forward, the training loss, backward and
an AdamW step, timed as ``kppaf bench --gpu`` times it; the data loader is not in it). Each setting runs in a
fresh process so that neither inherits the other's thread pool."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from kppaf_core.cli.bench import BenchEntry

_CHILD = """
import json, torch
torch.set_num_threads({threads})
from kppaf_core.cli.bench_gpu import training_rates
(row,) = training_rates("cpu", input_hw=(240, 320), batch=8, steps={steps}, precisions=("fp32",), networks=("lite0",))
print(json.dumps({{"ms_per_image": 1e3 / row["images_per_s"]}}))
"""


def _ms_per_image(threads: int, steps: int) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", _CHILD.format(threads=threads, steps=steps)], capture_output=True,
                         text=True, check=True, env=env)
    return float(json.loads(out.stdout.strip().splitlines()[-1])["ms_per_image"])


def bench_train(quick: bool = False) -> BenchEntry:
    """ms per training image with one thread (value) and with torch's default, every core (baseline)."""
    steps = 3 if quick else 8
    value = _ms_per_image(1, steps)
    base = _ms_per_image(os.cpu_count() or 1, steps)
    return BenchEntry("train_ms_per_image_1_thread", value, "ms", None, f"train_ms_per_image_{os.cpu_count()}_threads",
                      base, base / value)


def _settings_ms_per_image(quick: bool) -> dict[str, dict[str, float]]:
    """ms per training image of each training setting on one thread, data included: the default (the whole
    network trained, each sample loaded, augmented and labelled), ``freeze backbone`` (the same data, the
    backbone run without gradients) and ``freeze backbone`` on a feature cache (labels drawn from cached
    keypoints, the stages trained on cached features); and on a cache of Lite2's frozen ImageNet layers
    (``freeze pretrained``: the extra convs and the stages trained). Frames: the demo box rendered at 640x480."""
    import tempfile

    import torch

    from kppaf_core.cli.bench_gpu import _median_ms
    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.config import DataConfig, ModelConfig
    from kppaf_core.data.layout import open_dataset
    from kppaf_core.data.synth import synthesize
    from kppaf_core.learning.dataset import PoseDataset, training_frames
    from kppaf_core.learning.model import OpenPoseNet, frozen_split
    from kppaf_core.learning.train import object_specs, stage_loss
    from kppaf_core.objects import keypoint_set as kps

    batch, steps = (2, 2) if quick else (8, 4)
    box = demo_model_path("box").parents[1] / "box.json"
    with tempfile.TemporaryDirectory() as tmp:
        synthesize([box], Path(tmp) / "frames", frames=batch * 2, seed=11)
        ds = open_dataset(Path(tmp) / "frames")
        frames = training_frames(ds, "train", (1,))
        data = PoseDataset(frames, object_specs([kps.load(box)], [1]), data=DataConfig(), train=True)
        n = len(data)
        net = OpenPoseNet(ModelConfig.lite0(pretrained=False)).train()
        split = frozen_split(net, "backbone")
        opt = torch.optim.AdamW(net.parameters(), lr=1e-5)

        def labelled(i):
            return data[i % n]

        def step(items, forward):
            x = torch.from_numpy(np.stack([it["image"] for it in items]))
            hm_gt = torch.from_numpy(np.stack([it["heatmaps"] for it in items]))
            paf_gt = torch.from_numpy(np.stack([it["pafs"] for it in items]))
            h, p = forward(x)
            loss = stage_loss(h, p, hm_gt, paf_gt, fg_weight=10.0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        def frozen_forward(x):
            with torch.no_grad():
                f = split.trunk(x)
            return split.rest(f)

        parts = [data.sample(i) for i in range(batch)]

        def cached(split, opt):
            with torch.no_grad():
                feats = split.trunk(torch.from_numpy(np.stack([img for img, _ in parts])))

            def one_step():
                labels = [data.render(pc) for _, pc in parts]
                h, p = split.rest(feats.half().float())
                loss = stage_loss(h, p, torch.from_numpy(np.stack([a for a, _ in labels])),
                                  torch.from_numpy(np.stack([b for _, b in labels])), fg_weight=10.0)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
            return one_step

        data_ms = _median_ms(lambda: [labelled(i) for i in range(batch)], "cpu", steps) / batch
        items = [labelled(i) for i in range(batch)]
        out = {"default": {"network": _median_ms(lambda: step(items, net), "cpu", steps) / batch, "data": data_ms}}
        for m in split.frozen:
            m.eval()
        out["frozen"] = {"network": _median_ms(lambda: step(items, frozen_forward), "cpu", steps) / batch,
                         "data": data_ms}
        out["cached"] = {"network": _median_ms(cached(split, opt), "cpu", steps) / batch, "data": 0.0}
        lite2 = OpenPoseNet(ModelConfig.lite0(backbone="efficientnet-lite2", pretrained=False)).train()
        split2 = frozen_split(lite2, "pretrained")
        for m in split2.frozen:
            m.eval()
        opt2 = torch.optim.AdamW(lite2.parameters(), lr=1e-5)
        out["cached_lite2_pretrained"] = {"network": _median_ms(cached(split2, opt2), "cpu", steps) / batch,
                                          "data": 0.0}
    return out


def bench_train_frozen(quick: bool = False) -> BenchEntry:
    """Issue 25's learning per CPU-second: ms per training image, data included, of the stages trained on a
    feature cache of the frozen backbone (value) against today's default, the whole network trained
    (baseline); the note has the frozen backbone without the cache. Target: 3x."""
    import torch

    from kppaf_core.cli.bench import torch_threads

    with torch_threads(1):
        ms = _settings_ms_per_image(quick)
    total = {k: v["network"] + v["data"] for k, v in ms.items()}
    note = "; ".join(f"{k}: {total[k]:.0f} ms/image (network {v['network']:.0f}, data {v['data']:.0f})"
                     for k, v in ms.items())
    note += f"; frozen backbone without the cache {total['default'] / total['frozen']:.1f}x (torch {torch.__version__})"
    return BenchEntry("train_ms_per_image_feature_cache", total["cached"], "ms", None, "train_ms_per_image_default",
                      total["default"], total["default"] / total["cached"], note=note, min_ratio=3.0)
