"""Host preparation of the fast winding-number fill, shared by the CPU and
CUDA drivers (the design is the docstring of ``_kernels/winding.py``): the
cap K closing the mesh's boundary, the tree over K, and the crossing records
of ``S - K`` grouped by column.  Everything here is deterministic: the same
mesh and grid give the same arrays."""

from dataclasses import dataclass

import numpy as np
from numba import prange

from ..._jit import jit, pjit
from ..._kernels import fill as KF
from ..._kernels import winding as KW
from .voxelize import expand_items

ROWS = 8                 # column rows per crossing work item
MORTON_BITS = 21         # per axis: 63-bit codes


# ------------------------------------------------------------------ the cap

@jit
def _components(a, b, nv):
    """Label of each vertex 0..nv-1: the smallest vertex of its connected
    part of the graph of edges a[e] - b[e] (union-find; a root is always the
    smallest vertex of its set)."""
    parent = np.arange(nv)
    for e in range(a.shape[0]):
        x = a[e]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        y = b[e]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x < y:
            parent[y] = x
        elif y < x:
            parent[x] = y
    for v in range(nv):
        x = v
        while parent[x] != x:
            x = parent[x]
        parent[v] = x
    return parent


def _rotated(tri):
    """Oriented triangles (T, 3) rotated so their smallest vertex comes first
    (the same triangle with the same orientation gives the same row)."""
    k = np.argmin(tri, axis=1)
    rows = np.arange(tri.shape[0])
    return np.stack([tri[rows, k], tri[rows, (k + 1) % 3], tri[rows, (k + 2) % 3]], axis=1)


def _cancel_pairs(s_keys, k_keys):
    """Masks of the rows of ``s_keys`` and ``k_keys`` (oriented triangles)
    that pair up with an identical row of the other: as many of each as the
    smaller count, the first ones in order."""
    keys = np.concatenate([s_keys, k_keys])
    tag = np.r_[np.zeros(len(s_keys), np.int64), np.ones(len(k_keys), np.int64)]
    order = np.lexsort((tag, keys[:, 2], keys[:, 1], keys[:, 0]))
    sk, st = keys[order], tag[order]
    new_group = np.r_[True, np.any(sk[1:] != sk[:-1], axis=1)]
    g = np.cumsum(new_group) - 1
    n_s = np.bincount(g, weights=st == 0).astype(np.int64)
    n_k = np.bincount(g, weights=st == 1).astype(np.int64)
    pairs = np.minimum(n_s, n_k)
    run = g * 2 + st
    pos = np.arange(run.size)
    first = np.maximum.accumulate(np.where(np.r_[True, run[1:] != run[:-1]], pos, 0))
    cancel = np.empty(run.size, bool)
    cancel[order] = (pos - first) < pairs[g]
    return cancel[:len(s_keys)], cancel[len(s_keys):]


def boundary_cap(verts, faces):
    """``(chain, flag_only, cap)`` face arrays (indices into ``verts``).

    ``cap`` is K: for each connected part of the mesh's boundary chain (edges
    whose uses in either direction do not cancel, vertices identified by
    exact coordinates), the fan from its smallest vertex over its edges, so
    ``S - K`` is closed.  ``chain`` is ``S - K`` without the triangles that
    appear in both (with the same orientation): the rest of S, then the rest
    of K reversed.  ``flag_only`` are the triangles of S that cancelled: they
    count nothing but still flag the voxel centres near them.
    """
    empty = np.zeros((0, 3), np.int64)
    if faces.shape[0] == 0:
        return faces, empty, empty
    _, first, cid = np.unique(verts + 0.0, axis=0, return_index=True, return_inverse=True)
    cid = cid.reshape(-1)
    cf = cid[faces]
    src = cf.reshape(-1)
    dst = cf[:, [1, 2, 0]].reshape(-1)
    keep = src != dst
    src, dst = src[keep], dst[keep]
    if src.size == 0:
        return faces, empty, empty
    nv = int(cid.max()) + 1
    key = np.minimum(src, dst) * nv + np.maximum(src, dst)
    ukey, inv = np.unique(key, return_inverse=True)
    net = np.rint(np.bincount(inv.reshape(-1), weights=np.where(src < dst, 1.0, -1.0),
                              minlength=ukey.size)).astype(np.int64)
    open_ = np.flatnonzero(net)
    if open_.size == 0:
        return faces, empty, empty
    lo, hi, m = ukey[open_] // nv, ukey[open_] % nv, net[open_]
    e_from = np.repeat(np.where(m > 0, lo, hi), np.abs(m))
    e_to = np.repeat(np.where(m > 0, hi, lo), np.abs(m))
    o = _components(e_from, e_to, nv)[e_from]
    fan = (e_from != o) & (e_to != o)
    cap = np.stack([o[fan], e_from[fan], e_to[fan]], axis=1)
    s_cancel, k_cancel = _cancel_pairs(_rotated(cf), _rotated(cap))
    cap_faces = first[cap]
    chain = np.concatenate([faces[~s_cancel], cap_faces[~k_cancel][:, [0, 2, 1]]])
    return np.ascontiguousarray(chain), np.ascontiguousarray(faces[s_cancel]), cap_faces


