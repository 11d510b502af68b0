"""The GPU check (``kppaf bench --gpu``): what a card does with kppaf's networks, for the README's table.

- forward time of the paper's network (VGG-19, 6 stages) and of the default one (EfficientNet-Lite0, 3 stages)
  on 640x480 inputs, batch 1 and 32, fp32 and bf16 (autocast), and the peak memory of each;
- training images/s of both (forward, the training loss, backward and an AdamW step on labels of the right
  shapes; the data loader is not in it);
- a short distributed run: ``torchrun`` with one process per GPU (NCCL) of ``kppaf train`` on a few rendered
  frames of the demo box, its wall time and whether it finished.

On a CPU (``device="cpu"``, for the test that keeps this script working where no GPU is) the same runs with
small sizes. Nothing here is a pass/fail benchmark: the figures are reported with the card's name.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

NETWORKS = ("paper", "lite0")


def _sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _median_ms(fn, device: str, repeats: int) -> float:
    for _ in range(2):  # warm-up: cuDNN's algorithm search, lazy allocations
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _network(name: str, device: str):
    from kppaf_core.config import ModelConfig
    from kppaf_core.learning.model import OpenPoseNet

    make = ModelConfig.paper if name == "paper" else ModelConfig.lite0
    # Random weights: the timings do not depend on them, and no weight file is needed.
    return OpenPoseNet(make(num_keypoints=8, num_edges=12, num_classes=1, pretrained=False)).to(device)


def forward_times(device: str, *, input_hw=(480, 640), batches=(1, 32), repeats: int = 10,
                  precisions=("fp32", "bf16")) -> list[dict]:
    """Median forward ms (no gradients) of each network, batch and precision; peak memory on CUDA."""
    import torch

    rows = []
    for name in NETWORKS:
        net = _network(name, device).eval()
        for batch in batches:
            x = torch.rand(batch, 3, *input_hw, device=device)
            for precision in precisions:
                def run():
                    with torch.no_grad(), torch.autocast(device.split(":")[0], dtype=torch.bfloat16,
                                                         enabled=precision == "bf16"):
                        net(x)

                if device.startswith("cuda"):
                    torch.cuda.reset_peak_memory_stats()
                ms = _median_ms(run, device, repeats)
                mem = torch.cuda.max_memory_allocated() / 2**20 if device.startswith("cuda") else None
                rows.append({"network": name, "batch": batch, "precision": precision, "ms": ms,
                             "ms_per_image": ms / batch, "peak_mib": mem})
        del net
    return rows


def training_rates(device: str, *, input_hw=(480, 640), batch: int = 8, steps: int = 10,
                   precisions=("fp32", "bf16"), networks=NETWORKS) -> list[dict]:
    """Images/s of a training step (forward, stage loss, backward, AdamW) of each network, fp32 and bf16."""
    import torch

    from kppaf_core.learning.train import stage_loss

    rows = []
    for name in networks:
        net = _network(name, device).train()
        opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
        x = torch.rand(batch, 3, *input_hw, device=device)
        with torch.no_grad():
            hm, pf = net(x)
        hm_gt, paf_gt = torch.zeros_like(hm[-1]), torch.zeros_like(pf[-1])
        for precision in precisions:
            def step():
                with torch.autocast(device.split(":")[0], dtype=torch.bfloat16, enabled=precision == "bf16"):
                    h, p = net(x)
                    loss = stage_loss(h, p, hm_gt, paf_gt, fg_weight=10.0)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            ms = _median_ms(step, device, steps)
            rows.append({"network": name, "batch": batch, "precision": precision, "images_per_s": batch / ms * 1e3})
        del net, opt
    return rows


def ddp_run(out_dir: Path, *, device: str, steps: int = 20, per_process_batch: int = 4,
            timeout_s: float = 600) -> dict:
    """``kppaf train`` under ``torchrun`` (one process per GPU; 2 on a CPU) on a few rendered demo-box frames
    (three batches' worth): its wall time, return code and last line (its error, when it failed)."""
    import torch

    from kppaf_core.cli.demo import demo_model_path
    from kppaf_core.config import SynthConfig
    from kppaf_core.data.synth import synthesize

    box = demo_model_path("box").parents[1] / "box.json"
    data = Path(out_dir) / "ddp_frames"
    nproc = torch.cuda.device_count() if device.startswith("cuda") else 2
    batch = per_process_batch * nproc
    synthesize([box], data, frames=4 * batch, seed=7, cfg=SynthConfig(image_hw=(240, 320)))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
           "-m", "kppaf_core.cli", "train", "--dataset", str(data), "--keypoints", str(box), "--obj-id", "1",
           "--device", device, "--out", str(Path(out_dir) / "ddp_run"), "--train.max-steps", str(steps),
           "--train.batch-size", str(batch), "--train.val-frames", "0", "--train.num-workers", "0",
           "--model.no-pretrained"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    done = [ln for ln in lines if ln.startswith("done:")]
    last = (errors or done or lines or [""])[-1]
    return {"processes": nproc, "steps": steps, "wall_s": time.perf_counter() - t0, "returncode": proc.returncode,
            "last_line": last[-300:]}


def gpu_report(device: str = "cuda", *, quick: bool = False, ddp: bool = True, out_dir: Path | None = None) -> dict:
    """Everything above on ``device`` (bf16 on CUDA only); ``quick``: small inputs and batches (the CPU
    test's sizes).

    Raises ``RuntimeError`` (one line) when ``device`` is CUDA and torch sees no GPU."""
    import tempfile

    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"no CUDA device: torch {torch.__version__} (built for CUDA {torch.version.cuda}) sees "
                           "no GPU; run kppaf bench --gpu on a machine with one")
    hw = (96, 128) if quick else (480, 640)
    # bf16 is the GPU's; a CPU without bf16 units emulates it, 40x slower than fp32 on this project's machines.
    precisions = ("fp32", "bf16") if device.startswith("cuda") else ("fp32",)
    report = {
        "device": torch.cuda.get_device_name(device) if device.startswith("cuda") else "cpu",
        "torch": torch.__version__, "cuda": torch.version.cuda, "input_hw": list(hw),
        "forward": forward_times(device, input_hw=hw, batches=(1, 2) if quick else (1, 32),
                                 repeats=2 if quick else 10, precisions=precisions),
        "train": training_rates(device, input_hw=hw, batch=2 if quick else 8, steps=2 if quick else 10,
                                precisions=precisions),
        "ddp": None,
    }
    if ddp:
        with tempfile.TemporaryDirectory(prefix="kppaf-gpu-ddp-") as tmp:
            report["ddp"] = ddp_run(Path(out_dir or tmp), device=device, steps=4 if quick else 20,
                                    per_process_batch=2 if quick else 4)
    return report


