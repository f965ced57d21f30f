"""CUDA drivers of the applications (solid fill, grid operators,
resampling, collision, distance fields): ``numba.cuda.jit`` kernels around the
per-item maths of ``_kernels/fill.py``, ``ops.py``, ``collide.py`` and
``distance.py`` (the CPU twins are in ``backends/cpu/apps.py``; same bodies,
same answers).

The same style as every CUDA module of hivox (``runtime.py``,
``compile.py``): grids' words are ``DeviceWords``; kernels are grid-stride
loops of ``BLOCK`` threads (``config.cuda_block``, tiny in the simulator
tests so that small inputs span several blocks), built by ``kernel_jit``
(no FMA contraction: floating point matches the CPU).  Imported only when a
CUDA grid is used.
"""

from __future__ import annotations

import numpy as np
from numba import cuda, int32, int64

from . import runtime as rt
from ..._config import config
from ..._kernels import collide as KC
from ..._kernels import distance as KD
from ..._kernels import fill as KF
from ..._kernels import ops as KO
from ..._kernels import winding as KW
from ..._kernels.atomics import atomic_or
from .compile import blocks, kernel_jit
from .words import DeviceWords

BLOCK = config.cuda_block
STACK_ENTRIES = 184          # collision DFS stack: 7 * (levels of a + levels of b) + 1
# local-array sizes must be plain constants for numba-cuda (KC.FIELDS = 8 values per pair)
STACK_WORDS = 184 * 8
KIDS_WORDS = 8 * 8
SCRATCH_BYTES = 1 << 30      # distance-transform line scratch per batch


assert STACK_WORDS == STACK_ENTRIES * KC.FIELDS and KIDS_WORDS == 8 * KC.FIELDS


def _index(device_or_words):
    if isinstance(device_or_words, str):
        return int(device_or_words.split(":")[1])
    return rt.words_index(device_or_words)


def _blocks(n):
    return min(blocks(n), 1 << 16)


def _wrap(arr, index):
    return DeviceWords(arr, index)


def _zeros(dev, shape, dtype=np.uint32):
    arr = rt.alloc(dev, shape, dtype)
    rt.memset0(dev, arr)
    return arr


# ------------------------------------------------------------------ fill

@kernel_jit
def _parity_flips(verts, faces, item_face, item_piece, rows, axis, words, above, na, nb, nc):
    for t in range(cuda.grid(1), item_face.shape[0], cuda.gridsize(1)):
        KF.parity_rows(verts, faces, item_face[t], item_piece[t], rows, axis, words, above,
                       na, nb, nc)


