"""CPU backend: Numba ``njit(parallel=True)`` drivers around the shared maths.

Scheduling (the part that is CPU-specific): each triangle becomes one or
more work items of at most ROWS_PER_ITEM x rows (a prefix sum over
per-triangle counts), so a huge triangle is shared among threads instead of
serializing one.  Blocks of items are dealt round-robin to threads, which run
the shared per-item body ``raster.voxelize_triangle``; it sets bits with an
atomic OR, so threads never lose each other's bits and the words do not
depend on the thread count or schedule (OR is commutative).
"""

import numba
import numpy as np
from numba import prange

from .._jit import jit, pjit

from .._kernels import raster as R
from .._kernels.bits import column_or_2x2, octree_word, popcount32

# method codes shared with the other backends
CONSERVATIVE, PAPER, SINGLE_AXIS = 0, 1, 2


ROWS_PER_ITEM = 8   # a work item is at most this many x rows of one triangle
BLOCK = 256         # consecutive work items a thread takes at a time


@pjit
def _item_counts(verts, faces, nx, counts):
    for f in prange(faces.shape[0]):
        counts[f] = R.work_item_count(verts, faces, f, nx, ROWS_PER_ITEM)


@pjit
def _expand_items(offsets, item_face, item_piece):
    for f in prange(offsets.shape[0] - 1):
        for p in range(offsets[f + 1] - offsets[f]):
            item_face[offsets[f] + p] = f
            item_piece[offsets[f] + p] = p


def work_items(verts, faces, nx):
    """(face, piece) of every work item: triangle f's rows split into pieces
    of ROWS_PER_ITEM (the prefix sum the CUDA backend uses too)."""
    counts = np.empty(faces.shape[0], np.int64)
    _item_counts(verts, faces, nx, counts)
    return expand_items(counts)


def expand_items(counts):
    """(face, piece) arrays of the work items of per-face ``counts``: face f
    gives pieces 0..counts[f]-1, in face order (a prefix sum, then a
    parallel fill)."""
    offsets = np.zeros(counts.shape[0] + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    item_face = np.empty(offsets[-1], np.int64)
    item_piece = np.empty(offsets[-1], np.int64)
    _expand_items(offsets, item_face, item_piece)
    return item_face, item_piece


@jit
def _voxelize_lane(lane, lanes, verts, faces, item_face, item_piece, words, nz, method,
                   uv, alpha, threshold, use_alpha):
    n = item_face.shape[0]
    nx = words.shape[0]
    nblocks = (n + BLOCK - 1) // BLOCK
    for blk in range(lane, nblocks, lanes):
        for t in range(blk * BLOCK, min((blk + 1) * BLOCK, n)):
            f = item_face[t]
            r0, r1 = R.triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                                         verts[faces[f, 2], 0], nx)
            r0 += item_piece[t] * ROWS_PER_ITEM
            r1 = min(r1, r0 + ROWS_PER_ITEM - 1)
            R.voxelize_triangle(verts, faces, f, r0, r1, words, nx, words.shape[1], nz, 0, 0, 0,
                                method, uv, alpha, threshold, use_alpha)


@pjit
def _voxelize_items(verts, faces, item_face, item_piece, words, nz, method,
                    uv, alpha, threshold, use_alpha, lanes):
    """Blocks of BLOCK items are dealt round-robin to ``lanes`` parallel
    lanes (prange gives each thread a contiguous range of lanes): balanced
    and cache-friendly.  Bits are set with atomic OR, so lanes never lose
    each other's bits.  The lane body is a separate function: Numba compiles
    code inside a prange body markedly slower (measured 1.7x)."""
    for lane in prange(lanes):
        _voxelize_lane(lane, lanes, verts, faces, item_face, item_piece, words, nz, method,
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
    item_face, item_piece = work_items(verts, faces, words.shape[0])
    lanes = 8 * numba.get_num_threads()
    _voxelize_items(verts, faces, item_face, item_piece, words, nz, method,
                    uv, alpha, np.float32(threshold), use_alpha, lanes)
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
    for I in prange(dst.shape[0]):
        for J in range(dst.shape[1]):
            for w in range(src.shape[2]):
                dst[I, J, w] = column_or_2x2(src, I, J, w)


@pjit
def mip_xyz(src, dst):
    """dst voxel (I, J, K) = OR of the 2x2x2 src voxels below it: the xy OR of
    mip_xy followed by OR-ing bit pairs within the words (Figure 4b)."""
    for I in prange(dst.shape[0]):
        for J in range(dst.shape[1]):
            for W in range(dst.shape[2]):
                dst[I, J, W] = octree_word(src, I, J, W)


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


# ------------------------------------------------- input preparation (fast)

@pjit
def _bounds_rows(points, lo, hi, bad):
    """Per-chunk min/max and first non-finite row of an (N, 3) array."""
    n = points.shape[0]
    chunks = lo.shape[0]
    step = (n + chunks - 1) // chunks
    for c in prange(chunks):
        l0 = l1 = l2 = np.inf
        h0 = h1 = h2 = -np.inf
        first = -1
        for p in range(c * step, min((c + 1) * step, n)):
            x, y, z = points[p, 0], points[p, 1], points[p, 2]
            if first < 0 and not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                first = p
            l0 = min(l0, x)
            l1 = min(l1, y)
            l2 = min(l2, z)
            h0 = max(h0, x)
            h1 = max(h1, y)
            h2 = max(h2, z)
        lo[c, 0], lo[c, 1], lo[c, 2] = l0, l1, l2
        hi[c, 0], hi[c, 1], hi[c, 2] = h0, h1, h2
        bad[c] = first


def bounds_and_first_bad(points):
    """(lo, hi, first non-finite row or -1) of an (N, 3) float64 array, in
    one parallel pass."""
    chunks = max(1, min(64, points.shape[0] // 4096))
    lo = np.empty((chunks, 3))
    hi = np.empty((chunks, 3))
    bad = np.empty(chunks, np.int64)
    _bounds_rows(points, lo, hi, bad)
    firsts = bad[bad >= 0]
    return lo.min(axis=0), hi.max(axis=0), int(firsts.min()) if firsts.size else -1


@pjit
def _to_grid_units(points, origin, pitch, out):
    for p in prange(points.shape[0]):
        for a in range(3):
            out[p, a] = (points[p, a] - origin[a]) / pitch[a]


def to_grid_units(points, origin, pitch):
    """(points - origin) / pitch, in parallel."""
    out = np.empty((points.shape[0], 3))
    _to_grid_units(points, np.asarray(origin, np.float64), np.asarray(pitch, np.float64), out)
    return out
