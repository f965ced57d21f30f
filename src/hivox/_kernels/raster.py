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
from .atomics import atomic_or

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


@jit(inline="always")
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
def slab_clip(pa, pb, pc, qa, qb, qc, lo, hi):
    """Ranges of coordinates b and c over the closed segment p-q clipped to
    the closed slab a in [lo, hi]: ``(b_lo, b_hi, c_lo, c_hi)``, empty
    (lo > hi) when the segment misses the slab."""
    da = qa - pa
    t0 = 0.0
    t1 = 1.0
    if da == 0.0:
        if pa < lo or pa > hi:
            return INF, -INF, INF, -INF
    else:
        ta = (lo - pa) / da
        tb = (hi - pa) / da
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
        if t0 > t1:
            return INF, -INF, INF, -INF
    b0 = (1.0 - t0) * pb + t0 * qb
    b1 = (1.0 - t1) * pb + t1 * qb
    c0 = (1.0 - t0) * pc + t0 * qc
    c1 = (1.0 - t1) * pc + t1 * qc
    return min(b0, b1), max(b0, b1), min(c0, c1), max(c0, c1)


@jit
def triangle_slab(aa, ab, ac, ba, bb, bc, ca, cb, cc, lo, hi):
    """Exact ranges of b and c over the closed triangle clipped to the slab
    a in [lo, hi] (the clipped polygon's vertices are all endpoints of the
    clipped edges): ``(b_lo, b_hi, c_lo, c_hi)``."""
    b0, b1, c0, c1 = slab_clip(aa, ab, ac, ba, bb, bc, lo, hi)
    e0, e1, f0, f1 = slab_clip(ba, bb, bc, ca, cb, cc, lo, hi)
    b0 = min(b0, e0)
    b1 = max(b1, e1)
    c0 = min(c0, f0)
    c1 = max(c1, f1)
    e0, e1, f0, f1 = slab_clip(ca, cb, cc, aa, ab, ac, lo, hi)
    return min(b0, e0), max(b1, e1), min(c0, f0), max(c1, f1)


# ---- conservative: the separating-axis test as integer intervals ---------
#
# A closed box and a closed triangle are disjoint iff one of 13 axes separates
# them: the box normals x, y, z, the triangle normal n, and the 9 cross
# products of box and triangle edges.  The cross products with x lie in the yz
# plane: they are the edge normals of the triangle's yz projection, and so on.
# For the box of voxel (i, j, k) every axis test reads "the projection of the
# box centre lies in an interval", which, with i (and j) fixed, is an interval
# of k.  So the exact voxel set of a column is an intersection of intervals,
# computed from per-triangle constants with a few multiply-adds per column:
#   xy edges + y extent    -> the columns j of row i
#   xz edges + z extent    -> a k interval for the whole row i
#   yz edges, plane        -> a k interval per column (i, j)
# Each edge term is 5 numbers (lo, hi, slope, p_lo, p_hi): for the box-centre
# coordinate pc on the projection's first axis, the term holds iff
# p_lo <= pc <= p_hi and the second coordinate qc is in
# [lo + slope * pc, hi + slope * pc].

QMAX = 16777216.0   # 2^24 grid units: no grid axis is longer
TERM = 5


@jit
def edge_term(mp, mq, ta, tb, tc):
    """Term of the 2D separating axis m = (mp, mq) of one projected edge;
    ta, tb, tc are the projections m . A, m . B, m . C of the vertices.  The
    unit square centred at (pc, qc) is not separated along m iff
    mp*pc + mq*qc lies in [min t - r, max t + r], r = (|mp| + |mq|) / 2."""
    r = 0.5 * (abs(mp) + abs(mq))
    lo = min(ta, min(tb, tc)) - r
    hi = max(ta, max(tb, tc)) + r
    if abs(mq) > 1e-12 * abs(mp):
        inv = 1.0 / mq
        if mq > 0.0:
            return lo * inv, hi * inv, -mp * inv, -INF, INF
        return hi * inv, lo * inv, -mp * inv, -INF, INF
    # m along p: the term bounds pc only; |mq * qc| <= |mq| * QMAX widens it
    # so that dropping qc never loses a voxel
    lo -= abs(mq) * QMAX
    hi += abs(mq) * QMAX
    if mp > 0.0:
        return -INF, INF, 0.0, lo / mp, hi / mp
    if mp < 0.0:
        return -INF, INF, 0.0, hi / mp, lo / mp
    if lo <= 0.0 <= hi:
        return -INF, INF, 0.0, -INF, INF
    return -INF, INF, 0.0, INF, -INF