# ------------------------------------------------------------------ the tree

def _spread3(x):
    """Bits of x (< 2^21) spread to every third bit."""
    x = x.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def _morton(points):
    lo, hi = points.min(axis=0), points.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    top = (1 << MORTON_BITS) - 1
    q = np.clip(((points - lo) / span * top).astype(np.int64), 0, top)
    return (_spread3(q[:, 0]) << np.uint64(2)) | (_spread3(q[:, 1]) << np.uint64(1)) \
        | _spread3(q[:, 2])


@jit
def _split(codes, s, e):
    """Where the sorted codes[s:e] split at their highest differing bit (the
    middle when they are all equal)."""
    c0 = codes[s]
    c1 = codes[e - 1]
    if c0 == c1:
        return (s + e) // 2
    x = c0 ^ c1
    bit = 0
    while (x >> np.uint64(bit + 1)) != 0:
        bit += 1
    lo = s
    hi = e - 1            # codes[hi] has the bit set, codes[s] has not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if (codes[mid] >> np.uint64(bit)) & np.uint64(1):
            hi = mid
        else:
            lo = mid
    return hi


@jit
def _links(codes, leaf):
    """The tree's links (n, 3): skip, first triangle, triangle count, nodes
    in depth-first order (a node's first child is the next row)."""
    n_tri = codes.shape[0]
    cap = 2 * n_tri
    start = np.empty(cap, np.int64)
    count = np.empty(cap, np.int64)
    right = np.full(cap, -1, np.int64)
    stack = np.empty((256, 4), np.int64)
    top = 0
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = 0, n_tri, -1, 0
    top = 1
    n = 0
    while top > 0:
        top -= 1
        s, e, parent, is_right = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3]
        node = n
        n += 1
        start[node] = s
        count[node] = e - s
        if is_right:
            right[parent] = node
        if e - s <= leaf:
            continue
        m = _split(codes, s, e)
        stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3] = m, e, node, 1
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2], stack[top + 1, 3] = s, m, node, 0
        top += 2
    size = np.ones(n, np.int64)
    for node in range(n - 1, -1, -1):
        if count[node] > leaf:
            size[node] = 1 + size[node + 1] + size[right[node]]
    links = np.empty((n, 3), np.int64)
    for node in range(n):
        links[node, KW.L_SKIP] = node + size[node]
        links[node, KW.L_START] = start[node]
        links[node, KW.L_COUNT] = count[node]
    return links


