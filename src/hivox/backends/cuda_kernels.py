"""CUDA kernels (numba-cuda) and the launches that run them.

Imported only through :mod:`hivox.backends.cuda` once numba-cuda and a GPU
(or the numba-cuda simulator) are known to be there.  Every kernel runs the
shared maths of ``hivox._kernels`` (one body, two targets): what is here is
scheduling only.

Design notes
------------
Work balance (triangles)
    ``triangles`` runs one thread per triangle.  A triangle whose work is
    at most ``big`` (see ``item_sizes``: for a mesh of many triangles, every
    triangle of the tree up to 2048^3) is voxelized there and then.  A
    bigger one reserves a contiguous range of work items: a
    block-wide scan of the packed values ``1 << 36 | items`` and ONE 64-bit
    atomic add per block on a packed (triangle count, item count) counter --
    a prefix sum computed on the fly, in which slot s (big triangles in order
    of arrival) starts at item ``big_start[s]`` and the starts increase with
    s.  ``items`` (a grid-stride kernel of fixed size, so the host never
    reads the item count) maps item t to its triangle by binary search over
    the starts and voxelizes its rows.  An item is ``rows_per_item`` rows,
    fewer the wider the triangle (down to one row), so a ground quad of
    thousands of columns is spread over thousands of threads.  No host sync,
    two launches; the counter is reset for the next call by the second
    kernel (two counters used alternately, so the reset never races a read).
    The paper's method on big jobs runs as three such pairs, one per
    projection (``PAPER_SPLIT_WORK``).
Bit-exact results
    Bits are set with ``atomic_or`` (``cuda.atomic.or_`` on uint32 here); OR is
    commutative, so the words do not depend on the schedule.  Floating point
    matches the CPU bit for bit because NVVM's FMA contraction is switched
    off for hivox's kernels (see ``install_strict_fp``; with contraction on,
    a*b + c is rounded once instead of twice and voxels on boundaries flip),
    and every kernel is built without link-time optimization
    (:func:`kernel_jit`), whose code generation would contract them again.
Hierarchy
    One launch per level builds BOTH pyramids (``levels[k]`` and
    ``octree[k]``); level 1 reads the grid's words once for both.
"""

import contextlib
import math
import os
import threading

from numba import cuda, float64, int32, int64, uint64

from .._kernels import raster as R
from .._kernels.atomics import atomic_or, register_cuda as register_cuda_atomics
from .._kernels.bits import (column_or_2x2, compress_pair, octree_word, pair_or_compress,
                             popcount32)

SIMULATOR = os.environ.get("NUMBA_ENABLE_CUDASIM", "0") not in ("", "0")


def _env_int(name, default):
    value = os.environ.get(name, "")
    try:
        return int(value) if value else default
    except ValueError:
        raise ValueError(f"environment variable {name} must be an integer, got {value!r}") from None


# Threads per block (a power of two: the reductions halve it).  Tests under the
# simulator set HIVOX_CUDA_BLOCK=4 so that tiny inputs span several blocks.
BLOCK = _env_int("HIVOX_CUDA_BLOCK", 128)
if BLOCK < 1 or BLOCK & (BLOCK - 1) or BLOCK > 1024:
    raise ValueError(f"HIVOX_CUDA_BLOCK must be a power of two in [1, 1024], got {BLOCK}")
# Blocks of the grid-stride kernels (0: 4 per multiprocessor).
GRID_BLOCKS = _env_int("HIVOX_CUDA_GRID", 0)

# Work items: a triangle whose work, rows x (y extent + z extent + 2), exceeds
# ``big`` is split into items of at most ``rows`` rows and about ``cost`` of
# work; any other is one thread's.  Two regimes, measured on an H100 and an
# H200 (bench/RESULTS.md): a mesh of few triangles needs its triangles split
# finely to fill the GPU (spheres, 6,804 triangles, at 2048^3: 1.7 ms with
# (64, 8, 0), 7.8 ms with the other), while a mesh of many is fastest one
# thread per triangle (the tree, 607,608, at 1024^3: 25.4 ms with (64, 8, 0),
# 14.3 ms with (1024, 64, 16384); the knot, 52,992, at 1024^3 paper: 1.31 ms
# against 0.55).  The boundary, 32,768, is about the threads an H100 keeps
# resident at the conservative kernel's ~160 registers; meshes between the
# spheres' and the knot's sizes were not measured.  Either way a huge
# triangle is split (the knot beside a 1024^3 ground quad, H200: 670 ms on
# one thread, 1.5 ms as items).
MANY_TRIANGLES = 1 << 15
ITEMS_FEW = (64, 8, 0)            # (cost, rows, big) below MANY_TRIANGLES triangles
ITEMS_MANY = (1024, 64, 16384)    # ... and from MANY_TRIANGLES on
# environment overrides (both regimes; the simulator tests set small ones)
ITEM_COST = _env_int("HIVOX_CUDA_ITEM_COST", 0) or None
ITEM_ROWS = _env_int("HIVOX_CUDA_ITEM_ROWS", 0) or None
BIG_COST = _env_int("HIVOX_CUDA_BIG_COST", -1)
BIG_COST = None if BIG_COST < 0 else BIG_COST


