"""Voxel-face surface meshes: ``.obj``, ``.glb``, ``.stl`` and ``.ply``.

:func:`voxel_faces` builds, without a dense array, one quad (two triangles)
for every EXPOSED voxel face (a set voxel whose neighbour across that face is
empty or outside the grid); faces between two set voxels are left out.  The
surface is a closed, oriented 2-manifold:

- every triangle is wound counter-clockwise seen from outside, so its
  right-hand normal ``cross(v1 - v0, v2 - v0)`` points away from the voxel,
  and the signed volume is the voxel count times the voxel volume;
- vertices are shared between the faces that meet there, so every edge is
  used by exactly two triangles (trimesh: ``is_watertight``,
  ``is_winding_consistent``, ``is_volume``);
- where voxels touch only along an edge or at a corner, the vertices there
  are split: each copy belongs to one fan of faces, and the fan around every
  vertex is one disk.  The surface bounds the 6-connected solid: set voxels
  join through shared faces, and where two of them touch only along an edge
  or at a corner the surface passes between them (two voxels sharing no face
  are two closed shells).  Its Euler characteristic is twice that of the
  solid whose edges and vertices count once per face-connected group of the
  set voxels around them.

How the vertices are split
--------------------------
At a lattice vertex, the 2 x 2 x 2 voxels around it (256 configurations)
decide which of the 12 possible faces there are present.  Around each of
the 6 lattice edges leaving the vertex, 0, 2 or 4 faces are present; with 4
(two voxels touching along the edge, diagonally) the two faces of each set
voxel are paired.  Pairing makes every present face's corner at the vertex a
link in a cycle; each cycle is a fan, one vertex copy.  The copies are a
table of the 256 configurations (:func:`_vertex_tables`), so building the
mesh is table look-ups on arrays: no loop over voxels.

One configuration remains that the table cannot resolve alone: a lattice
edge where two voxels touch diagonally and the two voxels are joined through
other voxels around BOTH of its ends.  Both pairs of faces then belong to the
same vertex copy at each end, and the two pairs would share one mesh edge
(four triangles on it).  Those faces (rare: a ring of voxels pinched at an
edge, or two empty voxels touching along an edge inside a solid; they add
about 1% triangles to the tree scene at 256^3) are split further: a vertex
at the middle of the edge for each pair, and a vertex at the centre of each
face, fanned to its corners and midpoints, so the two pairs no longer share
an edge.  All new vertices lie on the voxel faces, so the volume stays
exact.

Files
-----
Each writer stores the grid's placement (shape, origin, pitch) so that
:func:`read_voxel_mesh` gives the same grid back:

=====  =========================================================================
.obj   text; each vertex the shortest decimal that reads back as the same
       float64; ``# hivox shape|origin|pitch`` comment lines at the top
.glb   binary glTF 2.0; float32 positions relative to the grid origin, the
       origin as the node's translation; the placement (float64) in the
       scene's ``extras["hivox"]`` (trimesh: ``scene.metadata["hivox"]``)
.stl   binary STL (float32 world positions, per-triangle normals); the
       placement in the 80-byte header (``hivox placement``, then 3 uint32
       and 6 float64 little-endian), which STL readers ignore
.ply   binary little-endian PLY mesh (float64 vertices, triangle faces) with
       ``comment hivox`` lines, one of them ``comment hivox surface``; written by
       :func:`write_voxel_mesh` with a ``.ply`` path or ``hivox.save(grid,
       path, surface=True)`` (``.ply`` alone is the point cloud of
       :mod:`hivox.io.ply`)
=====  =========================================================================

STL stores triangles without shared vertices: a reader merges coincident
corners, so a reloaded STL is watertight again but has the non-manifold edges
of diagonal contacts back (the other formats keep the split vertices; load
them with ``trimesh.load(path, process=False)``, as trimesh's default
processing merges coincident vertices too).

Reading
-------
Along every (i, j) column the faces facing -z open a run of set voxels and
those facing +z close it.  A mesh without a stored placement (written
elsewhere, or an STL whose header another program rewrote) is placed by
inference: pitch = the shortest edge per axis, origin = the mesh's min corner,
shape = its extent, so the grid is CROPPED to the box of the set voxels (empty
layers at the grid's borders are lost) unless ``shape``/``origin``/``pitch``
are given.
"""

