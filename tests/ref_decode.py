"""Trusted reference decoders for the hostile-input tests: what a file says,
read the slow, obvious way (the specifications' loops) or by the format's
own library (NumPy for .npy/.npz, pynrrd, tifffile, trimesh for PLY).

Each takes a path and returns a :class:`hivox.BitGrid`, or raises.  A file
too large to decode this way raises :class:`Unchecked` (no verdict).  They
run in the child of :mod:`hostile_worker`, under its memory limit.
"""

import struct

import numpy as np

from hivox import BitGrid

MAX_VOXELS = 1 << 22


class Unchecked(Exception):
    """The reference does not decode this file (too large for a slow loop)."""


def _small(shape):
    n = 1
    for s in shape:
        n *= int(s)
    if n > MAX_VOXELS:
        raise Unchecked(f"{shape} is too large for the reference")


def npz(path):
    with np.load(path, allow_pickle=False) as data:
        shape = tuple(int(s) for s in data["shape"])
        _small(shape)
        words = data["words"]
        if words.dtype.kind == "u" and words.dtype.itemsize == 4:
            words = words.astype(np.uint32)          # either byte order holds the same words
        return BitGrid(np.ascontiguousarray(words), shape, data["origin"], data["pitch"])


def npy(path):
    a = np.load(path, allow_pickle=False, mmap_mode="r")
    _small(a.shape)
    return BitGrid.from_dense(np.asarray(a) != 0)


def binvox(path):
    """Patrick Min's specification: header lines, then (value, count) pairs,
    voxel (x, y, z) number x*d*d + z*d + y."""
    with open(path, "rb") as fh:
        data = fh.read()
    fields, pos = {}, 0
    first = True
    while True:
        end = data.index(b"\n", pos)
        line = data[pos:end].decode("ascii").strip()
        pos = end + 1
        if first:
            assert line in ("#binvox 1", "#binvox 2"), line
            first = False
            continue
        if line == "data":
            break
        parts = line.split()
        fields[parts[0]] = parts[1:]
    d = int(fields["dim"][0])
    assert [int(v) for v in fields["dim"]] == [d, d, d]
    _small((d, d, d))
    translate = [float(v) for v in fields.get("translate", [0, 0, 0])]
    scale = float(fields.get("scale", [1])[0])
    stream = []
    body = data[pos:]
    assert len(body) % 2 == 0
    for i in range(0, len(body), 2):
        value, count = body[i], body[i + 1]
        assert count >= 1
        stream.extend([value != 0] * count)
    assert len(stream) == d ** 3
    dense = np.zeros((d, d, d), bool)
    for n, v in enumerate(stream):
        if v:
            x, z, y = n // (d * d), (n // d) % d, n % d
            dense[x, y, z] = True
    return BitGrid.from_dense(dense, origin=translate, pitch=scale / d)


