"""The network-output cache: bounded in bytes, least recently used frames dropped first, one shared copy
per frame."""

from __future__ import annotations

import numpy as np
import pytest

from kppaf_web.map_cache import MapCache, Maps


def maps(nbytes: int) -> list[Maps]:
    """One network's maps of ``nbytes`` bytes (float32 heatmaps, no PAF channel)."""
    hm = np.zeros((1, 1, nbytes // 4), np.float32)
    return [Maps(hm, np.zeros((0, 1, 1), np.float32), np.eye(2, 3), {"network": 1.0})]


def test_least_recently_used_frames_are_dropped_past_the_byte_budget():
    cache = MapCache(300)
    for fid in ("a", "b", "c"):
        cache.put(fid, maps(100))
    assert len(cache) == 3 and cache.nbytes == 300
    assert cache.get("a") is not None  # "a" is now the most recently used: "b" goes first
    cache.put("d", maps(100))
    assert cache.get("b") is None and all(cache.get(f) is not None for f in ("a", "c", "d"))
    assert cache.nbytes == 300
    cache.put("e", maps(252))  # needs the room of three frames
    assert [f for f in "acde" if cache.get(f) is not None] == ["e"] and cache.nbytes == 252


def test_a_frame_larger_than_the_budget_is_still_kept_alone():
    cache = MapCache(100)
    cache.put("a", maps(40))
    big = cache.put("b", maps(400))
    assert cache.get("a") is None and cache.get("b") is big and cache.nbytes == 400


def test_every_request_of_a_frame_shares_the_first_copy():
    cache = MapCache(1000)
    first = cache.put("a", maps(100))
    second = cache.put("a", maps(100))  # a racing request computed the same maps again
    assert second is first and cache.get("a") is first and cache.nbytes == 100


def test_a_negative_budget_is_refused():
    with pytest.raises(ValueError, match="cache_bytes"):
        MapCache(-1)
