"""Dense volumes for scientific tools: ``.npy``, ``.tif`` (tifffile), ``.nrrd``
(pynrrd).

=======  ==========================  =============================================
format   array                       placement
=======  ==========================  =============================================
.npy     bool (nx, ny, nz), C order  none (load with origin=/pitch=)
.tif     uint8 0/255 pages, (z, y, x) ``hivox_origin``/``hivox_pitch`` in tifffile's
         (ImageJ/Fiji's z-stack)     JSON description; read back when present
.nrrd    uint8 0/1 (x, y, z), gzip   ``space directions`` = diag(pitch), ``space
                                     origin`` = centre of voxel 0 (NRRD's rule)
=======  ==========================  =============================================

Readers accept any integer, float or bool data (nonzero = set).  Before a
body is read, the header's shape is checked against memory (the grid's words,
and the dense array where the reader holds one: .tif and .nrrd) and against
the file: an uncompressed body must be present in full; a compressed one may
not claim more than its method can inflate from the bytes present, and is
inflated through a bounded reader (never past what the header declares).
The .npy reader memory-maps the file and packs one chunk of x slabs at a
time.  The .npy writer streams one chunk of x slabs at a time; the .tif and
.nrrd writers hold the dense uint8 volume (their libraries take whole arrays).

NRRD bodies are decoded here, not by pynrrd (whose reader inflates a gzip
body whole, and follows a ``data file`` field to any path): ``raw``,
``gzip``, ``bzip2`` and ``ascii`` encodings, ``line skip`` and ``byte skip``
(``byte skip: -1`` for raw data only); detached data (``data file``) is
refused, a file never makes the reader open another one.
"""

from __future__ import annotations

import bisect
import bz2
import io
import os
import struct
import warnings
import zlib

import numpy as np

from ..grid import BitGrid, words_shape
from . import FormatError
from ._limits import (MAX_DEFLATE_RATIO, READ_CHUNK, allocating, check_bytes, check_grid,
                      read_exactly, read_npy_header)
from ._words import dense_chunks, host_words, pack, x_chunks, z_slice
from .atomic import atomic_open
from .._typing import PathLike

#: a TIFF decoder (deflate, LZW, PackBits, ...) inflates at most this many
#: bytes per stored byte (LZW's bound, the loosest of them, is about 2730)
MAX_TIFF_RATIO = 4096


def _check(shape, path):
    return check_grid(shape, path, f"header claims a {tuple(shape)} grid")


def _check_dtype(dtype, path):
    if not (dtype == np.bool_ or np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)):
        raise FormatError(f"{path}: voxel data of dtype {dtype} is not bool, integer or float")


def _pack_array(a, shape, path):
    """Words of a dense (nx, ny, nz) array-like (memory-mapped is fine),
    packed one chunk of x slabs at a time."""
    with allocating(path, "the grid's words"):
        words = np.zeros(words_shape(shape), np.uint32)
        for x0, x1 in x_chunks(shape):
            words[x0:x1] = pack(np.asarray(a[x0:x1]) != 0)
    return words


# ---------------------------------------------------------------------- .npy

def write_npy(grid: BitGrid, path: PathLike) -> None:
    """Write the dense bool (nx, ny, nz) array (NumPy .npy, C order)."""
    with atomic_open(path) as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.bool_)),
                 "fortran_order": False, "shape": tuple(grid.shape)})
        for _, _, dense in dense_chunks(grid):
            fh.write(np.ascontiguousarray(dense).tobytes())


def read_npy(path: PathLike) -> BitGrid:
    """Read a 3D .npy array (nonzero = set) as a grid with origin 0, pitch 1."""
    path = os.fspath(path)
    with open(path, "rb") as fh:
        shape, fortran, dtype, offset = read_npy_header(fh, path, "the .npy file")
    if len(shape) != 3 or min(shape, default=0) < 1:
        raise FormatError(f"{path}: .npy array must be 3D and non-empty, got shape {shape}")
    _check_dtype(dtype, path)
    need = offset + dtype.itemsize * shape[0] * shape[1] * shape[2]
    have = os.path.getsize(path)
    if have < need:
        raise FormatError(f"{path}: .npy body is truncated ({have} bytes, the header needs {need})")
    shape = _check(shape, path)
    a = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape,
                  order="F" if fortran else "C")
    try:
        words = _pack_array(a, shape, path)
    finally:
        del a
    return BitGrid(words, shape)


# ---------------------------------------------------------------------- .tif

