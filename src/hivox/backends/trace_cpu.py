"""CPU drivers of the ray queries and the shadow renderer: Numba
``njit(parallel=True)`` loops around the shared per-ray and per-pixel bodies
of :mod:`hivox._kernels.traverse` and :mod:`hivox._kernels.vbuffer`.

The only CPU-specific piece is ``atomic_min_i64`` (the visibility buffer's
depth test: an LLVM ``atomicrmw min`` on int64 keys); everything else is scheduling.
Rays are independent, so ``prange`` over them needs no synchronisation.
"""

import threading

import numpy as np
from numba import prange
from numba.core import cgutils, types
from numba.extending import intrinsic, overload

from .._jit import jit, pjit
from .._kernels import traverse as T
from .._kernels import vbuffer as V


# ------------------------------------------------------------------ queries

@pjit
def _occluded(pyr, meta, top, nz, nw, origin, pitch, starts, ends, out):
    for r in prange(starts.shape[0]):
        out[r] = T.occluded_row(pyr, meta, top, nz, nw, origin, pitch, starts, ends, r)


@pjit
def _first_hit(pyr, meta, top, nz, nw, origin, pitch, origins, directions, t_max, t_out, vox):
    for r in prange(origins.shape[0]):
        hit, t, i, j, k = T.first_hit_row(pyr, meta, top, nz, nw, origin, pitch, origins,
                                          directions, t_max, r)
        t_out[r] = t
        vox[r, 0] = i
        vox[r, 1] = j
        vox[r, 2] = k


def occluded(p, starts, ends):
    """Bool (R,) for world segments (R, 3) float64 against packed pyramid p."""
    out = np.zeros(starts.shape[0], np.bool_)
    if starts.shape[0]:
        _occluded(p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch, starts, ends, out)
    return out


def first_hit(p, origins, directions, t_max):
    t = np.full(origins.shape[0], np.inf)
    vox = np.full((origins.shape[0], 3), -1, np.int64)
    if origins.shape[0]:
        _first_hit(p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch, origins, directions,
                   t_max, t, vox)
    return t, vox


# --------------------------------------------------------- visibility buffer

_lock = threading.Lock()


def atomic_min_i64(keys, i, key):
    """``keys[i] = min(keys[i], key)`` atomically.  Pure Python (under a
    lock) when Numba's JIT is disabled; an LLVM ``atomicrmw min`` compiled."""
    with _lock:
        old = keys[i]
        if key < old:
            keys[i] = key
    return old


@intrinsic
def _atomic_min_cpu(typingctx, arr, i, val):
    sig = types.int64(arr, i, val)

    def codegen(context, builder, signature, args):
        arrty = signature.args[0]
        ary = context.make_array(arrty)(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = cgutils.get_item_pointer(context, builder, arrty, ary, [idx], wraparound=False)
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("min", ptr, v, "monotonic")

    return sig, codegen


@overload(atomic_min_i64, target="cpu")
def _atomic_min_overload(keys, i, key):
    def impl(keys, i, key):
        return _atomic_min_cpu(keys, i, key)
    return impl


@jit
def _raster_item(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row,
                 x_lo, x_hi, keys, width, height, it):
    f = item_face[it]
    py = item_row[it]
    for px in range(x_lo[it], x_hi[it] + 1):
        key = V.fragment_key(cam, verts, faces, uv, alpha, threshold, n_alpha, f, px, py,
                             width, height)
        if key != V.EMPTY_KEY and key < keys[py * width + px]:
            atomic_min_i64(keys, py * width + px, key)


@pjit
def _raster(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row, x_lo, x_hi,
            keys, width, height):
    for it in prange(item_face.shape[0]):
        _raster_item(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row,
                     x_lo, x_hi, keys, width, height, it)


def rasterize(cam, verts, faces, uv, alpha, threshold, n_alpha, items, width, height):
    """(H*W,) int64 keys: (quantized depth << 32) | face, EMPTY_KEY where no
    triangle covers the pixel centre (nearest depth wins, ties lowest face)."""
    keys = np.full(width * height, V.EMPTY_KEY, np.int64)
    item_face, item_row, x_lo, x_hi = items
    if item_face.shape[0]:
        _raster(cam, verts, faces, uv, alpha, np.float32(threshold), n_alpha, item_face, item_row,
                x_lo, x_hi, keys, width, height)
    return keys


# ------------------------------------------------------------ shadow pass

@pjit
def _shade_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                 width, height, seed, state, image, visible):
    for q in prange(width * height):
        V.shade_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin,
                      pitch, width, height, seed, q, state, image, visible)


