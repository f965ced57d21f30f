"""``.binvox``, exactly as Patrick Min's specification defines it
(https://www.patrickmin.com/binvox/binvox.html).

The file
--------
An ASCII header::

    #binvox 1
    dim d d d
    translate tx ty tz
    scale s
    data

then the voxels as run-length (value, count) byte pairs, ``count`` in 1..255.
Voxels are ordered with y running fastest, then z, then x: the voxel
``(i, j, k)`` (x, y, z) is number ``i*d*d + k*d + j`` in the stream.  The
centre of voxel ``(i, j, k)`` is ``((i + 0.5) / d) * scale + translate`` (and
likewise for j, k): the d voxels tile ``[translate, translate + scale]``.

In hivox's convention (:mod:`hivox.grid`) that is ``origin = translate`` and
``pitch = scale / d``.  ``translate`` and ``scale`` may be omitted (0 and 1).
``#binvox 2`` files (binvox_merge) carry values 1..255 in set voxels: they are
read as set.

Where trimesh disagrees
-----------------------
trimesh's loader (``trimesh.exchange.binvox.voxel_from_binvox``) builds the
transform ``scale_and_translate(scale / (d - 1), translate)``: it puts the
centre of voxel 0 at ``translate`` and the pitch at ``scale / (d - 1)``, so its
grid covers ``[translate - h/2, translate + scale + h/2]`` with
``h = scale / (d - 1)``: off by half a voxel at the min corner and one voxel
over the whole extent, against the specification's ``((i + 0.5)/d)*scale +
translate``.  hivox follows the specification (``tests/test_io_binvox.py``
shows both placements on one file).

Limits
------
The specification requires ``dim d d d``; readers disagree on the axis order
of non-cubic files (trimesh reads ``dim`` as x y z, binvox-rw-py as x z y), so
a non-cubic ``dim`` is rejected rather than guessed.  Writing needs a cubic
shape and one pitch on every axis.
"""

from __future__ import annotations

import os

import numpy as np

from ..grid import BitGrid, words_shape
from . import FormatError
from ._limits import allocating, check_bytes, check_grid
from ._words import host_words, pack, unpack, x_chunks
from .atomic import atomic_open
from .._typing import PathLike

MAX_HEADER_LINES = 32
MAX_LINE = 1024


def _fmt(x):
    return repr(float(x))


def write_binvox(grid: BitGrid, path: PathLike) -> None:
    """Write ``grid`` (cubic shape, one pitch on every axis) as ``#binvox 1``."""
    nx, ny, nz = grid.shape
    if not nx == ny == nz:
        raise ValueError(f"binvox stores cubic grids (dim d d d), but the grid is {nx}x{ny}x{nz}; "
                         f"voxelize with one resolution N, or save as .npz")
    p = np.asarray(grid.pitch, np.float64)
    if not np.allclose(p, p[0], rtol=1e-9, atol=0.0):
        raise ValueError(f"binvox stores cubic voxels (one scale), but the pitch is {p.tolist()}; "
                         f"voxelize with one resolution N or one pitch, or save as .npz")
    d = nx
    header = (f"#binvox 1\ndim {d} {d} {d}\n"
              f"translate {_fmt(grid.origin[0])} {_fmt(grid.origin[1])} {_fmt(grid.origin[2])}\n"
              f"scale {_fmt(p[0] * d)}\ndata\n").encode("ascii")
    words = host_words(grid)
    with atomic_open(path) as fh:
        fh.write(header)
        fh.write(_encode(words, grid.shape))


