"""Training: intermediate supervision at every stage, AdamW, warm-up + cosine schedule, mixed precision on
CUDA, atomic checkpoints with exact resume, and DDP across processes (``torchrun``) on CPU (gloo) or GPU
(nccl).

Resuming continues at the step reached: the shuffling order and every augmentation are functions of
(seed, epoch, index), and the sampler starts inside the epoch where the run stopped, so a resumed run
sees the same samples as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from kppaf_core.learning import checkpoint as ckpt
from kppaf_core.objects import keypoint_set as kps
from kppaf_core.atomic import atomic_open, atomic_write_text
from kppaf_core.config import RunConfig, to_dict
from kppaf_core.learning.dataset import ObjectSpec, PoseDataset

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def dist_info() -> DistInfo:
    """Process rank and count from torchrun's environment (1 process without it)."""
    return DistInfo(int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)),
                    int(os.environ.get("LOCAL_RANK", 0)))


class EpochSampler:
    """Indices of one epoch for one rank: a permutation seeded by (seed, epoch), cut into global batches,
    each split evenly over the ranks, starting at global batch ``start_batch`` (for resuming)."""

    def __init__(self, n: int, batch_size: int, *, seed: int, epoch: int, rank: int, world_size: int,
                 start_batch: int = 0, mix: tuple[Sequence[int], Sequence[float]] | None = None):
        self.n, self.batch_size, self.seed, self.epoch = n, batch_size, seed, epoch
        self.rank, self.world_size, self.start_batch = rank, world_size, start_batch
        self.mix = mix
        if not 0 <= start_batch <= self.batches_per_epoch():
            raise ValueError(f"start_batch {start_batch}: expected 0..{self.batches_per_epoch()} (batches an epoch)")

    def batches_per_epoch(self) -> int:
        return self.n // self.batch_size  # the last partial batch is dropped: every step has a full batch

    def order(self) -> np.ndarray:
        """The epoch's ``(n,)`` frame indices: a permutation, or with ``mix`` (the datasets' sizes and
        weights) ``mixed_order``'s draw."""
        if self.mix is not None:
            return mixed_order(*self.mix, seed=self.seed, epoch=self.epoch)
        return np.random.default_rng([self.seed, self.epoch]).permutation(self.n)

    def __iter__(self) -> Iterator[int]:
        perm = self.order()
        per_rank = self.batch_size // self.world_size
        for b in range(self.start_batch, self.batches_per_epoch()):
            batch = perm[b * self.batch_size : (b + 1) * self.batch_size]
            yield from batch[self.rank * per_rank : (self.rank + 1) * per_rank].tolist()

    def __len__(self) -> int:
        return (self.batches_per_epoch() - self.start_batch) * (self.batch_size // self.world_size)


def snapshot_path(run_dir: Path | str, step: int) -> Path:
    """Where ``--train.snapshot-every`` keeps the checkpoint of ``step``: ``RUN/snapshots/step_NNNNNN.pt``."""
    return Path(run_dir) / "snapshots" / f"step_{step:06d}.pt"


def mix_counts(sizes: Sequence[int], weights: Sequence[float]) -> np.ndarray:
    """Samples an epoch draws from each dataset: ``sum(sizes)`` in all, shared out by ``weights``
    (largest remainders); a dataset without frames gets none."""
    sizes = np.asarray(sizes, np.int64)
    w = np.where(sizes > 0, np.asarray(weights, np.float64), 0.0)
    if not w.sum() > 0:
        raise ValueError(f"mix {list(weights)}: no dataset with frames has a positive weight (sizes {sizes.tolist()})")
    n = int(sizes.sum())
    exact = w / w.sum() * n
    counts = np.floor(exact).astype(np.int64)
    counts[np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]] += 1
    return counts


def mixed_order(sizes: Sequence[int], weights: Sequence[float], *, seed: int, epoch: int) -> np.ndarray:
    """One epoch's frame indices into the datasets laid one after the other (``ConcatFrames``): each dataset
    gives ``mix_counts`` samples, its frames in a fresh permutation, repeated when it has fewer frames than
    its share (a small real set mixed into a large synthetic one), then all shuffled. A function of (seed,
    epoch), as the plain permutation, so a resumed run sees the same samples."""
    counts = mix_counts(sizes, weights)
    starts = np.cumsum([0] + list(sizes))
    parts = []
    for d, (size, count) in enumerate(zip(sizes, counts)):
        if count == 0:
            continue
        rng = np.random.default_rng([seed, epoch, d + 1])
        reps = -(-int(count) // int(size))
        parts.append(starts[d] + np.concatenate([rng.permutation(size) for _ in range(reps)])[:count])
    order = np.concatenate(parts)
    return order[np.random.default_rng([seed, epoch]).permutation(len(order))]


def lr_at(step: int, total: int, cfg) -> float:
    """Learning-rate factor: linear warm-up, then cosine to 5 % (or constant)."""
    if cfg.warmup_steps > 0 and step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    if cfg.schedule == "constant" or total <= cfg.warmup_steps:
        return 1.0
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps))
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress))


