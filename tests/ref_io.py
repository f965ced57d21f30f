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
