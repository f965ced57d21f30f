"""Solid-fill maths shared by the CPU and CUDA drivers (``backends/cpu/apps.py``,
``backends/cuda/apps.py``): parity along an axis, prefix XOR, generalized
winding number, exterior flood fill.

Rules of ``_kernels``: plain ``@jit`` scalar functions, no allocation, no NumPy
calls, no signatures, no fastmath.  Coordinates are GRID UNITS (see
:mod:`hivox.grid`): voxel centres are at ``index + 0.5``.

Parity (Eisemann-Decoret 2008, Schwarz-Seidel 2010)
---------------------------------------------------
A voxel centre is inside a closed mesh iff the line from ``-inf`` to it along
the depth axis ``c`` crosses the mesh an odd number of times.  Every triangle
flips ONE bit per pixel line it covers: the first voxel whose centre lies
strictly above its crossing depth ``d`` (index ``floor(d - 0.5) + 1``, clamped
to 0 for crossings below the grid; crossings above the grid flip nothing in
the grid and are counted in a per-line parity word instead).  A prefix XOR
along the axis then turns the flips into the inside intervals; for ``c = z``
that is a bit-level prefix XOR within each word plus a carry between the
words of a column, for ``c = x`` or ``y`` a word-level XOR of neighbouring
columns (32 lines at once).

Robustness: watertight counting on shared edges and vertices
  A pixel centre lying exactly on a projected edge or vertex must be counted
  by exactly one of the triangles around it (else a closed mesh leaks a
  column: the notorious "diagonal streak").  Each edge's side test is
  evaluated on the edge's endpoints in CANONICAL (lexicographic) order, so the
  two triangles sharing an edge compute bit-identical values with opposite
  signs; an exact zero is broken by simulation of simplicity, as if the pixel
  centre were moved by ``(+eps, +eps^2)`` along (a, b).  A voxel centre exactly
  at a crossing depth counts as above it only if strictly above (as if moved
  by ``-eps`` along c).
"""

import math

from .._jit import jit
from .atomics import atomic_xor
from .ops import tail_mask

FULL32 = 0xFFFFFFFF


@jit
def edge_sign(pa, pb, qa, qb, xa, xb):
    """Sign (+1 / -1, or 0 for a degenerate edge) of point x against the
    directed 2D edge p -> q: +1 when x is to the left.  Watertight: computed
    on the lexicographically ordered endpoints, ties broken by the
    perturbation x + (eps, eps^2) (see the module docstring)."""
    flip = False
    if qa < pa or (qa == pa and qb < pb):
        pa, pb, qa, qb = qa, qb, pa, pb
        flip = True
    e = (qa - pa) * (xb - pb) - (qb - pb) * (xa - pa)
    if e == 0.0:
        # d e(x + (eps, eps^2)) = -(qb - pb) eps + (qa - pa) eps^2
        if qb != pb:
            e = pb - qb
        else:
            e = qa - pa      # >= 0 in canonical order; 0 only for p == q
    s = 0
    if e > 0.0:
        s = 1
    elif e < 0.0:
        s = -1
    if flip:
        s = -s
    return s


@jit
def covers(aa, ab, ba, bb, ca, cb, xa, xb):
    """Whether the projected triangle (A, B, C) covers the point x, with the
    watertight rule of :func:`edge_sign`: exactly one of the triangles of a
    closed fold-free sheet covers any point."""
    s0 = edge_sign(aa, ab, ba, bb, xa, xb)
    s1 = edge_sign(ba, bb, ca, cb, xa, xb)
    s2 = edge_sign(ca, cb, aa, ab, xa, xb)
    if s0 == 0 or s1 == 0 or s2 == 0:
        return False
    return s0 == s1 and s1 == s2


@jit
def plane_depth(aa, ab, ac, ba, bb, bc, ca, cb, cc, xa, xb):
    """Depth c of the triangle's plane above the point (xa, xb); NaN when the
    projection has zero area (the triangle contains the c direction)."""
    ua = ba - aa
    ub = bb - ab
    uc = bc - ac
    va = ca - aa
    vb = cb - ab
    vc = cc - ac
    na = ub * vc - uc * vb
    nb = uc * va - ua * vc
    nc = ua * vb - ub * va
    if nc == 0.0:
        return math.nan
    d = ac - (na * (xa - aa) + nb * (xb - ab)) / nc
    # clamp to the vertices' depth range: a near-vertical triangle cannot overshoot
    lo = min(ac, min(bc, cc))
    hi = max(ac, max(bc, cc))
    return min(max(d, lo), hi)


