"""CUDA drivers of the ray queries and the shadow renderer: ``numba.cuda.jit``
kernels, one thread per ray (or per pixel), calling the very same bodies as
the CPU (:mod:`hivox._kernels.traverse`, :mod:`hivox._kernels.vbuffer`).

Imported only when a CUDA device is asked for; a missing numba-cuda or GPU
fails at that call with one sentence saying what to install.  The kernels
are built on first use, so this module also runs under the numba-cuda
simulator (``NUMBA_ENABLE_CUDASIM=1 NUMBA_DISABLE_JIT=1``).

Performance notes (the design the H100 targets rest on):

- one thread per shadow ray, no local arrays (the walk's state is a dozen
  scalars; ``tests/test_trace_cuda_sim.py`` checks the PTX has no local
  memory), no integer division in the ray kernel;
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

import functools

import numpy as np

from .._kernels import traverse as T
from .._kernels import vbuffer as V

THREADS = 128          # threads per block (tests use tiny blocks)
MAX_REGISTERS = None   # cuda.jit(max_registers=...) of the ray kernels; None: the compiler's
                       # choice (set before the first launch; bench --max-registers)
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
    _strict_fp()
    return cuda


def _strict_fp():
    """Compile the kernels without FMA contraction, as every hivox CUDA
    kernel is (``cuda_kernels.install_strict_fp``): the GPU then rounds
    exactly as the CPU does, and both answer every ray identically."""
    import os
    if os.environ.get("NUMBA_ENABLE_CUDASIM", "0") not in ("", "0"):
        return
    try:
        from .cuda_kernels import install_strict_fp
    except Exception as exc:  # noqa: BLE001 - keep the queries usable, say what is lost
        import warnings
        warnings.warn(f"hivox could not switch off FMA contraction ({exc}); CUDA ray answers may "
                      "differ from the CPU's for rays within rounding of a tie", RuntimeWarning)
        return
    install_strict_fp()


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


@functools.lru_cache(maxsize=None)
def kernels():
    from .cuda_kernels import kernel_jit as jit    # LTO off, like every hivox kernel
    kw = {} if MAX_REGISTERS is None else dict(max_registers=int(MAX_REGISTERS))
    return dict(occluded=jit(**kw)(_occluded_k), first_hit=jit(**kw)(_first_hit_k),
                raster=jit(_raster_k), setup=jit(_setup_k),
                rays=jit(**kw)(_rays_k), finish=jit(_finish_k),
                rays_pixel=jit(**kw)(_rays_pixel_k))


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


MAPPINGS = ("ray", "pixel")
MAPPING = "ray"        # default thread mapping of the shadow rays (bench --mapping)


def shade(p, cam, light, light_g, verts, faces, uv, texture, colours, keys, params, width,
          height, spp, seed, threads=None, image=None, visible=None, scratch=None, stream=0,
          mapping=None):
    """Launch the shadow pass: a per-pixel setup, the rays, the colours.
    ``mapping="ray"``: one thread per shadow ray (pixel x sample, a 2D grid;
    counts gathered with an atomic add), ``"pixel"``: one thread per pixel
    looping over its samples.  Returns the device (H*W, 3) image, (H*W,)
    visible fraction and the scratch buffers (pass them back to reuse)."""
    cuda = require_cuda(p.device)
    threads = threads or THREADS
    mapping = mapping or MAPPING
    if mapping not in MAPPINGS:
        raise ValueError(f"`mapping` must be one of {MAPPINGS}, got {mapping!r}")
    n = width * height
    with on(p.device):
        if image is None:
            image = cuda.device_array((n, 3), np.float32)
        if visible is None:
            visible = cuda.device_array(n, np.float32)
        if scratch is None:
            scratch = (cuda.device_array((V.PIXEL_STATE, n), np.float64),
                       cuda.device_array(n, np.int32))
        state, counts = scratch
        k = kernels()
        k["setup"][_blocks(n, threads), threads, stream](
            cam, light, verts, faces, uv, texture, colours, keys, params, p.origin, p.pitch,
            width, height, seed, state, image, visible, counts)
        deep = max(1, threads // (TILE_W * TILE_H))        # samples (or tile rows) per block
        tiles = (_blocks(width, TILE_W), _blocks(height, TILE_H))
        if mapping == "ray":
            k["rays"][(tiles[0], tiles[1], _blocks(spp, deep)), (TILE_W, TILE_H, deep), stream](
                p.pyr, p.meta, p.top, p.nz, p.nw, light_g, params, spp, state, visible, counts,
                width, height)
            k["finish"][_blocks(n, threads), threads, stream](spp, state, image, visible, counts)
        else:
            k["rays_pixel"][(tiles[0], _blocks(height, TILE_H * deep)), (TILE_W, TILE_H * deep),
                            stream](
                p.pyr, p.meta, p.top, p.nz, p.nw, light_g, params, spp, state, image, visible,
                width, height)
        return image, visible, scratch