@jit
def projection_terms(pa, qa, pb, qb, pc, qc):
    """The three edge terms (15 numbers) of the triangle projected on (p, q)."""
    m0p, m0q = qa - qb, pb - pa
    m1p, m1q = qb - qc, pc - pb
    m2p, m2q = qc - qa, pa - pc
    a0, a1, a2, a3, a4 = edge_term(m0p, m0q, m0p * pa + m0q * qa, m0p * pb + m0q * qb, m0p * pc + m0q * qc)
    b0, b1, b2, b3, b4 = edge_term(m1p, m1q, m1p * pa + m1q * qa, m1p * pb + m1q * qb, m1p * pc + m1q * qc)
    c0, c1, c2, c3, c4 = edge_term(m2p, m2q, m2p * pa + m2q * qa, m2p * pb + m2q * qb, m2p * pc + m2q * qc)
    return (a0, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4)


@jit(inline="always")
def apply_term(lo, hi, e_lo, e_hi, slope, p_lo, p_hi, pc):
    if pc < p_lo or pc > p_hi:
        return INF, -INF
    return max(lo, e_lo + slope * pc), min(hi, e_hi + slope * pc)


@jit(inline="always")
def apply_terms(t, pc, lo, hi):
    """Narrow the qc interval [lo, hi] by the three edge terms ``t`` at pc
    (an empty interval, lo > hi, when a term fails).  Unrolled with constant
    indices: dynamic indexing would copy the tuple to memory."""
    lo, hi = apply_term(lo, hi, t[0], t[1], t[2], t[3], t[4], pc)
    lo, hi = apply_term(lo, hi, t[5], t[6], t[7], t[8], t[9], pc)
    return apply_term(lo, hi, t[10], t[11], t[12], t[13], t[14], pc)