def stage_loss(heatmaps: list, pafs: list, hm_gt, paf_gt, *, fg_weight: float = 1.0):
    """Intermediate supervision: the sum over stages of the mean squared error of heatmaps and PAFs.

    With ``fg_weight`` != 1, cells where any keypoint label (heatmaps) or any PAF label is non-zero weigh
    ``fg_weight`` times the others.
    """
    if fg_weight == 1.0:
        w_hm = w_paf = None
    else:
        w_hm = 1 + (fg_weight - 1) * (hm_gt[:, :-1].amax(dim=1, keepdim=True) > 0.01).float()  # (B, 1, Hm, Wm)
        w_paf = 1 + (fg_weight - 1) * (paf_gt.abs().amax(dim=1, keepdim=True) > 0).float()  # (B, 1, Hm, Wm)
    total = 0.0
    for hm, pf in zip(heatmaps, pafs):
        e_hm = (hm.float() - hm_gt) ** 2
        e_paf = (pf.float() - paf_gt) ** 2
        if w_hm is not None:
            e_hm, e_paf = e_hm * w_hm, e_paf * w_paf
        total = total + e_hm.mean() + e_paf.mean()
    return total


def weights_digest(model) -> str:
    """SHA-256 of all parameters and buffers, in state-dict order (equal digests = identical weights)."""
    h = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _collate(items: list[dict]) -> dict:
    import torch

    return {
        "image": torch.from_numpy(np.stack([i["image"] for i in items])),  # (B, 3, H, W)
        "heatmaps": torch.from_numpy(np.stack([i["heatmaps"] for i in items])),  # (B, K+1, Hm, Wm)
        "pafs": torch.from_numpy(np.stack([i["pafs"] for i in items])),  # (B, 2E, Hm, Wm)
    }


def object_specs(sets: Sequence[kps.KeypointSet], obj_ids: Sequence[int]) -> list[ObjectSpec]:
    if len(sets) != len(obj_ids):
        raise ValueError(f"give one keypoint set per object: {len(sets)} sets for {len(obj_ids)} obj_ids")
    return [ObjectSpec.from_keypoint_set(ks, oid) for ks, oid in zip(sets, obj_ids)]


def check_keypoints_on_models(dataset, sets: Sequence[kps.KeypointSet], obj_ids: Sequence[int],
                              tol_mm: float = 2.0) -> None:
    """Refuse keypoints that are not on the dataset's model surface: the usual cause is a keypoint set
    made on a mesh in another frame (the original YCB-Video models vs BOP's ycbv, which are centred on their
    bounding box) or in other units. The error gives the translation that puts the set on the surface when
    one does (see ``surface_offset``)."""
    from kppaf_core.objects.mesh import surface_distance

    for ks, oid in zip(sets, obj_ids):
        try:
            path = dataset.model_path(oid)
            if not Path(path).is_file():
                continue
            mesh = dataset.load_model_mm(oid)
        except Exception:  # a dataset without models: nothing to check against
            continue
        if len(mesh.faces) == 0:  # points only (YCB-Video's points.xyz): no surface to measure against
            log.info("%s: no mesh faces, keypoint set %r not checked against the surface", path, ks.object.name)
            continue
        xyz = ks.xyz()
        dist = surface_distance(mesh, xyz)
        if dist.max() <= tol_mm:
            continue
        worst = int(np.argmax(dist))
        msg = (f"keypoint set {ks.object.name!r}: keypoints[{worst}] is {dist[worst]:.1f} mm from the surface of "
               f"{path} (obj_id {oid}, in mm)")
        t, residual = surface_offset(mesh, xyz)
        if residual <= tol_mm:
            tx, ty, tz = (f"{v:.1f}" for v in t)
            msg += (f"; moved by [{tx}, {ty}, {tz}] mm (a translation, {np.linalg.norm(t):.1f} mm) every keypoint "
                    f"lies within {residual:.1f} mm of it: the set was made on a mesh in another model frame (e.g. "
                    f"BOP's ycbv models, centred on their bounding box, vs the original YCB-Video models of a "
                    f"YCB-Video root). Make the set on a mesh in the frame of the dataset's poses: the dataset's own "
                    f"model ({path}) or one in its frame")
        else:
            msg += (f"; no translation puts it on that surface (best: {residual:.1f} mm off): the set was made on "
                    f"another object, or in other units or another frame. Make it on the dataset's model "
                    f"(kppaf fps {path} --out ...)")
        raise ValueError(msg)