@pjit
def _shade_rays(pyr, meta, top, nz, nw, light_g, params, spp, q0, q1, state, image, visible):
    for q in prange(q0, q1):
        V.shade_rays(pyr, meta, top, nz, nw, light_g, params, spp, q, state, image, visible)


def shade(p, cam, light, light_g, verts, faces, uv, texture, colours, keys, params, width,
          height, spp, seed, chunks=None):
    """(H*W, 3) float32 image and (H*W,) float32 visible fraction (-1 where
    no surface).  ``chunks`` wraps the pixel-range iterator (a progress bar)."""
    n = width * height
    image = np.zeros((n, 3), np.float32)
    visible = np.zeros(n, np.float32)
    state = np.empty((V.PIXEL_STATE, n))
    _shade_setup(cam, light, verts, faces, uv, texture, colours, keys, params, p.origin, p.pitch,
                 width, height, seed, state, image, visible)
    # one parallel region, or bands of rows when a progress bar wants steps
    step = max(width * 8, 1) if chunks else n
    ranges = [(a, min(a + step, n)) for a in range(0, n, step)]
    for q0, q1 in (chunks(ranges) if chunks else ranges):
        _shade_rays(p.pyr, p.meta, p.top, p.nz, p.nw, light_g, params, spp, q0, q1, state, image,
                    visible)
    return image, visible


@pjit
def _compose(cam, light, verts, faces, uv, texture, colours, keys, params, width, height,
             vis, image):
    for q in prange(width * height):
        V.compose_pixel(cam, light, verts, faces, uv, texture, colours, keys, params, width,
                        height, vis, q, image)


def compose(cam, light, verts, faces, uv, texture, colours, keys, params, width, height, vis):
    """The image for a given (H*W,) visible fraction (the renderer's shading
    with someone else's visibility, e.g. Embree's)."""
    image = np.zeros((height * width, 3), np.float32)
    _compose(cam, light, verts, faces, uv, texture, colours, keys, params, width, height,
             np.ascontiguousarray(vis, np.float32), image)
    return image


@pjit
def _shadow_rays(cam, light, light_g, verts, faces, keys, params, origin, pitch, width, height,
                 spp, seed, pixels, points, normals, starts, ends, ends_world, lit):
    for n in prange(pixels.shape[0]):
        V.pixel_rays(cam, light, light_g, verts, faces, keys, params, origin, pitch, width, height,
                     spp, seed, pixels[n], points, normals, starts, ends, ends_world, lit, n * spp)


def shadow_rays(cam, light, light_g, verts, faces, keys, params, origin, pitch, width, height,
                spp, seed, pixels):
    """The exact shadow segments the renderer traces for ``pixels`` (flat
    indices of covered pixels): surface points and normals (world), starts
    and ends in GRID UNITS (biased starts; bit for bit the renderer's), ends
    in world coordinates, and whether each sample is above the horizon."""
    n = pixels.shape[0] * spp
    points = np.zeros((n, 3))
    normals = np.zeros((n, 3))
    starts = np.zeros((n, 3))
    ends = np.zeros((n, 3))
    ends_world = np.zeros((n, 3))
    lit = np.zeros(n, np.bool_)
    if n:
        _shadow_rays(cam, light, light_g, verts, faces, keys, params, origin, pitch, width, height,
                     spp, seed, pixels, points, normals, starts, ends, ends_world, lit)
    return points, normals, starts, ends, ends_world, lit
