"""Per-word maths of the grid operators (``hivox/apps/ops.py``): boolean words
with the tail bits kept clear, and resampling one grid into another's
placement.  Shared by the CPU and CUDA drivers; rules as in ``raster.py``.

Resampling, in the target's grid units: target index ``t`` along an axis
covers ``[t, t + 1]``, which is ``[t * s + o, (t + 1) * s + o]`` in source grid
units, with ``s = pitch_target / pitch_source`` and ``o = (origin_target -
origin_source) / pitch_source`` per axis.
"""

import math

from .._jit import jit

FULL32 = 0xFFFFFFFF
RESAMPLE_EPS = 1e-9     # source-voxel units: the float slack of "overlap"


@jit
def combine(op, a, b):
    """Word op of two words: 0 or, 1 and, 2 and-not (a - b), 3 xor."""
    a = int(a)
    b = int(b)
    if op == 0:
        return a | b
    if op == 1:
        return a & b
    if op == 2:
        return a & (~b & FULL32)
    return a ^ b


@jit
def tail_mask(nz, w):
    """Mask of the valid bits of word w of a column of nz voxels."""
    n = nz - 32 * w
    if n >= 32:
        return FULL32
    if n <= 0:
        return 0
    return (1 << n) - 1


@jit
def centre_index(t, s, o, n):
    """Source voxel holding the centre of target voxel t (floor rule, the
    closed max face belongs to the last voxel), or -1 outside."""
    u = (t + 0.5) * s + o
    if u < 0.0 or u > n:
        return -1
    k = int(math.floor(u))
    return min(k, n - 1)


@jit
def overlap_range(t, s, o, n):
    """Source voxels whose open box overlaps target voxel t's: ``(lo, hi)``
    inclusive, empty when lo > hi."""
    a = t * s + o + RESAMPLE_EPS
    b = (t + 1) * s + o - RESAMPLE_EPS
    return max(int(math.floor(a)), 0), min(int(math.ceil(b)) - 1, n - 1)


@jit
def bits_in(words, i, j, k0, k1):
    """Whether column (i, j) has a set bit in k0..k1 (inclusive)."""
    for w in range(k0 >> 5, (k1 >> 5) + 1):
        lo = max(k0 - 32 * w, 0)
        hi = min(k1 - 32 * w, 31)
        m = ((FULL32 >> (31 - hi)) & (FULL32 << lo)) & FULL32
        if int(words[i, j, w]) & m:
            return True
    return False


@jit
def resample_word(src, snx, sny, snz, i, j, w, tnz, sx, ox, sy, oy, sz, oz, rule):
    """Word w of target column (i, j): rule 0 "centre" (the target centre is
    in a set source voxel), rule 1 "overlap" (the target box overlaps a set
    source voxel)."""
    out = 0
    if rule == 0:
        si = centre_index(i, sx, ox, snx)
        sj = centre_index(j, sy, oy, sny)
        if si < 0 or sj < 0:
            return 0
        for b in range(min(32, tnz - 32 * w)):
            sk = centre_index(32 * w + b, sz, oz, snz)
            if sk >= 0 and (int(src[si, sj, sk >> 5]) >> (sk & 31)) & 1:
                out |= 1 << b
        return out
    i0, i1 = overlap_range(i, sx, ox, snx)
    j0, j1 = overlap_range(j, sy, oy, sny)
    for b in range(min(32, tnz - 32 * w)):
        k0, k1 = overlap_range(32 * w + b, sz, oz, snz)
        if k0 > k1:
            continue
        hit = False
        for si in range(i0, i1 + 1):
            for sj in range(j0, j1 + 1):
                if bits_in(src, si, sj, k0, k1):
                    hit = True
                    break
            if hit:
                break
        if hit:
            out |= 1 << b
    return out
