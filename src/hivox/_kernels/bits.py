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