@jit
def first_above(d):
    """Index of the first voxel whose centre k + 0.5 is strictly above d."""
    return int(math.floor(d - 0.5)) + 1


@jit
def edge_b_range(pa, pb, qa, qb, x, lo, hi):
    """Extend [lo, hi] by the b values of the segment p-q on the line a = x."""
    if (pa - x) * (qa - x) > 0.0:
        return lo, hi
    if pa == qa:
        return min(lo, min(pb, qb)), max(hi, max(pb, qb))
    t = (x - pa) / (qa - pa)
    b = pb + t * (qb - pb)
    return min(lo, b), max(hi, b)


@jit
def row_pixels(aa, ab, ba, bb, ca, cb, i, nb):
    """Candidate pixels j (padded by one) on the pixel row a = i + 0.5 of the
    projected triangle: ``(j0, j1)``, empty when j0 > j1.  Only bounds the
    search; :func:`covers` decides."""
    x = i + 0.5
    lo = math.inf
    hi = -math.inf
    lo, hi = edge_b_range(aa, ab, ba, bb, x, lo, hi)
    lo, hi = edge_b_range(ba, bb, ca, cb, x, lo, hi)
    lo, hi = edge_b_range(ca, cb, aa, ab, x, lo, hi)
    if lo > hi:
        return 0, -1
    j0 = max(int(math.ceil(lo - 0.5)) - 1, 0)
    j1 = min(int(math.floor(hi - 0.5)) + 1, nb - 1)
    return j0, j1


@jit
def pixel_row_span(aa, ba, ca, na):
    """Pixel rows i (centre i + 0.5) a triangle's projection may cover,
    padded by one: ``(i0, i1)``."""
    lo = min(aa, min(ba, ca))
    hi = max(aa, max(ba, ca))
    return max(int(math.ceil(lo - 0.5)) - 1, 0), min(int(math.floor(hi - 0.5)) + 1, na - 1)


@jit
def parity_crossing(aa, ab, ac, ba, bb, bc, ca, cb, cc, i, j, nc):
    """The flip of one triangle on pixel line (i, j) (centre (i+.5, j+.5) in
    the (a, b) plane): the voxel index along c to flip, ``nc`` for a crossing
    above the grid, or -1 when the triangle does not cover the line."""
    xa = i + 0.5
    xb = j + 0.5
    if not covers(aa, ab, ba, bb, ca, cb, xa, xb):
        return -1
    d = plane_depth(aa, ab, ac, ba, bb, bc, ca, cb, cc, xa, xb)
    if d != d:           # zero-area projection
        return -1
    if d >= nc:          # every centre is below: the flip lies above the grid
        return nc
    return max(first_above(d), 0)


@jit
def prefix_xor32(x):
    """Bit b of the result = XOR of bits 0..b of x (32-bit)."""
    x = x & FULL32
    x ^= (x << 1) & FULL32
    x ^= (x << 2) & FULL32
    x ^= (x << 4) & FULL32
    x ^= (x << 8) & FULL32
    x ^= (x << 16) & FULL32
    return x


@jit
def column_prefix_xor(words, i, j, nz, above):
    """Turn the flips of column (i, j) into inside bits (prefix XOR along z
    with a carry between words).  Returns 1 when the column's total number of
    crossings, including those above the grid (bit 0 of ``above[i, j, 0]``),
    is odd: the mesh is open along this line."""
    carry = 0
    nw = words.shape[2]
    top = 0
    for w in range(nw):
        x = prefix_xor32(int(words[i, j, w])) ^ carry
        carry = FULL32 if (x >> 31) & 1 else 0
        m = tail_mask(nz, w)
        if w == nw - 1:
            top = (x >> ((nz - 1) & 31)) & 1
        words[i, j, w] = x & m
    return top ^ (int(above[i, j, 0]) & 1)


@jit
def majority3(a, b, c):
    return (a & b) | (b & c) | (a & c)


# ------------------------------------------------------------ winding number

# atan on [0, 0.66] after Cephes' reduction (Moshier's rational approximation,
# about 1 ulp): plain arithmetic, so the CPU and the GPU (no FMA, no libdevice
# atan2, whose code differs from the C library's) give the same bits
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_T3P8 = 2.41421356237309504880       # tan(3 pi / 8)
_MOREBITS = 6.123233995736765886130e-17   # pi / 2 - float(pi / 2)
_PI = 3.141592653589793