def surface_offset(mesh, pts_mm: np.ndarray, *, iterations: int = 30) -> tuple[np.ndarray, float]:
    """The translation ``t`` (3,) mm that best puts ``pts_mm`` (N, 3) on the surface of ``mesh`` (mm), and the
    largest distance (mm) of ``pts_mm + t`` from it after: translation-only ICP from the offset between the
    centres of their bounding boxes (keypoints spread over a surface span about its box)."""
    from kppaf_core.objects.mesh import surface_distance

    import trimesh

    pts = np.asarray(pts_mm, dtype=np.float64).reshape(-1, 3)
    lo, hi = np.asarray(mesh.bounds, dtype=np.float64)
    candidates = [np.zeros(3), (lo + hi) / 2 - (pts.min(0) + pts.max(0)) / 2]
    best_t, best_r = np.zeros(3), np.inf
    for t in candidates:
        for _ in range(iterations):
            closest, _, _ = trimesh.proximity.closest_point(mesh, pts + t)
            step = np.mean(closest - (pts + t), axis=0)
            t = t + step
            if np.linalg.norm(step) < 1e-3:
                break
        r = float(surface_distance(mesh, pts + t).max())
        if r < best_r:
            best_t, best_r = t, r
    return best_t, best_r


def training_frames(dataset, cfg: RunConfig) -> Sequence:
    """The frames of ``cfg.train_split`` that show one of the run's objects (a lazy ``FrameIndex``)."""
    from kppaf_core.learning.dataset import training_frames as frames_showing

    return frames_showing(dataset, cfg.train_split, cfg.obj_ids)


def all_training_frames(ds, cfg: RunConfig) -> tuple[Sequence, list[int]]:
    """The frames of the run's dataset (``ds``, open) and of each of its ``extra_datasets``, one after the
    other (``ConcatFrames`` when there are extra datasets), and the number from each. An extra dataset with
    no frame of the run's objects is an error naming it."""
    from kppaf_core.data.layout import open_dataset
    from kppaf_core.learning.dataset import ConcatFrames
    from kppaf_core.learning.dataset import training_frames as frames_showing

    first = training_frames(ds, cfg)
    if not cfg.extra_datasets:
        return first, [len(first)]
    parts = [first]
    for src in cfg.extra_datasets:
        extra = open_dataset(src.dataset, layout=src.layout)
        frames = frames_showing(extra, src.split, cfg.obj_ids)
        if not len(frames):
            raise ValueError(f"{src.dataset} split {src.split!r}: no frame shows obj_ids {list(cfg.obj_ids)}")
        parts.append(frames)
    return ConcatFrames(parts), [len(p) for p in parts]


# Data fields added after feature caches were first written: at their defaults they stay out of the key, so
# that the caches of runs without them stay valid.
_LATER_DATA_FIELDS = {"native_crops": False}


def _cache_key(train_set: PoseDataset, copies: int, shape: tuple, trunk_digest: str) -> str:
    """What a feature cache depends on: the frames (their images), the augmentation (seed and data config),
    the label rule for occluded keypoints, the input size, the copies and the frozen weights."""
    frames = [str(train_set.frames[i].rgb_path) for i in range(len(train_set))]
    doc = {"frames": frames, "seed": train_set.seed, "copies": copies, "shape": list(shape),
           "data": {k: v for k, v in to_dict(train_set.data).items()
                    if k != "mix" and not (k in _LATER_DATA_FIELDS and v == _LATER_DATA_FIELDS[k])},
           "labels": {k: v for k, v in to_dict(train_set.labels).items() if k in ("stride", "occluded",
                                                                                 "occlusion_tol_mm")},
           "objects": [[o.obj_id, o.xyz_mm.tolist()] for o in train_set.objects], "trunk": trunk_digest}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


