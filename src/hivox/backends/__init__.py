"""Backends: one folder per device, each offering the same :class:`Backend`.

``cpu/`` (Numba, the default), ``cuda/`` (numba-cuda) and ``gl/``
(moderngl on EGL).  The front end never names a backend module and never
compares device strings: it asks :func:`hivox._devices.backend` for the
object of a device and calls the methods below.  A backend imports only the
layers beneath it (``_kernels``, ``_inputs``, ``_config``, ``_jit``, its own
folder), never a front-end module.

Adding a backend is a folder with a ``backend(index)`` factory and one line
in ``hivox._devices.REGISTRY``.

The protocol, written once
--------------------------
Attributes

``name``         the canonical device string (``"cpu"``, ``"cuda:0"``, ``"gl"``)
``kind``         ``"cpu"``, ``"cuda"`` or ``"gl"``
``index``        the GPU index for CUDA, else None
``grid_device``  where the grids it voxelizes into live (``"cpu"`` for gl,
                 which returns its grids on the host)
``host_words``   whether the words of its grids are NumPy arrays
``features``     what it offers beyond voxelization: a subset of
                 {"apps", "trace", "render"}

Words (arrays of ``uint32`` of a grid's ``words`` shape, on this device)

``zeros(shape)``, ``zeros_levels(shapes) -> (flat, views)``, ``copy(words)``,
``count(words) -> int``, ``clear(words)``, ``to_host(words) -> ndarray``,
``from_host(ndarray) -> words``

Voxelization (vertices already in grid units, ``grid.words`` cleared)

``voxelize_triangles_into(grid, verts, faces, method, uv, alpha, threshold)``,
``voxelize_points_into(grid, points)``, ``voxelize_lines_into(grid, segments)``
(the same voxels as the degenerate triangles (a, b, b) conservatively),
``to_grid_units(points, origin, pitch)``; GPU arrays read in place:
``device_mesh(vertices, faces, method=, uv=, texture=, alpha_threshold=,
placement=)`` checks them on the GPU, ``voxelize_device_mesh(grid, mesh)``
voxelizes them

Hierarchy

``rebuild_hierarchy(levels, octree)`` (lists of words, entry 0 the grid's)

Layers above voxelization, as modules loaded on first use

``apps``   solid fill, operators, resampling, collision, distance fields
``trace``  ray queries and the shadow / AO renderers

:meth:`require` raises the one error for a feature a device lacks.
"""

from __future__ import annotations


class Backend:
    """Shared behaviour of every backend (subclassed per device)."""

    name = kind = ""
    index: int | None = None
    grid_device = "cpu"
    host_words = True
    features: frozenset[str] = frozenset()

    def require(self, feature, what):
        """Raise ValueError when this device lacks ``feature`` (one of
        ``features``), naming ``what`` the caller asked for."""
        if feature not in self.features:
            raise ValueError(f"`device` {self.name!r} has no {what}; use 'cpu' or 'cuda'")
        return self

    def device_mesh(self, vertices, faces, **kw):
        """GPU vertex / face arrays, checked on the GPU (CUDA backends only)."""
        raise TypeError(f"GPU arrays were given with device={self.name!r}; pass device='cuda' "
                        f"or copy them to the host first")

    def voxelize_lines_into(self, grid, segments):
        """Segments (S, 2, 3) in grid units as the degenerate triangles
        (a, b, b), conservatively (what every backend without native lines
        does: one formula)."""
        import numpy as np
        n = segments.shape[0]
        pts = np.ascontiguousarray(segments.reshape(-1, 3))
        a = np.arange(0, 2 * n, 2, dtype=np.int64)
        faces = np.stack([a, a + 1, a + 1], axis=1)
        self.voxelize_triangles_into(grid, pts, faces, 0, None, None, 0.5)

    def __repr__(self):
        return f"<hivox backend {self.name!r}>"


__all__ = ["Backend"]
