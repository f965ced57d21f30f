"""The type aliases of hivox's annotations, each decided here once.

A foundation module: it imports nothing of hivox, so every layer may use it
(``from ._typing import ...``; the names cost nothing at run time).

Each ``Literal`` below spells out a fixed set of strings that the code checks
at run time against a tuple or dict of its own (named beside each alias);
``tests/test_typing.py`` checks that every pair agrees, so a new value is
added in both places or the test fails.  The numpydoc docstrings stay the
documentation of what each argument means.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any, Literal, SupportsIndex, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, DTypeLike, NDArray

__all__ = ["ArrayLike", "DTypeLike", "NDArray", "PathLike", "Device", "Words", "Shape", "ShapeLike", "Resolution", "Vec3",
           "Ground",
           "Method", "Lattice", "LatticeLike", "Fill", "Rule", "Surface", "Offset", "Axis",
           "Pyramid", "RenderMethod", "Sampling", "Traversal",
           "ConservativeRaster", "GLWriter", "Primitive", "MeshMode", "Projection", "Mesh"]

#: A file system path: a string or an ``os.PathLike`` (``pathlib.Path``).
PathLike: TypeAlias = str | os.PathLike[str]

#: A device string: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"gl"``
#: (parsed in one place, ``hivox._devices``; ``cuda:N`` makes it open-ended).
Device: TypeAlias = str

#: A grid's packed words: a ``(nx, ny, nw)`` uint32 NumPy array on the host,
#: a CUDA device array (numba's, or a ``DeviceWords``) for grids on a GPU.
Words: TypeAlias = Any

#: A grid shape ``(nx, ny, nz)``, as grids store it (a tuple of three ints).
Shape: TypeAlias = tuple[int, ...]

#: What a shape argument takes: three ints, or an integer array.
ShapeLike: TypeAlias = Iterable[int] | NDArray[np.integer[Any]]

#: ``resolution=``: N (an N^3 grid) or three sizes ``(nx, ny, nz)``.
Resolution: TypeAlias = SupportsIndex | Sequence[SupportsIndex]

#: Three float64 numbers: an origin, a pitch, a point, a direction.
Vec3: TypeAlias = NDArray[np.float64]

#: ``ground=`` of the soft-shadow and ambient-occlusion renderers: a receiver
#: quad under the object (True), none (False), or receiver triangles
#: ``(vertices, faces)``.
Ground: TypeAlias = bool | tuple[ArrayLike, ArrayLike]

#: A mesh: ``(V, 3)`` vertices (with ``faces``), a trimesh object or
#: anything with ``vertices`` and ``faces``, or a mesh file's path.
Mesh: TypeAlias = Any

#: Voxelization methods: the keys of ``hivox._inputs.METHODS``.
Method: TypeAlias = Literal["conservative", "paper", "single-axis"]

#: Named lattices of ``place(lattice=...)``: ``hivox._inputs.LATTICES``.
Lattice: TypeAlias = Literal["hivox", "open3d", "trimesh"]

#: What ``lattice=`` takes: a named lattice or an anchor point ``(x, y, z)``.
LatticeLike: TypeAlias = Lattice | Sequence[float] | NDArray[Any]

#: Solid fills: ``hivox.apps.fill.FILLS``.
Fill: TypeAlias = Literal["parity", "vote", "winding", "flood"]

#: Resampling rules: the keys of ``hivox.apps.ops.RULES``.
Rule: TypeAlias = Literal["centre", "center", "overlap"]

#: Output surfaces of ``repair``: ``hivox.apps.repair.SURFACES``.
Surface: TypeAlias = Literal["faces", "marching_cubes"]

#: Where ``repair`` puts the surface in the shell: ``hivox.apps.repair.OFFSETS``.
Offset: TypeAlias = Literal["outer", "mid"]

#: World axis names: the keys of ``hivox.rendering.camera.AXES``.
Axis: TypeAlias = Literal["x", "y", "z"]

#: The hierarchy's two pyramids, as pictures and the viewer name them:
#: ``hivox.viewer.page.PYRAMIDS`` and ``hivox.rendering.preview.PYRAMIDS``.
Pyramid: TypeAlias = Literal["octree", "xy"]

#: The ray walks of ``hivox.trace.TRAVERSALS``: the pyramid, or the finest level only.
Traversal: TypeAlias = Literal["hierarchical", "flat"]

#: How ``render`` finds what each pixel sees: ``hivox.rendering.preview.RENDER_METHODS``.
RenderMethod: TypeAlias = Literal["auto", "trace", "project"]

#: The GL pipeline's options: ``hivox.backends.gl._pipeline``'s ``SAMPLINGS``,
#: ``CONSERVATIVE_RASTERS`` and ``WRITERS``.
Sampling: TypeAlias = Literal["exact", "raster"]
ConservativeRaster: TypeAlias = Literal["auto", "nv", "dilate"]
GLWriter: TypeAlias = Literal["atomic", "logic-op"]

#: What a ``hivox.gl.GLMesh`` holds: ``hivox.gl.PRIMITIVES``.
Primitive: TypeAlias = Literal["triangles", "points", "lines"]

#: The viewer's mesh modes: ``hivox.viewer.page.MESH_MODES``.
MeshMode: TypeAlias = Literal["off", "both", "only"]

#: The viewer's projections: ``hivox.viewer.camera.PROJECTIONS``.
Projection: TypeAlias = Literal["perspective", "orthographic"]
