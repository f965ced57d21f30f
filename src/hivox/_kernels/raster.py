"""Per-triangle, per-row and per-column voxelization maths, shared by every backend.

Everything here is a plain scalar function compiled with ``numba.njit`` and no
explicit signature, so the CPU drivers (``backends/cpu/voxelize.py``) and the
CUDA kernels (``backends/cuda/voxelize.py``) call the very same bodies: one formula, two
targets, identical results.  Rules for this module: no allocation, no NumPy
calls, no typed signatures, no ``fastmath`` (a zero direction produces an
``inf`` that must stay an ``inf``).

All coordinates are GRID UNITS: ``u = (world - origin) / pitch``, so voxel
``(i, j, k)`` is the closed box ``[i, i+1] x [j, j+1] x [k, k+1]`` (see
:mod:`hivox.grid` for the convention).  Functions take the coordinates of a
triangle already permuted into the axis order they work in (``a``/``b`` are the
two "pixel" axes, ``c`` the depth axis), which is how one body serves the
three projections of the paper.  The row loops write into a window of the
grid (the whole grid, or one tile of a tiled grid: see ``voxelize_triangle``).

Guarantees
----------
``conservative_triangle``
    Sets exactly the voxels whose closed box meets the closed triangle: the
    13-axis separating-axis test, evaluated as intersections of integer
    intervals per row and column (see the section comment below).
``sampled_triangle``
    The paper's fragment rule: a pixel centre inside the closed projected
    triangle (edge functions, on-edge counts) gives one fragment whose depth is
    the triangle's depth there (interpolated along the segment where the
    pixel row's line crosses the triangle, so always a point of the triangle,
    slivers included), and the voxel ``floor(depth)`` (closed max face,
    :func:`depth_index`).  Triangles whose
    projection has zero area produce no fragment (the rasterizer's rule).
    Candidate pixels come from the same interval machinery, padded by
    ``PIXEL_PAD``; the fragment test alone decides.
"""

import math

from .._jit import jit
from .atomics import atomic_or

INF = math.inf
FULL32 = 0xFFFFFFFF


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
def depth_index(d, n):
    """Voxel index of a sample at grid coordinate d along an axis of n voxels,
    or -1 outside.  The grid is closed: a sample exactly on its max face
    belongs to the last voxel (otherwise a mesh's top face, which the default
    placement puts exactly there, would vanish)."""
    if not (d >= 0.0 and d <= n):  # also rejects NaN, which converts to int differently per target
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
    # clamped before the int conversion (huge or infinite coordinates)
    lo = min(max(min(ax, min(bx, cx)), -1.0), n + 1.0)
    hi = min(max(max(ax, max(bx, cx)), -1.0), n + 1.0)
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
TIE_PAD = 1e-9      # grid units every separating-axis term is widened by (ties count as touching)
TERM = 5


@jit
def edge_term(mp, mq, ta, tb, tc, hp, hq):
    """Term of the 2D separating axis m = (mp, mq) of one projected edge;
    ta, tb, tc are the projections m . A, m . B, m . C of the vertices.  The
    box of half-widths (hp, hq) centred at (pc, qc) is not separated along m
    iff mp*pc + mq*qc lies in [min t - r, max t + r], r = hp|mp| + hq|mq|
    (hp = hq = 0: the point (pc, qc) is inside the closed triangle)."""
    # TIE_PAD: a box exactly touching the triangle (on a voxel face, the
    # grid's max face) must not be lost to the rounding of t and r
    r = hp * abs(mp) + hq * abs(mq) + TIE_PAD * (abs(mp) + abs(mq))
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
def projection_terms(pa, qa, pb, qb, pc, qc, hp, hq):
    """The three edge terms (15 numbers) of the triangle projected on (p, q),
    for boxes of half-widths (hp, hq)."""
    m0p, m0q = qa - qb, pb - pa
    m1p, m1q = qb - qc, pc - pb
    m2p, m2q = qc - qa, pa - pc
    a0, a1, a2, a3, a4 = edge_term(m0p, m0q, m0p * pa + m0q * qa, m0p * pb + m0q * qb,
                                   m0p * pc + m0q * qc, hp, hq)
    b0, b1, b2, b3, b4 = edge_term(m1p, m1q, m1p * pa + m1q * qa, m1p * pb + m1q * qb,
                                   m1p * pc + m1q * qc, hp, hq)
    c0, c1, c2, c3, c4 = edge_term(m2p, m2q, m2p * pa + m2q * qa, m2p * pb + m2q * qb,
                                   m2p * pc + m2q * qc, hp, hq)
    return (a0, a1, a2, a3, a4, b0, b1, b2, b3, b4, c0, c1, c2, c3, c4)