def item_sizes(nf):
    """(cost, rows, big) of the work items for a mesh of ``nf`` triangles."""
    cost, rows, big = ITEMS_MANY if nf >= MANY_TRIANGLES else ITEMS_FEW
    return (ITEM_COST or cost, ITEM_ROWS or rows, big if BIG_COST is None else BIG_COST)


# The paper's method runs as three one-projection launches when triangles x
# the longest grid side reaches this (the tree at any size, the knot from
# 512^3); below it, as one kernel (see cuda_runtime.run_triangles).
PAPER_SPLIT_WORK = _env_int("HIVOX_CUDA_PAPER_SPLIT", 1 << 24)

SLOT_SHIFT = 36      # packed counter: big-triangle count << 36 | item count
ITEM_MASK = (1 << SLOT_SHIFT) - 1
# Register cap of the triangle kernels (0: none).  The conservative body keeps
# ~50 per-triangle doubles live (the separating-axis terms): ~160 registers,
# 12 warps per SM; a cap trades spills for occupancy (bench sweeps it).
MAX_REGISTERS = _env_int("HIVOX_CUDA_MAXREG", 0)
MAX_FACES = 1 << (63 - SLOT_SHIFT)


# ----------------------------------------------------------- strict floating point

_strict = threading.local()


@contextlib.contextmanager
def strict_fp():
    """Compile every kernel first launched in this block without FMA
    contraction (kernels built from hivox code always are, see
    :func:`install_strict_fp`)."""
    old = getattr(_strict, "on", False)
    _strict.on = True
    try:
        yield
    finally:
        _strict.on = old


def install_strict_fp():
    """Make NVVM compile hivox's kernels with ``-fma=0`` (idempotent).

    numba-cuda passes no ``fma`` option unless ``fastmath=True``, and NVVM's
    default (``-fma=1``) contracts ``a*b + c`` into one fused, singly-rounded
    operation: the GPU would then not reproduce the CPU's IEEE results, and
    voxels on boundaries would flip.  The option is added for modules whose
    LLVM IR names a hivox function (numba mangles the defining module into
    every symbol: ``_ZN5hivox...``), so every kernel that runs hivox's shared
    maths -- this backend's and any other hivox CUDA module's -- gets it, and
    nobody else's kernels are touched.  Checked in the PTX by
    ``tests/cuda_ptx_check.py`` (no ``fma.rn.f64``)."""
    from numba.cuda.cudadrv import nvvm
    if getattr(nvvm.compile_ir, "_hivox_strict", False):
        return
    original = nvvm.compile_ir

    def compile_ir(llvmir, **options):
        if not options.get("fastmath") and "fma" not in options:
            modules = [llvmir] if isinstance(llvmir, (str, bytes)) else llvmir
            if getattr(_strict, "on", False) or any(
                    (b"5hivox" if isinstance(m, bytes) else "5hivox") in m for m in modules):
                options["fma"] = False
        return original(llvmir, **options)

    compile_ir._hivox_strict = True
    compile_ir.__wrapped__ = original
    nvvm.compile_ir = compile_ir


def kernel_jit(fn=None, **kw):
    """``cuda.jit`` for every hivox kernel: link-time optimization OFF.

    numba-cuda turns LTO on by default wherever nvJitLink is installed, and
    then the GPU code is generated by nvJitLink from NVVM IR with FMA
    contraction ON, whatever NVVM was told: on the GPU machine (H100/H200,
    numba-cuda 0.30) the PTX was strict yet the SASS fused, and the paper and
    single-axis methods flipped voxels the CPU did not.  Without LTO, the
    strict PTX of :func:`install_strict_fp` is what runs."""
    if not SIMULATOR:
        kw.setdefault("lto", False)
    return cuda.jit(**kw) if fn is None else cuda.jit(fn, **kw)


# ------------------------------------------------------------ atomic OR / XOR

if not SIMULATOR:
    # the simulator runs plain Python: the atomics' own bodies (under a lock)
    install_strict_fp()
    register_cuda_atomics()