@jit
def _node(tris, s0, cnt, row):
    """The moments of one node over triangles s0 .. s0+cnt-1 into ``row``."""
    for f in range(KW.NODE_FIELDS):
        row[f] = 0.0
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    area = 0.0
    px = py = pz = 0.0
    for t in range(s0, s0 + cnt):
        for v in range(3):
            lo0 = min(lo0, tris[t, 3 * v])
            lo1 = min(lo1, tris[t, 3 * v + 1])
            lo2 = min(lo2, tris[t, 3 * v + 2])
            hi0 = max(hi0, tris[t, 3 * v])
            hi1 = max(hi1, tris[t, 3 * v + 1])
            hi2 = max(hi2, tris[t, 3 * v + 2])
        ux, uy, uz = tris[t, 3] - tris[t, 0], tris[t, 4] - tris[t, 1], tris[t, 5] - tris[t, 2]
        vx, vy, vz = tris[t, 6] - tris[t, 0], tris[t, 7] - tris[t, 1], tris[t, 8] - tris[t, 2]
        a = 0.5 * np.sqrt((uy * vz - uz * vy) ** 2 + (uz * vx - ux * vz) ** 2
                          + (ux * vy - uy * vx) ** 2)
        area += a
        px += a * (tris[t, 0] + tris[t, 3] + tris[t, 6]) / 3.0
        py += a * (tris[t, 1] + tris[t, 4] + tris[t, 7]) / 3.0
        pz += a * (tris[t, 2] + tris[t, 5] + tris[t, 8]) / 3.0
    if area > 0.0:
        px, py, pz = px / area, py / area, pz / area
    else:
        px, py, pz = 0.5 * (lo0 + hi0), 0.5 * (lo1 + hi1), 0.5 * (lo2 + hi2)
    p = (px, py, pz)
    radius = 0.0
    d = np.empty((3, 3))
    sec = np.empty(6)
    pairs = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
    for t in range(s0, s0 + cnt):
        rho = 0.0
        for v in range(3):
            for k in range(3):
                d[v, k] = tris[t, 3 * v + k] - p[k]
            rho = max(rho, np.sqrt(d[v, 0] ** 2 + d[v, 1] ** 2 + d[v, 2] ** 2))
        radius = max(radius, rho)
        ux, uy, uz = d[1, 0] - d[0, 0], d[1, 1] - d[0, 1], d[1, 2] - d[0, 2]
        vx, vy, vz = d[2, 0] - d[0, 0], d[2, 1] - d[0, 1], d[2, 2] - d[0, 2]
        nvec = (0.5 * (uy * vz - uz * vy), 0.5 * (uz * vx - ux * vz), 0.5 * (ux * vy - uy * vx))
        a = np.sqrt(nvec[0] ** 2 + nvec[1] ** 2 + nvec[2] ** 2)
        c = ((d[0, 0] + d[1, 0] + d[2, 0]) / 3.0, (d[0, 1] + d[1, 1] + d[2, 1]) / 3.0,
             (d[0, 2] + d[1, 2] + d[2, 2]) / 3.0)
        # second moment / area: (sum_v d_v d_v^T + 9 c c^T) / 12
        for q in range(6):
            j, k = pairs[q]
            sec[q] = (d[0, j] * d[0, k] + d[1, j] * d[1, k] + d[2, j] * d[2, k]
                      + 9.0 * c[j] * c[k]) / 12.0
        for i in range(3):
            row[KW.N_M1 + i] += nvec[i]
            for j in range(3):
                row[KW.N_M2 + 3 * i + j] += nvec[i] * c[j]
            for q in range(6):
                row[KW.N_M3 + 6 * i + q] += nvec[i] * sec[q]
        row[KW.N_MU3] += a * rho ** 3
    row[KW.N_P], row[KW.N_P + 1], row[KW.N_P + 2] = px, py, pz
    row[KW.N_R] = radius
    row[KW.N_AREA] = area
    row[KW.N_LO], row[KW.N_LO + 1], row[KW.N_LO + 2] = lo0, lo1, lo2
    row[KW.N_HI], row[KW.N_HI + 1], row[KW.N_HI + 2] = hi0, hi1, hi2
    # u_k = sum_i T[i][i, k], v_i = trace T[i]; symmetric index of (i, k) in xx yy zz xy xz yz
    sym = ((0, 3, 4), (3, 1, 5), (4, 5, 2))
    for k in range(3):
        row[KW.N_U + k] = (row[KW.N_M3 + sym[0][k]] + row[KW.N_M3 + 6 + sym[1][k]]
                           + row[KW.N_M3 + 12 + sym[2][k]])
    for i in range(3):
        t = KW.N_M3 + 6 * i
        row[KW.N_V + i] = row[t] + row[t + 1] + row[t + 2]


@pjit
def _nodes(tris, links, nodes):
    for nd_ in prange(links.shape[0]):
        nd = np.int64(nd_)
        _node(tris, links[nd, KW.L_START], links[nd, KW.L_COUNT], nodes[nd])


