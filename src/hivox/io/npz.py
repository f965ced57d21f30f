"""hivox's own ``.npz`` format: the packed words plus placement.

A zip archive (stored or deflated) of five ``.npy`` members:

==================  ==========================  =====================================
member              dtype                       shape and values
==================  ==========================  =====================================
``words``           uint32 (either byte order)  ``(nx, ny, ceil(nz/32))``, no bit set
                                                past nz in the last word
``shape``           integer                     ``(3,)``: nx, ny, nz, each >= 1
``origin``          integer or float            ``(3,)``, finite
``pitch``           integer or float            ``(3,)``, finite, > 0
``format_version``  integer                     ``()`` or ``(1,)``: 1..FORMAT_VERSION
==================  ==========================  =====================================

Loads without pickle.  A hostile file is refused before anything sized by
it is inflated or allocated (:func:`load_npz` lists the checks, in order).
Members other than these five (say, an extra key saved with ``np.savez``)
are ignored: never opened, never inflated.  A member present twice (also as
``shape`` beside ``shape.npy``, which NumPy reads as the same key) is
refused: which copy is meant is ambiguous.  Bits set past ``nz`` are
refused, not masked: ``BitGrid`` requires them to be 0 (its ``count()``
and every kernel rely on it), so such a file is corrupt.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from collections import Counter

import numpy as np

from ..grid import BitGrid, words_nbytes, words_shape
from . import FormatError
from ._limits import (MAX_NPY_HEADER, allocating, check_grid, check_zip_member,
                      npy_nbytes, read_exactly, read_npy_header, zip_directory)
from .atomic import atomic_open
from .._typing import PathLike

FORMAT_VERSION = 1
MEMBERS = ("words", "shape", "origin", "pitch", "format_version")
#: at most this many zip entries (the five members plus any ignored ones)
MAX_ENTRIES = 64
MAX_DIRECTORY = 1 << 16
#: a small member holds at most 3 values of at most 8 bytes after its header
MAX_SMALL_MEMBER = 8 + 4 + MAX_NPY_HEADER + 3 * 8


def save_npz(grid: BitGrid, path: PathLike, compress: bool = True) -> None:
    host = grid.to("cpu")
    with atomic_open(path) as fh:
        (np.savez_compressed if compress else np.savez)(
            fh, words=np.ascontiguousarray(host.words), shape=np.asarray(host.shape, np.int64),
            origin=host.origin, pitch=host.pitch, format_version=np.int64(FORMAT_VERSION))


def load_npz(path: PathLike) -> BitGrid:
    """Read a hivox .npz grid.

    Checked in this order, each before anything its numbers size is read:

    1. the zip's end record: at most :data:`MAX_ENTRIES` entries and a
       central directory of at most :data:`MAX_DIRECTORY` bytes;
    2. each member's central directory entry: the five members present once
       each, stored or deflated, not encrypted, compressed bytes inside the
       file, the declared (inflated) size at most what that member may be
       (:data:`MAX_SMALL_MEMBER` bytes for the small ones; the words of a
       grid that fits in memory) and at most what its compressed bytes can
       inflate to;
    3. each member's .npy header (read alone, at most 10000 bytes): dtype and
       shape for that member, and the declared size equal to the header plus
       the data it describes;
    4. the small members' values (version, shape against memory, origin,
       pitch), then the words' header against the shape;
    5. the bodies, read through a bounded reader: exactly the declared bytes
       (a stream that inflates to more or less is refused), CRC-checked by
       :mod:`zipfile`; then no bit past nz.

    Raises :class:`FormatError` (naming the file and the member) or
    ``MemoryError`` for a grid larger than the memory available.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        magic = fh.read(6)
        if magic == b"\x93NUMPY":
            raise FormatError(f"{path}: not a hivox grid (a single .npy array, not an .npz "
                              f"archive)")
        if magic[:4] != b"PK\x03\x04":
            # as NumPy: zipfile would also take an archive behind other data
            raise FormatError(f"{path}: not a readable .npz file (it does not start with a zip "
                              f"member, magic {magic[:4]!r})")
        file_bytes = os.fstat(fh.fileno()).st_size
        try:
            zip_directory(fh, path, "the .npz archive", MAX_ENTRIES, MAX_DIRECTORY)
        except FormatError as exc:
            raise FormatError(f"{path}: not a readable .npz file ("
                              f"{str(exc)[len(path) + 2:]})") from None
        try:
            zf = zipfile.ZipFile(fh)
        except (zipfile.BadZipFile, NotImplementedError, OSError, ValueError, EOFError) as exc:
            raise FormatError(f"{path}: not a readable .npz file ({exc})") from None
        with zf:
            try:
                return _grid_from(zf, path, file_bytes)
            except (FormatError, MemoryError):
                raise
            except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError,
                    NotImplementedError, RuntimeError) as exc:
                # zlib errors, a bad CRC, a local header that disagrees with the directory
                raise FormatError(f"{path}: corrupt .npz member ({type(exc).__name__}: "
                                  f"{exc})") from None


