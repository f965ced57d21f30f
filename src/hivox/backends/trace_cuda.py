"""CUDA drivers of the ray queries and the shadow renderer: ``numba.cuda.jit``
kernels, one thread per ray (or per pixel), calling the very same bodies as
the CPU (:mod:`hivox._kernels.traverse`, :mod:`hivox._kernels.vbuffer`).

Imported only when a CUDA device is asked for; a missing numba-cuda or GPU
fails at that call with one sentence saying what to install.  The kernels
are built on first use, so this module also runs under the numba-cuda
simulator (``NUMBA_ENABLE_CUDASIM=1 NUMBA_DISABLE_JIT=1``).

Performance notes (the design the H100 targets rest on): one thread per ray
with no local arrays (the walk's state is a dozen scalars); rays in a warp
are neighbours (pixels are mapped to threads in 8 x 4 tiles, the samples of
a pixel are looped in its thread), so the xy-mip column words they fetch are
the same cache lines; the pyramid is one flat word array, so a column test
is one 32-bit load per 32 z cells.
"""

import functools

import numpy as np

from .._jit import jit
from .._kernels import traverse as T
from .._kernels import vbuffer as V

THREADS = 128          # threads per block (tests use tiny blocks)
TILE_W, TILE_H = 8, 4  # pixel tile of one warp


try:
    from numba import cuda
except ImportError:  # numba-cuda missing: reported by require_cuda at the call
    cuda = None


def require_cuda(device="cuda:0"):
    """numba.cuda, checked usable for ``device``; one clear sentence
    otherwise.  Work on the device is wrapped in ``on(device)``."""
    if cuda is None:
        raise ImportError(f"device={device!r} needs numba-cuda: pip install 'hivox[cuda]'")
    try:
        ok = cuda.is_available()
    except Exception:  # noqa: BLE001 - any driver failure means no usable GPU
        ok = False
    if not ok:
        raise RuntimeError(f"device={device!r} needs an NVIDIA GPU with a working CUDA driver, "
                           "and none is available here; use device='cpu'")
    idx = int(device.split(":")[1]) if ":" in device else 0
    if idx >= len(cuda.gpus):
        raise ValueError(f"device={device!r} does not exist: {len(cuda.gpus)} CUDA device(s) found")
    return cuda


def on(device):
    """Context manager making ``device`` ("cuda:N") the current GPU."""
    cuda = require_cuda(device)
    return cuda.gpus[int(device.split(":")[1]) if ":" in device else 0]


# The kernels are plain functions here, compiled by cuda.jit on first use:
# they name ``cuda`` as a module global, which is what the simulator swaps.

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
        f = item_face[it]
        py = item_row[it]
        for px in range(x_lo[it], x_hi[it] + 1):
            key = V.fragment_key(cam, verts, faces, uv, alpha, threshold, n_alpha, f, px, py,
                                 width, height)
            if key != V.EMPTY_KEY and key < keys[py * width + px]:
                cuda.atomic.min(keys, py * width + px, key)


def _shade_k(pyr, meta, top, nz, nw, origin, pitch, cam, light, verts, faces, uv, texture,
             colours, keys, params, width, height, spp, seed, image, visible):
    q = _tile_pixel(cuda.grid(1), width, height)
    if q >= 0:
        V.shade_pixel(pyr, meta, top, nz, nw, origin, pitch, cam, light, verts, faces, uv,
                      texture, colours, keys, params, width, height, spp, seed, q, image,
                      visible)


@functools.lru_cache(maxsize=None)
def kernels():
    return dict(occluded=cuda.jit(_occluded_k), first_hit=cuda.jit(_first_hit_k),
                raster=cuda.jit(_raster_k), shade=cuda.jit(_shade_k))


