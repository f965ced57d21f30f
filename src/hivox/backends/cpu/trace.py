"""CPU drivers of the ray queries and the renderers (shadows, AO): Numba
``njit(parallel=True)`` loops around the shared per-ray and per-pixel bodies
of :mod:`hivox._kernels.traverse` and :mod:`hivox._kernels.vbuffer`.

Everything here is scheduling; rays are independent, so ``prange`` over them
needs no synchronisation, and the visibility raster's depth test is the
shared ``atomic_min_i64`` of :mod:`hivox._kernels.atomics`.
"""

import time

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
    for r_ in prange(starts.shape[0]):
        r = np.int64(r_)
        out[r] = T.occluded_row(pyr, meta, top, nz, nw, origin, pitch, starts, ends, r)


@pjit
def _first_hit(pyr, meta, top, nz, nw, origin, pitch, origins, directions, t_max, t_out, vox):
    for r_ in prange(origins.shape[0]):
        r = np.int64(r_)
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


# ------------------------------------------------------------ frame buffers

class FrameBuffers:
    """The arrays a renderer keeps for a sequence of frames (allocated once):
    two visibility buffers ``keys`` (a frame rasterizes into one while
    clearing the other), the raster queue's ``boxes`` / ``entries``, the
    per-pixel ``state`` and the ``image`` / ``visible`` outputs, and one
    float64 array ``consts`` for the scene's camera, light and shading
    constants (the front end keeps views of it)."""

    def __init__(self, width, height, n_faces, state_rows, n_consts):
        n = width * height
        self.keys = np.full((2, n), V.EMPTY_KEY, np.int64)
        self.key_views = (self.keys[0], self.keys[1])
        self.boxes = np.zeros((max(n_faces, 1), 4), np.int64)
        self.entries = np.zeros((max(n_faces, 1), V.ENTRY), np.int64)
        self.state = np.zeros((state_rows, n))
        self.image = np.zeros((n, 3), np.float32)
        self.visible = np.zeros(n, np.float32)
        self.consts = np.zeros(n_consts)

    def arrays(self):
        """Every array, to check that none is reallocated."""
        return (self.keys, self.boxes, self.entries, self.state, self.image, self.visible,
                self.consts)


def frame_buffers(device, width, height, n_faces, state_rows, n_consts):
    return FrameBuffers(width, height, n_faces, state_rows, n_consts)


def to_device(device, *arrays):
    """The scene's constant arrays as the kernels take them (host memory)."""
    return tuple(np.ascontiguousarray(a) for a in arrays)


def upload(dst, host):
    """Copy host values into a resident array, in place."""
    dst[...] = host


def synchronize(device):
    """Nothing to wait for: the CPU drivers return when done."""


def host(a):
    return a


def copy_words(dst, src):
    """Copy grid words (same shape, on this device) into resident words."""
    dst[...] = src


class _Mark:
    __slots__ = ("t",)


def events(device, n):
    """n reusable timing marks (a frame's passes are timed between them)."""
    return [_Mark() for _ in range(n)]


def record(mark):
    mark.t = time.perf_counter()


def elapsed(a, b):
    """Seconds from mark a to mark b."""
    return b.t - a.t


def level_arrays(flat, meta, origin, pitch, device):
    """``(pyr, meta, origin, pitch)`` of a resident pyramid whose levels are
    the back-to-back words of ``flat`` (see :mod:`hivox._kernels.traverse`)."""
    return flat, np.ascontiguousarray(meta), np.ascontiguousarray(origin), \
        np.ascontiguousarray(pitch)


def rebuild_levels(levels):
    """Levels 1.. of the xy-mip pyramid from level 0, in place (lists of
    words)."""
    from .words import mip_xy
    for k in range(1, len(levels)):
        mip_xy(levels[k - 1], levels[k])


# --------------------------------------------------------- visibility buffer

@jit
def _face(cam, verts, faces, uv, alpha, threshold, n_alpha, keys, width, height, boxes, f):
    s, x0, x1, y0, y1 = V.face_screen(cam, verts, faces, f, width, height)
    boxes[f, 0] = x0
    boxes[f, 1] = x1
    boxes[f, 2] = y0
    boxes[f, 3] = y1
    if x1 >= x0 and (x1 - x0 + 1) * (y1 - y0 + 1) <= V.BIG_BOX:
        V.raster_face(cam, verts, faces, uv, alpha, threshold, n_alpha, f, s, x0, x1, y0, y1, keys,
                      width, height)


