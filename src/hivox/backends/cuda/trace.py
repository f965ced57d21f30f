"""CUDA drivers of the ray queries and the shadow renderer: ``numba.cuda.jit``
kernels, one thread per ray (or per pixel), calling the very same bodies as
the CPU (:mod:`hivox._kernels.traverse`, :mod:`hivox._kernels.vbuffer`).

The same style as every CUDA module of hivox: kernels built by
:func:`compile.kernel_jit` (no LTO, no FMA contraction: the GPU rounds, and
answers, exactly as the CPU does), launched through ``runtime.launch`` on the
device's stream, scratch from the device's buffer cache.  Threads per block
and the register caps come from ``config.trace_threads`` /
``config.trace_max_registers`` (kernels are compiled per register cap; a
renderer pass of many rays takes ``config.trace_max_registers_many``: see
``rays_cap``).

Performance notes (the design the H100 targets rest on):

- one thread per shadow ray, no local arrays (the walk's state is a dozen
  scalars; the PTX lint checks there is no local memory), no integer
  division in the ray code;
- a frame is five launches and no host round trip: the visibility raster
  (one thread per face, computing its screen box on the device; faces with
  more than ``BIG_BOX`` pixels are queued, by one 64-bit atomic add per
  block, as tiles that a second launch spreads over a fixed grid of
  blocks; a face's pixels are only those of its rows' spans; a thread
  looping over its own face's rows and pixels leaves 5 of a warp's 32 lanes
  active on the tree's 607,608 small faces: bench/RESULTS.md), then per
  renderer a setup (120 bytes of state per pixel into global memory; it
  also clears the next frame's visibility buffer and the raster queue),
  the rays and the colours;
- the rays are their own kernel, whose walk's answer guards one atomic add
  and nothing else: the walk loop's machine code then has one back edge,
  so a warp's lanes meet again after each step (``_rays_kernel``: with
  four, the pass took 2-8x as long; the lint checks it); its blocks are
  8 x 4 R pixels x D sample lanes, so a warp traces one sample of an 8 x 4
  pixel tile: coherent rays fetching the same column words;
  ``mapping="ray"`` (one ray per thread, about 95 registers for sm_90),
  ``"pixel"`` (each lane loops over samples: slower, see ``_rays_kernel``);
- everything a frame reads is resident: the pyramid, the triangles, one
  array of constants (camera, light, shading) updated by one small upload
  when something changes; nothing is allocated after the first frame.
"""

import numpy as np
from numba import cuda, int64

from ..._config import config
from ..._jit import jit
from ..._kernels import traverse as T
from ..._kernels import vbuffer as V
from .compile import blocks, kernel_jit
from .runtime import alloc, get_device, launch, mip_xy, raw, words_index

TILE_W, TILE_H = 8, 4  # pixel tile of one warp
MAPPINGS = ("ray", "pixel")


def _occluded_k(pyr, meta, top, nz, nw, origin, pitch, starts, ends, out):
    r = cuda.grid(1)
    if r < starts.shape[0]:
        # the answer guards a store (one back edge in the walk, ``_rays_kernel``)
        out[r] = False
        if T.occluded_row(pyr, meta, top, nz, nw, origin, pitch, starts, ends, r):
            out[r] = True


def _first_hit_k(pyr, meta, top, nz, nw, origin, pitch, origins, directions, t_max, t_out, vox):
    r = cuda.grid(1)
    if r < origins.shape[0]:
        hit, t, i, j, k = T.first_hit_row(pyr, meta, top, nz, nw, origin, pitch, origins,
                                          directions, t_max, r)
        t_out[r] = t
        vox[r, 0] = i
        vox[r, 1] = j
        vox[r, 2] = k


def _fill_k(a, value):
    i = cuda.grid(1)
    if i < a.shape[0]:
        a[i] = value


