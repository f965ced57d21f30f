"""CPU drivers of the applications (solid fill, resampling, collision,
distance fields): ``njit(parallel=True)`` loops around the per-item maths of
``_kernels/fill.py``, ``_kernels/collide.py`` and ``_kernels/distance.py``.
The CUDA twins are in ``backends/cuda/apps.py``; the public functions (which
validate and dispatch) in ``hivox/apps/``."""

import numba
import numpy as np
from numba import prange

from ..._config import config
from ..._jit import jit, pjit
from ..._kernels import fill as KF
from ..._kernels import ops as KO
from ..._kernels import distance as KD
from ..._kernels import collide as KC
from ..._kernels import winding as KW
from ..._kernels.atomics import atomic_or
from .voxelize import expand_items

PARITY_ROWS = 8      # pixel rows per parity work item


# ------------------------------------------------------------------ fill

@pjit
def _parity_counts(verts, faces, axis, na, counts):
    for f_ in prange(faces.shape[0]):
        f = np.int64(f_)
        counts[f] = KF.parity_item_count(verts, faces, f, axis, na, PARITY_ROWS)


def parity_items(verts, faces, axis, na):
    """(face, piece) of every parity work item along ``axis``."""
    counts = np.empty(faces.shape[0], np.int64)
    _parity_counts(verts, faces, axis, na, counts)
    return expand_items(counts)


@pjit
def _parity_flips(verts, faces, item_face, item_piece, axis, words, above, na, nb, nc):
    for t_ in prange(item_face.shape[0]):
        t = np.int64(t_)
        KF.parity_rows(verts, faces, item_face[t], item_piece[t], PARITY_ROWS, axis,
                       words, above, na, nb, nc)


@pjit
def _prefix_z(words, above, nz, odd):
    for i_ in prange(words.shape[0]):
        i = np.int64(i_)
        s = 0
        for j in range(words.shape[1]):
            s += KF.column_prefix_xor(words, i, j, nz, above)
        odd[i] = s


@pjit
def _prefix_xy(words, above, nz, odd, axis):
    """Parity along x (axis 0) or y (axis 1): prefix XOR of the pixel lines
    of each plane p (p = j along x, i along y), then ``odd[p]`` the number
    of them crossed an odd number of times."""
    n = words.shape[1] if axis == 0 else words.shape[0]
    for p_ in prange(n):
        p = np.int64(p_)
        for w in range(words.shape[2]):
            if axis == 0:
                KF.prefix_x(words, p, w)
            else:
                KF.prefix_y(words, p, w)
        s = 0
        for k in range(nz):
            s += KF.odd_line(words, above, axis, p, k)
        odd[p] = s