from __future__ import annotations

import functools
import json
import os
import struct
from typing import TYPE_CHECKING

import numpy as np

from . import FormatError
from ._limits import allocating, check_grid
from ._words import CHUNK_VOXELS, exposed, host_words, indices
from .._typing import ArrayLike, NDArray, PathLike, ShapeLike

if TYPE_CHECKING:
    import trimesh

    from ..grid import BitGrid

FILE_TYPES = {".obj": "obj", ".glb": "glb", ".stl": "stl", ".ply": "ply"}

#: the first bytes of the 80-byte header of an STL written here
STL_MAGIC = b"hivox placement\0"
_STL_PLACEMENT = struct.Struct("<3I6d")

# canonical quad corners (seen from +axis, counter-clockwise): base, +b,
# +b+c, +c; at corner k the quad covers (db, dc) of the 2 x 2 cells of its
# plane around that corner (1 = the + side), the face slot a * 4 + db * 2 + dc
_CORNER_SLOT = np.array([3, 1, 0, 2], np.int64)
# quad edge k runs from corner k to k + 1 along (axis index 1 = b, 2 = c):
# the lattice edge slot e * 2 + t (t = 1: towards +e) at its start and end
_EDGE_AXIS = np.array([1, 2, 1, 2], np.int64)
_EDGE_START_T = (1, 1, 0, 0)


def _require_trimesh():
    from .mesh import require_trimesh
    return require_trimesh("voxel meshes (.obj, .glb, .stl, .ply)")


# ------------------------------------------------------------------ tables

@functools.lru_cache(maxsize=None)
def _vertex_tables():
    """For each of the 256 configurations of the 2 x 2 x 2 voxels around a
    lattice vertex (bit ``d0 + 2 d1 + 4 d2`` for the voxel at ``vertex - 1 +
    d``):

    copy : (256, 12) int8
        The vertex copy of each present face slot ``a * 4 + db * 2 + dc``
        (the face of axis ``a`` between the voxels with ``d_a = 0, 1`` and
        ``d_b = db``, ``d_c = dc``, ``b, c = a + 1, a + 2 mod 3``); -1 where
        the face is absent.
    copies : (256,) int64
        The number of copies (fans) of the vertex.
    doubled : (256, 6) bool
        For the lattice edge slot ``e * 2 + t`` (along axis e, towards +e for
        t = 1): the two voxels around it touch diagonally and both pairs of
        faces there belong to one copy.
    """
    copy = np.full((256, 12), -1, np.int8)
    copies = np.zeros(256, np.int64)
    doubled = np.zeros((256, 6), bool)

    def slot(axis, coords):
        return axis * 4 + coords[(axis + 1) % 3] * 2 + coords[(axis + 2) % 3]

    for cfg in range(256):
        def occ(d):
            return (cfg >> (d[0] + 2 * d[1] + 4 * d[2])) & 1
        present = []
        for a in range(3):
            for db in (0, 1):
                for dc in (0, 1):
                    d = [0, 0, 0]
                    d[(a + 1) % 3], d[(a + 2) % 3] = db, dc
                    d1 = list(d)
                    d1[a] = 1
                    if occ(d) != occ(d1):
                        present.append(slot(a, d))
        parent = {s: s for s in present}

        def find(s):
            while parent[s] != s:
                parent[s] = parent[parent[s]]
                s = parent[s]
            return s

        diagonal = {}
        for e in range(3):
            u, v = (e + 1) % 3, (e + 2) % 3
            for t in (0, 1):
                def cell(du, dv):
                    d = [0, 0, 0]
                    d[e], d[u], d[v] = t, du, dv
                    return d
                # the face of axis u at v-offset o and that of axis v at u-offset o
                fu = [slot(u, cell(0, o)) for o in (0, 1)]
                fv = [slot(v, cell(o, 0)) for o in (0, 1)]
                here = [s for s in fu + fv if s in parent]
                if len(here) == 2:
                    parent[find(here[0])] = find(here[1])
                elif len(here) == 4:
                    # diagonal contact: pair the two faces of each set voxel
                    pairs = [(fu[sv], fv[su]) for su in (0, 1) for sv in (0, 1)
                             if occ(cell(su, sv))]
                    for f, g in pairs:
                        parent[find(f)] = find(g)
                    diagonal[e * 2 + t] = pairs
        roots = {}
        for s in present:
            copy[cfg, s] = roots.setdefault(find(s), len(roots))
        copies[cfg] = len(roots)
        for k, ((f, _), (g, _)) in diagonal.items():
            doubled[cfg, k] = find(f) == find(g)
    return copy, copies, doubled