def _raster_faces_k(cam, verts, faces, uv, alpha, threshold, n_alpha, keys, width, height, split,
                    entries, queue):
    """One thread per face: the pixels of a small box tested here, a large
    box queued as tiles.  The block reserves its faces' entries and tiles
    with one global atomic add (each face adds to a shared tally first), so
    a scene with many large faces does not serialize on the counter."""
    tally = cuda.shared.array(2, int64)      # the block's reservation, then its base
    if cuda.threadIdx.x == 0:
        tally[0] = 0
    cuda.syncthreads()
    f = cuda.grid(1)
    mine = -1
    x0 = 0
    x1 = -1
    y0 = 0
    y1 = -1
    if f < faces.shape[0]:
        s, x0, x1, y0, y1 = V.face_screen(cam, verts, faces, f, width, height)
        if x1 >= x0:
            if split != 0 and (x1 - x0 + 1) * (y1 - y0 + 1) > V.BIG_BOX:
                mine = cuda.atomic.add(tally, 0, V.queue_value(x0, x1, y0, y1))
            else:
                V.raster_face(cam, verts, faces, uv, alpha, threshold, n_alpha, f, s, x0, x1, y0,
                              y1, keys, width, height)
    cuda.syncthreads()
    if cuda.threadIdx.x == 0 and tally[0] != 0:
        tally[1] = cuda.atomic.add(queue, 0, tally[0])
    cuda.syncthreads()
    if mine >= 0:
        V.write_entry(entries, tally[1] + mine, f, x0, x1, y0, y1)


def _raster_tiles_k(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, queue, keys, width,
                    height):
    """The queued tiles, block by block over a fixed grid (the host never
    reads how many there are): a block's threads share a tile's pixels."""
    total = queue[0]
    n_entries = total >> V.QUEUE_SHIFT
    tiles = total & V.QUEUE_TILES
    tile = cuda.blockIdx.x
    while tile < tiles:
        lane = cuda.threadIdx.x
        while lane < V.TILE_PIXELS:
            V.raster_tile(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, n_entries,
                          tile, lane, keys, width, height)
            lane += cuda.blockDim.x
        tile += cuda.gridDim.x


FRAME_PIXELS = 128      # pixels of one ray block at most: 8 x 4 R, R <= 4


def _setup_kernel(setup):
    """A renderer's per-pixel setup: pixel q's constant part into column q
    of ``state`` (global memory, structure of arrays), whether a triangle
    covers it into ``flags``, its count cleared; also the next frame's
    visibility buffer and the raster queue (consumed by now) cleared."""
    def setup_k(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                width, height, seed, state, flags, counts, queue, next_keys):
        q = cuda.grid(1)
        if q < width * height:
            ok = setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin,
                       pitch, width, height, seed, q, state, q)
            flags[q] = 1 if ok else 0
            counts[q] = 0
            next_keys[q] = V.EMPTY_KEY
            if q == 0:
                queue[0] = 0
    return setup_k