class FeatureCache:
    """The frozen layers' features of ``copies`` augmented versions of every training frame, computed once
    (``train.feature_cache``): copy ``a`` is the dataset's augmentation of epoch ``a``, so epoch ``e`` trains
    on copy ``e mod copies``. Features are kept as float16 ``(copies, N, C, H/8, W/8)`` (or the frozen cut's
    stride), with each sample's keypoints for its labels (drawn at each step, a millisecond each)."""

    def __init__(self, train_set: PoseDataset, trunk, *, copies: int, limit_mb: int, device: str,
                 batch: int = 16, progress: bool = False, path: Path | None = None, trunk_digest: str = ""):
        import torch

        n = len(train_set)
        with torch.no_grad():
            probe = trunk(torch.zeros((1, 3, *train_set.data.input_hw), device=device))
        shape = tuple(probe.shape[1:])  # (C, h, w)
        need_mb = copies * n * int(np.prod(shape)) * 2 / 2**20
        if need_mb > limit_mb:
            raise ValueError(f"train.feature_cache {copies}: {copies} copies of {n} frames' features {shape} take "
                             f"{need_mb:.0f} MiB, more than train.feature_cache_mb {limit_mb}; give fewer copies, "
                             f"fewer frames (train.max_train_frames) or a larger limit")
        self.copies, self.n, self.shape, self.mb = copies, n, shape, need_mb
        self.keypoints: list[list] = [[None] * n for _ in range(copies)]
        self.loaded_from = None
        key = _cache_key(train_set, copies, shape, trunk_digest) if path is not None else ""
        if path is not None and Path(path).is_file() and self._load(Path(path), key, train_set):
            self.loaded_from = Path(path)
            return
        self.features = torch.empty((copies, n, *shape), dtype=torch.float16)
        self._compute(train_set, trunk, device=device, batch=batch, progress=progress)
        if path is not None:
            self._save(Path(path), key)

    def _load(self, path: Path, key: str, train_set: PoseDataset) -> bool:
        """The cache from ``path`` if it was made for ``key`` (False otherwise: it is computed anew)."""
        import torch

        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["key"]) != key:
                    log.warning("%s: a feature cache of other frames, augmentation or weights: computed anew", path)
                    return False
                feats, counts, uv, vis = z["features"], z["counts"], z["uv"], z["visible"]
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: not a readable feature cache ({e}); remove it or give another "
                             "train.feature_cache_file") from None
        self.features = torch.from_numpy(feats)
        edges = [spec.edges for spec in train_set.objects]
        i0 = 0
        for a in range(self.copies):
            for i in range(self.n):
                per_class = []
                for c, count in enumerate(counts[a, i]):
                    per_class.append((uv[i0 : i0 + count], vis[i0 : i0 + count], edges[c]))
                    i0 += int(count)
                self.keypoints[a][i] = per_class
        log.info("feature cache loaded from %s", path)
        return True

    def _save(self, path: Path, key: str) -> None:
        counts = np.array([[[len(uv) for uv, _, _ in pc] for pc in copy] for copy in self.keypoints])  # (A, N, C)
        flat = [x for copy in self.keypoints for pc in copy for x in pc]
        k = flat[0][0].shape[1] if flat else 0
        uv = np.concatenate([f[0].reshape(-1, k, 2) for f in flat]) if flat else np.zeros((0, 0, 2))
        vis = np.concatenate([f[1].reshape(-1, k) for f in flat]) if flat else np.zeros((0, 0), bool)
        with atomic_open(path, "wb") as f:
            np.savez(f, key=np.array(key), features=self.features.numpy(), counts=counts, uv=uv, visible=vis)
        log.info("feature cache written to %s", path)

    def _compute(self, train_set: PoseDataset, trunk, *, device: str, batch: int, progress: bool) -> None:
        import torch

        copies, n, need_mb = self.copies, self.n, self.mb
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=copies * n, unit="frame", desc=f"feature cache ({need_mb:.0f} MiB)", dynamic_ncols=True)
        epoch = train_set.epoch
        try:
            for a in range(copies):
                train_set.set_epoch(a)
                for i0 in range(0, n, batch):
                    idx = range(i0, min(n, i0 + batch))
                    imgs = []
                    for i in idx:
                        img, per_class = train_set.sample(i)
                        imgs.append(img)
                        self.keypoints[a][i] = per_class
                    x = torch.from_numpy(np.stack(imgs)).to(device)  # (b, 3, H, W)
                    with torch.no_grad():
                        self.features[a, i0 : i0 + len(idx)] = trunk(x).to("cpu", torch.float16)
                    if bar is not None:
                        bar.update(len(idx))
        finally:
            train_set.set_epoch(epoch)
            if bar is not None:
                bar.close()

    def batch(self, train_set: PoseDataset, epoch: int, indices: Sequence[int]) -> dict:
        """Features ``(B, C, h, w) float32`` and labels of the samples ``indices`` for ``epoch``."""
        import torch

        a = epoch % self.copies
        labels = [train_set.render(self.keypoints[a][i]) for i in indices]
        return {"features": self.features[a, list(indices)].float(),
                "heatmaps": torch.from_numpy(np.stack([h for h, _ in labels])),  # (B, K+1, Hm, Wm)
                "pafs": torch.from_numpy(np.stack([p for _, p in labels]))}  # (B, 2E, Hm, Wm)


