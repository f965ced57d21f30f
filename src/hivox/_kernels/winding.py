"""The fast generalized winding number at voxel centres (``fill="winding"``),
shared by ``backends/cpu/apps.py`` and ``backends/cuda/apps.py``; the host
preparation (cap, tree, crossing records) is ``backends/cpu/winding.py``.

Rules of ``_kernels``: plain ``@jit`` scalar functions, no allocation, no
NumPy calls, no signatures, no fastmath.  Coordinates are GRID UNITS.

What is computed
----------------
The generalized winding number (Jacobson et al. 2013) of a triangle set S at
a point q is ``w(q) = sum of the triangles' solid angles / 4 pi``; a voxel is
inside when ``|w| >= threshold`` (0.5).  The exact O(triangles) sum is
:func:`hivox._kernels.fill.winding_number`, the reference this path must
agree with.  The fast path splits ``w`` into two parts and evaluates each
exactly or with a proven error bound.

1. The cap K.  The boundary of S as an integer chain (each directed edge
   counts +1 and its reverse -1; vertices are identified by their exact
   coordinates) is a set of closed loops.  For each connected part of it, the
   fan of triangles ``(o, a, b)`` from its smallest vertex o over its edges
   ``a -> b`` has the same boundary, so ``S - K`` is a closed chain: every
   edge cancels, by exact coordinates.  A closed mesh has no K at all; a
   holed mesh gets one small fan per hole; a soup of loose triangles gets K
   = S (each triangle is its own fan; such pairs cancel out of ``S - K``).
2. The count C.  For a closed chain the winding number at a point off the
   surface is the signed number of crossings of any ray from it: down the z
   column, +1 where the ray leaves through a face whose normal points to -z,
   -1 for +z.  Each triangle of ``S - K`` adds a crossing record to every
   column it covers (the parity fill's watertight rule: a column through a
   shared edge or vertex is covered by exactly one triangle of a fold-free
   sheet, and a fold contributes +1 -1), and C at a voxel centre is the sum
   of the records below it: an exact integer, O(crossings).
3. ``w_S(q) = C(q) + w_K(q)``.  w_K is the fast winding number of Barill,
   Dickson, Schmidt, Levin and Jacobson 2018 over a bounding-volume tree of
   K (its nodes in depth-first order, each with the index after its subtree,
   so the walk needs no stack): a node farther than ``beta`` times its radius
   from q contributes its Taylor expansion to second order (the paper's
   dipole, quadrupole and octupole terms, each triangle's moments integrated
   exactly), a leaf that is not far its exact solid angles
   (:func:`~hivox._kernels.fill.solid_angle`, the one formula).

Certified decisions
-------------------
Most voxels need no expansion at all: ``|w_K|`` is at most the sum over a
cut of the tree of ``area / (4 pi D^2)`` (D the distance to the node's box;
no triangle is nearer), and when that bound is below ``| |C| - threshold |``
the count alone decides.  :func:`tree_bound` makes that walk once for the
whole segment of a word's 32 centres (the distances to the segment bound
those to every centre), and again per voxel for the words it does not
decide.  The others take the expansion walk, where every far node adds a
rigorous bound of its truncation error to an error sum E: the Lagrange
remainder of the expansion is a fourth derivative of ``1/|y|``, whose norm
is ``4! / |y|^5`` (the Legendre bound ``|P_4| <= 1``), so a node's error is
at most ``mu3 / (pi D^5)``, with ``mu3`` the sum over its triangles of ``area
* (largest vertex distance from the centre)^3`` and D a lower bound of the
distance from q to the node (its box and its ball).  A voxel is decided
when ``| |C + w_K| - threshold | > E + margin``; otherwise the walk is redone
with beta x 1.5 (twice; the next voxel up the column starts at the beta
that decided this one), and a voxel still undecided is left to the exact
reference sum.  ``margin`` covers rounding, both ours and the reference's.
At beta = 2 the bound is loose for dense clusters (a soup: about half its
voxels need beta = 3), tight enough for the small caps of holed meshes.

Voxel centres near the surface
------------------------------
A voxel centre within ``delta`` (1e-4 voxel) of a triangle of S or of K is
flagged and left to the exact reference too: there the crossing count's
tie rules and the solid angles' conditioning are not to be trusted against
a sum made in another order.  The crossing records carry the flag: every
triangle (also those cancelled out of ``S - K``, as flag-only records) marks
the z range where a voxel centre of the column could lie within ``delta`` of
it, from its plane depth, its slope and rounding bounds.  So the result is
the exact kernel's decision at every voxel, farther than ``delta`` from the
mesh by construction and nearer by falling back to it.
"""

