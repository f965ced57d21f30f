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

from __future__ import annotations

import numpy as np

from . import _devices
from ._typing import ArrayLike, Device, Fill, LatticeLike, Mesh, Method, Resolution
from ._inputs import (METHODS, SAMPLING_METHODS, alpha_inputs, as_faces, as_points,  # noqa: F401
                      check_method, check_out_placement, check_voxelization_memory,
                      is_gpu_array, one_memory_reading, place)
from .io.mesh import load_mesh
from .grid import BitGrid


def _target(backend, out, points, resolution, pitch, bounds, lattice, faces=None, uv=None,
            alpha=None):
    """The grid to write: ``out`` cleared, or a new grid placed on ``points``
    (with ``faces``: once the triangle voxelization's peak memory is known
    to fit, :func:`_check_memory`)."""
    if out is None:
        with one_memory_reading():   # the three checks below read the limits once
            shape, origin, p = place(points, resolution=resolution, pitch=pitch, bounds=bounds,
                                     lattice=lattice)
            if faces is not None:
                _check_memory(backend, shape, points, faces, origin, p, uv, alpha)
            return BitGrid.empty(shape, origin, p, device=backend.grid_device)
    _check_out(backend, out, resolution, pitch, bounds, lattice)
    _devices.backend(out.device).clear(out.words)
    out.invalidate()
    return out


def _check_memory(backend, shape, vertices, faces, origin, pitch, uv, alpha):
    """Refuse, before the grid is allocated, a triangle voxelization whose
    peak (words and the driver's scratch) does not fit what this process
    may allocate (:func:`hivox._inputs.check_voxelization_memory`).  The
    bound that counts one work item per 8 grid rows per triangle is checked
    first (no pass over the mesh); only when it does not fit are the rows
    each triangle spans counted."""
    kind = _devices.kind(backend.name)
    counts = dict(n_vertices=vertices.shape[0], n_faces=faces.shape[0], uv=uv is not None,
                  alpha_bytes=0 if alpha is None else int(alpha.nbytes))
    try:
        check_voxelization_memory(shape, kind, **counts)
    except MemoryError:
        check_voxelization_memory(shape, kind, vertices=vertices, faces=faces, origin=origin,
                                  pitch=pitch, **counts)


def _check_out(backend, out, resolution, pitch, bounds, lattice=None):
    if not isinstance(out, BitGrid):
        raise TypeError(f"`out` must be a hivox.BitGrid, got {type(out).__name__}")
    check_out_placement(resolution, pitch, bounds)
    if lattice is not None:
        raise ValueError("`out` fixes the placement: leave `lattice` unset")
    if out.device != backend.grid_device:
        raise ValueError(f"`out` lives on {out.device!r} but `device` is {backend.name!r}")


def _grid_units(backend, points, grid):
    return backend.to_grid_units(points, grid.origin, grid.pitch)


def _voxelize_gpu_arrays(backend, vertices, faces, resolution, pitch, bounds, lattice, method, uv,
                         texture, alpha_threshold, out):
    """GPU vertex / face arrays, read in place: checked on the GPU (one small
    reduction, one small copy back) before the grid is placed or written."""
    if out is not None:
        _check_out(backend, out, resolution, pitch, bounds, lattice)
        known = (out.origin, out.pitch)
    elif bounds is not None:
        shape, origin, p = place(np.empty((0, 3)), resolution=resolution, pitch=pitch,
                                 bounds=bounds, lattice=lattice)
        known = (origin, p)
    else:
        known = None
    mesh = backend.device_mesh(vertices, faces, method=method, uv=uv, texture=texture,
                               alpha_threshold=alpha_threshold, placement=known)
    if out is not None:
        grid = out
        backend.clear(grid.words)
        grid.invalidate()
    else:
        if known is None:
            shape, origin, p = place(np.empty((0, 3)), resolution=resolution, pitch=pitch,
                                     bounds=mesh.bounds, lattice=lattice)
        grid = BitGrid.empty(shape, origin, p, device=backend.grid_device)
    backend.voxelize_device_mesh(grid, mesh)
    return grid


# -------------------------------------------------------------- voxelizers

