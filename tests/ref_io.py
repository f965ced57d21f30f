"""Slow, obviously-correct references for the formats and pictures tests:
plain loops over voxels in the orders the specifications state."""

import math

import numpy as np


def binvox_bytes(dense, translate=(0.0, 0.0, 0.0), scale=1.0, version=1):
    """A binvox file written voxel by voxel in the specification's order
    (x outermost, then z, then y fastest), runs of at most 255."""
    d = dense.shape[0]
    assert dense.shape == (d, d, d)
    stream = []
    for x in range(d):
        for z in range(d):
            for y in range(d):
                stream.append(int(dense[x, y, z]))
    body = bytearray()
    i = 0
    while i < len(stream):
        v, n = stream[i], 1
        while i + n < len(stream) and stream[i + n] == v and n < 255:
            n += 1
        body += bytes([v, n])
        i += n
    t = " ".join(repr(float(v)) for v in translate)
    return f"#binvox {version}\ndim {d} {d} {d}\ntranslate {t}\nscale {scale!r}\ndata\n".encode() + bytes(body)


def exposed_face_count(dense):
    """Number of voxel faces between a set voxel and an empty one or the
    outside, counted face by face."""
    p = np.pad(dense.astype(bool), 1)
    n = 0
    for axis in range(3):
        a = np.moveaxis(p, axis, 0)
        n += int(np.sum(a[1:] != a[:-1]))
    return n


def first_voxel_along(dense, origin, pitch, o, d):
    """(voxel, entry axis) of the first set voxel along the ray o + t d, by
    stepping through the voxels one at a time (Amanatides and Woo) in float64;
    (None, None) when the ray meets none."""
    shape = np.asarray(dense.shape)
    u = (np.asarray(o, float) - origin) / pitch
    dg = np.asarray(d, float) / pitch
    t0, t1 = 0.0, math.inf
    entry_axis = -1
    for a in range(3):
        if dg[a] == 0:
            if not 0 <= u[a] <= shape[a]:
                return None, None
            continue
        ta, tb = (0 - u[a]) / dg[a], (shape[a] - u[a]) / dg[a]
        lo = min(ta, tb)
        if lo > t0:
            t0, entry_axis = lo, a
        t1 = min(t1, max(ta, tb))
    if t0 > t1:
        return None, None
    p = u + t0 * dg
    v = np.clip(np.floor(p).astype(int), 0, shape - 1)
    for a in range(3):      # entering through a face: the voxel on the far side of it
        if a == entry_axis and dg[a] < 0:
            v[a] = shape[a] - 1
    step = np.sign(dg).astype(int)
    tmax = np.full(3, math.inf)
    tdelta = np.full(3, math.inf)
    for a in range(3):
        if dg[a] != 0:
            nxt = v[a] + (1 if dg[a] > 0 else 0)
            tmax[a] = (nxt - u[a]) / dg[a]
            tdelta[a] = 1.0 / abs(dg[a])
    axis = entry_axis
    while True:
        if dense[tuple(v)]:
            return tuple(int(c) for c in v), axis
        axis = int(np.argmin(tmax))
        v[axis] += step[axis]
        if not 0 <= v[axis] < shape[axis]:
            return None, None
        tmax[axis] += tdelta[axis]


# ------------------------------------------------------------ voxel surfaces

def exposed_faces(dense):
    """The set of exposed voxel faces ``(i, j, k, axis, sign)``: a set voxel
    whose neighbour on side ``sign`` of ``axis`` is empty or outside, looked
    up voxel by voxel."""
    out = set()
    shape = dense.shape
    for i, j, k in np.argwhere(dense):
        for axis in range(3):
            for sign in (-1, 1):
                n = [int(i), int(j), int(k)]
                n[axis] += sign
                if not (0 <= n[axis] < shape[axis]) or not dense[tuple(n)]:
                    out.add((int(i), int(j), int(k), axis, sign))
    return out


def _components(cells):
    """Number of face-adjacency components of a set of cells (integer tuples)."""
    cells, n = set(cells), 0
    while cells:
        n += 1
        todo = [cells.pop()]
        while todo:
            c = todo.pop()
            for a in range(len(c)):
                for s in (-1, 1):
                    d = c[:a] + (c[a] + s,) + c[a + 1:]
                    if d in cells:
                        cells.remove(d)
                        todo.append(d)
    return n


def surface_euler(dense):
    """Euler characteristic of the boundary of the 6-connected solid of
    ``dense``: twice that of the solid, counted on its cells (every set cube,
    every lattice face beside one, and every lattice edge and vertex once per
    face-connected group of the set cubes around it: voxels that share only
    an edge or a corner are apart there), one cell at a time."""
    p = np.pad(dense.astype(bool), 1)
    nx, ny, nz = dense.shape
    cubes = int(dense.sum())
    faces = 0
    for axis in range(3):
        q = np.moveaxis(p, axis, 0)
        faces += int(np.sum(q[1:] | q[:-1]))
    edges = 0
    for axis in range(3):
        q = np.moveaxis(p, axis, 0)
        for i in range(q.shape[0]):
            for j in range(q.shape[1] - 1):
                for k in range(q.shape[2] - 1):
                    edges += _components([(a, b) for a in (0, 1) for b in (0, 1)
                                          if q[i, j + a, k + b]])
    vertices = 0
    for i in range(nx + 1):
        for j in range(ny + 1):
            for k in range(nz + 1):
                vertices += _components([(a, b, c) for a in (0, 1) for b in (0, 1)
                                         for c in (0, 1) if p[i + a, j + b, k + c]])
    return 2 * (vertices - edges + faces - cubes)


def manifold_problems(faces):
    """What keeps a triangle list from being a closed, oriented 2-manifold,
    found triangle by triangle: an undirected edge not used by exactly two
    triangles, a directed edge used twice (inconsistent winding), a vertex
    whose triangles do not form ONE fan around it.  [] when there is none."""
    problems = []
    directed, undirected = {}, {}
    around = {}
    for t in faces:
        t = [int(x) for x in t]
        for a, b, c in ((t[0], t[1], t[2]), (t[1], t[2], t[0]), (t[2], t[0], t[1])):
            directed[(a, b)] = directed.get((a, b), 0) + 1
            key = (min(a, b), max(a, b))
            undirected[key] = undirected.get(key, 0) + 1
            around.setdefault(a, []).append((b, c))     # the link edge b -> c of vertex a
    problems += [f"edge {e} used by {n} triangles" for e, n in undirected.items() if n != 2]
    problems += [f"directed edge {e} used {n} times" for e, n in directed.items() if n != 1]
    for v, link in around.items():
        nxt = {}
        for b, c in link:
            if b in nxt:
                problems.append(f"vertex {v}: its link leaves {b} twice")
            nxt[b] = c
        start, x, steps = link[0][0], link[0][0], 0
        while steps <= len(link):
            x = nxt.get(x)
            steps += 1
            if x is None or x == start:
                break
        if x != start or steps != len(link):
            problems.append(f"vertex {v}: {len(link)} triangles, not one fan")
    return problems


def winding_numbers(vertices, faces, points):
    """Generalized winding number of a closed triangle mesh at ``points``
    (float64; 1 inside an outward-wound solid, 0 outside), summing each
    triangle's signed solid angle (van Oosterom and Strackee)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    out = np.empty(len(points))
    for n, p in enumerate(np.asarray(points, np.float64)):
        a, b, c = tri[:, 0] - p, tri[:, 1] - p, tri[:, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb)
        out[n] = np.sum(2.0 * np.arctan2(det, den)) / (4.0 * math.pi)
    return out