@kernel_jit
def _prefix_z(words, above, nz, odd):
    nx, ny = words.shape[0], words.shape[1]
    for c in range(cuda.grid(1), nx * ny, cuda.gridsize(1)):
        if KF.column_prefix_xor(words, c // ny, c % ny, nz, above):
            cuda.atomic.add(odd, 0, 1)


@kernel_jit
def _prefix_x(words):
    ny, nw = words.shape[1], words.shape[2]
    for c in range(cuda.grid(1), ny * nw, cuda.gridsize(1)):
        KF.prefix_x(words, c // nw, c % nw)


@kernel_jit
def _prefix_y(words):
    nx, nw = words.shape[0], words.shape[2]
    for c in range(cuda.grid(1), nx * nw, cuda.gridsize(1)):
        KF.prefix_y(words, c // nw, c % nw)


@kernel_jit
def _odd_lines(words, above, axis, nq, odd):
    n = above.shape[0] * nq
    for c in range(cuda.grid(1), n, cuda.gridsize(1)):
        if KF.odd_line(words, above, axis, c // nq, c % nq):
            cuda.atomic.add(odd, 0, 1)


def parity(verts, faces, shape, axis, device):
    from ..cpu import apps as cpu_apps
    index = _index(device)
    dev = rt.get_device(index)
    nx, ny, nz = shape
    na, nb, nc = ((ny, nz, nx), (nx, nz, ny), (nx, ny, nz))[axis]
    item_face, item_piece = cpu_apps.parity_items(verts, faces, axis, na) if faces.shape[0] else (
        np.zeros(0, np.int64), np.zeros(0, np.int64))
    with dev.gpu, dev.lock:
        words = _zeros(dev, (nx, ny, -(-nz // 32)))
        above = _zeros(dev, (na, nb, 1))
        odd = cuda.to_device(np.zeros(1, np.int64))
        if item_face.shape[0]:
            d_verts = cuda.to_device(np.ascontiguousarray(verts, np.float64))
            d_faces = cuda.to_device(np.ascontiguousarray(faces, np.int64))
            _parity_flips[_blocks(item_face.shape[0]), BLOCK](
                d_verts, d_faces, cuda.to_device(item_face), cuda.to_device(item_piece),
                cpu_apps.PARITY_ROWS, axis, words, above, na, nb, nc)
        if axis == 2:
            _prefix_z[_blocks(nx * ny), BLOCK](words, above, nz, odd)
        else:
            if axis == 0:
                _prefix_x[_blocks(ny * words.shape[2]), BLOCK](words)
            else:
                _prefix_y[_blocks(nx * words.shape[2]), BLOCK](words)
            _odd_lines[_blocks(na * nb), BLOCK](words, above, axis, nb, odd)
        n_odd = int(odd.copy_to_host()[0])
    return _wrap(words, index), n_odd


@kernel_jit
def _majority(a, b, c, out):
    for t in range(cuda.grid(1), a.shape[0], cuda.gridsize(1)):
        out[t] = KF.majority3(a[t], b[t], c[t])


def majority(a, b, c):
    index = _index(a)
    dev = rt.get_device(index)
    ra, rb, rc = rt.raw(a), rt.raw(b), rt.raw(c)
    with dev.gpu, dev.lock:
        out = rt.alloc(dev, ra.shape, np.uint32)
        _majority[_blocks(ra.size), BLOCK](ra.reshape(-1), rb.reshape(-1), rc.reshape(-1),
                                           out.reshape(-1))
    return _wrap(out, index)


@kernel_jit
def _winding(verts, faces, words, nz, threshold):
    ny, nw = words.shape[1], words.shape[2]
    for t in range(cuda.grid(1), words.shape[0] * ny * nw, cuda.gridsize(1)):
        w = t % nw
        c = t // nw
        KF.winding_word(verts, faces, words, c // ny, c % ny, w, nz, threshold)


def winding_exact(verts, faces, shape, device, threshold=0.5):
    """The exact O(voxels x triangles) sum at every centre (the reference
    of :func:`winding`)."""
    index = _index(device)
    dev = rt.get_device(index)
    nx, ny, nz = shape
    with dev.gpu, dev.lock:
        words = _zeros(dev, (nx, ny, -(-nz // 32)))
        if faces.shape[0]:
            _winding[_blocks(words.size), BLOCK](cuda.to_device(np.ascontiguousarray(verts)),
                                                 cuda.to_device(np.ascontiguousarray(faces)),
                                                 words, nz, threshold)
    return _wrap(words, index)


@kernel_jit
def _winding_fast(words, amb, c0, c1, nz, col_start, rec_d, rec_s, rec_lo, rec_hi, nodes, links,
                  tris, beta, threshold, margin):
    """One thread per word of the columns c0 .. c1-1 (the CPU's body)."""
    ny, nw = words.shape[1], words.shape[2]
    for t in range(cuda.grid(1), (c1 - c0) * nw, cuda.gridsize(1)):
        col = c0 + t // nw
        KW.winding_word_fast(words, amb, col // ny, col % ny, t % nw, col, nz, col_start, rec_d,
                             rec_s, rec_lo, rec_hi, nodes, links, tris, beta, threshold, margin)


@kernel_jit
def _winding_voxels(verts, faces, idx, words, threshold):
    for p in range(cuda.grid(1), idx.shape[0], cuda.gridsize(1)):
        i, j, k = idx[p, 0], idx[p, 1], idx[p, 2]
        if abs(KF.winding_number(verts, faces, i + 0.5, j + 0.5, k + 0.5)) >= threshold:
            atomic_or(words, i, j, k >> 5, 1 << (k & 31))


WINDING_CHUNKS = 8       # launches (progress reports) per fast fill


def _at_least_one_row(a, fill=0):
    """``a`` itself, or one row of ``fill`` when it is empty: kernels get no
    zero-size arrays (an empty tree is a single node with no area, far
    away, that adds 0 to every walk)."""
    if a.shape[0]:
        return np.ascontiguousarray(a)
    return np.full((1,) + a.shape[1:], fill, a.dtype)


def winding(verts, faces, shape, device, threshold=0.5, beta=2.0, progress=None):
    """The fast fill of ``backends/cpu/apps.py``'s ``winding`` (same host
    preparation, the same per-word body on the GPU, the same exact sum for
    the voxels the bounds leave): the same words."""
    from ..cpu.winding import winding_setup
    from ..cpu.words import indices
    index = _index(device)
    dev = rt.get_device(index)
    nx, ny, nz = shape
    ws = winding_setup(verts, faces, shape) if faces.shape[0] else None
    total = nx * ny
    with dev.gpu, dev.lock:
        words = _zeros(dev, (nx, ny, -(-nz // 32)))
        if ws is None:
            return _wrap(words, index)
        amb = _zeros(dev, (nx, ny, -(-nz // 32)))
        cr = ws.crossings
        nodes = ws.nodes
        if nodes.shape[0] == 0:
            nodes = np.zeros((1, KW.NODE_FIELDS))
            nodes[0, KW.N_P:KW.N_P + 3] = -1e30
        args = [cuda.to_device(np.ascontiguousarray(a)) for a in (
            cr.col_start, _at_least_one_row(cr.d, np.inf), _at_least_one_row(cr.s),
            _at_least_one_row(cr.lo, 1.0), _at_least_one_row(cr.hi, 0.0), nodes,
            _at_least_one_row(ws.links, 1), _at_least_one_row(ws.tris))]
        nw = words.shape[2]
        step = max(1, -(-total // WINDING_CHUNKS))
        for c0 in range(0, total, step):
            c1 = min(total, c0 + step)
            _winding_fast[_blocks((c1 - c0) * nw), BLOCK](words, amb, c0, c1, nz, *args,
                                                          float(beta), float(threshold),
                                                          ws.margin)
            if progress is not None:
                cuda.synchronize()
                progress(c1, total)
        left = indices(amb.copy_to_host())
        if left.shape[0]:
            _winding_voxels[_blocks(left.shape[0]), BLOCK](
                cuda.to_device(np.ascontiguousarray(verts)),
                cuda.to_device(np.ascontiguousarray(faces)), cuda.to_device(left), words,
                float(threshold))
    if progress is not None:
        progress(total, total, exact=int(left.shape[0]))
    return _wrap(words, index)


@kernel_jit
def _flood_sweep(outside, solid, nz, changed):
    nx, ny = outside.shape[0], outside.shape[1]
    for c in range(cuda.grid(1), nx * ny, cuda.gridsize(1)):
        if KF.flood_column(outside, solid, c // ny, c % ny, nz):
            changed[0] = 1


def exterior(solid_words, nz):
    index = _index(solid_words)
    dev = rt.get_device(index)
    solid = rt.raw(solid_words)
    sweeps = 0
    with dev.gpu, dev.lock:
        outside = _zeros(dev, solid.shape)
        changed = cuda.to_device(np.ones(1, np.int32))
        zero = np.zeros(1, np.int32)
        n = solid.shape[0] * solid.shape[1]
        while True:
            changed.copy_to_device(zero)
            _flood_sweep[_blocks(n), BLOCK](outside, solid, nz, changed)
            sweeps += 1
            if not changed.copy_to_host()[0]:
                break
    return _wrap(outside, index), sweeps


@kernel_jit
def _enclosed(solid, outside, nz, out):
    nw = solid.shape[2]
    for t in range(cuda.grid(1), solid.size, cuda.gridsize(1)):
        w = t % nw
        c = t // nw
        i = c // solid.shape[1]
        j = c % solid.shape[1]
        out[i, j, w] = (~(int(solid[i, j, w]) | int(outside[i, j, w]))) & KF.tail_mask(nz, w)


def enclosed(solid_words, outside_words, nz):
    index = _index(solid_words)
    dev = rt.get_device(index)
    solid, outside = rt.raw(solid_words), rt.raw(outside_words)
    with dev.gpu, dev.lock:
        out = rt.alloc(dev, solid.shape, np.uint32)
        _enclosed[_blocks(solid.size), BLOCK](solid, outside, nz, out)
    return _wrap(out, index)


# ------------------------------------------------------------------ ops

@kernel_jit
def _combine(op, a, b, out):
    for t in range(cuda.grid(1), a.shape[0], cuda.gridsize(1)):
        out[t] = KO.combine(op, a[t], b[t])


@kernel_jit
def _invert(a, nz, out):
    nw = a.shape[2]
    for t in range(cuda.grid(1), a.size, cuda.gridsize(1)):
        w = t % nw
        c = t // nw
        i = c // a.shape[1]
        j = c % a.shape[1]
        out[i, j, w] = (~int(a[i, j, w])) & KO.tail_mask(nz, w)


def combine(op, a, b):
    index = _index(a)
    dev = rt.get_device(index)
    ra, rb = rt.raw(a), rt.raw(b)
    with dev.gpu, dev.lock:
        out = rt.alloc(dev, ra.shape, np.uint32)
        if ra.size:
            _combine[_blocks(ra.size), BLOCK](op, ra.reshape(-1), rb.reshape(-1), out.reshape(-1))
    return _wrap(out, index)


def or_into(dst, src):
    index = _index(dst)
    dev = rt.get_device(index)
    rd, rs = rt.raw(dst), rt.raw(src)
    with dev.gpu, dev.lock:
        if rd.size:
            _combine[_blocks(rd.size), BLOCK](0, rd.reshape(-1), rs.reshape(-1), rd.reshape(-1))


def invert(a, nz):
    index = _index(a)
    dev = rt.get_device(index)
    ra = rt.raw(a)
    with dev.gpu, dev.lock:
        out = rt.alloc(dev, ra.shape, np.uint32)
        if ra.size:
            _invert[_blocks(ra.size), BLOCK](ra, nz, out)
    return _wrap(out, index)


def copy_words(words):
    return rt.copy(_index(words), words)


@kernel_jit
def _resample(src, snz, out, tnz, sx, ox, sy, oy, sz, oz, rule):
    snx, sny = src.shape[0], src.shape[1]
    ny, nw = out.shape[1], out.shape[2]
    for t in range(cuda.grid(1), out.size, cuda.gridsize(1)):
        w = t % nw
        c = t // nw
        i = c // ny
        j = c % ny
        out[i, j, w] = KO.resample_word(src, snx, sny, snz, i, j, w, tnz, sx, ox, sy, oy,
                                        sz, oz, rule)


def resample(src_words, src_shape, dst_shape, scale, offset, rule):
    index = _index(src_words)
    dev = rt.get_device(index)
    src = rt.raw(src_words)
    with dev.gpu, dev.lock:
        out = _zeros(dev, (dst_shape[0], dst_shape[1], -(-dst_shape[2] // 32)))
        _resample[_blocks(out.size), BLOCK](src, src_shape[2], out, dst_shape[2],
                                            float(scale[0]), float(offset[0]), float(scale[1]),
                                            float(offset[1]), float(scale[2]), float(offset[2]),
                                            rule)
    return _wrap(out, index)


# ------------------------------------------------------------ distance

@kernel_jit
def _edt_z(words, out, nz, hz, invert):
    nx, ny = words.shape[0], words.shape[1]
    for c in range(cuda.grid(1), nx * ny, cuda.gridsize(1)):
        KD.column_z(words, out, c // ny, c % ny, nz, hz, invert)


@kernel_jit
def _edt_lines(out, axis, start, count, nq, n, h, v, z, f):
    """Lines start..start+count-1 of pass y (axis 1: line (i, k)) or x
    (axis 0: line (j, k)); neighbouring threads take neighbouring k, so the
    grid reads and the scratch (line-minor layout) are coalesced."""
    for local in range(cuda.grid(1), count, cuda.gridsize(1)):
        g = start + local
        KD.envelope_line(out, axis, g // nq, g % nq, n, h, v, z, f, local, count)


@kernel_jit
def _finish(sq_out, sq_in, signed, max_distance):
    for t in range(cuda.grid(1), sq_out.shape[0], cuda.gridsize(1)):
        sq_out[t] = KD.finish(sq_out[t], sq_in[t], signed, max_distance)


@kernel_jit
def _quantize(d, step, out):
    for t in range(cuda.grid(1), d.shape[0], cuda.gridsize(1)):
        out[t] = KD.quantize(d[t], step)


def _envelope_pass(dev, out, axis, lines, nq, n, h):
    per_line = 16 * (n + 1)
    batch = max(1, min(lines, SCRATCH_BYTES // per_line))
    v = rt.alloc(dev, (n * batch,), np.int32, what="distance scratch")
    z = rt.alloc(dev, ((n + 1) * batch,), np.float64, what="distance scratch")
    f = rt.alloc(dev, (n * batch,), np.float32, what="distance scratch")
    for start in range(0, lines, batch):
        count = min(batch, lines - start)
        _edt_lines[_blocks(count), BLOCK](out, axis, start, count, nq, n, h, v, z, f)


def squared_edt(dev, words, shape, pitch, invert):
    nx, ny, nz = shape
    out = rt.alloc(dev, shape, np.float32, what="the distance field")
    _edt_z[_blocks(nx * ny), BLOCK](words, out, nz, float(pitch[2]), invert)
    _envelope_pass(dev, out, 1, nx * nz, nz, ny, float(pitch[1]))
    _envelope_pass(dev, out, 0, ny * nz, nz, nx, float(pitch[0]))
    return out


def distance_field(words, shape, pitch, signed, max_distance, step):
    index = _index(words)
    dev = rt.get_device(index)
    src = rt.raw(words)
    with dev.gpu, dev.lock:
        d = squared_edt(dev, src, shape, pitch, False)
        sq_in = squared_edt(dev, src, shape, pitch, True) if signed else d
        n = d.size
        _finish[_blocks(n), BLOCK](d.reshape(n), sq_in.reshape(n), signed, max_distance)
        if step is None:
            return d
        out = rt.alloc(dev, shape, np.uint8, what="the distance field")
        _quantize[_blocks(n), BLOCK](d.reshape(n), step, out.reshape(n))
        return out


# ------------------------------------------------------------ collision
#
# A query is: one parameter upload, one or two launches, one read of the
# (found, count) pair.  The octrees are read in place (``h.octree_flat``, see
# hivox.apps.collide._octree_arrays), and every buffer a query needs is cached per
# GPU, so the launches after the first are prepared ones (``runtime.launch``).

@kernel_jit
def _collide_same(a0, abuf, b0, bbuf, table, ls, items, found, count, want, contacts):
    stack = cuda.local.array(STACK_WORDS, int32)
    for item in range(cuda.grid(1), items, cuda.gridsize(1)):
        if not want and found[0] != 0:
            return
        I, J, K_ = KC.start_node(item, table, ls)
        n = KC.descend_same(a0, abuf, b0, bbuf, table, ls, I, J, K_, stack, 0, found, want,
                            contacts)
        if n:
            cuda.atomic.add(count, 0, n)


@kernel_jit
def _rigid_frontier(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t,
                    slack, la0, lb0, fa, fb, limit, state, found, count, want, acontacts,
                    bcontacts):
    """ONE block: breadth-first rounds from the pair of roots, in the block,
    until the frontier holds ``limit`` pairs (or is empty, or, for a yes/no
    query, a contact is found).  Writes (frontier size, 0 if it is in ``fa``
    else 1) to ``state``, and zeroes ``found`` / ``count`` first.  A round
    at most multiplies the frontier by 8, so buffers of 8 * limit pairs
    never overflow."""
    tid = cuda.threadIdx.x
    nth = cuda.blockDim.x
    kids = cuda.local.array(KIDS_WORDS, int32)
    sh = cuda.shared.array(3, int64)        # frontier size, next frontier size, go on
    if tid == 0:
        found[0] = 0
        count[0] = 0
        n = 0
        if (KC.node_set(a0, abuf, atable, la0, 0, 0, 0)
                and KC.node_set(b0, bbuf, btable, lb0, 0, 0, 0)):
            KC.put_pair(fa, 0, la0, 0, 0, 0, lb0, 0, 0, 0)
            n = 1
        sh[0] = n
        sh[1] = 0
        sh[2] = 1 if 0 < n < limit else 0
    cuda.syncthreads()
    rounds = 0
    while sh[2] != 0:
        n_src = sh[0]
        src = fa
        dst = fb
        if rounds & 1:
            src = fb
            dst = fa
        for s in range(tid, n_src, nth):
            r = KC.rigid_step(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin,
                              bpitch, R, t, slack, src, KC.FIELDS * s, kids, 0)
            if r == -2:
                found[0] = 1
                cuda.atomic.add(count, 0, 1)
                if want:
                    e = KC.FIELDS * s
                    KC.mark(acontacts, src[e + 1], src[e + 2], src[e + 3])
                    KC.mark(bcontacts, src[e + 5], src[e + 6], src[e + 7])
            elif r > 0:
                at = cuda.atomic.add(sh, 1, r)
                for q in range(KC.FIELDS * r):
                    dst[KC.FIELDS * at + q] = kids[q]
        cuda.syncthreads()
        rounds += 1
        if tid == 0:
            n = sh[1]
            sh[0] = n
            sh[1] = 0
            sh[2] = 1 if (0 < n < limit and (want or found[0] == 0)) else 0
        cuda.syncthreads()
    if tid == 0:
        state[0] = sh[0]
        state[1] = rounds & 1


@kernel_jit
def _collide_rigid(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t,
                   slack, fa, fb, state, found, count, want, acontacts, bcontacts):
    """Depth-first walks below each frontier pair of ``_rigid_frontier``
    (its size read from ``state`` on the GPU: no host round trip)."""
    stack = cuda.local.array(STACK_WORDS, int32)
    n_pairs = state[0]
    pairs = fa
    if state[1] != 0:
        pairs = fb
    for item in range(cuda.grid(1), n_pairs, cuda.gridsize(1)):
        if not want and found[0] != 0:
            return
        n = KC.descend_rigid(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch,
                             R, t, slack, pairs, item, stack, 0, found, want, acontacts,
                             bcontacts)
        if n:
            cuda.atomic.add(count, 0, n)


# the octree arrays of hivox.apps.collide._octree_arrays, for this backend

def words_array(words):
    arr = rt.raw(words)
    return arr.reshape(arr.size)


def table(host_table, words):
    """The level table on the GPU of ``words``."""
    with rt.get_device(_index(words)).gpu:
        return cuda.to_device(np.ascontiguousarray(host_table, np.int64))


def pack_levels(levels):
    """The words of ``levels`` back to back in a fresh 1-D device buffer."""
    index = _index(levels[0].words) if levels else 0
    dev = rt.get_device(index)
    sizes = [int(np.prod(g.words.shape)) for g in levels]
    with dev.gpu:
        buf = rt.alloc(dev, (max(sum(sizes), 1),), np.uint32, what="the packed octree")
        lo = 0
        for n, g in zip(sizes, levels):
            if n:
                buf[lo:lo + n].copy_to_device(rt.raw(g.words).reshape(n), stream=dev.stream)
            lo += n
    return buf




class _Query:
    """The per-GPU buffers of the collision queries (and fixed views of
    them, so that repeated queries reuse the same argument objects)."""

    def __init__(self, dev, frontier):
        self.params_host = np.zeros(24, np.float64)
        self.params = rt.alloc(dev, (24,), np.float64, what="the collision parameters")
        p = self.params
        self.aorigin, self.apitch, self.borigin, self.bpitch = p[0:3], p[3:6], p[6:9], p[9:12]
        self.R, self.t = p[12:21].reshape(3, 3), p[21:24]
        self.result = rt.alloc(dev, (2,), np.int64, what="the collision result")
        self.found, self.count = self.result[0:1], self.result[1:2]
        self.state = rt.alloc(dev, (2,), np.int64, what="the collision frontier size")
        cap = KC.FIELDS * 8 * max(int(frontier), 1)
        f = rt.alloc(dev, (2, cap), np.int32, what="the collision frontier")
        self.fa, self.fb = f[0], f[1]
        self.no_contacts = rt.alloc(dev, (1, 1, 1), np.uint32, what="a dummy")


_QUERIES: dict[tuple[int, int], _Query] = {}   # (GPU, frontier) -> its buffers


def _query(dev):
    key = (dev.index, config.collide_frontier)
    q = _QUERIES.get(key)
    if q is None:
        q = _QUERIES[key] = _Query(dev, config.collide_frontier)
    return q


def _check_stack(entries):
    if entries > STACK_ENTRIES:
        raise ValueError(f"the grids are too deep for the CUDA collision stack ({entries} > "
                         f"{STACK_ENTRIES} entries); use device='cpu'")


def collide_same(a, b, ls, items, want, words_shape):
    """a, b: (level-0 words, coarse levels, table) of two octrees of the
    same placement; one work item per node of level ``ls``."""
    (a0, abuf, tab), (b0, bbuf, _) = a, b
    index = _index(a0)
    dev = rt.get_device(index)
    _check_stack(7 * ls + 1)
    with dev.gpu, dev.lock:
        q = _query(dev)
        rt.memset0(dev, q.result)
        contacts = _zeros(dev, words_shape) if want else q.no_contacts
        rt.launch(dev, _collide_same, _blocks(items), BLOCK, a0, abuf, b0, bbuf, tab, ls, items,
                  q.found, q.count, want, contacts)
        found, pairs = (int(x) for x in q.result.copy_to_host())
    return bool(found), pairs, (_wrap(contacts, index) if want else None)


def collide_rigid(a, b, R, t, slack, want):
    """a, b: (level-0 words, coarse levels, table, origin, pitch, top
    level, words shape).  Breadth-first rounds in one block until the frontier holds
    ``config.collide_frontier`` pairs (``collide_frontier_yes_no`` for a
    yes/no query), then one
    depth-first walk per frontier pair: two launches, no host round trip
    between them."""
    a0, abuf, atable, aorigin, apitch, la0, ashape = a
    b0, bbuf, btable, borigin, bpitch, lb0, bshape = b
    index = _index(a0)
    dev = rt.get_device(index)
    _check_stack(7 * (la0 + lb0) + 1)
    limit = config.collide_frontier if want else min(config.collide_frontier,
                                                      config.collide_frontier_yes_no)
    with dev.gpu, dev.lock:
        q = _query(dev)
        h = q.params_host
        h[0:3], h[3:6], h[6:9], h[9:12] = aorigin, apitch, borigin, bpitch
        h[12:21], h[21:24] = np.asarray(R, np.float64).reshape(9), t
        q.params.copy_to_device(h, stream=dev.stream)
        acontacts = _zeros(dev, ashape) if want else q.no_contacts
        bcontacts = _zeros(dev, bshape) if want else q.no_contacts
        args = (a0, abuf, atable, q.aorigin, q.apitch, b0, bbuf, btable, q.borigin, q.bpitch,
                q.R, q.t, float(slack))
        rt.launch(dev, _rigid_frontier, 1, BLOCK, *args, int(la0), int(lb0), q.fa, q.fb,
                  int(limit), q.state, q.found, q.count, bool(want), acontacts, bcontacts)
        rt.launch(dev, _collide_rigid, dev.grid_blocks, BLOCK, *args, q.fa, q.fb, q.state,
                  q.found, q.count, bool(want), acontacts, bcontacts)
        found, pairs = (int(x) for x in q.result.copy_to_host())
    return (bool(found), pairs, _wrap(acontacts, index) if want else None,
            _wrap(bcontacts, index) if want else None)


__all__ = ["parity", "majority", "winding", "exterior", "enclosed", "combine", "invert",
           "or_into", "resample", "distance_field", "collide_same", "collide_rigid"]


def ptx_signatures(everything=False):
    """The winding-number fill's and the collision kernels for the PTX lint
    (``lint.py``): the collision's depth-first stacks are local arrays
    ("local"); the winding walk needs no stack."""
    from numba import types as T
    u1, i2, i1, f1 = T.uint32[::1], T.int64[:, ::1], T.int64[::1], T.float64[::1]
    u3, i32 = T.uint32[:, :, ::1], T.int32[::1]
    octree = (u1, u1, i2, f1, f1)              # level 0, levels 1+, table, origin, pitch
    rigid = octree + octree + (T.float64[:, ::1], f1, T.float64)
    f2, words3 = T.float64[:, ::1], T.uint32[:, :, ::1]
    return [
        ("winding_fast", _winding_fast,
         (words3, words3, T.int64, T.int64, T.int64, i1, f1, i1, f1, f1, f2, i2, f2, T.float64,
          T.float64, T.float64), None),
        ("winding_voxels", _winding_voxels, (f2, i2, i2, words3, T.float64), "atomics"),
        ("collide_same", _collide_same,
         (u1, u1, u1, u1, i2, T.int64, T.int64, i1, i1, T.boolean, u3), "local"),
        ("rigid_frontier", _rigid_frontier,
         rigid + (T.int64, T.int64, i32, i32, T.int64, i1, i1, i1, T.boolean, u3, u3), "local"),
        ("collide_rigid", _collide_rigid,
         rigid + (i32, i32, i1, i1, i1, T.boolean, u3, u3), "local"),
    ]
