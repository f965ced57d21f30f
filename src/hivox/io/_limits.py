"""The bounds every reader checks a file against before it allocates.

The rule (see :mod:`hivox.io`): no reader allocates, inflates or loops over
anything sized by a number it read from the file until that number has been
checked against

1. the bytes actually present (a header may not claim more data than the
   file holds, or, for compressed data, more than the compression method can
   produce from the bytes present: :data:`MAX_DEFLATE_RATIO`), and
2. a memory bound (:func:`check_bytes`, the memory available to allocate).

Helpers here are NumPy and the standard library only.
"""

import contextlib
import io
import os
import struct
import zipfile

import numpy as np

from .._inputs import check_fits
from . import FormatError

#: Deflate (zlib, gzip, zip) cannot inflate more than 1032 bytes per byte of
#: compressed input (258-byte matches coded in 2 bits; the zlib FAQ's bound).
MAX_DEFLATE_RATIO = 1032
#: Largest .npy header read (NumPy's own ``max_header_size`` default is 10000).
MAX_NPY_HEADER = 10000
#: Bytes read at a time from a (possibly compressed) stream.
READ_CHUNK = 1 << 20


#: no grid memory holds has a side this long; checked before any arithmetic
#: on a size read from a file (a 400-digit size overflows a float)
MAX_SIDE = 1 << 48


def check_grid(shape, path, claim):
    """:func:`hivox.grid.check_shape` for a shape read from a file: a
    ``MemoryError`` naming the file (``claim``: what claims the grid, e.g.
    "header claims a (4, 4, 4) grid") when the words exceed memory, and a
    :class:`FormatError` when the shape is not three positive integers."""
    from .._inputs import check_shape
    try:
        sides = tuple(int(s) for s in shape)
    except (TypeError, ValueError, OverflowError):
        raise FormatError(f"{path}: {claim}: the shape must be three positive integers") from None
    if len(sides) == 3 and min(sides) >= 1 and max(sides) > MAX_SIDE:
        raise MemoryError(f"{path}: {claim}: a side longer than {MAX_SIDE} voxels is far more "
                          f"than memory holds")
    try:
        return check_shape(sides)
    except MemoryError as exc:
        raise MemoryError(f"{path}: {claim}: {exc}") from None
    except (TypeError, ValueError):
        raise FormatError(f"{path}: {claim}: the shape must be three positive integers (the "
                          f"grid convention), got {sides}") from None


def check_bytes(nbytes, path, what):
    """Raise ``MemoryError`` naming ``path`` when ``nbytes`` (for ``what``)
    exceed the memory this process may still allocate (the one check,
    :func:`hivox._inputs.check_fits`, which names the binding limit)."""
    return check_fits(nbytes, f"{path}: {what} needs")


@contextlib.contextmanager
def allocating(path, what):
    """Name the file in a ``MemoryError`` raised while allocating ``what``
    (a limit below what the OS reports, such as ``ulimit -v``, can still
    refuse an allocation that :func:`check_bytes` allowed)."""
    try:
        yield
    except MemoryError as exc:
        if str(exc).startswith(f"{path}:"):
            raise
        raise MemoryError(f"{path}: not enough memory for {what} ({exc or 'MemoryError'})") from None


def read_exactly(fh, nbytes, path, what):
    """Exactly ``nbytes`` from ``fh`` into a new uint8 array, read in chunks:
    a stream that ends early is refused (truncated), and so is one that goes
    on past ``nbytes`` (one byte more is asked for, never more)."""
    with allocating(path, what):
        out = np.empty(nbytes, np.uint8)
    view = memoryview(out)
    pos = 0
    while pos < nbytes:
        chunk = fh.read(min(READ_CHUNK, nbytes - pos))
        if not chunk:
            raise FormatError(f"{path}: {what} is truncated: {pos} of the {nbytes} bytes its "
                              f"header declares")
        view[pos:pos + len(chunk)] = chunk
        pos += len(chunk)
    if fh.read(1):
        raise FormatError(f"{path}: {what} holds more than the {nbytes} bytes its header declares")
    return out


# ----------------------------------------------------------------------- .npy

_NPY_MAGIC = b"\x93NUMPY"


