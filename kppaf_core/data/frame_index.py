"""A light index of a split's frames: which frames there are and which objects each shows, in a few numpy
arrays (about 40 bytes a frame), with each ``Frame`` built only when it is asked for.

``BopDataset.frame_index`` lists a BOP split from its scene files without building a frame
(``kppaf_core.data.bop``); ``FrameIndex.of_frames`` indexes frames already built (the YCB-Video layout).
``kppaf_core.data.layout.frame_index`` picks the one of a dataset.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import overload

import numpy as np

# "Frame" in the annotations is kppaf_core.data.bop.Frame (not imported: bop imports this module).
__all__ = ["FrameIndex"]


class FrameIndex(Sequence["Frame"]):
    """The frames of one split, in order (scene by scene, images by id), as arrays; ``index[i]`` builds frame
    ``i`` (``load(scene_id, im_id)``), slices and ``take`` give sub-indexes. Thread-safe as its loader is.

    Args:
        split: the split's name.
        scene_ids, im_ids: ``(N,)`` ints, the frames' ids.
        obj_offsets: ``(N + 1,)`` ints: frame ``i`` shows ``obj_ids[obj_offsets[i]:obj_offsets[i + 1]]``.
        obj_ids: ``(M,)`` ints, every frame's ground-truth objects in ``gt_id`` order.
        load: ``(scene_id, im_id) -> Frame`` with every instance.
    """

    def __init__(self, split: str, scene_ids: np.ndarray, im_ids: np.ndarray, obj_offsets: np.ndarray,
                 obj_ids: np.ndarray, load: Callable[[int, int], "Frame"]) -> None:
        self.split = split
        self.scene_ids = np.asarray(scene_ids, dtype=np.int64)
        self.im_ids = np.asarray(im_ids, dtype=np.int64)
        self.obj_offsets = np.asarray(obj_offsets, dtype=np.int64)
        self.obj_ids = np.asarray(obj_ids, dtype=np.int32)
        if not (len(self.scene_ids) == len(self.im_ids) == len(self.obj_offsets) - 1):
            raise ValueError(f"scene_ids ({len(self.scene_ids)}), im_ids ({len(self.im_ids)}) and obj_offsets "
                             f"({len(self.obj_offsets)}) must describe the same frames (N, N, N + 1)")
        self._load = load
        self._keys: np.ndarray | None = None  # (N,) scene_id << 32 | im_id, sorted, and their positions
        self._order: np.ndarray | None = None

    @classmethod
    def of_frames(cls, split: str, frames: Iterable["Frame"]) -> "FrameIndex":
        """An index of frames already built (kept in memory)."""
        frames = list(frames)
        by_key = {(f.scene_id, f.im_id): f for f in frames}
        counts = [len(f.instances) for f in frames]
        return cls(split, np.array([f.scene_id for f in frames], dtype=np.int64),
                   np.array([f.im_id for f in frames], dtype=np.int64),
                   np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]),
                   np.array([i.obj_id for f in frames for i in f.instances], dtype=np.int32), _Built(by_key))

    def __len__(self) -> int:
        return len(self.im_ids)

    @overload
    def __getitem__(self, i: int) -> "Frame": ...

    @overload
    def __getitem__(self, i: slice) -> "FrameIndex": ...

    def __getitem__(self, i):
        if isinstance(i, slice):
            return self.take(np.arange(len(self))[i])
        n = len(self)
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index: expected an integer or a slice, got {type(i).__name__}")
        if not -n <= i < n:
            raise IndexError(f"frame {i} of an index of {n} frames")
        i = int(i) % n
        return self._load(int(self.scene_ids[i]), int(self.im_ids[i]))

    def objects(self, i: int) -> np.ndarray:
        """``(I,)`` the obj_ids of frame ``i``'s ground-truth instances, in ``gt_id`` order."""
        return self.obj_ids[self.obj_offsets[i] : self.obj_offsets[i + 1]]

    def num_instances(self) -> np.ndarray:
        """``(N,)`` each frame's number of ground-truth instances."""
        return np.diff(self.obj_offsets)

    def shows(self, obj_ids: Iterable[int]) -> np.ndarray:
        """``(N,)`` bool: the frame has an instance of one of ``obj_ids``."""
        hit = np.isin(self.obj_ids, np.fromiter((int(o) for o in obj_ids), dtype=np.int64))  # (M,)
        frame_of = np.repeat(np.arange(len(self)), self.num_instances())  # (M,) each instance's frame
        out = np.zeros(len(self), dtype=bool)
        out[frame_of[hit]] = True
        return out

    def having(self, obj_ids: Iterable[int]) -> "FrameIndex":
        """The sub-index of the frames that show one of ``obj_ids``."""
        return self.take(np.flatnonzero(self.shows(obj_ids)))

    def take(self, positions: Sequence[int] | np.ndarray) -> "FrameIndex":
        """The sub-index of the frames at ``positions`` (in that order)."""
        pos = np.asarray(positions, dtype=np.int64).reshape(-1)
        counts = self.num_instances()[pos]
        offsets = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
        # Every kept frame's instances, gathered in one go: start of its run plus 0..count-1.
        starts = np.repeat(self.obj_offsets[pos], counts)
        within = np.arange(offsets[-1]) - np.repeat(offsets[:-1], counts)
        return FrameIndex(self.split, self.scene_ids[pos], self.im_ids[pos], offsets, self.obj_ids[starts + within],
                          self._load)

    def position(self, scene_id: int, im_id: int) -> int | None:
        """Where frame ``(scene_id, im_id)`` is in the index, or None."""
        if self._keys is None:
            keys = (self.scene_ids << 32) | self.im_ids
            self._order = np.argsort(keys, kind="stable")
            self._keys = keys[self._order]
        key = (int(scene_id) << 32) | int(im_id)
        j = int(np.searchsorted(self._keys, key))
        if j < len(self._keys) and self._keys[j] == key:
            return int(self._order[j])
        return None

    def all_obj_ids(self) -> list[int]:
        """Every obj_id with a ground-truth instance in the split, ascending."""
        return [int(o) for o in np.unique(self.obj_ids)]


class _Built:
    """The loader of ``FrameIndex.of_frames``: frames already built, by ``(scene_id, im_id)``."""

    def __init__(self, by_key: dict) -> None:
        self.by_key = by_key

    def __call__(self, scene_id: int, im_id: int) -> "Frame":
        return self.by_key[(scene_id, im_id)]
