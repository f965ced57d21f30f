"""Slow float64 NumPy oracles for the applications (fill, collision, resample,
ambient occlusion).  Nothing here shares code with ``hivox._kernels``.

``parity_inside``
    Ray parity at voxel centres: for each column centre line (x, y), every
    triangle whose xy projection contains it (barycentric coordinates in
    float64, strict inequalities: use generic placements) is crossed at the
    plane's depth; a centre is inside when the number of crossings below it
    is odd.
``box_pairs``
    Every pair of set voxels (one of each grid, b's boxes moved by a rigid
    transform) whose closed boxes intersect, by the 15-axis separating-axis
    test evaluated densely in float64.
``winding_numbers``, ``mesh_distance``
    The generalized winding number at points (the triangles' solid angles by
    Van Oosterom and Strackee, summed in float64) and the Euclidean distance
    from points to the nearest triangle (closest point on each triangle).
``torus``, ``uv_sphere``
    Watertight outward-oriented meshes with vertices on the analytic surface,
    and ``chord_error`` the largest distance of the mesh from it (sampled).
"""

import itertools

import numpy as np


def centres(shape, origin, pitch):
    """(nx, ny, nz, 3) world centres of the voxels."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    return np.asarray(origin) + (idx + 0.5) * np.asarray(pitch)


def parity_inside(vertices, faces, shape, origin, pitch, axis=2):
    """Dense bool: voxel centres inside by ray parity along ``axis``."""
    origin = np.asarray(origin, np.float64)
    pitch = np.asarray(pitch, np.float64)
    a_ax, b_ax = [d for d in range(3) if d != axis]
    u = (np.asarray(vertices, np.float64) - origin) / pitch
    na, nb, nc = shape[a_ax], shape[b_ax], shape[axis]
    count = np.zeros((na, nb, nc), np.int64)
    cc = np.arange(nc) + 0.5
    tri = u[np.asarray(faces)]
    for t in tri:
        pa, pb, pc = t[:, a_ax], t[:, b_ax], t[:, axis]
        i0 = max(int(np.floor(pa.min() - 0.5)), 0)
        i1 = min(int(np.ceil(pa.max() - 0.5)), na - 1)
        j0 = max(int(np.floor(pb.min() - 0.5)), 0)
        j1 = min(int(np.ceil(pb.max() - 0.5)), nb - 1)
        if i0 > i1 or j0 > j1:
            continue
        area = (pa[1] - pa[0]) * (pb[2] - pb[0]) - (pa[2] - pa[0]) * (pb[1] - pb[0])
        if area == 0.0:
            continue
        I, J = np.meshgrid(np.arange(i0, i1 + 1) + 0.5, np.arange(j0, j1 + 1) + 0.5, indexing="ij")
        w0 = ((pa[1] - I) * (pb[2] - J) - (pa[2] - I) * (pb[1] - J)) / area
        w1 = ((pa[2] - I) * (pb[0] - J) - (pa[0] - I) * (pb[2] - J)) / area
        w2 = 1.0 - w0 - w1
        inside = (w0 > 0) & (w1 > 0) & (w2 > 0)
        d = w0 * pc[0] + w1 * pc[1] + w2 * pc[2]
        ii, jj = np.nonzero(inside)
        below = cc[None, :] > d[ii, jj][:, None]
        np.add.at(count, (ii + i0, jj + j0), below.astype(np.int64))
    out = count % 2 == 1
    return np.moveaxis(out, (0, 1, 2), (a_ax, b_ax, axis))


def majority_vote(vertices, faces, shape, origin, pitch):
    votes = sum(parity_inside(vertices, faces, shape, origin, pitch, axis).astype(int)
                for axis in range(3))
    return votes >= 2


def box_pairs(A, origin_a, pitch_a, B, origin_b, pitch_b, T):
    """(P, 2, 3) int64 index pairs of set voxels whose closed boxes intersect
    (b's box mapped by the rigid 4x4 ``T``)."""
    R = np.asarray(T, np.float64)[:3, :3]
    t = np.asarray(T, np.float64)[:3, 3]
    ia = np.argwhere(A)
    ib = np.argwhere(B)
    if len(ia) == 0 or len(ib) == 0:
        return np.zeros((0, 2, 3), np.int64)
    ca = np.asarray(origin_a) + (ia + 0.5) * pitch_a
    ha = 0.5 * np.asarray(pitch_a, np.float64)
    cb = (np.asarray(origin_b) + (ib + 0.5) * pitch_b) @ R.T + t
    hb = 0.5 * np.asarray(pitch_b, np.float64)
    ra = np.linalg.norm(ha)
    rb = np.linalg.norm(hb)
    axes_b = R.T  # rows: b's axes in a's frame
    out = []
    for s in range(0, len(ia), 256):
        d = cb[None, :, :] - ca[s:s + 256, None, :]          # (na, nb, 3)
        near = np.linalg.norm(d, axis=-1) <= ra + rb + 1e-12
        pa_, pb_ = np.nonzero(near)
        if len(pa_) == 0:
            continue
        dd = d[pa_, pb_]
        sep = np.zeros(len(dd), bool)
        axes = [np.eye(3)[k] for k in range(3)] + [axes_b[k] for k in range(3)]
        axes += [np.cross(np.eye(3)[i], axes_b[j]) for i in range(3) for j in range(3)]
        for ax in axes:
            n = np.linalg.norm(ax)
            if n < 1e-12:
                continue
            proj_a = np.sum(np.abs(ax) * ha)
            proj_b = np.sum(np.abs(axes_b @ ax) * hb)
            sep |= np.abs(dd @ ax) > proj_a + proj_b
        keep = ~sep
        out.append(np.stack([ia[s + pa_[keep]], ib[pb_[keep]]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 3), np.int64)


def rigid(seed, translation_scale=1.0):
    """A random proper rigid 4x4 transform."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = rng.normal(size=3) * translation_scale
    return T


# ----------------------------------------------------------- winding numbers

def winding_numbers(vertices, faces, points, chunk=512):
    """(P,) float64 generalized winding numbers of the triangles at the points."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.zeros(len(pts))
    for s in range(0, len(pts), chunk):
        p = pts[s:s + chunk, None, :]
        a, b, c = tri[None, :, 0] - p, tri[None, :, 1] - p, tri[None, :, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        det = np.einsum("ptk,ptk->pt", a, np.cross(b, c))
        dot = lambda x, y: np.einsum("ptk,ptk->pt", x, y)  # noqa: E731
        den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la
        out[s:s + chunk] = (2.0 * np.arctan2(det, den)).sum(axis=1) / (4.0 * np.pi)
    return out


def _segment_distance(p, a, b):
    ab = b - a
    t = np.einsum("ptk,ptk->pt", p - a, ab) / np.maximum(np.einsum("ptk,ptk->pt", ab, ab), 1e-300)
    t = np.clip(t, 0.0, 1.0)[..., None]
    return np.linalg.norm(p - (a + t * ab), axis=-1)


def mesh_distance(vertices, faces, points, chunk=256):
    """(P,) distance from each point to the nearest triangle (inf without any)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    out = np.full(len(pts), np.inf)
    if len(tri) == 0:
        return out
    A, B, C = tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]
    n = np.cross(B - A, C - A)
    nn = np.einsum("ptk,ptk->pt", n, n)
    for s in range(0, len(pts), chunk):
        p = np.broadcast_to(pts[s:s + chunk, None, :], (min(chunk, len(pts) - s), len(tri), 3))
        side = [np.einsum("ptk,ptk->pt", np.cross(Q - P, p - P), n) for P, Q in
                ((A, B), (B, C), (C, A))]
        inside = (side[0] >= 0) & (side[1] >= 0) & (side[2] >= 0) & (nn > 0)
        plane = np.abs(np.einsum("ptk,ptk->pt", p - A, n)) / np.sqrt(np.maximum(nn, 1e-300))
        edge = np.minimum(np.minimum(_segment_distance(p, A, B), _segment_distance(p, B, C)),
                          _segment_distance(p, C, A))
        out[s:s + chunk] = np.where(inside, plane, edge).min(axis=1)
    return out


# ----------------------------------------------------------- analytic shapes

def uv_sphere(radius=1.0, slices=24, stacks=16, centre=(0.0, 0.0, 0.0)):
    """A closed UV sphere mesh (the library's generator: a mesh, not maths under test)."""
    from hivox.scenes import uv_sphere as make
    return make(radius, slices, stacks, centre)


def torus(R=1.0, r=0.4, nu=48, nv=24):
    u = 2 * np.pi * np.arange(nu) / nu
    w = 2 * np.pi * np.arange(nv) / nv
    U, W = np.meshgrid(u, w, indexing="ij")
    v = np.stack([(R + r * np.cos(W)) * np.cos(U), (R + r * np.cos(W)) * np.sin(U),
                  r * np.sin(W)], -1).reshape(-1, 3)
    i = np.arange(nu)[:, None]
    j = np.arange(nv)[None, :]
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f.astype(np.int64)


def torus_sdf(p, R=1.0, r=0.4):
    q = np.hypot(p[..., 0], p[..., 1]) - R
    return np.hypot(q, p[..., 2]) - r


def sphere_sdf(p, radius=1.0, centre=(0.0, 0.0, 0.0)):
    return np.linalg.norm(p - np.asarray(centre), axis=-1) - radius


def chord_error(vertices, faces, sdf, samples=6):
    """Largest |sdf| over points sampled on every face (a bound on how far
    the mesh strays from the analytic surface), grown by 10%."""
    tri = vertices[faces]
    worst = 0.0
    for a, b in itertools.product(range(samples + 1), repeat=2):
        if a + b > samples:
            continue
        w0, w1 = a / samples, b / samples
        p = w0 * tri[:, 0] + w1 * tri[:, 1] + (1 - w0 - w1) * tri[:, 2]
        worst = max(worst, float(np.abs(sdf(p)).max()))
    return 1.1 * worst