# ------------------------------------------------------------------ surface

def _bits(words, shape, x, y, z):
    """The voxels (x, y, z) (int arrays; outside the grid = 0) as uint8."""
    nx, ny, nz = shape
    inside = (x >= 0) & (x < nx) & (y >= 0) & (y < ny) & (z >= 0) & (z < nz)
    xc, yc, zc = np.clip(x, 0, nx - 1), np.clip(y, 0, ny - 1), np.clip(z, 0, nz - 1)
    w = words[xc, yc, zc >> 5]
    return (((w >> (zc & 31).astype(np.uint32)) & np.uint32(1)).astype(np.uint8)
            & inside.astype(np.uint8))


def _surface(grid):
    """``(lattice, faces, quads)``: vertex positions in grid units (lattice
    corners, and the midpoints and centres of split faces: multiples of 1/2),
    float64 (V, 3); triangles int64 (F, 3) wound outward; the number of
    exposed voxel faces."""
    words = host_words(grid)
    nx, ny, nz = grid.shape
    sy, sx = nz + 1, (ny + 1) * (nz + 1)
    step = np.array([sx, sy, 1], np.int64)
    lids, axes, signs, cells = [], [], [], []
    for axis in range(3):
        for sign in (1, -1):
            idx = indices(exposed(words, nz, axis, sign), grid.shape)
            cells.append(idx)
            base = idx @ step + (step[axis] if sign > 0 else 0)
            eb, ec = step[(axis + 1) % 3], step[(axis + 2) % 3]
            lids.append(base[:, None] + np.array([0, eb, eb + ec, ec], np.int64))
            axes.append(np.full(len(idx), axis, np.int64))
            signs.append(np.full(len(idx), sign > 0))
    lid = np.concatenate(lids)               # (Q, 4) lattice ids, canonical order
    axis = np.concatenate(axes)
    up = np.concatenate(signs)
    nq = len(lid)
    if nq == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), 0
    copy_t, copies_t, doubled_t = _vertex_tables()
    uid, inv = np.unique(lid.ravel(), return_inverse=True)
    inv = inv.reshape(nq, 4)
    ux, rest = np.divmod(uid, sx)
    uy, uz = np.divmod(rest, sy)
    cfg = np.zeros(len(uid), np.int64)
    for d0 in (0, 1):
        for d1 in (0, 1):
            for d2 in (0, 1):
                bit = _bits(words, grid.shape, ux - 1 + d0, uy - 1 + d1, uz - 1 + d2)
                cfg |= bit.astype(np.int64) << (d0 + 2 * d1 + 4 * d2)
    ncopy = copies_t[cfg]
    first = np.cumsum(ncopy) - ncopy
    ccfg = cfg[inv]                          # (Q, 4) configuration at each corner
    vid = first[inv] + copy_t[ccfg, axis[:, None] * 4 + _CORNER_SLOT]
    lattice = np.repeat(np.stack([ux, uy, uz], axis=1), ncopy, axis=0).astype(np.float64)

    # quads with an edge whose two pairs of faces share both end copies
    split = np.zeros(nq, bool)
    bad = None
    if doubled_t[np.unique(cfg)].any():
        bad = np.zeros((nq, 4), bool)
        for k in range(4):
            e = (axis + _EDGE_AXIS[k]) % 3
            t = _EDGE_START_T[k]
            bad[:, k] = (doubled_t[ccfg[:, k], e * 2 + t]
                         & doubled_t[ccfg[:, (k + 1) % 4], e * 2 + 1 - t])
        split = bad.any(axis=1)

    whole = ~split
    v = vid[whole]
    tri = np.stack([v[:, [0, 1, 2]], v[:, [0, 2, 3]]], axis=1)       # (W, 2, 3)
    down = ~up[whole]
    tri[down] = tri[down][:, :, ::-1]
    faces = [tri.reshape(-1, 3)]
    verts = [lattice]
    if split.any():
        faces_s, verts_s = _split_quads(vid[split], lid[split], axis[split], up[split],
                                        np.concatenate(cells)[split], bad[split],
                                        step, len(lattice))
        faces.append(faces_s)
        verts.append(verts_s)
    return np.concatenate(verts), np.concatenate(faces).astype(np.int64), nq


