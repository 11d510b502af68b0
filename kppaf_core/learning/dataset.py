"""Training samples from BOP frames: the image at the network's input resolution, augmented, with the
heatmap and PAF labels of every instance of the trained object classes.

Geometry: each frame is letterboxed into ``input_hw`` (aspect kept, centred), then, when augmenting, warped
by a random similarity (scale, in-plane rotation, translation) about the input's centre. The same 2x3
affine maps the projected keypoints, so keypoint identity is kept (no flips: a mirrored image would swap
left and right keypoints). Symmetric objects are labelled from their canonical pose, chosen for the
rotation the augmented image shows (the in-plane rotation is a rotation of the camera about its z axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from kppaf_core.config import DataConfig, LabelConfig
from kppaf_core.data.frame_index import FrameIndex
from kppaf_core.geometry import apply_affine, compose, project
from kppaf_core.learning.labels import label_visibility, render_labels_multi


@dataclass(frozen=True)
class ObjectSpec:
    """One trained object class: its keypoints, PAF edges and symmetries (all in the model frame, mm)."""

    obj_id: int
    xyz_mm: np.ndarray  # (K, 3)
    edges: np.ndarray  # (E, 2)
    symmetries_discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))  # (N, 4, 4)
    symmetries_continuous: tuple = ()

    @classmethod
    def from_keypoint_set(cls, ks: "KeypointSet", obj_id: int | None = None) -> "ObjectSpec":  # noqa: F821
        from kppaf_core.objects.symmetry import continuous_from_bop

        oid = obj_id if obj_id is not None else ks.object.obj_id
        if oid is None:
            raise ValueError(f"keypoint set {ks.object.name!r} has no object.obj_id: give the obj_id")
        cont = continuous_from_bop([s.model_dump() for s in ks.symmetries_continuous])
        return cls(obj_id=int(oid), xyz_mm=ks.xyz(), edges=ks.edge_array(),
                   symmetries_discrete=ks.discrete_symmetries(), symmetries_continuous=tuple(cont))

    @property
    def num_keypoints(self) -> int:
        return len(self.xyz_mm)

    @property
    def symmetric(self) -> bool:
        return len(self.symmetries_discrete) > 0 or len(self.symmetries_continuous) > 0


def channel_slices(objects: Sequence[ObjectSpec]) -> list[tuple[slice, slice]]:
    """Each object's channels in a network's output, in ``objects``' order: ``(heatmap channels, PAF
    channels)``. The heatmaps stack every object's K channels (the shared background last), the PAFs every
    object's 2E channels."""
    out, k0, e0 = [], 0, 0
    for o in objects:
        out.append((slice(k0, k0 + o.num_keypoints), slice(e0, e0 + 2 * len(o.edges))))
        k0 += o.num_keypoints
        e0 += 2 * len(o.edges)
    return out


