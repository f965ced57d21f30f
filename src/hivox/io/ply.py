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
"""

import os

import numpy as np

from ..grid import check_shape
from . import FormatError
from ._words import host_words, indices, words_from_indices
from .atomic import atomic_open

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
MAX_HEADER = 1 << 16


def write_ply(grid, path, *, dtype="float32", ascii=False):
    """Write the centres of the set voxels of ``grid`` as a PLY point cloud.

    ``dtype`` "float32" (default, what viewers expect) or "float64";
    ``ascii=True`` writes a text PLY.
    """
    if dtype not in ("float32", "float64"):
        raise ValueError(f"`dtype` must be 'float32' or 'float64', got {dtype!r}")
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
    end = data.find(b"end_header", 0, MAX_HEADER)
    if not data.startswith(b"ply") or end < 0:
        raise FormatError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    nl = data.find(b"\n", end)
    if nl < 0:
        raise FormatError(f"{path}: PLY header is truncated")
    try:
        lines = data[:end].decode("ascii").splitlines()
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
            comments[parts[2]] = parts[3:]
        elif parts[0] == "element":
            if len(parts) != 3 or not parts[2].isdigit():
                raise FormatError(f"{path}: malformed PLY line {line!r}")
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise FormatError(f"{path}: PLY property before any element")
            if len(parts) != 3:
                raise FormatError(f"{path}: unsupported PLY property {line!r} (list properties "
                                  f"are not read)")
            if parts[1] not in _TYPES:
                raise FormatError(f"{path}: unknown PLY type {parts[1]!r}")
            elements[-1][2].append((parts[2], _TYPES[parts[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise FormatError(f"{path}: unknown PLY format {fmt!r}")
    if not elements or elements[0][0] != "vertex":
        raise FormatError(f"{path}: PLY file has no leading 'vertex' element")
    names = [n for n, _ in elements[0][2]]
    if not {"x", "y", "z"} <= set(names):
        raise FormatError(f"{path}: PLY vertices have no x, y, z properties")
    return fmt, comments, elements[0], nl + 1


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


def read_ply(path, *, pitch=None):
    """Read a PLY point cloud into a :class:`BitGrid`: the placement in its
    hivox comments, or (for other files) voxelized at ``pitch``."""
    path = os.fspath(path)
    with open(path, "rb") as fh:
        data = fh.read()
    fmt, comments, (_, count, props), offset = _header(data, path)
    placement = None
    if pitch is None:
        if not {"shape", "origin", "pitch"} <= set(comments):
            raise FormatError(f"{path}: this PLY file has no hivox placement comments; pass "
                              f"pitch=... (the voxel size) to voxelize its points")
        placement = _placement(comments, path)
        try:
            check_shape(placement[0])
        except MemoryError as exc:
            raise MemoryError(f"{path}: header claims a {placement[0]} grid: {exc}") from None
    order = "<" if fmt == "binary_little_endian" else ">"
    dt = np.dtype([(n, order + t) for n, t in props])
    if fmt == "ascii":
        text = data[offset:].split(b"\n", count)[:count] if count else []
        if len(text) < count or (count and not text[-1].strip()):
            raise FormatError(f"{path}: PLY body is truncated (fewer than {count} vertex lines)")
        try:
            rows = np.array([[float(v) for v in t.split()] for t in text], np.float64).reshape(
                count, len(props))
        except ValueError:
            raise FormatError(f"{path}: PLY vertex lines must hold {len(props)} numbers") from None
        cols = {n: rows[:, i] for i, (n, _) in enumerate(props)}
    else:
        if len(data) - offset < count * dt.itemsize:
            raise FormatError(f"{path}: PLY body is truncated: {count} vertices need "
                              f"{count * dt.itemsize} bytes, the file has {len(data) - offset}")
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
        return voxelize_points(pts, pitch=h, bounds=np.stack([lo, hi]))
    shape, origin, p = placement
    u = np.floor((pts - origin) / p)
    if len(u) and not (np.all(u >= 0) and np.all(u < np.asarray(shape))):
        raise FormatError(f"{path}: PLY points lie outside the grid its header declares")
    idx = u.astype(np.int64)
    return BitGrid(words_from_indices(shape, idx), shape, origin, p)