@jit
def apply_term(lo, hi, e_lo, e_hi, slope, p_lo, p_hi, pc):
    if pc < p_lo or pc > p_hi:
        return INF, -INF
    return max(lo, e_lo + slope * pc), min(hi, e_hi + slope * pc)


@jit
def apply_terms(t, pc, lo, hi):
    """Narrow the qc interval [lo, hi] by the three edge terms ``t`` at pc
    (an empty interval, lo > hi, when a term fails).  Unrolled with constant
    indices: dynamic indexing would copy the tuple to memory."""
    lo, hi = apply_term(lo, hi, t[0], t[1], t[2], t[3], t[4], pc)
    lo, hi = apply_term(lo, hi, t[5], t[6], t[7], t[8], t[9], pc)
    return apply_term(lo, hi, t[10], t[11], t[12], t[13], t[14], pc)


@jit
def plane_term(ax, ay, az, bx, by, bz, cx, cy, cz, hx, hy, hz):
    """The triangle-normal axis for boxes of half-widths (hx, hy, hz), as
    (lo, hi, sx, sy, kind): for kind 1 the box centre's z must lie in
    [lo + sx*xc + sy*yc, hi + sx*xc + sy*yc]; for kind 0 (plane parallel to
    z) |sx*xc + sy*yc - lo| <= hi; kind 2: degenerate triangle, no plane to
    separate by."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    nx = uy * vz - uz * vy
    ny = uz * vx - ux * vz
    nz = ux * vy - uy * vx
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 2
    # project all three vertices: for a (nearly) degenerate triangle the
    # computed n is rounding noise and n . A, n . B, n . C differ, but the
    # test stays a valid separating-axis test for whatever axis n is
    ta = nx * ax + ny * ay + nz * az
    tb = nx * bx + ny * by + nz * bz
    tc = nx * cx + ny * cy + nz * cz
    tmin = min(ta, min(tb, tc))
    tmax = max(ta, max(tb, tc))
    r = hx * abs(nx) + hy * abs(ny) + hz * abs(nz) + TIE_PAD * (abs(nx) + abs(ny) + abs(nz))
    if abs(nz) > 1e-12 * (abs(nx) + abs(ny)):
        inv = 1.0 / nz
        if nz > 0.0:
            return (tmin - r) * inv, (tmax + r) * inv, -nx * inv, -ny * inv, 1
        return (tmax + r) * inv, (tmin - r) * inv, -nx * inv, -ny * inv, 1
    return 0.5 * (tmin + tmax), 0.5 * (tmax - tmin) + r + abs(nz) * QMAX, nx, ny, 0


@jit
def apply_plane(lo, hi, plo, phi, psx, psy, pkind, xc, yc):
    """Narrow the z-centre interval [lo, hi] by a plane term at (xc, yc)."""
    if pkind == 1:
        base = psx * xc + psy * yc
        return max(lo, plo + base), min(hi, phi + base)
    if pkind == 0 and abs(psx * xc + psy * yc - plo) > phi:
        return INF, -INF
    return lo, hi


@jit
def centre_span(lo, hi, n):
    """Cells c (0 <= c < n) whose centre c + 0.5 lies in [lo, hi]; (0, -1)
    when none.  Bounds are clamped before the int conversion: converting an
    infinity (an empty or unbounded interval) to int is undefined behaviour."""
    lo = max(lo, -1.0)
    hi = min(hi, n + 1.0)
    if not lo <= hi:
        return 0, -1
    return max(int(math.ceil(lo - 0.5)), 0), min(int(math.floor(hi - 0.5)), n - 1)


@jit
def alpha_kept(uv, alpha, threshold, f, wa, wb, wc):
    """Alpha test of a fragment with barycentric weights (wa, wb, wc) of
    triangle f, with per-corner texture coordinates ``uv[f, corner, 0:2]``."""
    u = wa * uv[f, 0, 0] + wb * uv[f, 1, 0] + wc * uv[f, 2, 0]
    v = wa * uv[f, 0, 1] + wb * uv[f, 1, 1] + wc * uv[f, 2, 1]
    return texel_alpha(alpha, u, v) >= threshold


@jit
def or_bits(words, i, j, w, mask):
    """Set ``mask`` in word (i, j, w), atomically; skips the atomic when the
    bits are already set (neighbouring triangles share most voxels)."""
    if (words[i, j, w] & mask) != mask:
        atomic_or(words, i, j, w, mask)


# ---- the per-work-item body, into the whole grid or a window of it ---------
#
# Every row loop below writes into ``words``, a WINDOW of an (nx, ny, nz)
# grid whose first voxel is (i0, j0, k0) (k0 a multiple of 32): voxel
# (i, j, k) of the grid is bit k - k0 of words[i - i0, j - j0, (k - k0) // 32].
# The whole grid is the window (0, 0, 0) of its own size; tiled grids
# (hivox.voxelize_tiled) voxelize one tile at a time through the same code.  Rows are
# absolute; the caller keeps r0..r1 inside the window's rows.


@jit(inline="always")
def voxelize_triangle(verts, faces, f, r0, r1, words, nx, ny, nz, i0, j0, k0, method,
                      uv, alpha, threshold, use_alpha):
    """Voxelize rows r0..r1 of triangle f (vertices in grid units) into the
    window ``words`` (see above) with method 0 (conservative), 1 (paper),
    2 (single-axis), or one more projection of the paper's (PROJECTION_Y,
    PROJECTION_X, below).  The one body every backend runs per work item."""
    a = faces[f, 0]
    b = faces[f, 1]
    c = faces[f, 2]
    ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
    bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
    cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
    if box_already_set(ay, by, cy, az, bz, cz, r0, r1, words, ny, nz, i0, j0, k0):
        return
    if method == 0:
        conservative_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, ny, nz,
                              i0, j0, k0)
    elif method <= 2:
        sampled_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz,
                         i0, j0, k0, method == 1, uv, alpha, threshold, use_alpha, f)
    else:
        sampled_projection(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz,
                           i0, j0, k0, method - PROJECTION_Y + 1, uv, alpha, threshold,
                           use_alpha, f)


# Method codes past the three public ones: one projection of the paper's
# method alone (-y, -x; -z alone is single-axis).  The CUDA backend runs the
# paper's method as three launches, single-axis + PROJECTION_Y + PROJECTION_X:
# the same voxels (their union), each kernel with far fewer registers.
PROJECTION_Y = 3
PROJECTION_X = 4


SKIP_CHECK_WORDS = 64   # largest bounding box (in words) box_already_set scans


@jit(inline="always")
def box_already_set(ay, by, cy, az, bz, cz, r0, r1, words, ny, nz, i0, j0, k0):
    """Whether every voxel of the work item's bounding box (rows r0..r1, the
    closed cells of the triangle's y and z extents, inside the window) is set
    already: then the item cannot add a voxel (every method sets only voxels
    of that box) and is skipped.  Exact whatever the order of the items, as
    bits are only ever set.  Dense scenes gain most: 90 % of the tree's leaf
    triangles end inside fully set boxes at 256^3.  Boxes over
    SKIP_CHECK_WORDS words are not scanned (a big triangle's box can be far
    larger than its work)."""
    jw1, kw1 = window_last(words, ny, nz, j0, k0)
    ja, jb = triangle_row_span(ay, by, cy, ny)
    ka, kb = triangle_row_span(az, bz, cz, nz)
    ja = max(ja, j0)
    jb = min(jb, jw1)
    ka = max(ka, k0)
    kb = min(kb, kw1)
    if r0 > r1 or ja > jb or ka > kb:
        return True      # no voxel of the window in the box: nothing to do
    return all_set(words, r0 - i0, r1 - i0, ja - j0, jb - j0, ka, kb, k0 >> 5)


@jit(inline="always")
def all_set(words, wi0, wi1, wj0, wj1, ka, kb, w0):
    """Whether words[wi0..wi1, wj0..wj1] (window indices) hold every voxel k
    in ka..kb (absolute; word w is words[..., w - w0]); True for an empty
    range.  Gives up (False) past SKIP_CHECK_WORDS words.  The masks of the
    first and last word are computed once: this scan is the hottest loop of
    the conservative voxelizer on dense scenes (it proves most items and
    columns have nothing to add)."""
    if wi0 > wi1 or wj0 > wj1 or ka > kb:
        return True
    wa = ka >> 5
    wb = kb >> 5
    if (wi1 - wi0 + 1) * (wj1 - wj0 + 1) * (wb - wa + 1) > SKIP_CHECK_WORDS:
        return False
    ma = word_mask(wa, ka, kb)
    mb = word_mask(wb, ka, kb)
    for i in range(wi0, wi1 + 1):
        for j in range(wj0, wj1 + 1):
            if (words[i, j, wa - w0] & ma) != ma:
                return False
            for w in range(wa + 1, wb):
                if words[i, j, w - w0] != FULL32:
                    return False
            if wb > wa and (words[i, j, wb - w0] & mb) != mb:
                return False
    return True


@jit
def window_last(words, ny, nz, j0, k0):
    """Last column j and last voxel k of the window (inclusive)."""
    return min(j0 + words.shape[1], ny) - 1, min(k0 + 32 * words.shape[2], nz) - 1


# ---- every method as setup -> rows -> units --------------------------------
#
# Each method is written as three steps, and every driver composes them: a
# per-triangle SETUP (the constants of its separating-axis or fragment tests),
# a per-ROW step (row i's interval of units), and a per-UNIT step (one column
# or pixel of the row: the voxels it sets).  The CPU runs them as nested loops
# (below); the CUDA pipeline spreads the rows and the units of many triangles
# over a block's threads (backends/cuda/voxelize.py).  The same functions on
# the same arguments: the same doubles, the same voxels.
#
# One exception, for speed: the CPU loops (conservative_triangle, column_rows,
# xproj_rows) write the unit step's few lines out in their innermost loop
# instead of calling it (the unit's interval maths is still the shared
# functions).  Numba's IR inlining of a unit step into a loop nest measured
# 4-14 % slower on two CPU cores (knot and tree at 256^3).  The CUDA parity
# tests compare the two compositions voxel for voxel (the pipeline calls the
# unit steps, the CPU and the per-triangle kernel these loops).


@jit(inline="always")
def conservative_setup(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Per-triangle constants of the conservative test: the edge terms of the
    xy, xz and yz projections (15 each), the plane term and the box extent
    terms ([c, c+1] meets [min, max] iff c + 0.5 in [min - .5, max + .5])."""
    txy = projection_terms(ax, ay, bx, by, cx, cy, 0.5, 0.5)
    txz = projection_terms(ax, az, bx, bz, cx, cz, 0.5, 0.5)
    tyz = projection_terms(ay, az, by, bz, cy, cz, 0.5, 0.5)
    plane = plane_term(ax, ay, az, bx, by, bz, cx, cy, cz, 0.5, 0.5, 0.5)
    box = (min(ay, min(by, cy)) - 0.5, max(ay, max(by, cy)) + 0.5,
           min(az, min(bz, cz)) - 0.5, max(az, max(bz, cz)) + 0.5)
    return txy, txz, tyz, plane, box


