"""hivox: real-time hierarchical binary voxelization (after Forest, Barthe and
Paulin, "Real-Time Hierarchical Binary-Scene Voxelization").

The grid convention is documented once, in :mod:`hivox.grid`.
"""

from .grid import BitGrid
from .hierarchy import Hierarchy
from .voxelize import voxelize, voxelize_lines, voxelize_points, place
from . import scenes
from .io.formats import load, save
from .convert import from_trimesh_voxels, to_torch
from .trace import first_hit, occluded
from .shadows import render_shadows

__version__ = "0.1.0"

__all__ = ["BitGrid", "Hierarchy", "voxelize", "voxelize_points", "voxelize_lines", "place",
           "scenes", "__version__",
           "save", "load", "from_trimesh_voxels", "to_torch",
           "occluded", "first_hit", "render_shadows"]