@jit
def _tile_pixel(t, width, height):
    """Pixel of thread t when warps cover 8 x 4 pixel tiles (row-major
    tiles), or -1 past the image."""
    per = TILE_W * TILE_H
    tiles_x = (width + TILE_W - 1) // TILE_W
    tile = t // per
    lane = t % per
    px = (tile % tiles_x) * TILE_W + lane % TILE_W
    py = (tile // tiles_x) * TILE_H + lane // TILE_W
    if px >= width or py >= height:
        return -1
    return py * width + px


def tile_threads(width, height):
    return (-(-width // TILE_W)) * (-(-height // TILE_H)) * TILE_W * TILE_H


def _blocks(n, threads):
    return max(1, -(-n // threads))


# ------------------------------------------------------------------ pyramid

def _device_words(words, cuda):
    """A numba device array for level words held on the GPU (numba, CuPy,
    PyTorch: anything with ``__cuda_array_interface__``)."""
    if isinstance(words, np.ndarray):
        return cuda.to_device(np.ascontiguousarray(words))
    inner = getattr(words, "array", words)      # hivox's DeviceWords wraps one
    if hasattr(inner, "copy_to_host") and hasattr(inner, "reshape"):
        return inner
    return cuda.as_cuda_array(words)


def pack(levels, meta, total, top, shape, origin, pitch, device, on_device):
    """The packed pyramid (see hivox.trace.Pyramid) on a CUDA device: one
    device-to-device copy per level when the hierarchy already lives there."""
    from ..trace import Pyramid
    cuda = require_cuda(device)
    with on(device):
        if on_device:
            pyr = cuda.device_array(max(total, 1), np.uint32)
            for k, lv in enumerate(levels):
                n = int(np.prod(lv.words.shape))
                src = _device_words(lv.words, cuda).reshape(n)
                off = int(meta[k, 0])
                pyr[off:off + n].copy_to_device(src)
        else:
            pyr = cuda.to_device(np.concatenate([np.ascontiguousarray(lv.words).reshape(-1)
                                                 for lv in levels]))
        return Pyramid(pyr, cuda.to_device(meta), top, shape, cuda.to_device(origin),
                       cuda.to_device(pitch), device)


# ------------------------------------------------------------------ queries

def occluded(p, starts, ends, threads=None):
    cuda = require_cuda(p.device)
    out = np.zeros(starts.shape[0], np.bool_)
    if starts.shape[0] == 0:
        return out
    threads = threads or THREADS
    with on(p.device):
        d_out = cuda.device_array(starts.shape[0], np.bool_)
        kernels()["occluded"][_blocks(starts.shape[0], threads), threads](
            p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch, cuda.to_device(starts),
            cuda.to_device(ends), d_out)
        return d_out.copy_to_host()


def first_hit(p, origins, directions, t_max, threads=None):
    cuda = require_cuda(p.device)
    n = origins.shape[0]
    if n == 0:
        return np.full(0, np.inf), np.full((0, 3), -1, np.int64)
    threads = threads or THREADS
    with on(p.device):
        d_t = cuda.device_array(n, np.float64)
        d_v = cuda.device_array((n, 3), np.int64)
        kernels()["first_hit"][_blocks(n, threads), threads](
            p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch, cuda.to_device(origins),
            cuda.to_device(directions), cuda.to_device(t_max), d_t, d_v)
        return d_t.copy_to_host(), d_v.copy_to_host()


# ----------------------------------------------------------------- renderer

def to_device(device, *arrays):
    cuda = require_cuda(device)
    with on(device):
        return tuple(cuda.to_device(np.ascontiguousarray(a)) for a in arrays)


def rasterize(device, cam, verts, faces, uv, alpha, threshold, n_alpha, items, width, height,
              threads=None):
    """Device (H*W,) int64 visibility keys (see hivox.backends.trace_cpu)."""
    cuda = require_cuda(device)
    threads = threads or THREADS
    with on(device):
        keys = cuda.to_device(np.full(width * height, V.EMPTY_KEY, np.int64))
        n = int(items[0].shape[0])
        if n:
            d_items = [cuda.to_device(a) for a in items]
            kernels()["raster"][_blocks(n, threads), threads](
                cam, verts, faces, uv, alpha, np.float32(threshold), n_alpha, *d_items, keys,
                width, height)
        return keys


def shade(p, cam, light, verts, faces, uv, texture, colours, keys, params, width, height, spp,
          seed, threads=None, image=None, visible=None, stream=0):
    """Launch the shadow pass; returns the device (H*W, 3) image and (H*W,)
    visible fraction (allocated when not given)."""
    cuda = require_cuda(p.device)
    threads = threads or THREADS
    with on(p.device):
        if image is None:
            image = cuda.device_array((height * width, 3), np.float32)
        if visible is None:
            visible = cuda.device_array(height * width, np.float32)
        kernels()["shade"][_blocks(tile_threads(width, height), threads), threads, stream](
            p.pyr, p.meta, p.top, p.nz, p.nw, p.origin, p.pitch, cam, light, verts, faces, uv,
            texture, colours, keys, params, width, height, spp, seed, image, visible)
        return image, visible