@jit(inline="always")
def conservative_row(txy, txz, box, i, ny, nz, j0, jw1, k0, kw1):
    """Row i: ``(ja, jb, ra, rb, z0, z1)``, its columns ja..jb and the k range
    ra..rb holding every column's (both inside the window; ja > jb: nothing
    in the row), and its z-centre interval [z0, z1] (from the xz terms)."""
    xc = i + 0.5
    y0, y1 = apply_terms(txy, xc, box[0], box[1])
    z0, z1 = apply_terms(txz, xc, box[2], box[3])
    if y0 > y1 or z0 > z1:
        return 0, -1, 0, -1, z0, z1
    ja, jb = centre_span(y0, y1, ny)
    ra, rb = centre_span(z0, z1, nz)
    return max(ja, j0), min(jb, jw1), max(ra, k0), min(rb, kw1), z0, z1


@jit(inline="always")
def conservative_column(tyz, plane, z0, z1, i, j, nz, k0, kw1):
    """The voxels ka..kb of column (i, j) (inside the window; ka > kb: none):
    the yz terms and the plane narrow the row's z interval."""
    xc = i + 0.5
    yc = j + 0.5
    q0, q1 = apply_terms(tyz, yc, z0, z1)
    q0, q1 = apply_plane(q0, q1, plane[0], plane[1], plane[2], plane[3], plane[4], xc, yc)
    ka, kb = centre_span(q0, q1, nz)
    return max(ka, k0), min(kb, kw1)


