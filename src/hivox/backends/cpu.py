"""CPU backend: Numba ``njit(parallel=True)`` drivers around the shared maths.

Scheduling (the part that is CPU-specific): triangles are binned by the x rows
(x-slabs of voxels) they can touch, and rows are processed in parallel, each
row by one thread.  A thread only ever writes words of its own row, so no two
threads touch the same word: race-free without atomics, and the result is
independent of the thread count and schedule.  A huge triangle is split over
all the rows it spans, so it does not serialize one thread for the whole run.
Rows are dealt to threads interleaved, so a dense band of rows is shared.
"""

import numba
import numpy as np
from numba import prange

from .._jit import jit, pjit

from .._kernels import raster as R
from .._kernels.bits import pair_or_compress, popcount32

# method codes shared with the other backends
CONSERVATIVE, PAPER, SINGLE_AXIS = 0, 1, 2


@pjit
def _count_rows(verts, faces, nx, chunk):
    nchunks = (faces.shape[0] + chunk - 1) // chunk
    counts = np.zeros((nchunks, nx), np.int64)
    for c in prange(nchunks):
        for f in range(c * chunk, min((c + 1) * chunk, faces.shape[0])):
            r0, r1 = R.triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                                         verts[faces[f, 2], 0], nx)
            for r in range(r0, r1 + 1):
                counts[c, r] += 1
    return counts


@pjit
def _fill_rows(verts, faces, nx, chunk, counts):
    nchunks = counts.shape[0]
    starts = np.empty((nchunks, nx), np.int64)
    offsets = np.empty(nx + 1, np.int64)
    total = 0
    for r in range(nx):
        offsets[r] = total
        for c in range(nchunks):
            starts[c, r] = total
            total += counts[c, r]
    offsets[nx] = total
    items = np.empty(total, np.int64)
    for c in prange(nchunks):
        cursor = starts[c].copy()
        for f in range(c * chunk, min((c + 1) * chunk, faces.shape[0])):
            r0, r1 = R.triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                                         verts[faces[f, 2], 0], nx)
            for r in range(r0, r1 + 1):
                items[cursor[r]] = f
                cursor[r] += 1
    return offsets, items


def bin_rows(verts, faces, nx):
    """CSR lists of the triangles that can touch each x row: ``offsets[i]`` to
    ``offsets[i+1]`` index into ``items``; triangles stay in input order."""
    chunk = max(1024, -(-faces.shape[0] // (8 * numba.get_num_threads())))
    counts = _count_rows(verts, faces, nx, chunk)
    return _fill_rows(verts, faces, nx, chunk, counts)


def row_order(nx):
    """Rows dealt round-robin to the threads (prange splits its range into
    contiguous blocks, one a thread)."""
    t = max(1, numba.get_num_threads())
    return np.concatenate([np.arange(s, nx, t) for s in range(t)]).astype(np.int64)


@jit
def _voxelize_row(i, verts, faces, offsets, items, words, nz, method,
                  uv, alpha, threshold, use_alpha):
    """Every triangle binned to row i, written into row i only."""
    nx = words.shape[0]
    ny = words.shape[1]
    for t in range(offsets[i], offsets[i + 1]):
        f = items[t]
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
        bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
        cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
        if method == CONSERVATIVE:
            j0, j1 = R.conservative_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny)
            for j in range(j0, j1 + 1):
                k0, k1 = R.conservative_column(ax, ay, az, bx, by, bz, cx, cy, cz, i, j, nz)
                if k0 <= k1:
                    for w in range(k0 >> 5, (k1 >> 5) + 1):
                        words[i, j, w] |= R.word_mask(w, k0, k1)
            continue
        # -z projection: pixels (x, y), depth z
        j0, j1 = R.zproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny)
        for j in range(j0, j1 + 1):
            k = R.fragment(ax, ay, az, bx, by, bz, cx, cy, cz, i + 0.5, j + 0.5, nz,
                           uv, alpha, threshold, use_alpha, f)
            if k >= 0:
                words[i, j, k >> 5] |= np.uint32(1 << (k & 31))
        if method == SINGLE_AXIS:
            continue
        # -y projection: pixels (x, z), depth y
        k0, k1 = R.yproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, nz)
        for k in range(k0, k1 + 1):
            j = R.fragment(ax, az, ay, bx, bz, by, cx, cz, cy, i + 0.5, k + 0.5, ny,
                           uv, alpha, threshold, use_alpha, f)
            if j >= 0:
                words[i, j, k >> 5] |= np.uint32(1 << (k & 31))
        # -x projection: pixels (y, z), depth x; this row keeps depth i
        j0, j1 = R.xproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny)
        for j in range(j0, j1 + 1):
            k0, k1 = R.xproj_column(ax, ay, az, bx, by, bz, cx, cy, cz, i, j, nz)
            for k in range(k0, k1 + 1):
                d = R.fragment(ay, az, ax, by, bz, bx, cy, cz, cx, j + 0.5, k + 0.5, nx,
                               uv, alpha, threshold, use_alpha, f)
                if d == i:
                    words[i, j, k >> 5] |= np.uint32(1 << (k & 31))


@pjit
def _voxelize_rows(verts, faces, order, offsets, items, words, nz, method,
                   uv, alpha, threshold, use_alpha):
    for r in prange(words.shape[0]):
        _voxelize_row(order[r], verts, faces, offsets, items, words, nz, method,
                      uv, alpha, threshold, use_alpha)


