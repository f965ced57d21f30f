"""Public voxelizers: validate the input, place the grid, dispatch to a backend.

Every check happens here, before any kernel runs, and names the argument and
the problem.  The maths lives in :mod:`hivox._kernels.raster`; the
scheduling in ``hivox.backends``.

Methods (``method=``)
---------------------
``"conservative"`` (default)
    Every voxel whose closed box meets the closed triangle: an exact
    triangle/box overlap, hole-free by construction.  What the paper says a
    conservative rasterization would give.
``"paper"``
    The paper's robust method: the union of three orthographic projections
    (-z, -y, -x).  In each, a fragment at every pixel whose CENTRE lies in the
    closed projected triangle; the triangle's depth there picks one voxel.
``"single-axis"``
    The same along -z only: Eisemann and Decoret's slicemap, with the holes of
    the paper's Figure 2 on surfaces steep to z.

A triangle whose projection has zero area produces no fragment in that
projection (as on a rasterizer).  Samples exactly on the grid's max face
belong to the last voxel (the grid is closed).
"""

import math

import numpy as np

from . import _devices
from .grid import BitGrid, check_shape

METHODS = {"conservative": 0, "paper": 1, "single-axis": 2}
SAMPLING_METHODS = ("paper", "single-axis")
DEFAULT_RESOLUTION = 128


# ------------------------------------------------------------------ inputs

def _is_gpu_array(a):
    return hasattr(a, "__cuda_array_interface__") and not isinstance(a, np.ndarray)