def format_report(r: dict) -> str:
    """The report as the lines ``kppaf bench --gpu`` prints (Markdown tables, for the README)."""
    h, w = r["input_hw"]
    lines = [f"device: {r['device']} (torch {r['torch']}, CUDA {r['cuda']}), input {w}x{h}", "",
             "| network | batch | precision | forward ms | ms per image | peak MiB |", "|---|---:|---|---:|---:|---:|"]
    for x in r["forward"]:
        mem = "-" if x["peak_mib"] is None else f"{x['peak_mib']:.0f}"
        lines.append(f"| {x['network']} | {x['batch']} | {x['precision']} | {x['ms']:.2f} | {x['ms_per_image']:.2f} "
                     f"| {mem} |")
    lines += ["", "| network | batch | precision | training images/s |", "|---|---:|---|---:|"]
    lines += [f"| {x['network']} | {x['batch']} | {x['precision']} | {x['images_per_s']:.1f} |" for x in r["train"]]
    if r["ddp"] is not None:
        d = r["ddp"]
        state = "finished" if d["returncode"] == 0 else f"FAILED (exit {d['returncode']}): {d['last_line']}"
        lines += ["", f"DDP: kppaf train under torchrun, {d['processes']} process(es), {d['steps']} steps: "
                  f"{d['wall_s']:.1f} s, {state}"]
    return "\n".join(lines)