@jit(inline="always")
def or_span(words, i, j, ka, kb, i0, j0, w0):
    """Set voxels ka..kb of column (i, j) (absolute indices) in the window."""
    for w in range(ka >> 5, (kb >> 5) + 1):
        or_bits(words, i - i0, j - j0, w - w0, word_mask(w, ka, kb))


@jit
def conservative_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, ny, nz, i0, j0, k0):
    """Rows r0..r1 of the conservative voxelization of one triangle: every
    voxel whose closed box meets the closed triangle."""
    jw1, kw1 = window_last(words, ny, nz, j0, k0)
    w0 = k0 >> 5
    txy, txz, tyz, plane, box = conservative_setup(ax, ay, az, bx, by, bz, cx, cy, cz)
    for i in range(r0, r1 + 1):
        ja, jb, ra, rb, z0, z1 = conservative_row(txy, txz, box, i, ny, nz, j0, jw1, k0, kw1)
        # the row's k range holds every column's: a row whose columns are all
        # set already has nothing to add (see box_already_set)
        if ja > jb or all_set(words, i - i0, i - i0, ja - j0, jb - j0, ra, rb, w0):
            continue
        for j in range(ja, jb + 1):
            if all_set(words, i - i0, i - i0, j - j0, j - j0, ra, rb, w0):
                continue        # ... and so a column (before its interval maths)
            ka, kb = conservative_column(tyz, plane, z0, z1, i, j, nz, k0, kw1)
            if ka > kb:
                continue
            # or_span written out (see "One exception" above)
            for w in range(ka >> 5, (kb >> 5) + 1):
                or_bits(words, i - i0, j - j0, w - w0, word_mask(w, ka, kb))