def read_npy_header(fh, path, what):
    """``(shape, fortran_order, dtype, header_bytes)`` of the .npy stream at
    ``fh``, reading at most :data:`MAX_NPY_HEADER` bytes of header whatever
    its length field says (NumPy's own reader reads the whole declared length
    before it checks it).  The dtype is a plain bool, integer, float or
    complex one (no object, structured or sub-array dtype): the caller checks
    it further."""
    magic = fh.read(8)
    if len(magic) < 8 or magic[:6] != _NPY_MAGIC:
        raise FormatError(f"{path}: {what} is not a .npy array (magic {bytes(magic[:6])!r})")
    major, minor = magic[6], magic[7]
    if (major, minor) not in ((1, 0), (2, 0)):
        raise FormatError(f"{path}: {what} has .npy format version {major}.{minor}; versions "
                          f"1.0 and 2.0 are read")
    size = struct.calcsize("<H" if major == 1 else "<I")
    raw = fh.read(size)
    if len(raw) < size:
        raise FormatError(f"{path}: {what} has a truncated .npy header")
    (length,) = struct.unpack("<H" if major == 1 else "<I", raw)
    if length > MAX_NPY_HEADER:
        raise FormatError(f"{path}: {what} declares a .npy header of {length} bytes (at most "
                          f"{MAX_NPY_HEADER} are read)")
    text = fh.read(length)
    if len(text) < length:
        raise FormatError(f"{path}: {what} has a truncated .npy header")
    read = (np.lib.format.read_array_header_1_0 if major == 1
            else np.lib.format.read_array_header_2_0)
    try:
        shape, fortran, dtype = read(io.BytesIO(raw + text))
    except Exception as exc:  # noqa: BLE001 - NumPy raises ValueError, SyntaxError, ...
        raise FormatError(f"{path}: {what} has an invalid .npy header ({exc})") from None
    if dtype.hasobject or dtype.names is not None or dtype.subdtype is not None \
            or dtype.kind not in "biufc":
        raise FormatError(f"{path}: {what} has dtype {dtype}; a plain numeric dtype is needed")
    if any(s < 0 for s in shape):
        raise FormatError(f"{path}: {what} has a negative dimension in its shape {shape}")
    return tuple(int(s) for s in shape), bool(fortran), dtype, 8 + size + length


def npy_nbytes(shape, dtype):
    n = dtype.itemsize
    for s in shape:
        n *= s
    return n


# ------------------------------------------------------------------------ zip

_EOCD = struct.Struct("<4s4H2LH")           # end of central directory record
_ZIP64_LOCATOR = struct.Struct("<4sLQL")
_ZIP64_EOCD = struct.Struct("<4sQ2H2L4Q")


def zip_directory(fh, path, what, max_entries, max_directory):
    """``(entries, directory bytes)`` from the end record of the zip archive
    ``fh``, checked against ``max_entries`` / ``max_directory`` BEFORE
    :mod:`zipfile` reads the central directory (it builds one object per
    entry, so a directory of millions of tiny entries costs gigabytes)."""
    fh.seek(0, os.SEEK_END)
    size = fh.tell()
    tail_len = min(size, _EOCD.size + 0xFFFF)
    fh.seek(size - tail_len)
    tail = fh.read(tail_len)
    at = tail.rfind(b"PK\x05\x06")
    if at < 0 or len(tail) - at < _EOCD.size:
        raise FormatError(f"{path}: not a zip archive (no end of central directory record)")
    _, _, _, _, entries, cd_size, _, _ = _EOCD.unpack_from(tail, at)
    if entries == 0xFFFF or cd_size == 0xFFFFFFFF:
        loc = at - _ZIP64_LOCATOR.size
        if loc < 0 or tail[loc:loc + 4] != b"PK\x06\x07":
            raise FormatError(f"{path}: zip64 archive without its end record locator")
        _, _, offset, _ = _ZIP64_LOCATOR.unpack_from(tail, loc)
        if offset + _ZIP64_EOCD.size > size:
            raise FormatError(f"{path}: zip64 end record at byte {offset} lies past the end of "
                              f"the file ({size} bytes)")
        fh.seek(offset)
        rec = fh.read(_ZIP64_EOCD.size)
        if rec[:4] != b"PK\x06\x06":
            raise FormatError(f"{path}: invalid zip64 end of central directory record")
        fields = _ZIP64_EOCD.unpack(rec)
        entries, cd_size = fields[7], fields[8]
    fh.seek(0)
    if entries > max_entries:
        raise FormatError(f"{path}: {what} holds {entries} zip entries; at most {max_entries} "
                          f"are read")
    if cd_size > min(max_directory, size):
        raise FormatError(f"{path}: {what} declares a zip central directory of {cd_size} bytes "
                          f"(at most {min(max_directory, size)})")
    return entries, cd_size


def check_zip_member(info, path, file_bytes, max_size):
    """Check one member's central directory entry before it is opened: stored
    or deflated, not encrypted, its compressed bytes inside the file, and its
    declared (inflated) size at most ``max_size`` (None: no cap here, the
    caller checks it) and at most what its compressed bytes can inflate to."""
    name = info.filename
    if info.flag_bits & 0x1:
        raise FormatError(f"{path}: zip member {name!r} is encrypted")
    if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
        raise FormatError(f"{path}: zip member {name!r} uses compression method "
                          f"{info.compress_type}; only stored (0) and deflated (8) are read")
    if info.header_offset + 30 + info.compress_size > file_bytes:
        raise FormatError(f"{path}: zip member {name!r} claims {info.compress_size} compressed "
                          f"bytes at byte {info.header_offset}, past the end of the file "
                          f"({file_bytes} bytes)")
    if max_size is not None and info.file_size > max_size:
        raise FormatError(f"{path}: zip member {name!r} declares {info.file_size} bytes; at most "
                          f"{max_size} are allowed for it")
    if info.compress_type == zipfile.ZIP_STORED and info.file_size != info.compress_size:
        raise FormatError(f"{path}: stored zip member {name!r} declares {info.file_size} bytes "
                          f"but holds {info.compress_size}")
    if info.compress_type == zipfile.ZIP_DEFLATED \
            and info.file_size > MAX_DEFLATE_RATIO * info.compress_size + 1024:
        raise FormatError(f"{path}: zip member {name!r} declares {info.file_size} bytes, more "
                          f"than its {info.compress_size} deflated bytes can hold")
