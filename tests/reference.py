"""Slow, obviously-correct NumPy oracles (float64, exact where it matters) for hivox's kernels.

Every function returns a DENSE bool ``(nx, ny, nz)`` array for a grid placed
by ``shape``, ``origin``, ``pitch`` (the convention of :mod:`hivox.grid`), and
takes WORLD coordinates, converted to grid units exactly as hivox does,
``u = (world - origin) / pitch``, so the oracle and the kernels start from
the same floats.  Nothing here shares code with ``hivox._kernels``.

``conservative``
    Per voxel, the 13-axis separating-axis test of the closed triangle against
    the closed box ``[i, i+1] x [j, j+1] x [k, k+1]`` grown by ``grow`` voxel
    on every side (``grow < 0`` shrinks it).  EXACT: float64 (axes from edges
    and a normal computed with fractions, then rounded) decides every voxel
    it can under a rigorous error bound, and the rest is decided in integer
    arithmetic (every float is m * 2^-E).  A zero axis never separates, which
    makes degenerate triangles (segments, points) come out right with the
    same 13 axes.  ``conservative_bounds``: boxes shrunk and grown by 1e-6
    voxel, the sets an implementation must lie between.
``sampled`` / ``sampled_bounds``
    The paper's fragment rule, projection by projection: every pixel centre
    tested against the closed projected triangle with the three edge
    functions, the depth by barycentric interpolation, the voxel
    ``floor(depth)`` (a depth exactly on the grid's max face belongs to the
    last voxel).  Edge-function signs and depth floors that float64 cannot
    decide (near zero, near an integer, far vertices) are recomputed exactly
    with fractions.  A projection of zero area produces nothing.  Optional
    alpha test (nearest texel, repeat wrap, v up, row 0 at the top).
    ``sampled_bounds(tol)``: the fragments certain, and possible, when
    rounding below ``tol`` voxel moves pixel centres across edges and depths
    across faces (a sliver's ill-conditioned plane: any of its depths).
``points``, ``segments``
    The floor rule with the closed max face; a segment as the degenerate
    triangle (a, b, b), whose 13 axes reduce to the segment/box test.
``mip_levels``, ``octree_levels``
    The two OR pyramids by OR-reducing the dense grid over 2x2 (xy) or 2x2x2
    blocks, odd sizes padded with zeros.
"""

import math
from fractions import Fraction

import numpy as np

TOLERANCE = 1e-6    # "within 1e-6 voxel of a voxel face"


def grid_units(points, origin, pitch):
    return (np.asarray(points, dtype=np.float64) - np.asarray(origin, np.float64)) / np.asarray(
        pitch, np.float64)


# ------------------------------------------------------------- conservative

def _exact_axes(tri):
    """The 13 separating axes of a triangle (3x3 grid-unit floats) vs a box:
    x, y, z, the normal, and e_i x unit_k; edges and normal exact, then rounded."""
    v = [[Fraction(float(c)) for c in p] for p in tri]
    e = [[v[(i + 1) % 3][k] - v[i][k] for k in range(3)] for i in range(3)]
    n = [e[0][1] * e[1][2] - e[0][2] * e[1][1],
         e[0][2] * e[1][0] - e[0][0] * e[1][2],
         e[0][0] * e[1][1] - e[0][1] * e[1][0]]
    axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [_to_float(c) for c in n]]
    for ei in e:
        ex, ey, ez = (float(c) for c in ei)
        axes += [[0.0, -ez, ey], [ez, 0.0, -ex], [-ey, ex, 0.0]]   # unit_k x e_i
    return np.array(axes)


class _ExactTriangle:
    """The separating-axis test in exact integer arithmetic: every float is
    m * 2^-E for a common E, so vertices, box centres, the 13 axes and the
    projections are Python ints (no rounding anywhere)."""

    def __init__(self, tri):
        ratios = [float(c).as_integer_ratio() for c in np.ravel(tri)]
        self.E = max(1, max(d.bit_length() - 1 for _, d in ratios))   # denominators are 2^k
        V = [n * (2 ** self.E // d) for n, d in ratios]
        self.V = [V[0:3], V[3:6], V[6:9]]
        e = [[self.V[(i + 1) % 3][k] - self.V[i][k] for k in range(3)] for i in range(3)]
        n = [e[0][1] * e[1][2] - e[0][2] * e[1][1],
             e[0][2] * e[1][0] - e[0][0] * e[1][2],
             e[0][0] * e[1][1] - e[0][1] * e[1][0]]
        self.axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1], n]
        for ex, ey, ez in e:
            self.axes += [[0, -ez, ey], [ez, 0, -ex], [-ey, ex, 0]]

    def hits(self, idx, h):
        """Closed box of voxel idx, half size h (a Fraction), meets the triangle."""
        half = 2 ** (self.E - 1)
        C = [(2 * int(i) + 1) * half for i in idx]
        hn, hd = h.numerator, h.denominator
        for a in self.axes:
            R = hn * (abs(a[0]) + abs(a[1]) + abs(a[2])) * 2 ** self.E
            p = [hd * sum(a[k] * (v[k] - C[k]) for k in range(3)) for v in self.V]
            if min(p) > R or max(p) < -R:
                return False
        return True