def _require(module, package, what):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(f"{what} needs {package}: pip install 'hivox[formats]' "
                          f"(or pip install {package})") from None


def write_tif(grid: BitGrid, path: PathLike, *, compression: str | None = "zlib") -> None:
    """Write a z-stack of uint8 pages (0 empty, 255 set), page k the slice
    z = k as a (ny, nx) image (ImageJ/Fiji axis order ZYX)."""
    tifffile = _require("tifffile", "tifffile", ".tif volumes")
    words = host_words(grid)
    nx, ny, nz = grid.shape
    stack = np.empty((nz, ny, nx), np.uint8)
    for k in range(nz):
        stack[k] = z_slice(words, k).T.astype(np.uint8) * np.uint8(255)
    meta = {"axes": "ZYX", "hivox_origin": [float(v) for v in grid.origin],
            "hivox_pitch": [float(v) for v in grid.pitch]}
    # tifffile wants a named file or a seekable buffer: compress into memory
    # (binary stacks compress well), then write atomically
    buf = io.BytesIO()
    tifffile.imwrite(buf, stack, photometric="minisblack", compression=compression, metadata=meta)
    with atomic_open(path) as fh:
        fh.write(buf.getvalue())


def read_tif(path: PathLike) -> BitGrid:
    """Read a (z, y, x) stack (or one (y, x) page) as a grid; the placement
    comes from a hivox-written description, else origin 0, pitch 1."""
    tifffile = _require("tifffile", "tifffile", ".tif volumes")
    path = os.fspath(path)
    _check_tif_chain(path)
    try:
        tif = tifffile.TiffFile(path)
    except Exception as exc:  # noqa: BLE001 - tifffile raises several types
        raise FormatError(f"{path}: not a readable TIFF file ({exc})") from None
    with tif:
        try:
            # tifffile parses IFDs lazily: any attribute may meet a broken tag
            series = tif.series[0] if tif.series else None
            shp = () if series is None else tuple(int(s) for s in series.shape)
            dtype = None if series is None else np.dtype(series.dtype)
            meta = (tif.shaped_metadata or [{}])[0] if hasattr(tif, "shaped_metadata") else {}
        except MemoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - tifffile raises many types on broken tags
            raise FormatError(f"{path}: invalid TIFF structure ({type(exc).__name__}: "
                              f"{exc})") from None
        if series is None:
            raise FormatError(f"{path}: TIFF file holds no image")
        if len(shp) == 2:
            shp = (1,) + shp
        if len(shp) != 3:
            raise FormatError(f"{path}: TIFF volume must be (z, y, x), got shape {series.shape}")
        assert dtype is not None   # read with the series
        _check_dtype(dtype, path)
        nz, ny, nx = shp
        _check_tif_size(tif, series, nx * ny * nz * dtype.itemsize, path)
        shape = _check((nx, ny, nz), path)
        try:
            with allocating(path, "the TIFF volume"):
                data = series.asarray().reshape(nz, ny, nx)
        except MemoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - truncated strips, bad compression, ...
            raise FormatError(f"{path}: could not read the TIFF pages ({type(exc).__name__}: "
                              f"{exc})") from None
    origin, pitch = _meta_vec(meta, "hivox_origin", 0.0), _meta_vec(meta, "hivox_pitch", 1.0)
    if np.any(pitch <= 0):
        raise FormatError(f"{path}: hivox_pitch must be positive, got {pitch.tolist()}")
    words = _pack_array(data.transpose(2, 1, 0), shape, path)
    return BitGrid(words, shape, origin, pitch)