def vox(path):
    """MagicaVoxel: chunks (id, n, m, content, children); models are SIZE +
    XYZI pairs; each shape node reached from node 0 places its model at the
    summed translations ``t``, local voxel v landing at v - floor(s/2) + t;
    without a scene graph, local voxel v lands at v."""
    with open(path, "rb") as fh:
        data = fh.read()
    assert data[:4] == b"VOX "

    def chunks(start, end):
        while start < end:
            cid = data[start:start + 4]
            n, m = struct.unpack_from("<ii", data, start + 4)
            assert n >= 0 and m >= 0 and start + 12 + n + m <= end
            yield cid, data[start + 12:start + 12 + n], start + 12 + n, start + 12 + n + m
            start += 12 + n + m

    (main,) = [c for c in chunks(8, len(data))][:1]
    assert main[0] == b"MAIN"
    sizes, models, nodes = [], [], {}

    def ints(buf, at, k):
        return list(struct.unpack_from(f"<{k}i", buf, at)), at + 4 * k

    def string(buf, at):
        (n,), at = ints(buf, at, 1)
        assert 0 <= n <= len(buf) - at
        return buf[at:at + n].decode("latin-1"), at + n

    def dictionary(buf, at):
        (n,), at = ints(buf, at, 1)
        out = {}
        for _ in range(n):
            k, at = string(buf, at)
            v, at = string(buf, at)
            out[k] = v
        return out, at

    for cid, content, _, _ in chunks(main[2], main[3]):
        if cid == b"SIZE":
            s, _ = ints(content, 0, 3)
            assert all(1 <= v <= 256 for v in s)
            sizes.append(s)
        elif cid == b"XYZI":
            (k,), _ = ints(content, 0, 1)
            assert 0 <= k and 4 + 4 * k <= len(content)
            xyz = [tuple(content[4 + 4 * i:7 + 4 * i]) for i in range(k)]
            s = sizes[len(models)]
            assert all(c < b for p in xyz for c, b in zip(p, s))
            models.append(xyz)
        elif cid in (b"nTRN", b"nGRP", b"nSHP"):
            (nid,), at = ints(content, 0, 1)
            _, at = dictionary(content, at)
            assert nid not in nodes
            if cid == b"nTRN":
                (child, _, _, frames), at = ints(content, at, 4)
                t = (0, 0, 0)
                if frames >= 1:
                    attrs, at = dictionary(content, at)
                    t = tuple(int(v) for v in attrs.get("_t", "0 0 0").split())
                    assert len(t) == 3 and int(attrs.get("_r", "4")) == 4
                nodes[nid] = ("T", child, t)
            elif cid == b"nGRP":
                (n,), at = ints(content, at, 1)
                kids, at = ints(content, at, n)
                nodes[nid] = ("G", kids, None)
            else:
                (n,), at = ints(content, at, 1)
                assert n >= 1
                (model,), at = ints(content, at, 1)
                nodes[nid] = ("S", model, None)
    assert sizes and len(sizes) == len(models)
    if nodes:
        placed, todo = [], [(0, (0, 0, 0), 0)]
        while todo:
            nid, t, depth = todo.pop()
            assert depth <= 64 and len(placed) <= 4096
            kind, ref, tt = nodes[nid]
            if kind == "T":
                todo.append((ref, tuple(a + b for a, b in zip(t, tt)), depth + 1))
            elif kind == "G":
                todo.extend((c, t, depth + 1) for c in reversed(ref))
            else:
                assert 0 <= ref < len(models)
                placed.append((ref, t))
        lows = [[t[a] - sizes[m][a] // 2 for a in range(3)] for m, t in placed]
    else:                   # no scene graph: each model's voxels at their own coordinates
        placed = [(m, (0, 0, 0)) for m in range(len(models))]
        lows = [[0, 0, 0] for _ in placed]
    assert placed
    lo = [min(low[a] for low in lows) for a in range(3)]
    hi = [max(low[a] + sizes[m][a] for low, (m, _) in zip(lows, placed)) for a in range(3)]
    shape = tuple(h - v for h, v in zip(hi, lo))
    _small(shape)
    dense = np.zeros(shape, bool)
    for low, (m, _) in zip(lows, placed):
        for p in models[m]:
            dense[tuple(p[a] + low[a] - lo[a] for a in range(3))] = True
    return BitGrid.from_dense(dense, origin=lo, pitch=1.0)


def ply(path):
    """trimesh reads the points; the hivox comments give the placement; a
    point belongs to voxel floor((p - origin) / pitch)."""
    import trimesh
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    comments = {}
    for line in head.split(b"end_header")[0].decode("ascii").splitlines():
        parts = line.split()
        if len(parts) > 2 and parts[:2] == ["comment", "hivox"]:
            comments[parts[2]] = parts[3:]
    shape = tuple(int(v) for v in comments["shape"])
    origin = np.array([float(v) for v in comments["origin"]])
    pitch = np.array([float(v) for v in comments["pitch"]])
    _small(shape)
    cloud = trimesh.load(path, file_type="ply", process=False)
    pts = np.asarray(cloud.vertices, np.float64).reshape(-1, 3)
    dense = np.zeros(shape, bool)
    for p in pts:
        v = np.floor((p - origin) / pitch).astype(np.int64)
        assert np.all(v >= 0) and np.all(v < shape), v
        dense[tuple(v)] = True
    return BitGrid.from_dense(dense, origin=origin, pitch=pitch)


def nrrd(path):
    import nrrd as pynrrd
    with open(path, "rb") as fh:
        raw = fh.read()
        fh.seek(0)
        header = pynrrd.read_header(fh)
    skip = int(header.get("line skip", header.get("lineskip", 0)))
    if skip > raw.count(b"\n") or "data file" in header or "datafile" in header:
        # pynrrd loops once per skipped line, and follows a data file anywhere
        raise Unchecked("pynrrd would not finish (or would read another file)")
    data, header = pynrrd.read(path)
    assert data.ndim == 3
    _small(data.shape)
    pitch = np.ones(3)
    if "space directions" in header:
        pitch = np.diag(np.asarray(header["space directions"], np.float64)).copy()
    elif "spacings" in header:
        pitch = np.asarray(header["spacings"], np.float64)
    centre = np.asarray(header.get("space origin", 0.5 * pitch), np.float64)
    return BitGrid.from_dense(np.asarray(data) != 0, origin=centre - 0.5 * pitch, pitch=pitch)


def _tif_loops(path):
    """Whether the chain of directories revisits one (tifffile then walks it
    for a very long time): the reference gives no verdict on such a file."""
    with open(path, "rb") as fh:
        data = fh.read()
    order = "<" if data[:2] == b"II" else ">"
    if len(data) < 8 or struct.unpack(order + "H", data[2:4])[0] != 42:
        return False
    seen, offset = set(), struct.unpack(order + "I", data[4:8])[0]
    while offset and offset + 2 <= len(data):
        if offset in seen:
            return True
        seen.add(offset)
        (n,) = struct.unpack(order + "H", data[offset:offset + 2])
        at = offset + 2 + 12 * n
        if at + 4 > len(data):
            return False
        (offset,) = struct.unpack(order + "I", data[at:at + 4])
    return False


def tif(path):
    import tifffile
    if _tif_loops(path):
        raise Unchecked("the TIFF directory chain loops")
    a = tifffile.imread(path)
    if a.ndim == 2:
        a = a[None]
    assert a.ndim == 3
    _small(a.shape)
    return BitGrid.from_dense(np.asarray(a).transpose(2, 1, 0) != 0)