def average_checkpoints(paths: Sequence[Path | str], *, dataset: Path | str | None = None, bn_frames: int = 256,
                        seed: int = 0) -> dict:
    """The mean of the weights of several checkpoints of one network (a "model soup", as in SWA), with the
    batch-norm statistics computed again on ``bn_frames`` augmented training frames (the mean of the runs'
    statistics does not describe the averaged network). Runs that share a start, e.g. one run extended in two
    ways, average well; unrelated runs do not.

    Args:
        paths: run folders or checkpoint files, all of the same network and objects.
        dataset: the training set (default: the last checkpoint's ``dataset``, relative to the current folder).
        bn_frames: training frames (of its ``train_split``) for the batch-norm statistics.
        seed: which frames, and their augmentation.

    Returns:
        The averaged ``state_dict``.

    Raises:
        ValueError: fewer than two checkpoints, another network or other objects than the last one's (names
            the file), or the training set is not there.
    """
    import torch

    from kppaf_core.data.layout import open_dataset
    from kppaf_core.learning.model import OpenPoseNet

    if len(paths) < 2:
        raise ValueError(f"averaging needs two or more checkpoints, got {len(paths)}")
    cs = [ckpt.load(p) for p in paths]
    base = cs[-1]

    def objects_of(c) -> tuple:
        return tuple(c.config.obj_ids), [ks.object.name for ks in c.keypoint_sets]

    for p, c in zip(paths, cs):
        if to_dict(c.config)["model"] != to_dict(base.config)["model"] or objects_of(c) != objects_of(base):
            raise ValueError(f"{p}: another network or other objects than {paths[-1]}: only checkpoints of one "
                             "network average")
    state = {}
    for k, v in base.state["model"].items():
        state[k] = (torch.stack([c.state["model"][k].float() for c in cs]).mean(0).to(v.dtype)
                    if v.is_floating_point() else v.clone())
    model = OpenPoseNet(base.config.model)
    model.load_state_dict(state)
    if not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules()):
        return model.state_dict()
    root = Path(dataset if dataset is not None else base.config.dataset)
    if not root.is_dir():
        raise ValueError(f"{root}: the training set of {paths[-1]} is not there (paths are relative to the current "
                         "folder); give --dataset")
    cfg = base.config
    frames = training_frames(open_dataset(root, layout=cfg.layout), cfg)
    if not frames:
        raise ValueError(f"{root} split {cfg.train_split!r}: no frame shows obj_ids {list(cfg.obj_ids)}")
    data = PoseDataset(frames, object_specs(base.keypoint_sets, cfg.obj_ids), data=cfg.data, labels=cfg.labels,
                       train=True, seed=seed)
    idx = np.random.default_rng(seed).permutation(len(frames))[:bn_frames]
    batches = (_collate([data[int(j)] for j in idx[i : i + 8]])["image"] for i in range(0, len(idx), 8))
    with torch.no_grad():
        torch.optim.swa_utils.update_bn(batches, model)
    return model.state_dict()


def train(cfg: RunConfig, keypoint_sets: Sequence[kps.KeypointSet], out_dir: Path, *, device: str = "cpu",
          resume: bool = False, progress: bool = False) -> dict:
    """Train a model; returns the final metrics. ``out_dir`` receives ``checkpoint.pt``, ``config.json``,
    ``log.jsonl``, and per rank ``rank<r>.json`` (samples per step, final weights digest)."""
    import torch
    import torch.distributed as tdist
    from torch.utils.data import DataLoader

    from kppaf_core.data.layout import open_dataset
    from kppaf_core.learning.model import OpenPoseNet

    di = dist_info()
    tc = cfg.train
    if tc.batch_size % di.world_size:
        raise ValueError(f"batch_size {tc.batch_size} must be divisible by the {di.world_size} processes")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError("--device cuda asked for, but torch sees no CUDA device")
    if di.world_size > 1:
        if device.startswith("cuda"):
            device = f"cuda:{di.local_rank}"
            torch.cuda.set_device(di.local_rank)
        tdist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    out_dir = Path(out_dir)
    created = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        return _train(cfg, list(keypoint_sets), out_dir, device, resume, progress, di, open_dataset, OpenPoseNet,
                      DataLoader)
    except BaseException:
        if created and di.is_main and not (out_dir / ckpt.CHECKPOINT_NAME).exists():
            # A run refused (or stopped) before its first checkpoint leaves no --out folder behind: only
            # what it wrote itself is removed, and the folder when that leaves it empty.
            for name in ("config.json", "log.jsonl", *(p.name for p in out_dir.glob("rank*.json"))):
                (out_dir / name).unlink(missing_ok=True)
            try:
                out_dir.rmdir()
            except OSError:  # something else is in it: kept
                pass
        raise
    finally:
        if di.world_size > 1 and tdist.is_initialized():
            tdist.destroy_process_group()