def as_points(points, name, width=3):
    """Validate an (N, width) finite float array (host arrays only)."""
    try:
        a = np.asarray(points)
    except Exception as exc:  # noqa: BLE001 - report what the user passed
        raise TypeError(f"`{name}` must be an array of shape (N, {width}), got {type(points).__name__}") from exc
    if a.size == 0 and a.ndim == 1:
        a = np.zeros((0, width))             # an empty list: no points
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"`{name}` must hold real numbers, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"`{name}` must have shape (N, {width}), got {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    _finite_bounds(a, name)
    return a


def _finite_bounds(a, name):
    """Bounding box of the (N, 3) float64 array ``a`` (cached on nothing:
    computed in the same parallel pass that checks every value is finite)."""
    from .backends import cpu
    if a.shape[0] == 0:
        return None
    if a.shape[1] != 3:
        if not np.all(np.isfinite(a)):
            bad = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise ValueError(f"`{name}` must be finite, but row {bad} is {a[bad].tolist()}")
        return None
    lo, hi, bad = cpu.bounds_and_first_bad(a)
    if bad >= 0:
        raise ValueError(f"`{name}` must be finite, but row {bad} is {a[bad].tolist()}")
    return np.stack([lo, hi])


def as_faces(faces, n_vertices, name="faces"):
    a = np.asarray(faces)
    if a.size == 0 and (a.ndim == 1 or (a.ndim == 2 and a.shape[1] == 3)):
        return np.zeros((0, 3), np.int64)    # no triangles (an empty list has dtype float)
    if a.dtype == object or not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"`{name}` must be integer vertex indices, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"`{name}` must have shape (F, 3), got {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.int64)
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < 0:
            raise ValueError(f"`{name}` holds a negative vertex index ({lo})")
        if hi >= n_vertices:
            raise ValueError(f"`{name}` holds vertex index {hi}, but there are only {n_vertices} vertices")
    return a


def load_mesh(mesh, faces=None):
    """(vertices, faces) from arrays, a trimesh object (scenes flattened), an
    object with ``vertices``/``faces``, or a mesh file path."""
    import os
    if isinstance(mesh, (str, os.PathLike)):
        from .io.mesh import load_mesh_file
        if faces is not None:
            raise ValueError("`faces` must be omitted when a mesh file path is given")
        return load_mesh_file(mesh)
    if hasattr(mesh, "dump") and hasattr(mesh, "geometry"):  # trimesh.Scene
        from .io.mesh import flatten_scene
        if faces is not None:
            raise ValueError("`faces` must be omitted when a trimesh.Scene is given")
        return flatten_scene(mesh)
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        if faces is not None:
            raise ValueError("`faces` must be omitted when a mesh object is given")
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if faces is None:
        raise TypeError("`faces` is required when `mesh_or_vertices` is a vertex array")
    return mesh, faces


# --------------------------------------------------------------- placement

def _as_bounds(bounds, points):
    if bounds is None:
        if points.shape[0] == 0:
            return np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
        return _finite_bounds(points, "points")
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != (2, 3):
        raise ValueError(f"`bounds` must be [[xmin, ymin, zmin], [xmax, ymax, zmax]], got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"`bounds` must be finite, got {b.tolist()}")
    if np.any(b[1] < b[0]):
        raise ValueError(f"`bounds` max must be >= min on every axis, got {b.tolist()}")
    return b


def place(points, *, resolution=None, pitch=None, bounds=None, check_memory=True):
    """Grid placement ``(shape, origin, pitch)`` for the voxelizers.

    - ``resolution=N``: N^3 cubic voxels over the cube enclosing ``bounds``,
      centred on it.
    - ``resolution=(nx, ny, nz)``: exactly that shape over ``bounds``
      (per-axis pitch).  An axis along which ``bounds`` is flat gets the
      largest pitch of the other axes, centred.
    - ``pitch=h`` (or 3 values): shape ``ceil(extent / h)`` per axis (at
      least 1), origin at the ``bounds`` min.
    ``bounds`` defaults to the bounding box of ``points``.
    ``check_memory=False`` skips the check that the words fit in memory
    (:func:`hivox.voxelize_tiled` places grids it never holds whole).
    """
    if resolution is not None and pitch is not None:
        raise ValueError("give `resolution` or `pitch`, not both")
    b = _as_bounds(bounds, points)
    lo, hi = b
    extent = hi - lo
    if pitch is not None:
        p = np.asarray(pitch, dtype=np.float64)
        if p.ndim == 0:
            p = np.full(3, float(p))
        if p.shape != (3,) or not np.all(np.isfinite(p)) or np.any(p <= 0):
            raise ValueError(f"`pitch` must be a positive number or 3 positive numbers, got {pitch!r}")
        shape = tuple(max(1, int(math.ceil(e / h - 1e-9))) for e, h in zip(extent, p))
        shape = check_shape(shape, check_memory=check_memory)
        return (shape,) + _cover(lo, hi, shape, lo.copy(), p)
    if resolution is None:
        resolution = DEFAULT_RESOLUTION
    res = np.asarray(resolution)
    if res.dtype == object or not np.issubdtype(res.dtype, np.integer) and not (
            np.issubdtype(res.dtype, np.floating) and np.all(res == np.round(res))):
        raise TypeError(f"`resolution` must be a positive integer or 3 positive integers, got {resolution!r}")
    if res.ndim == 0:
        n = int(res)
        if n < 1:
            raise ValueError(f"`resolution` must be positive, got {resolution!r}")
        size = float(extent.max())
        if size == 0.0:
            raise ValueError(f"`bounds` are empty (zero extent on every axis: {b.tolist()}); "
                             "give `bounds` with a volume or use `pitch`")
        h = size / n
        centre = 0.5 * (lo + hi)
        shape = check_shape((n, n, n), "resolution", check_memory)
        return (shape,) + _cover(lo, hi, shape, centre - 0.5 * n * h, np.full(3, h))
    if res.shape != (3,) or np.any(res < 1):
        raise ValueError(f"`resolution` must be a positive integer or 3 positive integers, got {resolution!r}")
    shape = check_shape(tuple(int(r) for r in res), "resolution", check_memory)
    n = np.asarray(shape, dtype=np.float64)
    p = extent / n
    if np.all(p == 0.0):
        raise ValueError(f"`bounds` are empty (zero extent on every axis: {b.tolist()}); "
                         "give `bounds` with a volume or use `pitch`")
    flat = p == 0.0
    p[flat] = p.max()
    centre = 0.5 * (lo + hi)
    origin = np.where(flat, centre - 0.5 * n * p, lo)
    return (shape,) + _cover(lo, hi, shape, origin, p)


def _cover(lo, hi, shape, origin, pitch):
    """``(origin, pitch)`` nudged by a few ulps so that the grid units of the
    bounds, ``(lo - origin) / pitch`` and ``(hi - origin) / pitch`` computed
    exactly as the kernels compute them, lie in ``[0, n]``: without this,
    rounding puts the extremes of the input (a mesh's bounding faces, the
    extreme points) a hair outside the grid, where they are clipped."""
    origin = np.array(origin, dtype=np.float64)
    pitch = np.array(pitch, dtype=np.float64)
    for a in range(3):
        step = 1.0
        for _ in range(64):     # steps of 1, 2, 4, ... ulps
            low_ok = (lo[a] - origin[a]) / pitch[a] >= 0.0
            high_ok = (hi[a] - origin[a]) / pitch[a] <= shape[a]
            if low_ok and high_ok:
                break
            if not low_ok:
                origin[a] -= step * np.spacing(max(abs(origin[a]), abs(lo[a]), pitch[a]))
            if not high_ok:
                pitch[a] += step * np.spacing(pitch[a])
            step *= 2.0
    return origin, pitch


def _target(out, points, resolution, pitch, bounds, device):
    """The grid to write: ``out`` cleared, or a new placed grid."""
    if out is None:
        shape, origin, p = place(points, resolution=resolution, pitch=pitch, bounds=bounds)
        return BitGrid.empty(shape, origin, p, device="cpu" if device == "gl" else device)
    if not isinstance(out, BitGrid):
        raise TypeError(f"`out` must be a hivox.BitGrid, got {type(out).__name__}")
    if resolution is not None or pitch is not None or bounds is not None:
        raise ValueError("`out` fixes the placement: leave `resolution`, `pitch` and `bounds` unset")
    if device != "gl" and out.device != device:
        raise ValueError(f"`out` lives on {out.device!r} but `device` is {device!r}")
    _devices.get(out.device).clear(out.words)
    out.invalidate()
    return out


def _grid_units(points, grid):
    from .backends import cpu
    return cpu.to_grid_units(points, grid.origin, grid.pitch)


def _alpha_inputs(uv, texture, faces, n_vertices, alpha_threshold, method):
    if uv is None and texture is None:
        return None, None
    if uv is None or texture is None:
        raise ValueError("alpha testing needs both `uv` and `texture`")
    if method not in SAMPLING_METHODS:
        raise ValueError(f"alpha-tested triangles need a sampling method ({', '.join(map(repr, SAMPLING_METHODS))}); "
                         f"method={method!r} keeps every voxel a triangle touches")
    u = np.asarray(uv, dtype=np.float64)
    if u.ndim == 2 and u.shape == (n_vertices, 2):
        u = u[faces]
    elif not (u.ndim == 3 and u.shape == (faces.shape[0], 3, 2)):
        raise ValueError(f"`uv` must be per-vertex ({n_vertices}, 2) or per-corner "
                         f"({faces.shape[0]}, 3, 2), got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("`uv` must be finite")
    t = np.asarray(texture)
    if t.ndim == 3 and t.shape[2] == 4:
        t = t[:, :, 3]
    elif t.ndim != 2:
        raise ValueError(f"`texture` must be (H, W) alpha or (H, W, 4) RGBA, got shape {t.shape}")
    if t.shape[0] < 1 or t.shape[1] < 1:
        raise ValueError(f"`texture` must not be empty, got shape {t.shape}")
    alpha = t.astype(np.float32) / 255.0 if t.dtype == np.uint8 else t.astype(np.float32)
    thr = float(alpha_threshold)
    if not math.isfinite(thr):
        raise ValueError(f"`alpha_threshold` must be finite, got {alpha_threshold!r}")
    return np.ascontiguousarray(u), np.ascontiguousarray(alpha)


def _backend(device):
    if device == "cpu":
        from .backends import cpu
        return cpu
    if device == "gl":
        from .backends import gl
        return gl
    from .backends import cuda
    return cuda


# -------------------------------------------------------------- voxelizers

def voxelize(mesh_or_vertices, faces=None, *, resolution=None, pitch=None, bounds=None,
             method="conservative", device="cpu", uv=None, texture=None, alpha_threshold=0.5,
             out=None, fill=None):
    """Voxelize a triangle mesh into a :class:`hivox.BitGrid`.

    Parameters
    ----------
    mesh_or_vertices : (V, 3) array, trimesh.Trimesh / Scene, or path
        Vertices (with ``faces``), a mesh object, or a mesh file (loaded with
        trimesh, scenes flattened).
    faces : (F, 3) int array, optional
    resolution : int or (3,) ints, optional
        N for an N^3 grid of cubic voxels over the cube enclosing ``bounds``
        (centred), or an exact shape over ``bounds``.  Default 128.
    pitch : float or (3,) floats, optional
        Voxel size instead of ``resolution``; origin at the ``bounds`` min.
    bounds : (2, 3) array, optional
        World box to place the grid on; default the mesh's bounding box.
        Pass the same ``bounds`` to align grids across meshes.
    method : {"conservative", "paper", "single-axis"}
        See the module docstring.
    device : {"cpu", "cuda", "cuda:N", "gl"}
    uv, texture, alpha_threshold : optional
        Alpha-tested triangles (sampling methods only): per-vertex (V, 2) or
        per-corner (F, 3, 2) texture coordinates (v up, image row 0 at the
        top), an (H, W) alpha or (H, W, 4) RGBA image (uint8 scaled to [0, 1]),
        nearest texel with repeat wrap; fragments whose alpha is below the
        threshold are killed.
    out : BitGrid, optional
        Re-voxelize into this grid (cleared first, no reallocation); its
        placement is kept.
    fill : {None, "parity", "vote", "winding", "flood"}
        Solid voxelization: also set the voxels whose centre is inside (see :mod:`hivox.fill`).

    Returns
    -------
    BitGrid
        Geometry outside the grid is clipped, never wrapped.
    """
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    from .fill import check_fill, fill_into  # fill=: the solid interior, hivox/fill.py
    check_fill(fill, mesh_or_vertices, faces)
    device = _devices.normalize(device)
    backend = _backend(device)
    vertices, faces = load_mesh(mesh_or_vertices, faces)
    if _is_gpu_array(vertices) or _is_gpu_array(faces):
        return backend.voxelize_device_arrays(vertices, faces, device=device, resolution=resolution, pitch=pitch,
                                              bounds=bounds, method=method, uv=uv, texture=texture,
                                              alpha_threshold=alpha_threshold, out=out)
    vertices = as_points(vertices, "vertices")
    faces = as_faces(faces, vertices.shape[0])
    uv_c, alpha = _alpha_inputs(uv, texture, faces, vertices.shape[0], alpha_threshold, method)
    grid = _target(out, vertices, resolution, pitch, bounds, device)
    backend.voxelize_triangles_into(grid, _grid_units(vertices, grid), faces, METHODS[method],
                                    uv_c, alpha, float(alpha_threshold))
    return fill_into(grid, vertices, faces, fill)


def voxelize_points(points, *, resolution=None, pitch=None, bounds=None, device="cpu", out=None):
    """Set the voxel containing each point (floor rule, closed max face).

    Placement arguments as in :func:`voxelize`; points outside are dropped.
    """
    device = _devices.normalize(device)
    backend = _backend(device)
    pts = as_points(points, "points")
    grid = _target(out, pts, resolution, pitch, bounds, device)
    backend.voxelize_points_into(grid, _grid_units(pts, grid))
    return grid


def voxelize_lines(segments, *, resolution=None, pitch=None, bounds=None, device="cpu", out=None):
    """Set every voxel whose closed box meets a closed segment.

    ``segments`` is (S, 2, 3): start and end of each segment.  Placement
    arguments as in :func:`voxelize`.  A segment is voxelized as the
    degenerate triangle (a, b, b) by the conservative method: one formula.
    """
    device = _devices.normalize(device)
    backend = _backend(device)
    s = np.asarray(segments)
    if s.ndim != 3 or s.shape[1:] != (2, 3):
        raise ValueError(f"`segments` must have shape (S, 2, 3), got {s.shape}")
    pts = as_points(s.reshape(-1, 3), "segments")
    n = s.shape[0]
    faces = np.stack([np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2), np.arange(1, 2 * n, 2)], axis=1)
    grid = _target(out, pts, resolution, pitch, bounds, device)
    if hasattr(backend, "voxelize_lines_into"):  # native line primitives (gl), same voxel set
        backend.voxelize_lines_into(grid, _grid_units(pts, grid).reshape(n, 2, 3))
        return grid
    backend.voxelize_triangles_into(grid, _grid_units(pts, grid), faces.astype(np.int64),
                                    METHODS["conservative"], None, None, 0.5)
    return grid


__all__ = ["voxelize", "voxelize_points", "voxelize_lines", "place", "METHODS"]
