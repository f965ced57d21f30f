"""Per-triangle, per-row and per-column voxelization maths, shared by every backend.

Everything here is a plain scalar function compiled with ``numba.njit`` and no
explicit signature, so the CPU drivers (``backends/cpu.py``) and the CUDA
kernels (``backends/cuda.py``) call the very same bodies: one formula, two
targets, identical results.  Rules for this module: no allocation, no NumPy
calls, no typed signatures, no ``fastmath`` (a zero direction produces an
``inf`` that must stay an ``inf``).

All coordinates are GRID UNITS: ``u = (world - origin) / pitch``, so voxel
``(i, j, k)`` is the closed box ``[i, i+1] x [j, j+1] x [k, k+1]`` (see
:mod:`hivox.grid` for the convention).  Functions take the coordinates of a
triangle already permuted into the axis order they work in (``a``/``b`` are the
two "pixel" axes, ``c`` the depth axis), which is how one body serves the
three projections of the paper.

Guarantees
----------
``triangle_range``
    Exact range of coordinate ``c`` over the closed triangle intersected with
    the closed prism ``[a0, a1] x [b0, b1] x R`` (``a0 == a1`` or infinite
    bounds allowed).  The intersection is convex, so a voxel box of that
    column meets the triangle iff its ``c`` interval meets this range: this is
    what makes ``conservative`` an exact triangle/box overlap, computed per
    column instead of per voxel.
``sample_triangle``
    The paper's fragment rule: a pixel centre inside the closed projected
    triangle (edge functions, on-edge counts) gives one fragment whose depth is
    the barycentric interpolation of the vertices' depths.  Triangles whose
    projection has zero area produce no fragment (the rasterizer's rule).
"""

import math

from .._jit import jit

INF = math.inf
FULL32 = 0xFFFFFFFF


@jit
def clip_segment(pa, pb, pc, qa, qb, qc, a0, a1, b0, b1):
    """Range of ``c`` over the closed segment p-q inside the closed prism
    ``[a0, a1] x [b0, b1]`` (Liang-Barsky).  Returns ``(lo, hi)``, with
    ``lo > hi`` when the segment misses the prism."""
    t0 = 0.0
    t1 = 1.0
    da = qa - pa
    if da == 0.0:
        if pa < a0 or pa > a1:
            return INF, -INF
    else:
        ta = (a0 - pa) / da
        tb = (a1 - pa) / da
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    db = qb - pb
    if db == 0.0:
        if pb < b0 or pb > b1:
            return INF, -INF
    else:
        ta = (b0 - pb) / db
        tb = (b1 - pb) / db
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    if t0 > t1:
        return INF, -INF
    # lerp written so that t = 0 and t = 1 give the endpoints exactly
    c0 = (1.0 - t0) * pc + t0 * qc
    c1 = (1.0 - t1) * pc + t1 * qc
    return min(c0, c1), max(c0, c1)


@jit
def edge_functions(xa, ya, xb, yb, xc, yc, px, py):
    """2D edge functions of point p against the triangle's edges ab, bc, ca.
    ``e0 + e1 + e2`` is twice the signed area; p is inside the closed
    triangle iff the three share a sign (zeros allowed)."""
    e0 = (xb - xa) * (py - ya) - (yb - ya) * (px - xa)
    e1 = (xc - xb) * (py - yb) - (yc - yb) * (px - xb)
    e2 = (xa - xc) * (py - yc) - (ya - yc) * (px - xc)
    return e0, e1, e2


@jit
def inside_closed(e0, e1, e2):
    return (e0 >= 0.0 and e1 >= 0.0 and e2 >= 0.0) or (e0 <= 0.0 and e1 <= 0.0 and e2 <= 0.0)