def _rays_kernel(sample, loop):
    """A renderer's rays: blocks of 8 x 4 R pixels x D sample lanes (a warp
    is one lane of an 8 x 4 tile: coherent rays fetching the same column
    words); block z picks the chunk of ``chunk`` samples the block traces,
    each lane one sample of it, or with ``loop`` every D-th.  A lit sample
    adds one to its pixel's count (one atomic add; the loop adds its lane's
    count once).

    The walk's answer guards the atomic add and nothing else: the walk then
    compiles (ptxas, sm_90) to a loop with ONE back edge, where the lanes
    that took different steps meet again before the next one.  Where both
    answers join first (a count, then one add), the loop gets four back
    edges, the lanes of a warp part at the first divergent step and walk
    alone from there: the pass took 2.0x (hierarchical, 128 spp) to 8.4x
    (flat, 1 spp) as long (H100, knot 128^3, same process; bench/RESULTS.md
    "One back edge").  The lint checks the back edges (``lint.py``); the
    ``loop`` kernel still has four (its lanes' samples join at the loop),
    so ``mapping="pixel"`` is the slower schedule.

    Registers (sm_90): the walk needs about 95; a loop over samples lets
    the compiler hoist each sample's loop-invariant loads (the light, the
    pixel's frame: some 20 doubles) out of the loop and keep them live
    across the walk; a block-scope fence per sample (``threadfence_block``:
    no wait, only ordering) forbids that."""
    def rays(pyr, meta, top, nz, nw, light_g, params, width, height, samples, chunk, state,
             flags, counts):
        px = cuda.blockIdx.x * TILE_W + cuda.threadIdx.x
        py = cuda.blockIdx.y * cuda.blockDim.y + cuda.threadIdx.y
        if px < width and py < height:
            q = py * width + px
            if flags[q] != 0:
                lane = cuda.threadIdx.z
                k0 = cuda.blockIdx.z * chunk
                k1 = min(k0 + chunk, samples)
                if loop:
                    n = 0
                    for k in range(k0 + lane, k1, cuda.blockDim.z):
                        cuda.threadfence_block()
                        if sample(pyr, meta, top, nz, nw, light_g, params, state, q, k):
                            n += 1
                    if n > 0:
                        cuda.atomic.add(counts, q, n)
                elif k0 + lane < k1:
                    if sample(pyr, meta, top, nz, nw, light_g, params, state, q, k0 + lane):
                        cuda.atomic.add(counts, q, 1)
    return rays


def _finish_kernel(finish):
    """A renderer's colours: pixel q from its count of seen samples."""
    def finish_k(samples, params, state, flags, counts, image, visible, width, height):
        q = cuda.grid(1)
        if q < width * height:
            finish(q, flags[q] != 0, counts[q], samples, state, q, params, image, visible)
    return finish_k


@jit
def _ao_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch, width,
              height, seed, q, state, c):
    return V.ao_setup(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width,
                      height, seed, q, state, c)


@jit
def _ao_free(pyr, meta, top, nz, nw, light_g, params, state, c, k):
    return V.ao_free(pyr, meta, top, nz, nw, params, state, c, k)


# the renderers' kernels after the raster: setup, rays (one sample per lane,
# a loop per lane), colours
_FRAMES = {
    "shadow": (_setup_kernel(V.pixel_setup),
               [_rays_kernel(V.sample_visible, lp) for lp in (False, True)],
               _finish_kernel(V.pixel_finish)),
    "ao": (_setup_kernel(_ao_setup), [_rays_kernel(_ao_free, lp) for lp in (False, True)],
           _finish_kernel(V.ao_finish)),
}


_KERNELS = {}


def rays_cap(slots):
    """The register cap of a renderer pass's rays kernel for ``slots``
    (pixels x samples) ray slots: ``config.trace_max_registers_many`` from
    ``config.trace_many_rays`` on, else ``config.trace_max_registers``.
    Measured on an H100 (knot and tree, 128^3 and 1024^3, 1024 x 768): a
    64-register cap (8 blocks of 128 threads per multiprocessor instead of 5)
    made passes of 12.6 M and 100 M slots 15-20 % faster and the 0.8 M-slot
    knot pass at 1 spp 1.5x slower (0.30 against 0.47 ms); the threshold
    lies between."""
    many = int(config.trace_max_registers_many)
    if many and slots >= config.trace_many_rays:
        return many
    return int(config.trace_max_registers)


def kernels(cap=None):
    """The compiled kernels for a register cap of the ray walks' kernels
    (default ``config.trace_max_registers``; 0: the compiler's choice)."""
    cap = int(config.trace_max_registers if cap is None else cap)
    k = _KERNELS.get(cap)
    if k is None:
        capped = kernel_jit(max_registers=cap) if cap else kernel_jit
        k = _KERNELS[cap] = dict(
            occluded=capped(_occluded_k), first_hit=capped(_first_hit_k),
            fill=kernel_jit(_fill_k), raster_faces=kernel_jit(_raster_faces_k),
            raster_tiles=kernel_jit(_raster_tiles_k))
        for name, (setup, (one, loop), finish) in _FRAMES.items():
            k[name + "_setup"] = kernel_jit(setup)
            k[name + "_ray"] = capped(one)
            k[name + "_pixel"] = capped(loop)
            k[name + "_finish"] = kernel_jit(finish)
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

