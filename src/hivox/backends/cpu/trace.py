"""CPU drivers of the ray queries and the shadow renderer: Numba
``njit(parallel=True)`` loops around the shared per-ray and per-pixel bodies
of :mod:`hivox._kernels.traverse` and :mod:`hivox._kernels.vbuffer`.

Everything here is scheduling; rays are independent, so ``prange`` over them
needs no synchronisation, and the visibility raster's depth test is the
shared ``atomic_min_i64`` of :mod:`hivox._kernels.atomics`.
"""

import numpy as np
from numba import prange

from ..._jit import jit, pjit
from ..._kernels import traverse as T
from ..._kernels import vbuffer as V


# ------------------------------------------------------------------ queries

def _host(words):
    return words.copy_to_host() if hasattr(words, "copy_to_host") else np.asarray(words)


def pack(level_words, meta, total, origin, pitch, device="cpu", on_device=False):
    """``(pyr, meta, origin, pitch)``: the levels' words (host or GPU words)
    back to back in one flat host array, as ``meta`` says (see
    :mod:`hivox._kernels.traverse`), and the walk's constants."""
    if len(level_words) == 1 and not on_device:
        pyr = np.ascontiguousarray(level_words[0]).reshape(-1)
    else:
        pyr = np.concatenate([np.ascontiguousarray(_host(w)).reshape(-1) for w in level_words])
    return pyr, meta, origin, pitch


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

@pjit
def _raster(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row, x_lo, x_hi,
            keys, width, height):
    for it in prange(item_face.shape[0]):
        V.raster_item(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row,
                      x_lo, x_hi, keys, width, height, it)


def to_device(device, *arrays):
    """The scene's constant arrays as the kernels take them (host memory)."""
    return tuple(np.ascontiguousarray(a) for a in arrays)


def synchronize(device):
    """Nothing to wait for: the CPU drivers return when done."""


def rasterize(device, cam, verts, faces, uv, alpha, threshold, n_alpha, items, width, height):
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
          height, spp, seed, chunks=None, scratch=None, mapping=None):
    """(H*W, 3) float32 image, (H*W,) float32 visible fraction (-1 where
    no surface) and the scratch to pass back (None here).  ``chunks`` wraps
    the pixel-range iterator (a progress bar)."""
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
    return image, visible, None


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
