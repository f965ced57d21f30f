"""``.ply`` point clouds: one vertex at the centre of every set voxel.

Written as binary little-endian PLY (MeshLab, CloudCompare, Blender and
Open3D read it), with the grid's placement in three header comments::

    comment hivox shape NX NY NZ
    comment hivox origin OX OY OZ
    comment hivox pitch PX PY PZ

so that :func:`read_ply` gives the same grid back.  A PLY file from elsewhere
(no such comments) needs ``pitch=``: its points are voxelized with
:func:`hivox.voxelize_points` (origin half a voxel below the lowest point, so
points on a lattice of that pitch land on voxel centres).

``surface=True`` writes the voxel-face surface mesh instead (the closed,
manifold mesh of :mod:`hivox.io.meshes`), marked by a ``comment hivox
surface`` line; :func:`read_ply` reads such a file back through
:func:`hivox.io.meshes.read_voxel_mesh`.
"""

from __future__ import annotations

import io
import os
import re
import warnings
from typing import TYPE_CHECKING, Literal

import numpy as np

from . import FormatError
from ._limits import allocating, check_bytes, check_grid
from ._words import host_words, indices, words_from_indices
from .atomic import atomic_open
from .._typing import ArrayLike, PathLike

if TYPE_CHECKING:
    from ..grid import BitGrid

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
MAX_HEADER = 1 << 16
_CONTROL = re.compile(rb"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")


def write_ply(grid: BitGrid, path: PathLike, *, dtype: Literal["float32", "float64"] | None = None,
              ascii: bool = False, surface: bool = False) -> None:
    """Write the centres of the set voxels of ``grid`` as a PLY point cloud
    (or, with ``surface=True``, its voxel-face surface as a PLY mesh).

    Parameters
    ----------
    grid : BitGrid
    path : str or os.PathLike
        Written atomically.
    dtype : {"float32", "float64"}, optional
        The vertex coordinates: default "float32" for the point cloud (what
        viewers expect), "float64" for the surface.
    ascii : bool
        A text PLY (point clouds only).
    surface : bool
        Write the closed, manifold voxel-face mesh of
        :func:`hivox.io.meshes.voxel_faces` instead of the points.
    """
    if dtype not in (None, "float32", "float64"):
        raise ValueError(f"`dtype` must be 'float32' or 'float64', got {dtype!r}")
    if surface:
        if ascii:
            raise ValueError("`ascii` must be False with `surface=True` (the surface is written "
                             "as binary PLY)")
        from .meshes import write_ply_surface
        return write_ply_surface(grid, path, dtype=dtype or "float64")
    dtype = dtype or "float32"
    words = host_words(grid)
    pts = (grid.origin + (indices(words, grid.shape) + 0.5) * grid.pitch).astype(dtype)
    prop = "float" if dtype == "float32" else "double"
    f = lambda v: " ".join(repr(float(x)) for x in v)  # noqa: E731
    header = (f"ply\nformat {'ascii' if ascii else 'binary_little_endian'} 1.0\n"
              f"comment hivox shape {grid.shape[0]} {grid.shape[1]} {grid.shape[2]}\n"
              f"comment hivox origin {f(grid.origin)}\ncomment hivox pitch {f(grid.pitch)}\n"
              f"element vertex {pts.shape[0]}\nproperty {prop} x\nproperty {prop} y\n"
              f"property {prop} z\nend_header\n")
    with atomic_open(path) as fh:
        fh.write(header.encode("ascii"))
        if ascii:
            np.savetxt(fh, pts, fmt="%.9g" if dtype == "float32" else "%.17g")
        else:
            fh.write(np.ascontiguousarray(pts, pts.dtype.newbyteorder("<")).tobytes())


