"""Exact Euclidean distance transform of a bit grid, shared by the CPU and
CUDA drivers: the separable algorithm of Felzenszwalb and Huttenlocher
(2012, "Distance transforms of sampled functions"), with anisotropic
spacing.

Pass z reads the packed column bits and writes, per voxel, the squared world
distance along z to the nearest set voxel of its column (``inf`` when the
column has none).  Passes y then x replace every line ``f`` by its lower
envelope of parabolas ``min_q (h * (p - q))^2 + f(q)``, which after the three
passes is the exact squared distance between voxel centres (the squared norm
is separable).  Rules of ``_kernels``: no allocation (scratch arrays are
passed in, each line at ``offset + t * stride`` so the CUDA driver can lay
them out coalesced), no NumPy calls, no signatures, no fastmath (``inf``
must stay ``inf``).
"""

import math

from .._jit import jit

INF = math.inf


@jit
def column_z(words, out, i, j, nz, hz, invert):
    """Pass z of column (i, j): squared distance along z (spacing ``hz``) to
    the nearest set voxel (unset voxel when ``invert``)."""
    last = -1
    for k in range(nz):
        bit = (int(words[i, j, k >> 5]) >> (k & 31)) & 1
        if invert:
            bit = 1 - bit
        if bit:
            last = k
            out[i, j, k] = 0.0
        elif last >= 0:
            d = hz * (k - last)
            out[i, j, k] = d * d
        else:
            out[i, j, k] = INF
    last = -1
    for k in range(nz - 1, -1, -1):
        bit = (int(words[i, j, k >> 5]) >> (k & 31)) & 1
        if invert:
            bit = 1 - bit
        if bit:
            last = k
        elif last >= 0:
            d = hz * (last - k)
            d2 = d * d
            if d2 < out[i, j, k]:
                out[i, j, k] = d2


@jit(inline="always")
def _get(out, axis, p, q, t):
    if axis == 1:
        return out[p, t, q]
    return out[t, p, q]


@jit(inline="always")
def _put(out, axis, p, q, t, value):
    if axis == 1:
        out[p, t, q] = value
    else:
        out[t, p, q] = value


@jit
def envelope_line(out, axis, p, q, n, h, v, z, f, off, stride):
    """One line of pass y (``axis == 1``: voxels (p, t, q)) or pass x
    (``axis == 0``: voxels (t, p, q)), t = 0..n-1, spacing ``h``: the lower
    envelope of the parabolas rooted at the finite samples.  Scratch: ``v``
    (int, n), ``z`` (float, n + 1), ``f`` (float, n), line element t at
    ``off + t * stride``."""
    w = h * h
    k = -1
    for t in range(n):
        ft = _get(out, axis, p, q, t)
        f[off + t * stride] = ft
        if ft == INF:
            continue
        if k < 0:
            k = 0
            v[off] = t
            z[off] = -INF
            z[off + stride] = INF
            continue
        # z[0] = -inf, so the scan stops at k = 0 at the latest
        while True:
            r = v[off + k * stride]
            s = ((ft + w * t * t) - (f[off + r * stride] + w * r * r)) / (2.0 * w * (t - r))
            if s <= z[off + k * stride]:
                k -= 1
            else:
                break
        k += 1
        v[off + k * stride] = t
        z[off + k * stride] = s
        z[off + (k + 1) * stride] = INF
    if k < 0:
        return                      # no finite sample: the line stays inf
    k = 0
    for t in range(n):
        while z[off + (k + 1) * stride] < t:
            k += 1
        r = v[off + k * stride]
        d = h * (t - r)
        _put(out, axis, p, q, t, d * d + f[off + r * stride])


@jit
def finish(sq_out, sq_in, signed, max_distance):
    """World distance from the squared ones: sqrt, minus the inside distance
    when signed, clamped to +-max_distance (inf for none)."""
    d = math.sqrt(sq_out)
    if signed:
        d -= math.sqrt(sq_in)
    if d > max_distance:
        return max_distance
    if d < -max_distance:
        return -max_distance
    return d


@jit
def quantize(d, step):
    """uint8 code of a distance: round(d / step), 255 at most."""
    if d == INF:
        return 255
    c = math.floor(d / step + 0.5)
    if c > 255.0:
        return 255
    return int(c)
