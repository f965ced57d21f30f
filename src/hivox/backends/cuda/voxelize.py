"""The CUDA triangle voxelizer: a block-cooperative pipeline over the shared
setup -> row -> unit steps of :mod:`hivox._kernels.raster`, and the GPU input
path of :func:`hivox.voxelize`.

Why this shape
--------------
A thread per triangle (the CPU's schedule) leaves a GPU idle: triangles of
one warp have different numbers of rows and columns, so most lanes wait for
the widest (the profile: 4.8 of 32 lanes active, 12 warps per SM at ~160
registers, compute and memory both under 50 %).  The time followed the
triangles, not the work.  Here a block of B threads works like one wide
SIMD machine on a chunk of triangles, in three levels, each spread evenly
over the block:

1. SETUP: a thread per triangle (TPB of them per chunk) loads it, drops it
   when every voxel of its box is set already (``box_already_set``, exact:
   bits are only ever set), and writes the constants of the pass's tests
   (``conservative_setup``, ``sampled_setup``, ``xproj_setup``) to shared
   memory, one column of ``K`` per triangle.  Its rows are counted.
2. ROWS: a block-wide prefix sum over the counts; thread t takes the t-th
   row of the chunk (a binary search over the sums finds its triangle) and
   runs the row step (``conservative_row``, ``sampled_row``, ``xproj_row``):
   the row's interval of units and the numbers its units need.
3. UNITS: a second prefix sum over the rows' unit counts; thread t takes the
   t-th unit (a column for the conservative method and the -x projection, a
   pixel for the -z and -y ones) and runs the unit step, which ORs its bits.

Every lane does the same work at every step, whatever the mix of tiny and
large triangles; neighbouring lanes take neighbouring units of one row (one
word each, coalesced).  The paper's method runs its three projections as
three passes over the same chunk: one load of each triangle, one setup per
projection, one launch.  A triangle whose rows x units exceed ``BIG`` would
keep one block busy while the others are done: it is cut into items of a few
rows, queued in global memory, and every block, once its own chunks are
done, takes items off the queue (compare-and-swap) and works through their
rows with all its threads.  So one launch (after the clear) voxelizes any
mesh, and a ground quad beside a knot is shared by the whole GPU.

Order
    Triangles are taken in ``config.cuda_spread`` phases, phase q holding the
    faces q, q + SPREAD, ...: tens of thousands run at once, so in the
    mesh's own order a dense mesh's triangles mostly find their neighbours'
    voxels not yet set; after a first phase that sketches the whole mesh,
    far more boxes are set already and skipped (the tree at 128^3, modelled
    as waves of 42,240 triangles: 534,000 of 607,608 triangles do their
    setup in mesh order, 199,000 with eight phases; measured, H100: 1.36-
    1.44x faster back to back with 16).  Only for meshes of many more
    triangles than run at once, into grids small next to the L2 cache
    (``spread_phases``): beyond, the boxes are too big to scan and the
    phases only scatter the words the running triangles touch.
Bit-exact results
    The steps are the CPU's own functions on the same doubles (``K`` holds
    them as they were computed), and bits are set with ``atomic_or``
    (``cuda.atomic.or_``): OR is commutative, so the words do not depend on
    the schedule.  NVVM's FMA contraction is off and LTO is off for every
    hivox kernel (``compile.py``), so the GPU rounds as the CPU does.
Queue
    Items are reserved with an atomic add on a per-call counter, written,
    then published by a ready flag; the block that takes an item clears its
    flag, so every flag is clear again when the call ends (the queue needs
    no clearing between calls).  Two counter slots are used by alternate
    calls, and each call's kernel resets the other slot, whose call has
    finished.  A queue that would overflow leaves the triangle in its chunk
    (its reserved slots are published empty).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import cuda, float64, int32

from ..._config import config
from ..._inputs import METHODS, alpha_inputs, as_faces, as_points, check_method
from ..._kernels import raster as R
from . import kernels as K
from .compile import SIMULATOR, blocks, kernel_jit
from .runtime import (BLOCK, get_device, grid_index, host_copy, import_gpu_array, launch,
                      memset0, raw, wait_for_producer)

MAX_FACES = 1 << 31          # face indices and queue entries are int32

# passes (the method's projections): the conservative test, or one sampled
# projection of the paper's method (-z, -y, -x)
CONS, PZ, PY, PX = 0, 1, 2, 3
PASSES = {0: (CONS,), 1: (PZ, PY, PX), 2: (PZ,), R.PROJECTION_Y: (PY,), R.PROJECTION_X: (PX,)}
# doubles of a triangle's constants per pass (the columns of K)
CONSTANTS = {CONS: 54, PZ: 29, PY: 29, PX: 64}


def block_size():
    """Threads per block of the pipeline (compile time): ``config.cuda_vox_block``,
    else ``config.cuda_block``."""
    return config.cuda_vox_block or config.cuda_block


def big_units():
    """Rows x units above which a triangle is cut into queued items (about
    1024 per thread: a queued item pays a serial setup and a claim, so only
    triangles far bigger than a chunk's usual work are worth queueing)."""
    return config.cuda_big_units or 1024 * block_size()


# ------------------------------------------------------------------ the kernel

_PIPELINES: dict[tuple[int, bool, int, int, int, bool, int], Any] = {}   # key -> compiled kernel


def pipeline(method, use_alpha):
    """The pipeline kernel of one method (code 0-4), with the alpha test
    and every size fixed at compile time (dead branches removed)."""
    B = block_size()
    BIG = big_units()
    QCAP = config.cuda_queue_items
    SKIP = config.cuda_skip_set_boxes
    cap = config.cuda_max_registers
    key = (int(method), bool(use_alpha), B, BIG, QCAP, SKIP, cap)
    if key in _PIPELINES:
        return _PIPELINES[key]
    B2 = 2 * B
    passes = PASSES[int(method)]
    NPASS = len(passes)
    P0 = passes[0]
    P1 = passes[1] if NPASS > 1 else P0
    P2 = passes[2] if NPASS > 2 else P0
    NC = max(CONSTANTS[p] for p in passes)
    USE_ALPHA = bool(use_alpha)
    jit = kernel_jit(max_registers=cap) if cap else kernel_jit

    # ---- shared-memory helpers (constant indices: no local memory)
    @cuda.jit(device=True, inline=True)
    def st15(Kc, o, t, v):
        Kc[o, t] = v[0]
        Kc[o + 1, t] = v[1]
        Kc[o + 2, t] = v[2]
        Kc[o + 3, t] = v[3]
        Kc[o + 4, t] = v[4]
        Kc[o + 5, t] = v[5]
        Kc[o + 6, t] = v[6]
        Kc[o + 7, t] = v[7]
        Kc[o + 8, t] = v[8]
        Kc[o + 9, t] = v[9]
        Kc[o + 10, t] = v[10]
        Kc[o + 11, t] = v[11]
        Kc[o + 12, t] = v[12]
        Kc[o + 13, t] = v[13]
        Kc[o + 14, t] = v[14]

    @cuda.jit(device=True, inline=True)
    def ld15(Kc, o, t):
        return (Kc[o, t], Kc[o + 1, t], Kc[o + 2, t], Kc[o + 3, t], Kc[o + 4, t], Kc[o + 5, t],
                Kc[o + 6, t], Kc[o + 7, t], Kc[o + 8, t], Kc[o + 9, t], Kc[o + 10, t],
                Kc[o + 11, t], Kc[o + 12, t], Kc[o + 13, t], Kc[o + 14, t])

    @cuda.jit(device=True, inline=True)
    def st_plane(Kc, o, t, v):
        Kc[o, t] = v[0]
        Kc[o + 1, t] = v[1]
        Kc[o + 2, t] = v[2]
        Kc[o + 3, t] = v[3]
        Kc[o + 4, t] = float64(v[4])

    @cuda.jit(device=True, inline=True)
    def ld_plane(Kc, o, t):
        return (Kc[o, t], Kc[o + 1, t], Kc[o + 2, t], Kc[o + 3, t], int(Kc[o + 4, t]))

    @cuda.jit(device=True, inline=True)
    def st4(Kc, o, t, v):
        Kc[o, t] = v[0]
        Kc[o + 1, t] = v[1]
        Kc[o + 2, t] = v[2]
        Kc[o + 3, t] = v[3]

    @cuda.jit(device=True, inline=True)
    def ld4(Kc, o, t):
        return (Kc[o, t], Kc[o + 1, t], Kc[o + 2, t], Kc[o + 3, t])

    @cuda.jit(device=True, inline=True)
    def st9(Kc, o, t, a0, a1, a2, b0, b1, b2, c0, c1, c2):
        Kc[o, t] = a0
        Kc[o + 1, t] = a1
        Kc[o + 2, t] = a2
        Kc[o + 3, t] = b0
        Kc[o + 4, t] = b1
        Kc[o + 5, t] = b2
        Kc[o + 6, t] = c0
        Kc[o + 7, t] = c1
        Kc[o + 8, t] = c2

    @cuda.jit(device=True, inline=True)
    def ld9(Kc, o, t):
        return (Kc[o, t], Kc[o + 1, t], Kc[o + 2, t], Kc[o + 3, t], Kc[o + 4, t], Kc[o + 5, t],
                Kc[o + 6, t], Kc[o + 7, t], Kc[o + 8, t])

    @cuda.jit(device=True)
    def block_scan(S, tid, v):
        """Inclusive prefix sum of ``v`` over the block (Hillis-Steele in
        shared memory); returns (inclusive, total).  Every thread calls it."""
        S[tid] = v
        cuda.syncthreads()
        step = 1
        while step < B:
            x = 0
            if tid >= step:
                x = S[tid - step]
            cuda.syncthreads()
            S[tid] += x
            cuda.syncthreads()
            step *= 2
        return S[tid], S[B - 1]

    @cuda.jit(device=True, inline=True)
    def owner(S, u):
        """The slot whose range of the inclusive sums S holds item u."""
        lo = 0
        hi = B - 1
        while lo < hi:
            mid = (lo + hi) >> 1
            if S[mid] > u:
                hi = mid
            else:
                lo = mid + 1
        return lo

    # ---- one pass's steps, on constants in registers
    @cuda.jit(device=True, inline=True)
    def width(P, ax, ay, az, bx, by, bz, cx, cy, cz, ny, nz):
        """Units per row, bounded from the triangle's box (the queue's
        size classes; never decides a voxel)."""
        if P == PY:
            lo = min(az, min(bz, cz))
            hi = max(az, max(bz, cz))
            n = nz
        else:
            lo = min(ay, min(by, cy))
            hi = max(ay, max(by, cy))
            n = ny
        lo = min(max(lo, -1.0), n + 1.0)
        hi = min(max(hi, -1.0), n + 1.0)
        return int(math.floor(hi)) - int(math.floor(lo)) + 2

    @cuda.jit(device=True, inline=True)
    def row_cons(txy, txz, box, i, words, ny, nz, i0, j0, k0, jw1, kw1):
        ja, jb, ra, rb, z0, z1 = R.conservative_row(txy, txz, box, i, ny, nz, j0, jw1, k0, kw1)
        if ja <= jb and SKIP and R.all_set(words, i - i0, i - i0, ja - j0, jb - j0, ra, rb,
                                           k0 >> 5):
            ja, jb = 0, -1
        return ja, jb, z0, z1

    @cuda.jit(device=True)
    def pass_body(P, Kc, TI, RS, RI, RF, US, tid, live, f, r0, r1, ax, ay, az, bx, by, bz,
                  cx, cy, cz, queue_big, verts, faces, words, nx, ny, nz, i0, j0, k0, jw1, kw1,
                  uv, alpha, threshold, counters, cbase, q_face, q_rows, q_ready):
        """One pass over a batch of triangles, one per thread (``live`` ones):
        setup, then rows and units spread over the block.  Every thread calls
        it.  With ``queue_big``, a triangle of more than BIG rows x units is
        cut into queue items instead (unless the queue is full)."""
        w0 = k0 >> 5
        # ---- 1. setup
        nrows = 0
        if live:
            ok = True
            if P == CONS:
                txy, txz, tyz, plane, box = R.conservative_setup(ax, ay, az, bx, by, bz,
                                                                 cx, cy, cz)
                st15(Kc, 0, tid, txy)
                st15(Kc, 15, tid, txz)
                st15(Kc, 30, tid, tyz)
                st_plane(Kc, 45, tid, plane)
                st4(Kc, 50, tid, box)
            elif P == PX:
                area, box, pyz, sxy, sxz, plane = R.xproj_setup(ax, ay, az, bx, by, bz,
                                                                cx, cy, cz)
                ok = area != 0.0
                Kc[0, tid] = area
                st4(Kc, 1, tid, box)
                st15(Kc, 5, tid, pyz)
                st15(Kc, 20, tid, sxy)
                st15(Kc, 35, tid, sxz)
                st_plane(Kc, 50, tid, plane)
                st9(Kc, 55, tid, ax, ay, az, bx, by, bz, cx, cy, cz)
            else:
                if P == PZ:
                    ab, ac, bb, bc, cb, cc = ay, az, by, bz, cy, cz
                else:
                    ab, ac, bb, bc, cb, cc = az, ay, bz, by, cz, cy
                area, xmin, xmax, bmin, bmax, terms = R.sampled_setup(ax, ab, bx, bb, cx, cb)
                ok = area != 0.0
                Kc[0, tid] = area
                Kc[1, tid] = xmin
                Kc[2, tid] = xmax
                Kc[3, tid] = bmin
                Kc[4, tid] = bmax
                st15(Kc, 5, tid, terms)
                st9(Kc, 20, tid, ax, ab, ac, bx, bb, bc, cx, cb, cc)
            if ok:
                nrows = r1 - r0 + 1
                wide = width(P, ax, ay, az, bx, by, bz, cx, cy, cz, ny, nz)
                if queue_big and nrows * wide > BIG:
                    # cut into items of about BIG units, queued for every block
                    per = max(1, BIG // wide)
                    n_items = (nrows + per - 1) // per
                    first = cuda.atomic.add(counters, cbase, n_items)
                    fits = first + n_items <= QCAP
                    for q in range(n_items):
                        at = first + q
                        if at < QCAP:
                            q_face[at, 0] = f
                            q_face[at, 1] = P
                            q_rows[at, 0] = r0 + q * per
                            q_rows[at, 1] = min(per, nrows - q * per) if fits else 0
                            cuda.threadfence()
                            cuda.atomic.exch(q_ready, at, 1)
                    if fits:
                        nrows = 0
        TI[0, tid] = f
        TI[1, tid] = r0
        TI[2, tid] = nrows
        _, rows_total = block_scan(RS, tid, nrows)
        # ---- 2. rows, B at a time
        for rb in range(0, rows_total, B):
            u = rb + tid
            units = 0
            if u < rows_total:
                s = owner(RS, u)
                i = TI[1, s] + u - (RS[s] - TI[2, s])
                ua = 0
                ub = -1
                if P == CONS:
                    ua, ub, z0, z1 = row_cons(ld15(Kc, 0, s), ld15(Kc, 15, s), ld4(Kc, 50, s),
                                              i, words, ny, nz, i0, j0, k0, jw1, kw1)
                    RF[0, tid] = z0
                    RF[1, tid] = z1
                elif P == PX:
                    ua, ub, zs0, zs1 = R.xproj_row(ld15(Kc, 20, s), ld15(Kc, 35, s),
                                                   ld4(Kc, 1, s), i, ny, j0, jw1)
                    RF[0, tid] = zs0
                    RF[1, tid] = zs1
                else:
                    g = ld9(Kc, 20, s)
                    if P == PZ:
                        nb, b_lo, b_hi = ny, j0, jw1
                    else:
                        nb, b_lo, b_hi = nz, k0, kw1
                    ua, ub, s0, d0, s1, d1 = R.sampled_row(
                        g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8],
                        Kc[1, s], Kc[2, s], Kc[3, s], Kc[4, s], ld15(Kc, 5, s), i, nb, b_lo, b_hi)
                    RF[0, tid] = s0
                    RF[1, tid] = d0
                    RF[2, tid] = s1
                    RF[3, tid] = d1
                if ua <= ub:
                    units = ub - ua + 1
                RI[0, tid] = s
                RI[1, tid] = i
                RI[2, tid] = ua
            RI[3, tid] = units
            _, units_total = block_scan(US, tid, units)
            # ---- 3. units, B at a time
            for ubase in range(0, units_total, B):
                v = ubase + tid
                if v < units_total:
                    r = owner(US, v)
                    s = RI[0, r]
                    i = RI[1, r]
                    j = RI[2, r] + v - (US[r] - RI[3, r])
                    if P == CONS:
                        ka, kb = R.conservative_column(ld15(Kc, 30, s), ld_plane(Kc, 45, s),
                                                       RF[0, r], RF[1, r], i, j, nz, k0, kw1)
                        if ka <= kb:
                            R.or_span(words, i, j, ka, kb, i0, j0, w0)
                    elif P == PX:
                        g = ld9(Kc, 55, s)
                        R.xproj_column(g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8],
                                       Kc[0, s], ld4(Kc, 1, s), ld15(Kc, 5, s),
                                       ld_plane(Kc, 50, s), RF[0, r], RF[1, r], i, j, words, nx,
                                       nz, i0, j0, k0, kw1, uv, alpha, threshold, USE_ALPHA,
                                       TI[0, s])
                    else:
                        g = ld9(Kc, 20, s)
                        if P == PZ:
                            nc, c_lo, c_hi = nz, k0, kw1
                        else:
                            nc, c_lo, c_hi = ny, j0, jw1
                        R.sampled_pixel(g[0], g[1], g[3], g[4], g[6], g[7], Kc[0, s], RF[0, r],
                                        RF[1, r], RF[2, r], RF[3, r], i, j, words, nc, c_lo, c_hi,
                                        i0, j0, k0, P == PY, uv, alpha, threshold, USE_ALPHA,
                                        TI[0, s])
            cuda.syncthreads()      # RI, RF and US are the next row batch's
        cuda.syncthreads()          # K and TI are the next pass's

    @jit
    def voxelize_pipeline(verts, faces, words, nx, ny, nz, i0, j0, k0, uv, alpha, threshold, tpb,
               spread, counters, slot, q_face, q_rows, q_ready):
        Kc = cuda.shared.array((NC, B), float64)
        TI = cuda.shared.array((3, B), int32)       # per triangle: face, first row, rows
        RS = cuda.shared.array(B, int32)            # inclusive sums of the rows
        RI = cuda.shared.array((4, B), int32)       # per row: triangle slot, i, first unit, units
        RF = cuda.shared.array((4, B), float64)     # per row: its step's doubles
        US = cuda.shared.array(B, int32)            # inclusive sums of the units
        SH = cuda.shared.array(4, int32)            # the queue item being drained
        PF = cuda.shared.array((3, B2), int32)      # pending triangles: face, first, last row
        FS = cuda.shared.array(B, int32)            # sums of the kept candidates
        NP = cuda.shared.array(1, int32)            # pending triangles
        tid = cuda.threadIdx.x
        nf = faces.shape[0]
        jw1, kw1 = R.window_last(words, ny, nz, j0, k0)
        i1 = i0 + words.shape[0] - 1
        if cuda.blockIdx.x == 0 and tid == 0:
            # the other slot's call has finished: ready it for the next call
            counters[2 * (1 - slot)] = 0
            counters[2 * (1 - slot) + 1] = 0
        cbase = 2 * slot
        # ---- candidates, TPB per block and round: the ones with something to
        # set (not every voxel of their box set already) are compacted into
        # PF, and processed TPB at a time, one per thread: dense setup warps
        if tid == 0:
            NP[0] = 0
        cuda.syncthreads()
        # every face once, phase by phase (R.phase_face, spread_phases)
        per = (nf + spread - 1) // spread
        rounds = (per * spread + tpb - 1) // tpb
        for rnd in range(cuda.blockIdx.x, rounds, cuda.gridDim.x):
            x = rnd * tpb + tid
            f = R.phase_face(x, per, spread)
            keep = tid < tpb and x < per * spread and f < nf
            r0 = 0
            r1 = -1
            if keep:
                r0, r1 = R.window_rows(verts, faces, f, nx, i0, i1)
                if r0 <= r1 and SKIP:
                    a = faces[f, 0]
                    b = faces[f, 1]
                    c = faces[f, 2]
                    if R.box_already_set(verts[a, 1], verts[b, 1], verts[c, 1], verts[a, 2],
                                         verts[b, 2], verts[c, 2], r0, r1, words, ny, nz,
                                         i0, j0, k0):
                        r1 = r0 - 1
                keep = r0 <= r1
            at, added = block_scan(FS, tid, 1 if keep else 0)
            if keep:
                q = NP[0] + at - 1
                PF[0, q] = f
                PF[1, q] = r0
                PF[2, q] = r1
            cuda.syncthreads()
            if tid == 0:
                NP[0] += added
            cuda.syncthreads()
            # a full batch (or, in the block's last round, what is left)
            last = rnd + cuda.gridDim.x >= rounds
            while NP[0] >= tpb or (last and NP[0] > 0):
                n = min(NP[0], tpb)
                live = tid < n
                f = 0
                r0 = 0
                r1 = -1
                ax = ay = az = bx = by = bz = cx = cy = cz = 0.0
                if live:
                    f = PF[0, tid]
                    r0 = PF[1, tid]
                    r1 = PF[2, tid]
                    a = faces[f, 0]
                    b = faces[f, 1]
                    c = faces[f, 2]
                    ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
                    bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
                    cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
                # the rest moves to the front (read all, then write)
                rest = NP[0] - n
                m0 = 0
                m1 = 0
                m2 = 0
                if tid < rest:
                    m0 = PF[0, n + tid]
                    m1 = PF[1, n + tid]
                    m2 = PF[2, n + tid]
                cuda.syncthreads()
                if tid < rest:
                    PF[0, tid] = m0
                    PF[1, tid] = m1
                    PF[2, tid] = m2
                if tid == 0:
                    NP[0] = rest
                cuda.syncthreads()
                for p in range(NPASS):
                    P = P0 if p == 0 else (P1 if p == 1 else P2)
                    pass_body(P, Kc, TI, RS, RI, RF, US, tid, live, f, r0, r1, ax, ay, az, bx,
                              by, bz, cx, cy, cz, True, verts, faces, words, nx, ny, nz, i0, j0,
                              k0, jw1, kw1, uv, alpha, threshold, counters, cbase, q_face,
                              q_rows, q_ready)
        # ---- the queue: items of the big triangles, one at a time with all threads
        while True:
            if tid == 0:
                c = cuda.atomic.add(counters, cbase + 1, 0)
                while True:
                    n = min(cuda.atomic.add(counters, cbase, 0), QCAP)
                    if c >= n:
                        c = -1
                        break
                    old = cuda.atomic.cas(counters, cbase + 1, c, c + 1)
                    if old == c:
                        break
                    c = old
                if c >= 0:
                    while cuda.atomic.add(q_ready, c, 0) == 0:
                        pass            # reserved and being written by a running block
                    cuda.threadfence()
                    SH[0] = cuda.atomic.add(q_face, (c, 0), 0)
                    SH[1] = cuda.atomic.add(q_face, (c, 1), 0)
                    SH[2] = cuda.atomic.add(q_rows, (c, 0), 0)
                    SH[3] = cuda.atomic.add(q_rows, (c, 1), 0)
                    cuda.atomic.exch(q_ready, c, 0)     # clear for the next call
                else:
                    SH[3] = -1
            cuda.syncthreads()
            f = SH[0]
            P = SH[1]
            r0 = SH[2]
            r1 = r0 + SH[3] - 1
            done = SH[3] < 0
            cuda.syncthreads()
            if done:
                break
            live = tid == 0 and r0 <= r1
            ax = ay = az = bx = by = bz = cx = cy = cz = 0.0
            if live:
                a = faces[f, 0]
                b = faces[f, 1]
                c = faces[f, 2]
                ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
                bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
                cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
            pass_body(P, Kc, TI, RS, RI, RF, US, tid, live, f, r0, r1, ax, ay, az, bx, by, bz,
                      cx, cy, cz, False, verts, faces, words, nx, ny, nz, i0, j0, k0, jw1, kw1,
                      uv, alpha, threshold, counters, cbase, q_face, q_rows, q_ready)

    _PIPELINES[key] = voxelize_pipeline
    return voxelize_pipeline