@jit
def plane_term(ax, ay, az, bx, by, bz, cx, cy, cz):
    """The triangle-normal axis as (lo, hi, sx, sy, kind): for kind 1 the box
    centre's z must lie in [lo + sx*xc + sy*yc, hi + sx*xc + sy*yc]; for kind
    0 (plane parallel to z) |nx*xc + ny*yc - d| <= hi, with (sx, sy, lo) =
    (nx, ny, d); kind 2: degenerate triangle, no plane to separate by."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    nx = uy * vz - uz * vy
    ny = uz * vx - ux * vz
    nz = ux * vy - uy * vx
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 2
    d = nx * ax + ny * ay + nz * az
    r = 0.5 * (abs(nx) + abs(ny) + abs(nz))
    if abs(nz) > 1e-12 * (abs(nx) + abs(ny)):
        inv = 1.0 / nz
        if nz > 0.0:
            return (d - r) * inv, (d + r) * inv, -nx * inv, -ny * inv, 1
        return (d + r) * inv, (d - r) * inv, -nx * inv, -ny * inv, 1
    return d, r + abs(nz) * QMAX, nx, ny, 0


@jit(inline="always")
def centre_span(lo, hi, n):
    """Cells c (0 <= c < n) whose centre c + 0.5 lies in [lo, hi]."""
    return max(int(math.ceil(lo - 0.5)), 0), min(int(math.floor(hi - 0.5)), n - 1)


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


@jit(inline="always")
def or_bits(words, i, j, w, mask):
    """Set ``mask`` in word (i, j, w), atomically; skips the atomic when the
    bits are already set (neighbouring triangles share most voxels)."""
    if (words[i, j, w] & mask) != mask:
        atomic_or(words, i, j, w, mask)


@jit
def voxelize_triangle(verts, faces, f, r0, r1, words, nz, method, uv, alpha, threshold, use_alpha):
    """Voxelize rows r0..r1 of triangle f (vertices in grid units) into
    ``words`` with method 0 (conservative), 1 (paper) or 2 (single-axis).
    The one body every backend runs per work item."""
    a = faces[f, 0]
    b = faces[f, 1]
    c = faces[f, 2]
    if method == 0:
        conservative_triangle(verts[a, 0], verts[a, 1], verts[a, 2], verts[b, 0], verts[b, 1],
                              verts[b, 2], verts[c, 0], verts[c, 1], verts[c, 2], r0, r1, words, nz)
    else:
        sampled_triangle(verts[a, 0], verts[a, 1], verts[a, 2], verts[b, 0], verts[b, 1],
                         verts[b, 2], verts[c, 0], verts[c, 1], verts[c, 2], r0, r1, words, nz,
                         method == 1, uv, alpha, threshold, use_alpha, f)


@jit
def conservative_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nz):
    """Rows r0..r1 of the conservative voxelization of one triangle: every
    voxel whose closed box meets the closed triangle."""
    ny = words.shape[1]
    # per-triangle constants of the separating-axis test (see above)
    txy = projection_terms(ax, ay, bx, by, cx, cy)
    txz = projection_terms(ax, az, bx, bz, cx, cz)
    tyz = projection_terms(ay, az, by, bz, cy, cz)
    plo, phi, psx, psy, pkind = plane_term(ax, ay, az, bx, by, bz, cx, cy, cz)
    # box extent terms: [c, c+1] meets [min, max] iff c + 0.5 in [min - .5, max + .5]
    ylo = min(ay, min(by, cy)) - 0.5
    yhi = max(ay, max(by, cy)) + 0.5
    zlo = min(az, min(bz, cz)) - 0.5
    zhi = max(az, max(bz, cz)) + 0.5
    for i in range(r0, r1 + 1):
        xc = i + 0.5
        y0, y1 = apply_terms(txy, xc, ylo, yhi)
        z0, z1 = apply_terms(txz, xc, zlo, zhi)
        if y0 > y1 or z0 > z1:
            continue
        j0, j1 = centre_span(y0, y1, ny)
        for j in range(j0, j1 + 1):
            yc = j + 0.5
            q0, q1 = apply_terms(tyz, yc, z0, z1)
            if pkind == 1:
                base = psx * xc + psy * yc
                q0 = max(q0, plo + base)
                q1 = min(q1, phi + base)
            elif pkind == 0:
                if abs(psx * xc + psy * yc - plo) > phi:
                    continue
            k0, k1 = centre_span(q0, q1, nz)
            for w in range(k0 >> 5, (k1 >> 5) + 1):
                or_bits(words, i, j, w, word_mask(w, k0, k1))


@jit
def sampled_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nz, three_axes,
                     uv, alpha, threshold, use_alpha, f):
    """Rows r0..r1 of the sampling methods for triangle f: the -z projection,
    and with ``three_axes`` (the paper's method) the -y and -x ones too."""
    nx = words.shape[0]
    ny = words.shape[1]
    for i in range(r0, r1 + 1):
        # -z projection: pixels (x, y), depth z
        j0, j1 = zproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny)
        for j in range(j0, j1 + 1):
            k = fragment(ax, ay, az, bx, by, bz, cx, cy, cz, i + 0.5, j + 0.5, nz,
                         uv, alpha, threshold, use_alpha, f)
            if k >= 0:
                or_bits(words, i, j, k >> 5, 1 << (k & 31))
        if not three_axes:
            continue
        # -y projection: pixels (x, z), depth y
        k0, k1 = yproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, nz)
        for k in range(k0, k1 + 1):
            j = fragment(ax, az, ay, bx, bz, by, cx, cz, cy, i + 0.5, k + 0.5, ny,
                         uv, alpha, threshold, use_alpha, f)
            if j >= 0:
                or_bits(words, i, j, k >> 5, 1 << (k & 31))
        # -x projection: pixels (y, z), depth x; row i keeps the depths in it
        j0, j1 = xproj_row(ax, ay, az, bx, by, bz, cx, cy, cz, i, ny)
        for j in range(j0, j1 + 1):
            k0, k1 = xproj_column(ax, ay, az, bx, by, bz, cx, cy, cz, i, j, nz)
            for k in range(k0, k1 + 1):
                d = fragment(ay, az, ax, by, bz, bx, cy, cz, cx, j + 0.5, k + 0.5, nx,
                             uv, alpha, threshold, use_alpha, f)
                if d == i:
                    or_bits(words, i, j, k >> 5, 1 << (k & 31))


@jit
def work_item_count(verts, faces, f, nx, rows_per_item):
    """Number of work items triangle f is split into (rows_per_item rows
    each), so a huge triangle is shared among threads."""
    r0, r1 = triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                               verts[faces[f, 2], 0], nx)
    if r0 > r1:
        return 0
    return (r1 - r0) // rows_per_item + 1
