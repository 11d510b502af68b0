"""Dataset access for the inspection page: which frames exist, their ids, and the only files served.

A frame is addressed by its id ``SPLIT-SCENE-IMAGE`` (``FRAME_ID_PATTERN``), never by a path. Its image is
served only after checking that it resolves to a file under the dataset root (a symbolic link leading out
of it is refused with ``Forbidden``).
"""

from __future__ import annotations

import logging
import re
import threading
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kppaf_core.data.bop import DatasetError, ImageTooLarge, image_size
from kppaf_core.data.frame_index import FrameIndex
from kppaf_web import encode
from kppaf_web.errors import Forbidden, NotFound, TooLarge

_LOG = logging.getLogger(__name__)

_BROWSER_IMAGE_EXTS = (".png", ".jpg", ".jpeg")
_MAX_THUMBS = 4096  # thumbnails kept (about 5 kB each)
_ID_RE = re.compile(r"^[A-Za-z0-9_]{1,64}-\d{6,9}-\d{6,9}$")
FRAME_ID_PATTERN = _ID_RE.pattern


def _too_large(ref: "FrameRef", path: Path, err: ImageTooLarge) -> str:
    """The refusal of a frame's oversized image, with the file's name only (not the server's paths)."""
    _LOG.warning("frame %s: %s", ref.id, err)
    return f"frame {ref.id!r}: {path.name}{str(err).removeprefix(str(path))}"


class FrameRef:
    """A frame of the session: its id, split, scene and image ids; ``frame`` builds the
    ``kppaf_core.data.bop.Frame`` (the dataset's index keeps the last ones built)."""

    __slots__ = ("id", "split", "scene_id", "im_id", "_index", "_pos")

    def __init__(self, id: str, index: FrameIndex, pos: int) -> None:
        self.id = id
        self.split = index.split
        self.scene_id = int(index.scene_ids[pos])
        self.im_id = int(index.im_ids[pos])
        self._index = index
        self._pos = pos

    @property
    def frame(self):
        """The frame with every instance (``kppaf_core.data.bop.Frame``), built from its scene entries when
        asked for: ``NotFound`` naming the frame when they are malformed (the file and field go to the log,
        not to the page)."""
        try:
            return self._index[self._pos]
        except DatasetError as err:
            _LOG.warning("frame %s: %s", self.id, err)
            raise NotFound(f"frame {self.id!r}: its entry in the scene files is malformed (the server's log "
                           "names the file and field)") from None

    def objects(self) -> np.ndarray:
        """``(I,)`` the obj_ids of the frame's ground-truth instances, from the index (nothing is read)."""
        return self._index.objects(self._pos)

    def __repr__(self) -> str:
        return f"FrameRef({self.id!r})"


class _Refs(Sequence[FrameRef]):
    """The session's frames in order, each ``FrameRef`` made when asked for."""

    def __init__(self, frames: "Frames") -> None:
        self._frames = frames

    def __len__(self) -> int:
        return len(self._frames)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self._frames.at(p) for p in range(len(self))[i]]
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} of {n}")
        return self._frames.at(int(i) % n)

    def __iter__(self):
        for safe, index in self._frames._parts:
            for i in range(len(index)):
                yield FrameRef(f"{safe}-{int(index.scene_ids[i]):06d}-{int(index.im_ids[i]):06d}", index, i)