import math

from .._jit import jit
from .fill import covers, edge_b_range, pixel_row_span, plane_depth, solid_angle

FOUR_PI = 4.0 * math.pi
LEAF_SIZE = 8            # triangles per leaf of the tree
NEAR_DELTA = 1e-4        # voxels: centres nearer than this to a triangle go to the exact sum
ROUNDING = 1e-10         # relative slack on a crossing depth (rounding of the plane depth)
FLAT = 1e-12             # a projection this thin (relative) is treated as an edge-on triangle
RETRIES = 2              # walks with beta x 1.5 before a voxel goes to the exact sum
BOUND_GAP = 1.5          # the bound walk takes a node whose box is this many radii away

# node fields: one float64 row per node of the tree
N_P = 0        # 3: expansion centre (area-weighted centroid)
N_R = 3        # radius: largest distance of a vertex from the centre
N_LO = 4       # 3: box min
N_HI = 7       # 3: box max
N_M1 = 10      # 3: sum of area vectors (dipole)
N_M2 = 13      # 9: M[i, j] = sum area_vector_i * (centroid - centre)_j
N_M3 = 22      # 18: T[i] = sum area_vector_i * second moment / area, xx yy zz xy xz yz per i
N_U = 40       # 3: u_k = sum_i T[i][i, k]
N_V = 43       # 3: v_i = trace T[i]
N_MU3 = 46     # sum of area * (largest vertex distance)^3: the error moment
N_AREA = 47    # sum of the triangles' areas
NODE_FIELDS = 48
# link fields: one int64 row per node
L_SKIP = 0     # index of the next node after this subtree
L_START = 1    # first triangle (tree order)
L_COUNT = 2    # triangles; a node with at most LEAF_SIZE is a leaf


# ------------------------------------------------------------ crossing records

@jit
def _segment_dist2(px, py, ax, ay, bx, by):
    """Squared distance of the 2D point p from the segment a-b."""
    ux = bx - ax
    uy = by - ay
    wx = px - ax
    wy = py - ay
    ll = ux * ux + uy * uy
    t = 0.0
    if ll > 0.0:
        t = min(max((wx * ux + wy * uy) / ll, 0.0), 1.0)
    dx = wx - t * ux
    dy = wy - t * uy
    return dx * dx + dy * dy


@jit
def near_row_pixels(ax, ay, bx, by, cx, cy, i, ny, delta):
    """Candidate columns j (padded by one) on the column row x = i + 0.5 of a
    projected triangle dilated by ``delta``: ``(j0, j1)``, empty when
    j0 > j1.  Like :func:`~hivox._kernels.fill.row_pixels` but over the
    slab ``|x - (i + 0.5)| <= delta``, so columns that pass within delta of
    a vertex just off the row line are not missed."""
    x = i + 0.5
    lo = math.inf
    hi = -math.inf
    for k in range(3):
        xs = x + (k - 1) * delta
        lo, hi = edge_b_range(ax, ay, bx, by, xs, lo, hi)
        lo, hi = edge_b_range(bx, by, cx, cy, xs, lo, hi)
        lo, hi = edge_b_range(cx, cy, ax, ay, xs, lo, hi)
    if abs(ax - x) <= delta:
        lo = min(lo, ay)
        hi = max(hi, ay)
    if abs(bx - x) <= delta:
        lo = min(lo, by)
        hi = max(hi, by)
    if abs(cx - x) <= delta:
        lo = min(lo, cy)
        hi = max(hi, cy)
    if lo > hi:
        return 0, -1
    j0 = max(int(math.ceil(lo - delta - 0.5)) - 1, 0)
    j1 = min(int(math.floor(hi + delta - 0.5)) + 1, ny - 1)
    return j0, j1