PIXEL_PAD = 1e-6  # row-membership candidates of the -x projection are padded by this


@jit
def projected_area(pa, qa, pb, qb, pc, qc):
    """Doubled signed area of the triangle projected on (p, q); 0: the
    projection is degenerate and produces no fragment."""
    return (pb - pa) * (qc - qa) - (qb - qa) * (pc - pa)


@jit
def _span_edge(pa, pb, pc, qa, qb, qc, x, b0, c0, b1, c1):
    """Fold the point(s) where edge p-q, as (a, b, depth c), meets the line
    a = x into the span (b0, c0)-(b1, c1) (b0 <= b1 once non-empty)."""
    if pa == qa:
        if pa == x:            # the edge lies on the line: both ends
            if pb < b0:
                b0, c0 = pb, pc
            if pb > b1:
                b1, c1 = pb, pc
            if qb < b0:
                b0, c0 = qb, qc
            if qb > b1:
                b1, c1 = qb, qc
        return b0, c0, b1, c1
    if x < min(pa, qa) or x > max(pa, qa):
        return b0, c0, b1, c1
    t = (x - pa) / (qa - pa)
    b = pb + t * (qb - pb)
    c = pc + t * (qc - pc)
    if b < b0:
        b0, c0 = b, c
    if b > b1:
        b1, c1 = b, c
    return b0, c0, b1, c1


@jit
def line_span(aa, ab, ac, ba, bb, bc, ca, cb, cc, x):
    """Where the line a = x of the projection plane (a, b) crosses the closed
    triangle: its end points (b0, c0), (b1, c1) with depths c, b0 <= b1;
    b0 > b1 when the line misses the triangle."""
    b0, c0, b1, c1 = INF, 0.0, -INF, 0.0
    b0, c0, b1, c1 = _span_edge(aa, ab, ac, ba, bb, bc, x, b0, c0, b1, c1)
    b0, c0, b1, c1 = _span_edge(ba, bb, bc, ca, cb, cc, x, b0, c0, b1, c1)
    return _span_edge(ca, cb, cc, aa, ab, ac, x, b0, c0, b1, c1)


@jit
def span_depth(b0, c0, b1, c1, b):
    """Depth at b along the span (linear: the triangle's plane meets the
    line in a line), clamped to the span, so a fragment is always a point of
    the triangle, even for a sliver whose plane float64 cannot extrapolate;
    NaN when the span is empty (depth_index then rejects the fragment)."""
    if b0 > b1:
        return math.nan
    if b1 == b0:
        return c0
    t = min(max((b - b0) / (b1 - b0), 0.0), 1.0)
    return c0 + t * (c1 - c0)


