"""OpenGL backend (``device="gl"``): the paper's own hardware-rasterizer
pipeline, headless through moderngl's EGL backend (OpenGL 4.5 core).

The pipeline (paper section 2.2)
--------------------------------
Vertex buffer in (float64); a geometry shader emits each triangle once per
projection direction (-z always, -y and -x for ``method="paper"``: the
geometry is submitted once); the rasterizer makes the fragments; a small
fragment shader turns each fragment into its voxel's bit and ORs it into an
r32ui 3D image laid out as BitGrid's words (``imageAtomicOr``; face culling,
depth test and blending off, no framebuffer attachment).  The paper's own
writer is there too (``writer="logic-op"``): each bit as a mask in up to 8
layered RGBA32UI render targets, layer = projection, merged by the OR logic
op, and a compute pass ORing the three grids into the words.  Grids beyond
the GL limits are tiled (any grid the CPU backend takes).  See
``_pipeline.py`` and the ``.glsl`` files.

Voxel sets: the CPU backend's
-----------------------------
The fragment tests are line-for-line ports of ``hivox._kernels.raster`` in
double precision (``common.glsl``), and every footprint is grown so the
rasterizer makes a superset of the fragments the CPU rule keeps; so the voxels
are the CPU's bit for bit where GLSL division rounds correctly (Mesa), and up
to floating-point ties elsewhere.

``"paper"`` / ``"single-axis"``
    Default ``sampling="exact"``: each projected triangle grown by 1/16 pixel
    (beyond any fill rule or vertex snapping), then the CPU's rule at the
    pixel centre: inside the closed projected triangle, depth on its plane,
    ``floor`` with the max face closed.  ``sampling="raster"`` is the paper's
    pipeline unchanged: the rasterizer's fill rule decides pixel centres
    exactly on an edge (which the CPU's closed triangles keep), and the depth
    is a float.
``"conservative"``
    Each triangle is rasterized conservatively over the xy columns:
    ``GL_NV_conservative_raster`` when the driver offers it (NVIDIA) and
    the grid's longest side is below 256 (where it measured faster), else
    the geometry-shader dilation of Hasselgren et al. (edges moved out by
    half a pixel, corners cut by the bounding box); the fragment shader
    computes its column's exact voxel range with the CPU's separating-axis
    intervals and ORs whole word masks.  So: every voxel whose closed box
    meets the closed triangle.
Points (``GL_POINTS``)
    The voxel of each point by the floor rule (max face closed), computed in
    double precision in the vertex shader.
Lines (``GL_LINES``)
    Conservative: every voxel whose closed box meets the closed segment (the
    segment's rectangle rasterized, each column's range for the degenerate
    triangle (a, b, b), as the CPU does).
Alpha-tested triangles
    Per-corner texture coordinates in a storage buffer, the alpha image as an
    r32f texture fetched by ``texelFetch`` (nearest, repeat, v up, image row 0
    at the top: ``raster.texel_alpha``); fragments below the threshold are
    discarded.

GPU-resident results
--------------------
:mod:`hivox.gl` (the front end of this backend) keeps the words in a GL
texture: ``gl.voxelize_to_texture`` (and ``voxelize_points_to_texture``,
``voxelize_lines_to_texture``) return a ``GLGrid`` whose ``glo`` is the
OpenGL texture name to bind in a renderer's own shaders (``GLGrid.texture``
the moderngl object), and ``GLGrid.hierarchy()`` builds both OR pyramids
with one compute pass per level, never leaving the GPU (``GLHierarchy``).  Texture layout: an
r32ui 3D texture of size (width, height, depth) = ``(ceil(nz/32), ny, nx)``;
``texelFetch(words, ivec3(w, j, i), 0).r`` is word w of column (i, j), bit b
of it voxel (i, j, 32 w + b).  To share textures with a renderer, give hivox
the renderer's context first: :func:`use_context` (contexts are per thread:
use a GLGrid or GLMesh on the thread that made it).  For dynamic scenes keep
the geometry on the GPU (:class:`GLMesh`) and re-voxelize into the same
texture (``out=``).  ``GLCONTEXT_DEVICE_INDEX`` picks the EGL device.

The backend object (:class:`GLBackend`, see :mod:`hivox.backends` for the
protocol) voxelizes into HOST grids: ``hivox.voxelize(..., device="gl")``
returns a grid on the CPU, whose applications and ray queries are the CPU
backend's.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Literal

import numpy as np

from .. import Backend
from ..cpu import backend as _cpu_backend
from . import _context, _pipeline
from ._context import (GLUnavailableError, available, get_context, info, release_resources,
                       unavailable_reason, use_context)
from ._pipeline import Options
from ..._typing import ConservativeRaster, GLWriter, Sampling

_IDENTITY = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))

# Options used by hivox.voxelize(..., device="gl"); see set_options.
_defaults = Options()


def set_options(*, sampling: Sampling | None = None,
                conservative_raster: ConservativeRaster | None = None,
                writer: GLWriter | None = None,
                tile: Iterable[int] | Literal[False] | None = None) -> dict[str, Any]:
    """Defaults for ``hivox.voxelize(..., device="gl")`` and the functions
    here.

    Parameters
    ----------
    sampling : {"exact", "raster"}
        Sampling methods: the CPU's exact fragment rule (default) or the
        paper's raw rasterizer pipeline (see the module docstring).
    conservative_raster : {"auto", "nv", "dilate"}
        Conservative method and lines: NV_conservative_raster when available
        and the grid's longest side is below 256 ("auto"), required ("nv"),
        or the geometry-shader dilation.
    writer : {"atomic", "logic-op"}
        Triangles' fragment writes: imageAtomicOr into the words (default),
        or the paper's logic-op OR into RGBA32UI render targets plus a union
        pass (``_pipeline.Options``).
    tile : (tx, ty, tz) or False
        Cap the tile size below the GL limits (False: no cap).

    Returns
    -------
    dict
        The previous settings (pass it back to restore).
    """
    global _defaults
    prev = {"sampling": _defaults.sampling, "conservative_raster": _defaults.conservative_raster,
            "writer": _defaults.writer, "tile": _defaults.tile if _defaults.tile is not None else False}
    kw: dict[str, Any] = {}
    if sampling is not None:
        kw["sampling"] = sampling
    if conservative_raster is not None:
        kw["conservative_raster"] = conservative_raster
    if writer is not None:
        kw["writer"] = writer
    if tile is not None:
        kw["tile"] = None if tile is False else tile
    _defaults = _defaults.replace(**kw)
    return prev


def _options(**kw: Any) -> Options:
    kw = {k: v for k, v in kw.items() if v is not None}
    return _defaults.replace(**kw) if kw else _defaults


# ------------------------------------------------------- backend interface

class GLBackend(Backend):
    """``device="gl"``: the rasterizer pipeline, into host grids."""

    name = kind = "gl"
    grid_device = "cpu"
    host_words = True
    features = frozenset()

    def __init__(self):
        self._cpu = _cpu_backend()

    # words: host arrays, as the CPU's
    def zeros(self, shape):
        return self._cpu.zeros(shape)

    def zeros_levels(self, shapes):
        return self._cpu.zeros_levels(shapes)

    def copy(self, words):
        return self._cpu.copy(words)

    def count(self, words):
        return self._cpu.count(words)

    def clear(self, words):
        self._cpu.clear(words)

    def to_host(self, words):
        return words

    def from_host(self, host_words):
        return self._cpu.from_host(host_words)

    def to_grid_units(self, points, origin, pitch):
        return self._cpu.to_grid_units(points, origin, pitch)

    def rebuild_hierarchy(self, levels, octree):
        self._cpu.rebuild_hierarchy(levels, octree)

    def voxelize_triangles_into(self, grid, verts, faces, method, uv, alpha, threshold, *,
                                options=None):
        """``verts`` (V, 3) float64 in grid units, ``faces`` (F, 3) int64,
        ``grid.words`` (host, cleared) receives the result."""
        if faces.shape[0] == 0:
            return
        opts = options or _defaults
        st = _context.state()
        geom = _pipeline.Geometry(st, verts, faces.reshape(-1), uv if alpha is not None else None,
                                  alpha)
        try:
            def draw(tile, tex):
                _pipeline.draw_triangles(st, geom, tile, tex, grid.shape, method, opts, _IDENTITY,
                                         threshold)
            _pipeline.render_into_words(st, grid.shape, grid.words, draw, opts)
        finally:
            geom.release()

    def voxelize_points_into(self, grid, points, *, options=None):
        """Set the voxel of each point (grid units), floor rule, max face closed."""
        if points.shape[0] == 0:
            return
        opts = options or _defaults
        st = _context.state()
        geom = _pipeline.Geometry(st, points)
        try:
            def draw(tile, tex):
                _pipeline.draw_points(st, geom, tile, tex, grid.shape, opts, _IDENTITY)
            _pipeline.render_into_words(st, grid.shape, grid.words, draw, opts)
        finally:
            geom.release()

    def voxelize_lines_into(self, grid, segments, *, options=None):
        """Native GL_LINES: every voxel whose closed box meets a closed segment
        (the same set as the degenerate triangles); ``segments`` (S, 2, 3) in
        grid units."""
        if segments.shape[0] == 0:
            return
        opts = options or _defaults
        st = _context.state()
        geom = _pipeline.Geometry(st, np.ascontiguousarray(segments, np.float64).reshape(-1, 3))
        try:
            def draw(tile, tex):
                _pipeline.draw_lines(st, geom, tile, tex, grid.shape, opts, _IDENTITY)
            _pipeline.render_into_words(st, grid.shape, grid.words, draw, opts)
        finally:
            geom.release()

    def device_mesh(self, vertices, faces, **kw):
        raise TypeError("device='gl' takes host (NumPy) arrays: CUDA device arrays were given; "
                        "copy them to the host first or use device='cuda'")


_BACKEND = None


def backend(index=None):
    """The GL backend (the registry's factory); the context is made on first use."""
    global _BACKEND
    if _BACKEND is None:
        _BACKEND = GLBackend()
    return _BACKEND


__all__ = [
    "GLBackend", "backend", "GLUnavailableError", "Options", "available", "get_context", "info",
    "release_resources", "set_options", "unavailable_reason", "use_context",
]