def _encode(words, shape):
    """The run-length body: (value, count) pairs, count 1..255."""
    values, lengths = [], []
    for x0, x1 in x_chunks(shape):
        # (x, y, z) -> stream order x, z, y (y fastest)
        stream = unpack(words[x0:x1], shape[2]).transpose(0, 2, 1).ravel()
        edges = np.flatnonzero(stream[1:] != stream[:-1]) + 1
        starts = np.concatenate([[0], edges])
        values.append(stream[starts])
        lengths.append(np.diff(np.concatenate([starts, [stream.size]])))
    v = np.concatenate(values)
    n = np.concatenate(lengths).astype(np.int64)
    # merge runs that continue across chunk boundaries
    first = np.concatenate([[True], v[1:] != v[:-1]])
    heads = np.flatnonzero(first)
    v, n = v[heads], np.add.reduceat(n, heads)
    # split runs longer than 255 into full pairs plus a remainder
    pairs = -(-n // 255)
    out_v = np.repeat(v, pairs).astype(np.uint8)
    out_n = np.full(out_v.size, 255, np.int64)
    last = np.cumsum(pairs) - 1
    out_n[last] = n - 255 * (pairs - 1)
    body = np.empty(2 * out_v.size, np.uint8)
    body[0::2] = out_v
    body[1::2] = out_n
    return body.tobytes()


def _parse_header(data, path):
    """(version, dims, translate, scale, body offset) from the file bytes."""
    pos = 0
    lines = []
    while True:
        end = data.find(b"\n", pos, pos + MAX_LINE + 1)
        if end < 0:
            if not lines:
                raise FormatError(f"{path}: not a binvox file (no '#binvox 1' header line)")
            raise FormatError(f"{path}: truncated or malformed binvox header (no 'data' line)")
        line = data[pos:end].strip()
        pos = end + 1
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            raise FormatError(f"{path}: binvox header line {len(lines) + 1} is not ASCII") from None
        if not lines:
            if text not in ("#binvox 1", "#binvox 2"):
                if text.startswith("#binvox"):
                    raise FormatError(f"{path}: unsupported binvox version {text[7:].strip()!r} "
                                      f"(this reader knows versions 1 and 2)")
                raise FormatError(f"{path}: not a binvox file (first line {text[:40]!r}, "
                                  f"expected '#binvox 1')")
            lines.append(text)
            continue
        if text == "data":
            break
        lines.append(text)
        if len(lines) > MAX_HEADER_LINES:
            raise FormatError(f"{path}: binvox header has no 'data' line in its first "
                              f"{MAX_HEADER_LINES} lines")
    version = int(lines[0][-1])
    fields = {}
    for text in lines[1:]:
        parts = text.split()
        if parts:
            if parts[0] in fields:
                raise FormatError(f"{path}: binvox header has two {parts[0]!r} lines")
            fields[parts[0]] = parts[1:]
    if "dim" not in fields:
        raise FormatError(f"{path}: binvox header has no 'dim' line")
    try:
        dims = tuple(int(s) for s in fields["dim"])
    except ValueError:
        raise FormatError(f"{path}: binvox 'dim' must be three integers, got "
                          f"{' '.join(fields['dim'])!r}") from None
    if len(dims) != 3 or min(dims) < 1:
        raise FormatError(f"{path}: binvox 'dim' must be three positive integers, got {dims}")
    if len(set(dims)) != 1:
        raise FormatError(f"{path}: binvox 'dim {dims[0]} {dims[1]} {dims[2]}' is not cubic; the "
                          f"specification requires equal dimensions (readers disagree on the axis "
                          f"order of non-cubic files)")
    try:
        translate = np.array([float(s) for s in fields.get("translate", ["0", "0", "0"])])
        scale = [float(s) for s in fields.get("scale", ["1"])]
    except ValueError:
        raise FormatError(f"{path}: binvox 'translate'/'scale' must be numbers") from None
    if translate.shape != (3,) or not np.all(np.isfinite(translate)):
        raise FormatError(f"{path}: binvox 'translate' must be three finite numbers, got "
                          f"{translate.tolist()}")
    if len(scale) != 1 or not np.isfinite(scale[0]) or scale[0] <= 0:
        raise FormatError(f"{path}: binvox 'scale' must be one positive number, got {scale}")
    if not scale[0] / dims[0] > 0:
        raise FormatError(f"{path}: binvox 'scale' {scale[0]!r} over dim {dims[0]} gives a voxel "
                          f"size of 0 (the number is too small)")
    return version, dims, translate, scale[0], pos


def read_binvox(path: PathLike) -> BitGrid:
    """Read a ``#binvox 1`` or ``#binvox 2`` file into a :class:`BitGrid`.

    Validated before the grid is allocated: the header (at most 32 lines of
    at most 1024 bytes), the grid's size against memory, the body's length
    and every run (no count 0, no value other than 0/1 in version 1, runs
    covering exactly d^3 voxels: a run past the declared size is refused,
    not clipped).  The run arrays cost about 20 bytes per byte of body
    (checked against memory too); the voxels are expanded one chunk of x
    slabs at a time.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        data = fh.read()
    version, dims, translate, scale, offset = _parse_header(data, path)
    shape = check_grid(dims, path, f"header claims a {dims[0]}^3 grid")
    check_bytes(20 * (len(data) - offset), path, "the binvox runs")
    body = np.frombuffer(data, np.uint8, offset=offset)
    if body.size % 2:
        raise FormatError(f"{path}: binvox body is truncated (odd number of bytes, "
                          f"{body.size}, in the run-length pairs)")
    values, counts = body[0::2], body[1::2].astype(np.int64)
    n = shape[0] * shape[1] * shape[2]
    if counts.size and counts.min() == 0:
        bad = int(np.flatnonzero(counts == 0)[0])
        raise FormatError(f"{path}: binvox run {bad} has count 0 (counts are 1..255)")
    if version == 1 and values.size and values.max() > 1:
        bad = int(np.flatnonzero(values > 1)[0])
        raise FormatError(f"{path}: binvox version 1 run {bad} has value {int(values[bad])} "
                          f"(only 0 and 1 are allowed; version 2 allows 0..255)")
    ends = np.cumsum(counts)
    covered = int(ends[-1]) if ends.size else 0
    if covered < n:
        raise FormatError(f"{path}: binvox body is truncated: its runs cover {covered} of the "
                          f"{n} voxels of a {dims[0]}^3 grid")
    if covered > n:
        raise FormatError(f"{path}: binvox runs overrun the grid: they cover {covered} voxels, "
                          f"but a {dims[0]}^3 grid has {n}")
    with allocating(path, "the grid's words"):
        words = _decode(values != 0, ends - counts, ends, shape)
    return BitGrid(words, shape, translate, scale / shape[0])


def _decode(set_run, starts, ends, shape):
    """Words from validated runs (``starts``/``ends`` linear stream indices)."""
    nx, ny, nz = shape
    words = np.zeros(words_shape(shape), np.uint32)
    s, e = starts[set_run], ends[set_run]
    slab = ny * nz
    for x0, x1 in x_chunks(shape):
        lo, hi = x0 * slab, x1 * slab
        a = np.searchsorted(e, lo, side="right")
        b = np.searchsorted(s, hi, side="left")
        if a >= b:
            continue
        rs = np.clip(s[a:b], lo, hi) - lo
        re = np.clip(e[a:b], lo, hi) - lo
        delta = np.zeros(hi - lo + 1, np.int32)
        np.add.at(delta, rs, 1)
        np.add.at(delta, re, -1)
        stream = np.cumsum(delta[:-1]) > 0
        # stream order (x, z, y) -> (x, y, z)
        dense = stream.reshape(x1 - x0, nz, ny).transpose(0, 2, 1)
        words[x0:x1] = pack(dense)
    return words