@jit
def alpha_at(ap, aq, bp, bq, cp, cq, area, pp, pq, uv, alpha, threshold, f):
    """Alpha test at pixel centre (pp, pq) of triangle f's projection."""
    e0, e1, e2 = edge_functions(ap, aq, bp, bq, cp, cq, pp, pq)
    return alpha_kept(uv, alpha, threshold, f, e1 / area, e2 / area, e0 / area)


@jit
def sampled_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz, i0, j0, k0,
                     three_axes, uv, alpha, threshold, use_alpha, f):
    """Rows r0..r1 of the sampling methods for triangle f: the -z projection,
    and with ``three_axes`` (the paper's method) the -y and -x ones too.

    A pixel row's fragments are the pixel centres in the exact interval where
    the row crosses the closed projected triangle (the edge terms with zero
    half-width); each fragment's depth is interpolated along the segment
    where the row's line crosses the triangle (:func:`span_depth`, always a
    point of the triangle) and picks voxel ``floor(depth)``."""
    # -z: pixels (x, y), depth z; -y: pixels (x, z), depth y; -x: pixels (y, z), depth x
    sampled_projection(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz, i0, j0, k0,
                       0, uv, alpha, threshold, use_alpha, f)
    if three_axes:
        for proj in range(1, 3):
            sampled_projection(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz,
                               i0, j0, k0, proj, uv, alpha, threshold, use_alpha, f)


@jit
def sampled_projection(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz, i0, j0, k0,
                       proj, uv, alpha, threshold, use_alpha, f):
    """One projection of :func:`sampled_triangle`: 0 the -z, 1 the -y, 2 the
    -x (the paper's method is the union of the three)."""
    jw1, kw1 = window_last(words, ny, nz, j0, k0)
    if proj == 0:
        column_rows(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, ny, nz, j0, jw1, k0, kw1,
                    i0, j0, k0, False, uv, alpha, threshold, use_alpha, f)
    elif proj == 1:
        column_rows(ax, az, ay, bx, bz, by, cx, cz, cy, r0, r1, words, nz, ny, k0, kw1, j0, jw1,
                    i0, j0, k0, True, uv, alpha, threshold, use_alpha, f)
    else:
        xproj_rows(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz, i0, j0, k0,
                   jw1, kw1, uv, alpha, threshold, use_alpha, f)


@jit(inline="always")
def sampled_setup(ax, ab, bx, bb, cx, cb):
    """Per-triangle constants of the -z (b = y) or -y (b = z) projection:
    ``(area, xmin, xmax, bmin, bmax, terms)``; area 0: no fragment."""
    area = projected_area(ax, ab, bx, bb, cx, cb)
    terms = projection_terms(ax, ab, bx, bb, cx, cb, 0.0, 0.0)
    return (area, min(ax, min(bx, cx)), max(ax, max(bx, cx)), min(ab, min(bb, cb)),
            max(ab, max(bb, cb)), terms)


@jit(inline="always")
def sampled_row(ax, ab, ac, bx, bb, bc, cx, cb, cc, xmin, xmax, bmin, bmax, terms, i, nb,
                b_lo, b_hi):
    """Pixel row i of the -z / -y projection: ``(qa, qb, s0, d0, s1, d1)``,
    its pixels qa..qb (inside the window; qa > qb: none) and the segment
    where the row's line crosses the triangle (depths along it)."""
    xc = i + 0.5
    if xc < xmin or xc > xmax:
        return 0, -1, 0.0, 0.0, 0.0, 0.0
    lo, hi = apply_terms(terms, xc, bmin, bmax)
    qa, qb = centre_span(lo, hi, nb)
    s0, d0, s1, d1 = line_span(ax, ab, ac, bx, bb, bc, cx, cb, cc, xc)
    return max(qa, b_lo), min(qb, b_hi), s0, d0, s1, d1