def parity(verts, faces, shape, axis, device="cpu"):
    """Words of the voxels whose centre is inside by parity along ``axis``,
    and the number of pixel lines crossed an odd number of times."""
    nx, ny, nz = shape
    na, nb, nc = ((ny, nz, nx), (nx, nz, ny), (nx, ny, nz))[axis]
    words = np.zeros((nx, ny, -(-nz // 32)), np.uint32)
    above = np.zeros((na, nb, 1), np.uint32)
    if faces.shape[0]:
        item_face, item_piece = parity_items(verts, faces, axis, na)
        _parity_flips(verts, faces, item_face, item_piece, axis, words, above, na, nb, nc)
    odd = np.zeros(na, np.int64)
    if axis == 2:
        _prefix_z(words, above, nz, odd)
    else:
        _prefix_xy(words, above, nz, odd, axis)
    return words, int(odd.sum())


@pjit
def _majority(a, b, c, out):
    for i_ in prange(a.shape[0]):
        i = np.int64(i_)
        for j in range(a.shape[1]):
            for w in range(a.shape[2]):
                out[i, j, w] = KF.majority3(a[i, j, w], b[i, j, w], c[i, j, w])


def majority(a, b, c):
    out = np.empty_like(a)
    _majority(a, b, c, out)
    return out


@pjit
def _winding(verts, faces, words, nz, threshold):
    nx, ny, nw = words.shape
    for col_ in prange(nx * ny):
        col = np.int64(col_)
        i = col // ny
        j = col % ny
        for w in range(nw):
            KF.winding_word(verts, faces, words, i, j, w, nz, threshold)


def winding_exact(verts, faces, shape, threshold=0.5):
    """Words of the voxels whose centre has ``|w| >= threshold``, by the
    exact O(voxels x triangles) sum at every centre: the reference of the
    fast path (:func:`winding`)."""
    nx, ny, nz = shape
    words = np.zeros((nx, ny, -(-nz // 32)), np.uint32)
    if faces.shape[0]:
        _winding(verts, faces, words, nz, threshold)
    return words


@pjit
def _winding_fast(words, amb, c0, c1, lanes, nz, col_start, rec_d, rec_s, rec_lo, rec_hi, nodes,
                  links, tris, beta, threshold, margin):
    """Columns c0 .. c1-1, interleaved over ``lanes`` (columns near the
    cap cost more than the others: interleaving spreads them)."""
    ny, nw = words.shape[1], words.shape[2]
    for lane_ in prange(lanes):
        lane = np.int64(lane_)
        for col in range(c0 + lane, c1, lanes):
            i = col // ny
            j = col % ny
            for w in range(nw):
                KW.winding_word_fast(words, amb, i, j, w, col, nz, col_start, rec_d, rec_s,
                                     rec_lo, rec_hi, nodes, links, tris, beta, threshold, margin)


@pjit
def _winding_voxels(verts, faces, idx, words, threshold):
    """The exact sum at the voxels ``idx`` (K, 3), set where ``|w| >= threshold``."""
    for p_ in prange(idx.shape[0]):
        p = np.int64(p_)
        i, j, k = idx[p, 0], idx[p, 1], idx[p, 2]
        if abs(KF.winding_number(verts, faces, i + 0.5, j + 0.5, k + 0.5)) >= threshold:
            atomic_or(words, i, j, k >> 5, 1 << (k & 31))


WINDING_CHUNKS = 64      # progress reports per fast fill


def winding(verts, faces, shape, device="cpu", threshold=0.5, beta=2.0, progress=None):
    """Words of the voxels whose centre has ``|w| >= threshold``: the exact
    kernel's decision at every voxel, by the crossing count, the cap's tree
    and certified bounds (``_kernels/winding.py``); the voxels the bounds do
    not decide are summed exactly.  ``progress(done, total)`` is called
    between chunks of columns (and once more with the voxels left to the
    exact sum: ``progress(total, total, exact=n)``)."""
    from .winding import winding_setup
    from .words import indices
    nx, ny, nz = shape
    words = np.zeros((nx, ny, -(-nz // 32)), np.uint32)
    if faces.shape[0] == 0:
        return words
    ws = winding_setup(verts, faces, shape)
    cr = ws.crossings
    amb = np.zeros_like(words)
    total = nx * ny
    step = max(1, -(-total // WINDING_CHUNKS))
    lanes = max(1, min(total, 8 * numba.get_num_threads()))
    for c0 in range(0, total, step):
        c1 = min(total, c0 + step)
        _winding_fast(words, amb, c0, c1, lanes, nz, cr.col_start, cr.d, cr.s, cr.lo, cr.hi,
                      ws.nodes, ws.links, ws.tris, float(beta), float(threshold), ws.margin)
        if progress is not None:
            progress(c1, total)
    left = indices(amb)
    if left.shape[0]:
        _winding_voxels(verts, faces, left, words, float(threshold))
    if progress is not None:
        progress(total, total, exact=int(left.shape[0]))
    return words


@pjit
def _flood_sweep(outside, solid, nz, changed):
    for i_ in prange(outside.shape[0]):
        i = np.int64(i_)
        c = 0
        for j in range(outside.shape[1]):
            c |= KF.flood_column(outside, solid, i, j, nz)
        changed[i] = c


def exterior(solid_words, nz):
    """Words of the free voxels 6-connected to the outside of the grid
    through free (unset) voxels: in-place sweeps until nothing changes."""
    outside = np.zeros_like(solid_words)
    changed = np.ones(solid_words.shape[0], np.int64)
    sweeps = 0
    while changed.any():
        _flood_sweep(outside, solid_words, nz, changed)
        sweeps += 1
    return outside, sweeps


@pjit
def _enclosed(solid, outside, nz, out):
    for i_ in prange(solid.shape[0]):
        i = np.int64(i_)
        for j in range(solid.shape[1]):
            for w in range(solid.shape[2]):
                out[i, j, w] = (~(solid[i, j, w] | outside[i, j, w])) & KF.tail_mask(nz, w)


def enclosed(solid_words, outside, nz):
    """Words of the voxels neither solid nor outside."""
    out = np.empty_like(solid_words)
    _enclosed(solid_words, outside, nz, out)
    return out


def or_into(dst, src):
    np.bitwise_or(dst, src, out=dst)


# ------------------------------------------------------------------ ops

def combine(op, a, b):
    """Words of a op b (0 or, 1 and, 2 and-not, 3 xor)."""
    if op == 0:
        return a | b
    if op == 1:
        return a & b
    if op == 2:
        return a & ~b
    return a ^ b


def invert(a, nz):
    """Words of the complement, tail bits kept clear."""
    out = ~a
    r = nz % 32
    if r:
        out[:, :, -1] &= np.uint32((1 << r) - 1)
    return out


@pjit
def _resample(src, snz, out, tnz, sx, ox, sy, oy, sz, oz, rule):
    snx, sny, _ = src.shape
    nx, ny, nw = out.shape
    for col_ in prange(nx * ny):
        col = np.int64(col_)
        i = col // ny
        j = col % ny
        for w in range(nw):
            out[i, j, w] = KO.resample_word(src, snx, sny, snz, i, j, w, tnz,
                                            sx, ox, sy, oy, sz, oz, rule)


def resample(src, src_shape, dst_shape, scale, offset, rule):
    out = np.zeros((dst_shape[0], dst_shape[1], -(-dst_shape[2] // 32)), np.uint32)
    _resample(src, src_shape[2], out, dst_shape[2], scale[0], offset[0], scale[1], offset[1],
              scale[2], offset[2], rule)
    return out


# ------------------------------------------------------------ distance

@pjit
def _edt_z(words, out, nz, hz, invert):
    for i_ in prange(words.shape[0]):
        i = np.int64(i_)
        for j in range(words.shape[1]):
            KD.column_z(words, out, i, j, nz, hz, invert)


@pjit
def _edt_xy(out, h, axis):
    """Distance pass along x (axis 0) or y (axis 1), spacing ``h``: the lower
    envelope of each line of each plane p (p = j along x, i along y)."""
    nx, ny, nz = out.shape
    planes = ny if axis == 0 else nx
    n = nx if axis == 0 else ny
    for p_ in prange(planes):
        p = np.int64(p_)
        v = np.empty(n, np.int64)
        z = np.empty(n + 1, np.float64)
        f = np.empty(n, np.float64)
        for k in range(nz):
            KD.envelope_line(out, axis, p, k, n, h, v, z, f, 0, 1)


def squared_edt(words, shape, pitch, invert=False):
    """float32 (nx, ny, nz) squared world distances from each voxel centre to
    the nearest set (unset when ``invert``) voxel centre."""
    out = np.empty(shape, np.float32)
    _edt_z(words, out, shape[2], float(pitch[2]), invert)
    _edt_xy(out, float(pitch[1]), 1)
    _edt_xy(out, float(pitch[0]), 0)
    return out


@pjit
def _finish(sq_out, sq_in, signed, max_distance):
    nx, ny, nz = sq_out.shape
    for i_ in prange(nx):
        i = np.int64(i_)
        for j in range(ny):
            for k in range(nz):
                sq_out[i, j, k] = KD.finish(sq_out[i, j, k], sq_in[i, j, k], signed, max_distance)


@pjit
def _quantize(d, step, out):
    nx, ny, nz = d.shape
    for i_ in prange(nx):
        i = np.int64(i_)
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = KD.quantize(d[i, j, k], step)


def distance_field(words, shape, pitch, signed, max_distance, step):
    """The distance field (see hivox.apps.distance): float32, or uint8 codes when
    ``step`` is not None."""
    d = squared_edt(words, shape, pitch)
    sq_in = squared_edt(words, shape, pitch, invert=True) if signed else d
    _finish(d, sq_in, signed, max_distance)
    if step is None:
        return d
    out = np.empty(shape, np.uint8)
    _quantize(d, step, out)
    return out


# ------------------------------------------------------------ collision

@pjit
def _collide_same(a0, abuf, b0, bbuf, table, ls, items, lanes, stack_len, found, want, contacts,
                  counts):
    for lane_ in prange(lanes):
        lane = np.int64(lane_)
        stack = np.empty(stack_len, np.int64)
        n = 0
        for item in range(lane, items, lanes):
            if not want and found[0] != 0:
                break
            I, J, K = KC.start_node(item, table, ls)
            n += KC.descend_same(a0, abuf, b0, bbuf, table, ls, I, J, K, stack, 0, found, want,
                                 contacts)
        counts[lane] = n


@jit
def _rigid_bfs(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t, slack,
               src, n_src, dst, found, want, acontacts, bcontacts):
    """One breadth-first round of the transformed query (serial: the
    frontier is small); returns (pairs written to dst, contacts found)."""
    n = 0
    hits = 0
    for s in range(n_src):
        r = KC.rigid_step(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch,
                          R, t, slack, src, KC.FIELDS * s, dst, KC.FIELDS * n)
        if r == -2:
            hits += 1
            found[0] = 1
            if want:
                e = KC.FIELDS * s
                KC.mark(acontacts, src[e + 1], src[e + 2], src[e + 3])
                KC.mark(bcontacts, src[e + 5], src[e + 6], src[e + 7])
            else:
                return n, hits
        elif r > 0:
            n += r
    return n, hits


@jit
def _collide_same_serial(a0, abuf, b0, bbuf, table, ls, items, stack, found, contacts):
    """The yes/no same-placement query on one thread (stops at the first
    contact; see _collide_rigid_serial)."""
    n = 0
    for item in range(items):
        I, J, K = KC.start_node(item, table, ls)
        n += KC.descend_same(a0, abuf, b0, bbuf, table, ls, I, J, K, stack, 0, found, False,
                             contacts)
        if found[0] != 0:
            break
    return n


@pjit
def _collide_rigid(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t,
                   slack, pairs, n_pairs, lanes, stack_len, found, want, acontacts, bcontacts,
                   counts):
    for lane_ in prange(lanes):
        lane = np.int64(lane_)
        stack = np.empty(stack_len, np.int64)
        n = 0
        for item in range(lane, n_pairs, lanes):
            if not want and found[0] != 0:
                break
            n += KC.descend_rigid(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin,
                                  bpitch, R, t, slack, pairs, item, stack, 0, found, want,
                                  acontacts, bcontacts)
        counts[lane] = n


@jit
def _collide_rigid_serial(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch,
                          R, t, slack, pairs, n_pairs, stack, found, want, acontacts, bcontacts):
    """The yes/no query's depth-first walks on one thread: the first contact
    ends it, and no thread team is woken for a query that is often over in
    microseconds."""
    n = 0
    for item in range(n_pairs):
        n += KC.descend_rigid(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin,
                              bpitch, R, t, slack, pairs, item, stack, 0, found, want,
                              acontacts, bcontacts)
        if found[0] != 0 and not want:
            break
    return n


# the octree arrays of hivox.apps.collide._octree_arrays, for this backend

def words_array(words):
    return words.reshape(-1)


def table(host_table, words):
    return host_table


def pack_levels(levels):
    """The words of ``levels`` back to back in a fresh 1-D buffer."""
    if not levels:
        return np.zeros(0, np.uint32)
    return np.concatenate([g.words.reshape(-1) for g in levels])


def _lanes(items):
    return max(1, min(items, 8 * numba.get_num_threads()))


def collide_same(a, b, ls, items, want, words_shape):
    """a, b: (level-0 words, coarse levels, table) of two octrees of the
    same placement; one work item per node of level ``ls``."""
    (a0, abuf, tab), (b0, bbuf, _) = a, b
    lanes = _lanes(items)
    found = np.zeros(1, np.int32)
    contacts = np.zeros(words_shape if want else (1, 1, 1), np.uint32)
    counts = np.zeros(lanes, np.int64)
    stack_len = 8 * (8 * (ls + 1) + 1)
    if not want:
        n = _collide_same_serial(a0, abuf, b0, bbuf, tab, ls, items,
                                 np.empty(stack_len, np.int64), found, contacts)
        return bool(found[0]), int(n), None
    _collide_same(a0, abuf, b0, bbuf, tab, ls, items, lanes, stack_len, found, want, contacts,
                  counts)
    return bool(found[0]), int(counts.sum()), contacts


def collide_rigid(a, b, R, t, slack, want):
    """a, b: (level-0 words, coarse levels, table, origin, pitch, top
    level, words shape).  Breadth-first rounds from the pair of roots until
    the frontier has enough pairs for the threads, then one depth-first
    work item per frontier pair."""
    a0, abuf, atable, aorigin, apitch, la0, ashape = a
    b0, bbuf, btable, borigin, bpitch, lb0, bshape = b
    found = np.zeros(1, np.int32)
    acontacts = np.zeros(ashape if want else (1, 1, 1), np.uint32)
    bcontacts = np.zeros(bshape if want else (1, 1, 1), np.uint32)
    args = (a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t, slack)
    # yes/no: few breadth-first rounds, then one serial depth-first walk (the
    # first contact ends it); contacts: enough pairs for every thread
    target = config.cpu_rigid_frontier or (8 if not want else 64 * numba.get_num_threads())
    frontier = np.array([la0, 0, 0, 0, lb0, 0, 0, 0], np.int64)
    n, pairs = 1, 0
    if not (KC.node_set(a0, abuf, atable, la0, 0, 0, 0)
            and KC.node_set(b0, bbuf, btable, lb0, 0, 0, 0)):
        n = 0                                            # an empty grid touches nothing
    while 0 < n < target and not (found[0] and not want):
        nxt = np.empty(KC.FIELDS * 8 * n, np.int64)
        n, hits = _rigid_bfs(*args, frontier, n, nxt, found, want, acontacts, bcontacts)
        pairs += hits
        frontier = nxt
    stack_len = KC.FIELDS * (7 * (la0 + lb0) + 2)
    if n and not want and not found[0]:
        pairs += _collide_rigid_serial(*args, frontier, n, np.empty(stack_len, np.int64), found,
                                       want, acontacts, bcontacts)
    elif n and want:
        lanes = _lanes(n)
        counts = np.zeros(lanes, np.int64)
        _collide_rigid(*args, frontier, n, lanes, stack_len, found, want, acontacts, bcontacts,
                       counts)
        pairs += int(counts.sum())
    return bool(found[0]), pairs, (acontacts if want else None), (bcontacts if want else None)


def copy_words(words):
    return words.copy()
