"""MagicaVoxel ``.vox`` (https://github.com/ephtracy/voxel-model).

Two layouts are written (RIFF-style chunks: id, content bytes N, children
bytes M).  A grid of at most 256 voxels on every axis is one plain model,
the form every reader takes (MagicaVoxel of any version, py-vox-io and the
other readers that predate the scene graph)::

    'VOX ' 150
    MAIN
      SIZE, XYZI          the model: the grid's shape, its set voxels
      RGBA                256-colour palette; voxels use colour index 1

A larger grid must be split into tiles of at most 256 voxels, one model
each (empty tiles included, so the grid's shape survives), and placed by a
scene graph::

    'VOX ' 150
    MAIN
      SIZE, XYZI          one pair per model
      nTRN 0 -> nGRP 1    the scene root and its group
      nTRN 2m+2 -> nSHP 2m+3 -> model m      one transform + shape per model
      LAYR 0
      RGBA

MagicaVoxel places a model of the scene graph by its centre: local voxel
``v`` of a model of size ``s`` lands at ``v - floor(s / 2) + _t``; the writer
sets ``_t = tile offset + floor(s / 2)``.  A file without a scene graph
places each model's voxel ``v`` at ``v`` (all models at the origin: the
frames of an old animation file are read as their union).

Axes map directly: hivox x, y, z are MagicaVoxel x, y, z (z is "up" there).
The format stores no placement: the reader returns pitch 1 and the origin at
the min corner of the models' union (0 for hivox's own files); pass
``hivox.load(path, origin=..., pitch=...)`` to place it.  The reader rejects
rotated transforms (``_r`` other than the identity).

Reading a hostile file: every chunk's content and children sizes are checked
against its parent's bytes, a SIZE against 1..256, an XYZI count against its
chunk's bytes and every voxel against its model's size, every dictionary,
string and child list against the bytes left in its chunk, translations
against 2^24, the scene graph against cycles and a depth of 64, the models'
union against memory, and the voxels all placements write against the
grid's voxel count (a model instanced over itself many times) -- all before
the grid is allocated.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from . import FormatError
from ._limits import allocating, check_grid
from ._words import host_words, indices, or_indices
from .atomic import atomic_open, check_target
from .._typing import PathLike

if TYPE_CHECKING:
    from ..grid import BitGrid

MAX_MODEL = 256
VERSION = 150
DEFAULT_COLOR = (116, 156, 214)
_IDENTITY_ROTATION = 4   # first row: column 0, second row: column 1, all signs +


# ------------------------------------------------------------------ writing

def _chunk(cid, content=b"", children=b""):
    return cid + struct.pack("<ii", len(content), len(children)) + content + children


def _string(s):
    b = s.encode("ascii")
    return struct.pack("<i", len(b)) + b


def _dict(d):
    return struct.pack("<i", len(d)) + b"".join(_string(k) + _string(v) for k, v in d.items())


def _tiles(n):
    return [(o, min(MAX_MODEL, n - o)) for o in range(0, n, MAX_MODEL)]


def _model(size, local):
    xyzi = np.empty((len(local), 4), np.uint8)
    xyzi[:, :3] = local
    xyzi[:, 3] = 1
    return (_chunk(b"SIZE", struct.pack("<iii", *size))
            + _chunk(b"XYZI", struct.pack("<i", len(local)) + xyzi.tobytes()))


def _palette(rgba):
    palette = np.zeros((256, 4), np.uint8)
    palette[:, :3] = np.arange(256)[:, None]   # a grey ramp for the unused entries
    palette[:, 3] = 255
    palette[0] = rgba                          # palette entry 0 is colour index 1
    return _chunk(b"RGBA", palette.tobytes())


def write_vox(grid: BitGrid, path: PathLike, *, color: Sequence[int] | None = DEFAULT_COLOR) -> None:
    """Write ``grid`` as a MagicaVoxel .vox file (see the module docstring):
    one plain model when every side is at most 256 voxels, else models
    placed by a scene graph.

    Parameters
    ----------
    grid : BitGrid
    path : str or os.PathLike
        Written atomically.
    color : 3 or 4 ints in 0..255, or None
        The (r, g, b) or (r, g, b, a) of every voxel (palette colour 1).
        None writes no palette (RGBA chunk): readers use MagicaVoxel's
        default palette.
    """
    from ..grid import BitGrid
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    rgba = None
    if color is not None:
        try:
            rgba = tuple(int(c) for c in color)
        except (TypeError, ValueError):
            rgba = ()
        rgba += (255,) if len(rgba) == 3 else ()
        if len(rgba) != 4 or min(rgba) < 0 or max(rgba) > 255:
            raise ValueError(f"`color` must be 3 or 4 integers in 0..255 (or None), got {color!r}")
    check_target(path)
    words = host_words(grid)
    idx = indices(words, grid.shape)
    palette = _palette(rgba) if rgba is not None else b""
    if max(grid.shape) <= MAX_MODEL:
        body = _model(grid.shape, idx) + palette
    else:
        body = _scene(idx, grid.shape) + palette
    with atomic_open(path) as fh:
        fh.write(b"VOX " + struct.pack("<i", VERSION))
        fh.write(_chunk(b"MAIN", b"", body))


def _scene(idx, shape):
    """Tiles of at most 256^3, one model each, and the scene graph placing them."""
    tiles = [_tiles(n) for n in shape]
    counts = [len(t) for t in tiles]
    # the voxels sorted by tile (C order of the tile index, as the models are written)
    tile = idx // MAX_MODEL
    tid = (tile[:, 0] * counts[1] + tile[:, 1]) * counts[2] + tile[:, 2]
    order = np.argsort(tid, kind="stable")
    bounds = np.searchsorted(tid[order], np.arange(counts[0] * counts[1] * counts[2] + 1))
    models, placements = [], []
    m = 0
    for ox, sx in tiles[0]:
        for oy, sy in tiles[1]:
            for oz, sz in tiles[2]:
                local = idx[order[bounds[m]:bounds[m + 1]]] - (ox, oy, oz)
                models.append(_model((sx, sy, sz), local))
                placements.append((ox + sx // 2, oy + sy // 2, oz + sz // 2))
                m += 1
    graph = [_chunk(b"nTRN", struct.pack("<i", 0) + _dict({}) + struct.pack("<iiii", 1, -1, -1, 1)
                    + _dict({})),
             _chunk(b"nGRP", struct.pack("<i", 1) + _dict({}) + struct.pack("<i", m)
                    + struct.pack(f"<{m}i", *[2 * i + 2 for i in range(m)]))]
    for i, t in enumerate(placements):
        graph.append(_chunk(b"nTRN", struct.pack("<i", 2 * i + 2) + _dict({})
                            + struct.pack("<iiii", 2 * i + 3, -1, 0, 1)
                            + _dict({"_t": f"{t[0]} {t[1]} {t[2]}"})))
        graph.append(_chunk(b"nSHP", struct.pack("<i", 2 * i + 3) + _dict({})
                            + struct.pack("<ii", 1, i) + _dict({})))
    graph.append(_chunk(b"LAYR", struct.pack("<i", 0) + _dict({}) + struct.pack("<i", -1)))
    return b"".join(models) + b"".join(graph)


# ------------------------------------------------------------------ reading

class _Reader:
    """Bounds-checked little-endian reads from one chunk's content."""

    def __init__(self, data, path, what):
        self.data, self.pos, self.path, self.what = data, 0, path, what

    def need(self, n):
        if n < 0 or self.pos + n > len(self.data):
            raise FormatError(f"{self.path}: {self.what} chunk is truncated")

    def i32(self):
        self.need(4)
        (v,) = struct.unpack_from("<i", self.data, self.pos)
        self.pos += 4
        return v

    def string(self):
        n = self.i32()
        self.need(n)
        s = bytes(self.data[self.pos:self.pos + n])
        self.pos += n
        return s.decode("latin-1")

    def dict(self):
        n = self.i32()
        if n < 0 or n > (len(self.data) - self.pos) // 8:
            raise FormatError(f"{self.path}: {self.what} chunk has an invalid dictionary size {n}")
        return {self.string(): self.string() for _ in range(n)}