@jit(inline="always")
def sampled_pixel(ax, ab, bx, bb, cx, cb, area, s0, d0, s1, d1, i, q, words, nc, c_lo, c_hi,
                  i0, j0, k0, depth_is_y, uv, alpha, threshold, use_alpha, f):
    """Pixel (i, q) of the -z / -y projection: its fragment's voxel, set
    unless outside the window's depth range or killed by the alpha test."""
    qc = q + 0.5
    d = depth_index(span_depth(s0, d0, s1, d1, qc), nc)
    if d < c_lo or d > c_hi:
        return
    xc = i + 0.5
    if use_alpha and not alpha_at(ax, ab, bx, bb, cx, cb, area, xc, qc, uv, alpha, threshold, f):
        return
    w0 = k0 >> 5
    if depth_is_y:
        or_bits(words, i - i0, d - j0, (q >> 5) - w0, 1 << (q & 31))
    else:
        or_bits(words, i - i0, q - j0, (d >> 5) - w0, 1 << (d & 31))


@jit
def column_rows(ax, ab, ac, bx, bb, bc, cx, cb, cc, r0, r1, words, nb, nc, b_lo, b_hi, c_lo, c_hi,
                i0, j0, k0, depth_is_y, uv, alpha, threshold, use_alpha, f):
    """The -z or -y projection, rows r0..r1: pixels (x, b), depth c, where
    (b, c) = (y, z) or, with ``depth_is_y``, (z, y).  Pixels b and depth
    voxels c outside [b_lo, b_hi] and [c_lo, c_hi] (the window) are skipped."""
    area, xmin, xmax, bmin, bmax, terms = sampled_setup(ax, ab, bx, bb, cx, cb)
    if area == 0.0:
        return
    w0 = k0 >> 5
    for i in range(r0, r1 + 1):
        qa, qb, s0, d0, s1, d1 = sampled_row(ax, ab, ac, bx, bb, bc, cx, cb, cc, xmin, xmax,
                                             bmin, bmax, terms, i, nb, b_lo, b_hi)
        xc = i + 0.5
        for q in range(qa, qb + 1):
            qc = q + 0.5
            d = depth_index(span_depth(s0, d0, s1, d1, qc), nc)
            if d < c_lo or d > c_hi:
                continue
            if use_alpha and not alpha_at(ax, ab, bx, bb, cx, cb, area, xc, qc,
                                          uv, alpha, threshold, f):
                continue
            if depth_is_y:
                or_bits(words, i - i0, d - j0, (q >> 5) - w0, 1 << (q & 31))
            else:
                or_bits(words, i - i0, q - j0, (d >> 5) - w0, 1 << (d & 31))


