"""Slow, obviously-correct float64 oracles for the ray queries (grid units:
voxel (i, j, k) is the closed box [i, i+1] x [j, j+1] x [k, k+1]).

- ``box_hits``: brute force over every set voxel, a closed slab test of each
  ray against each voxel box (vectorized NumPy).  The definition of the
  answer.
- ``amanatides_woo``: the classic 3D DDA (Amanatides & Woo 1987) over the
  dense grid, one voxel at a time, open-cell stepping.  It agrees with
  ``box_hits`` on rays that touch no voxel edge or face tangentially; the
  tests check that, so each oracle vouches for the other.
- ``robust``: whether a ray's answer is stable when every box grows or
  shrinks by ``eps`` (rays that graze an edge or corner are not).
"""

import math

import numpy as np


def _slab_interval(o, d, lo, hi, t0, t1):
    """Per (ray, box) parameter interval inside the closed boxes [lo, hi]
    (broadcast arrays of shape (R, 1, 3) and (1, V, 3))."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (lo - o) / d
        tb = (hi - o) / d
    near = np.minimum(ta, tb)
    far = np.maximum(ta, tb)
    par = d == 0.0
    inside = (o >= lo) & (o <= hi)
    near = np.where(par, np.where(inside, -np.inf, np.inf), near)
    far = np.where(par, np.where(inside, np.inf, -np.inf), far)
    enter = np.maximum(near.max(axis=2), t0)
    leave = np.minimum(far.min(axis=2), t1)
    return enter, leave


def box_hits(dense, o, d, t1, eps=0.0, chunk=256):
    """First-hit parameter per ray (inf: none) and the (R, V) boolean matrix
    of which set voxels are met, for rays ``o + t d``, ``t`` in ``[0, t1]``;
    boxes grown by ``eps`` (shrunk when negative)."""
    vox = np.argwhere(dense).astype(np.float64)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    t1 = np.broadcast_to(np.asarray(t1, np.float64), (o.shape[0],))
    t = np.full(o.shape[0], np.inf)
    met = np.zeros((o.shape[0], vox.shape[0]), np.bool_)
    if vox.shape[0] == 0:
        return t, met
    lo = (vox - eps)[None]
    hi = (vox + 1.0 + eps)[None]
    for a in range(0, o.shape[0], chunk):
        b = min(a + chunk, o.shape[0])
        enter, leave = _slab_interval(o[a:b, None], d[a:b, None], lo, hi, 0.0, t1[a:b, None])
        ok = enter <= leave
        met[a:b] = ok
        tt = np.where(ok, enter, np.inf)
        t[a:b] = tt.min(axis=1)
    return t, met


def voxels_of(dense):
    return np.argwhere(dense).astype(np.int64)


def segment_occluded(dense, o, e, eps=0.0):
    t, _ = box_hits(dense, o, np.asarray(e, np.float64) - np.asarray(o, np.float64), 1.0, eps)
    return np.isfinite(t)


def robust(dense, o, d, t1, eps=1e-9):
    """Rays whose hit/miss and first voxel do not change when every box
    grows or shrinks by eps (the rays that graze no edge, corner or face)."""
    eg = _enter_all(dense, o, d, t1, eps)
    es = _enter_all(dense, o, d, t1, -eps)
    if eg.shape[1] == 0:
        return np.ones(len(o), np.bool_)
    hg = np.isfinite(eg.min(axis=1))
    hs = np.isfinite(es.min(axis=1))
    return (hg == hs) & (~hg | (np.argmin(eg, axis=1) == np.argmin(es, axis=1)))


def _enter_all(dense, o, d, t1, eps):
    """(R, V) entry parameter of each ray into each set voxel (inf: missed)."""
    vox = np.argwhere(dense).astype(np.float64)
    t1 = np.broadcast_to(np.asarray(t1, np.float64), (len(o),))
    enter, leave = _slab_interval(np.asarray(o, np.float64)[:, None],
                                  np.asarray(d, np.float64)[:, None],
                                  (vox - eps)[None], (vox + 1 + eps)[None], 0.0, t1[:, None])
    return np.where(enter <= leave, enter, np.inf)


def amanatides_woo(dense, o, d, t1):
    """(t, voxel) of the first set voxel along one ray by the classic
    one-voxel-at-a-time 3D DDA over the dense grid (open-cell stepping;
    exact for rays that touch no edge)."""
    shape = np.asarray(dense.shape)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    # clip to the grid box
    t_lo, t_hi = 0.0, float(t1)
    for a in range(3):
        if d[a] == 0.0:
            if o[a] < 0 or o[a] > shape[a]:
                return math.inf, (-1, -1, -1)
        else:
            ta, tb = (0 - o[a]) / d[a], (shape[a] - o[a]) / d[a]
            t_lo, t_hi = max(t_lo, min(ta, tb)), min(t_hi, max(ta, tb))
    if t_lo > t_hi:
        return math.inf, (-1, -1, -1)
    p = o + t_lo * np.where(d == 0.0, 0.0, d)
    cell = np.empty(3, np.int64)
    step = np.zeros(3, np.int64)
    t_next = np.full(3, math.inf)
    t_delta = np.full(3, math.inf)
    for a in range(3):
        c = int(math.floor(p[a]))
        # a start on a face: the cell the ray moves into
        if d[a] < 0.0 and c == p[a]:
            c -= 1
        c = min(max(c, 0), shape[a] - 1)
        cell[a] = c
        if d[a] > 0.0:
            step[a] = 1
            t_next[a] = (c + 1 - o[a]) / d[a]
            t_delta[a] = 1.0 / d[a]
        elif d[a] < 0.0:
            step[a] = -1
            t_next[a] = (c - o[a]) / d[a]
            t_delta[a] = -1.0 / d[a]
    t = t_lo
    while True:
        if dense[cell[0], cell[1], cell[2]]:
            return t, tuple(int(c) for c in cell)
        a = int(np.argmin(t_next))
        if t_next[a] > t_hi or not math.isfinite(t_next[a]):
            return math.inf, (-1, -1, -1)
        t = t_next[a]
        cell[a] += step[a]
        if cell[a] < 0 or cell[a] >= shape[a]:
            return math.inf, (-1, -1, -1)
        t_next[a] = (cell[a] + (1 if step[a] > 0 else 0) - o[a]) / d[a]


def pixel_hits(cam, width, height, verts, faces, uv=None, alpha=None, threshold=0.5):
    """Every pixel centre's ray against every triangle by brute force
    (float64 NumPy Moller-Trumbore, closed), for the camera array layout of
    hivox._kernels.vbuffer: ``(hit (H*W, F) bool, t (H*W, F), inf where no
    hit)``.  With per-corner ``uv`` (F, 3, 2) and a float32 ``alpha`` image,
    hits on texels below ``threshold`` (nearest texel, repeat wrap, v up)
    do not count."""
    c, r, u, f = cam[0:3], cam[3:6], cam[6:9], cam[9:12]
    px, py = np.meshgrid(np.arange(width), np.arange(height))
    a = (2.0 * (px + 0.5) / width - 1.0) * cam[12]
    b = (1.0 - 2.0 * (py + 0.5) / height) * cam[13]
    d = (f[None, None] + a[..., None] * r + b[..., None] * u).reshape(-1, 1, 3)
    v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    e1, e2 = (v1 - v0)[None], (v2 - v0)[None]
    p = np.cross(d, e2)
    det = np.sum(e1 * p, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = c[None, None] - v0[None]
        uu = np.sum(s * p, axis=-1) * inv
        q = np.cross(s, e1)
        vv = np.sum(d * q, axis=-1) * inv
        t = np.sum(e2 * q, axis=-1) * inv
    ok = (det != 0) & (uu >= 0) & (uu <= 1) & (vv >= 0) & (uu + vv <= 1) & (t > cam[14])
    if alpha is not None:
        ww = 1.0 - uu - vv
        tu = ww * uv[None, :, 0, 0] + uu * uv[None, :, 1, 0] + vv * uv[None, :, 2, 0]
        tv = ww * uv[None, :, 0, 1] + uu * uv[None, :, 1, 1] + vv * uv[None, :, 2, 1]
        h, w = alpha.shape
        with np.errstate(invalid="ignore"):
            x = np.where(ok, np.floor(tu * w), 0).astype(np.int64) % w
            y = np.where(ok, np.floor((1.0 - tv) * h), 0).astype(np.int64) % h
        ok &= ~(alpha[y, x] < np.float32(threshold))
    return ok, np.where(ok, t, np.inf)


def visibility_buffer(cam, width, height, verts, faces):
    """Nearest face and depth per pixel centre by brute force
    (``pixel_hits``): (face or -1, t)."""
    _, t = pixel_hits(cam, width, height, verts, faces)
    face = np.argmin(t, axis=1)
    depth = t[np.arange(t.shape[0]), face]
    face = np.where(np.isfinite(depth), face, -1)
    return face, depth


def adversarial_rays(dense, n, seed):
    """(o, d) of ``n`` segments ``o + t d``, t in [0, 1], built to hit the
    walk's special cases at set voxels: lying in a voxel face (grazing),
    along or across a voxel edge, through a voxel corner, parallel to an
    axis, and starting inside or on a set voxel.  Every coordinate is a
    quarter-integer and every direction component is 0, -0 or +-2^k, so all
    the quotients any walk or oracle forms are exact: the answers are
    defined without rounding (ties included) and must match exactly."""
    rng = np.random.default_rng(seed)
    vox = np.argwhere(dense).astype(np.float64)
    if vox.shape[0] == 0:
        vox = np.zeros((1, 3))
    comp = np.array([0.5, -0.5, 1.0, -1.0, 2.0, -2.0, 4.0, -4.0, 8.0, -8.0])
    o = np.zeros((n, 3))
    d = np.zeros((n, 3))
    for r in range(n):
        v = vox[rng.integers(len(vox))]
        kind = r % 5
        step = rng.choice(comp, 3)
        if kind == 0:       # in the plane of one of the voxel's faces
            a = rng.integers(3)
            p = v + rng.integers(-8, 13, 3) / 4.0
            p[a] = v[a] + rng.integers(2)
            step[a] = rng.choice([0.0, -0.0])
        elif kind == 1:     # on the line of one of its edges, along it or across
            a, b = rng.permutation(3)[:2]
            p = v + rng.integers(-8, 13, 3) / 4.0
            p[a] = v[a] + rng.integers(2)
            p[b] = v[b] + rng.integers(2)
            if rng.random() < 0.5:
                step[a] = step[b] = 0.0
            else:
                step[a] = 0.0
        elif kind == 2:     # through one of its corners
            c = v + rng.integers(0, 2, 3)
            p = c - rng.choice([0.25, 0.5, 1.0, 1.5]) * step
        elif kind == 3:     # parallel to an axis
            a = rng.integers(3)
            p = v + rng.integers(-8, 13, 3) / 4.0
            step[:] = 0.0
            step[a] = rng.choice([-1.0, 1.0]) * rng.choice([2.0, 4.0, 8.0, 16.0])
            p[a] -= step[a] / 2.0
        else:               # starting inside or on the voxel
            p = v + rng.integers(0, 5, 3) / 4.0
        o[r] = p
        d[r] = step
    return o, d


def check_first_hit(dense, o, d, t_max, t, vox):
    """``first_hit``'s answers are exact for rays whose quotients are exact:
    the first parameter at which the closed ray meets a set voxel's closed
    box, and a set voxel entered at that parameter (any one of those tied)."""
    t_ref, _ = box_hits(dense, o, d, t_max)
    np.testing.assert_array_equal(t, t_ref)
    miss = ~np.isfinite(t)
    assert np.all(vox[miss] == -1)
    for r in np.flatnonzero(~miss):
        i, j, k = vox[r]
        assert dense[i, j, k], r
        one = np.zeros_like(dense)
        one[i, j, k] = True
        tv, _ = box_hits(one, o[r:r + 1], d[r:r + 1], t_max[r:r + 1])
        assert tv[0] == t[r], r
