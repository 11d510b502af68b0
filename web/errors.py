"""What the inspection session raises; ``web/api.py`` maps each to an HTTP status with a JSON body."""

from __future__ import annotations


class NotFound(LookupError):
    """No such frame, object, keypoint or edge (404)."""


class Unavailable(RuntimeError):
    """The request needs something this session does not have: network maps without a checkpoint (409)."""


class Forbidden(PermissionError):
    """A file outside the dataset root: a symbolic link leading out of it (403)."""


class TooLarge(ValueError):
    """A frame's image larger than kppaf reads (``config.MAX_IMAGE_SIDE`` a side): a decompression bomb (413)."""


class Busy(RuntimeError):
    """Every decode worker is busy and the queue behind them is full: try again shortly (503, Retry-After)."""


class BadRequest(ValueError):
    """A request that names things correctly but asks for something impossible (400)."""