@jit(inline="always")
def xproj_setup(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Per-triangle constants of the -x projection: ``(area, box, pyz, sxy,
    sxz, plane)``, box = (ymin, ymax, zmin, zmax), the slab terms of a row
    (half-width 0.5 along x) and its plane term padded by PIXEL_PAD."""
    area = projected_area(ay, az, by, bz, cy, cz)
    box = (min(ay, min(by, cy)), max(ay, max(by, cy)), min(az, min(bz, cz)),
           max(az, max(bz, cz)))
    pyz = projection_terms(ay, az, by, bz, cy, cz, 0.0, 0.0)
    sxy = projection_terms(ax, ay, bx, by, cx, cy, 0.5, 0.0)
    sxz = projection_terms(ax, az, bx, bz, cx, cz, 0.5, 0.0)
    plo, phi, psx, psy, pkind = plane_term(ax, ay, az, bx, by, bz, cx, cy, cz, 0.5, 0.0, 0.0)
    # pad the slab's plane term by PIXEL_PAD grid units: kind 1 bounds z
    # directly; kind 0 bounds the plane value |n.c - d|, in units of |n|
    if pkind == 1:
        plo -= PIXEL_PAD
        phi += PIXEL_PAD
    elif pkind == 0:
        phi += PIXEL_PAD * (abs(psx) + abs(psy))
    return area, box, pyz, sxy, sxz, (plo, phi, psx, psy, pkind)


@jit(inline="always")
def xproj_row(sxy, sxz, box, i, ny, j0, jw1):
    """Row i (the slab x in [i, i+1]) of the -x projection: ``(ja, jb, zs0,
    zs1)``, the candidate pixel columns ja..jb (padded by PIXEL_PAD, inside
    the window; ja > jb: none) and the slab's z interval."""
    xc = i + 0.5
    ylo, yhi = apply_terms(sxy, xc, box[0], box[1])
    zs0, zs1 = apply_terms(sxz, xc, box[2], box[3])
    if ylo > yhi or zs0 > zs1:
        return 0, -1, zs0, zs1
    ja, jb = centre_span(ylo - PIXEL_PAD, yhi + PIXEL_PAD, ny)
    return max(ja, j0), min(jb, jw1), zs0, zs1


@jit(inline="always")
def xproj_column(ax, ay, az, bx, by, bz, cx, cy, cz, area, box, pyz, plane, zs0, zs1, i, j, words,
                 nx, nz, i0, j0, k0, kw1, uv, alpha, threshold, use_alpha, f):
    """Pixel column j of row i's slab in the -x projection: its candidate
    pixels (j, k), each kept when its fragment's depth falls in row i."""
    xc = i + 0.5
    yc = j + 0.5
    lo, hi = apply_plane(zs0 - PIXEL_PAD, zs1 + PIXEL_PAD, plane[0], plane[1], plane[2],
                         plane[3], plane[4], xc, yc)
    lo, hi = apply_terms(pyz, yc, max(lo, box[2]), min(hi, box[3]))
    ka, kb = centre_span(lo, hi, nz)
    ka = max(ka, k0)
    kb = min(kb, kw1)
    if ka > kb:
        return
    w0 = k0 >> 5
    s0, d0, s1, d1 = line_span(ay, az, ax, by, bz, bx, cy, cz, cx, yc)
    for k in range(ka, kb + 1):
        zc = k + 0.5
        d = depth_index(span_depth(s0, d0, s1, d1, zc), nx)
        if d == i and (not use_alpha or alpha_at(ay, az, by, bz, cy, cz, area, yc, zc,
                                                 uv, alpha, threshold, f)):
            or_bits(words, i - i0, j - j0, (k >> 5) - w0, 1 << (k & 31))


@jit
def xproj_rows(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz, i0, j0, k0,
               jw1, kw1, uv, alpha, threshold, use_alpha, f):
    """-x projection: pixels (y, z), depth x.  Row i keeps the fragments whose
    depth falls in it; its candidate pixels are those of the triangle's part
    inside the row's slab (padded by PIXEL_PAD), the depth decides."""
    area, box, pyz, sxy, sxz, plane = xproj_setup(ax, ay, az, bx, by, bz, cx, cy, cz)
    if area == 0.0:
        return
    w0 = k0 >> 5
    for i in range(r0, r1 + 1):
        ja, jb, zs0, zs1 = xproj_row(sxy, sxz, box, i, ny, j0, jw1)
        xc = i + 0.5
        for j in range(ja, jb + 1):
            yc = j + 0.5
            lo, hi = apply_plane(zs0 - PIXEL_PAD, zs1 + PIXEL_PAD, plane[0], plane[1], plane[2],
                                 plane[3], plane[4], xc, yc)
            lo, hi = apply_terms(pyz, yc, max(lo, box[2]), min(hi, box[3]))
            ka, kb = centre_span(lo, hi, nz)
            ka = max(ka, k0)
            kb = min(kb, kw1)
            if ka > kb:
                continue
            s0, d0, s1, d1 = line_span(ay, az, ax, by, bz, bx, cy, cz, cx, yc)
            for k in range(ka, kb + 1):
                zc = k + 0.5
                d = depth_index(span_depth(s0, d0, s1, d1, zc), nx)
                if d == i and (not use_alpha or alpha_at(ay, az, by, bz, cy, cz, area, yc, zc,
                                                         uv, alpha, threshold, f)):
                    or_bits(words, i - i0, j - j0, (k >> 5) - w0, 1 << (k & 31))


@jit
def window_rows(verts, faces, f, nx, i0, i1):
    """Rows of the window i0..i1 that triangle f can touch (closed cells);
    r0 > r1 when none.  The whole grid is the window 0..nx-1."""
    r0, r1 = triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                               verts[faces[f, 2], 0], nx)
    return max(r0, i0), min(r1, i1)


@jit
def phase_face(x, per, spread):
    """The face of slot x when the faces are taken in ``spread`` phases of
    ``per`` slots (``per = ceil(F / spread)``): phase x // per holds the faces
    q, q + spread, q + 2 spread, ...  A bijection of the slots 0 .. per *
    spread - 1 onto themselves, so each of the F faces comes once; slots
    whose face is F or more are empty.  (The CUDA voxelizer's order: dense
    meshes skip more triangles whose box is set already.)"""
    if spread <= 1:
        return x
    return (x % per) * spread + x // per
