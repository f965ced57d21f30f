"""Voxel-face surface meshes (``.obj``, ``.glb``, ``.stl`` through trimesh).

:func:`voxel_faces` builds, without a dense array, one quad (two triangles)
for every EXPOSED voxel face (a set voxel whose neighbour across that face is
empty or outside the grid); faces between two set voxels are left out.  Every
triangle is wound counter-clockwise seen from outside, so its right-hand
normal ``cross(v1 - v0, v2 - v0)`` points away from the voxel: the mesh is
closed and consistently oriented, and its signed volume is the voxel count
times the voxel volume (it opens in Blender and MeshLab as a solid).
Vertices are shared on the voxel lattice.  Where two voxels touch only along
an edge the mesh has a non-manifold edge there, as any voxel surface does.

Reading a voxel mesh back (:func:`read_voxel_mesh`) recovers the grid
exactly: along every (i, j) column the faces facing -z open a run of set
voxels and those facing +z close it.  OBJ files written here carry the grid's
placement in ``# hivox`` comment lines; for other files the placement is
inferred (pitch = the shortest edge per axis, origin = the mesh's min corner,
so the grid is cropped to the set voxels) unless ``shape``/``origin``/``pitch``
are given.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, cast

import numpy as np

from ..grid import words_shape
from . import FormatError
from ._limits import allocating, check_grid
from ._words import CHUNK_VOXELS, exposed, host_words, indices
from .._typing import ArrayLike, NDArray, PathLike, ShapeLike

if TYPE_CHECKING:
    import trimesh

    from ..grid import BitGrid

FILE_TYPES = {".obj": "obj", ".glb": "glb", ".stl": "stl"}


def _require_trimesh():
    from .mesh import require_trimesh
    return require_trimesh("voxel meshes (.obj, .glb, .stl)")


def voxel_faces(grid: BitGrid) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """``(vertices, faces)`` of the exposed voxel faces of ``grid``.

    Returns
    -------
    vertices : (V, 3) float64, world positions of the lattice corners used
    faces : (F, 3) int64, two triangles per exposed face, wound outward
    """
    words = host_words(grid)
    nx, ny, nz = grid.shape
    quads = []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        eb = np.zeros(3, np.int64)
        ec = np.zeros(3, np.int64)
        eb[b] = 1
        ec[c] = 1
        for sign in (1, -1):
            idx = indices(exposed(words, nz, axis, sign), grid.shape)
            if sign > 0:
                idx[:, axis] += 1
            # seen from +axis, (base, +b, +b+c, +c) runs counter-clockwise
            corners = np.stack([idx, idx + eb, idx + eb + ec, idx + ec], axis=1)
            quads.append(corners if sign > 0 else corners[:, ::-1])
    q = np.concatenate(quads) if quads else np.empty((0, 4, 3), np.int64)
    lattice = (q[..., 0] * (ny + 1) + q[..., 1]) * (nz + 1) + q[..., 2]
    ids, inverse = np.unique(lattice.ravel(), return_inverse=True)
    inverse = inverse.reshape(-1, 4)
    corner = np.stack([ids // ((ny + 1) * (nz + 1)), (ids // (nz + 1)) % (ny + 1), ids % (nz + 1)],
                      axis=1)
    vertices = grid.origin + corner * grid.pitch
    faces = np.concatenate([inverse[:, [0, 1, 2]], inverse[:, [0, 2, 3]]], axis=0)
    # keep the two triangles of a quad together (quad-major order)
    faces = faces.reshape(2, -1, 3).transpose(1, 0, 2).reshape(-1, 3)
    return vertices, faces.astype(np.int64)


def to_mesh(grid: BitGrid) -> trimesh.Trimesh:
    """The voxel surface as a ``trimesh.Trimesh`` (see :func:`voxel_faces`)."""
    trimesh = _require_trimesh()
    v, f = voxel_faces(grid)
    return trimesh.Trimesh(v, f, process=False)


def _placement_lines(grid):
    r = lambda a: " ".join(repr(float(x)) for x in a)  # noqa: E731
    return (f"# hivox shape {grid.shape[0]} {grid.shape[1]} {grid.shape[2]}\n"
            f"# hivox origin {r(grid.origin)}\n# hivox pitch {r(grid.pitch)}\n")


def write_voxel_mesh(grid: BitGrid, path: PathLike, *, file_type: str | None = None) -> None:
    """Write the voxel surface of ``grid`` as .obj, .glb or .stl (by the
    extension of ``path`` or ``file_type``)."""
    from .atomic import atomic_open
    path = os.fspath(path)
    ft = file_type or FILE_TYPES.get(os.path.splitext(path)[1].lower())
    if ft not in FILE_TYPES.values():
        raise ValueError(f"`file_type` must be one of {', '.join(FILE_TYPES.values())}, got {ft!r}")
    mesh = to_mesh(grid)
    if ft == "obj":
        text = mesh.export(file_type="obj", include_normals=False, include_color=False,
                           include_texture=False, digits=15, header="hivox voxel surface")
        data = (_placement_lines(grid) + text).encode("ascii")
    else:
        data = cast(bytes, mesh.export(file_type=ft))   # .glb and .stl export bytes
    with atomic_open(path) as fh:
        fh.write(data if isinstance(data, bytes) else data.encode("ascii"))


def _obj_placement(path):
    out = {}
    with open(path, "rb") as fh:
        for _ in range(8):
            line = fh.readline(4096)
            if not line.startswith(b"#"):
                break
            parts = line.decode("ascii", "replace").split()
            if len(parts) > 2 and parts[1] == "hivox":
                out[parts[2]] = parts[3:]
    if not out:
        return None, None, None
    try:
        shape = tuple(int(v) for v in out["shape"])
        origin = np.array([float(v) for v in out["origin"]])
        pitch = np.array([float(v) for v in out["pitch"]])
        if len(shape) != 3 or origin.shape != (3,) or pitch.shape != (3,):
            raise ValueError
    except (KeyError, ValueError):
        raise FormatError(f"{path}: malformed '# hivox' placement comments") from None
    return shape, origin, pitch


def _triangles(path):
    """(F, 3, 3) triangles of a mesh file, loaded with the checks of
    :mod:`hivox.io.mesh`."""
    trimesh = _require_trimesh()
    from .mesh import read_triangles
    v, f = read_triangles(path, trimesh)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise FormatError(f"{path}: mesh faces refer to vertices it does not have")
    if not np.all(np.isfinite(v)):
        raise FormatError(f"{path}: mesh vertices hold non-finite coordinates")
    with allocating(path, f"its {len(f)} triangles"):
        return v[f] if len(f) else np.zeros((0, 3, 3))


def _infer_placement(tri, path):
    pts = tri.reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    edges = np.abs(np.concatenate([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1]]))
    tol = 1e-6 * max(1.0, float(np.abs(pts).max()))
    pitch = np.empty(3)
    for a in range(3):
        e = edges[:, a][edges[:, a] > tol]
        if e.size == 0:
            raise FormatError(f"{path}: not a voxel surface (flat along axis {a})")
        near = e[e < e.min() * 1.01]
        pitch[a] = np.median(near)
    shape = tuple(int(v) for v in np.maximum(1, np.round((hi - lo) / pitch)))
    return shape, lo, pitch


def read_voxel_mesh(path: PathLike, *, shape: ShapeLike | None = None, origin: ArrayLike | None = None,
                    pitch: ArrayLike | None = None) -> BitGrid:
    """Recover the grid from a voxel-face mesh written by :func:`write_voxel_mesh`
    (or any closed, outward-wound mesh made of axis-aligned voxel faces on one
    lattice)."""
    path = os.fspath(path)
    s0, o0, p0 = _obj_placement(path) if path.lower().endswith(".obj") else (None, None, None)
    shape = s0 if shape is None else shape
    origin = o0 if origin is None else origin
    pitch = p0 if pitch is None else pitch
    tri = _triangles(path)
    if shape is None or origin is None or pitch is None:
        if len(tri) == 0:
            raise FormatError(f"{path}: mesh holds no voxel faces (and no placement to make an "
                              f"empty grid from; pass shape=, origin=, pitch=)")
        s1, o1, p1 = _infer_placement(tri, path)
        shape = s1 if shape is None else shape
        origin = o1 if origin is None else origin
        pitch = p1 if pitch is None else pitch
    from ..grid import BitGrid, _vec3
    shape = check_grid(shape, path, f"its placement claims a {shape} grid")
    try:
        origin, pitch = _vec3(origin, "origin"), _vec3(pitch, "pitch", positive=True)
    except (TypeError, ValueError) as exc:
        raise FormatError(f"{path}: invalid placement ({exc})") from None
    nx, ny, nz = shape
    key = np.empty((0, 4), np.int64)
    if len(tri):
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            zf = np.abs(n[:, 2]) > 0.99 * np.linalg.norm(n, axis=1)
            u = (tri[zf].mean(axis=1) - origin) / pitch
            cell = np.stack([np.floor(u[:, 0]), np.floor(u[:, 1]), np.round(u[:, 2])], axis=1)
        if len(cell) and (not np.all(np.isfinite(cell)) or np.any(cell.min(axis=0) < 0)
                          or np.any(cell.max(axis=0) > (nx - 1, ny - 1, nz))):
            raise FormatError(f"{path}: mesh faces lie outside the grid placement")
        key = np.concatenate([cell.astype(np.int64), np.sign(n[zf, 2])[:, None].astype(np.int64)],
                             axis=1)
        key = np.unique(key, axis=0)   # the two triangles of a quad give one key
    with allocating(path, "the grid's words"):
        words = _runs_to_words(key, shape, path)
    return BitGrid(words, shape, origin, pitch)


def _runs_to_words(key, shape, path):
    """Words from the z faces ``key`` (K, 4) = (i, j, k, sign), unique: along
    every (i, j) column a face looking down (-z) at boundary k opens a run of
    set voxels and one looking up closes it.  Done per column from the faces
    alone (no dense array: the work is the faces plus the words they set), so
    a tiny file claiming a large grid costs only the grid's zeroed words.

    The column's boundary events, summed per k (an up and a down face at one
    k cancel: two runs that touch), must alternate open, close, ... and end
    closed; anything else is not a closed, outward-wound voxel surface."""
    nx, ny, nz = shape
    nw = words_shape(shape)[2]
    words = np.zeros((nx, ny, nw), np.uint32)
    if not len(key):
        return words
    col = key[:, 0] * ny + key[:, 1]
    k, d = key[:, 2], np.where(key[:, 3] < 0, 1, -1)
    # sum the events at one (column, k); keys are sorted by (i, j, k, sign)
    ck = col * (nz + 1) + k
    first = np.concatenate([[True], ck[1:] != ck[:-1]])
    d = np.add.reduceat(d, np.flatnonzero(first))
    col, k = col[first], k[first]
    keep = d != 0
    col, k, d = col[keep], k[keep], d[keep]
    # within each column the events must read +1, -1, +1, -1, ...
    start = np.concatenate([[True], col[1:] != col[:-1]])
    pos = np.arange(len(col)) - np.maximum.accumulate(np.where(start, np.arange(len(col)), 0))
    last = np.concatenate([col[1:] != col[:-1], [True]]) if len(col) else np.zeros(0, bool)
    if np.any(d != np.where(pos % 2 == 0, 1, -1)) or np.any(last & (pos % 2 == 0)):
        raise FormatError(f"{path}: not a closed, outward-wound voxel surface (the z faces of "
                          f"a column do not pair up)")
    a, b, c = k[0::2], k[1::2], col[0::2]        # runs [a, b) in column c
    flat = words.reshape(-1)
    w0, w1 = a >> 5, (b - 1) >> 5
    span = w1 - w0 + 1
    # the runs' words, a batch of at most CHUNK_VOXELS words at a time
    ends = np.cumsum(span)
    lo = 0
    while lo < len(a):
        hi = int(np.searchsorted(ends, (ends[lo - 1] if lo else 0) + CHUNK_VOXELS, "right"))
        hi = max(hi, lo + 1)
        s = span[lo:hi]
        run = np.repeat(np.arange(lo, hi), s)
        offset = np.arange(len(run)) - np.repeat(np.cumsum(s) - s, s)
        w = w0[run] + offset
        mask = np.full(len(run), 0xFFFFFFFF, np.uint64)
        head, tail = w == w0[run], w == w1[run]
        mask[head] &= (np.uint64(0xFFFFFFFF) << (a[run][head] & 31).astype(np.uint64))
        mask[tail] &= np.uint64(0xFFFFFFFF) >> (31 - ((b[run][tail] - 1) & 31)).astype(np.uint64)
        np.bitwise_or.at(flat, c[run] * nw + w, (mask & np.uint64(0xFFFFFFFF)).astype(np.uint32))
        lo = hi
    return words