def _check_tif_chain(path):
    """Walk the chain of image file directories (IFDs) before tifffile does:
    every IFD inside the file, none overlapping another (so a chain that
    loops back is refused, and there are at most size / 18 of them: tifffile
    builds one page object per IFD and follows a loop for a very long time)."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(16)
        if len(head) < 8 or head[:2] not in (b"II", b"MM"):
            raise FormatError(f"{path}: not a TIFF file (byte order mark {head[:2]!r})")
        order = "<" if head[:2] == b"II" else ">"
        (magic,) = struct.unpack(order + "H", head[2:4])
        if magic == 42:
            offset, count_fmt, entry, next_fmt = struct.unpack(order + "I", head[4:8])[0], "H", 12, "I"
        elif magic == 43 and len(head) == 16:
            offset, count_fmt, entry, next_fmt = struct.unpack(order + "Q", head[8:16])[0], "Q", 20, "Q"
        else:
            raise FormatError(f"{path}: not a TIFF file (magic {magic}, expected 42 or 43)")
        taken = []
        while offset:
            cn, nn = struct.calcsize(count_fmt), struct.calcsize(next_fmt)
            if offset + cn > size:
                raise FormatError(f"{path}: TIFF directory {len(taken)} at byte {offset} lies past "
                                  f"the end of the file ({size} bytes)")
            fh.seek(offset)
            (n,) = struct.unpack(order + count_fmt, fh.read(cn))
            end = offset + cn + n * entry + nn
            if end > size:
                raise FormatError(f"{path}: TIFF directory {len(taken)} at byte {offset} claims {n} "
                                  f"entries, past the end of the file ({size} bytes)")
            # the directories seen so far are disjoint: sorted by start, only
            # the neighbours of the new one can overlap it
            at = bisect.bisect_left(taken, (offset, end))
            if (at > 0 and taken[at - 1][1] > offset) or (at < len(taken) and taken[at][0] < end):
                raise FormatError(f"{path}: TIFF directory {len(taken)} at byte {offset} overlaps "
                                  f"an earlier one (the directory chain loops)")
            taken.insert(at, (offset, end))
            fh.seek(end - nn)
            (offset,) = struct.unpack(order + next_fmt, fh.read(nn))


def _check_tif_size(tif, series, nbytes, path):
    """The volume's dense bytes against the file, then against memory: no
    more than the file holds when every page is stored uncompressed, no more
    than :data:`MAX_TIFF_RATIO` times it otherwise (tifffile allocates the
    whole volume before it reads a strip)."""
    size = os.path.getsize(path)
    try:
        compressed = any(int(getattr(p, "compression", 1)) != 1 for p in series.pages
                         if p is not None)
    except Exception as exc:  # noqa: BLE001 - a broken page list
        raise FormatError(f"{path}: invalid TIFF pages ({type(exc).__name__}: {exc})") from None
    limit = size * (MAX_TIFF_RATIO if compressed else 1)
    if nbytes > limit:
        raise FormatError(f"{path}: TIFF header claims a {tuple(series.shape)} {series.dtype} "
                          f"volume ({nbytes} bytes), more than the file's {size} "
                          f"{'compressed ' if compressed else ''}bytes can hold")
    check_bytes(nbytes, path, f"the TIFF volume {tuple(series.shape)} {series.dtype}")


def _meta_vec(meta, key, default):
    try:
        v = np.asarray(meta.get(key, [default] * 3), np.float64) if isinstance(meta, dict) \
            else np.full(3, default)
    except (TypeError, ValueError):
        v = np.full(3, default)
    return v if v.shape == (3,) and np.all(np.isfinite(v)) else np.full(3, default)


# --------------------------------------------------------------------- .nrrd

def write_nrrd(grid: BitGrid, path: PathLike, *, encoding: str = "gzip") -> None:
    """Write a uint8 (x, y, z) NRRD volume with its placement."""
    nrrd = _require("nrrd", "pynrrd", ".nrrd volumes")
    header = {"type": "uint8", "dimension": 3, "space dimension": 3,
              "space directions": np.diag(grid.pitch),
              "space origin": grid.origin + 0.5 * grid.pitch,
              "kinds": ["domain", "domain", "domain"], "encoding": encoding}
    with atomic_open(path) as fh:
        nrrd.write(fh, grid.to_dense().astype(np.uint8), header)


def read_nrrd(path: PathLike) -> BitGrid:
    """Read a 3D NRRD volume (nonzero = set) with its placement."""
    nrrd = _require("nrrd", "pynrrd", ".nrrd volumes")
    path = os.fspath(path)
    with open(path, "rb") as fh:
        try:
            header = nrrd.read_header(fh)
        except Exception as exc:  # noqa: BLE001 - pynrrd raises several types
            raise FormatError(f"{path}: not a valid NRRD header ({exc})") from None
        try:
            sizes = [int(s) for s in np.atleast_1d(header.get("sizes", []))]
            dimension = int(header.get("dimension", 0))
        except (TypeError, ValueError, OverflowError):
            raise FormatError(f"{path}: NRRD 'sizes' must be integers, got "
                              f"{header.get('sizes')!r}") from None
        if dimension != 3 or len(sizes) != 3 or min(sizes) < 1:
            raise FormatError(f"{path}: NRRD volume must have 3 axes, got sizes {sizes}")
        try:
            pitch, origin = _nrrd_placement(header, path)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, FormatError):
                raise
            raise FormatError(f"{path}: invalid NRRD placement fields ({exc})") from None
        data = _nrrd_data(header, fh, path, tuple(sizes))
    shape = _check(sizes, path)             # the words, once the data is known to be there
    return BitGrid(_pack_array(data, shape, path), shape, origin, pitch)


_NRRD_TYPES = {}
for _names, _code in ((("signed char", "int8", "int8_t"), "i1"),
                      (("uchar", "unsigned char", "uint8", "uint8_t"), "u1"),
                      (("short", "short int", "signed short", "signed short int", "int16",
                        "int16_t"), "i2"),
                      (("ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"),
                       "u2"),
                      (("int", "signed int", "int32", "int32_t"), "i4"),
                      (("uint", "unsigned int", "uint32", "uint32_t"), "u4"),
                      (("longlong", "long long", "long long int", "signed long long",
                        "signed long long int", "int64", "int64_t"), "i8"),
                      (("ulonglong", "unsigned long long", "unsigned long long int", "uint64",
                        "uint64_t"), "u8"),
                      (("float",), "f4"), (("double",), "f8")):
    for _name in _names:
        _NRRD_TYPES[_name] = _code


def _nrrd_int(header, keys, path, default):
    for key in keys:
        if key in header:
            try:
                return int(header[key])
            except (TypeError, ValueError, OverflowError):
                raise FormatError(f"{path}: NRRD {key!r} must be an integer, got "
                                  f"{header[key]!r}") from None
    return default


def _nrrd_data(header, fh, path, shape):
    """The (x, y, z) voxel array of the body at ``fh``, its size checked
    against the file, then against memory, before it is read (see the module
    docstring for the encodings read)."""
    for key in ("data file", "datafile"):
        if key in header:
            raise FormatError(f"{path}: NRRD {key!r} (detached data) is not read; a .nrrd file "
                              f"must hold its data")
    kind = str(header.get("type", "")).strip()          # NRRD's names are lower case
    if kind not in _NRRD_TYPES:
        raise FormatError(f"{path}: NRRD 'type' {header.get('type')!r} is not a number type")
    encoding = str(header.get("encoding", "")).strip()
    dtype = np.dtype(_NRRD_TYPES[kind])
    if dtype.itemsize > 1 and encoding not in ("ascii", "text", "txt"):
        endian = str(header.get("endian", "")).strip()
        if endian not in ("little", "big"):
            raise FormatError(f"{path}: NRRD 'endian' must be 'little' or 'big' for {kind} "
                              f"data, got {header.get('endian')!r}")
        dtype = dtype.newbyteorder("<" if endian == "little" else ">")
    n = shape[0] * shape[1] * shape[2]
    nbytes = n * dtype.itemsize
    volume = f"the NRRD volume {shape} {kind}"    # checked against memory once the file holds it
    line_skip = _nrrd_int(header, ("line skip", "lineskip"), path, 0)
    byte_skip = _nrrd_int(header, ("byte skip", "byteskip"), path, 0)
    if line_skip < 0 or byte_skip < -1:
        raise FormatError(f"{path}: NRRD 'line skip' ({line_skip}) must be >= 0 and 'byte skip' "
                          f"({byte_skip}) >= -1")
    for _ in range(line_skip):
        if not fh.readline():
            raise FormatError(f"{path}: NRRD 'line skip' {line_skip} runs past the end of the file")
    size = os.fstat(fh.fileno()).st_size
    what = f"the NRRD data ({shape} {kind}, {encoding})"
    if encoding == "raw":
        start = size - nbytes if byte_skip == -1 else fh.tell() + byte_skip
        if start < fh.tell() or size - start < nbytes:
            raise FormatError(f"{path}: NRRD raw data is truncated: sizes {shape} of {kind} need "
                              f"{nbytes} bytes, the file holds {max(0, size - start)}")
        check_bytes(nbytes, path, volume)
        fh.seek(start)
        raw = read_exactly(fh, nbytes, path, what)
    elif encoding in ("gzip", "gz", "bzip2", "bz2"):
        if byte_skip == -1 or byte_skip > READ_CHUNK:
            raise FormatError(f"{path}: NRRD 'byte skip' {byte_skip} with {encoding} data is not "
                              f"read (0..{READ_CHUNK})")
        gz = encoding in ("gzip", "gz")
        if gz and nbytes + byte_skip > MAX_DEFLATE_RATIO * (size - fh.tell()) + 1024:
            raise FormatError(f"{path}: NRRD sizes {shape} of {kind} need {nbytes} bytes, more "
                              f"than the file's {size - fh.tell()} gzip bytes can hold")
        check_bytes(nbytes, path, volume)
        decoder = zlib.decompressobj(zlib.MAX_WBITS | 16) if gz else bz2.BZ2Decompressor()
        raw = read_exactly(_Inflating(fh, decoder, path, encoding), nbytes + byte_skip, path,
                           what)[byte_skip:]
    elif encoding in ("ascii", "text", "txt"):
        if byte_skip == -1:
            raise FormatError(f"{path}: NRRD 'byte skip' -1 with ascii data is not read")
        fh.seek(byte_skip, os.SEEK_CUR)
        left = max(0, size - fh.tell())
        if n > left // 2 + 1:
            raise FormatError(f"{path}: NRRD ascii data is truncated: sizes {shape} need {n} "
                              f"numbers, the file's {left} bytes hold at most {left // 2 + 1}")
        check_bytes(nbytes, path, volume)
        check_bytes(8 * (left // 2 + 1) + left, path, what)
        text = fh.read().decode("ascii", "replace")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", DeprecationWarning)
                values = np.fromstring(text, dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning):
            raise FormatError(f"{path}: NRRD ascii data holds something other than "
                              f"numbers") from None
        if values.size != n:
            raise FormatError(f"{path}: NRRD ascii data holds {values.size} numbers; sizes "
                              f"{shape} need {n}")
        return values.reshape(shape[::-1]).transpose(2, 1, 0)
    else:
        raise FormatError(f"{path}: NRRD 'encoding' {header.get('encoding')!r} is not read "
                          f"(raw, gzip, bzip2 and ascii are)")
    # NRRD's first axis is the fastest: (x, y, z) is C order (z, y, x)
    return raw.view(dtype).reshape(shape[::-1]).transpose(2, 1, 0)


class _Inflating:
    """A ``read(n)`` stream of the inflated body, inflating at most ``n``
    bytes per call (zlib's and bz2's ``max_length``), so a bomb is never
    inflated past what the caller asks for; the compressed stream ends the
    data (bytes after it are ignored, as in a gzip file's trailing padding)."""

    def __init__(self, fh, decoder, path, encoding):
        self.fh, self.decoder, self.path, self.encoding = fh, decoder, path, encoding

    def read(self, n):
        d = self.decoder
        while not d.eof:
            if isinstance(d, bz2.BZ2Decompressor):
                data = self.fh.read(READ_CHUNK) if d.needs_input else b""
                if d.needs_input and not data:
                    break
            else:
                data = d.unconsumed_tail or self.fh.read(READ_CHUNK)
                if not data:
                    break
            try:
                out = d.decompress(data, n)
            except (OSError, EOFError, ValueError, zlib.error) as exc:
                raise FormatError(f"{self.path}: corrupt NRRD {self.encoding} data "
                                  f"({exc})") from None
            if out:
                return out
        return b""


def _nrrd_placement(header, path):
    """(pitch, origin) from 'space directions' (or 'spacings') and 'space
    origin' (the centre of the first voxel, NRRD's rule)."""
    pitch, centre0 = np.ones(3), None
    if "space directions" in header:
        d = np.asarray(header["space directions"], np.float64)
        if d.shape != (3, 3) or not np.all(np.isfinite(d)) or np.any(d - np.diag(np.diag(d))) \
                or np.any(np.diag(d) <= 0):
            raise FormatError(f"{path}: NRRD 'space directions' must be a positive diagonal "
                              f"(axis-aligned voxels), got {d.tolist()}")
        pitch = np.diag(d).copy()
    elif "spacings" in header:
        pitch = np.asarray(header["spacings"], np.float64).ravel()
    if "space origin" in header:
        centre0 = np.asarray(header["space origin"], np.float64).ravel()
    if pitch.shape != (3,) or not np.all(np.isfinite(pitch)) or np.any(pitch <= 0) or (
            centre0 is not None and (centre0.shape != (3,) or not np.all(np.isfinite(centre0)))):
        raise FormatError(f"{path}: invalid NRRD placement (pitch {pitch.tolist()}, space origin "
                          f"{None if centre0 is None else centre0.tolist()})")
    origin = np.zeros(3) if centre0 is None else centre0 - 0.5 * pitch
    return pitch, origin
