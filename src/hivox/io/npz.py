"""hivox's own ``.npz`` format: the packed words plus placement.

Keys: ``words`` (nx, ny, ceil(nz/32)) uint32, ``shape`` (3,) int64,
``origin`` (3,) float64, ``pitch`` (3,) float64, ``format_version`` int.
Loads without pickle; validated before a grid is returned.
"""

import os

import numpy as np

from ..grid import BitGrid, words_shape
from .atomic import atomic_open

FORMAT_VERSION = 1


def save_npz(grid, path, compress=True):
    host = grid.to("cpu")
    with atomic_open(path) as fh:
        (np.savez_compressed if compress else np.savez)(
            fh, words=np.ascontiguousarray(host.words), shape=np.asarray(host.shape, np.int64),
            origin=host.origin, pitch=host.pitch, format_version=np.int64(FORMAT_VERSION))


def load_npz(path):
    path = os.fspath(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - translate
        raise ValueError(f"{path}: not a readable .npz file ({exc})") from exc
    with data:
        missing = {"words", "shape", "origin", "pitch", "format_version"} - set(data.files)
        if missing:
            raise ValueError(f"{path}: not a hivox grid, missing {', '.join(sorted(missing))}")
        version = int(data["format_version"])
        if version > FORMAT_VERSION:
            raise ValueError(f"{path}: format version {version} is newer than this hivox reads ({FORMAT_VERSION})")
        shape = tuple(int(s) for s in np.asarray(data["shape"]).ravel())
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"{path}: invalid grid shape {shape}")
        words = data["words"]
        if words.dtype != np.uint32 or tuple(words.shape) != words_shape(shape):
            raise ValueError(f"{path}: words of shape {words.shape} and dtype {words.dtype} "
                             f"do not match a {shape} grid")
        nz = shape[2]
        if nz % 32 and np.any(words[:, :, -1] >> np.uint32(nz % 32)):
            raise ValueError(f"{path}: bits past nz={nz} are set; the file is corrupt")
        return BitGrid(np.ascontiguousarray(words), shape, data["origin"], data["pitch"])