@jit
def crossing_rows(verts, faces, f, piece, rows, signed, nx, ny, nz, delta,
                  rec_col, rec_d, rec_s, rec_lo, rec_hi, start, write):
    """Crossing records of triangle f on ``rows`` column rows (work item
    ``piece``), counted, and written from index ``start`` when ``write``.

    A record of column ``i * ny + j`` holds the crossing depth d and sign s
    (+1 for a face whose normal points to -z; 0 for a flag-only record: a
    triangle cancelled out of ``S - K``, or a column that passes near the
    triangle without being covered) and the z range ``[lo, hi]`` where a voxel
    centre may lie within ``delta`` of the triangle (empty when lo > hi).  A
    record is kept when it changes the count of a voxel of the column (d
    below the top centre) or flags one."""
    a = faces[f, 0]
    b = faces[f, 1]
    c = faces[f, 2]
    ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
    bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
    cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
    ux = bx - ax
    uy = by - ay
    uz = bz - az
    vx = cx - ax
    vy = cy - ay
    vz = cz - az
    na = uy * vz - uz * vy
    nb = uz * vx - ux * vz
    nc = ux * vy - uy * vx
    scale_xy = abs(ux * vy) + abs(uy * vx)
    flat = abs(nc) <= FLAT * scale_xy
    nlen = math.sqrt(na * na + nb * nb + nc * nc)
    zmin = min(az, min(bz, cz))
    zmax = max(az, max(bz, cz))
    s = 0
    if signed != 0 and nc != 0.0:
        s = -1 if nc > 0.0 else 1
    i0, i1 = pixel_row_span(ax, bx, cx, nx)
    r0 = i0 + piece * rows
    r1 = min(i1, r0 + rows - 1)
    n = 0
    for i in range(r0, r1 + 1):
        j0, j1 = near_row_pixels(ax, ay, bx, by, cx, cy, i, ny, delta)
        for j in range(j0, j1 + 1):
            xa = i + 0.5
            xb = j + 0.5
            cov = covers(ax, ay, bx, by, cx, cy, xa, xb)
            if not cov:
                dd = min(_segment_dist2(xa, xb, ax, ay, bx, by),
                         min(_segment_dist2(xa, xb, bx, by, cx, cy),
                             _segment_dist2(xa, xb, cx, cy, ax, ay)))
                if dd > delta * delta:
                    continue
            if flat or nc == 0.0:
                d = 0.5 * (zmin + zmax)
                tol = 0.5 * (zmax - zmin) + delta
            else:
                d = plane_depth(ax, ay, az, bx, by, bz, cx, cy, cz, xa, xb)
                anc = abs(nc)
                lean = (abs(na * (xa - ax)) + abs(nb * (xb - ay))) / anc
                tol = delta * (nlen + abs(na) + abs(nb)) / anc \
                    + ROUNDING * (abs(az) + abs(bz) + abs(cz) + 1.0 + lean * (1.0 + scale_xy / anc))
            lo = max(d - tol, zmin - delta)
            hi = min(d + tol, zmax + delta)
            k0 = max(int(math.ceil(lo - 0.5)), 0)
            k1 = min(int(math.floor(hi - 0.5)), nz - 1)
            counts = cov and s != 0 and d < nz - 0.5
            if not (counts or k0 <= k1):
                continue
            if write:
                r = start + n
                rec_col[r] = i * ny + j
                rec_d[r] = d
                rec_s[r] = s if counts else 0
                rec_lo[r] = lo
                rec_hi[r] = hi
            n += 1
    return n


# ------------------------------------------------------------ the tree walk

@jit
def far_field(nodes, i, yx, yy, yz):
    """The second-order expansion of node i at the query point, y = centre -
    query: (1/4 pi) [m.y / r^3 + (tr M r^2 - 3 y.M.y) / r^5 + (15 T(y,y,y) -
    3 r^2 (2 u.y + v.y)) / (2 r^7)], the Taylor series of the dipole kernel
    ``y / |y|^3`` about the centre dotted with the area moments."""
    r2 = yx * yx + yy * yy + yz * yz
    r = math.sqrt(r2)
    inv3 = 1.0 / (r2 * r)
    t1 = nodes[i, N_M1] * yx + nodes[i, N_M1 + 1] * yy + nodes[i, N_M1 + 2] * yz
    m = N_M2
    my0 = nodes[i, m] * yx + nodes[i, m + 1] * yy + nodes[i, m + 2] * yz
    my1 = nodes[i, m + 3] * yx + nodes[i, m + 4] * yy + nodes[i, m + 5] * yz
    my2 = nodes[i, m + 6] * yx + nodes[i, m + 7] * yy + nodes[i, m + 8] * yz
    ymy = yx * my0 + yy * my1 + yz * my2
    tr = nodes[i, m] + nodes[i, m + 4] + nodes[i, m + 8]
    t2 = (tr * r2 - 3.0 * ymy) / r2
    tyyy = 0.0
    for k in range(3):
        t = N_M3 + 6 * k
        q = (nodes[i, t] * yx * yx + nodes[i, t + 1] * yy * yy + nodes[i, t + 2] * yz * yz
             + 2.0 * (nodes[i, t + 3] * yx * yy + nodes[i, t + 4] * yx * yz
                      + nodes[i, t + 5] * yy * yz))
        if k == 0:
            tyyy += yx * q
        elif k == 1:
            tyyy += yy * q
        else:
            tyyy += yz * q
    uy_ = nodes[i, N_U] * yx + nodes[i, N_U + 1] * yy + nodes[i, N_U + 2] * yz
    vy_ = nodes[i, N_V] * yx + nodes[i, N_V + 1] * yy + nodes[i, N_V + 2] * yz
    t3 = (15.0 * tyyy - 3.0 * r2 * (2.0 * uy_ + vy_)) / (2.0 * r2 * r2)
    return (t1 + t2 + t3) * inv3 / FOUR_PI