def _split_quads(vid, lid, axis, up, cell, bad, step, nv):
    """Triangles and new vertices of the quads with an edge shared by two
    pairs of faces (see the module docstring): a centre vertex per quad, a
    midpoint per (voxel, edge), each quad fanned from its centre over its
    corners and midpoints."""
    n = len(vid)
    corner = np.stack([lid // step[0], (lid % step[0]) // step[1], lid % step[1]], axis=-1)
    centre = corner.mean(axis=1)
    qi, qk = np.nonzero(bad)
    a_id, b_id = lid[qi, qk], lid[qi, (qk + 1) % 4]
    mid = (corner[qi, qk] + corner[qi, (qk + 1) % 4]) / 2.0
    # the two faces of one voxel along one lattice edge share a midpoint
    edge = np.minimum(a_id, b_id) * 3 + (axis[qi] + _EDGE_AXIS[qk]) % 3
    key = np.stack([cell[qi] @ step, edge], axis=1)
    _, first, minv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    mid_id = np.full((n, 4), -1, np.int64)
    mid_id[qi, qk] = nv + n + minv.reshape(-1)
    centre_id = nv + np.arange(n)
    tris, owner = [], []
    for k in range(4):
        a, b, m = vid[:, k], vid[:, (k + 1) % 4], mid_id[:, k]
        plain = m < 0
        q = np.flatnonzero(plain)
        tris.append(np.stack([centre_id[q], a[q], b[q]], axis=1))
        owner.append(q)
        q = np.flatnonzero(~plain)
        tris += [np.stack([centre_id[q], a[q], m[q]], axis=1),
                 np.stack([centre_id[q], m[q], b[q]], axis=1)]
        owner += [q, q]
    tri, owner = np.concatenate(tris), np.concatenate(owner)
    down = ~up[owner]
    tri[down] = tri[down][:, ::-1]
    return tri, np.concatenate([centre, mid[first]])


def voxel_faces(grid: BitGrid) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The exposed voxel faces of ``grid`` as a closed, manifold triangle mesh.

    Parameters
    ----------
    grid : BitGrid

    Returns
    -------
    vertices : (V, 3) float64
        World positions: lattice corners ``origin + corner * pitch``, split
        where voxels touch only along an edge or at a corner (see the module
        docstring), so several vertices may share a position.
    faces : (F, 3) int64
        Two triangles per exposed face (more for the rare faces split at a
        pinched edge), wound counter-clockwise seen from outside.
    """
    grid = _check_grid_arg(grid)
    lattice, faces, _ = _surface(grid)
    return grid.origin + lattice * grid.pitch, faces


def to_mesh(grid: BitGrid) -> trimesh.Trimesh:
    """The voxel surface of ``grid`` as a ``trimesh.Trimesh`` (see
    :func:`voxel_faces`; built with ``process=False`` so the split vertices
    stay split), its ``metadata["hivox"]`` the grid's placement."""
    grid = _check_grid_arg(grid)
    trimesh = _require_trimesh()
    v, f = voxel_faces(grid)
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.metadata["hivox"] = _placement_dict(grid)
    return mesh


def _check_grid_arg(grid):
    from ..grid import BitGrid
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    return grid


# ------------------------------------------------------------------ writing

def _placement_dict(grid):
    return {"shape": [int(s) for s in grid.shape], "origin": [float(v) for v in grid.origin],
            "pitch": [float(v) for v in grid.pitch]}


def _placement_lines(grid, prefix="#"):
    r = lambda a: " ".join(repr(float(x)) for x in a)  # noqa: E731
    return (f"{prefix} hivox shape {grid.shape[0]} {grid.shape[1]} {grid.shape[2]}\n"
            f"{prefix} hivox origin {r(grid.origin)}\n{prefix} hivox pitch {r(grid.pitch)}\n")


def write_voxel_mesh(grid: BitGrid, path: PathLike, *, file_type: str | None = None) -> None:
    """Write the voxel surface of ``grid`` (:func:`voxel_faces`) as a mesh file.

    Parameters
    ----------
    grid : BitGrid
    path : str or os.PathLike
        Written atomically: a temporary file beside it, renamed into place.
    file_type : {"obj", "glb", "stl", "ply"}, optional
        Default: from the extension of ``path``.

    Notes
    -----
    Every format stores the grid's placement (see the module docstring), so
    :func:`read_voxel_mesh` returns the same grid, shape, origin and pitch.
    """
    from .atomic import atomic_open, check_target
    grid = _check_grid_arg(grid)
    path = os.fspath(path)
    ft = file_type if file_type is not None else FILE_TYPES.get(os.path.splitext(path)[1].lower())
    if ft is None or ft not in FILE_TYPES.values():
        raise ValueError(f"`file_type` must be one of {', '.join(FILE_TYPES.values())}, got {ft!r}"
                         + ("" if file_type is not None else f" (from the extension of {path!r})"))
    if ft == "stl" and max(grid.shape) >= 1 << 32:       # the header's uint32 sides
        raise ValueError(f"`grid` of shape {grid.shape} is too large for an STL header")
    check_target(path)
    lattice, faces, _ = _surface(grid)
    with atomic_open(path) as fh:
        _WRITERS[ft](grid, lattice, faces, fh)


def _world(grid, lattice):
    return grid.origin + lattice * grid.pitch


_ROWS = 1 << 17      # rows formatted / converted at a time


def _write_obj(grid, lattice, faces, fh):
    fh.write(b"# hivox voxel surface\n" + _placement_lines(grid).encode("ascii"))
    v = _world(grid, lattice)
    for s in range(0, len(v), _ROWS):
        block = v[s:s + _ROWS]
        # %r: the shortest text that reads back as the same float64
        fh.write((("v %r %r %r\n" * len(block)) % tuple(block.ravel().tolist())).encode("ascii"))
    for s in range(0, len(faces), _ROWS):
        block = faces[s:s + _ROWS] + 1
        fh.write((("f %d %d %d\n" * len(block)) % tuple(block.ravel().tolist())).encode("ascii"))


def _write_glb(grid, lattice, faces, fh):
    from .._version import __version__
    node = {"name": "voxels", "translation": [float(v) for v in grid.origin]}
    gltf = {"asset": {"version": "2.0", "generator": f"hivox {__version__}"},
            "scene": 0,
            "scenes": [{"nodes": [0], "extras": {"hivox": _placement_dict(grid)}}],
            "nodes": [node]}
    binary = b""
    if len(faces):
        local = (lattice * grid.pitch).astype("<f4")
        pos, idx = local.tobytes(), faces.astype("<u4").tobytes()
        binary = pos + idx
        node["mesh"] = 0
        gltf.update({
            "meshes": [{"name": "voxels", "primitives": [
                {"attributes": {"POSITION": 0}, "indices": 1, "mode": 4}]}],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": len(local), "type": "VEC3",
                 "min": [float(v) for v in local.min(axis=0)],
                 "max": [float(v) for v in local.max(axis=0)]},
                {"bufferView": 1, "componentType": 5125, "count": 3 * len(faces),
                 "type": "SCALAR"}],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": len(pos), "target": 34962},
                {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx), "target": 34963}],
            "buffers": [{"byteLength": len(binary)}]})
    text = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<I4s", len(text), b"JSON") + text
    if binary:
        chunks += struct.pack("<I4s", len(binary), b"BIN\0") + binary
    fh.write(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)