# ------------------------------------------------------------ triangle kernels

_TRIANGLE_KERNELS = {}


def triangle_kernels(method, use_alpha, balanced, item_cost, item_rows, big_cost):
    """The (per-triangle, per-item) kernel pair for one method, with the
    method, the alpha test and the work-item size fixed at compile time
    (dead branches removed: fewer registers, more threads in flight)."""
    item_cost, item_rows, big_cost = int(item_cost), int(item_rows), int(big_cost)
    key = (int(method), bool(use_alpha), bool(balanced), item_cost, item_rows, big_cost,
           MAX_REGISTERS)
    if key in _TRIANGLE_KERNELS:
        return _TRIANGLE_KERNELS[key]
    jit = kernel_jit(max_registers=MAX_REGISTERS) if MAX_REGISTERS and not SIMULATOR else kernel_jit
    METHOD = int(method)
    USE_ALPHA = bool(use_alpha)
    BALANCED = bool(balanced)
    COST = float(item_cost)
    ROWS = item_rows
    BIG = float(big_cost)

    @cuda.jit(device=True)
    def row_cost(verts, faces, f):
        """Work of one row of triangle f: its y and z extents (its columns
        and, for the sampling methods, its -y / -x pixels), capped at COST."""
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        ys = max(verts[a, 1], max(verts[b, 1], verts[c, 1])) - \
            min(verts[a, 1], min(verts[b, 1], verts[c, 1]))
        zs = max(verts[a, 2], max(verts[b, 2], verts[c, 2])) - \
            min(verts[a, 2], min(verts[b, 2], verts[c, 2]))
        return min(ys, COST) + min(zs, COST) + 2.0

    @cuda.jit(device=True)
    def rows_per_item(verts, faces, f):
        """Rows per work item of triangle f: COST / (per-row cost), in [1, ROWS]."""
        return max(1, min(ROWS, int(COST / row_cost(verts, faces, f))))

    @jit
    def triangles(verts, faces, words, nz, uv, alpha, threshold, counter, slot,
                  big_face, big_start):
        f = cuda.grid(1)
        tid = cuda.threadIdx.x
        nx = words.shape[0]
        r0 = 0
        r1 = -1
        n = 0
        if f < faces.shape[0]:
            r0, r1 = R.triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                                         verts[faces[f, 2], 0], nx)
            if r0 <= r1:
                n = 1
                if BALANCED and (r1 - r0 + 1) * row_cost(verts, faces, f) > BIG:
                    n = R.work_item_count(verts, faces, f, nx, rows_per_item(verts, faces, f))
        if BALANCED and cuda.syncthreads_or(int32(n > 1)):
            # Big triangles reserve their items: a block-wide scan of the
            # packed (1 << SLOT_SHIFT | n) values, then ONE atomic add per
            # block on the packed (slots, items) counter.  Slots and item
            # ranges come out in the same order, so big_start is sorted.
            scan = cuda.shared.array(BLOCK, int64)
            base = cuda.shared.array(1, int64)
            mine = int64(0)
            if n > 1:
                mine = (int64(1) << SLOT_SHIFT) | n
            scan[tid] = mine
            cuda.syncthreads()
            step = 1
            while step < BLOCK:          # inclusive Hillis-Steele scan
                v = int64(0)
                if tid >= step:
                    v = scan[tid - step]
                cuda.syncthreads()
                scan[tid] += v
                cuda.syncthreads()
                step *= 2
            if tid == 0:
                base[0] = 0
                total = scan[BLOCK - 1]
                if total != 0:
                    base[0] = int64(cuda.atomic.add(counter, slot, uint64(total)))
            cuda.syncthreads()
            if n > 1:
                packed = base[0] + scan[tid] - mine
                s = packed >> SLOT_SHIFT
                big_face[s] = f
                big_start[s] = packed & ITEM_MASK
        if n == 1:
            R.voxelize_triangle(verts, faces, f, r0, r1, words, nx, words.shape[1], nz, 0, 0, 0,
                                METHOD, uv, alpha, threshold, USE_ALPHA)

    @jit
    def items(verts, faces, words, nz, uv, alpha, threshold, counter, slot, big_face, big_start):
        packed = int64(counter[slot])
        nbig = packed >> SLOT_SHIFT
        total = packed & ITEM_MASK
        first = cuda.grid(1)
        if first == 0:
            # the other counter was last used by the previous call, whose
            # kernels have finished: ready it for the next call
            counter[1 - slot] = 0
        nx = words.shape[0]
        for t in range(first, total, cuda.gridsize(1)):
            lo = 0
            hi = nbig - 1
            while lo < hi:
                mid = (lo + hi + 1) >> 1
                if big_start[mid] <= t:
                    lo = mid
                else:
                    hi = mid - 1
            f = int64(big_face[lo])
            piece = t - big_start[lo]
            r0, r1 = R.triangle_row_span(verts[faces[f, 0], 0], verts[faces[f, 1], 0],
                                         verts[faces[f, 2], 0], nx)
            rows = rows_per_item(verts, faces, f)
            r0 += piece * rows
            r1 = min(r1, r0 + rows - 1)
            R.voxelize_triangle(verts, faces, f, r0, r1, words, nx, words.shape[1], nz, 0, 0, 0,
                                METHOD, uv, alpha, threshold, USE_ALPHA)

    _TRIANGLE_KERNELS[key] = (triangles, items)
    return triangles, items