@jit
def far_error(nodes, i, x, y, z, dist):
    """The bound of node i's truncation error at the query point: ``mu3 /
    (pi D^5)``, D the larger of (distance to the centre - radius) and the
    distance to the box, both lower bounds of the distance to any point of
    a segment from the centre to a point of the node's triangles."""
    gx = max(max(nodes[i, N_LO] - x, x - nodes[i, N_HI]), 0.0)
    gy = max(max(nodes[i, N_LO + 1] - y, y - nodes[i, N_HI + 1]), 0.0)
    gz = max(max(nodes[i, N_LO + 2] - z, z - nodes[i, N_HI + 2]), 0.0)
    d = max(dist - nodes[i, N_R], math.sqrt(gx * gx + gy * gy + gz * gz))
    d2 = d * d
    return nodes[i, N_MU3] / (math.pi * d2 * d2 * d)


@jit
def tree_winding(nodes, links, tris, x, y, z, beta):
    """Winding number of the tree's triangles at (x, y, z) and the bound of
    its truncation error: a stackless depth-first walk (a far node adds its
    expansion and skips its subtree, a near leaf adds its exact solid
    angles, a near inner node descends to its first child, the next row)."""
    s = 0.0
    err = 0.0
    b2 = beta * beta
    i = 0
    n = nodes.shape[0]
    while i < n:
        yx = nodes[i, N_P] - x
        yy = nodes[i, N_P + 1] - y
        yz = nodes[i, N_P + 2] - z
        d2 = yx * yx + yy * yy + yz * yz
        r = nodes[i, N_R]
        if d2 > b2 * r * r:
            s += far_field(nodes, i, yx, yy, yz)
            err += far_error(nodes, i, x, y, z, math.sqrt(d2))
            i = links[i, L_SKIP]
        elif links[i, L_COUNT] <= LEAF_SIZE:
            t0 = links[i, L_START]
            acc = 0.0
            for t in range(t0, t0 + links[i, L_COUNT]):
                acc += solid_angle(tris[t, 0] - x, tris[t, 1] - y, tris[t, 2] - z,
                                   tris[t, 3] - x, tris[t, 4] - y, tris[t, 5] - z,
                                   tris[t, 6] - x, tris[t, 7] - y, tris[t, 8] - z)
            s += acc / FOUR_PI
            i = links[i, L_SKIP]
        else:
            i += 1
    return s, err


@jit
def tree_bound(nodes, links, tris, x, y, z0, z1, budget):
    """An upper bound of ``|w|`` of the tree's triangles at every point of
    the segment ``(x, y, z0) - (x, y, z1)``, or a value above ``budget`` as
    soon as the bound exceeds it.  A node whose box is at distance D >
    ``BOUND_GAP`` radii adds ``area / (4 pi D^2)`` (no triangle is nearer);
    a near leaf adds each triangle's bound by its own box, and 1/2 (the
    largest ``|solid angle| / 4 pi`` of a triangle) for one touching the
    segment."""
    b = 0.0
    i = 0
    n = nodes.shape[0]
    while i < n:
        gx = max(max(nodes[i, N_LO] - x, x - nodes[i, N_HI]), 0.0)
        gy = max(max(nodes[i, N_LO + 1] - y, y - nodes[i, N_HI + 1]), 0.0)
        gz = max(max(nodes[i, N_LO + 2] - z1, z0 - nodes[i, N_HI + 2]), 0.0)
        d2 = gx * gx + gy * gy + gz * gz
        r = nodes[i, N_R]
        if d2 > BOUND_GAP * BOUND_GAP * r * r and d2 > 0.0:
            b += nodes[i, N_AREA] / (FOUR_PI * d2)
            i = links[i, L_SKIP]
        elif links[i, L_COUNT] <= LEAF_SIZE:
            t0 = links[i, L_START]
            for t in range(t0, t0 + links[i, L_COUNT]):
                lx = min(tris[t, 0], min(tris[t, 3], tris[t, 6]))
                hx = max(tris[t, 0], max(tris[t, 3], tris[t, 6]))
                ly = min(tris[t, 1], min(tris[t, 4], tris[t, 7]))
                hy = max(tris[t, 1], max(tris[t, 4], tris[t, 7]))
                lz = min(tris[t, 2], min(tris[t, 5], tris[t, 8]))
                hz = max(tris[t, 2], max(tris[t, 5], tris[t, 8]))
                ex = max(max(lx - x, x - hx), 0.0)
                ey = max(max(ly - y, y - hy), 0.0)
                ez = max(max(lz - z1, z0 - hz), 0.0)
                e2 = ex * ex + ey * ey + ez * ez
                ux = tris[t, 3] - tris[t, 0]
                uy = tris[t, 4] - tris[t, 1]
                uz = tris[t, 5] - tris[t, 2]
                vx = tris[t, 6] - tris[t, 0]
                vy = tris[t, 7] - tris[t, 1]
                vz = tris[t, 8] - tris[t, 2]
                area = 0.5 * math.sqrt((uy * vz - uz * vy) ** 2 + (uz * vx - ux * vz) ** 2
                                       + (ux * vy - uy * vx) ** 2)
                if e2 > 0.0:
                    b += min(area / (FOUR_PI * e2), 0.5)
                else:
                    b += 0.5
            i = links[i, L_SKIP]
        else:
            i += 1
        if b > budget:
            return b
    return b