def voxelize_triangles(verts, faces, words, nz, method, uv=None, alpha=None, threshold=0.5):
    """OR the triangles (vertices in grid units) into ``words`` (cleared by
    the caller) with method code ``method``."""
    if faces.shape[0] == 0:
        return words
    use_alpha = alpha is not None
    if not use_alpha:
        uv = np.zeros((1, 3, 2), np.float64)
        alpha = np.ones((1, 1), np.float32)
    offsets, items = bin_rows(verts, faces, words.shape[0])
    _voxelize_rows(verts, faces, row_order(words.shape[0]), offsets, items, words, nz,
                   method, uv, alpha, np.float32(threshold), use_alpha)
    return words


@pjit
def _point_indices(points, nx, ny, nz, out):
    for p in prange(points.shape[0]):
        out[p, 0] = R.depth_index(points[p, 0], nx)
        out[p, 1] = R.depth_index(points[p, 1], ny)
        out[p, 2] = R.depth_index(points[p, 2], nz)


@jit
def _set_indices(idx, words):
    for p in range(idx.shape[0]):
        i, j, k = idx[p, 0], idx[p, 1], idx[p, 2]
        if i >= 0 and j >= 0 and k >= 0:
            words[i, j, k >> 5] |= np.uint32(1 << (k & 31))


def voxel_indices(points, shape):
    """Index of the voxel holding each point (grid units), -1 per axis outside."""
    idx = np.empty((points.shape[0], 3), np.int64)
    if points.shape[0]:
        _point_indices(points, shape[0], shape[1], shape[2], idx)
    return idx


def voxelize_points(points, words, shape):
    """Set the voxel containing each point (grid units)."""
    if points.shape[0]:
        _set_indices(voxel_indices(points, shape), words)
    return words


# ----------------------------------------------------------------- hierarchy

@pjit
def mip_xy(src, dst):
    """dst column (I, J) = OR of src columns (2I..2I+1, 2J..2J+1): the
    paper's column-preserving mip step (Figure 4a)."""
    nx, ny, nw = src.shape
    for I in prange(dst.shape[0]):
        for J in range(dst.shape[1]):
            for w in range(nw):
                v = src[2 * I, 2 * J, w]
                if 2 * J + 1 < ny:
                    v |= src[2 * I, 2 * J + 1, w]
                if 2 * I + 1 < nx:
                    v |= src[2 * I + 1, 2 * J, w]
                    if 2 * J + 1 < ny:
                        v |= src[2 * I + 1, 2 * J + 1, w]
                dst[I, J, w] = v


@pjit
def mip_xyz(src, dst):
    """dst voxel (I, J, K) = OR of the 2x2x2 src voxels below it: the xy OR of
    mip_xy followed by OR-ing bit pairs within the words (Figure 4b)."""
    nx, ny, nw = src.shape
    for I in prange(dst.shape[0]):
        for J in range(dst.shape[1]):
            for W in range(dst.shape[2]):
                out = 0
                for half in range(2):
                    w = 2 * W + half
                    if w >= nw:
                        break
                    v = src[2 * I, 2 * J, w]
                    if 2 * J + 1 < ny:
                        v |= src[2 * I, 2 * J + 1, w]
                    if 2 * I + 1 < nx:
                        v |= src[2 * I + 1, 2 * J, w]
                        if 2 * J + 1 < ny:
                            v |= src[2 * I + 1, 2 * J + 1, w]
                    out |= pair_or_compress(v) << (16 * half)
                dst[I, J, W] = out


# ------------------------------------------------------------ grid queries

@pjit
def _row_counts(words):
    out = np.zeros(words.shape[0], np.int64)
    for i in prange(words.shape[0]):
        s = 0
        for j in range(words.shape[1]):
            for w in range(words.shape[2]):
                s += popcount32(words[i, j, w])
        out[i] = s
    return out


def count(words):
    return int(_row_counts(words).sum()) if words.size else 0


@pjit
def _fill_indices(words, starts, out):
    for i in prange(words.shape[0]):
        p = starts[i]
        for j in range(words.shape[1]):
            for w in range(words.shape[2]):
                v = words[i, j, w]
                b = 0
                while v != 0:
                    if v & 1:
                        out[p, 0] = i
                        out[p, 1] = j
                        out[p, 2] = 32 * w + b
                        p += 1
                    v >>= 1
                    b += 1


def indices(words):
    """(K, 3) int64 indices of the set voxels, in C order (i, then j, then k)."""
    if words.size == 0:
        return np.empty((0, 3), np.int64)
    per_row = _row_counts(words)
    starts = np.concatenate([[0], np.cumsum(per_row)[:-1]]).astype(np.int64)
    out = np.empty((int(per_row.sum()), 3), np.int64)
    _fill_indices(words, starts, out)
    return out


@pjit
def _lookup(words, idx, out):
    for p in prange(idx.shape[0]):
        i, j, k = idx[p, 0], idx[p, 1], idx[p, 2]
        if i < 0 or j < 0 or k < 0:
            out[p] = False
        else:
            out[p] = (words[i, j, k >> 5] >> (k & 31)) & 1 == 1


def contains(words, points, shape):
    """Whether the voxel holding each point (grid units) is set."""
    out = np.zeros(points.shape[0], np.bool_)
    if points.shape[0] and words.size:
        _lookup(words, voxel_indices(points, shape), out)
    return out


# ------------------------------------------------------- backend interface

def voxelize_triangles_into(grid, verts, faces, method, uv, alpha, threshold):
    """Backend entry point: ``verts`` in grid units, ``grid.words`` cleared."""
    voxelize_triangles(verts, faces, grid.words, grid.shape[2], method, uv, alpha, threshold)


def voxelize_points_into(grid, points):
    voxelize_points(points, grid.words, grid.shape)


def voxelize_device_arrays(*args, **kwargs):
    raise TypeError("GPU arrays were given with device='cpu'; pass device='cuda' "
                    "or copy them to the host first")
