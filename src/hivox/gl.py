"""Voxel grids and OR pyramids that stay on the GPU as GL textures: the
front end of results kept on the GL backend (``hivox.backends.gl``), for
renderers that bind the words in their own shaders.

    from hivox import gl
    t = gl.voxelize_to_texture(v, f, resolution=256, method="paper")   # a GLGrid
    t.glo                    # GL texture name: r32ui 3D, texel (w, j, i) = words[i, j, w]
    h = t.hierarchy()        # both OR pyramids by compute passes, h.levels[k].glo
    g = t.to_bitgrid()       # host copy; gl.use_context(ctx) shares a renderer's context

Texture layout (every grid and every pyramid level): an r32ui 3D texture of
(width, height, depth) = ``(ceil(nz / 32), ny, nx)``; texel ``(w, j, i)`` is
word ``w`` of column ``(i, j)`` and its bit ``b`` the voxel
``(i, j, 32 w + b)`` (BitGrid's ``words[i, j, w]``, see :mod:`hivox.grid`).
In GLSL: ``texelFetch(usampler3D words, ivec3(w, j, i), 0).r`` or
``imageLoad(uimage3D, ivec3(w, j, i)).r``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _devices
from . import _inputs as V
from ._inputs import check_shape, levels_shapes, octree_shapes, words_shape
from .backends.gl import _context, _pipeline, _options
from .backends.gl import (GLUnavailableError, Options, available, get_context, info,  # noqa: F401
                          release_resources, set_options, unavailable_reason, use_context)
from .grid import BitGrid
from .io.mesh import load_mesh
from .hierarchy import Hierarchy
from ._typing import (ArrayLike, ConservativeRaster, GLWriter, Mesh, Method, NDArray,
                      Primitive, Resolution, Sampling, Shape, ShapeLike, Vec3)


def _grid_units(points, grid):
    """Grid units of host ``points`` by the conversion every voxelizer uses."""
    return _devices.backend("cpu").to_grid_units(points, grid.origin, grid.pitch)


def _placement(origin, pitch):
    return (tuple(float(v) for v in origin), tuple(float(v) for v in pitch))


class GLGrid:
    """A voxel grid whose words live in a GL texture.

    Attributes
    ----------
    texture : moderngl.Texture3D
        r32ui, size ``(ceil(nz/32), ny, nx)`` (see the module docstring).
    glo : int
        The OpenGL texture name, to bind in a renderer's own GL code.
    shape, origin, pitch :
        Placement, as :class:`hivox.BitGrid`.
    gpu_time_ns : int or None
        GPU time of the last voxelization into this grid (GL timer query),
        when it was asked for with ``timed=True`` and the driver gave a
        valid one.
    """

    texture: Any                 # a moderngl.Texture3D; None once released
    shape: Shape
    origin: Vec3
    pitch: Vec3
    gpu_time_ns: int | None
    _state: Any
    _hierarchy: GLHierarchy | None

    def __init__(self, texture: Any, shape: ShapeLike, origin: ArrayLike, pitch: ArrayLike, *,
                 state: Any = None) -> None:
        self.texture = texture
        self.shape = tuple(int(s) for s in shape)
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3).copy()
        self.pitch = np.asarray(pitch, dtype=np.float64).reshape(3).copy()
        self.gpu_time_ns = None
        self._state = state or _context.state()
        self._hierarchy = None

    @classmethod
    def empty(cls, shape: ShapeLike, origin: ArrayLike = (0.0, 0.0, 0.0),
              pitch: ArrayLike = 1.0) -> GLGrid:
        """An all-zero grid texture (one GL texture: the shape must fit the
        driver's limits)."""
        shape = check_shape(shape)
        st = _context.state()
        _check_fits(st, shape)
        tile = _pipeline.Tile((0, 0, 0), shape)
        tex = _pipeline.new_words_texture(st, tile)
        _pipeline.clear_texture(st, tex)
        pitch = np.broadcast_to(np.asarray(pitch, dtype=np.float64), (3,))
        return cls(tex, shape, origin, pitch, state=st)

    @property
    def glo(self) -> int:
        return self.texture.glo

    @property
    def words_shape(self) -> Shape:
        return words_shape(self.shape)

    @property
    def nbytes(self) -> int:
        s = self.words_shape
        return 4 * s[0] * s[1] * s[2]

    @property
    def tile(self) -> Any:
        return _pipeline.Tile((0, 0, 0), self.shape)

    def read_words(self, out: NDArray[np.uint32] | None = None) -> NDArray[np.uint32]:
        """The words as a host (nx, ny, ceil(nz/32)) uint32 array."""
        self._state.activate()
        if out is None:
            out = np.empty(self.words_shape, np.uint32)
        _pipeline.read_tile(self.texture, self.tile, out)
        return out

    def to_bitgrid(self) -> BitGrid:
        """Copy to a host :class:`hivox.BitGrid` (same placement)."""
        return BitGrid(self.read_words(), self.shape, self.origin, self.pitch)

    def clear(self) -> None:
        _pipeline.clear_texture(self._state.activate(), self.texture)
        self._invalidate()

    def hierarchy(self) -> GLHierarchy:
        """Both OR pyramids on the GPU (:class:`GLHierarchy`), built by one
        compute pass per level on first use and rebuilt after the grid was
        voxelized again."""
        self._state.activate()
        if self._hierarchy is None:
            self._hierarchy = GLHierarchy(self)
        elif self._hierarchy.stale:
            self._hierarchy.rebuild()
        return self._hierarchy

    def _invalidate(self) -> None:
        if self._hierarchy is not None:
            self._hierarchy.stale = True

    def release(self) -> None:
        """Free the texture (and the pyramid's)."""
        self._state.activate()
        if self._hierarchy is not None:
            self._hierarchy.release()
            self._hierarchy = None
        if self.texture is not None:
            self.texture.release()
            self.texture = None

    def __repr__(self) -> str:
        nx, ny, nz = self.shape
        return (f"GLGrid(shape=({nx}, {ny}, {nz}), origin={self.origin.tolist()}, "
                f"pitch={self.pitch.tolist()}, glo={self.glo if self.texture is not None else None})")


class GLHierarchy:
    """The xy-mip pyramid (``levels``) and the octree (``octree``) of a
    :class:`GLGrid`, as GL textures of the same layout (shapes and placement
    as :class:`hivox.Hierarchy`); ``levels[0]`` and ``octree[0]`` are the grid
    itself.  ``rebuild()`` recomputes every level on the GPU (one compute
    pass each, no round trip to the host); ``to_hierarchy()`` copies it all
    to a host :class:`hivox.Hierarchy`."""

    grid: GLGrid
    levels: list[GLGrid]
    octree: list[GLGrid]
    stale: bool

    def __init__(self, grid: GLGrid) -> None:
        self.grid = grid
        st = grid._state
        self.levels = [grid]
        self.octree = [grid]
        for k, s in enumerate(levels_shapes(grid.shape)[1:], start=1):
            pitch = grid.pitch * np.array([2.0 ** k, 2.0 ** k, 1.0])
            self.levels.append(GLGrid(_pipeline.new_words_texture(st, _pipeline.Tile((0, 0, 0), s)),
                                      s, grid.origin, pitch, state=st))
        for k, s in enumerate(octree_shapes(grid.shape)[1:], start=1):
            self.octree.append(GLGrid(_pipeline.new_words_texture(st, _pipeline.Tile((0, 0, 0), s)),
                                      s, grid.origin, grid.pitch * 2.0 ** k, state=st))
        self.stale = True
        self.rebuild()

    def rebuild(self, timer: list[int | None] | None = None) -> GLHierarchy:
        """Recompute every level from the grid (GPU time appended to the
        list ``timer`` in ns, None where the driver gave no valid timer
        query, when given)."""
        st = self.grid._state.activate()
        q = st.ctx.query(time=True) if timer is not None else None
        if q is not None:
            q.__enter__()
        try:
            for k in range(1, len(self.levels)):
                _pipeline.mip_pass(st, self.levels[k - 1].texture, self.levels[k].texture, xyz=False)
            for k in range(1, len(self.octree)):
                _pipeline.mip_pass(st, self.octree[k - 1].texture, self.octree[k].texture, xyz=True)
        finally:
            if q is not None:
                q.__exit__(None, None, None)
                assert timer is not None   # q is made only for a timer
                timer.append(_pipeline.elapsed_ns(q))

        self.stale = False
        return self

    def to_hierarchy(self) -> Hierarchy:
        """A host :class:`hivox.Hierarchy` with the same levels."""
        grid = self.grid.to_bitgrid()
        levels = [grid] + [g.to_bitgrid() for g in self.levels[1:]]
        octree = [grid] + [g.to_bitgrid() for g in self.octree[1:]]
        h = Hierarchy(grid, levels, octree)
        grid._hierarchy = h
        return h

    def release(self) -> None:
        for g in self.levels[1:] + self.octree[1:]:
            g.release()
        self.levels = self.levels[:1]
        self.octree = self.octree[:1]

    def __len__(self) -> int:
        return len(self.levels)

    def __repr__(self) -> str:
        return f"GLHierarchy(shape={self.grid.shape}, levels={len(self.levels)}, octree={len(self.octree)})"


PRIMITIVES = ("triangles", "points", "lines")   # what a GLMesh holds


class GLMesh:
    """Geometry kept on the GPU for repeated voxelization (dynamic scenes,
    benchmarks): world-space float64 vertices, the vertex shader maps them to
    grid units, ``(p - origin) / pitch``, in double precision.

    Parameters
    ----------
    vertices : (V, 3) array, or a mesh (as :func:`hivox.voxelize` takes)
    faces : (F, 3) int array, optional
        Triangles (``primitive="triangles"``, the default).  For
        ``primitive="points"`` give (P, 3) points, for ``primitive="lines"``
        (S, 2, 3) segments, and no faces.
    uv, texture : optional
        Alpha testing, as :func:`hivox.voxelize`.
    primitive : {"triangles", "points", "lines"}
    """

    primitive: str
    n_vertices: int
    n_faces: int
    bounds: NDArray[np.float64]
    geometry: Any                # the pipeline's buffers; None when empty or released
    _state: Any

    def __init__(self, vertices: Mesh, faces: ArrayLike | None = None, *,
                 uv: ArrayLike | None = None, texture: ArrayLike | None = None,
                 primitive: Primitive = "triangles") -> None:
        if primitive not in PRIMITIVES:
            raise ValueError(f"`primitive` must be 'triangles', 'points' or 'lines', got {primitive!r}")
        self.primitive = primitive
        if primitive == "triangles":
            verts, faces = load_mesh(vertices, faces)
            verts = V.as_points(verts, "vertices")
            faces = V.as_faces(faces, verts.shape[0])
            uv_c, alpha = V.alpha_inputs(uv, texture, faces, verts.shape[0], 0.5, "paper")
        else:
            if faces is not None or uv is not None or texture is not None:
                raise ValueError(f"`faces`, `uv` and `texture` are for triangles, not {primitive}")
            if primitive == "lines":
                s = np.asarray(vertices)
                if s.ndim != 3 or s.shape[1:] != (2, 3):
                    raise ValueError(f"`vertices` must have shape (S, 2, 3) for lines, got {s.shape}")
                vertices = s.reshape(-1, 3)
            verts = V.as_points(vertices, "vertices")
            faces, uv_c, alpha = None, None, None
        self.n_vertices = int(verts.shape[0])
        self.n_faces = 0 if faces is None else int(faces.shape[0])
        self.bounds = V.as_bounds(None, verts)
        self._state = _context.state()
        self.geometry = None
        if self.n_vertices:
            self.geometry = _pipeline.Geometry(self._state, verts,
                                               None if faces is None else faces.reshape(-1), uv_c, alpha)

    @property
    def has_alpha(self) -> bool:
        return self.geometry is not None and self.geometry.alpha is not None

    def release(self) -> None:
        if self.geometry is not None:
            self._state.activate()
            self.geometry.release()
            self.geometry = None

    def __repr__(self) -> str:
        return f"GLMesh({self.primitive}, vertices={self.n_vertices}, faces={self.n_faces})"


def _check_fits(st, shape):
    if not _pipeline.fits_one_tile(st.caps, shape):
        c = st.caps
        raise ValueError(
            f"a {shape[0]}x{shape[1]}x{shape[2]} grid does not fit one GL texture on {c.renderer} "
            f"(3D textures up to {c.max_3d_texture}, viewports up to {c.max_viewport}, "
            f"{_pipeline.TILE_BYTES} bytes of words); hivox.voxelize(..., device='gl') tiles "
            f"larger grids and returns them on the host")


def _target(out, points, resolution, pitch, bounds):
    if out is None:
        shape, origin, p = V.place(points, resolution=resolution, pitch=pitch, bounds=bounds)
        return GLGrid.empty(shape, origin, p)
    if not isinstance(out, GLGrid):
        raise TypeError(f"`out` must be a hivox.backends.gl.GLGrid, got {type(out).__name__}")
    if out.texture is None:
        raise ValueError("`out` was released")
    if resolution is not None or pitch is not None or bounds is not None:
        raise ValueError("`out` fixes the placement: leave `resolution`, `pitch` and `bounds` unset")
    return out


def _bounds_points(mesh_bounds):
    """Two points spanning the mesh bounds (what place() needs)."""
    if mesh_bounds is None:
        return np.zeros((0, 3))
    return np.ascontiguousarray(mesh_bounds, dtype=np.float64)


def _run(grid, draw, opts, timed):
    st = grid._state.activate()
    tile = grid.tile
    timer = [] if timed else None
    _pipeline.render_tile(st, tile, grid.texture, draw, opts.replace(timer=timer))
    grid.gpu_time_ns = timer[0] if timed else None
    grid._invalidate()
    return grid


def voxelize_to_texture(mesh_or_vertices: Mesh | GLMesh, faces: ArrayLike | None = None, *,
                        resolution: Resolution | None = None, pitch: ArrayLike | None = None,
                        bounds: ArrayLike | None = None, method: Method = "conservative",
                        uv: ArrayLike | None = None, texture: ArrayLike | None = None,
                        alpha_threshold: float = 0.5, out: GLGrid | None = None,
                        sampling: Sampling | None = None,
                        conservative_raster: ConservativeRaster | None = None,
                        writer: GLWriter | None = None, empty_fragment: bool = False,
                        rasterizer_discard: bool = False, timed: bool = False) -> GLGrid:
    """:func:`hivox.voxelize` on the GL pipeline, the result kept on the GPU
    as a :class:`GLGrid` (texture id: ``.glo``; pyramids: ``.hierarchy()``;
    host copy: ``.to_bitgrid()``).

    Arguments as :func:`hivox.voxelize`; ``mesh_or_vertices`` may also be a
    :class:`GLMesh` (geometry already on the GPU).  ``out`` re-voxelizes into
    an existing :class:`GLGrid` (cleared, no reallocation).  ``sampling``,
    ``conservative_raster``, ``writer``: see :func:`set_options`;
    ``empty_fragment`` replaces the fragment shader by an empty one and
    ``rasterizer_discard`` stops after the geometry shader (timing
    experiments: the grid stays empty); ``timed`` records the GPU time in
    ``gpu_time_ns``.
    The grid must fit one GL texture (no tiling here).
    """
    V.check_method(method)
    opts = _options(sampling=sampling, conservative_raster=conservative_raster, writer=writer).replace(
        empty_fragment=empty_fragment, rasterizer_discard=rasterizer_discard)
    code = V.METHODS[method]
    owned = None
    if isinstance(mesh_or_vertices, GLMesh):
        mesh = mesh_or_vertices
        if mesh.primitive != "triangles":
            raise ValueError(f"`mesh_or_vertices` holds {mesh.primitive}; use voxelize_{mesh.primitive}_to_texture")
        if faces is not None or uv is not None or texture is not None:
            raise ValueError("`faces`, `uv` and `texture` come with the GLMesh: leave them unset")
        if mesh.has_alpha and method not in V.SAMPLING_METHODS:
            raise ValueError(f"alpha-tested triangles need a sampling method "
                             f"({', '.join(map(repr, V.SAMPLING_METHODS))}); method={method!r}")
        grid = _target(out, _bounds_points(mesh.bounds), resolution, pitch, bounds)
        placement = _placement(grid.origin, grid.pitch)
    else:
        verts, faces = load_mesh(mesh_or_vertices, faces)
        if V.is_gpu_array(verts) or V.is_gpu_array(faces):
            raise TypeError("device='gl' takes host (NumPy) arrays: CUDA device arrays were "
                            "given; copy them to the host first or use device='cuda'")
        verts = V.as_points(verts, "vertices")
        faces = V.as_faces(faces, verts.shape[0])
        uv_c, alpha = V.alpha_inputs(uv, texture, faces, verts.shape[0], alpha_threshold, method)
        grid = _target(out, verts, resolution, pitch, bounds)
        mesh = None
        if faces.shape[0]:
            owned = _pipeline.Geometry(grid._state, _grid_units(verts, grid), faces.reshape(-1),
                                       uv_c, alpha)
        placement = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    geom = owned if mesh is None else mesh.geometry
    st = grid._state
    try:
        def draw(tile, tex):
            if geom is not None:
                _pipeline.draw_triangles(st, geom, tile, tex, grid.shape, code, opts, placement,
                                         float(alpha_threshold))
        return _run(grid, draw, opts, timed)
    finally:
        if owned is not None:
            owned.release()


def _prims_to_texture(kind, data, resolution, pitch, bounds, out, conservative_raster,
                      empty_fragment, timed):
    opts = _options(conservative_raster=conservative_raster).replace(empty_fragment=empty_fragment)
    owned = None
    if isinstance(data, GLMesh):
        mesh = data
        if mesh.primitive != kind:
            raise ValueError(f"the GLMesh holds {mesh.primitive}, not {kind}")
        grid = _target(out, _bounds_points(mesh.bounds), resolution, pitch, bounds)
        placement = _placement(grid.origin, grid.pitch)
        geom = mesh.geometry
    else:
        if kind == "lines":
            s = np.asarray(data)
            if s.ndim != 3 or s.shape[1:] != (2, 3):
                raise ValueError(f"`segments` must have shape (S, 2, 3), got {s.shape}")
            pts = V.as_points(s.reshape(-1, 3), "segments")
        else:
            pts = V.as_points(data, "points")
        grid = _target(out, pts, resolution, pitch, bounds)
        geom = owned = _pipeline.Geometry(grid._state, _grid_units(pts, grid)) if pts.shape[0] else None
        placement = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    st = grid._state
    try:
        def draw(tile, tex):
            if geom is None:
                return
            if kind == "lines":
                _pipeline.draw_lines(st, geom, tile, tex, grid.shape, opts, placement)
            else:
                _pipeline.draw_points(st, geom, tile, tex, grid.shape, opts, placement)
        return _run(grid, draw, opts, timed)
    finally:
        if owned is not None:
            owned.release()


def voxelize_points_to_texture(points: ArrayLike | GLMesh, *, resolution: Resolution | None = None,
                               pitch: ArrayLike | None = None, bounds: ArrayLike | None = None,
                               out: GLGrid | None = None, empty_fragment: bool = False,
                               timed: bool = False) -> GLGrid:
    """:func:`hivox.voxelize_points` (GL_POINTS) into a :class:`GLGrid`;
    ``points`` may be a :class:`GLMesh` of points."""
    return _prims_to_texture("points", points, resolution, pitch, bounds, out, None,
                             empty_fragment, timed)


def voxelize_lines_to_texture(segments: ArrayLike | GLMesh, *,
                              resolution: Resolution | None = None, pitch: ArrayLike | None = None,
                              bounds: ArrayLike | None = None, out: GLGrid | None = None,
                              conservative_raster: ConservativeRaster | None = None,
                              empty_fragment: bool = False, timed: bool = False) -> GLGrid:
    """:func:`hivox.voxelize_lines` (GL_LINES) into a :class:`GLGrid`;
    ``segments`` (S, 2, 3) or a :class:`GLMesh` of lines."""
    return _prims_to_texture("lines", segments, resolution, pitch, bounds, out,
                             conservative_raster, empty_fragment, timed)


def hierarchy_textures(grid: GLGrid) -> GLHierarchy:
    """The GPU OR pyramids of a :class:`GLGrid` (same as ``grid.hierarchy()``)."""
    if not isinstance(grid, GLGrid):
        raise TypeError(f"`grid` must be a GLGrid, got {type(grid).__name__}")
    return grid.hierarchy()