# ------------------------------------------------------------ per word

@jit
def _voxel_decision(nodes, links, tris, x, y, z, count, beta, beta_max, threshold, margin):
    """``(1 inside, 0 outside or -1 undecided, beta)``: ``|count + w_K| >=
    threshold`` at the voxel centre, certified by the bound walk or by the
    expansion walks from ``beta`` up to ``beta_max`` (x 1.5 a time), and the
    beta that decided it."""
    gap = abs(abs(count) - threshold) - margin
    if gap > 0.0 and tree_bound(nodes, links, tris, x, y, z, z, gap) < gap:
        return (1 if abs(count) >= threshold else 0), beta
    bt = beta
    while bt <= beta_max:
        wk, err = tree_winding(nodes, links, tris, x, y, z, bt)
        total = abs(count + wk)
        if abs(total - threshold) > err + margin:
            return (1 if total >= threshold else 0), bt
        bt *= 1.5
    return -1, beta


@jit
def winding_word_fast(words, amb, i, j, w, col, nz, col_start, rec_d, rec_s, rec_lo, rec_hi,
                      nodes, links, tris, beta, threshold, margin):
    """Word w of column (i, j): the voxels decided inside (``|C + w_K| >=
    threshold``, certified) into ``words``, the voxels left to the exact sum
    (near the surface, or undecided by the bounds) into ``amb``.  One bound
    walk along the word's segment of the column decides every voxel whose
    count is far enough from the threshold; the others are walked one by
    one."""
    r0 = col_start[col]
    r1 = col_start[col + 1]
    nb = min(32, nz - 32 * w)
    x = i + 0.5
    y = j + 0.5
    out = 0
    left = 0
    gap = math.inf
    for b in range(nb):
        z = 32 * w + b + 0.5
        count = 0
        near = False
        for r in range(r0, r1):
            if rec_d[r] < z:
                count += rec_s[r]
            if rec_lo[r] <= z and z <= rec_hi[r]:
                near = True
        if near:
            left |= 1 << b
        elif abs(count) >= threshold:
            out |= 1 << b
        gap = min(gap, abs(abs(count) - threshold) - margin)
    if nodes.shape[0] == 0 or (gap > 0.0 and tree_bound(
            nodes, links, tris, x, y, 32 * w + 0.5, 32 * w + nb - 0.5, gap) < gap):
        words[i, j, w] = out
        amb[i, j, w] = left
        return
    out = 0
    # a voxel that needed a larger beta starts its neighbours up the column there
    # (the decisions are certified whatever beta decides them)
    bt = beta
    beta_max = beta * 1.5 ** RETRIES * 1.000001
    for b in range(nb):
        if (left >> b) & 1:
            continue
        z = 32 * w + b + 0.5
        count = 0
        for r in range(r0, r1):
            if rec_d[r] < z:
                count += rec_s[r]
        k, bt = _voxel_decision(nodes, links, tris, x, y, z, count, bt, beta_max, threshold,
                                margin)
        if k > 0:
            out |= 1 << b
        elif k < 0:
            left |= 1 << b
    words[i, j, w] = out
    amb[i, j, w] = left
