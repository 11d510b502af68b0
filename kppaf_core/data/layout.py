"""One way in to a dataset root of either layout: BOP (``kppaf_core.data.bop``) or the original YCB-Video
release (``kppaf_core.data.ycbv``).

Both dataset classes offer what training, evaluation and inspection use: ``layout``, ``name``,
``splits()``, ``default_split``, ``frames(split)`` (``Frame`` objects with K, poses in mm, depth in mm and
visible masks), ``models_info()``, ``obj_ids()``, ``model_path(obj_id)``, ``load_model_mm(obj_id)`` (a
``trimesh.Trimesh`` in mm) and ``camera()``; ``frame_index(dataset, split)`` lists a split's frames without
building them where the layout allows (BOP).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal, Union

from kppaf_core.data.bop import BopDataset, DatasetError
from kppaf_core.data.frame_index import FrameIndex
from kppaf_core.data.ycbv import YcbVideoDataset

__all__ = ["LAYOUTS", "Dataset", "detect_layout", "frame_index", "open_dataset"]

Layout = Literal["bop", "ycbv"]
LAYOUTS: tuple[str, ...] = ("auto", "bop", "ycbv")
Dataset = Union[BopDataset, YcbVideoDataset]


def detect_layout(root: str | os.PathLike[str]) -> Layout:
    """``ycbv`` when ``root/data/<video>/`` holds ``-meta.mat`` files (the original YCB-Video layout), else
    ``bop``. DatasetError when ``root`` is not a folder."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder (expected a BOP or YCB-Video dataset root)")
    data = root / "data"
    if data.is_dir() and next(data.glob("*/*-meta.mat"), None) is not None:
        return "ycbv"
    return "bop"


def open_dataset(root: str | os.PathLike[str], *, layout: str = "auto") -> Dataset:
    """The dataset at ``root``: a ``BopDataset`` or a ``YcbVideoDataset``.

    Args:
        root: dataset root (BOP: the folder holding models/ and the split folders; YCB-Video: the folder
            holding data/).
        layout: ``auto`` (see ``detect_layout``), ``bop`` or ``ycbv``.

    Raises:
        ValueError: an unknown ``layout``. DatasetError: ``root`` is not a folder, or not of that layout.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    if layout == "auto":
        layout = detect_layout(root)
    if layout == "ycbv":
        return YcbVideoDataset(root)
    return BopDataset(root)


def frame_index(dataset: Dataset, split: str) -> FrameIndex:
    """The frames of ``split`` as a ``FrameIndex``, in ``dataset.frames(split)``'s order: BOP's lazy index
    (``BopDataset.frame_index``: the scene tables scanned, each frame built when asked for), else the frames
    built now and indexed (YCB-Video's ``-meta.mat`` files are read per frame anyway)."""
    if isinstance(dataset, BopDataset):
        return dataset.frame_index(split)
    return FrameIndex.of_frames(split, dataset.frames(split))