def _header(data, path):
    """(format, hivox comments, first element, body offset).  Only the first
    element (the vertices) is read; later elements (faces, ...) may have list
    properties, never parsed."""
    if not (data.startswith(b"ply\n") or data.startswith(b"ply\r\n")):
        raise FormatError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    at = data.find(b"\nend_header", 0, MAX_HEADER)
    if at < 0:
        raise FormatError(f"{path}: not a PLY file (no 'end_header' line in its first "
                          f"{MAX_HEADER} bytes)")
    end = at + 1
    nl = data.find(b"\n", end)
    if nl < 0 or data[end + len(b"end_header"):nl].strip():
        raise FormatError(f"{path}: PLY header is truncated (no line break after 'end_header')")
    try:
        # lines end at "\n" only: str.splitlines would also break at \v, \f, \x1c, ...
        lines = [line.rstrip("\r") for line in data[:end].decode("ascii").split("\n")]
    except UnicodeDecodeError:
        raise FormatError(f"{path}: PLY header is not ASCII") from None
    fmt, comments, elements = None, {}, []
    for line in lines[1:]:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1] if len(parts) > 1 else None
        elif parts[0] == "comment" and len(parts) > 2 and parts[1] == "hivox":
            if parts[2] in comments:
                raise FormatError(f"{path}: PLY header has two 'comment hivox {parts[2]}' lines")
            comments[parts[2]] = parts[3:]
        elif parts[0] == "element":
            # at most 18 digits: a count past 10^18 is no count of bytes present
            if len(parts) != 3 or not parts[2].isdigit() or len(parts[2]) > 18:
                raise FormatError(f"{path}: malformed PLY line {line!r} (element NAME COUNT)")
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise FormatError(f"{path}: PLY property before any element")
            if len(elements) > 1 and len(parts) == 5 and parts[1] == "list":
                continue                      # a later element's list: never read
            if len(parts) != 3:
                raise FormatError(f"{path}: unsupported PLY property {line!r} (list properties "
                                  f"of the vertices are not read)")
            if parts[1] not in _TYPES:
                raise FormatError(f"{path}: unknown PLY type {parts[1]!r}")
            if any(parts[2] == n for n, _ in elements[-1][2]):
                raise FormatError(f"{path}: PLY element {elements[-1][0]!r} has two properties "
                                  f"named {parts[2]!r}")
            elements[-1][2].append((parts[2], _TYPES[parts[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(f"{path}: unknown PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        raise FormatError(f"{path}: PLY file has no leading 'vertex' element")
    names = [n for n, _ in elements[0][2]]
    if not {"x", "y", "z"} <= set(names):
        raise FormatError(f"{path}: PLY vertices have no x, y, z properties")
    return fmt, comments, elements[0], len(elements) == 1, nl + 1


def _placement(comments, path):
    try:
        shape = tuple(int(v) for v in comments["shape"])
        origin = np.array([float(v) for v in comments["origin"]])
        pitch = np.array([float(v) for v in comments["pitch"]])
    except (KeyError, ValueError):
        raise FormatError(f"{path}: malformed 'comment hivox' placement lines") from None
    if len(shape) != 3 or min(shape) < 1 or origin.shape != (3,) or pitch.shape != (3,) \
            or not np.all(np.isfinite(origin)) or not np.all(np.isfinite(pitch)) or np.any(pitch <= 0):
        raise FormatError(f"{path}: invalid 'comment hivox' placement (shape {shape}, origin "
                          f"{origin.tolist()}, pitch {pitch.tolist()})")
    return shape, origin, pitch


def read_ply(path: PathLike, *, pitch: ArrayLike | None = None) -> BitGrid:
    """Read a PLY point cloud into a :class:`BitGrid`: the placement in its
    hivox comments, or (for other files) voxelized at ``pitch``.  A voxel
    surface written with ``surface=True`` is read back as the grid it was
    written from, by :func:`hivox.io.meshes.read_voxel_mesh` (``pitch``, if
    given, then replaces the stored pitch of the lattice)."""
    path = os.fspath(path)
    with open(path, "rb") as fh:
        data = fh.read()
    fmt, comments, (_, count, props), alone, offset = _header(data, path)
    if "surface" in comments:
        from .meshes import read_voxel_mesh
        return read_voxel_mesh(path, pitch=pitch)
    placement = None
    if pitch is None:
        if not {"shape", "origin", "pitch"} <= set(comments):
            raise FormatError(f"{path}: this PLY file has no hivox placement comments; pass "
                              f"pitch=... (the voxel size) to voxelize its points")
        placement = _placement(comments, path)
        check_grid(placement[0], path, f"header claims a {placement[0]} grid")
    order = "<" if fmt == "binary_little_endian" else ">"
    dt = np.dtype([(n, order + t) for n, t in props])
    body = len(data) - offset
    if fmt == "ascii":
        # a vertex line holds len(props) numbers, each at least one byte and a separator
        if count * 2 * len(props) > body + 1:
            raise FormatError(f"{path}: PLY body is truncated: {count} vertex lines of "
                              f"{len(props)} numbers need more than the {body} bytes present")
        check_bytes(count * len(props) * 8 + body, path, f"the {count} PLY vertices")
        if not data[offset:].isascii() or _CONTROL.search(data, offset):
            # NumPy's parser would take a Latin-1 no-break space, or a vertical
            # tab, for a separator
            raise FormatError(f"{path}: ascii PLY body holds bytes that are not printable "
                              f"ASCII, tabs or line breaks")
        try:
            with allocating(path, f"the {count} PLY vertices"), warnings.catch_warnings():
                warnings.simplefilter("ignore")          # "empty input" for count 0
                # vertices alone: every line is read, so a count edited down is
                # refused rather than read as fewer points
                rows = np.loadtxt(io.BytesIO(data[offset:]), dtype=np.float64, ndmin=2,
                                  max_rows=None if alone else count, comments=None) \
                    if count or alone else np.empty((0, len(props)))
        except ValueError as exc:
            raise FormatError(f"{path}: PLY vertex lines must hold {len(props)} numbers "
                              f"({exc})") from None
        if rows.size == 0:
            rows = rows.reshape(0, len(props))
        if rows.shape != (count, len(props)):
            raise FormatError(f"{path}: PLY body is truncated or malformed: {rows.shape[0]} "
                              f"vertex lines of {rows.shape[1] if rows.ndim == 2 else 0} numbers, "
                              f"the header says {count} of {len(props)}")
        cols = {n: rows[:, i] for i, (n, _) in enumerate(props)}
    else:
        if body < count * dt.itemsize:
            raise FormatError(f"{path}: PLY body is truncated: {count} vertices need "
                              f"{count * dt.itemsize} bytes, the file has {body}")
        if alone and body != count * dt.itemsize:
            raise FormatError(f"{path}: PLY body holds {body} bytes, but its {count} vertices "
                              f"(its only element) take {count * dt.itemsize}")
        rec = np.frombuffer(data, dt, count=count, offset=offset)
        cols = {n: rec[n] for n, _ in props}
    with np.errstate(invalid="ignore", over="ignore"):
        pts = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
    if not np.all(np.isfinite(pts)):
        raise FormatError(f"{path}: PLY vertices hold non-finite coordinates")
    from ..grid import BitGrid
    if placement is None:
        from ..voxelize import voxelize_points
        if len(pts) == 0:
            raise FormatError(f"{path}: PLY file holds no points to voxelize")
        h = np.broadcast_to(np.asarray(pitch, np.float64), (3,))
        lo, hi = pts.min(axis=0) - 0.5 * h, pts.max(axis=0) + 0.5 * h
        with allocating(path, f"its points voxelized at pitch {h.tolist()}"):
            return voxelize_points(pts, pitch=h, bounds=np.stack([lo, hi]))
    shape, origin, p = placement
    with np.errstate(invalid="ignore", over="ignore"):
        u = np.floor((pts - origin) / p)
    if len(u) and not (np.all(u >= 0) and np.all(u < np.asarray(shape))):
        raise FormatError(f"{path}: PLY points lie outside the grid its header declares")
    idx = u.astype(np.int64)
    with allocating(path, "the grid's words"):
        words = words_from_indices(shape, idx)
    return BitGrid(words, shape, origin, p)
