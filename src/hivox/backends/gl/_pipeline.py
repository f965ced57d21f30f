"""The GL voxelization passes: geometry on the GPU, tiles, draws, readback and
the hierarchy passes.

A pass renders one TILE of the grid (all of it when it fits the GL limits)
into an r32ui 3D image of the tile's words, texel (w, j, i) = word w of
column (i, j), so that ``glGetTexImage`` returns BitGrid's ``words[i, j, w]``
order.  By default the viewport is an attachment-less framebuffer and
fragments write the image with ``imageAtomicOr``, never a colour; the
paper's writer (``writer="logic-op"``) renders colour masks into layered
RGBA32UI targets with the OR logic op and a compute pass ORs them into the
image (:class:`LogicOpTargets`).  Depth test, face culling and blending are
off.  A grid larger than the limits (3D texture size, viewport
size, ``TILE_BYTES``) is cut into tiles, each rendered from the whole
geometry with the projection shifted; the fragment rules use global grid
coordinates, so the tiles' words are exactly those of one big pass.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterable
from typing import Any

import numpy as np

from . import _context as C
from ..._typing import ConservativeRaster, GLWriter, Sampling

WORD_BITS = 32
#: most bytes of words one tile may hold on the GPU
TILE_BYTES = 1 << 30
#: margin (pixels) by which footprints are grown beyond what the fill rule
#: and the rasterizer's vertex snapping (1/256 pixel) can lose
EPS = 1.0 / 16.0

SAMPLINGS = ("exact", "raster")
CONSERVATIVE_RASTERS = ("auto", "nv", "dilate")
WRITERS = ("atomic", "logic-op")
#: depth bits per render target of the logic-op writer (RGBA32UI)
TARGET_BITS = 128
#: most render targets the logic-op writer binds (the driver may allow fewer);
#: deeper grids are rendered in chunks of TARGET_BITS * targets
MAX_TARGETS = 8


class Options:
    """How a pass runs.

    sampling : "exact" | "raster"
        For the sampling methods: "exact" grows each projected triangle by
        EPS and applies the CPU's fragment rule in double precision in the
        fragment shader (bit-for-bit the CPU's voxels up to floating-point
        ties); "raster" is the paper's pipeline as it stands (the
        rasterizer's fill rule picks the pixels, a float depth the voxel).
    empty_fragment : bool
        Replace the fragment shader by an empty one (the paper's Table 1
        experiment; nothing is written).
    conservative_raster : "auto" | "nv" | "dilate"
        For the conservative method and lines: GL_NV_conservative_raster
        ("auto": when the driver offers it and the grid's longest side is
        below NV_AUTO_BELOW, where it is the faster) or the geometry-shader
        dilation of Hasselgren et al.
    writer : "atomic" | "logic-op"
        How fragments write their bits: ``imageAtomicOr`` into the words
        image, or the paper's writer: masks in up to 8 RGBA32UI render
        targets (layer = projection) merged by the OR logic op, then a
        compute pass ORs the three projections' grids into the words
        (triangles only; points and lines always use atomics).
    rasterizer_discard : bool
        Stop after the geometry shader (timing experiments).
    tile : None or (tx, ty, tz)
        Largest tile, below the GL limits (tests use it to exercise tiling).
    timer : None or list
        When a list, the GPU time (ns, GL timer queries) of each tile's pass
        (clear + draw) is appended to it.
    """

    __slots__ = ("sampling", "empty_fragment", "conservative_raster", "writer",
                 "rasterizer_discard", "tile", "timer")

    sampling: Sampling
    empty_fragment: bool
    conservative_raster: ConservativeRaster
    writer: GLWriter
    rasterizer_discard: bool
    tile: tuple[int, ...] | None
    timer: list[int | None] | None

    def __init__(self, sampling: Sampling = "exact", empty_fragment: bool = False,
                 conservative_raster: ConservativeRaster = "auto", writer: GLWriter = "atomic",
                 rasterizer_discard: bool = False, tile: Iterable[int] | None = None,
                 timer: list[int | None] | None = None) -> None:
        if sampling not in SAMPLINGS:
            raise ValueError(f"`sampling` must be one of {SAMPLINGS}, got {sampling!r}")
        if conservative_raster not in CONSERVATIVE_RASTERS:
            raise ValueError(f"`conservative_raster` must be one of {CONSERVATIVE_RASTERS}, "
                             f"got {conservative_raster!r}")
        if writer not in WRITERS:
            raise ValueError(f"`writer` must be one of {WRITERS}, got {writer!r}")
        if tile is not None:
            tile = tuple(int(t) for t in tile)
            if len(tile) != 3 or min(tile) < 1:
                raise ValueError(f"`tile` must be three positive integers, got {tile!r}")
        self.sampling = sampling
        self.empty_fragment = bool(empty_fragment)
        self.conservative_raster = conservative_raster
        self.writer = writer
        self.rasterizer_discard = bool(rasterizer_discard)
        self.tile = tile
        self.timer = timer

    def replace(self, **kw: Any) -> Options:
        d = {k: getattr(self, k) for k in self.__slots__}
        d.update(kw)
        return Options(**d)


# ------------------------------------------------------------ geometry

class Geometry:
    """Vertices (float64) and optional indices, per-corner texture
    coordinates and alpha image, uploaded to the GPU.

    ``origin``/``pitch`` place the grid: the vertex shader maps a vertex to
    grid units as ``(p - origin) / pitch`` in double precision (the host
    passes (0, 0, 0) and (1, 1, 1) when it converted already, which is
    exact)."""

    def __init__(self, st, vertices, index=None, uv=None, alpha=None):
        ctx = st.ctx
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        if v.shape[0] >= 2 ** 32:
            raise ValueError(f"the GL backend takes fewer than 2^32 vertices, got {v.shape[0]}")
        self.st = st
        self.n_vertices = int(v.shape[0])
        self.vbo = ctx.buffer(v)
        self.ibo = None
        self.n_index = 0
        self.uv = None
        self.alpha = None
        self._vaos = {}
        try:
            if index is not None:
                self.ibo = ctx.buffer(np.ascontiguousarray(index, dtype=np.uint32))
                self.n_index = int(index.size)
            if uv is not None:
                u = np.ascontiguousarray(uv, dtype=np.float64)
                if u.nbytes > st.caps.max_ssbo_bytes:
                    raise ValueError(f"`uv` needs {u.nbytes} bytes of shader storage, more than this "
                                     f"driver's limit of {st.caps.max_ssbo_bytes}")
                self.uv = ctx.buffer(u)
            if alpha is not None:
                a = np.ascontiguousarray(alpha, dtype=np.float32)
                h, w = a.shape
                m = st.caps.max_texture
                if h > m or w > m:
                    raise ValueError(f"`texture` is {h}x{w}, larger than this driver's largest "
                                     f"texture ({m}x{m})")
                self.alpha = ctx.texture((w, h), 1, data=a, dtype="f4")
                self.alpha.filter = (0x2600, 0x2600)   # GL_NEAREST (texelFetch ignores it)
                self.alpha.repeat_x = True
                self.alpha.repeat_y = True
        except BaseException:
            self.release()
            raise

    def vao(self, prog):
        key = id(prog)
        vao = self._vaos.get(key)
        if vao is None:
            ctx = self.st.ctx
            if self.ibo is not None:
                vao = ctx.vertex_array(prog, [(self.vbo, "3f8", "in_pos")], index_buffer=self.ibo,
                                       index_element_size=4)
            else:
                vao = ctx.vertex_array(prog, [(self.vbo, "3f8", "in_pos")])
            self._vaos[key] = vao
        return vao

    def release(self):
        for vao in self._vaos.values():
            vao.release()
        self._vaos = {}
        for name in ("vbo", "ibo", "uv", "alpha"):
            obj = getattr(self, name, None)
            if obj is not None:
                obj.release()
                setattr(self, name, None)


# ------------------------------------------------------------ tiles

class Tile:
    """Voxels ``lo .. lo + size - 1`` of a grid (lo[2] a multiple of 32)."""

    __slots__ = ("lo", "size")

    def __init__(self, lo, size):
        self.lo = tuple(int(v) for v in lo)
        self.size = tuple(int(v) for v in size)

    @property
    def texture_size(self):
        """(width, height, depth) of the tile's words image: (words, ny, nx)."""
        return (-(-self.size[2] // WORD_BITS), self.size[1], self.size[0])

    def __repr__(self):
        return f"Tile(lo={self.lo}, size={self.size})"


def tile_limits(caps, shape, override=None):
    """Largest tile (tx, ty, tz) for a grid of ``shape`` on this driver."""
    m3 = caps.max_3d_texture
    vw, vh = caps.max_viewport
    tx, ty, tz = min(m3, vw), min(m3, vw, vh), min(WORD_BITS * m3, vh)
    if override is not None:
        tx, ty, tz = min(tx, override[0]), min(ty, override[1]), min(tz, override[2])
    nx, ny, nz = shape
    tx, ty = min(tx, nx), min(ty, ny)
    if nz > tz:
        tz = max(WORD_BITS, tz // WORD_BITS * WORD_BITS)
    else:
        tz = nz
    nw = -(-tz // WORD_BITS)
    tx = max(1, min(tx, TILE_BYTES // (4 * nw * ty)))
    return tx, ty, tz


def tiles(shape, limits):
    tx, ty, tz = limits
    out = []
    for x0 in range(0, shape[0], tx):
        for y0 in range(0, shape[1], ty):
            for z0 in range(0, shape[2], tz):
                out.append(Tile((x0, y0, z0), (min(tx, shape[0] - x0), min(ty, shape[1] - y0),
                                               min(tz, shape[2] - z0))))
    return out


def new_words_texture(st, tile):
    tex = st.ctx.texture3d(tile.texture_size, 1, dtype="u4")
    tex.filter = (0x2600, 0x2600)   # GL_NEAREST: integer textures are not filterable
    return tex


def dispatch(cs, count):
    """Run compute shader ``cs`` (64-wide groups, linear.glsl) over ``count`` items."""
    groups = max(1, -(-int(count) // 64))
    gx = min(groups, 65535)
    cs.run(gx, -(-groups // gx), 1)


def clear_texture(st, tex):
    cs = st.compute("clear.comp.glsl")
    tex.bind_to_image(0, read=False, write=True)
    cs["u_dst_size"].value = tex.size
    w, h, d = tex.size
    dispatch(cs, w * h * d)
    st.ctx.memory_barrier()


def read_tile(tex, tile, words):
    """Copy the tile's words image into its block of the host ``words``."""
    x0, y0, z0 = tile.lo
    tw, th, td = tex.size
    w0 = z0 // WORD_BITS
    whole = (tile.lo == (0, 0, 0) and words.shape == (td, th, tw))
    if whole and words.flags.c_contiguous and words.flags.writeable:
        tex.read_into(words)
        return
    buf = np.empty((td, th, tw), np.uint32)
    tex.read_into(buf)
    words[x0:x0 + td, y0:y0 + th, w0:w0 + tw] = buf


# ------------------------------------------------------------ draws

def _set(prog, name, value):
    u = prog.get(name, None)
    if u is not None:
        u.value = value


def _viewport(tile, three_axes):
    tx, ty, tz = tile.size
    if not three_axes:
        return (tx, ty)
    return (max(tx, ty), max(ty, tz))


# "auto" takes NV_conservative_raster only for grids whose longest side is
# below this: measured on an H100 (bench/RESULTS.md, OpenGL section) NV was
# 1.3-1.6x faster than the dilation at 128^3 on the three scenes, but slower
# on two of three at 256^3 and 512^3 and on all three at 1024^3 (spheres
# 31.1 against 8.3 ms).  Both give the same voxels.
NV_AUTO_BELOW = 256


def _use_nv(st, opts, shape):
    if opts.conservative_raster == "dilate":
        return False
    if opts.conservative_raster == "nv":
        if not st.caps.nv_conservative_raster:
            raise RuntimeError(f"conservative_raster='nv' needs GL_NV_conservative_raster, which "
                               f"{st.caps.renderer} does not offer; use 'auto' or 'dilate'")
        return True
    return st.caps.nv_conservative_raster and max(shape) < NV_AUTO_BELOW


def triangle_program(st, method, opts, use_alpha, shape, extra=()):
    """(program, writes clip distances, uses NV conservative raster) for a
    method code and a grid of ``shape``."""
    frag_empty = "empty.frag.glsl"
    if method == 0:
        nv = _use_nv(st, opts, shape)
        frag = frag_empty if opts.empty_fragment else "conservative.frag.glsl"
        return st.program("voxelize.vert.glsl", "conservative.geom.glsl", frag, list(extra)), True, nv
    defines = list(extra)
    if method == 1:
        defines.append("THREE_AXES")
    if use_alpha:
        defines.append("USE_ALPHA")
    if opts.sampling == "exact":
        frag = frag_empty if opts.empty_fragment else "sample.frag.glsl"
        return st.program("voxelize.vert.glsl", "sample.geom.glsl", frag, defines), True, False
    frag = frag_empty if opts.empty_fragment else "raster.frag.glsl"
    return st.program("voxelize.vert.glsl", "raster.geom.glsl", frag, defines), False, False


def _draw(st, prog, vao, mode, tile, tex, shape, viewport, placement, clip, nv,
          uniforms=(), textures=(), fbo=None, logic_op=False, discard=False):
    import moderngl
    ctx = st.ctx
    _set(prog, "u_shape", tuple(int(s) for s in shape))
    _set(prog, "u_tile_lo", tile.lo)
    _set(prog, "u_tile_size", tile.size)
    _set(prog, "u_viewport", (float(viewport[0]), float(viewport[1])))
    _set(prog, "u_origin", tuple(float(v) for v in placement[0]))
    _set(prog, "u_pitch", tuple(float(v) for v in placement[1]))
    for name, value in uniforms:
        _set(prog, name, value)
    if fbo is None:
        fbo = st.framebuffer(viewport)
    flags = moderngl.RASTERIZER_DISCARD if discard else moderngl.NOTHING
    with ctx.scope(fbo, enable_only=flags):
        ctx.viewport = (0, 0, int(viewport[0]), int(viewport[1]))
        tex.bind_to_image(0, read=True, write=True)
        for unit, t in textures:
            t.use(location=unit)
        if clip:
            for i in range(4):
                ctx.enable_direct(C.GL_CLIP_DISTANCE0 + i)
        if nv:
            ctx.enable_direct(C.GL_CONSERVATIVE_RASTERIZATION_NV)
        if logic_op:
            st.logic_op(True)
        try:
            vao.render(mode)
        finally:
            if logic_op:
                st.logic_op(False)
            if nv:
                ctx.disable_direct(C.GL_CONSERVATIVE_RASTERIZATION_NV)
            if clip:
                for i in range(4):
                    ctx.disable_direct(C.GL_CLIP_DISTANCE0 + i)
    ctx.memory_barrier()


def draw_triangles(st, geom, tile, tex, shape, method, opts, placement, threshold=0.5):
    import moderngl
    use_alpha = geom.alpha is not None and method != 0
    viewport = _viewport(tile, method == 1)
    targets = None
    extra = ()
    if opts.writer == "logic-op" and not opts.empty_fragment:   # an empty shader writes no colour
        layers, count = 3 if method == 1 else 1, _target_count(st, tile, method)
        key = (int(viewport[0]), int(viewport[1]), layers, int(count))
        targets = st.logic_op_targets(key, lambda: LogicOpTargets(st, key[:2], layers, count))
        extra = ("LOGIC_OP", f"NATT {targets.count}", "LAYERED")
    prog, clip, nv = triangle_program(st, method, opts, use_alpha, shape, extra)
    uniforms = [("u_eps", EPS), ("u_grow", 0.0 if nv else 1.0), ("u_threshold", float(np.float32(threshold)))]
    textures = ()
    if use_alpha:
        geom.uv.bind_to_storage_buffer(0)
        _set(prog, "u_alpha", 1)
        textures = ((1, geom.alpha),)
    vao = geom.vao(prog)
    if targets is None:
        _draw(st, prog, vao, moderngl.TRIANGLES, tile, tex, shape, viewport, placement,
              clip, nv, uniforms, textures, discard=opts.rasterizer_discard)
        return
    # the paper's writer: depth in chunks of the targets' bits, each rendered
    # into the layered targets by logic-op OR, then ORed into the words
    depth = max(tile.size) if method == 1 else tile.size[2]
    chunk = TARGET_BITS * targets.count
    for lo in range(0, depth, chunk):
        targets.clear(st)
        _draw(st, prog, vao, moderngl.TRIANGLES, tile, tex, shape, viewport, placement, clip, nv,
              uniforms + [("u_chunk_lo", lo)], textures, fbo=targets.fbo, logic_op=True,
              discard=opts.rasterizer_discard)
        targets.union(st, tex, tile, lo)


def _target_count(st, tile, method):
    depth = max(tile.size) if method == 1 else tile.size[2]
    most = max(1, min(MAX_TARGETS, st.caps.max_draw_buffers, st.caps.max_color_attachments))
    return max(1, min(most, -(-depth // TARGET_BITS)))


class LogicOpTargets:
    """The logic-op writer's layered RGBA32UI render targets and their union pass."""

    def __init__(self, st, size, layers, count):
        ctx = st.ctx
        self.size = size
        self.layers = layers
        self.count = count
        self.textures = [ctx.texture_array((size[0], size[1], layers), 4, dtype="u4") for _ in range(count)]
        for t in self.textures:
            t.filter = (0x2600, 0x2600)
        self.fbo = ctx.framebuffer(color_attachments=self.textures)
        self._clear = st.gl_function("glClearTexImage", None, ctypes.c_uint, ctypes.c_int,
                                     ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p)
        if self._clear is None:
            raise RuntimeError("writer='logic-op' needs glClearTexImage, which this context does not expose")

    def clear(self, st):
        for t in self.textures:
            self._clear(t.glo, 0, 0x8D99, 0x1405, None)   # GL_RGBA_INTEGER, GL_UNSIGNED_INT: zeros

    def union(self, st, tex, tile, chunk_lo):
        ctx = st.ctx
        cs = st.compute("union.comp.glsl")
        ctx.memory_barrier()
        tex.bind_to_image(0, read=True, write=True)
        cs["u_tile_size"].value = tile.size
        cs["u_fb"].value = (self.size[0], self.size[1], self.layers)
        _set(cs, "u_att", 2)
        for a, t in enumerate(self.textures):
            t.use(location=2)
            cs["u_depth0"].value = chunk_lo + TARGET_BITS * a
            dispatch(cs, self.size[0] * self.size[1] * self.layers)
        ctx.memory_barrier()

    def release(self):
        self.fbo.release()
        for t in self.textures:
            t.release()


def draw_lines(st, geom, tile, tex, shape, opts, placement):
    import moderngl
    nv = _use_nv(st, opts, shape)
    frag = "empty.frag.glsl" if opts.empty_fragment else "conservative.frag.glsl"
    prog = st.program("voxelize.vert.glsl", "lines.geom.glsl", frag)
    uniforms = [("u_eps", EPS), ("u_grow", 0.0 if nv else 1.0)]
    _draw(st, prog, geom.vao(prog), moderngl.LINES, tile, tex, shape, _viewport(tile, False),
          placement, True, nv, uniforms)


def draw_points(st, geom, tile, tex, shape, opts, placement):
    import moderngl
    frag = "empty.frag.glsl" if opts.empty_fragment else "points.frag.glsl"
    prog = st.program("points.vert.glsl", None, frag)
    st.ctx.point_size = 1.0
    _draw(st, prog, geom.vao(prog), moderngl.POINTS, tile, tex, shape, _viewport(tile, False),
          placement, False, False)


def elapsed_ns(query):
    """A timer query's result in ns, None when the driver gave no valid one
    (moderngl reads 32 bits: 2^32 - 1 means saturated or unavailable; Mesa's
    llvmpipe gives such values, and 0 or 1 for compute work, since it times
    CPU submission rather than execution; no real pass takes under 100 ns)."""
    ns = int(query.elapsed)
    return None if ns < 100 or ns >= 0xFFFFFFFF else ns


def render_tile(st, tile, tex, draw, opts):
    """Clear the tile's words and draw into them (timed when opts.timer)."""
    if opts.timer is None:
        clear_texture(st, tex)
        draw(tile, tex)
        return
    q = st.ctx.query(time=True)
    with q:
        clear_texture(st, tex)
        draw(tile, tex)
    opts.timer.append(elapsed_ns(q))



def render_into_words(st, shape, words, draw, opts):
    """Render every tile of a ``shape`` grid with ``draw(tile, tex)`` and copy
    the words into the host array ``words`` (its shape)."""
    for tile in tiles(shape, tile_limits(st.caps, shape, opts.tile)):
        tex = new_words_texture(st, tile)
        try:
            render_tile(st, tile, tex, draw, opts)
            read_tile(tex, tile, words)
        finally:
            tex.release()


# ------------------------------------------------------------ hierarchy

def mip_pass(st, src, dst, xyz):
    """One pyramid level: ``dst`` (texture) from ``src`` by the 2x2 column OR,
    and with ``xyz`` the bit-pair OR along z too."""
    cs = st.compute("mip_xyz.comp.glsl" if xyz else "mip_xy.comp.glsl")
    src.bind_to_image(0, read=True, write=False)
    dst.bind_to_image(1, read=False, write=True)
    cs["u_src_size"].value = src.size
    cs["u_dst_size"].value = dst.size
    w, h, d = dst.size
    dispatch(cs, w * h * d)
    st.ctx.memory_barrier()


def fits_one_tile(caps, shape):
    m3 = caps.max_3d_texture
    vw, vh = caps.max_viewport
    nx, ny, nz = shape
    nw = -(-nz // WORD_BITS)
    return (nx <= min(m3, vw) and ny <= min(m3, vw, vh) and nz <= min(WORD_BITS * m3, vh)
            and 4 * nw * ny * nx <= TILE_BYTES)