class FrameBuffers:
    """The device arrays a renderer keeps for a sequence of frames (see
    ``backends/cpu/trace.py``): two visibility buffers, the raster queue
    (``entries`` and its packed counter ``queue``), the per-pixel state
    (``state_rows`` doubles a pixel: 120 bytes for the shadows, 136 for AO;
    94 MB at 1024 x 768), coverage flags and sample counts, the outputs and
    the constants."""

    def __init__(self, device, width, height, n_faces, state_rows, n_consts):
        self.dev = get_device(_index(device))
        n = width * height
        with self.dev.gpu:
            self.keys = cuda.to_device(np.full((2, n), V.EMPTY_KEY, np.int64))
            self.key_views = (self.keys[0], self.keys[1])
            self.entries = cuda.device_array((max(n_faces, 1), V.ENTRY), np.int64)
            self.queue = cuda.to_device(np.zeros(1, np.int64))
            self.state = alloc(self.dev, (state_rows, max(n, 1)), np.float64,
                               "the renderer's per-pixel state")
            self.flags = cuda.device_array(max(n, 1), np.int32)
            self.counts = cuda.device_array(max(n, 1), np.int32)
            self.image = cuda.device_array((n, 3), np.float32)
            self.visible = cuda.device_array(n, np.float32)
            self.consts = cuda.to_device(np.zeros(n_consts))
        self.split = 1 if n_faces < V.QUEUE_MAX_FACES else 0

    def arrays(self):
        """Every array, to check that none is reallocated."""
        return (self.keys, self.entries, self.queue, self.state, self.flags, self.counts,
                self.image, self.visible, self.consts)


def frame_buffers(device, width, height, n_faces, state_rows, n_consts):
    return FrameBuffers(device, width, height, n_faces, state_rows, n_consts)


def to_device(device, *arrays):
    """Fresh device copies of a scene's constant arrays (kept by the scene)."""
    dev = get_device(_index(device))
    with dev.gpu:
        return tuple(cuda.to_device(np.ascontiguousarray(a)) for a in arrays)


def upload(dst, host):
    """Copy host values into a resident device array, in place: an
    asynchronous copy on the default stream (ordered with the launches; the
    pageable source is staged at once, so neither the host waits for the
    GPU nor may a later change of ``host`` reach an earlier frame)."""
    dst.copy_to_device(np.ascontiguousarray(host, dst.dtype), stream=cuda.default_stream())


def host(a):
    return a.copy_to_host()


def copy_words(dst, src):
    """Copy grid words (same shape, on this device) into resident words."""
    d, s = raw(dst), raw(src)
    if s.size:
        d.copy_to_device(s)


def events(device, n):
    """n reusable CUDA events (a frame's passes are timed between them on
    the stream: no wait inside the frame)."""
    with get_device(_index(device)).gpu:
        return [cuda.event() for _ in range(n)]


def record(ev):
    ev.record()


def elapsed(a, b):
    """Seconds from event a to event b (both complete)."""
    return a.elapsed_time(b) / 1e3


def level_arrays(flat, meta, origin, pitch, device):
    """``(pyr, meta, origin, pitch)`` of a resident pyramid whose levels are
    the back-to-back words of ``flat`` (grid words on this device)."""
    dev = get_device(_index(device))
    with dev.gpu:
        return raw(flat), cuda.to_device(meta), cuda.to_device(origin), cuda.to_device(pitch)


