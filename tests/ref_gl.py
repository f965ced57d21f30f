"""Slow float64 NumPy oracles that adjudicate the GL backend's voxels.

Both backends decide in floating point, so on inputs built to touch voxel
boundaries exactly (lattice vertices, axis-aligned faces, segments through
lattice corners) they may round a tie differently.  These oracles give, for
each voxel, two verdicts computed with a margin ``delta``:

``must``
    Some primitive sets the voxel with room to spare (the voxel's box shrunk
    by ``delta`` still meets it; the pixel centre is ``delta`` inside the
    triangle and the depth ``delta`` inside the voxel).  Every correct
    backend sets it.
``may``
    Some primitive comes within ``delta`` of setting it.  A correct backend
    sets nothing else.

So a backend is correct on a voxel iff ``must <= set <= may``; a voxel where
two backends differ is a floating-point tie iff ``must`` is False and
``may`` is True there.
"""

import numpy as np

DELTA = 1e-7


# ---------------------------------------------------------------- boxes

def _tri_box_sat(tri, centres, half):
    """Closed triangles (T, 3, 3) vs closed boxes centred at ``centres``
    (V, 3) with half-size ``half``: (V, T) bool, by the 13 separating axes
    (box normals, triangle normal, 9 edge x box-edge cross products).  A zero
    axis (degenerate triangle) separates nothing, so segments and points
    are handled too."""
    v = tri[None, :, :, :] - centres[:, None, None, :]          # (V, T, 3, 3)
    hit = np.ones(v.shape[:2], bool)
    # box normals
    hit &= np.all(v.min(axis=2) <= half, axis=-1) & np.all(v.max(axis=2) >= -half, axis=-1)
    e = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], axis=1)  # (T, 3, 3)
    axes = [np.cross(e[:, 0], e[:, 1])]
    eye = np.eye(3)
    for i in range(3):
        for j in range(3):
            axes.append(np.cross(e[:, i], eye[j]))
    for a in axes:                                               # a: (T, 3)
        p = np.einsum("vtcd,td->vtc", v, a)                      # (V, T, 3)
        r = half * np.abs(a).sum(axis=-1)[None, :]
        hit &= (p.min(axis=-1) <= r) & (p.max(axis=-1) >= -r)
    return hit