# --------------------------------------------------------- input preparation

NPART = 9   # partial results per block: lo xyz, hi xyz, first bad row, face min, face max


@kernel_jit
def prepare(verts, faces, ox, oy, oz, px, py, pz, convert, out, partials):
    """One pass over GPU inputs: per-block min/max of the vertices, first
    non-finite vertex row, min/max face index (``partials``, reduced on the
    host), and, with ``convert``, the vertices in grid units ``(v - o) / p``
    (the CPU's formula, so the same doubles) into ``out``."""
    tid = cuda.threadIdx.x
    start = cuda.grid(1)
    stride = cuda.gridsize(1)
    inf = math.inf
    lx = inf
    ly = inf
    lz = inf
    hx = -inf
    hy = -inf
    hz = -inf
    bad = inf
    fmin = inf
    fmax = -inf
    for p in range(start, verts.shape[0], stride):
        x = float64(verts[p, 0])
        y = float64(verts[p, 1])
        z = float64(verts[p, 2])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            bad = min(bad, float64(p))
        lx = min(lx, x)
        ly = min(ly, y)
        lz = min(lz, z)
        hx = max(hx, x)
        hy = max(hy, y)
        hz = max(hz, z)
        if convert:
            out[p, 0] = (x - ox) / px
            out[p, 1] = (y - oy) / py
            out[p, 2] = (z - oz) / pz
    for f in range(start, faces.shape[0], stride):
        for c in range(3):
            v = float64(faces[f, c])
            fmin = min(fmin, v)
            fmax = max(fmax, v)
    sh = cuda.shared.array((NPART, BLOCK), float64)
    sh[0, tid] = lx
    sh[1, tid] = ly
    sh[2, tid] = lz
    sh[3, tid] = hx
    sh[4, tid] = hy
    sh[5, tid] = hz
    sh[6, tid] = bad
    sh[7, tid] = fmin
    sh[8, tid] = fmax
    cuda.syncthreads()
    half = BLOCK // 2
    while half > 0:
        if tid < half:
            # rows 0-2, 6, 7 are minima; rows 3-5, 8 maxima
            for q in range(NPART):
                if q >= 3 and q <= 5 or q == 8:
                    sh[q, tid] = max(sh[q, tid], sh[q, tid + half])
                else:
                    sh[q, tid] = min(sh[q, tid], sh[q, tid + half])
        cuda.syncthreads()
        half //= 2
    if tid == 0:
        for q in range(NPART):
            partials[cuda.blockIdx.x, q] = sh[q, 0]


@kernel_jit
def to_grid_units(verts, ox, oy, oz, px, py, pz, out):
    for p in range(cuda.grid(1), verts.shape[0], cuda.gridsize(1)):
        out[p, 0] = (float64(verts[p, 0]) - ox) / px
        out[p, 1] = (float64(verts[p, 1]) - oy) / py
        out[p, 2] = (float64(verts[p, 2]) - oz) / pz


@kernel_jit
def gather_uv(uv, faces, out):
    """Per-vertex (V, 2) texture coordinates to per-corner (F, 3, 2)."""
    for f in range(cuda.grid(1), faces.shape[0], cuda.gridsize(1)):
        for c in range(3):
            v = faces[f, c]
            out[f, c, 0] = float64(uv[v, 0])
            out[f, c, 1] = float64(uv[v, 1])


@kernel_jit
def first_nonfinite(flat, partials):
    """Per-block smallest index of a non-finite value (inf when none)."""
    tid = cuda.threadIdx.x
    bad = math.inf
    for t in range(cuda.grid(1), flat.shape[0], cuda.gridsize(1)):
        if not math.isfinite(float64(flat[t])):
            bad = min(bad, float64(t))
    sh = cuda.shared.array(BLOCK, float64)
    sh[tid] = bad
    cuda.syncthreads()
    half = BLOCK // 2
    while half > 0:
        if tid < half:
            sh[tid] = min(sh[tid], sh[tid + half])
        cuda.syncthreads()
        half //= 2
    if tid == 0:
        partials[cuda.blockIdx.x] = sh[0]