def rebuild_levels(levels):
    """Levels 1.. of the xy-mip pyramid from level 0, in place: one launch
    per level."""
    for k in range(1, len(levels)):
        mip_xy(levels[k - 1], levels[k])


def clear_keys(buf, slot):
    keys = buf.key_views[slot]
    t = config.trace_threads
    with buf.dev.gpu:
        launch(buf.dev, kernels()["fill"], blocks(keys.shape[0], t), t, keys, V.EMPTY_KEY)


def reset_queue(buf):
    with buf.dev.gpu:
        launch(buf.dev, kernels()["fill"], 1, 1, buf.queue, 0)


def raster(buf, slot, cam, verts, faces, uv, alpha, threshold, n_alpha, width, height):
    """Device (H*W,) int64 visibility keys into the (cleared) ``buf.keys[slot]``
    (see ``backends/cpu/trace.py``): two launches, one thread per face, then
    the queued tiles of the large faces over a fixed grid of blocks."""
    keys = buf.key_views[slot]
    nf = faces.shape[0]
    t = config.trace_threads
    dev = buf.dev
    k = kernels()
    th = np.float32(threshold)
    with dev.gpu:
        launch(dev, k["raster_faces"], blocks(nf, t), t, cam, verts, faces, uv, alpha, th,
               n_alpha, keys, width, height, buf.split, buf.entries, buf.queue)
        launch(dev, k["raster_tiles"], 2 * dev.grid_blocks, t, cam, verts, faces, uv, alpha, th,
               n_alpha, buf.entries, buf.queue, keys, width, height)
    return keys