def _candidates(lo, hi, h, shape):
    """Voxel index ranges whose box [k + .5 - h, k + .5 + h] can meet [lo, hi]."""
    n = np.asarray(shape)
    lo = np.clip(lo, -4.0, n + 4.0)     # far geometry: no int overflow
    hi = np.clip(hi, -4.0, n + 4.0)
    k0 = np.maximum(np.ceil(lo - 0.5 - h).astype(np.int64) - 1, 0)
    k1 = np.minimum(np.floor(hi - 0.5 + h).astype(np.int64) + 1, n - 1)
    return k0, k1


def _box_grid(k0, k1):
    ii, jj, kk = np.meshgrid(*(np.arange(a, b + 1) for a, b in zip(k0, k1)), indexing="ij")
    return np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1)


def _sat_hits(tri, idx, h):
    """Which boxes (centres idx + 0.5, half size h) no axis separates from the
    closed triangle (closed sets: touching is not separated).  float64 with
    an error bound decides where it can; the rest is decided exactly."""
    axes = _exact_axes(tri)
    centres = idx + 0.5
    rel = tri[None, :, :] - centres[:, None, :]                       # (C, 3, 3)
    with np.errstate(all="ignore"):
        p = np.einsum("cvk,ak->cva", rel, axes)                       # (C, 3, 13)
        r = float(h) * np.abs(axes).sum(axis=1)
        # rounding of the axes (exact, then rounded) and of the dot products
        err = 1e-12 * np.einsum("ck,ak->ca", np.abs(rel).max(axis=1) + 1.0, np.abs(axes)) + 1e-300
        lo_gap, hi_gap = p.min(axis=1) - r, p.max(axis=1) + r         # (C, 13)
    sure_sep = ((lo_gap > err) | (hi_gap < -err)).any(axis=1)
    unsure = ((np.abs(lo_gap) <= err) | (np.abs(hi_gap) <= err) | ~np.isfinite(lo_gap)
              | ~np.isfinite(hi_gap)).any(axis=1)
    hit = ~sure_sep
    todo = np.flatnonzero(~sure_sep & unsure)
    if todo.size:
        exact = _ExactTriangle(tri)
        hf = Fraction(h)
        for q in todo:
            hit[q] = exact.hits(idx[q], hf)
    return hit


def conservative(verts, faces, shape, origin, pitch, grow=0.0):
    """Voxels whose closed box, grown by ``grow`` voxel, meets a closed
    triangle; exact (up to the world -> grid units conversion hivox makes too)."""
    u = grid_units(verts, origin, pitch)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    out = np.zeros(tuple(shape), np.bool_)
    h = Fraction(1, 2) + Fraction(grow)
    for f in faces:
        tri = u[f]
        k0, k1 = _candidates(tri.min(axis=0), tri.max(axis=0), float(h), shape)
        if np.any(k0 > k1):
            continue
        idx = _box_grid(k0, k1)
        sel = idx[_sat_hits(tri, idx, h)]
        out[sel[:, 0], sel[:, 1], sel[:, 2]] = True
    return out


def conservative_bounds(verts, faces, shape, origin, pitch, tol=TOLERANCE):
    """(shrunk, grown): the conservative reference with boxes shrunk and grown
    by ``tol`` voxel.  A correct implementation lies between the two."""
    return (conservative(verts, faces, shape, origin, pitch, -tol),
            conservative(verts, faces, shape, origin, pitch, +tol))


def segments(segs, shape, origin, pitch, grow=0.0):
    """Voxels whose closed box (grown by ``grow``) meets a closed segment: the
    triangle test of the degenerate triangle (a, b, b), whose 13 axes reduce
    to the segment's: the box normals and d x unit_k (its normal is zero)."""
    s = np.asarray(segs, dtype=np.float64).reshape(-1, 2, 3)
    verts = s[:, [0, 1, 1]].reshape(-1, 3)
    return conservative(verts, np.arange(len(verts)).reshape(-1, 3), shape, origin, pitch, grow)


