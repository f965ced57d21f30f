"""CPU voxelizer: Numba ``njit(parallel=True)`` drivers around the shared maths.

One triangle driver serves whole grids and tiles: a grid is the window
(0, 0, 0) of its own shape, a tile of :func:`hivox.voxelize_tiled` the
window of its first voxel (see ``_kernels/raster.py``, "the per-work-item
body"), and both run the same work items on the same absolute grid units.

Scheduling (the part that is CPU-specific): each triangle becomes one or
more work items of at most ROWS_PER_ITEM rows of the window (a prefix sum
over per-triangle counts), so a huge triangle is shared among threads
instead of serializing one.  Blocks of BLOCK items are dealt round-robin to
lanes, which run the shared per-item body ``raster.voxelize_triangle``; it
sets bits with an atomic OR, so threads never lose each other's bits and the
words do not depend on the thread count or schedule (OR is commutative).
"""

import numba
import numpy as np
from numba import prange

from ..._jit import jit, pjit
from ..._kernels import raster as R

ROWS_PER_ITEM = 8   # a work item is at most this many x rows of one triangle
BLOCK = 256         # consecutive work items a lane takes at a time


@pjit
def _item_counts(verts, faces, nx, i0, i1, counts):
    for f_ in prange(faces.shape[0]):
        f = np.int64(f_)
        r0, r1 = R.window_rows(verts, faces, f, nx, i0, i1)
        counts[f] = 0 if r0 > r1 else (r1 - r0) // ROWS_PER_ITEM + 1


@pjit
def _expand_items(offsets, item_face, item_piece):
    for f_ in prange(offsets.shape[0] - 1):
        f = np.int64(f_)
        for p in range(offsets[f + 1] - offsets[f]):
            item_face[offsets[f] + p] = f
            item_piece[offsets[f] + p] = p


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


def work_items(verts, faces, nx, i0=0, i1=None):
    """(face, piece) of every work item of the window's rows i0..i1 (default
    the whole grid): piece p of triangle f is its rows from
    ``ROWS_PER_ITEM * p`` on, within the window."""
    counts = np.empty(faces.shape[0], np.int64)
    _item_counts(verts, faces, nx, i0, nx - 1 if i1 is None else i1, counts)
    return expand_items(counts)