def schedule(samples, mapping=None, chunk=None):
    """The rays kernel's block ``(8, 4 R, D)`` and ``(chunk, chunks)``:
    D = the largest power of two <= min(warps, samples) sample lanes (warps
    = ``config.trace_threads`` / 32), R = warps / D tiles of 8 x 4 pixels
    (at most 4).  ``mapping="ray"`` (default ``config.trace_mapping``): one
    shadow ray per thread, a block per D samples of its pixels (``chunk`` =
    D); ``"pixel"``: each lane loops over its pixel's samples, ``chunk`` per
    block (default all of them)."""
    mapping = mapping or config.trace_mapping
    if mapping not in MAPPINGS:
        raise ValueError(f"`mapping` must be one of {MAPPINGS}, got {mapping!r}")
    warps = max(1, config.trace_threads // 32)
    lanes = 1
    while lanes * 2 <= min(warps, samples):
        lanes *= 2
    rows = max(1, min(warps // lanes, FRAME_PIXELS // (TILE_W * TILE_H)))
    if mapping == "ray":
        chunk = lanes
    else:
        chunk = samples if chunk is None else max(1, min(int(chunk), samples))
    return (TILE_W, TILE_H * rows, lanes), chunk, -(-samples // chunk)


def _frame(name, buf, slot, p, cam, light, light_g, verts, faces, uv, texture, colours, params,
           width, height, samples, seed, mapping=None, chunk=None):
    """A renderer's pass after the raster: three launches (setup, rays,
    colours), no host round trip, nothing allocated."""
    mapping = mapping or config.trace_mapping
    block, chunk, n_chunks = schedule(samples, mapping, chunk)
    grid = (blocks(width, block[0]), blocks(height, block[1]), n_chunks)
    n = width * height
    t = config.trace_threads
    k = kernels()
    rays = kernels(rays_cap(n * samples))[f"{name}_{mapping}"]
    dev = buf.dev
    with dev.gpu:
        launch(dev, k[f"{name}_setup"], blocks(n, t), t, cam, light, verts, faces, uv, texture,
               colours, buf.key_views[slot], params, p.origin, p.pitch, width, height, seed,
               buf.state, buf.flags, buf.counts, buf.queue, buf.key_views[1 - slot])
        launch(dev, rays, grid, block, p.pyr, p.meta, p.top, p.nz, p.nw,
               light_g, params, width, height, samples, chunk, buf.state, buf.flags, buf.counts)
        launch(dev, k[f"{name}_finish"], blocks(n, t), t, samples, params, buf.state, buf.flags,
               buf.counts, buf.image, buf.visible, width, height)
    return buf.image, buf.visible


def shadow_frame(buf, slot, p, cam, light, light_g, verts, faces, uv, texture, colours, params,
                 width, height, spp, seed, chunks=None, mapping=None, chunk=None):
    """The shadow pass over ``buf.keys[slot]`` (``_frame``: setup, rays,
    colours) into ``buf.image`` /
    ``buf.visible`` (device arrays).  ``chunks`` (a CPU progress bar) is
    ignored; ``mapping`` and ``chunk`` pick the schedule (``schedule``)."""
    return _frame("shadow", buf, slot, p, cam, light, light_g, verts, faces, uv,
                  texture, colours, params, width, height, spp, seed, mapping, chunk)


def ao_frame(buf, slot, p, cam, verts, faces, uv, texture, colours, params, width, height, rays,
             seed, chunks=None, mapping=None, chunk=None):
    """The ambient-occlusion pass (as ``shadow_frame``)."""
    return _frame("ao", buf, slot, p, cam, cam, cam, verts, faces, uv, texture,
                  colours, params, width, height, rays, seed, mapping, chunk)


def synchronize(device):
    dev = get_device(_index(device))
    with dev.gpu:
        cuda.synchronize()


__all__ = ["pack", "occluded", "first_hit", "frame_buffers", "raster", "shadow_frame",
           "ao_frame", "schedule", "to_device", "upload", "kernels", "MAPPINGS", "synchronize",
           "words_index"]


def ptx_signatures(everything=False):
    """The ray and renderer kernels for the PTX lint (``lint.py``): no local
    memory (the walk's state is a dozen scalars, a pixel's state is in
    global memory)."""
    from numba import types as t

    def A(dt, nd):
        return t.Array(dt, nd, "C")
    P, M, F1, F2, I = A(t.uint32, 1), A(t.int64, 2), A(t.float64, 1), A(t.float64, 2), t.int64
    I1, I2, N1 = A(t.int64, 1), A(t.int64, 2), A(t.int32, 1)
    mesh = (F1, F2, I2, A(t.float64, 3), A(t.float32, 2), t.float32, I)   # cam .. n_alpha
    setup = (F1, F1, F2, I2, A(t.float64, 3), A(t.uint8, 3), F2, I1, F1, F1, F1, I, I, I, F2, N1,
             N1, I1, I1)
    rays = (P, M, I, I, I, F1, F1, I, I, I, I, F2, N1, N1)
    finish = (I, F1, F2, N1, N1, A(t.float32, 2), A(t.float32, 1), I, I)
    k = kernels()
    out = [
        ("occluded", k["occluded"], (P, M, I, I, I, F1, F1, F2, F2, A(t.boolean, 1)), "walk"),
        ("first_hit", k["first_hit"], (P, M, I, I, I, F1, F1, F2, F2, F1, F1, A(t.int64, 2)),
         "walk"),
        ("fill", k["fill"], (I1, I), None),
        ("raster_faces", k["raster_faces"], mesh + (I1, I, I, I, I2, I1), None),
        ("raster_tiles", k["raster_tiles"], mesh + (I2, I1, I1, I, I), None),
    ]
    many = kernels(config.trace_max_registers_many)
    for name in _FRAMES:
        out += [(f"{name}_setup", k[f"{name}_setup"], setup, None),
                (f"{name}_rays_ray", k[f"{name}_ray"], rays, "walk"),
                (f"{name}_rays_ray_many", many[f"{name}_ray"], rays, "walk"),
                (f"{name}_rays_pixel", k[f"{name}_pixel"], rays, None),
                (f"{name}_finish", k[f"{name}_finish"], finish, None)]
    return out
