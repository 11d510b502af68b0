"""The network-output cache: each frame's maps, kept so that the decode debugger re-runs only grouping and
PnP, bounded in bytes with the least recently used frames dropped first."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np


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


class MapCache:
    """Frame id -> the maps of every network on it (a list, one ``Maps`` per network). Thread-safe.

    At most ``max_bytes`` of maps are kept, except that the last frame put is always kept (a frame larger
    than the budget still serves its own requests).
    """

    def __init__(self, max_bytes: int) -> None:
        if max_bytes < 0:
            raise ValueError(f"cache_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._lock = threading.Lock()
        self._maps: OrderedDict[str, list[Maps]] = OrderedDict()
        self._bytes = 0

    def __len__(self) -> int:
        with self._lock:
            return len(self._maps)

    @property
    def nbytes(self) -> int:
        with self._lock:
            return self._bytes

    def get(self, frame_id: str) -> list[Maps] | None:
        """The maps of a frame (now the most recently used), or None."""
        with self._lock:
            maps = self._maps.get(frame_id)
            if maps is not None:
                self._maps.move_to_end(frame_id)
            return maps

    def put(self, frame_id: str, maps: list[Maps]) -> list[Maps]:
        """Keep a frame's maps; returns the ones kept (an earlier put of the same frame wins, so that every
        request of a frame shares one copy)."""
        with self._lock:
            kept = self._maps.get(frame_id)
            if kept is None:
                self._maps[frame_id] = kept = maps
                self._bytes += sum(m.nbytes for m in maps)
            self._maps.move_to_end(frame_id)
            while self._bytes > self.max_bytes and len(self._maps) > 1:
                _, old = self._maps.popitem(last=False)
                self._bytes -= sum(m.nbytes for m in old)
            return kept