@pjit
def _raster_faces(cam, verts, faces, uv, alpha, threshold, n_alpha, keys, width, height, boxes):
    for f_ in prange(faces.shape[0]):
        f = np.int64(f_)
        _face(cam, verts, faces, uv, alpha, threshold, n_alpha, keys, width, height, boxes, f)


@jit
def _queue(boxes, n_faces, entries):
    """The faces with a box larger than BIG_BOX as queue entries, in face
    order: ``(entries, tiles)``."""
    count = 0
    for f in range(n_faces):
        x0 = boxes[f, 0]
        x1 = boxes[f, 1]
        y0 = boxes[f, 2]
        y1 = boxes[f, 3]
        if x1 >= x0 and (x1 - x0 + 1) * (y1 - y0 + 1) > V.BIG_BOX:
            V.write_entry(entries, count, f, x0, x1, y0, y1)
            count += V.queue_value(x0, x1, y0, y1)
    return count >> V.QUEUE_SHIFT, count & V.QUEUE_TILES


@jit
def _tile(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, n_entries, tile, keys,
          width, height):
    for lane in range(V.TILE_PIXELS):
        V.raster_tile(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, n_entries, tile,
                      lane, keys, width, height)


@pjit
def _raster_tiles(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, n_entries, tiles,
                  keys, width, height):
    for t_ in prange(tiles):
        t = np.int64(t_)
        _tile(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, n_entries, t, keys,
              width, height)


def clear_keys(buf, slot):
    buf.keys[slot].fill(V.EMPTY_KEY)


def reset_queue(buf):
    """Nothing to reset: the CPU queue is rebuilt by every raster."""


def raster(buf, slot, cam, verts, faces, uv, alpha, threshold, n_alpha, width, height):
    """Min every face's fragments into the (cleared) keys ``buf.keys[slot]``:
    (quantized depth << 32) | face per pixel, EMPTY_KEY where no triangle
    covers the pixel centre (nearest depth wins, ties lowest face).  Small
    boxes by one thread per face, large ones as tiles."""
    keys = buf.key_views[slot]
    nf = faces.shape[0]
    if nf == 0:
        return keys
    th = np.float32(threshold)
    _raster_faces(cam, verts, faces, uv, alpha, th, n_alpha, keys, width, height, buf.boxes)
    n_entries, tiles = _queue(buf.boxes, nf, buf.entries)
    if tiles:
        _raster_tiles(cam, verts, faces, uv, alpha, th, n_alpha, buf.entries, n_entries, tiles,
                      keys, width, height)
    return keys


# ------------------------------------------------------------ renderers

@jit
def _shadow_pixel(pyr, meta, top, nz, nw, cam, light, light_g, verts, faces, uv, texture, colours,
                  keys, params, origin, pitch, width, height, spp, seed, state, image, visible,
                  next_keys, q):
    ok = V.pixel_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                       width, height, seed, q, state, q)
    n = 0
    if ok:
        n = V.pixel_count(pyr, meta, top, nz, nw, light_g, params, state, q, 0, spp, 1)
    V.pixel_finish(q, ok, n, spp, state, q, params, image, visible)
    next_keys[q] = V.EMPTY_KEY


@pjit
def _shadow_frame(pyr, meta, top, nz, nw, cam, light, light_g, verts, faces, uv, texture, colours,
                  keys, params, origin, pitch, width, height, spp, seed, state, image, visible,
                  next_keys, q0, q1):
    for q_ in prange(q0, q1):
        q = np.int64(q_)
        _shadow_pixel(pyr, meta, top, nz, nw, cam, light, light_g, verts, faces, uv, texture,
                      colours, keys, params, origin, pitch, width, height, spp, seed, state,
                      image, visible, next_keys, q)


@jit
def _ao_pixel(pyr, meta, top, nz, nw, cam, verts, faces, uv, texture, colours, keys, params,
              origin, pitch, width, height, rays, seed, state, image, visible, next_keys, q):
    ok = V.ao_setup(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width,
                    height, seed, q, state, q)
    n = 0
    if ok:
        n = V.ao_count(pyr, meta, top, nz, nw, params, state, q, 0, rays, 1)
    V.ao_finish(q, ok, n, rays, state, q, params, image, visible)
    next_keys[q] = V.EMPTY_KEY


