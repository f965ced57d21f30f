"""The CUDA kernels of the words and of the inputs: the pyramids' levels,
popcounts, the one-pass check and grid-unit conversion of GPU inputs,
points.  The triangle voxelizer's kernels are in ``voxelize.py``; the ray
queries' in ``trace.py``; the applications' in ``apps.py``.

Hierarchy: one launch per level builds BOTH pyramids (``levels[k]`` and
``octree[k]``); level 1 reads the grid's words once for both.
"""

import math

from numba import cuda, float64, int64

from ..._config import config
from ..._kernels import raster as R
from ..._kernels.atomics import atomic_or
from ..._kernels.bits import column_or_2x2, compress_pair, octree_word, pair_or_compress, popcount32
from .compile import kernel_jit

# threads per block of these kernels (compile time: sizes the block reductions)
BLOCK = config.cuda_block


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


def ptx_signatures(everything=False):
    """The kernels of this module for the PTX lint (``lint.py``)."""
    from numba import types as T
    f64_2, i32_2, u32_3 = T.float64[:, ::1], T.int32[:, ::1], T.uint32[:, :, ::1]
    return [
        ("prepare", prepare, (T.float32[:, ::1], i32_2) + (T.float64,) * 6 +
         (T.boolean, f64_2, f64_2), None),
        ("to_grid_units", to_grid_units, (T.float32[:, ::1],) + (T.float64,) * 6 + (f64_2,), None),
        ("gather_uv", gather_uv, (f64_2, i32_2, T.float64[:, :, ::1]), None),
        ("points", points, (f64_2, u32_3, T.int64, T.int64, T.int64), "atomics"),
        ("mip_xy", mip_xy, (u32_3, u32_3, T.int64, T.int64), None),
        ("mip_xyz", mip_xyz, (u32_3, u32_3, T.int64, T.int64), None),
        ("first_levels", first_levels, (u32_3, u32_3, u32_3, T.int64, T.int64), None),
        ("next_levels", next_levels, (u32_3,) * 4 + (T.int64, T.int64), None),
        ("popcount_partials", popcount_partials, (T.uint32[::1], T.int64[::1]), None),
        ("first_nonfinite", first_nonfinite, (T.float32[::1], T.float64[::1]), None),
    ]
