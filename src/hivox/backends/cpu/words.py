"""CPU words: the OR pyramids' reductions and the grid queries (count,
indices, point lookups), ``njit(parallel=True)`` over rows."""

import numpy as np
from numba import prange

from ..._jit import pjit
from ..._kernels.bits import column_or_2x2, octree_word, popcount32
from .voxelize import voxel_indices


# ----------------------------------------------------------------- hierarchy

@pjit
def mip_xy(src, dst):
    """dst column (I, J) = OR of src columns (2I..2I+1, 2J..2J+1): the
    paper's column-preserving mip step (Figure 4a)."""
    for I_ in prange(dst.shape[0]):
        I = np.int64(I_)
        for J in range(dst.shape[1]):
            for w in range(src.shape[2]):
                dst[I, J, w] = column_or_2x2(src, I, J, w)


@pjit
def mip_xyz(src, dst):
    """dst voxel (I, J, K) = OR of the 2x2x2 src voxels below it: the xy OR of
    mip_xy followed by OR-ing bit pairs within the words (Figure 4b)."""
    for I_ in prange(dst.shape[0]):
        I = np.int64(I_)
        for J in range(dst.shape[1]):
            for W in range(dst.shape[2]):
                dst[I, J, W] = octree_word(src, I, J, W)


# ------------------------------------------------------------ grid queries

@pjit
def _row_counts(words):
    out = np.zeros(words.shape[0], np.int64)
    for i_ in prange(words.shape[0]):
        i = np.int64(i_)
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
    for i_ in prange(words.shape[0]):
        i = np.int64(i_)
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
    for p_ in prange(idx.shape[0]):
        p = np.int64(p_)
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
