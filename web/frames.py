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
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from kppaf_core.data.bop import DatasetError
from kppaf_web import encode
from kppaf_web.errors import Forbidden, NotFound

_LOG = logging.getLogger(__name__)

_BROWSER_IMAGE_EXTS = (".png", ".jpg", ".jpeg")
_MAX_THUMBS = 4096  # thumbnails kept (about 5 kB each)
_ID_RE = re.compile(r"^[A-Za-z0-9_]{1,64}-\d{6,9}-\d{6,9}$")
FRAME_ID_PATTERN = _ID_RE.pattern


@dataclass(frozen=True)
class FrameRef:
    """A frame of the session and its id."""

    id: str
    frame: object  # kppaf_core.data.bop.Frame


class Frames:
    """The frames of a BOP dataset that a session browses, and their images. Thread-safe.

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
        self.refs: list[FrameRef] = self._list_frames(max_frames)
        self._by_id = {r.id: r for r in self.refs}
        self._lock = threading.Lock()
        self._thumbs: OrderedDict[str, bytes] = OrderedDict()
        self._hw: dict[str, tuple[int, int]] = {}

    def __len__(self) -> int:
        return len(self.refs)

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

    def _list_frames(self, max_frames: int | None) -> list[FrameRef]:
        targets = None
        if "test" in self.splits and (self.dataset.root / "test_targets_bop19.json").is_file():
            targets = {(t.scene_id, t.im_id) for t in self.dataset.targets()}
        refs: list[FrameRef] = []
        names: dict[str, str] = {}
        for split in self.splits:
            # Split names become part of ids: keep them to the id alphabet, distinct from each other.
            safe = re.sub(r"[^A-Za-z0-9_]", "_", split)[:48] or "split"
            while safe in names.values():
                safe += "_"
            names[split] = safe
            for frame in self.dataset.frames(split):
                if split == "test" and targets is not None and (frame.scene_id, frame.im_id) not in targets:
                    continue
                refs.append(FrameRef(f"{safe}-{frame.scene_id:06d}-{frame.im_id:06d}", frame))
                if max_frames is not None and len(refs) >= max_frames:
                    return refs
        if not refs:
            raise ValueError(f"{self.dataset.root}: no frames in split(s) {self.splits}")
        return refs

    def ref(self, frame_id: str) -> FrameRef:
        """The frame of an id; ``NotFound`` for a malformed or unknown one."""
        if not isinstance(frame_id, str) or not _ID_RE.match(frame_id):
            raise NotFound(f"frame id {frame_id!r} is malformed: expected SPLIT-SCENE-IMAGE, e.g. test-000001-000005")
        ref = self._by_id.get(frame_id)
        if ref is None:
            raise NotFound(f"no frame {frame_id!r} in this dataset")
        return ref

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
        from PIL import Image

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
                with Image.open(path) as im:
                    hw = (im.height, im.width)
            except (OSError, ValueError) as err:  # PIL's UnidentifiedImageError is an OSError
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
        where: dict[tuple[int, int], list[str]] = {}
        for r in self.refs:
            where.setdefault((r.frame.scene_id, r.frame.im_id), []).append(r.frame.split)
        out: dict[tuple[str, int, int], list] = {}
        unknown = 0
        for row in rows:
            splits = where.get((row.scene_id, row.im_id), [])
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