def _grid_from(zf, path, file_bytes):
    # NumPy reads member "shape" for key 'shape' as readily as "shape.npy":
    # both spellings count as the member, and two of them are ambiguous
    keys = Counter(n[:-4] if n.endswith(".npy") else n for n in (i.filename for i in zf.infolist()))
    twice = sorted(k for k in MEMBERS if keys[k] > 1)
    if twice:
        raise FormatError(f"{path}: .npz member '{twice[0]}.npy' is present {keys[twice[0]]} times")
    names = {i.filename for i in zf.infolist()}
    missing = [m for m in MEMBERS if m + ".npy" not in names]
    if missing:
        raise FormatError(f"{path}: not a hivox grid, missing {', '.join(missing)}")
    infos = {m: zf.getinfo(m + ".npy") for m in MEMBERS}
    for m, info in infos.items():
        check_zip_member(info, path, file_bytes, None if m == "words" else MAX_SMALL_MEMBER)
    # the words' declared size is held to the words of the shape, whose
    # memory check_grid checks, before a byte of them is read

    # the small members: header, declared size, then their few values
    values = {m: _small_member(zf, infos[m], m, path) for m in MEMBERS if m != "words"}
    version = values["format_version"]
    if version.size != 1 or version.ndim > 1:
        raise FormatError(f"{path}: 'format_version' must be one integer, got shape "
                          f"{version.shape}")
    v = int(version.ravel()[0])
    if v < 1:
        raise FormatError(f"{path}: 'format_version' must be a positive integer, got {v}")
    if v > FORMAT_VERSION:
        raise FormatError(f"{path}: format version {v} is newer than this hivox reads "
                          f"({FORMAT_VERSION})")
    shape = tuple(int(s) for s in _vector(values["shape"], "shape", path))
    if min(shape) < 1:
        raise FormatError(f"{path}: 'shape' must be three positive integers (the grid "
                          f"convention: every size >= 1), got {shape}")
    check_grid(shape, path, f"header claims a {shape} grid")
    origin = _vector(values["origin"], "origin", path).astype(np.float64)
    pitch = _vector(values["pitch"], "pitch", path).astype(np.float64)
    if not np.all(np.isfinite(origin)):
        raise FormatError(f"{path}: 'origin' must be 3 finite numbers, got {origin.tolist()}")
    if not np.all(np.isfinite(pitch)) or np.any(pitch <= 0):
        raise FormatError(f"{path}: 'pitch' must be 3 finite positive numbers, got "
                          f"{pitch.tolist()}")

    # the words: header against the shape, declared size, then the body
    info = infos["words"]
    with zf.open(info) as fh:
        wshape, fortran, dtype, header = read_npy_header(fh, path, "the .npz member 'words'")
        if dtype.kind != "u" or dtype.itemsize != 4 or wshape != words_shape(shape):
            raise FormatError(f"{path}: 'words' of shape {wshape} and dtype {dtype} do not "
                              f"match a {shape} grid (uint32 {words_shape(shape)} expected)")
        nbytes = words_nbytes(shape)
        if info.file_size != header + nbytes:
            raise FormatError(f"{path}: .npz member 'words' declares {info.file_size} bytes; "
                              f"its header describes {header + nbytes}")
        raw = read_exactly(fh, nbytes, path, "the .npz member 'words'")
    words = raw.view(dtype)
    if not dtype.isnative:
        words = words.byteswap(inplace=True).view(dtype.newbyteorder("="))
    with allocating(path, "the grid's words"):
        words = (words.reshape(wshape[::-1]).transpose(2, 1, 0) if fortran
                 else words.reshape(wshape))
        words = np.ascontiguousarray(words).view(np.uint32)
    nz = shape[2]
    if nz % 32 and np.any(words[:, :, -1] >> np.uint32(nz % 32)):
        raise FormatError(f"{path}: 'words' has bits set past nz={nz} in the last word of a "
                          f"column; the file is corrupt")
    return BitGrid(words, shape, origin, pitch)


def _small_member(zf, info, key, path):
    """The values of a small member, its header checked before its body is read."""
    what = f"the .npz member {key!r}"
    with zf.open(info) as fh:
        shape, fortran, dtype, header = read_npy_header(fh, path, what)
        kinds = "iu" if key in ("shape", "format_version") else "iuf"
        if dtype.kind not in kinds or dtype.itemsize > 8:
            need = "integers" if kinds == "iu" else "real numbers (integer or float)"
            raise FormatError(f"{path}: {key!r} must hold {need}, got dtype {dtype}")
        if int(np.prod(shape, dtype=np.int64)) > 3 or len(shape) > 1:
            raise FormatError(f"{path}: {key!r} must be at most 3 numbers, got shape {shape}")
        nbytes = npy_nbytes(shape, dtype)
        if info.file_size != header + nbytes:
            raise FormatError(f"{path}: {what} declares {info.file_size} bytes; its header "
                              f"describes {header + nbytes}")
        raw = read_exactly(fh, nbytes, path, what)
    return raw.view(dtype).reshape(shape)


def _vector(a, key, path):
    if a.shape != (3,):
        raise FormatError(f"{path}: {key!r} must be 3 numbers, got shape {a.shape}")
    return a