def build_tree(verts, cap_faces):
    """``(nodes, links, tris)`` of the tree over the triangles ``cap_faces``:
    triangles sorted along a Morton curve of their centroids, nodes split at
    the codes' highest differing bit, ``tris`` (T, 9) their corners in tree
    order."""
    tris = np.ascontiguousarray(verts[cap_faces].reshape(-1, 9))
    if tris.shape[0] == 0:
        return (np.zeros((0, KW.NODE_FIELDS)), np.zeros((0, 3), np.int64), tris)
    codes = _morton(tris.reshape(-1, 3, 3).mean(axis=1))
    order = np.argsort(codes, kind="stable")
    tris = np.ascontiguousarray(tris[order])
    links = _links(np.ascontiguousarray(codes[order]), KW.LEAF_SIZE)
    nodes = np.empty((links.shape[0], KW.NODE_FIELDS))
    _nodes(tris, links, nodes)
    return nodes, links, tris


# ------------------------------------------------------------------ crossing records

@pjit
def _item_counts(verts, faces, nx, counts):
    for f_ in prange(faces.shape[0]):
        f = np.int64(f_)
        counts[f] = KF.parity_item_count(verts, faces, f, 2, nx, ROWS)


@pjit
def _records(verts, faces, signed, item_face, item_piece, shape, delta, offsets, rec_col, rec_d,
             rec_s, rec_lo, rec_hi, write):
    nx, ny, nz = shape[0], shape[1], shape[2]
    for t_ in prange(item_face.shape[0]):
        t = np.int64(t_)
        f = item_face[t]
        n = KW.crossing_rows(verts, faces, f, item_piece[t], ROWS, signed[f], nx, ny, nz, delta,
                             rec_col, rec_d, rec_s, rec_lo, rec_hi, offsets[t], write)
        if not write:
            offsets[t + 1] = n


@dataclass
class Crossings:
    """Crossing records grouped by column: column c = i * ny + j owns rows
    ``col_start[c]`` .. ``col_start[c + 1] - 1``."""
    col_start: np.ndarray
    d: np.ndarray
    s: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def crossing_records(verts, chain, flag_only, shape, delta=KW.NEAR_DELTA):
    """The records of every column (see :func:`hivox._kernels.winding.crossing_rows`)
    of the triangles ``chain`` (signed) and ``flag_only``."""
    nx, ny, _ = shape
    faces = np.ascontiguousarray(np.concatenate([chain, flag_only]), dtype=np.int64)
    signed = np.r_[np.ones(len(chain), np.int64), np.zeros(len(flag_only), np.int64)]
    shp = np.asarray(shape, np.int64)
    counts = np.empty(faces.shape[0], np.int64)
    if faces.shape[0]:
        _item_counts(verts, faces, nx, counts)
    item_face, item_piece = expand_items(counts)
    offsets = np.zeros(item_face.shape[0] + 1, np.int64)
    none_i, none_f = np.zeros(0, np.int64), np.zeros(0)
    if item_face.shape[0]:
        _records(verts, faces, signed, item_face, item_piece, shp, delta, offsets, none_i,
                 none_f, none_i, none_f, none_f, False)
    np.cumsum(offsets, out=offsets)
    n = int(offsets[-1])
    col, d, s = np.empty(n, np.int64), np.empty(n), np.empty(n, np.int64)
    lo, hi = np.empty(n), np.empty(n)
    if n:
        _records(verts, faces, signed, item_face, item_piece, shp, delta, offsets, col, d, s,
                 lo, hi, True)
    order = np.argsort(col, kind="stable")
    col_start = np.zeros(nx * ny + 1, np.int64)
    np.cumsum(np.bincount(col, minlength=nx * ny), out=col_start[1:])
    return Crossings(col_start, np.ascontiguousarray(d[order]), np.ascontiguousarray(s[order]),
                     np.ascontiguousarray(lo[order]), np.ascontiguousarray(hi[order]))


@dataclass
class WindingSetup:
    """Everything the per-word walk needs, on the host."""
    crossings: Crossings
    nodes: np.ndarray
    links: np.ndarray
    tris: np.ndarray
    margin: float


def winding_setup(verts, faces, shape):
    """The cap, its tree and the crossing records for the mesh (vertices in
    grid units) on a grid of ``shape``.  ``margin``: the rounding slack of a
    certified decision, ours and the reference sum's (its F solid angles)."""
    chain, flag_only, cap = boundary_cap(verts, faces)
    nodes, links, tris = build_tree(verts, cap)
    crossings = crossing_records(verts, chain, flag_only, shape)
    margin = 1e-7 + 1e-14 * faces.shape[0]
    return WindingSetup(crossings, nodes, links, tris, margin)
