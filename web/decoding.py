"""Decoding for the page: ``kppaf_core.inference.predict.decode`` re-run on a frame's cached network maps,
with the checkpoints' decoder settings or the decode debugger's (``DecodeParams``), plus the peaks drawn.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from kppaf_core.config import DECODE_KNOBS, knob_range, knob_values, with_knobs
from kppaf_core.geometry import apply_affine, invert
from kppaf_web import schemas as S
from kppaf_web.errors import BadRequest, Busy
from kppaf_web.map_cache import Maps


def params_of(cfg) -> S.DecodeParams:
    """The decode debugger's view of a ``DecodeConfig``: its knobs (``DECODE_KNOBS``), mode and keep."""
    return S.DecodeParams(**knob_values(cfg), mode=cfg.mode, keep=cfg.keep)


def apply_params(cfg, p: S.DecodeParams):
    """A ``DecodeConfig`` with the debugger's settings (``mode``/``keep`` None: unchanged)."""
    cfg = dataclasses.replace(cfg, mode=p.mode or cfg.mode, keep=p.keep or cfg.keep)
    return with_knobs(cfg, **{name: getattr(p, name) for name in DECODE_KNOBS})


# How each knob's slider looks: label and step. Its extent is the knob's range (``knob_range``), one step
# inside an open end. An unbounded top stops at ``_SLIDER_TOP`` (for ``min_keypoints``: the most keypoints of
# any object). A knob missing here gets its name as label and a hundredth of its extent as step.
_LOOK: dict[str, tuple[str, float]] = {
    "peak_threshold": ("peak threshold", 0.01),
    "paf_score_threshold": ("PAF score threshold", 0.01),
    "min_fraction": ("fraction of samples above it", 0.05),
    "min_keypoints": ("minimum keypoints", 1),
    "ransac_threshold_px": ("RANSAC threshold (px)", 0.5),
}
_SLIDER_TOP = {"ransac_threshold_px": 50.0}


def sliders(cfg, max_keypoints: int) -> list[S.SliderSpec]:
    """The decode debugger's sliders, one per knob of ``DECODE_KNOBS``, at the values of ``cfg``;
    ``max_keypoints``: the most keypoints of any object (the top of the minimum-keypoints slider)."""
    values = knob_values(cfg)
    out = []
    for name in DECODE_KNOBS:
        rng = knob_range(name)
        if name == "min_keypoints":
            top = float(max(max_keypoints, 4))
        elif rng.hi is None:
            top = _SLIDER_TOP.get(name, 10.0 * max(1.0, abs(float(values[name]))))
        else:
            top = float(rng.hi)
        bottom = float(rng.lo) if rng.lo is not None else -top
        label, step = _LOOK.get(name, (name, (top - bottom) / 100.0))
        lo = bottom + step if rng.lo_open else bottom
        hi = top - step if (rng.hi is not None and rng.hi_open) else top
        out.append(S.SliderSpec(name=name, label=label, min=_round(lo, step), max=_round(hi, step), step=step,
                                value=float(values[name])))
    return out


def _round(x: float, step: float) -> float:
    """``x`` without the float noise of ``a - step`` (0.99, not 0.9900000000000001)."""
    return round(x, max(0, 1 - math.floor(math.log10(step)))) if step > 0 else x


def model_configs(nets: Sequence, params: Sequence[S.DecodeParams | None] = ()) -> list:
    """The ``DecodeConfig`` each network decodes with: its checkpoint's, changed by ``params[i]`` where that
    is given (a missing ``mode``/``keep`` keeps the checkpoint's); more entries than networks: ``BadRequest``."""
    if len(params) > len(nets):
        raise BadRequest(f"decoder settings for {len(params)} models, but this session has {len(nets)}")
    cfgs = [net.predictor.decode_cfg for net in nets]
    return [cfg if i >= len(params) or params[i] is None else apply_params(cfg, params[i])
            for i, cfg in enumerate(cfgs)]


