"""The CPU backend (Numba, the default): ``device="cpu"``.

``voxelize.py`` the triangle / point drivers (one window driver for grids and
tiles), ``words.py`` the pyramids' reductions and grid queries, ``apps.py``
the applications' drivers, ``trace.py`` the ray queries and renderers.  All
run the shared bodies of :mod:`hivox._kernels`.
"""

import importlib

import numpy as np

from .. import Backend
from ..._inputs import level_views, levels_size


class CPUBackend(Backend):
    name = kind = "cpu"
    grid_device = "cpu"
    host_words = True
    features = frozenset({"apps", "trace", "render", "tiles"})

    # ------------------------------------------------------------ words
    def zeros(self, shape):
        return np.zeros(shape, np.uint32)

    def zeros_levels(self, shapes):
        flat = np.zeros(levels_size(shapes), np.uint32)
        return flat, level_views(flat, shapes)

    def copy(self, words):
        return words.copy()

    def count(self, words):
        from .words import count
        return count(words)

    def clear(self, words):
        words.fill(0)

    def to_host(self, words):
        return words

    def indices(self, words):
        """(K, 3) int64 indices of the set voxels of host ``words``, C order."""
        from .words import indices
        return indices(words)

    def voxel_indices(self, points, shape):
        """Index of the voxel holding each point (grid units), -1 per axis
        outside (floor rule, closed max face)."""
        from .voxelize import voxel_indices
        return voxel_indices(points, shape)

    def contains(self, words, points, shape):
        """Whether the voxel holding each point (grid units) is set."""
        from .words import contains
        return contains(words, points, shape)

    def from_host(self, host_words):
        return np.ascontiguousarray(host_words, dtype=np.uint32)

    # ------------------------------------------------------------ voxelization
    def to_grid_units(self, points, origin, pitch):
        from .voxelize import to_grid_units
        return to_grid_units(points, origin, pitch)

    def voxelize_triangles_into(self, grid, verts, faces, method, uv, alpha, threshold):
        from .voxelize import voxelize_window
        voxelize_window(verts, faces, grid.words, grid.shape, (0, 0, 0), method, uv, alpha,
                        threshold)

    def voxelize_window(self, verts, faces, words, shape, start, method, uv, alpha, threshold):
        """Triangles (the whole grid's units) into the host ``words`` of the
        window of a ``shape`` grid starting at voxel ``start`` (a tile)."""
        from .voxelize import voxelize_window
        voxelize_window(verts, faces, words, shape, start, method, uv, alpha, threshold)

    def voxelize_points_into(self, grid, points):
        from .voxelize import voxelize_points
        voxelize_points(points, grid.words, grid.shape)

    # ------------------------------------------------------------ hierarchy
    def rebuild_hierarchy(self, levels, octree):
        from .words import mip_xy, mip_xyz
        for k in range(1, len(levels)):
            mip_xy(levels[k - 1], levels[k])
        for k in range(1, len(octree)):
            mip_xyz(octree[k - 1], octree[k])

    # ------------------------------------------------------------ layers above
    @property
    def apps(self):
        return importlib.import_module(".apps", __name__)

    @property
    def trace(self):
        return importlib.import_module(".trace", __name__)


_BACKEND = CPUBackend()


def backend(index=None):
    """The CPU backend (the registry's factory)."""
    return _BACKEND


__all__ = ["CPUBackend", "backend"]