def _chunks(voxels, tris, margin=1e-6):
    """(slice, candidate triangle indices) per chunk of voxels: the triangles
    whose bounding box comes within a voxel of the chunk's voxels (a
    necessary condition for every verdict here), in chunks small enough for
    (voxels x triangles) arrays."""
    lo = tris.min(axis=1)
    hi = tris.max(axis=1)
    step = max(1, min(4096, (1 << 22) // max(1, len(tris))))
    for s in range(0, len(voxels), step):
        vx = voxels[s:s + step]
        near = np.all((lo[None] <= vx[:, None] + 2 + margin) & (hi[None] >= vx[:, None] - 1 - margin), axis=-1)
        yield slice(s, s + step), np.flatnonzero(near.any(axis=0))


def conservative_verdicts(tris, voxels, delta=DELTA):
    """``(must, may)`` for the conservative method (and lines: pass the
    segments as triangles (a, b, b)): a voxel's closed box meets a closed
    triangle.  ``tris`` (T, 3, 3) in grid units, ``voxels`` (V, 3) ints."""
    tris = np.asarray(tris, np.float64)
    voxels = np.asarray(voxels, np.int64)
    must = np.zeros(len(voxels), bool)
    may = np.zeros(len(voxels), bool)
    for sl, cand in _chunks(voxels, tris):
        if cand.size == 0:
            continue
        c = voxels[sl] + 0.5
        t = tris[cand]
        must[sl] = _tri_box_sat(t, c, 0.5 - delta).any(axis=1)
        may[sl] = _tri_box_sat(t, c, 0.5 + delta).any(axis=1)
    return must, may


# ---------------------------------------------------------------- sampling

# (a, b, c) axes of the projections -z, -y, -x (raster.sampled_triangle)
PROJECTIONS = ((0, 1, 2), (0, 2, 1), (1, 2, 0))


def _texel_alpha(alpha, u, v):
    h, w = alpha.shape
    x = np.floor(u * w).astype(np.int64) % w
    y = np.floor((1.0 - v) * h).astype(np.int64) % h
    return alpha[y, x]


def _sampling_chunk(tris, vx, shape, projs, delta, uv, alpha, threshold, uv_delta):
    must = np.zeros(len(vx), bool)
    may = np.zeros(len(vx), bool)
    for (a, b, c) in projs:
        A, B, Cc = tris[:, 0], tris[:, 1], tris[:, 2]
        area = (B[:, a] - A[:, a]) * (Cc[:, b] - A[:, b]) - (B[:, b] - A[:, b]) * (Cc[:, a] - A[:, a])
        T = np.flatnonzero(area != 0.0)            # zero area: no fragment at all
        if T.size == 0:
            continue
        A, B, Cc, area = A[T], B[T], Cc[T], area[T]
        sgn = np.sign(area)[None, :]
        n = shape[c]
        pa = vx[:, a, None] + 0.5
        pb = vx[:, b, None] + 0.5
        k = vx[:, c, None]

        def edge(P, Q):
            e = ((Q[None, :, a] - P[None, :, a]) * (pb - P[None, :, b])
                 - (Q[None, :, b] - P[None, :, b]) * (pa - P[None, :, a])) * sgn
            ln = np.hypot(Q[:, a] - P[:, a], Q[:, b] - P[:, b])[None, :]
            return e, np.where(ln > 0, e / np.where(ln > 0, ln, 1.0), 0.0)

        e0, d0 = edge(A, B)
        e1, d1 = edge(B, Cc)
        e2, d2 = edge(Cc, A)
        dmin = np.minimum(d0, np.minimum(d1, d2))   # signed distance inside the triangle
        wa = e1 / np.abs(area)[None, :]
        wb = e2 / np.abs(area)[None, :]
        wc = e0 / np.abs(area)[None, :]
        d = wa * A[None, :, c] + wb * B[None, :, c] + wc * Cc[None, :, c]
        last = k == n - 1                           # floor(d) == k, and d == n counts as n - 1
        m_must = (dmin > delta) & (d > k + delta) & (d < np.where(last, n - delta, k + 1.0 - delta))
        m_may = (dmin >= -delta) & (d >= k - delta) & (d <= np.where(last, n + 0.0, k + 1.0) + delta)
        if alpha is not None:
            uvT = uv[T]
            u = wa * uvT[None, :, 0, 0] + wb * uvT[None, :, 1, 0] + wc * uvT[None, :, 2, 0]
            v = wa * uvT[None, :, 0, 1] + wb * uvT[None, :, 1, 1] + wc * uvT[None, :, 2, 1]
            kept = _texel_alpha(alpha, u, v) >= threshold
            h, w = alpha.shape
            fu, fv = u * w, (1.0 - v) * h
            near_edge = (np.abs(fu - np.round(fu)) < uv_delta * w) | (np.abs(fv - np.round(fv)) < uv_delta * h)
            m_must &= kept & ~near_edge
            m_may &= kept | near_edge
        must |= m_must.any(axis=1)
        may |= m_may.any(axis=1)
    return must, may


def sampling_verdicts(tris, voxels, shape, three_axes, delta=DELTA, uv=None, alpha=None,
                      threshold=0.5, uv_delta=1e-6):
    """``(must, may)`` for the sampling methods: some projection's fragment
    (pixel centre in the closed projected triangle, barycentric depth,
    floor with the max face closed, alpha test) lands in the voxel.

    ``tris`` (T, 3, 3) in grid units; ``uv`` (T, 3, 2) per corner and
    ``alpha`` (H, W) float for alpha-tested triangles; ``uv_delta`` the
    margin (in texels / texture size) of the alpha texel lookup."""
    tris = np.asarray(tris, np.float64)
    voxels = np.asarray(voxels, np.int64)
    must = np.zeros(len(voxels), bool)
    may = np.zeros(len(voxels), bool)
    projs = PROJECTIONS if three_axes else PROJECTIONS[:1]
    for sl, cand in _chunks(voxels, tris):
        if cand.size:
            must[sl], may[sl] = _sampling_chunk(tris[cand], voxels[sl], shape, projs, delta,
                                                None if uv is None else uv[cand], alpha,
                                                threshold, uv_delta)
    return must, may


# ---------------------------------------------------------------- reports

def all_voxels(shape):
    return np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1).reshape(-1, 3)


def check_full(dense, verdicts, label=""):
    """Every voxel of ``dense`` against the oracle: the wrong ones, printed.
    ``verdicts(voxels) -> (must, may)``."""
    vox = all_voxels(dense.shape)
    must, may = verdicts(vox)
    got = dense.reshape(-1)
    missing = vox[must & ~got]
    extra = vox[got & ~may]
    if len(missing) or len(extra):
        print(f"{label}: {len(missing)} voxels missing (must be set), {len(extra)} set that no "
              f"primitive reaches; e.g. missing {missing[:5].tolist()} extra {extra[:5].tolist()}")
    return missing, extra


def compare(cpu, gl, verdicts=None, label=""):
    """Differences between two dense grids, printed; with ``verdicts``, also
    the differences that are not ties (returned as (gl_wrong, cpu_wrong))."""
    cpu_only = np.argwhere(cpu & ~gl)
    gl_only = np.argwhere(gl & ~cpu)
    n = cpu.size
    agree = 1.0 - (len(cpu_only) + len(gl_only)) / n
    print(f"{label}: {int(cpu.sum())} cpu / {int(gl.sum())} gl voxels, {len(cpu_only)} cpu-only, "
          f"{len(gl_only)} gl-only, agreement {100 * agree:.5f}%"
          + (f"; cpu-only e.g. {cpu_only[:4].tolist()}" if len(cpu_only) else "")
          + (f"; gl-only e.g. {gl_only[:4].tolist()}" if len(gl_only) else ""))
    gl_wrong = np.zeros((0, 3), np.int64)
    cpu_wrong = np.zeros((0, 3), np.int64)
    if verdicts is not None and (len(cpu_only) or len(gl_only)):
        diff = np.concatenate([cpu_only, gl_only])
        must, may = verdicts(diff)
        is_cpu = np.arange(len(diff)) < len(cpu_only)
        gl_wrong = diff[(is_cpu & must) | (~is_cpu & ~may)]
        cpu_wrong = diff[(is_cpu & ~may) | (~is_cpu & must)]
        ties = len(diff) - len(gl_wrong) - len(cpu_wrong)
        print(f"{label}: of the differences, {ties} are floating-point ties, {len(gl_wrong)} GL errors "
              f"{gl_wrong[:5].tolist()}, {len(cpu_wrong)} CPU errors {cpu_wrong[:5].tolist()}")
    return agree, gl_wrong, cpu_wrong
