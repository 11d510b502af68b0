"""Caches bounded in bytes, least recently used entries dropped first: each frame's network maps (so that the
decode debugger re-runs only grouping and PnP) and the bytes of the responses the page asks for most (so that
a cached answer costs a look-up, not a serialisation or a PNG encoding)."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


@dataclass(frozen=True, eq=False)
class Maps:
    """One network's last-stage output on one frame: ``heatmaps (sum K + 1, Hm, Wm)``, ``pafs (sum 2E, Hm, Wm)``
    float32 as the network gave them (so that decoding gives what ``kppaf eval`` gives), the image-to-input
    affine ``A`` (2x3) and the timings (ms)."""

    heatmaps: np.ndarray
    pafs: np.ndarray
    A: np.ndarray
    timings_ms: dict[str, float]

    @property
    def nbytes(self) -> int:
        return self.heatmaps.nbytes + self.pafs.nbytes


class ByteBoundedCache(Generic[K, V]):
    """Key -> value, at most ``max_bytes`` of values (``size_of`` bytes each) kept, the least recently used
    dropped first, except that the last value put is always kept (a value larger than the budget still
    serves its own requests). Thread-safe; every operation holds the lock for a dictionary operation only.
    """

    def __init__(self, max_bytes: int, size_of: Callable[[V], int]) -> None:
        if max_bytes < 0:
            raise ValueError(f"cache_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._size_of = size_of
        self._lock = threading.Lock()
        self._items: OrderedDict[K, V] = OrderedDict()
        self._bytes = 0

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    @property
    def nbytes(self) -> int:
        with self._lock:
            return self._bytes

    def get(self, key: K) -> V | None:
        """The value of ``key`` (now the most recently used), or None."""
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key: K, value: V) -> V:
        """Keep a value; returns the one kept (an earlier put of the same key wins, so that every request of
        a key shares one copy)."""
        with self._lock:
            kept = self._items.get(key)
            if kept is None:
                self._items[key] = kept = value
                self._bytes += self._size_of(value)
            self._items.move_to_end(key)
            while self._bytes > self.max_bytes and len(self._items) > 1:
                _, old = self._items.popitem(last=False)
                self._bytes -= self._size_of(old)
            return kept


class MapCache(ByteBoundedCache[str, list[Maps]]):
    """Frame id -> the maps of every network on it (a list, one ``Maps`` per network), at most ``max_bytes``
    of maps."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(max_bytes, lambda maps: sum(m.nbytes for m in maps))


class ResponseCache(ByteBoundedCache[tuple, bytes]):
    """(endpoint, frame id, arguments...) -> the response body sent for them, at most ``max_bytes`` of
    bodies. Only what cannot change is put (an overlay once its frame is scored, a frame's map PNGs)."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(max_bytes, len)
