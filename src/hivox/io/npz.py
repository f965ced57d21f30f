"""hivox's own ``.npz`` format: the packed words plus placement.

Keys: ``words`` (nx, ny, ceil(nz/32)) uint32, ``shape`` (3,) int64,
``origin`` (3,) float64, ``pitch`` (3,) float64, ``format_version`` int.
Loads without pickle; validated before a grid is returned.
"""

import os

import numpy as np

from ..grid import BitGrid, check_shape, words_shape
from . import FormatError
from .atomic import atomic_open

FORMAT_VERSION = 1


def save_npz(grid, path, compress=True):
    host = grid.to("cpu")
    with atomic_open(path) as fh:
        (np.savez_compressed if compress else np.savez)(
            fh, words=np.ascontiguousarray(host.words), shape=np.asarray(host.shape, np.int64),
            origin=host.origin, pitch=host.pitch, format_version=np.int64(FORMAT_VERSION))


def load_npz(path):
    """Read a hivox .npz grid; every key is checked (and the grid's size
    against memory) before the words are read."""
    path = os.fspath(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - translate
        raise FormatError(f"{path}: not a readable .npz file ({exc})") from exc
    if not hasattr(data, "files"):
        raise FormatError(f"{path}: not a hivox grid (a single .npy array, not an .npz archive)")
    with data:
        try:
            return _grid_from(data, path)
        except (FormatError, MemoryError):
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt member: zlib, zipfile, EOF, ...
            raise FormatError(f"{path}: corrupt .npz member ({type(exc).__name__}: {exc})") from exc


def _small(data, key, path, dtype):
    a = data[key]
    if a.size > 16 or not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
        raise FormatError(f"{path}: key {key!r} must be a few numbers, got dtype {a.dtype}, "
                          f"shape {a.shape}")
    return np.asarray(a, dtype).ravel()


def _grid_from(data, path):
    missing = {"words", "shape", "origin", "pitch", "format_version"} - set(data.files)
    if missing:
        raise FormatError(f"{path}: not a hivox grid, missing {', '.join(sorted(missing))}")
    version = _small(data, "format_version", path, np.int64)
    if version.size != 1:
        raise FormatError(f"{path}: format_version must be one integer")
    if int(version[0]) > FORMAT_VERSION:
        raise FormatError(f"{path}: format version {int(version[0])} is newer than this hivox "
                          f"reads ({FORMAT_VERSION})")
    shape = tuple(int(s) for s in _small(data, "shape", path, np.int64))
    if len(shape) != 3 or min(shape) < 1:
        raise FormatError(f"{path}: invalid grid shape {shape}")
    try:
        check_shape(shape)
    except MemoryError as exc:
        raise MemoryError(f"{path}: header claims a {shape} grid: {exc}") from None
    origin = _small(data, "origin", path, np.float64)
    pitch = _small(data, "pitch", path, np.float64)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise FormatError(f"{path}: origin must be 3 finite numbers, got {origin.tolist()}")
    if pitch.shape != (3,) or not np.all(np.isfinite(pitch)) or np.any(pitch <= 0):
        raise FormatError(f"{path}: pitch must be 3 positive numbers, got {pitch.tolist()}")
    _check_member_header(data, "words", shape, path)
    words = data["words"]
    if words.dtype != np.uint32 or tuple(words.shape) != words_shape(shape):
        raise FormatError(f"{path}: words of shape {words.shape} and dtype {words.dtype} "
                          f"do not match a {shape} grid")
    nz = shape[2]
    if nz % 32 and np.any(words[:, :, -1] >> np.uint32(nz % 32)):
        raise FormatError(f"{path}: bits past nz={nz} are set; the file is corrupt")
    return BitGrid(np.ascontiguousarray(words), shape, origin, pitch)


def _check_member_header(data, key, shape, path):
    """Read the .npy header of member ``key`` and compare it to the grid's
    words before NumPy allocates the array it claims."""
    zf = getattr(data, "zip", None)
    if zf is None:
        return
    with zf.open(key + ".npy") as fh:
        version = np.lib.format.read_magic(fh)
        read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                else np.lib.format.read_array_header_2_0)
        mshape, _, dtype = read(fh)
    if dtype != np.uint32 or tuple(mshape) != words_shape(shape):
        raise FormatError(f"{path}: words of shape {tuple(mshape)} and dtype {dtype} do not "
                          f"match a {shape} grid")