def decode_maps(nets: Sequence, maps: Sequence[Maps], K: np.ndarray, cfgs: Sequence,
                ) -> tuple[list, list[S.PeakList], dict[str, float]]:
    """Grouping and PnP of every network on its maps of one frame.

    Args:
        nets: the session's networks (``web.networks.Net``), ``maps`` in the same order.
        K: ``(3, 3)`` the frame's intrinsics.
        cfgs: each network's ``DecodeConfig`` (``model_configs``: the debugger edits one model's settings
            without touching the others').
    Returns:
        (``kppaf_core.inference.predict.PredictedInstance`` list, the peaks of every object in image pixels,
        timings in ms: the network's as cached, then peaks_grouping, pnp and total).
    """
    from kppaf_core.inference.predict import decode, peak_candidates

    instances, peaks = [], []
    timings = {"preprocess": 0.0, "network": 0.0, "peaks_grouping": 0.0, "pnp": 0.0}
    for net, m, cfg in zip(nets, maps, cfgs):
        p = net.predictor
        hm, pf = m.heatmaps, m.pafs
        t0 = time.perf_counter()
        every = peak_candidates(hm, p.objects, cfg)  # the decoder's candidates, and the page's peak lists
        t_peaks = (time.perf_counter() - t0) * 1e3
        found, t = decode(hm, pf, p.objects, K, A_in_img=m.A, input_hw=p.input_hw, cfg=cfg, peaks=every)
        t["peaks_grouping"] += t_peaks
        instances.extend(found)
        for key in ("preprocess", "network"):
            timings[key] += m.timings_ms.get(key, 0.0)
        for key in ("peaks_grouping", "pnp"):
            timings[key] += t[key]
        A_img_in = invert(m.A)
        for o, pk in zip(p.objects, every):
            uv = apply_affine(A_img_in, pk.uv_px) if len(pk) else np.zeros((0, 2))
            peaks.append(S.PeakList(obj_id=o.obj_id, keypoint=pk.kp.tolist(),
                                    xy=[(float(x), float(y)) for x, y in uv], score=[float(s) for s in pk.score]))
    timings["total"] = sum(timings.values())
    return instances, peaks, timings


def results_instances(rows: Sequence) -> tuple[list, dict[str, float]]:
    """A results CSV's rows of one frame (``kppaf_core.data.bop.PoseResult``) as predicted instances with
    poses only, and the frame's time (ms) when the CSV gives one."""
    from kppaf_core.evaluation.evaluate import instances_from_results

    out, time_s = instances_from_results(rows)
    return out, ({"total": time_s * 1e3} if time_s >= 0 else {})


def default_decode_workers() -> int:
    """Decode worker processes of ``kppaf inspect``: one per core but one (the server's own), at most 8; 0
    (decode in a thread of the server) on a single core."""
    return max(0, min((os.cpu_count() or 1) - 1, 8))


class DecodePool:
    """``decode_maps`` in worker processes, outside the server's GIL: a decode is 5 to 20 ms of mostly pure
    Python, which in a thread of the server takes the GIL from the event loop that answers the cached
    requests (overlays, images) and from the other decodes.

    At most ``workers + queue`` decodes are running or waiting; one more is refused at once with ``Busy``
    (503 with Retry-After), not queued without end. The processes start with the first decode (spawned:
    the server's threads are not forked) and stop with ``close``.
    """

    def __init__(self, workers: int, queue: int | None = None) -> None:
        if workers < 1:
            raise ValueError(f"decode workers {workers}: expected at least 1")
        self.workers = int(workers)
        self.capacity = self.workers + (2 * self.workers if queue is None else int(queue))
        self._slots = threading.BoundedSemaphore(self.capacity)
        self._lock = threading.Lock()
        self._executor = None

    def _pool(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with self._lock:
            if self._executor is None:
                self._executor = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                     initializer=_worker_init)
            return self._executor

    def start(self) -> None:
        """Start the processes now, in the background (a spawned Python takes a second or two to import)."""
        pool = self._pool()
        for _ in range(self.workers):
            pool.submit(_worker_init)

    def run(self, nets: Sequence, maps: Sequence[Maps], K: np.ndarray, cfgs: Sequence,
            ) -> tuple[list, list[S.PeakList], dict[str, float]]:
        """``decode_maps(nets, maps, K, cfgs)`` in a worker; ``Busy`` when ``capacity`` decodes are running
        or waiting already."""
        if not self._slots.acquire(blocking=False):
            raise Busy(f"the server is decoding {self.capacity} requests already ({self.workers} at once): try "
                       "again in a moment")
        from concurrent.futures.process import BrokenProcessPool

        try:
            decoders = [(net.predictor.objects, net.predictor.input_hw) for net in nets]
            return self._pool().submit(_decode_job, decoders, list(maps), np.asarray(K), list(cfgs)).result()
        except BrokenProcessPool:  # a worker died (killed, out of memory): the next decode starts new ones
            self.close()
            raise Busy("a decode worker stopped; try again") from None
        finally:
            self._slots.release()

    def close(self) -> None:
        with self._lock:
            if self._executor is not None:
                self._executor.shutdown(wait=False, cancel_futures=True)
                self._executor = None


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one decode per process: the processes are the parallelism


def _decode_job(decoders: list, maps: list[Maps], K: np.ndarray, cfgs: list):
    """``decode_maps`` in a worker process, on the networks' objects and input sizes (no network)."""
    nets = [SimpleNamespace(predictor=SimpleNamespace(objects=objects, input_hw=hw)) for objects, hw in decoders]
    return decode_maps(nets, maps, K, cfgs)