_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _stl_header(grid):
    head = STL_MAGIC + _STL_PLACEMENT.pack(*grid.shape, *grid.origin, *grid.pitch)
    return head + b"\0" * (80 - len(head))


def _write_stl(grid, lattice, faces, fh):
    fh.write(_stl_header(grid) + struct.pack("<I", len(faces)))
    v = _world(grid, lattice)
    for s in range(0, len(faces), _ROWS):
        tri = v[faces[s:s + _ROWS]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        rec = np.zeros(len(tri), _STL_RECORD)
        rec["normal"] = n / np.linalg.norm(n, axis=1, keepdims=True)
        rec["v"] = tri
        fh.write(rec.tobytes())


_PLY_FACE = np.dtype([("n", "u1"), ("i", "<i4", (3,))])


def _write_ply(grid, lattice, faces, fh, dtype="float64"):
    prop = "double" if dtype == "float64" else "float"
    header = ("ply\nformat binary_little_endian 1.0\ncomment hivox surface\n"
              + _placement_lines(grid, "comment")
              + f"element vertex {len(lattice)}\nproperty {prop} x\nproperty {prop} y\n"
              f"property {prop} z\nelement face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    fh.write(header.encode("ascii"))
    v = _world(grid, lattice)
    for s in range(0, len(v), _ROWS):
        fh.write(v[s:s + _ROWS].astype("<f8" if dtype == "float64" else "<f4").tobytes())
    for s in range(0, len(faces), _ROWS):
        rec = np.empty(len(faces[s:s + _ROWS]), _PLY_FACE)
        rec["n"] = 3
        rec["i"] = faces[s:s + _ROWS]
        fh.write(rec.tobytes())


_WRITERS = {"obj": _write_obj, "glb": _write_glb, "stl": _write_stl, "ply": _write_ply}


def write_ply_surface(grid: BitGrid, path: PathLike, *, dtype: str = "float64") -> None:
    """The voxel surface as a PLY mesh (``hivox.save(grid, path,
    surface=True)`` for a ``.ply`` path); ``dtype`` "float64" (default) or
    "float32" for the vertices."""
    from .atomic import atomic_open, check_target
    grid = _check_grid_arg(grid)
    if dtype not in ("float32", "float64"):
        raise ValueError(f"`dtype` must be 'float32' or 'float64', got {dtype!r}")
    check_target(path)
    lattice, faces, _ = _surface(grid)
    with atomic_open(path) as fh:
        _write_ply(grid, lattice, faces, fh, dtype)


# ------------------------------------------------------------------ reading

def _file_type(path):
    ft = FILE_TYPES.get(os.path.splitext(path)[1].lower())
    if ft is not None:
        return ft
    with open(path, "rb") as fh:
        head = fh.read(16)
    if head.startswith(b"glTF"):
        return "glb"
    if head.startswith(b"ply"):
        return "ply"
    if head.startswith(STL_MAGIC):
        return "stl"
    return None


def _parse_placement(out, path, where):
    try:
        shape = tuple(int(v) for v in out["shape"])
        origin = np.array([float(v) for v in out["origin"]])
        pitch = np.array([float(v) for v in out["pitch"]])
        if len(shape) != 3 or origin.shape != (3,) or pitch.shape != (3,):
            raise ValueError
    except (KeyError, ValueError, TypeError, OverflowError):
        raise FormatError(f"{path}: malformed hivox placement ({where})") from None
    return shape, origin, pitch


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
    out.pop("voxel", None)
    if not out:
        return None, None, None
    return _parse_placement(out, path, "'# hivox' comment lines")


def _ply_placement(path):
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    out = {}
    for line in head.split(b"end_header", 1)[0].split(b"\n"):
        parts = line.decode("ascii", "replace").split()
        if len(parts) > 2 and parts[:2] == ["comment", "hivox"] and parts[2] != "surface":
            out[parts[2]] = parts[3:]
    if not out:
        return None, None, None
    return _parse_placement(out, path, "'comment hivox' header lines")


def _stl_placement(path):
    with open(path, "rb") as fh:
        head = fh.read(80)
    if not head.startswith(STL_MAGIC):
        return None, None, None
    if len(head) < 80:
        raise FormatError(f"{path}: STL header is truncated ({len(head)} of 80 bytes)")
    values = _STL_PLACEMENT.unpack_from(head, len(STL_MAGIC))
    return tuple(values[:3]), np.array(values[3:6]), np.array(values[6:])


def _glb_placement(path):
    from .mesh import _json
    with open(path, "rb") as fh:
        head = fh.read(20)
        if len(head) < 20 or head[:4] != b"glTF" or head[16:20] != b"JSON":
            return None, None, None
        (n,) = struct.unpack_from("<I", head, 12)
        size = os.fstat(fh.fileno()).st_size
        if n > size - 20:
            raise FormatError(f"{path}: binary glTF JSON chunk claims {n} bytes, the file holds "
                              f"{size}")
        gltf = _json(fh.read(n), path)
    try:
        extras = gltf["scenes"][gltf.get("scene", 0)]["extras"]["hivox"]
    except (KeyError, IndexError, TypeError, AttributeError):
        return None, None, None
    if not isinstance(extras, dict):
        raise FormatError(f"{path}: malformed hivox placement (glTF scene extras)")
    return _parse_placement(extras, path, "glTF scene extras")


_PLACEMENT_READERS = {"obj": _obj_placement, "ply": _ply_placement, "stl": _stl_placement,
                      "glb": _glb_placement}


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


def read_voxel_mesh(path: PathLike, *, shape: ShapeLike | None = None,
                    origin: ArrayLike | None = None, pitch: ArrayLike | None = None) -> BitGrid:
    """Recover the grid from a voxel-face mesh.

    Parameters
    ----------
    path : str or os.PathLike
        A mesh written by :func:`write_voxel_mesh` (``.obj``, ``.glb``,
        ``.stl``, ``.ply``), or any closed, outward-wound mesh made of
        axis-aligned voxel faces on one lattice (any format trimesh reads).
    shape : 3 ints, optional
    origin, pitch : float or 3 floats, optional
        The grid's placement: where the lattice lies in world space and how
        many voxels it has.  Each one given replaces the one stored in the
        file.  A file without one (written elsewhere) is placed by
        inference from its triangles: pitch = the shortest edge per axis,
        origin = the min corner, shape = the extent, so its grid is cropped
        to the box of its set voxels.

    Returns
    -------
    BitGrid

    Raises
    ------
    ValueError, TypeError
        ``shape``, ``origin`` or ``pitch`` is invalid (before the file is read).
    FileNotFoundError
    hivox.io.FormatError
        The file is not a closed, outward-wound voxel surface on the
        placement's lattice, or its placement is malformed.
    """
    from .._inputs import check_shape
    from ..grid import BitGrid, _vec3
    if shape is not None:
        shape = check_shape(shape, "shape")
    if origin is not None:
        origin = _vec3(origin, "origin")
    if pitch is not None:
        pitch = _vec3(pitch, "pitch", positive=True)
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such file: {path}")
    ft = _file_type(path)
    s0, o0, p0 = _PLACEMENT_READERS[ft](path) if ft in _PLACEMENT_READERS else (None,) * 3
    shape = s0 if shape is None else shape
    origin = o0 if origin is None else origin
    pitch = p0 if pitch is None else pitch

    def checked(shape, origin, pitch):
        shape = check_grid(shape, path, f"its placement claims a {shape} grid")
        try:
            return shape, _vec3(origin, "origin"), _vec3(pitch, "pitch", positive=True)
        except (TypeError, ValueError) as exc:
            raise FormatError(f"{path}: invalid placement ({exc})") from None

    known = shape is not None and origin is not None and pitch is not None
    if known:                          # a stored placement is checked before the mesh is read
        placed = checked(shape, origin, pitch)
    tri = _triangles(path)
    if not known:
        if len(tri) == 0:
            raise FormatError(f"{path}: mesh holds no voxel faces (and no placement to make an "
                              f"empty grid from; pass shape=, origin=, pitch=)")
        s1, o1, p1 = _infer_placement(tri, path)
        shape = s1 if shape is None else shape
        origin = o1 if origin is None else origin
        pitch = p1 if pitch is None else pitch
        placed = checked(shape, origin, pitch)
    shape, origin, pitch = placed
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
        key = np.unique(key, axis=0)   # the triangles of a quad give one key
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
    from ..grid import words_shape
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