def voxelize(mesh_or_vertices: Mesh, faces: ArrayLike | None = None, *,
             resolution: Resolution | None = None, pitch: ArrayLike | None = None,
             bounds: ArrayLike | None = None, method: Method = "conservative",
             device: Device = "cpu", uv: ArrayLike | None = None, texture: ArrayLike | None = None,
             alpha_threshold: float = 0.5, out: BitGrid | None = None, fill: Fill | None = None,
             lattice: LatticeLike | None = None) -> BitGrid:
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
    lattice : {None, "hivox", "open3d", "trimesh"} or (3,) point, optional
        Where the voxels lie (needs ``pitch``; see :func:`hivox.place`):
        ``"open3d"`` gives Open3D's grid for ``voxel_size=pitch`` (origin
        ``min - pitch / 2``; with the default ``method`` the voxel set equals
        ``VoxelGrid.create_from_triangle_mesh``'s, index for index),
        ``"trimesh"`` trimesh's (centres on multiples of ``pitch``;
        ``mesh.voxelized(pitch)`` samples the surface, so its voxels are a
        subset of the conservative set on the same lattice), a point puts
        voxel corners on ``point + Z^3 * pitch`` (grids of different meshes
        line up).  Default: today's placement.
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
        Solid voxelization: also set the voxels whose centre is inside (see :mod:`hivox.apps.fill`).

    Returns
    -------
    BitGrid
        Geometry outside the grid is clipped, never wrapped.
    """
    code = check_method(method)
    from .apps.fill import check_fill, fill_into  # fill=: the solid interior
    check_fill(fill, mesh_or_vertices, faces)
    backend = _devices.backend(device)
    vertices, faces = load_mesh(mesh_or_vertices, faces)
    if is_gpu_array(vertices) or is_gpu_array(faces):
        return _voxelize_gpu_arrays(backend, vertices, faces, resolution, pitch, bounds, lattice,
                                    method, uv, texture, alpha_threshold, out)
    vertices = as_points(vertices, "vertices")
    faces = as_faces(faces, vertices.shape[0])
    uv_c, alpha = alpha_inputs(uv, texture, faces, vertices.shape[0], alpha_threshold, method)
    grid = _target(backend, out, vertices, resolution, pitch, bounds, lattice, faces, uv_c, alpha)
    backend.voxelize_triangles_into(grid, _grid_units(backend, vertices, grid), faces, code,
                                    uv_c, alpha, float(alpha_threshold))
    return fill_into(grid, vertices, faces, fill)


def voxelize_points(points: ArrayLike, *, resolution: Resolution | None = None,
                    pitch: ArrayLike | None = None, bounds: ArrayLike | None = None,
                    device: Device = "cpu", out: BitGrid | None = None,
                    lattice: LatticeLike | None = None) -> BitGrid:
    """Set the voxel containing each point (floor rule, closed max face).

    Placement arguments (``lattice`` too) as in :func:`voxelize`; points
    outside are dropped.  ``lattice="open3d"`` gives the voxels of Open3D's
    ``VoxelGrid.create_from_point_cloud(pcd, voxel_size=pitch)`` (the same
    ``floor((p - origin) / voxel_size)``).
    """
    backend = _devices.backend(device)
    pts = as_points(points, "points")
    grid = _target(backend, out, pts, resolution, pitch, bounds, lattice)
    backend.voxelize_points_into(grid, _grid_units(backend, pts, grid))
    return grid


def voxelize_lines(segments: ArrayLike, *, resolution: Resolution | None = None,
                   pitch: ArrayLike | None = None, bounds: ArrayLike | None = None,
                   device: Device = "cpu", out: BitGrid | None = None,
                   lattice: LatticeLike | None = None) -> BitGrid:
    """Set every voxel whose closed box meets a closed segment.

    ``segments`` is (S, 2, 3): start and end of each segment.  Placement
    arguments (``lattice`` too) as in :func:`voxelize`.  A segment is voxelized as the
    degenerate triangle (a, b, b) by the conservative method: one formula.
    """
    backend = _devices.backend(device)
    s = np.asarray(segments)
    if s.ndim != 3 or s.shape[1:] != (2, 3):
        raise ValueError(f"`segments` must have shape (S, 2, 3), got {s.shape}")
    pts = as_points(s.reshape(-1, 3), "segments")
    grid = _target(backend, out, pts, resolution, pitch, bounds, lattice)
    backend.voxelize_lines_into(grid, _grid_units(backend, pts, grid).reshape(s.shape[0], 2, 3))
    return grid


__all__ = ["voxelize", "voxelize_points", "voxelize_lines", "place", "METHODS"]