def letterbox(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> np.ndarray:
    """The 2x3 affine that fits an image of ``image_hw`` into ``input_hw``, aspect kept, centred."""
    h, w = image_hw
    hi, wi = input_hw
    s = min(hi / h, wi / w)
    # Pixel centres map to pixel centres: x' + 0.5 = s (x + 0.5) + offset.
    ox = (wi - s * w) / 2 + 0.5 * s - 0.5
    oy = (hi - s * h) / 2 + 0.5 * s - 0.5
    return np.array([[s, 0, ox], [0, s, oy]], dtype=np.float64)


def random_similarity(rng: np.random.Generator, input_hw: tuple[int, int], cfg: DataConfig, *,
                      zoom: float = 1.0) -> tuple[np.ndarray, float]:
    """A random similarity about the input's centre and its rotation angle (radians, image-plane).

    ``zoom`` > 1 (native crops): the random scale is multiplied by it and the shift reaches every part of
    the zoomed image, at least ``translate_frac`` of the input. The draws from ``rng`` are the same for
    every ``zoom``."""
    hi, wi = input_hw
    s = zoom * math.exp(rng.uniform(math.log(cfg.scale_range[0]), math.log(cfg.scale_range[1])))
    a = math.radians(rng.uniform(-cfg.rotate_deg, cfg.rotate_deg))
    if zoom == 1.0:
        tx, ty = rng.uniform(-cfg.translate_frac, cfg.translate_frac, size=2) * (wi, hi)
    else:
        reach = np.maximum(cfg.translate_frac, (s - 1) / 2) * np.array([wi, hi])
        tx, ty = rng.uniform(-1.0, 1.0, size=2) * reach
    c, sn = math.cos(a) * s, math.sin(a) * s
    cx, cy = (wi - 1) / 2, (hi - 1) / 2
    # x' = s R (x - c) + c + t, with R rotating the image content by +a (x right, y down).
    M = np.array([[c, -sn], [sn, c]])
    off = np.array([cx, cy]) - M @ np.array([cx, cy]) + (tx, ty)
    return np.hstack([M, off[:, None]]), a


def native_zoom(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> float:
    """How much the letterbox of ``image_hw`` into ``input_hw`` must be magnified to show the image at its
    own resolution (1 where the image fits the input)."""
    h, w = image_hw
    return max(1.0, h / input_hw[0], w / input_hw[1])  # the letterbox shrinks by min(hi / h, wi / w)


def native_input_hw(image_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    """The network input that holds a whole ``image_hw`` frame at its own resolution: its size rounded up to
    multiples of ``stride``."""
    return tuple(int(math.ceil(n / stride)) * stride for n in image_hw)


def colour_jitter(img: np.ndarray, rng: np.random.Generator, cfg: DataConfig) -> np.ndarray:
    """Brightness, contrast and saturation jitter on ``(H, W, 3) float32`` in [0, 1]."""
    b = 1 + rng.uniform(-cfg.brightness, cfg.brightness)
    c = 1 + rng.uniform(-cfg.contrast, cfg.contrast)
    s = 1 + rng.uniform(-cfg.saturation, cfg.saturation)
    img = img * b
    mean = img.mean()
    img = (img - mean) * c + mean
    grey = img.mean(axis=2, keepdims=True)
    img = (img - grey) * s + grey
    return np.clip(img, 0, 1)


def rotate_hue(img: np.ndarray, degrees: float) -> np.ndarray:
    """``(..., 3)`` RGB turned about the grey axis by ``degrees``: grey stays, each pixel keeps its mean and
    its distance from grey (120 degrees turns red into green, green into blue)."""
    a = math.radians(degrees)
    axis = np.full(3, 1 / math.sqrt(3))
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = math.cos(a) * np.eye(3) + math.sin(a) * cross + (1 - math.cos(a)) * np.outer(axis, axis)  # Rodrigues
    return (img @ R.T.astype(np.float32)).astype(np.float32)


def camera_effects(img: np.ndarray, rng: np.random.Generator, cfg: DataConfig) -> np.ndarray:
    """Hue rotation, per-channel gain, Gaussian blur and sensor noise on ``(H, W, 3) float32`` in [0, 1],
    each where ``cfg`` turns it on: the real camera's look that renders lack. Draws from ``rng`` only for the
    effects that are on, so that runs without them see the same augmentation as before they existed."""
    import cv2

    if not (cfg.hue_deg > 0 or cfg.channel_gain > 0 or cfg.blur_fraction > 0 or cfg.noise_std > 0):
        return img
    if cfg.hue_deg > 0:
        img = rotate_hue(img, rng.uniform(-cfg.hue_deg, cfg.hue_deg))
    if cfg.channel_gain > 0:
        img = img * (1 + rng.uniform(-cfg.channel_gain, cfg.channel_gain, size=3)).astype(np.float32)
    if cfg.blur_fraction > 0 and rng.random() < cfg.blur_fraction:
        sigma = rng.uniform(cfg.blur_sigma_px / 3, cfg.blur_sigma_px)
        img = cv2.GaussianBlur(np.ascontiguousarray(img, np.float32), (0, 0), sigma)
    if cfg.noise_std > 0:
        std = rng.uniform(0, cfg.noise_std)
        img = img + rng.normal(0, std, size=img.shape).astype(np.float32)
    return np.clip(img, 0, 1).astype(np.float32)


def frame_keypoints(frame: "Frame", spec: ObjectSpec, *, R_aug_cam: np.ndarray | None = None,  # noqa: F821
                    min_visib_fract: float = 0.0) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Projected keypoints of every instance of ``spec`` in a frame, from the canonical poses.

    Args:
        R_aug_cam: ``(3, 3)`` rotation of the camera the augmented image corresponds to (about z); the
            canonical pose of a symmetric object is chosen for the pose the network will see.

    Returns:
        ``uv_px (I, K, 2)`` in the frame's pixels, ``z_mm (I, K)``, and the instances' ``gt_id``.
    """
    from kppaf_core.objects.symmetry import canonical_pose

    insts = [i for i in frame.instances if i.obj_id == spec.obj_id
             and (i.visib_fract is None or i.visib_fract >= min_visib_fract)]
    k = spec.num_keypoints
    uv = np.zeros((len(insts), k, 2))
    z = np.zeros((len(insts), k))
    for n, inst in enumerate(insts):
        R, t = inst.R_cam_obj, inst.t_cam_obj_mm
        if spec.symmetric:
            R_seen = R if R_aug_cam is None else R_aug_cam @ R
            R_can, t_can = canonical_pose(R_seen, t, spec.symmetries_discrete, list(spec.symmetries_continuous))
            # The symmetry S the rule chose, applied to the unaugmented ground truth.
            S_R = R_seen.T @ R_can
            S_t = R_seen.T @ (t_can - t)
            R, t = R @ S_R, R @ S_t + t
        uv[n], z[n] = project(spec.xyz_mm, R, t, frame.K)
    return uv, z, [i.gt_id for i in insts]


def training_frames(dataset, split: str, obj_ids: Sequence[int]) -> FrameIndex:
    """The frames of ``split`` that show one of ``obj_ids``, as a ``FrameIndex`` (``layout.frame_index``): on a
    BOP dataset listed from the scene tables' text in seconds for YCB-V's 113k frames, each frame built (and
    its files found) only when its sample is drawn."""
    from kppaf_core.data.layout import frame_index

    return frame_index(dataset, split).having(obj_ids)


class ConcatFrames(Sequence):
    """The frames of several datasets one after the other, as one sequence; each part stays as it is (a
    lazy ``FrameIndex`` builds a frame only when it is asked for). ``starts[d]``: the index of part ``d``'s
    first frame."""

    def __init__(self, parts: Sequence[Sequence]):
        self.parts = list(parts)
        self.starts = np.cumsum([0] + [len(p) for p in self.parts]).tolist()

    def __len__(self) -> int:
        return self.starts[-1]

    def __getitem__(self, index: int):
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} of {len(self)}")
        index %= len(self)
        d = int(np.searchsorted(self.starts, index, side="right")) - 1
        return self.parts[d][index - self.starts[d]]


class PoseDataset:
    """A map-style dataset (usable with ``torch.utils.data.DataLoader``) of training samples.

    Each item is a dict: ``image (3, H, W) float32`` RGB in [0, 1], ``heatmaps (sum K + 1, H/8, W/8)``,
    ``pafs (sum 2E, H/8, W/8)`` (numpy float32), and ``index``.
    """

    def __init__(self, frames: Sequence["Frame"], objects: Sequence[ObjectSpec], *,  # noqa: F821
                 data: DataConfig = DataConfig(), labels: LabelConfig = LabelConfig(), train: bool = True,
                 seed: int = 0):
        hi, wi = data.input_hw
        if hi % labels.stride or wi % labels.stride:
            raise ValueError(f"input_hw {data.input_hw} must be multiples of the stride {labels.stride}")
        if not objects:
            raise ValueError("at least one object class is needed")
        # A FrameIndex stays one (each frame built when its sample is drawn); other sequences are copied.
        self.frames = frames if isinstance(frames, (FrameIndex, ConcatFrames)) else list(frames)
        self.objects = list(objects)
        self.data = data
        self.labels = labels
        self.train = train
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        """Augmentations depend on (seed, epoch, index): a resumed run sees the same samples."""
        self.epoch = epoch

    def __getitem__(self, index: int) -> dict:
        img, per_class = self.sample(index)
        heatmaps, pafs = self.render(per_class)
        return {
            "image": img,  # (3, H, W)
            "heatmaps": heatmaps,  # (sum K + 1, H/8, W/8)
            "pafs": pafs,  # (sum 2E, H/8, W/8)
            "index": index,
        }

    def render(self, per_class: list) -> tuple[np.ndarray, np.ndarray]:
        """The labels of a ``sample``'s keypoints: heatmaps ``(sum K + 1, H/8, W/8)``, PAFs ``(sum 2E, H/8,
        W/8)``."""
        return render_labels_multi(per_class, image_hw=self.data.input_hw, cfg=self.labels)

    def sample(self, index: int) -> tuple[np.ndarray, list]:
        """The augmented image ``(3, H, W) float32`` of frame ``index`` (this epoch's augmentation) and, per
        object class, its keypoints in input pixels, their visibility and the edges (what ``render`` draws
        the labels from)."""
        import cv2

        frame = self.frames[index]
        rgb = frame.load_rgb()
        h, w = rgb.shape[:2]
        hi, wi = self.data.input_hw
        A = letterbox((h, w), (hi, wi))
        R_aug = None
        rng = np.random.default_rng([self.seed, self.epoch, index])
        zoom = native_zoom((h, w), (hi, wi)) if self.data.native_crops else 1.0
        if self.train and self.data.augment:
            S, angle = random_similarity(rng, (hi, wi), self.data, zoom=zoom)
            A = compose(S, A)
            # Image content rotated by +angle (x right, y down) = camera rotated about its z axis.
            c, s = math.cos(angle), math.sin(angle)
            R_aug = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        elif zoom != 1.0:  # not augmented: the centre crop at the frame's resolution
            cx, cy = (wi - 1) / 2, (hi - 1) / 2
            A = compose(np.array([[zoom, 0, cx - zoom * cx], [0, zoom, cy - zoom * cy]]), A)
        img = cv2.warpAffine(rgb, A, (wi, hi), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=(114, 114, 114))
        img = img.astype(np.float32) / 255.0
        if self.train and self.data.augment:
            img = colour_jitter(img, rng, self.data)
            img = camera_effects(img, rng, self.data)
        per_class = []
        depth = None
        for spec in self.objects:
            uv, z, gt_ids = frame_keypoints(frame, spec, R_aug_cam=R_aug, min_visib_fract=self.data.min_visib_fract)
            masks = None
            if self.labels.occluded == "drop":
                # The occlusion evidence, read only when it is needed: the depth image (once per frame),
                # else each instance's visible mask (none for a class without instances).
                if depth is None and len(gt_ids) and frame.depth_path is not None and frame.depth_scale is not None:
                    depth = frame.load_depth_mm()
                if depth is None:
                    masks = [frame.load_mask_visib(g) for g in gt_ids]
            # In the frame's pixels, before the letterbox and augmentation: the masks and depth are there.
            visible = label_visibility(uv, z, (h, w), self.labels, mask_visib=masks, depth_mm=depth)
            uv_in = apply_affine(A, np.nan_to_num(uv))
            per_class.append((uv_in, visible, spec.edges))
        return np.ascontiguousarray(img.transpose(2, 0, 1)), per_class  # (3, H, W)