@jit(inline="always")
def _run_lane(lane, lanes, verts, faces, item_face, item_piece, words, nx, ny, nz, i0, j0, k0,
              method, uv, alpha, threshold, use_alpha):
    """Lane ``lane``'s blocks of BLOCK items, each the shared per-item body
    on its rows of the window (i0, j0, k0) of an nx x ny x nz grid."""
    n = item_face.shape[0]
    i1 = i0 + words.shape[0] - 1
    for blk in range(lane, (n + BLOCK - 1) // BLOCK, lanes):
        for t in range(blk * BLOCK, min((blk + 1) * BLOCK, n)):
            f = item_face[t]
            r0, r1 = R.window_rows(verts, faces, f, nx, i0, i1)
            r0 += item_piece[t] * ROWS_PER_ITEM
            r1 = min(r1, r0 + ROWS_PER_ITEM - 1)
            R.voxelize_triangle(verts, faces, f, r0, r1, words, nx, ny, nz, i0, j0, k0,
                                method, uv, alpha, threshold, use_alpha)


@jit
def _grid_lane(lane, lanes, verts, faces, item_face, item_piece, words, nz, method,
               uv, alpha, threshold, use_alpha):
    # the whole grid: window (0, 0, 0) of the words' own shape, as constants
    # the compiler folds into the per-item body (8 % faster than the same
    # body with the window as variables, measured on the knot and the tree)
    _run_lane(lane, lanes, verts, faces, item_face, item_piece, words, words.shape[0],
              words.shape[1], nz, 0, 0, 0, method, uv, alpha, threshold, use_alpha)


@jit
def _window_lane(lane, lanes, verts, faces, item_face, item_piece, words, nx, ny, nz,
                 i0, j0, k0, method, uv, alpha, threshold, use_alpha):
    _run_lane(lane, lanes, verts, faces, item_face, item_piece, words, nx, ny, nz, i0, j0, k0,
              method, uv, alpha, threshold, use_alpha)


# Blocks of BLOCK items are dealt round-robin to ``lanes`` parallel lanes
# (prange gives each thread a contiguous range of lanes): balanced and
# cache-friendly.  Bits are set with atomic OR, so lanes never lose each
# other's bits.  The lane body is a separate function: Numba compiles code
# inside a prange body markedly slower (measured 1.7x).  Two drivers of the
# one lane body: whole grids, and windows (tiles; compiled only when used).

@pjit
def _voxelize_grid_items(verts, faces, item_face, item_piece, words, nz, method,
                         uv, alpha, threshold, use_alpha, lanes):
    for lane_ in prange(lanes):
        lane = np.int64(lane_)
        _grid_lane(lane, lanes, verts, faces, item_face, item_piece, words, nz, method,
                   uv, alpha, threshold, use_alpha)


@pjit
def _voxelize_window_items(verts, faces, item_face, item_piece, words, nx, ny, nz, i0, j0, k0,
                           method, uv, alpha, threshold, use_alpha, lanes):
    for lane_ in prange(lanes):
        lane = np.int64(lane_)
        _window_lane(lane, lanes, verts, faces, item_face, item_piece, words, nx, ny, nz,
                     i0, j0, k0, method, uv, alpha, threshold, use_alpha)


def alpha_stand_ins(uv, alpha):
    """``(uv, alpha, use_alpha)`` for the kernels: 1-texel stand-ins without
    an alpha texture (the kernels take arrays either way)."""
    use_alpha = alpha is not None
    if not use_alpha:
        uv = np.zeros((1, 3, 2), np.float64)
        alpha = np.ones((1, 1), np.float32)
    return uv, alpha, use_alpha


def voxelize_window(verts, faces, words, shape, start, method, uv=None, alpha=None,
                    threshold=0.5):
    """OR the triangles (vertices in the WHOLE grid's units) into ``words``,
    the window of a ``shape`` grid whose first voxel is ``start`` (start[2]
    a multiple of 32; the whole grid: start (0, 0, 0) and its own words),
    with method code ``method``.  ``words`` is cleared by the caller."""
    if faces.shape[0] == 0:
        return words
    nx, ny, nz = (int(s) for s in shape)
    i0, j0, k0 = (int(s) for s in start)
    item_face, item_piece = work_items(verts, faces, nx, i0, i0 + words.shape[0] - 1)
    if item_face.shape[0] == 0:
        return words
    uv, alpha, use_alpha = alpha_stand_ins(uv, alpha)
    lanes = 8 * numba.get_num_threads()
    if (i0, j0, k0) == (0, 0, 0) and words.shape[:2] == (nx, ny) and 32 * words.shape[2] >= nz:
        _voxelize_grid_items(verts, faces, item_face, item_piece, words, nz, method,
                             uv, alpha, np.float32(threshold), use_alpha, lanes)
    else:
        _voxelize_window_items(verts, faces, item_face, item_piece, words, nx, ny, nz,
                               i0, j0, k0, method, uv, alpha, np.float32(threshold), use_alpha,
                               lanes)
    return words


@pjit
def _point_indices(points, nx, ny, nz, out):
    for p_ in prange(points.shape[0]):
        p = np.int64(p_)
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


@pjit
def _to_grid_units(points, origin, pitch, out):
    for p_ in prange(points.shape[0]):
        p = np.int64(p_)
        for a in range(3):
            out[p, a] = (points[p, a] - origin[a]) / pitch[a]


def to_grid_units(points, origin, pitch):
    """(points - origin) / pitch, in parallel."""
    out = np.empty((points.shape[0], 3))
    _to_grid_units(points, np.asarray(origin, np.float64), np.asarray(pitch, np.float64), out)
    return out