def _chunks(data, start, end, path):
    """(id, content, children range) of the chunks in ``data[start:end]``."""
    pos = start
    while pos < end:
        if end - pos < 12:
            raise FormatError(f"{path}: truncated chunk header at byte {pos}")
        cid = bytes(data[pos:pos + 4])
        n, m = struct.unpack_from("<ii", data, pos + 4)
        if n < 0 or m < 0 or pos + 12 + n + m > end:
            raise FormatError(f"{path}: chunk {cid!r} at byte {pos} claims {n}+{m} bytes, "
                              f"more than its parent holds")
        yield cid, data[pos + 12:pos + 12 + n], (pos + 12 + n, pos + 12 + n + m)
        pos += 12 + n + m


def read_vox(path: PathLike) -> BitGrid:
    """Read a MagicaVoxel .vox file (plain models or a scene graph) into a
    :class:`BitGrid`.

    Returns
    -------
    BitGrid
        Pitch 1, origin at the min corner of the models' union (see the
        module docstring); every set voxel of every placed model is set,
        whatever its colour.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        data = memoryview(fh.read())
    if len(data) < 8 or bytes(data[:4]) != b"VOX ":
        raise FormatError(f"{path}: not a MagicaVoxel file (magic {bytes(data[:4])!r}, expected b'VOX ')")
    top = list(_chunks(data, 8, len(data), path))
    if not top or top[0][0] != b"MAIN":
        raise FormatError(f"{path}: MagicaVoxel file has no MAIN chunk")
    sizes: list[tuple[int, int, int]] = []
    voxels: list[np.ndarray] = []
    nodes: dict[int, tuple] = {}
    main0, main1 = top[0][2]
    for cid, content, (c0, c1) in _chunks(data, main0, main1, path):
        r = _Reader(content, path, cid.decode("latin-1"))
        if cid == b"SIZE":
            s = (r.i32(), r.i32(), r.i32())
            if min(s) < 1 or max(s) > MAX_MODEL:
                raise FormatError(f"{path}: model {len(sizes)} has size {s}; sizes are 1..256")
            sizes.append(s)
        elif cid == b"XYZI":
            if len(voxels) >= len(sizes):
                raise FormatError(f"{path}: XYZI chunk {len(voxels)} has no SIZE chunk before it")
            k = r.i32()
            if k < 0 or 4 + 4 * k > len(content):
                raise FormatError(f"{path}: XYZI chunk {len(voxels)} claims {k} voxels but holds "
                                  f"{max(0, (len(content) - 4) // 4)}")
            xyz = np.frombuffer(content, np.uint8, count=4 * k, offset=4).reshape(k, 4)[:, :3]
            s = sizes[len(voxels)]
            if k and np.any(xyz.max(axis=0) >= s):
                raise FormatError(f"{path}: model {len(voxels)} has a voxel outside its size {s}")
            voxels.append(xyz)                    # a view of the file: 3 bytes a voxel
        elif cid in (b"nTRN", b"nGRP", b"nSHP"):
            node_id = r.i32()
            r.dict()
            if cid == b"nTRN":
                child = r.i32()
                r.i32(), r.i32()                  # reserved id, layer id
                frames = r.i32()
                t, rot = (0, 0, 0), _IDENTITY_ROTATION
                if frames >= 1:
                    attrs = r.dict()
                    t = _translation(attrs.get("_t", "0 0 0"), path)
                    rot = _rotation(attrs.get("_r", str(_IDENTITY_ROTATION)), path)
                if rot != _IDENTITY_ROTATION:
                    raise FormatError(f"{path}: transform node {node_id} rotates its model "
                                      f"(_r={rot}); rotated models are not supported")
                node = ("T", child, t)
            elif cid == b"nGRP":
                n = r.i32()
                if n < 0 or 4 * n > len(content) - r.pos:
                    raise FormatError(f"{path}: group node {node_id} claims {n} children")
                node = ("G", [r.i32() for _ in range(n)], None)
            else:
                n = r.i32()
                if n < 1:
                    raise FormatError(f"{path}: shape node {node_id} has no model")
                node = ("S", r.i32(), None)
            if node_id in nodes:
                raise FormatError(f"{path}: scene graph node {node_id} is defined twice")
            nodes[node_id] = node
    if len(voxels) != len(sizes):
        raise FormatError(f"{path}: {len(sizes)} SIZE chunks but {len(voxels)} XYZI chunks")
    if not sizes:
        raise FormatError(f"{path}: MagicaVoxel file holds no model")
    if nodes:
        placed = _placements(nodes, len(sizes), path)
        # world box of model m placed at t: [t - floor(s/2), t - floor(s/2) + s)
        lows = [np.asarray(t) - np.asarray(sizes[m]) // 2 for m, t in placed]
    else:
        # no scene graph: every model's voxels at their own coordinates
        placed = [(m, (0, 0, 0)) for m in range(len(sizes))]
        lows = [np.zeros(3, np.int64) for _ in placed]
    lo = np.min(lows, axis=0)
    hi = np.max([low + sizes[m] for low, (m, _) in zip(lows, placed)], axis=0)
    dims = tuple(int(v) for v in hi - lo)
    shape = check_grid(dims, path, f"its models span a {dims} grid")
    # a model placed by many shape nodes is written once per placement: the
    # work (and a placement's index array) is bounded by the grid, so a few
    # bytes of scene graph cannot make the reader write more voxels than the
    # grid holds (disjoint placements never do)
    placed_voxels = sum(len(voxels[m]) for m, _ in placed)
    if placed_voxels > shape[0] * shape[1] * shape[2]:
        raise FormatError(f"{path}: its {len(placed)} placed models write {placed_voxels} voxels "
                          f"into a {dims} grid of {shape[0] * shape[1] * shape[2]}; models "
                          f"placed over each other that many times are not read")
    from ..grid import BitGrid, words_shape
    with allocating(path, "the grid's words"):
        words = np.zeros(words_shape(shape), np.uint32)
        for low, (m, _) in zip(lows, placed):
            or_indices(words, voxels[m].astype(np.int64) + (low - lo))
    return BitGrid(words, shape, lo.astype(np.float64), 1.0)


def _translation(text, path):
    try:
        t = tuple(int(v) for v in text.split())
    except ValueError:
        raise FormatError(f"{path}: translation '_t' must be three integers, got {text!r}") from None
    if len(t) != 3 or max(abs(v) for v in t) > 1 << 24:
        raise FormatError(f"{path}: translation '_t' must be three integers (|t| <= 2^24), got {text!r}")
    return t


def _rotation(text, path):
    try:
        return int(text)
    except ValueError:
        raise FormatError(f"{path}: rotation '_r' must be an integer, got {text!r}") from None


def _placements(nodes, n_models, path):
    """(model, translation) for every shape reached from the root node 0."""
    if 0 not in nodes:
        raise FormatError(f"{path}: scene graph has no root node 0")
    out = []
    stack = [(0, (0, 0, 0), 0)]
    visits = 0
    while stack:
        nid, t, depth = stack.pop()
        visits += 1
        if nid not in nodes:
            raise FormatError(f"{path}: scene graph refers to missing node {nid}")
        if depth > 64 or visits > 4 * len(nodes) + 4:
            raise FormatError(f"{path}: scene graph has a cycle (or is deeper than 64)")
        kind, ref, tt = nodes[nid]
        if kind == "T":
            stack.append((ref, tuple(a + b for a, b in zip(t, tt)), depth + 1))
        elif kind == "G":
            stack.extend((c, t, depth + 1) for c in reversed(ref))
        else:
            if not 0 <= ref < n_models:
                raise FormatError(f"{path}: shape node {nid} refers to missing model {ref}")
            out.append((ref, t))
    if not out:
        raise FormatError(f"{path}: scene graph places no model")
    return out