# ------------------------------------------------------------------ launches

def schedule(dev, nf):
    """(blocks, triangles per round): at most 512 threads' worth of blocks
    per multiprocessor (with 64-thread blocks at the pipeline's ~200
    registers, twice what fits at once: a second wave evens out the blocks'
    uneven work), each taking rounds of up to B candidate triangles (several
    rounds per block on a mesh of many triangles, so the compacted batches
    are dense); smaller rounds for a mesh of few triangles, so that every
    block gets some."""
    B = block_size()
    want = max(1, 512 // B) * dev.sms if not SIMULATOR else 3
    tpb = max(1, min(B, -(-nf // want)))
    return max(1, min(-(-nf // tpb), want)), tpb


def spread_phases(dev, words, nf, threads):
    """The phases the triangles are taken in (see "Order" above):
    ``config.cuda_spread`` (at most one per triangle) for a mesh of at least
    ``config.cuda_spread_load`` (4) triangles per thread of the launch
    (``threads``) into a grid whose words are small next to the L2 cache
    (1/16 of it), else 1.  Measured on an H100 with 16 phases
    (``bench/RESULTS.md``): the tree (607,608 triangles, 9 per thread)
    1.36-1.44x faster back to back at 128^3, the same at 256^3, 1.08-1.39x
    slower from 1024^3 (the boxes are too big to scan, ``SKIP_CHECK_WORDS``,
    and the phases only scatter the words the running triangles touch; 512^3
    not measured); the knot (52,992, under one per thread) 1.24x slower at
    128^3."""
    if nf < config.cuda_spread_load * threads or words.size * 4 * 16 > dev.l2_bytes:
        return 1
    return max(1, min(config.cuda_spread, nf))


def run_triangles(dev, words, nz, verts, faces, method, uv, alpha, threshold, shape=None,
                  start=(0, 0, 0)):
    """OR triangles (device arrays, vertices in grid units) into ``words``
    (a numba device array, already cleared): the whole grid, or the window
    of a ``shape`` grid whose first voxel is ``start`` (start[2] a multiple
    of 32; the vertices in the whole grid's units).  One launch, no host sync."""
    nf = faces.shape[0]
    if nf == 0:
        return
    if nf >= MAX_FACES:
        raise ValueError(f"`faces` has {nf} triangles; the CUDA backend takes fewer than "
                         f"{MAX_FACES} per call: split the mesh")
    nx, ny, nz = (words.shape[0], words.shape[1], nz) if shape is None else shape
    i0, j0, k0 = (int(x) for x in start)
    use_alpha = alpha is not None
    if not use_alpha:
        uv, alpha = dev.no_uv, dev.no_alpha
    kernel = pipeline(method, use_alpha)
    grid, tpb = schedule(dev, nf)
    q_face, q_rows, q_ready, counters = _queue(dev, config.cuda_queue_items)
    slot = dev.slot
    launch(dev, kernel, grid, block_size(), verts, faces, words, int(nx), int(ny), int(nz),
           i0, j0, k0, uv, alpha, np.float32(threshold), int(tpb),
           spread_phases(dev, words, nf, grid * block_size()), counters, slot,
           q_face, q_rows, q_ready)
    dev.slot = 1 - slot


def _queue(dev, qcap):
    """The device's queue of big-triangle items (cached, its ready flags and
    counters zeroed once: every call leaves them as it found them)."""
    q = dev.queue
    if q is None or q[0].shape[0] != qcap:
        q = (dev.buffer("queue_face", (qcap, 2), np.int32),
             dev.buffer("queue_rows", (qcap, 2), np.int32),
             dev.buffer("queue_ready", (qcap,), np.int32),
             dev.buffer("queue_counters", (4,), np.int64))
        memset0(dev, q[2])
        memset0(dev, q[3])
        dev.slot = 0
        dev.queue = q
    return q


def voxelize_host_triangles(grid, verts, faces, method, uv, alpha, threshold):
    """Host arrays (validated by hivox.voxelize; vertices in grid units)."""
    if faces.shape[0] == 0:
        return
    dev = get_device(grid_index(grid))
    with dev.gpu, dev.lock:
        v = dev.upload("host_vertices", np.asarray(verts, np.float64))
        f = dev.upload("host_faces", faces)
        u = a = None
        if alpha is not None:
            u = dev.upload("host_uv", np.asarray(uv, np.float64))
            a = dev.upload("host_alpha", np.asarray(alpha, np.float32))
        run_triangles(dev, raw(grid.words), grid.shape[2], v, f, method, u, a, threshold)


def voxelize_grid_units(grid, verts, faces, method=0, uv=None, alpha=None, threshold=0.5, *,
                        clear=True):
    """Low-level entry (benchmarks, dynamic scenes): ``verts`` (V, 3) float64
    device array ALREADY in grid units, ``faces`` (F, 3) device int array,
    both trusted (not checked); ``uv`` per-corner (F, 3, 2) float64 and
    ``alpha`` (H, W) float32 device arrays or None.  Clears the words first
    unless ``clear=False``.  Asynchronous: nothing is read back."""
    dev = get_device(grid_index(grid))
    with dev.gpu, dev.lock:
        words = raw(grid.words)
        if clear:
            memset0(dev, words)
        grid.invalidate()
        run_triangles(dev, words, grid.shape[2], verts, faces, method, uv, alpha, threshold)
    return grid


def voxelize_window(index, verts, faces, words, shape, start, method, uv, alpha, threshold):
    """Host triangles (vertices in the whole grid's units) into the host
    ``words`` of a window of a ``shape`` grid (a tile): run on GPU ``index``,
    the words copied back."""
    if faces.shape[0] == 0:
        return words
    dev = get_device(index)
    with dev.gpu, dev.lock:
        v = dev.upload("host_vertices", np.asarray(verts, np.float64))
        f = dev.upload("host_faces", np.asarray(faces, np.int64))
        d_words = dev.upload("window_words", np.zeros(words.shape, np.uint32))
        u = a = None
        if alpha is not None:
            u = dev.upload("host_uv", np.asarray(uv, np.float64))
            a = dev.upload("host_alpha", np.asarray(alpha, np.float32))
        run_triangles(dev, d_words, int(shape[2]), v, f, method, u, a, threshold,
                      shape=tuple(int(x) for x in shape), start=start)
        d_words.copy_to_host(words)
    return words


# ----------------------------------------------------------------- points

def voxelize_host_points(grid, pts):
    if pts.shape[0] == 0:
        return
    dev = get_device(grid_index(grid))
    with dev.gpu, dev.lock:
        p = dev.upload("host_points", np.asarray(pts, np.float64))
        nx, ny, nz = grid.shape
        launch(dev, K.points, blocks(p.shape[0]), BLOCK, p, raw(grid.words), nx, ny, nz)


# ------------------------------------------------------------ GPU inputs

def _check_gpu_shape(arr, name, kinds, what):
    dtype = np.dtype(arr.dtype)
    if dtype.kind not in kinds:
        raise TypeError(f"`{name}` must hold {what}, got dtype {dtype}")
    if len(arr.shape) != 2 or arr.shape[1] != 3:
        raise ValueError(f"`{name}` must have shape ({'F' if name == 'faces' else 'N'}, 3), "
                         f"got {tuple(arr.shape)}")


def _alpha_inputs(dev, uv, texture, nv, nf, alpha_threshold, method):
    """Check the alpha inputs before any kernel runs (hivox.voxelize's own
    checks for the texture, method and threshold; the uv shape here, its
    finiteness on the GPU for GPU uv).  Returns (uv, alpha): uv a device
    array, per-vertex (V, 2) or per-corner (F, 3, 2), used in place when
    given on the GPU; alpha an (H, W) float32 host array; or (None, None)."""
    if uv is None and texture is None:
        return None, None
    g = import_gpu_array(uv)
    shape = tuple(g.array.shape) if g is not None else np.shape(uv) if uv is not None else None
    if shape is not None and shape not in ((nv, 2), (nf, 3, 2)):
        raise ValueError(f"`uv` must be per-vertex ({nv}, 2) or per-corner ({nf}, 3, 2), "
                         f"got shape {shape}")
    t = host_copy(texture) if texture is not None else None
    # texture, method, threshold (and "both or neither"): with a stand-in uv
    stand_in = None if uv is None else np.zeros((1, 3, 2))
    _, alpha = alpha_inputs(stand_in, t, np.zeros((1, 3), np.int64), nv, alpha_threshold, method)
    if g is None:
        u = np.asarray(uv, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            raise ValueError("`uv` must be finite")
        return dev.upload("uv_given", u), alpha
    if np.dtype(g.array.dtype).kind != "f":
        raise TypeError(f"`uv` must hold floating-point texture coordinates, got dtype "
                        f"{np.dtype(g.array.dtype)}")
    wait_for_producer(g.stream, dev)
    if not _contiguous(g.array):
        raise ValueError("`uv` on the GPU must be C-contiguous (e.g. tensor.contiguous(), "
                         "cupy.ascontiguousarray(uv))")
    if g.array.size:
        flat = g.array.ravel()
        nb = min(dev.grid_blocks, blocks(flat.size))
        partials = dev.buffer("finite", (nb,), np.float64)
        launch(dev, K.first_nonfinite, nb, BLOCK, flat, partials)
        if math.isfinite(partials.copy_to_host().min()):
            raise ValueError("`uv` must be finite")
    return g.array, alpha


def _contiguous(arr):
    if SIMULATOR:
        return True
    return arr.__cuda_array_interface__.get("strides") is None


class DeviceMesh:
    """GPU vertex / face arrays checked on the GPU (:func:`device_mesh`):
    ``verts`` (in grid units once ``gu_ready``), ``faces``, the per-corner
    ``uv`` and ``alpha`` device arrays of alpha-tested triangles, and the
    vertices' world ``bounds`` (2, 3), None when there are none."""

    __slots__ = ("index", "verts", "faces", "gu", "gu_ready", "uv", "alpha", "threshold",
                 "method", "bounds", "keep")


def device_mesh(index, vertices, faces, *, method, uv, texture, alpha_threshold, placement):
    """Check GPU (or host) vertices and faces on ``cuda:index`` before
    anything is written: finite vertices, face indices in range, the alpha
    inputs; one small reduction and one small copy back.  With ``placement``
    ``(origin, pitch)`` known, the grid-unit conversion runs in the same
    pass."""
    check_method(method)
    gv = import_gpu_array(vertices)
    gf = import_gpu_array(faces)
    for name, g in (("vertices", gv), ("faces", gf)):
        if g is not None and g.ordinal is not None and g.ordinal != index:
            raise ValueError(f"`{name}` live on cuda:{g.ordinal}, but the grid is on cuda:{index}")
    dev = get_device(index)
    m = DeviceMesh()
    m.index, m.method, m.threshold = index, method, float(alpha_threshold)
    m.keep = (gv, gf)
    with dev.gpu, dev.lock:
        for g in (gv, gf):
            if g is not None:
                wait_for_producer(g.stream, dev)
        if gv is not None:
            verts = gv.array
            _check_gpu_shape(verts, "vertices", "fiu", "real numbers")
        else:
            verts = dev.upload("host_vertices", as_points(vertices, "vertices"))
        nv = verts.shape[0]
        if gf is not None:
            tri = gf.array
            _check_gpu_shape(tri, "faces", "iu", "integer vertex indices")
        else:
            tri = dev.upload("host_faces", as_faces(faces, nv))
        nf = tri.shape[0]
        if nf >= MAX_FACES:
            raise ValueError(f"`faces` has {nf} triangles; the CUDA backend takes fewer than "
                             f"{MAX_FACES} per call: split the mesh")
        uv_in, alpha_h = _alpha_inputs(dev, uv, texture, nv, nf, alpha_threshold, method)
        origin, p = placement if placement is not None else (None, None)
        gu = dev.buffer("grid_units", (nv, 3), np.float64)
        lo, hi = _check_on_gpu(dev, verts, tri, origin, p, gu)
        m.verts, m.faces, m.gu = verts, tri, gu
        m.gu_ready = placement is not None
        m.bounds = None if lo is None else np.stack([lo, hi])
        m.uv = m.alpha = None
        if alpha_h is not None:
            if len(uv_in.shape) == 2:   # per-vertex: gathered to per-corner on the GPU
                m.uv = dev.buffer("uv_corner", (nf, 3, 2), np.float64)
                if nf:
                    launch(dev, K.gather_uv, min(dev.grid_blocks, blocks(nf)), BLOCK, uv_in, tri,
                           m.uv)
            else:
                m.uv = uv_in
            m.alpha = dev.upload("alpha", alpha_h)
    return m


def voxelize_device_mesh(grid, m):
    """Voxelize a :class:`DeviceMesh` into ``grid`` (a CUDA grid on the same
    GPU, words cleared)."""
    dev = get_device(m.index)
    with dev.gpu, dev.lock:
        nv = m.verts.shape[0]
        if not m.gu_ready and nv:
            launch(dev, K.to_grid_units, min(dev.grid_blocks, blocks(nv)), BLOCK,
                   m.verts, *map(float, grid.origin), *map(float, grid.pitch), m.gu)
        run_triangles(dev, raw(grid.words), grid.shape[2], m.gu, m.faces, METHODS[m.method],
                      m.uv, m.alpha, m.threshold)
    return grid


def _check_on_gpu(dev, verts, faces, origin, pitch, gu):
    """Run ``prepare`` (with the grid-unit conversion when the placement is
    known) and raise on non-finite vertices or out-of-range face indices.
    Returns the vertices' (lo, hi) box (None, None when there are none)."""
    nv, nf = verts.shape[0], faces.shape[0]
    if nv == 0 and nf == 0:
        return None, None
    nb = min(dev.grid_blocks, blocks(max(nv, nf)))
    partials = dev.buffer("prepare", (nb, K.NPART), np.float64)
    convert = origin is not None
    o = [float(x) for x in origin] if convert else [0.0] * 3
    p = [float(x) for x in pitch] if convert else [1.0] * 3
    launch(dev, K.prepare, nb, BLOCK, verts, faces, o[0], o[1], o[2], p[0], p[1], p[2], convert,
           gu, partials)
    part = partials.copy_to_host()
    lo = part[:, 0:3].min(axis=0)
    hi = part[:, 3:6].max(axis=0)
    bad = part[:, 6].min()
    if math.isfinite(bad):
        row = int(bad)
        values = verts[row:row + 1].copy_to_host()[0].tolist()
        raise ValueError(f"`vertices` must be finite, but row {row} is {values}")
    if nf:
        fmin, fmax = part[:, 7].min(), part[:, 8].max()
        if fmin < 0:
            raise ValueError(f"`faces` holds a negative vertex index ({int(fmin)})")
        if fmax >= nv:
            raise ValueError(f"`faces` holds vertex index {int(fmax)}, but there are only "
                             f"{nv} vertices")
    if nv == 0:
        return None, None
    return lo, hi


def compiled_triangle_kernels():
    """The pipeline kernels built so far (tests read their PTX)."""
    return [(k,) for k in _PIPELINES.values()]


def ptx_signatures(everything=False):
    """The pipeline kernels for the PTX lint (``lint.py``): each method (3,
    4: the paper's -y and -x projections alone), with and without the alpha
    test where it applies."""
    from numba import types as T
    f64_2, i64_2, u32_3 = T.float64[:, ::1], T.int64[:, ::1], T.uint32[:, :, ::1]
    args = (f64_2, i64_2, u32_3) + (T.int64,) * 6 + (T.float64[:, :, ::1], T.float32[:, ::1],
                                                    T.float32, T.int64, T.int64,
                                                    T.int64[::1], T.int64,
                                                    T.int32[:, ::1], T.int32[:, ::1],
                                                    T.int32[::1])
    variants = [(0, False), (1, True), (2, False)] if not everything else \
        [(0, False), (1, False), (1, True), (2, False), (2, True), (3, True), (4, True)]
    return [(f"pipeline[method={m}, alpha={a}]", pipeline(m, a), args, "atomics")
            for m, a in variants]
