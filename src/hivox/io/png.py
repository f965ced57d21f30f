"""PNG writing, the one place: Pillow when installed, else a small zlib
writer (8-bit grey, RGB or RGBA, filter 0, one IDAT), so pictures never need
an optional dependency."""

from __future__ import annotations

import struct
import zlib

import numpy as np

from .atomic import atomic_open
from .._typing import ArrayLike, PathLike

_COLOR_TYPES = {1: 0, 3: 2, 4: 6}   # channels -> PNG colour type


def _as_image(image):
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in _COLOR_TYPES or min(a.shape[:2]) < 1:
        raise ValueError(f"`image` must be (H, W), (H, W, 3) or (H, W, 4), got shape {a.shape}")
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating):
            a = np.clip(np.nan_to_num(a) * 255.0 + 0.5, 0, 255)
        a = a.astype(np.uint8)
    return np.ascontiguousarray(a)


def png_bytes(image: ArrayLike) -> bytes:
    """The bytes of a PNG file holding ``image`` (uint8, or float in [0, 1])."""
    a = _as_image(image)
    h, w, c = a.shape

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = np.empty((h, 1 + w * c), np.uint8)
    raw[:, 0] = 0                      # filter type 0 (none) on every row
    raw[:, 1:] = a.reshape(h, w * c)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, _COLOR_TYPES[c], 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 9)) + chunk(b"IEND", b""))


def write_png(path: PathLike, image: ArrayLike, *, use_pillow: bool | None = None) -> None:
    """Write ``image`` ((H, W), (H, W, 3) or (H, W, 4); uint8 or float in
    [0, 1]) to ``path`` atomically.  ``use_pillow=None`` uses Pillow when it
    is installed; False forces the built-in writer."""
    a = _as_image(image)
    if use_pillow is None or use_pillow:
        try:
            from PIL import Image
        except ImportError:
            if use_pillow:
                raise ImportError("use_pillow=True needs Pillow: pip install pillow") from None
        else:
            img = Image.fromarray(a[:, :, 0] if a.shape[2] == 1 else a)
            with atomic_open(path) as fh:
                img.save(fh, format="PNG", optimize=True)
            return
    with atomic_open(path) as fh:
        fh.write(png_bytes(a))