class Frames:
    """The frames of a BOP dataset that a session browses, and their images. Thread-safe.

    The frames are listed by ``kppaf_core.data.layout.frame_index`` (a few numpy arrays; on a BOP dataset
    from a scan of the scene tables' text): a frame is built, and its scene entries validated, when a
    request needs it; frames and ids are made per request (``at``, ``ref``), and nothing per frame is kept
    but the thumbnails and image sizes asked for.

    Args:
        dataset_root: BOP dataset root.
        splits: the splits to browse (default: ``test`` if the dataset has one, else every split). Split
            ``test`` is restricted to the frames of ``test_targets_bop19.json`` when that file exists.
        max_frames: at most this many frames.
    """

    def __init__(self, dataset_root: Path | str, *, splits: Sequence[str] | None = None,
                 max_frames: int | None = None, layout: str = "auto") -> None:
        from kppaf_core.data.layout import open_dataset

        self.dataset = open_dataset(dataset_root, layout=layout)
        self.root = self.dataset.root.resolve()
        self.splits = self._choose_splits(splits)
        self._names: dict[str, int] = {}  # split's name in ids -> its part
        self._parts: list[tuple[str, FrameIndex]] = self._list_frames(max_frames)
        self._starts = np.cumsum([0] + [len(ix) for _, ix in self._parts])  # (P + 1,) first position of each part
        self.refs: Sequence[FrameRef] = _Refs(self)
        self._lock = threading.Lock()
        self._thumbs: OrderedDict[str, bytes] = OrderedDict()
        self._hw: dict[str, tuple[int, int]] = {}
        self._showing: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _choose_splits(self, splits: Sequence[str] | None) -> list[str]:
        available = self.dataset.splits()
        if not available:
            raise ValueError(f"{self.dataset.root}: no split folder with scene folders (not a BOP dataset?)")
        if not splits:
            if self.dataset.layout == "ycbv":  # its image sets overlap: every frame under data/ once
                return [self.dataset.default_split]
            return ["test"] if "test" in available else available
        for s in splits:
            if s not in available:
                raise ValueError(f"{self.dataset.root}: no split {s!r}; splits: {available}")
        return list(dict.fromkeys(splits))

    def _list_frames(self, max_frames: int | None) -> list[tuple[str, FrameIndex]]:
        from kppaf_core.data.layout import frame_index

        targets = None
        if "test" in self.splits and (self.dataset.root / "test_targets_bop19.json").is_file():
            targets = np.unique([(t.scene_id << 32) | t.im_id for t in self.dataset.targets()])
        parts: list[tuple[str, FrameIndex]] = []
        left = max_frames
        for split in self.splits:
            # Split names become part of ids: keep them to the id alphabet, distinct from each other.
            safe = re.sub(r"[^A-Za-z0-9_]", "_", split)[:48] or "split"
            while safe in self._names:
                safe += "_"
            index = frame_index(self.dataset, split)
            if split == "test" and targets is not None:
                index = index.take(np.flatnonzero(np.isin((index.scene_ids << 32) | index.im_ids, targets)))
            if left is not None:
                index = index[:left]
                left -= len(index)
            self._names[safe] = len(parts)
            parts.append((safe, index))
            if left is not None and left <= 0:
                break
        if not sum(len(ix) for _, ix in parts):
            raise ValueError(f"{self.dataset.root}: no frames in split(s) {self.splits}")
        return parts

    def _part(self, pos: int) -> tuple[str, FrameIndex, int]:
        k = int(np.searchsorted(self._starts, pos, side="right")) - 1
        safe, index = self._parts[k]
        return safe, index, pos - int(self._starts[k])

    def at(self, pos: int) -> FrameRef:
        """The frame at position ``pos`` (0 .. len - 1) of the session's order (split by split, by id)."""
        safe, index, i = self._part(pos)
        return FrameRef(f"{safe}-{int(index.scene_ids[i]):06d}-{int(index.im_ids[i]):06d}", index, i)

    def position(self, frame_id: str) -> int | None:
        """Where a well-formed id is in the session's order, or None."""
        safe, scene, im = frame_id.rsplit("-", 2)
        k = self._names.get(safe)
        if k is None:
            return None
        i = self._parts[k][1].position(int(scene), int(im))
        return None if i is None else int(self._starts[k]) + i

    def ref(self, frame_id: str) -> FrameRef:
        """The frame of an id; ``NotFound`` for a malformed or unknown one."""
        if not isinstance(frame_id, str) or not _ID_RE.match(frame_id):
            raise NotFound(f"frame id {frame_id!r} is malformed: expected SPLIT-SCENE-IMAGE, e.g. test-000001-000005")
        pos = self.position(frame_id)
        if pos is None:
            raise NotFound(f"no frame {frame_id!r} in this dataset")
        return self.at(pos)

    def obj_ids(self) -> list[int]:
        """Every obj_id with a ground-truth instance in the session's frames, ascending."""
        return sorted({o for _, ix in self._parts for o in ix.all_obj_ids()})

    def showing(self, obj_id: int) -> np.ndarray:
        """``(n,)`` the positions of the frames with an instance of ``obj_id``, ascending (kept per object)."""
        with self._lock:
            found = self._showing.get(obj_id)
        if found is None:
            found = np.concatenate([np.flatnonzero(ix.shows([obj_id])) + int(start)
                                    for (_, ix), start in zip(self._parts, self._starts)])
            with self._lock:
                self._showing[obj_id] = found
        return found

    def checked(self, path: Path) -> Path:
        """``path`` resolved, if it lies under the dataset root; else ``Forbidden``."""
        resolved = path.resolve()
        if not resolved.is_relative_to(self.root):
            raise Forbidden("the frame's image lies outside the dataset root")
        return resolved

    def _rgb_path(self, ref: FrameRef) -> Path:
        if ref.frame.rgb_path is None:
            raise NotFound(f"frame {ref.id!r} has no rgb/ or gray/ image")
        return self.checked(ref.frame.rgb_path)

    def load_rgb(self, ref: FrameRef) -> "np.ndarray":
        """The frame's ``(H, W, 3) uint8`` RGB image, read only after the root check: every read of a frame's
        pixels (image, thumbnail, network maps, overlays) goes through here."""
        path = self._rgb_path(ref)
        try:
            return ref.frame.load_rgb()
        except ImageTooLarge as err:
            raise TooLarge(_too_large(ref, path, err)) from None
        except (DatasetError, OSError) as err:
            # The reason, without the server's paths: a page of another user should not learn them.
            _LOG.warning("frame %s: %s", ref.id, err)
            raise NotFound(f"frame {ref.id!r}: its image {path.name!r} is missing or not a readable image") from None

    def image(self, frame_id: str) -> tuple[Path | None, bytes | None, str]:
        """The frame's image: ``(file, None, media type)`` for PNG/JPEG files under the dataset root, else
        ``(None, PNG bytes, "image/png")`` re-encoded (TIFF, ...)."""
        ref = self.ref(frame_id)
        path = self._rgb_path(ref)
        ext = path.suffix.lower()
        if ext in _BROWSER_IMAGE_EXTS:
            self.image_hw(ref)  # a decompression bomb is refused here, not sent to the browser to decode
            return path, None, "image/png" if ext == ".png" else "image/jpeg"
        return None, encode.rgb_png(self.load_rgb(ref)), "image/png"

    def thumbnail(self, frame_id: str) -> bytes:
        """A small JPEG of the frame (``encode.THUMB_WIDTH`` wide), kept once made."""
        ref = self.ref(frame_id)
        with self._lock:
            if frame_id in self._thumbs:
                self._thumbs.move_to_end(frame_id)
                return self._thumbs[frame_id]
        data = encode.thumbnail_jpeg(self.load_rgb(ref))
        with self._lock:
            self._thumbs[frame_id] = data
            while len(self._thumbs) > _MAX_THUMBS:
                self._thumbs.popitem(last=False)
        return data

    def image_hw(self, ref: FrameRef) -> tuple[int, int]:
        """``(height, width)`` of the frame's image, read from the file's header once."""
        with self._lock:
            hw = self._hw.get(ref.id)
        if hw is not None:
            return hw
        if ref.frame.rgb_path is None:
            cam = self.dataset.camera()
            if cam is None:
                raise NotFound(f"frame {ref.id!r} has no rgb/ or gray/ image and the dataset no camera.json")
            hw = (cam.height, cam.width)
        else:
            path = self.checked(ref.frame.rgb_path)
            try:
                w, h = image_size(path)
                hw = (h, w)
            except ImageTooLarge as err:
                raise TooLarge(_too_large(ref, path, err)) from None
            except (OSError, ValueError) as err:
                _LOG.warning("frame %s: %s: %s", ref.id, path, err)
                raise NotFound(f"frame {ref.id!r}: its image {path.name!r} is missing or not a readable "
                               "image") from None
        with self._lock:
            self._hw[ref.id] = hw
        return hw

    def read_results(self, path: Path) -> dict[tuple[str, int, int], list]:
        """The rows of a BOP results CSV by ``(split, scene_id, im_id)`` of the frames browsed. BOP results
        name no split: a row for an image that two browsed splits share is ambiguous (``ValueError``)."""
        from kppaf_core.data.bop import read_results_csv

        rows = read_results_csv(path)
        out: dict[tuple[str, int, int], list] = {}
        unknown = 0
        for row in rows:
            splits = [ix.split for _, ix in self._parts if ix.position(row.scene_id, row.im_id) is not None]
            if len(splits) > 1:
                raise ValueError(f"{path}: scene {row.scene_id} image {row.im_id} is in splits {splits}: choose "
                                 "the split the results are for (--split)")
            if not splits:
                unknown += 1
                continue
            out.setdefault((splits[0], row.scene_id, row.im_id), []).append(row)
        if rows and not out:
            raise ValueError(f"{path}: none of its {len(rows)} rows is a frame of split(s) {self.splits}")
        if unknown:
            _LOG.warning("%s: %d rows are not frames of split(s) %s", path, unknown, self.splits)
        return out