@pjit
def _ao_frame(pyr, meta, top, nz, nw, cam, verts, faces, uv, texture, colours, keys, params,
              origin, pitch, width, height, rays, seed, state, image, visible, next_keys, q0, q1):
    for q_ in prange(q0, q1):
        q = np.int64(q_)
        _ao_pixel(pyr, meta, top, nz, nw, cam, verts, faces, uv, texture, colours, keys, params,
                  origin, pitch, width, height, rays, seed, state, image, visible, next_keys, q)


def _bands(n, width, chunks):
    """One parallel region, or bands of rows when a progress bar wants steps."""
    step = max(width * 8, 1) if chunks else n
    ranges = [(a, min(a + step, n)) for a in range(0, n, step)]
    return chunks(ranges) if chunks else ranges


def shadow_frame(buf, slot, p, cam, light, light_g, verts, faces, uv, texture, colours, params,
                 width, height, spp, seed, chunks=None, **launch):
    """The shadow pass over ``buf.keys[slot]`` into ``buf.image`` /
    ``buf.visible``; clears the other keys (the next frame's).  ``chunks``
    wraps the pixel-range iterator (a progress bar); ``launch`` (the CUDA
    schedule's options) is ignored."""
    keys, nxt = buf.key_views[slot], buf.key_views[1 - slot]
    for q0, q1 in _bands(width * height, width, chunks):
        _shadow_frame(p.pyr, p.meta, p.top, p.nz, p.nw, cam, light, light_g, verts, faces, uv,
                      texture, colours, keys, params, p.origin, p.pitch, width, height, spp, seed,
                      buf.state, buf.image, buf.visible, nxt, q0, q1)
    return buf.image, buf.visible


def ao_frame(buf, slot, p, cam, verts, faces, uv, texture, colours, params, width, height, rays,
             seed, chunks=None, **launch):
    """The ambient-occlusion pass (as ``shadow_frame``)."""
    keys, nxt = buf.key_views[slot], buf.key_views[1 - slot]
    for q0, q1 in _bands(width * height, width, chunks):
        _ao_frame(p.pyr, p.meta, p.top, p.nz, p.nw, cam, verts, faces, uv, texture, colours, keys,
                  params, p.origin, p.pitch, width, height, rays, seed, buf.state, buf.image,
                  buf.visible, nxt, q0, q1)
    return buf.image, buf.visible


@pjit
def _compose(cam, light, verts, faces, uv, texture, colours, keys, params, width, height,
             vis, image):
    for q_ in prange(width * height):
        q = np.int64(q_)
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
    for n_ in prange(pixels.shape[0]):
        n = np.int64(n_)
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


@pjit
def _ao_rays(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width, height,
             seed, pixels, rays, state, points, normals, starts, ends):
    for n_ in prange(pixels.shape[0]):
        n = np.int64(n_)
        V.ao_pixel_rays(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                        width, height, seed, pixels[n], rays, state, n, points, normals, starts,
                        ends, n * rays)


def ao_rays(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width, height,
            rays, seed, pixels):
    """The exact AO segments the renderer traces for covered ``pixels``:
    surface points and normals (world), starts and ends in GRID UNITS."""
    n = pixels.shape[0] * rays
    points = np.zeros((n, 3))
    normals = np.zeros((n, 3))
    starts = np.zeros((n, 3))
    ends = np.zeros((n, 3))
    if n:
        state = np.zeros((V.AO_STATE, pixels.shape[0]))
        _ao_rays(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width,
                 height, seed, pixels, rays, state, points, normals, starts, ends)
    return points, normals, starts, ends


@pjit
def _hemisphere(params, seed, normals, rays, out):
    for p_ in prange(normals.shape[0]):
        p = np.int64(p_)
        V.hemisphere_row(params, seed, normals, p, rays, out)


def hemisphere(params, seed, normals, rays):
    """(P * rays, 3) unit directions: the AO renderer's sampling around each
    unit normal (rows p * rays ..), point p jittered as pixel p."""
    out = np.zeros((normals.shape[0] * rays, 3))
    if out.shape[0]:
        _hemisphere(params, seed, np.ascontiguousarray(normals, np.float64), rays, out)
    return out
