"""Bit tricks on 32-bit column words, shared by every backend.

Bit b of word w of a column is the voxel z = 32*w + b (see :mod:`hivox.grid`).
"""

from .._jit import jit


@jit
def pair_or_compress(x):
    """OR each pair of bits (2b, 2b+1) of the 32-bit word x into bit b of a
    16-bit result: one octree z-reduction step of 32 voxels into 16."""
    x = x & 0xFFFFFFFF
    y = (x | (x >> 1)) & 0x55555555
    y = (y | (y >> 1)) & 0x33333333
    y = (y | (y >> 2)) & 0x0F0F0F0F
    y = (y | (y >> 4)) & 0x00FF00FF
    y = (y | (y >> 8)) & 0x0000FFFF
    return y


@jit
def popcount32(x):
    x = x & 0xFFFFFFFF
    x = x - ((x >> 1) & 0x55555555)
    x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F
    return ((x * 0x01010101) & 0xFFFFFFFF) >> 24


@jit(inline="always")
def column_or_2x2(src, I, J, w):
    """Word w of the OR of the (up to) 2x2 columns (2I..2I+1, 2J..2J+1) of
    ``src``: one xy-mip step (Figure 4a).  Columns past the end of an odd
    axis do not exist and are skipped."""
    nx = src.shape[0]
    ny = src.shape[1]
    v = src[2 * I, 2 * J, w]
    if 2 * J + 1 < ny:
        v |= src[2 * I, 2 * J + 1, w]
    if 2 * I + 1 < nx:
        v |= src[2 * I + 1, 2 * J, w]
        if 2 * J + 1 < ny:
            v |= src[2 * I + 1, 2 * J + 1, w]
    return v


@jit(inline="always")
def compress_pair(lo, hi):
    """One octree z step of two consecutive words (64 voxels -> 32): bit
    pairs of ``lo`` give bits 0..15, those of ``hi`` bits 16..31."""
    return pair_or_compress(lo) | (pair_or_compress(hi) << 16)


@jit(inline="always")
def octree_word(src, I, J, W):
    """Word W of octree cell column (I, J) one level above ``src``: the xy OR
    of words 2W and 2W+1 (absent past the last word), compressed (Figure 4b)."""
    lo = column_or_2x2(src, I, J, 2 * W)
    if 2 * W + 1 < src.shape[2]:
        return compress_pair(lo, column_or_2x2(src, I, J, 2 * W + 1))
    return pair_or_compress(lo)