def _train(cfg, sets, out_dir, device, resume, progress, di, open_dataset, OpenPoseNet, DataLoader):
    import torch
    import torch.distributed as tdist
    from torch.nn.parallel import DistributedDataParallel

    tc = cfg.train
    objects = object_specs(sets, cfg.obj_ids)
    for spec in objects:
        if spec.num_keypoints != cfg.model.num_keypoints or len(spec.edges) != cfg.model.num_edges:
            raise ValueError(
                f"obj_id {spec.obj_id}: its keypoint set has {spec.num_keypoints} keypoints and {len(spec.edges)} "
                f"edges but the model is configured for {cfg.model.num_keypoints} and {cfg.model.num_edges}")
    if cfg.model.num_classes != len(objects):
        raise ValueError(f"model.num_classes {cfg.model.num_classes} != {len(objects)} objects")
    ds = open_dataset(cfg.dataset, layout=cfg.layout)
    check_keypoints_on_models(ds, sets, cfg.obj_ids)
    for src in cfg.extra_datasets:
        check_keypoints_on_models(open_dataset(src.dataset, layout=src.layout), sets, cfg.obj_ids)
    frames, sizes = all_training_frames(ds, cfg)
    if tc.max_train_frames is not None:
        if cfg.extra_datasets:
            raise ValueError("train.max_train_frames cuts one dataset; with extra datasets use their splits")
        frames = frames[: tc.max_train_frames]
        sizes = [len(frames)]
    if len(frames) < tc.batch_size:
        raise ValueError(f"{cfg.dataset} split {cfg.train_split!r}: {len(frames)} frames show obj_ids "
                         f"{list(cfg.obj_ids)}, fewer than one batch of {tc.batch_size}")
    if cfg.data.native_crops and not cfg.decode.input_hw:
        # Trained on crops at the frames' own resolution: the run predicts on whole frames at it.
        from kppaf_core.learning.dataset import native_input_hw

        hw = native_input_hw(frames[0].load_rgb().shape[:2], cfg.labels.stride)
        cfg = dataclasses.replace(cfg, decode=dataclasses.replace(cfg.decode, input_hw=hw))
        log.info("data.native_crops: the run predicts on the whole frame, decode.input_hw %s", list(hw))
    train_set = PoseDataset(frames, objects, data=cfg.data, labels=cfg.labels, train=True, seed=tc.seed)

    torch.manual_seed(tc.seed)
    model = OpenPoseNet(cfg.model)
    if not resume and cfg.init is not None:  # fine-tuning: every weight from the checkpoint
        start = ckpt.load(cfg.init, map_location="cpu")
        if to_dict(start.config.model) != to_dict(cfg.model) or tuple(start.config.obj_ids) != tuple(cfg.obj_ids):
            raise ValueError(f"{start.path}: init checkpoint has model {start.config.model} for obj_ids "
                             f"{list(start.config.obj_ids)}; this run has {cfg.model} for {list(cfg.obj_ids)}")
        ckpt.load_weights(model, start)
        log.info("weights from %s (step %d)", start.path, start.step)
    elif not resume:  # a resumed run loads all its weights below; a new one may start from ImageNet's
        from kppaf_core.learning.model import initialise_backbone

        initialise_backbone(model)
    model = model.to(device)
    split = None
    if tc.freeze != "none":
        from kppaf_core.learning.model import frozen_split

        split = frozen_split(model, tc.freeze)
        for m in split.frozen:
            m.requires_grad_(False)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=tc.lr,
                            weight_decay=tc.weight_decay)
    steps_per_epoch = len(frames) // tc.batch_size
    total_steps = tc.max_steps if tc.max_steps is not None else tc.epochs * steps_per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_at(s, total_steps, tc))
    use_amp = tc.amp and device.startswith("cuda")
    step, epoch, metrics = 0, 0, {}
    epoch_start = 0  # the step at which the current epoch began
    path = out_dir / ckpt.CHECKPOINT_NAME
    if resume:
        c = ckpt.load(path, map_location="cpu")
        saved, asked = to_dict(c.config), to_dict(cfg)
        for k in ("max_steps", "snapshot_every"):  # a run may be extended, and keep snapshots from now on
            saved["train"].pop(k), asked["train"].pop(k)
        if saved != asked:
            raise ValueError(f"{path}: --resume with another config than the run's; use a new --out")
        ckpt.load_weights(model, c)
        opt.load_state_dict(c.state["optimizer"])
        sched.load_state_dict(c.state["scheduler"])
        step, epoch, metrics = c.step, c.epoch, c.metrics
        # The step at which the checkpoint's epoch began (older checkpoints: epochs of today's length).
        epoch_start = int(c.state.get("epoch_start_step", epoch * steps_per_epoch))
        if not 0 <= step - epoch_start <= steps_per_epoch:
            log.warning("%s: the training split has %d frames now (%d steps an epoch), not what epoch %d began "
                        "with: epoch %d starts again at its first batch", path, len(frames), steps_per_epoch,
                        epoch, epoch)
            epoch_start = step
        log.info("resumed %s at step %d (epoch %d)", path, step, epoch)
    elif path.exists():
        raise ValueError(f"{path} exists: pass --resume to continue that run, or choose another --out")
    if di.is_main:
        atomic_write_text(out_dir / "config.json", json.dumps(to_dict(cfg), indent=2, allow_nan=False) + "\n")
    # DDP wraps the whole network's forward; a frozen run calls its trained part directly, so it averages the
    # gradients over the processes itself.
    net = DistributedDataParallel(model) if di.world_size > 1 and split is None else model
    trained = [p for p in model.parameters() if p.requires_grad]

    def save(metrics_now: dict) -> None:
        if di.is_main:
            ckpt.save(path, config=cfg, keypoint_sets=sets, step=step, epoch=epoch, metrics=metrics_now,
                      state={"model": model.state_dict(), "optimizer": opt.state_dict(),
                             "scheduler": sched.state_dict(), "epoch_start_step": epoch_start})
            if tc.snapshot_every and step % tc.snapshot_every == 0:
                snapshot = snapshot_path(out_dir, step)
                snapshot.parent.mkdir(exist_ok=True)
                with atomic_open(snapshot, "wb") as f:
                    f.write(path.read_bytes())

    bar = None
    if progress and di.is_main:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, initial=step, unit="step", dynamic_ncols=True)
    samples_per_step = tc.batch_size // di.world_size
    cache = None
    if split is not None and tc.feature_cache:
        for m in split.frozen:
            m.eval()
        digest = hashlib.sha256(b"".join(p.detach().cpu().numpy().tobytes() for m in split.frozen
                                         for p in m.state_dict().values())).hexdigest()
        cache = FeatureCache(train_set, split.trunk, copies=tc.feature_cache, limit_mb=tc.feature_cache_mb,
                             device=device, progress=progress and di.is_main, trunk_digest=digest,
                             path=Path(tc.feature_cache_file) if tc.feature_cache_file and di.is_main else None)
        log.info("feature cache: %d copies of %d frames, %s each, %.0f MiB", cache.copies, cache.n, cache.shape,
                 cache.mb)
    mix = (sizes, cfg.data.mix) if cfg.data.mix else None
    log_file = out_dir / "log.jsonl"
    if di.is_main and resume:
        _truncate_log(log_file, step)
    while step < total_steps:
        start_batch = step - epoch_start
        if start_batch >= steps_per_epoch:
            epoch, epoch_start = epoch + 1, step
            continue
        train_set.set_epoch(epoch)
        sampler = EpochSampler(len(frames), tc.batch_size, seed=tc.seed, epoch=epoch, rank=di.rank,
                               world_size=di.world_size, start_batch=start_batch, mix=mix)
        if cache is None:
            loader = DataLoader(train_set, batch_size=samples_per_step, sampler=sampler,
                                num_workers=tc.num_workers, collate_fn=_collate, drop_last=True,
                                persistent_workers=False)
        else:
            order = list(sampler)
            loader = (cache.batch(train_set, epoch, order[i : i + samples_per_step])
                      for i in range(0, len(order) - samples_per_step + 1, samples_per_step))
        net.train()
        if split is not None:  # frozen layers keep their batch-norm statistics
            for m in split.frozen:
                m.eval()
        t_last, seen, epoch_done = time.perf_counter(), 0, False
        # Shown from 1 (the bar and the printed lines alike); the checkpoint and log.jsonl keep the index.
        shown_epoch = epoch + 1
        shown_epochs = epoch + math.ceil((total_steps - epoch_start) / steps_per_epoch)
        for batch in _batches(loader):
            hm_gt = batch["heatmaps"].to(device, non_blocking=True)
            paf_gt = batch["pafs"].to(device, non_blocking=True)
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
                if cache is not None:
                    x = batch["features"].to(device, non_blocking=True)
                    heatmaps, pafs = split.rest(x)
                elif split is not None:
                    x = batch["image"].to(device, non_blocking=True)
                    with torch.no_grad():
                        f = split.trunk(x)
                    heatmaps, pafs = split.rest(f)
                else:
                    x = batch["image"].to(device, non_blocking=True)
                    heatmaps, pafs = net(x)
            loss = stage_loss(heatmaps, pafs, hm_gt, paf_gt, fg_weight=tc.fg_weight)
            _check_finite(loss, step + 1, path, di)  # before the step: the weights and checkpoint stay good
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if split is not None and di.world_size > 1:
                for p in trained:
                    if p.grad is not None:
                        tdist.all_reduce(p.grad)
                        p.grad /= di.world_size
            opt.step()
            sched.step()
            step += 1
            seen += x.shape[0] * di.world_size
            loss_value = float(loss.detach())
            if bar is not None:
                dt = time.perf_counter() - t_last
                bar.set_postfix(epoch=f"{shown_epoch}/{shown_epochs}", loss=f"{loss_value:.4g}",
                                img_s=f"{seen / max(dt, 1e-9):.1f}")
                bar.update(1)
            if di.is_main:
                with open(log_file, "a") as f:
                    f.write(json.dumps({"step": step, "epoch": epoch, "loss": loss_value,
                                        "lr": sched.get_last_lr()[0]}, allow_nan=False) + "\n")
            if (step % tc.checkpoint_every == 0 or (tc.snapshot_every and step % tc.snapshot_every == 0)) \
                    and step < total_steps:
                save(metrics)
            if step >= total_steps:
                break
        else:
            epoch, epoch_start, epoch_done = epoch + 1, step, True
        steps_in_epoch = steps_per_epoch if epoch_done else step - epoch_start
        metrics = dict(metrics)
        metrics["loss"] = loss_value
        if di.is_main and tc.val_frames > 0 and cfg.val_split and (step >= total_steps or epoch_done):
            metrics["val"] = validate(model, objects, ds, cfg, device)
            log.info("step %d: validation %s", step, metrics["val"])
            with open(log_file, "a") as f:
                val = {k: v if math.isfinite(v) else None for k, v in metrics["val"].items()}  # JSON has no NaN
                f.write(json.dumps({"step": step, "epoch": epoch, "val": val}, allow_nan=False) + "\n")
            if bar is not None:
                bar.write(_epoch_line(shown_epoch, shown_epochs, steps_in_epoch, steps_per_epoch, step, metrics["val"]))
        save(metrics)
        if di.world_size > 1:
            tdist.barrier()
    if bar is not None:
        bar.close()
    if di.world_size > 1:
        # Parameters are identical on every rank (DDP averages gradients); batch-norm running statistics are
        # each rank's own: take rank 0's, which the checkpoint holds.
        for buf in model.buffers():
            tdist.broadcast(buf, 0)
    rank_info = {"rank": di.rank, "world_size": di.world_size, "samples_per_step": samples_per_step,
                 "effective_batch": samples_per_step * di.world_size, "step": step,
                 "weights_sha256": weights_digest(model)}
    (out_dir / f"rank{di.rank}.json").write_text(json.dumps(rank_info, indent=2, allow_nan=False) + "\n")
    return metrics