# --------------------------------------------------------------- points

def floor_index(d, n):
    """Voxel index along an axis of n voxels (grid units d), -1 outside; the
    max face d == n belongs to the last voxel."""
    d = np.asarray(d, dtype=np.float64)
    bad = (d < 0) | (d > n) | ~np.isfinite(d)
    k = np.floor(np.where(bad, -1.0, d)).astype(np.int64)
    k = np.where(d == n, n - 1, k)
    return np.where(bad, -1, k)


def point_indices(pts, shape, origin, pitch):
    u = grid_units(np.asarray(pts, np.float64).reshape(-1, 3), origin, pitch)
    return np.stack([floor_index(u[:, a], shape[a]) for a in range(3)], axis=1)


def points(pts, shape, origin, pitch):
    out = np.zeros(tuple(shape), np.bool_)
    idx = point_indices(pts, shape, origin, pitch)
    idx = idx[(idx >= 0).all(axis=1)]
    out[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return out


# ------------------------------------------------------------- sampling

def _to_float(x):
    try:
        return float(x)
    except OverflowError:
        return math.inf if x > 0 else -math.inf


def _exact_edge(xa, ya, xb, yb, px, py):
    F = Fraction
    return (F(xb) - F(xa)) * (F(py) - F(ya)) - (F(yb) - F(ya)) * (F(px) - F(xa))


def _texel(alpha, u, v):
    h, w = alpha.shape
    x = np.floor(u * w).astype(np.int64) % w
    y = np.floor((1.0 - v) * h).astype(np.int64) % h
    return alpha[y, x]


PROJECTIONS = {"z": (0, 1, 2), "y": (0, 2, 1), "x": (1, 2, 0)}   # (pixel a, pixel b, depth)


def _projection(tri, proj):
    A, B, C = PROJECTIONS[proj]
    return [(float(tri[v, A]), float(tri[v, B]), float(tri[v, C])) for v in range(3)]


def fragments(tri, shape, proj, tol=0.0):
    """Fragments of one triangle (grid units, 3x3) in projection ``proj``.

    Returns ``(ia, ib, k_lo, k_hi, certain, w)``: pixel indices, the range
    of depth voxels (-1: outside the grid), whether the fragment is certain
    and the barycentric weights (n, 3).  With ``tol == 0`` the answer is
    exact (``k_lo == k_hi``, every fragment certain).  With ``tol > 0`` every
    pixel centre within ``tol`` voxel of an edge is only a possible fragment,
    and the depth voxel may be any of those the depth reaches within ``tol``
    of the pixel centre (and ``tol`` in depth): the answer of any
    implementation whose rounding stays below ``tol``."""
    with np.errstate(all="ignore"):
        return _fragments(tri, shape, proj, tol)


def _fragments(tri, shape, proj, tol):
    A, B, C = PROJECTIONS[proj]
    na, nb, nc = shape[A], shape[B], shape[C]
    (xa, ya, za), (xb, yb, zb), (xc, yc, zc) = _projection(tri, proj)
    none = np.zeros(0, np.int64)
    empty = (none, none, none, none, np.zeros(0, bool), np.zeros((0, 3)))
    F = Fraction
    area_x = (F(xb) - F(xa)) * (F(yc) - F(ya)) - (F(yb) - F(ya)) * (F(xc) - F(xa))
    if area_x == 0:
        return empty
    area = _to_float(area_x)
    # pixels whose centre can be in the triangle's projected bounding box
    ia0 = max(int(np.floor(min(xa, xb, xc) - tol)) - 1, 0)
    ia1 = min(int(np.floor(max(xa, xb, xc) + tol)) + 1, na - 1)
    ib0 = max(int(np.floor(min(ya, yb, yc) - tol)) - 1, 0)
    ib1 = min(int(np.floor(max(ya, yb, yc) + tol)) + 1, nb - 1)
    if ia0 > ia1 or ib0 > ib1:
        return empty
    ia, ib = np.meshgrid(np.arange(ia0, ia1 + 1), np.arange(ib0, ib1 + 1), indexing="ij")
    ia, ib = ia.ravel(), ib.ravel()
    px, py = ia + 0.5, ib + 0.5
    verts2 = [(xa, ya), (xb, yb), (xc, yc)]
    es, dist = [], []
    for (x0, y0), (x1, y1) in zip(verts2, verts2[1:] + verts2[:1]):
        e = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
        # float64 cannot decide the sign of a tiny edge function: do it exactly
        scale = (abs(x1 - x0) + abs(y1 - y0)) * (np.abs(px) + np.abs(py) + abs(x0) + abs(y0) + 1.0)
        unsure = np.abs(e) <= 1e-12 * scale
        for q in np.flatnonzero(unsure):
            ex = _exact_edge(x0, y0, x1, y1, float(px[q]), float(py[q]))
            e[q] = 0.0 if ex == 0 else (1.0 if ex > 0 else -1.0) * max(abs(_to_float(ex)), 1e-300)
        es.append(e)
        length = float(np.hypot(x1 - x0, y1 - y0))
        # signed distance to the edge's line, positive towards the inside
        dist.append(np.sign(area) * e / length if length > 0 else np.full(e.shape, np.inf))
    e0, e1, e2 = es
    margin = np.minimum(np.minimum(dist[0], dist[1]), dist[2])
    inside = ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
    wa, wb, wc = e1 / area, e2 / area, e0 / area
    depth = wa * za + wb * zb + wc * zc
    kc = floor_index(depth, nc)
    # depths float64 cannot floor with certainty: exact barycentric depth
    # (all of them for far vertices, where the float interpolation cancels)
    far = max(abs(c) for c in (xa, ya, za, xb, yb, zb, xc, yc, zc)) > 1e4
    near = (inside | (margin >= -tol)) & (
        (np.abs(depth - np.round(depth)) <= 1e-9 * (1.0 + np.abs(depth))) | ~np.isfinite(depth) | far)
    for q in np.flatnonzero(near):
        P, Q = float(px[q]), float(py[q])
        E0 = _exact_edge(xa, ya, xb, yb, P, Q)
        E1 = _exact_edge(xb, yb, xc, yc, P, Q)
        E2 = _exact_edge(xc, yc, xa, ya, P, Q)
        d = (E1 * F(za) + E2 * F(zb) + E0 * F(zc)) / area_x
        kc[q] = -1 if (d < 0 or d > nc) else min(math.floor(d), nc - 1)
        depth[q] = _to_float(d)
    w = np.stack([wa, wb, wc], axis=1)
    if tol == 0.0:
        return ia[inside], ib[inside], kc[inside], kc[inside], np.ones(int(inside.sum()), bool), w[inside]
    # depth gradient over the projection plane, from the exact normal
    n = _exact_axes(np.array([[xa, ya, za], [xb, yb, zb], [xc, yc, zc]]))[3]
    grad = float(np.hypot(n[0], n[1]) / abs(n[2])) if n[2] != 0 else math.inf
    zmin, zmax = min(za, zb, zc), max(za, zb, zc)
    slack = tol * (1.0 + grad)
    # an ill-conditioned plane (a sliver): float64 cannot interpolate its depth
    # to within tol, so any depth of the triangle is possible there
    t3 = np.array([[xa, ya, za], [xb, yb, zb], [xc, yc, zc]])
    kappa = np.linalg.norm(t3[1] - t3[0]) * np.linalg.norm(t3[2] - t3[0]) / abs(area)
    ill = kappa * 1e-13 > tol
    if ill:
        slack = math.inf
    d_lo = np.clip(np.minimum(depth, zmax) - slack, zmin, zmax)
    d_hi = np.clip(np.maximum(depth, zmin) + slack, zmin, zmax)
    k_lo, k_hi = floor_index(d_lo, nc), floor_index(d_hi, nc)
    one_voxel = (k_lo == k_hi) & (k_lo >= 0)
    # a depth range that leaves the grid on one side may still end inside it
    k_lo = np.where((k_lo < 0) & (k_hi >= 0), 0, k_lo)
    k_hi = np.where((k_hi < 0) & (k_lo >= 0), nc - 1, k_hi)
    both_out = (k_lo < 0) & (k_hi < 0) & (d_lo < 0) & (d_hi > nc)
    k_lo, k_hi = np.where(both_out, 0, k_lo), np.where(both_out, nc - 1, k_hi)
    possible = margin >= -tol
    certain = (margin > tol) & one_voxel & np.isfinite(depth) & (not ill)
    sel = possible | inside
    k_lo = np.where(inside & ~possible, kc, k_lo)[sel]
    k_hi = np.where(inside & ~possible, kc, k_hi)[sel]
    return ia[sel], ib[sel], k_lo, k_hi, certain[sel], w[sel]


def sampled_bounds(verts, faces, shape, origin, pitch, method="paper", tol=TOLERANCE, uv=None,
                   alpha=None, threshold=0.5):
    """(certain, possible) for the sampling methods: voxels every correct
    implementation sets, and voxels it may set, when rounding below ``tol``
    voxel may move pixel centres across edges and depths across faces.
    ``tol == 0`` gives the exact answer twice."""
    projs = ("z", "y", "x") if method == "paper" else ("z",)
    u = grid_units(verts, origin, pitch)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    certain = np.zeros(tuple(shape), np.bool_)
    possible = np.zeros(tuple(shape), np.bool_)
    for f_index, f in enumerate(faces):
        tri = u[f]
        for proj in projs:
            ia, ib, k_lo, k_hi, sure, w = fragments(tri, shape, proj, tol)
            keep = k_hi >= 0
            if alpha is not None:
                t = uv[f_index]
                tu = w[:, 0] * t[0, 0] + w[:, 1] * t[1, 0] + w[:, 2] * t[2, 0]
                tv = w[:, 0] * t[0, 1] + w[:, 1] * t[1, 1] + w[:, 2] * t[2, 1]
                keep &= _texel(alpha, tu, tv) >= threshold
            A, B, C = PROJECTIONS[proj]
            one = keep & (k_lo == k_hi)
            idx = np.zeros((len(ia), 3), np.int64)
            idx[:, A], idx[:, B], idx[:, C] = ia, ib, k_lo
            for mask, target in ((one, possible), (one & sure, certain)):
                target[idx[mask, 0], idx[mask, 1], idx[mask, 2]] = True
            for q in np.flatnonzero(keep & ~one):      # a range of possible depths
                for k in range(max(k_lo[q], 0), k_hi[q] + 1):
                    idx[q, C] = k
                    possible[tuple(idx[q])] = True
    return certain, possible


def sampled(verts, faces, shape, origin, pitch, method="paper", uv=None, alpha=None,
            threshold=0.5):
    """The paper's method (projections -z, -y, -x) or single-axis (-z only),
    exactly.  ``uv``: per-corner (F, 3, 2) texture coordinates; ``alpha``:
    (H, W) float alpha in [0, 1]; fragments with alpha < threshold are killed."""
    return sampled_bounds(verts, faces, shape, origin, pitch, method, 0.0, uv, alpha, threshold)[0]


# ------------------------------------------------------------- hierarchy

def _or_reduce(a, factors):
    pad = [(0, (-s) % f) for s, f in zip(a.shape, factors)]
    a = np.pad(a, pad)
    s = a.shape
    a = a.reshape(s[0] // factors[0], factors[0], s[1] // factors[1], factors[1],
                  s[2] // factors[2], factors[2])
    return a.any(axis=(1, 3, 5))


def mip_levels(dense):
    """levels[k]: (ceil(nx/2^k), ceil(ny/2^k), nz), columns OR-ed 2x2, to 1x1."""
    out = [dense]
    while out[-1].shape[0] > 1 or out[-1].shape[1] > 1:
        out.append(_or_reduce(out[-1], (2, 2, 1)))
    return out


def octree_levels(dense):
    """octree[k]: voxel = OR of its 2^k cube, down to 1x1x1, computed directly
    from the dense grid (not level by level)."""
    out = [dense]
    k = 1
    while max(out[-1].shape) > 1:
        out.append(_or_reduce(dense, (2 ** k,) * 3))
        k += 1
    return out


# ------------------------------------------------------------- helpers

def dense(grid):
    """``grid.to_dense()`` after checking the words invariants: layout
    (nx, ny, ceil(nz/32)) uint32 and no bit set past nz."""
    nx, ny, nz = grid.shape
    words = np.asarray(grid.words)
    assert words.dtype == np.uint32 and words.shape == (nx, ny, -(-nz // 32))
    if nz % 32:
        assert not np.any(words[:, :, -1] >> np.uint32(nz % 32)), "bits past nz are set"
    return grid.to_dense()


def unpack(words, nz):
    """Dense bool array from words, bit by bit (independent of BitGrid)."""
    words = np.asarray(words, dtype=np.uint64)
    nx, ny, nw = words.shape
    k = np.arange(nz)
    return ((words[:, :, k // 32] >> (k % 32).astype(np.uint64)) & 1).astype(bool)
