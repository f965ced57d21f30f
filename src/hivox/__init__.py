"""hivox: real-time hierarchical binary voxelization (after Forest, Barthe and
Paulin, "Real-Time Hierarchical Binary-Scene Voxelization").

The grid convention is documented once, in :mod:`hivox.grid`.
"""

from .grid import BitGrid
from .hierarchy import Hierarchy
from .voxelize import voxelize, voxelize_lines, voxelize_points, place
from . import scenes
from .io.formats import load, save
from .io.convert import from_trimesh_voxels, to_torch
from .trace import first_hit, occluded
from .rendering.shadows import render_shadows
from .rendering.ao import ambient_occlusion, render_grid_ao
from .rendering.preview import render, slices
from .scale.tiled import TiledGrid, voxelize_tiled, open_tiled as open  # noqa: A001 - hivox.open is public
from .scale import batch, tiled  # noqa: F401 - `from hivox import batch` is documented
from .apps.fill import NotWatertightWarning, fill_enclosed, interior
from .apps.ops import resample
from .apps.collide import Collision, collide
from .apps.distance import distance_field
from .apps.repair import repair

from ._version import __version__
from .viewer import show

__all__ = ["BitGrid", "Hierarchy", "voxelize", "voxelize_points", "voxelize_lines", "place",
           "scenes", "__version__",
           "save", "load", "from_trimesh_voxels", "to_torch",
           "occluded", "first_hit", "render_shadows",
           "voxelize_tiled", "open", "TiledGrid",
           "interior", "fill_enclosed", "NotWatertightWarning", "resample", "collide", "Collision",
           "distance_field", "repair", "ambient_occlusion", "show", "render", "slices",
           "render_grid_ao"]