class NonFiniteLoss(ValueError):
    """The training loss became NaN or infinite: the run stops, its last checkpoint (if any) untouched."""


def _check_finite(loss, step: int, path: Path, di: DistInfo) -> None:
    """Stop at the first non-finite loss, on every process together (DDP ranks would wait on each other)."""
    import torch

    bad = ~torch.isfinite(loss.detach().float())
    if di.world_size > 1:
        import torch.distributed as tdist

        bad = bad.to(torch.int32)
        tdist.all_reduce(bad, op=tdist.ReduceOp.MAX)
    if bool(bad):
        kept = (f"the last good checkpoint is kept: {path}" if path.exists()
                else "no checkpoint was written")
        raise NonFiniteLoss(f"step {step}: the loss is {float(loss.detach())} (not finite): training stopped; {kept}. "
                            "Weights that are already NaN (--init), a too high --train.lr or bad labels cause this")


def _batches(loader) -> Iterator:
    """The loader's batches; an error in a worker process is raised as the worker raised it, its own
    one-line message (torch's DataLoader re-raises it with the worker's whole traceback as the message)."""
    it = iter(loader)
    while True:
        try:
            batch = next(it)
        except StopIteration:
            return
        except Exception as err:
            text = str(err)
            if "in DataLoader worker process" not in text or "Original Traceback" not in text:
                raise
            last = text.rstrip().splitlines()[-1]
            name = f"{type(err).__module__}.{type(err).__qualname__}: "
            if not last.startswith(name):
                raise
            try:
                own = type(err)(last[len(name):])
            except Exception:  # an error class built otherwise: torch's message as it is
                raise err from None
            raise own from None
        yield batch


