"""CUDA drivers of the ray queries and the shadow renderer: ``numba.cuda.jit``
kernels, one thread per ray (or per pixel), calling the very same bodies as
the CPU (:mod:`hivox._kernels.traverse`, :mod:`hivox._kernels.vbuffer`).

The same style as every CUDA module of hivox: kernels built by
:func:`compile.kernel_jit` (no LTO, no FMA contraction: the GPU rounds, and
answers, exactly as the CPU does), launched through ``runtime.launch`` on the
device's stream, scratch from the device's buffer cache.  Threads per block
and the register cap come from ``config.trace_threads`` /
``config.trace_max_registers`` (kernels are compiled per register cap).

Performance notes (the design the H100 targets rest on):

- one thread per shadow ray, no local arrays (the walk's state is a dozen
  scalars; the PTX lint checks there is no local memory), no integer
  division in the ray kernel;
- a frame is three launches: a per-pixel setup (surface point, ray frame
  in grid units, lighting terms) into a structure-of-arrays scratch, the
  rays (a 3D grid: pixel x, pixel y, sample; blocks of 8 x 4 pixels x a few
  samples, so a warp traces one sample of an 8 x 4 pixel tile: coherent
  rays fetching the same column words; the visible count of each pixel
  gathered with an atomic add), and the colours.  Splitting the setup off
  the rays keeps the ray kernel near 100 registers (the loop-per-pixel
  schedule, ``mapping="pixel"``, needs about 150);
- the pyramid is one flat word array: a column test is one 32-bit load per
  32 z cells, and the coarse levels of every ray's walk are the same words.
"""

import numpy as np
from numba import cuda

from ..._config import config
from ..._kernels import traverse as T
from ..._kernels import vbuffer as V
from .compile import blocks, kernel_jit
from .runtime import get_device, launch, raw, words_index

TILE_W, TILE_H = 8, 4  # pixel tile of one warp
MAPPINGS = ("ray", "pixel")


def _occluded_k(pyr, meta, top, nz, nw, origin, pitch, starts, ends, out):
    r = cuda.grid(1)
    if r < starts.shape[0]:
        out[r] = T.occluded_row(pyr, meta, top, nz, nw, origin, pitch, starts, ends, r)


def _first_hit_k(pyr, meta, top, nz, nw, origin, pitch, origins, directions, t_max, t_out, vox):
    r = cuda.grid(1)
    if r < origins.shape[0]:
        hit, t, i, j, k = T.first_hit_row(pyr, meta, top, nz, nw, origin, pitch, origins,
                                          directions, t_max, r)
        t_out[r] = t
        vox[r, 0] = i
        vox[r, 1] = j
        vox[r, 2] = k


def _raster_k(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row, x_lo, x_hi,
              keys, width, height):
    it = cuda.grid(1)
    if it < item_face.shape[0]:
        V.raster_item(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row,
                      x_lo, x_hi, keys, width, height, it)


def _setup_k(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch, width,
             height, seed, state, image, visible, counts):
    q = cuda.grid(1)
    if q < width * height:
        V.shade_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                      width, height, seed, q, state, image, visible)
        counts[q] = 0


def _rays_k(pyr, meta, top, nz, nw, light_g, params, spp, state, visible, counts, width, height):
    """One thread per shadow ray (pixel x, pixel y, sample k): blocks are
    8 x 4 pixels x a few samples, so a warp traces one sample of an 8 x 4
    pixel tile, and no thread does an integer division."""
    px, py, k = cuda.grid(3)
    if px < width and py < height and k < spp:
        q = py * width + px
        if visible[q] >= 0.0 and V.sample_visible(pyr, meta, top, nz, nw, light_g, params, state,
                                                  q, k):
            cuda.atomic.add(counts, q, 1)


def _finish_k(spp, state, image, visible, counts):
    q = cuda.grid(1)
    if q < visible.shape[0]:
        V.shade_finish(q, counts[q], spp, state, image, visible)


def _rays_pixel_k(pyr, meta, top, nz, nw, light_g, params, spp, state, image, visible, width,
                  height):
    """One thread per pixel looping over its samples (the CPU's schedule);
    blocks of 8 x (4 n) pixels, a warp per 8 x 4 tile."""
    px, py = cuda.grid(2)
    if px < width and py < height:
        V.shade_rays(pyr, meta, top, nz, nw, light_g, params, spp, py * width + px, state, image,
                     visible)