@jit
def triangle_range(aa, ab, ac, ba, bb, bc, ca, cb, cc, a0, a1, b0, b1, corners):
    """Exact range of the ``c`` coordinate over the closed triangle (vertices
    A, B, C given as (a, b, c) triples) intersected with the closed prism
    ``[a0, a1] x [b0, b1]``.  Returns ``(lo, hi)``; ``lo > hi`` when empty.

    The extremes of a linear function over the convex polygon triangle∩prism
    are at its vertices: triangle vertices inside the prism and edge/face
    crossings (both are endpoints of the clipped edges), and the prism's four
    vertical edges where they pierce the triangle (``corners=True``; skipped
    when the prism is unbounded, where they do not exist).  A triangle whose
    plane contains the c axis pierces nothing, and its polygon's vertices are
    all on clipped edges."""
    lo, hi = clip_segment(aa, ab, ac, ba, bb, bc, a0, a1, b0, b1)
    l2, h2 = clip_segment(ba, bb, bc, ca, cb, cc, a0, a1, b0, b1)
    lo = min(lo, l2)
    hi = max(hi, h2)
    l2, h2 = clip_segment(ca, cb, cc, aa, ab, ac, a0, a1, b0, b1)
    lo = min(lo, l2)
    hi = max(hi, h2)
    if corners:
        area = (ba - aa) * (cb - ab) - (bb - ab) * (ca - aa)
        if area != 0.0:
            cmin = min(ac, min(bc, cc))
            cmax = max(ac, max(bc, cc))
            for q in range(4):
                pa = a0 if (q & 1) == 0 else a1
                pb = b0 if (q & 2) == 0 else b1
                e0, e1, e2 = edge_functions(aa, ab, ba, bb, ca, cb, pa, pb)
                if inside_closed(e0, e1, e2):
                    # barycentric depth, clamped to the vertices' range so a
                    # near-degenerate projection cannot overshoot
                    d = (e1 * ac + e2 * bc + e0 * cc) / area
                    d = min(max(d, cmin), cmax)
                    lo = min(lo, d)
                    hi = max(hi, d)
    return lo, hi


@jit
def sample_triangle(aa, ab, ac, ba, bb, bc, ca, cb, cc, pa, pb):
    """The paper's fragment at pixel centre (pa, pb) of the projection along
    c.  Returns ``(hit, depth, wa, wb, wc)`` with the barycentric weights of
    A, B, C (for interpolating texture coordinates)."""
    area = (ba - aa) * (cb - ab) - (bb - ab) * (ca - aa)
    if area == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0
    e0, e1, e2 = edge_functions(aa, ab, ba, bb, ca, cb, pa, pb)
    if not inside_closed(e0, e1, e2):
        return False, 0.0, 0.0, 0.0, 0.0
    wa = e1 / area
    wb = e2 / area
    wc = e0 / area
    return True, wa * ac + wb * bc + wc * cc, wa, wb, wc


@jit
def depth_index(d, n):
    """Voxel index of a sample at grid coordinate d along an axis of n voxels,
    or -1 outside.  The grid is closed: a sample exactly on its max face
    belongs to the last voxel (otherwise a mesh's top face, which the default
    placement puts exactly there, would vanish)."""
    if d < 0.0 or d > n:
        return -1
    k = int(math.floor(d))
    if k >= n:
        k = n - 1
    return k


@jit
def closed_first(lo):
    """First voxel index whose closed cell [k, k+1] reaches ``lo``."""
    return int(math.ceil(lo)) - 1


@jit
def word_mask(w, k0, k1):
    """uint32 mask (as int) of the bits of word w covering z indices k0..k1
    (inclusive); 0 when the word holds none of them."""
    lo = max(k0 - 32 * w, 0)
    hi = min(k1 - 32 * w, 31)
    if lo > hi:
        return 0
    return ((FULL32 >> (31 - hi)) & (FULL32 << lo)) & FULL32


@jit
def triangle_row_span(ax, bx, cx, n):
    """Rows (x indices) a triangle can touch, closed cells: ``(r0, r1)``."""
    lo = min(ax, min(bx, cx))
    hi = max(ax, max(bx, cx))
    r0 = max(closed_first(lo), 0)
    r1 = min(int(math.floor(hi)), n - 1)
    return r0, r1


@jit
def texel_alpha(alpha, u, v):
    """Nearest-texel alpha at (u, v), repeat wrap; v points up, row 0 of the
    image is its top (OBJ / trimesh convention)."""
    h = alpha.shape[0]
    w = alpha.shape[1]
    x = int(math.floor(u * w)) % w
    y = int(math.floor((1.0 - v) * h)) % h
    return alpha[y, x]