# ----------------------------------------------------------------- points

@kernel_jit
def points(pts, words, nx, ny, nz):
    """Set the voxel holding each point (grid units; floor rule, closed max
    face, outside dropped: ``raster.depth_index`` per axis)."""
    for p in range(cuda.grid(1), pts.shape[0], cuda.gridsize(1)):
        i = R.depth_index(pts[p, 0], nx)
        j = R.depth_index(pts[p, 1], ny)
        k = R.depth_index(pts[p, 2], nz)
        if i >= 0 and j >= 0 and k >= 0:
            atomic_or(words, i, j, k >> 5, 1 << (k & 31))


# --------------------------------------------------------------- hierarchy
# 3D launches, one thread per destination word: x over the words of a column
# (coalesced), y over columns J, z over rows I, from offsets (i0, j0) for the
# rare grids larger than one launch's limits.  No loops, no integer division:
# 32 registers instead of 86 with grid-stride loops, so more loads in flight.

@cuda.jit(device=True)
def _word_thread(i0, j0):
    return (i0 + cuda.blockIdx.z, j0 + cuda.blockIdx.y * cuda.blockDim.y + cuda.threadIdx.y,
            cuda.blockIdx.x * cuda.blockDim.x + cuda.threadIdx.x)


@kernel_jit
def mip_xy(src, dst, i0, j0):
    I, J, w = _word_thread(i0, j0)
    if I < dst.shape[0] and J < dst.shape[1] and w < dst.shape[2]:
        dst[I, J, w] = column_or_2x2(src, I, J, w)


@kernel_jit
def mip_xyz(src, dst, i0, j0):
    I, J, W = _word_thread(i0, j0)
    if I < dst.shape[0] and J < dst.shape[1] and W < dst.shape[2]:
        dst[I, J, W] = octree_word(src, I, J, W)


@kernel_jit
def first_levels(src, dst_xy, dst_xyz, i0, j0):
    """levels[1] and octree[1] from one read of the grid's words: thread
    (I, J, W) ORs words 2W, 2W+1 of the 2x2 columns once for both."""
    I, J, W = _word_thread(i0, j0)
    if I < dst_xyz.shape[0] and J < dst_xyz.shape[1] and W < dst_xyz.shape[2]:
        lo = column_or_2x2(src, I, J, 2 * W)
        dst_xy[I, J, 2 * W] = lo
        if 2 * W + 1 < src.shape[2]:
            hi = column_or_2x2(src, I, J, 2 * W + 1)
            dst_xy[I, J, 2 * W + 1] = hi
            dst_xyz[I, J, W] = compress_pair(lo, hi)
        else:
            dst_xyz[I, J, W] = pair_or_compress(lo)


@kernel_jit
def next_levels(src_xy, dst_xy, src_xyz, dst_xyz, i0, j0):
    """levels[k] and octree[k] (k >= 2, same xy shape) in one launch: x
    indices below dst_xy's word count do the xy-mip, the rest the octree."""
    I, J, w = _word_thread(i0, j0)
    wa = dst_xy.shape[2]
    if I < dst_xyz.shape[0] and J < dst_xyz.shape[1]:
        if w < wa:
            dst_xy[I, J, w] = column_or_2x2(src_xy, I, J, w)
        elif w < wa + dst_xyz.shape[2]:
            dst_xyz[I, J, w - wa] = octree_word(src_xyz, I, J, w - wa)


# ------------------------------------------------------------------ queries

@kernel_jit
def popcount_partials(flat, partials):
    tid = cuda.threadIdx.x
    s = 0
    for t in range(cuda.grid(1), flat.shape[0], cuda.gridsize(1)):
        s += popcount32(int64(flat[t]))
    sh = cuda.shared.array(BLOCK, int64)
    sh[tid] = s
    cuda.syncthreads()
    half = BLOCK // 2
    while half > 0:
        if tid < half:
            sh[tid] += sh[tid + half]
        cuda.syncthreads()
        half //= 2
    if tid == 0:
        partials[cuda.blockIdx.x] = sh[0]


@kernel_jit
def empty_kernel(x):
    """Does nothing: its launch time is the launch overhead (benchmarks)."""
    if cuda.grid(1) < 0:
        x[0] = 0