_KERNELS = {}


def kernels():
    """The compiled kernels for the current register cap (the ray walks'
    kernels take ``config.trace_max_registers``; 0: the compiler's choice)."""
    cap = int(config.trace_max_registers)
    k = _KERNELS.get(cap)
    if k is None:
        capped = kernel_jit(max_registers=cap) if cap else kernel_jit
        k = _KERNELS[cap] = dict(
            occluded=capped(_occluded_k), first_hit=capped(_first_hit_k),
            raster=kernel_jit(_raster_k), setup=kernel_jit(_setup_k), rays=capped(_rays_k),
            finish=kernel_jit(_finish_k), rays_pixel=capped(_rays_pixel_k))
    return k


def _index(device):
    return int(device.split(":")[1])


def _upload(dev, name, host):
    """A per-call input copied to a cached device buffer."""
    return dev.upload(name, np.ascontiguousarray(host))


# ------------------------------------------------------------------ pyramid

def pack(level_words, meta, total, origin, pitch, device, on_device):
    """``(pyr, meta, origin, pitch)`` on ``device``: the levels' words back to
    back in one flat array (one device-to-device copy per level when the
    hierarchy already lives on the GPU) and the walk's constants."""
    dev = get_device(_index(device))
    with dev.gpu:
        if on_device:
            pyr = cuda.device_array(max(total, 1), np.uint32)
            for k, w in enumerate(level_words):
                src = raw(w)
                n = int(np.prod(src.shape))
                off = int(meta[k, 0])
                pyr[off:off + n].copy_to_device(src.reshape(n))
        else:
            pyr = cuda.to_device(np.concatenate([np.ascontiguousarray(w).reshape(-1)
                                                 for w in level_words]))
        return pyr, cuda.to_device(meta), cuda.to_device(origin), cuda.to_device(pitch)


# ------------------------------------------------------------------ queries

def occluded(p, starts, ends):
    out = np.zeros(starts.shape[0], np.bool_)
    if starts.shape[0] == 0:
        return out
    dev = get_device(_index(p.device))
    t = config.trace_threads
    with dev.gpu, dev.lock:
        d_out = dev.buffer("occluded", (starts.shape[0],), np.bool_)
        launch(dev, kernels()["occluded"], blocks(starts.shape[0], t), t,
               p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch,
               _upload(dev, "ray_starts", starts), _upload(dev, "ray_ends", ends), d_out)
        return d_out.copy_to_host()


def first_hit(p, origins, directions, t_max):
    n = origins.shape[0]
    if n == 0:
        return np.full(0, np.inf), np.full((0, 3), -1, np.int64)
    dev = get_device(_index(p.device))
    t = config.trace_threads
    with dev.gpu, dev.lock:
        d_t = dev.buffer("hit_t", (n,), np.float64)
        d_v = dev.buffer("hit_voxel", (n, 3), np.int64)
        launch(dev, kernels()["first_hit"], blocks(n, t), t,
               p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch,
               _upload(dev, "ray_origins", origins), _upload(dev, "ray_directions", directions),
               _upload(dev, "ray_t_max", t_max), d_t, d_v)
        return d_t.copy_to_host(), d_v.copy_to_host()


# ----------------------------------------------------------------- renderer

def to_device(device, *arrays):
    """Fresh device copies of a scene's constant arrays (kept by the scene)."""
    dev = get_device(_index(device))
    with dev.gpu:
        return tuple(cuda.to_device(np.ascontiguousarray(a)) for a in arrays)


def rasterize(device, cam, verts, faces, uv, alpha, threshold, n_alpha, items, width, height):
    """Device (H*W,) int64 visibility keys (see ``backends/cpu/trace.py``)."""
    dev = get_device(_index(device))
    t = config.trace_threads
    with dev.gpu:
        keys = cuda.to_device(np.full(width * height, V.EMPTY_KEY, np.int64))
        n = int(items[0].shape[0])
        if n:
            d_items = [cuda.to_device(a) for a in items]
            launch(dev, kernels()["raster"], blocks(n, t), t,
                   cam, verts, faces, uv, alpha, np.float32(threshold), n_alpha, *d_items, keys,
                   width, height)
        return keys