# ---------------------------------------------------------------------------
# Row / column steps of the three methods.  A "row" is the x-slab of voxels
# with index i; each backend decides how rows, columns and triangles are
# scheduled, but every decision about which voxel is set is made here.
# Candidate ranges for the sampling methods are padded by one pixel (and the
# slab by SLAB_PAD): they only bound the search; the fragment test decides.
# ---------------------------------------------------------------------------

SLAB_PAD = 1e-6


@jit
def conservative_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny):
    """y indices ``(j0, j1)`` of the columns of row i the triangle meets."""
    lo, hi = triangle_range(ax, az, ay, bx, bz, by, cx, cz, cy, i, i + 1.0, -INF, INF, False)
    if lo > hi:
        return 0, -1
    return max(closed_first(lo), 0), min(int(math.floor(hi)), ny - 1)


@jit
def conservative_column(ax, ay, az, bx, by, bz, cx, cy, cz, i, j, nz):
    """z indices ``(k0, k1)`` of the voxels of column (i, j) whose closed box
    meets the closed triangle (empty when ``k0 > k1``)."""
    lo, hi = triangle_range(ax, ay, az, bx, by, bz, cx, cy, cz, i, i + 1.0, j, j + 1.0, True)
    if lo > hi:
        return 0, -1
    return max(closed_first(lo), 0), min(int(math.floor(hi)), nz - 1)


@jit
def pixel_span(lo, hi, n):
    """Padded candidate pixel indices whose centre p + 0.5 may lie in [lo, hi]."""
    if lo > hi:
        return 0, -1
    return max(int(math.ceil(lo - 0.5)) - 1, 0), min(int(math.floor(hi - 0.5)) + 1, n - 1)


@jit
def zproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny):
    """-z projection: candidate pixels j on the pixel row x = i + 0.5."""
    p = i + 0.5
    lo, hi = triangle_range(ax, az, ay, bx, bz, by, cx, cz, cy, p, p, -INF, INF, False)
    return pixel_span(lo, hi, ny)


@jit
def yproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, nz):
    """-y projection: candidate pixels k on the pixel row x = i + 0.5."""
    p = i + 0.5
    lo, hi = triangle_range(ax, ay, az, bx, by, bz, cx, cy, cz, p, p, -INF, INF, False)
    return pixel_span(lo, hi, nz)


@jit
def xproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny):
    """-x projection: candidate pixel rows j whose fragments may have depth
    in the slab x in [i, i+1]."""
    lo, hi = triangle_range(ax, az, ay, bx, bz, by, cx, cz, cy,
                            i - SLAB_PAD, i + 1.0 + SLAB_PAD, -INF, INF, False)
    return pixel_span(lo, hi, ny)


@jit
def xproj_column(ax, ay, az, bx, by, bz, cx, cy, cz, i, j, nz):
    """-x projection: candidate pixels k on pixel row y = j + 0.5 whose
    fragments may have depth in the slab x in [i, i+1]."""
    p = j + 0.5
    lo, hi = triangle_range(ax, ay, az, bx, by, bz, cx, cy, cz,
                            i - SLAB_PAD, i + 1.0 + SLAB_PAD, p, p, True)
    return pixel_span(lo, hi, nz)


@jit
def alpha_kept(uv, alpha, threshold, f, wa, wb, wc):
    """Alpha test of a fragment with barycentric weights (wa, wb, wc) of
    triangle f, with per-corner texture coordinates ``uv[f, corner, 0:2]``."""
    u = wa * uv[f, 0, 0] + wb * uv[f, 1, 0] + wc * uv[f, 2, 0]
    v = wa * uv[f, 0, 1] + wb * uv[f, 1, 1] + wc * uv[f, 2, 1]
    return texel_alpha(alpha, u, v) >= threshold


@jit
def fragment(aa, ab, ac, ba, bb, bc, ca, cb, cc, pa, pb, n, uv, alpha, threshold, use_alpha, f):
    """Voxel index along the projection axis of the fragment of triangle f at
    pixel centre (pa, pb), or -1 (no fragment, outside the grid, or killed by
    the alpha test)."""
    hit, d, wa, wb, wc = sample_triangle(aa, ab, ac, ba, bb, bc, ca, cb, cc, pa, pb)
    if not hit:
        return -1
    k = depth_index(d, n)
    if k >= 0 and use_alpha:
        if not alpha_kept(uv, alpha, threshold, f, wa, wb, wc):
            return -1
    return k