@jit
def _atan(x):
    """atan of x >= 0 (inf included)."""
    y = 0.0
    more = 0.0
    if x > _T3P8:
        y = 0.5 * _PI
        more = _MOREBITS
        x = -(1.0 / x)
    elif x > 0.66:
        y = 0.25 * _PI
        more = 0.5 * _MOREBITS
        x = (x - 1.0) / (x + 1.0)
    z = x * x
    p = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    q = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    z = z * p / q
    return y + ((x * z + x) + more)


@jit
def atan2(y, x):
    """``math.atan2`` (signed zeros included) in plain arithmetic, within
    about 2 ulps of it: the one arctangent of the solid angle, identical on
    every target."""
    ax = abs(x)
    ay = abs(y)
    if ax == 0.0 and ay == 0.0:
        a = 0.0
    elif ax == 0.0:
        a = 0.5 * _PI
    else:
        a = _atan(ay / ax)
    if math.copysign(1.0, x) < 0.0:
        a = (_PI - a) + 2.0 * _MOREBITS
    return math.copysign(a, y)


@jit
def solid_angle(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Signed solid angle of the triangle seen from the origin (Van Oosterom
    and Strackee 1983); positive when its right-hand normal points away from
    the origin."""
    la = math.sqrt(ax * ax + ay * ay + az * az)
    lb = math.sqrt(bx * bx + by * by + bz * bz)
    lc = math.sqrt(cx * cx + cy * cy + cz * cz)
    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
           + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
    return 2.0 * atan2(det, den)


@jit
def winding_number(verts, faces, x, y, z):
    """Generalized winding number (Jacobson et al. 2013) of the mesh at the
    point (x, y, z): the sum of the triangles' solid angles over 4 pi.  1
    inside and 0 outside a closed outward-oriented mesh, a smooth blend
    across holes."""
    s = 0.0
    for f in range(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        s += solid_angle(verts[a, 0] - x, verts[a, 1] - y, verts[a, 2] - z,
                         verts[b, 0] - x, verts[b, 1] - y, verts[b, 2] - z,
                         verts[c, 0] - x, verts[c, 1] - y, verts[c, 2] - z)
    return s / (4.0 * math.pi)


# ------------------------------------------------------------ flood fill

@jit
def grow_up(seed, free):
    """Bits of ``free`` reachable from ``seed`` (a subset of free) by moving
    to higher bits through runs of free bits, within one 32-bit word: adding
    the seed to the free mask carries through each run it starts in."""
    s = seed & free
    return ((((free + s) & FULL32) ^ free) & free) | s


@jit
def reverse32(x):
    x = x & FULL32
    x = ((x >> 1) & 0x55555555) | ((x & 0x55555555) << 1)
    x = ((x >> 2) & 0x33333333) | ((x & 0x33333333) << 2)
    x = ((x >> 4) & 0x0F0F0F0F) | ((x & 0x0F0F0F0F) << 4)
    x = ((x >> 8) & 0x00FF00FF) | ((x & 0x00FF00FF) << 8)
    return ((x >> 16) | (x << 16)) & FULL32


@jit
def grow_run(seed, free):
    """Bits of ``free`` reachable from ``seed`` along the word in both
    directions (the seed's whole free runs)."""
    up = grow_up(seed, free)
    down = reverse32(grow_up(reverse32(seed), reverse32(free)))
    return up | down


@jit
def flood_column(outside, solid, i, j, nz):
    """One in-place step of the exterior flood fill on column (i, j): seed
    from the column itself and its four neighbours (6-connectivity), then run
    the seeds through the free (non-solid) runs of the whole column, upward
    then downward across word boundaries.  The grid's faces are outside:
    boundary columns and the bottom and top voxels are seeded.  Returns 1 when
    the column changed.  ``outside`` only grows, so reading neighbours
    mid-update (a race between threads) can only delay convergence; the
    drivers sweep until nothing changes."""
    nx = outside.shape[0]
    ny = outside.shape[1]
    nw = outside.shape[2]
    border = i == 0 or j == 0 or i == nx - 1 or j == ny - 1
    changed = 0
    carry = 0            # bit 0 of the next word is reached from below
    for w in range(nw):
        free = (~int(solid[i, j, w])) & tail_mask(nz, w)
        old = int(outside[i, j, w])
        if border:
            seed = free
        else:
            seed = old | int(outside[i - 1, j, w]) | int(outside[i + 1, j, w]) \
                | int(outside[i, j - 1, w]) | int(outside[i, j + 1, w]) | carry
            if w == 0:
                seed |= 1
            if w == nw - 1:
                seed |= 1 << ((nz - 1) & 31)
        new = grow_run(seed & free, free) | old
        carry = 1 if (new >> 31) & 1 else 0
        if new != old:
            outside[i, j, w] = new
            changed = 1
    for w in range(nw - 2, -1, -1):
        if int(outside[i, j, w + 1]) & 1:
            free = (~int(solid[i, j, w])) & tail_mask(nz, w)
            old = int(outside[i, j, w])
            new = grow_run((old | 0x80000000) & free, free) | old
            if new != old:
                outside[i, j, w] = new
                changed = 1
    return changed


# ------------------------------------------------------- per-work-item bodies

@jit
def permuted(verts, v, axis):
    """(a, b, c) coordinates of vertex v for the parity along ``axis`` (the
    depth axis c; a, b the pixel axes in increasing order)."""
    x = verts[v, 0]
    y = verts[v, 1]
    z = verts[v, 2]
    if axis == 2:
        return x, y, z
    if axis == 0:
        return y, z, x
    return x, z, y


@jit
def parity_item_count(verts, faces, f, axis, na, rows):
    """Number of work items (``rows`` pixel rows each) of triangle f."""
    aa, _, _ = permuted(verts, faces[f, 0], axis)
    ba, _, _ = permuted(verts, faces[f, 1], axis)
    ca, _, _ = permuted(verts, faces[f, 2], axis)
    i0, i1 = pixel_row_span(aa, ba, ca, na)
    if i0 > i1:
        return 0
    return (i1 - i0) // rows + 1


@jit
def parity_rows(verts, faces, f, piece, rows, axis, words, above, na, nb, nc):
    """Work item ``piece`` of triangle f: its flips on ``rows`` pixel rows of
    the projection along ``axis``.  ``above[i, j, 0]`` (bit 0) counts the
    crossings above the grid of pixel line (i, j)."""
    aa, ab, ac = permuted(verts, faces[f, 0], axis)
    ba, bb, bc = permuted(verts, faces[f, 1], axis)
    ca, cb, cc = permuted(verts, faces[f, 2], axis)
    i0, i1 = pixel_row_span(aa, ba, ca, na)
    r0 = i0 + piece * rows
    r1 = min(i1, r0 + rows - 1)
    for i in range(r0, r1 + 1):
        j0, j1 = row_pixels(aa, ab, ba, bb, ca, cb, i, nb)
        for j in range(j0, j1 + 1):
            k = parity_crossing(aa, ab, ac, ba, bb, bc, ca, cb, cc, i, j, nc)
            if k < 0:
                continue
            if k >= nc:
                atomic_xor(above, i, j, 0, 1)
                continue
            if axis == 2:
                x, y, z = i, j, k
            elif axis == 0:
                x, y, z = k, i, j
            else:
                x, y, z = i, k, j
            atomic_xor(words, x, y, z >> 5, 1 << (z & 31))


@jit
def prefix_x(words, j, w):
    """Prefix XOR along x of word w of the columns (., j): 32 lines at once."""
    for i in range(1, words.shape[0]):
        words[i, j, w] ^= words[i - 1, j, w]


@jit
def prefix_y(words, i, w):
    for j in range(1, words.shape[1]):
        words[i, j, w] ^= words[i, j - 1, w]


@jit
def odd_line(words, above, axis, p, q):
    """1 when pixel line (p, q) of the parity along ``axis`` (0 or 1, after
    its prefix XOR) crossed the mesh an odd number of times in total."""
    if axis == 0:
        last = (int(words[words.shape[0] - 1, p, q >> 5]) >> (q & 31)) & 1
    else:
        last = (int(words[p, words.shape[1] - 1, q >> 5]) >> (q & 31)) & 1
    return last ^ (int(above[p, q, 0]) & 1)


@jit
def winding_word(verts, faces, words, i, j, w, nz, threshold):
    """Word w of column (i, j) of the winding-number fill: voxels whose
    centre has |winding number| >= threshold."""
    out = 0
    for b in range(min(32, nz - 32 * w)):
        wn = winding_number(verts, faces, i + 0.5, j + 0.5, 32 * w + b + 0.5)
        if abs(wn) >= threshold:
            out |= 1 << b
    words[i, j, w] = out