def shade(p, cam, light, light_g, verts, faces, uv, texture, colours, keys, params, width,
          height, spp, seed, chunks=None, image=None, visible=None, scratch=None, mapping=None):
    """Launch the shadow pass: a per-pixel setup, the rays, the colours.
    ``mapping="ray"``: one thread per shadow ray (pixel x sample, a 2D grid;
    counts gathered with an atomic add), ``"pixel"``: one thread per pixel
    looping over its samples (default ``config.trace_mapping``).  Returns the
    device (H*W, 3) image, (H*W,) visible fraction and the scratch buffers
    (pass them back to reuse).  ``chunks`` (a CPU progress bar) is ignored:
    the pass is three launches."""
    threads = config.trace_threads
    mapping = mapping or config.trace_mapping
    if mapping not in MAPPINGS:
        raise ValueError(f"`mapping` must be one of {MAPPINGS}, got {mapping!r}")
    n = width * height
    dev = get_device(_index(p.device))
    with dev.gpu:
        if image is None:
            image = cuda.device_array((n, 3), np.float32)
        if visible is None:
            visible = cuda.device_array(n, np.float32)
        if scratch is None:
            scratch = (cuda.device_array((V.PIXEL_STATE, n), np.float64),
                       cuda.device_array(n, np.int32))
        state, counts = scratch
        k = kernels()
        launch(dev, k["setup"], blocks(n, threads), threads,
               cam, light, verts, faces, uv, texture, colours, keys, params, p.origin, p.pitch,
               width, height, seed, state, image, visible, counts)
        deep = max(1, threads // (TILE_W * TILE_H))        # samples (or tile rows) per block
        tiles = (blocks(width, TILE_W), blocks(height, TILE_H))
        if mapping == "ray":
            launch(dev, k["rays"], (tiles[0], tiles[1], blocks(spp, deep)), (TILE_W, TILE_H, deep),
                   p.pyr, p.meta, p.top, p.nz, p.nw, light_g, params, spp, state, visible, counts,
                   width, height)
            launch(dev, k["finish"], blocks(n, threads), threads, spp, state, image, visible,
                   counts)
        else:
            launch(dev, k["rays_pixel"], (tiles[0], blocks(height, TILE_H * deep)),
                   (TILE_W, TILE_H * deep),
                   p.pyr, p.meta, p.top, p.nz, p.nw, light_g, params, spp, state, image, visible,
                   width, height)
        return image, visible, scratch


def synchronize(device):
    dev = get_device(_index(device))
    with dev.gpu:
        cuda.synchronize()


__all__ = ["pack", "occluded", "first_hit", "rasterize", "shade", "to_device", "kernels",
           "MAPPINGS", "synchronize", "words_index"]


def ptx_signatures(everything=False):
    """The ray and renderer kernels for the PTX lint (``lint.py``): no local
    memory (the walk's state is a dozen scalars)."""
    from numba import types as t

    def A(dt, nd):
        return t.Array(dt, nd, "C")
    P, M, F1, F2, I = A(t.uint32, 1), A(t.int64, 2), A(t.float64, 1), A(t.float64, 2), t.int64
    k = kernels()
    return [
        ("occluded", k["occluded"], (P, M, I, I, I, F1, F1, F2, F2, A(t.boolean, 1)), None),
        ("first_hit", k["first_hit"], (P, M, I, I, I, F1, F1, F2, F2, F1, F1, A(t.int64, 2)),
         None),
        ("raster", k["raster"], (F1, F2, A(t.int64, 2), A(t.float64, 3), A(t.float32, 2),
                                 t.float32, I, A(I, 1), A(I, 1), A(I, 1), A(I, 1), A(I, 1), I, I),
         None),
        ("setup", k["setup"], (F1, F1, F2, A(I, 2), A(t.float64, 3), A(t.uint8, 3), F2, A(I, 1),
                               F1, F1, F1, I, I, I, F2, A(t.float32, 2), A(t.float32, 1),
                               A(t.int32, 1)), None),
        ("rays", k["rays"], (P, M, I, I, I, F1, F1, I, F2, A(t.float32, 1), A(t.int32, 1), I, I),
         None),
        ("finish", k["finish"], (I, F2, A(t.float32, 2), A(t.float32, 1), A(t.int32, 1)), None),
        ("rays_pixel", k["rays_pixel"], (P, M, I, I, I, F1, F1, I, F2, A(t.float32, 2),
                                         A(t.float32, 1), I, I), None),
    ]