def _epoch_line(shown: int, shown_total: int, steps_in: int, steps_per_epoch: int, step: int,
                val: dict[str, float]) -> str:
    """The line printed after an epoch's validation, e.g. ``epoch 2/2 (2 of 3 steps), step 5: ADD 4.1, ...``:
    epochs counted from 1, as on the progress bar; a last epoch cut short by the step budget says so."""
    part = "" if steps_in >= steps_per_epoch else f" ({steps_in} of {steps_per_epoch} steps)"
    return f"epoch {shown}/{shown_total}{part}, step {step}: " + ", ".join(f"{k} {v:.1f}" for k, v in val.items())


def _truncate_log(log_file: Path, step: int) -> None:
    """Drop the log lines of steps after ``step`` (run after the checkpoint a resumed run starts from, by a
    process killed before its next checkpoint), so that the resumed run logs each step once."""
    if not log_file.is_file():
        return
    kept = []
    for line in log_file.read_text(encoding="utf-8").splitlines():
        try:
            if int(json.loads(line)["step"]) > step:
                continue
        except (ValueError, KeyError, TypeError):  # a line cut by the kill: dropped too
            continue
        kept.append(line + "\n")
    atomic_write_text(log_file, "".join(kept))


def validate(model, objects: Sequence[ObjectSpec], dataset, cfg: RunConfig, device: str) -> dict[str, float]:
    """ADD(-S) and 2D-projection AuC of the current model on the first ``val_frames`` frames of the
    validation split."""
    from kppaf_core.evaluation.evaluate import evaluate_frames
    from kppaf_core.inference.predict import Predictor

    frames = []
    for f in dataset.frames(cfg.val_split):
        if any(i.obj_id in cfg.obj_ids for i in f.instances):
            frames.append(f)
        if len(frames) >= cfg.train.val_frames:
            break
    if not frames:
        return {}
    predictor = Predictor(model, objects, input_hw=cfg.data.input_hw, decode_cfg=cfg.decode, device=device)
    try:
        result = evaluate_frames(predictor, frames, dataset)
    finally:
        model.train()
    return result.summary()
