"""The two OR pyramids of paper section 2.3, built from the words with bitwise
operations only (never through a dense array).

``levels[k]`` (Figure 4a, the paper's "octree-like" mip pyramid)
    shape ``(ceil(nx / 2^k), ceil(ny / 2^k), nz)``: each column is the OR of
    its 2x2 child columns, the full z resolution kept, so one word fetch tells
    which z cells of a whole column block are occupied (what the traversal's
    adaptive column mask reads).  ``levels[0]`` is the grid itself; the last
    level is 1 x 1 (``K = ceil(log2(max(nx, ny)))``).
``octree[k]`` (Figure 4b, the standard octree)
    shape ``(ceil(nx / 2^k), ceil(ny / 2^k), ceil(nz / 2^k))``: each voxel the
    OR of its 2^k cube, made by OR-ing pairs of bits within the words.  Runs
    until 1 x 1 x 1, so it has ``ceil(log2(max(nx, ny, nz))) + 1`` entries.

Each level is itself a :class:`hivox.BitGrid` with the same origin and pitch
scaled by 2^k on the reduced axes: voxel (I, J, K) of a level covers the world
box of the children it ORs (clipped by nothing: the last cell of an odd axis
extends past the grid, and holds only the children that exist).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _devices
from ._inputs import levels_shapes, octree_shapes, words_shape
from ._typing import Shape, Words
from .grid import BitGrid


class Hierarchy:
    """The xy-mip pyramid (``levels``) and the octree (``octree``) of a grid.

    Build with ``grid.hierarchy()`` or ``Hierarchy.build(grid)``;
    ``rebuild()`` refreshes every level in place after the grid's words
    changed (no reallocation, for dynamic scenes).
    """

    grid: BitGrid
    levels: list[BitGrid]
    octree: list[BitGrid]
    octree_flat: Words | None
    _packed: dict[str, Any]

    def __init__(self, grid: BitGrid, levels: list[BitGrid], octree: list[BitGrid]) -> None:
        self.grid = grid
        self.levels = levels
        self.octree = octree
        # the words of octree[1:], back to back in one buffer (octree[k].words
        # are views of it), when build() made them: the collision queries
        # read the whole octree through it without packing a copy
        self.octree_flat = None
        self._packed = {}       # per-backend cache of the collision tables

    @property
    def device(self) -> str:
        return self.grid.device

    @property
    def shape(self) -> Shape:
        return self.grid.shape

    @classmethod
    def build(cls, grid: BitGrid) -> Hierarchy:
        ops = _devices.backend(grid.device)
        levels = [grid]
        for k, s in enumerate(levels_shapes(grid.shape)[1:], start=1):
            pitch = grid.pitch * np.array([2.0 ** k, 2.0 ** k, 1.0])
            levels.append(BitGrid(ops.zeros(words_shape(s)), s, grid.origin, pitch,
                                  device=grid.device))
        octree = [grid]
        shapes = octree_shapes(grid.shape)[1:]
        flat, views = ops.zeros_levels([words_shape(s) for s in shapes])
        for k, (s, w) in enumerate(zip(shapes, views), start=1):
            octree.append(BitGrid(w, s, grid.origin, grid.pitch * 2.0 ** k, device=grid.device))
        h = cls(grid, levels, octree)
        h.octree_flat = flat
        h.rebuild()
        return h

    def rebuild(self) -> Hierarchy:
        """Recompute every level from ``levels[0]`` (the grid's words)."""
        _devices.backend(self.grid.device).rebuild_hierarchy(
            [g.words for g in self.levels], [g.words for g in self.octree])
        return self

    def __len__(self) -> int:
        return len(self.levels)

    def __repr__(self) -> str:
        return (f"Hierarchy(shape={self.grid.shape}, levels={len(self.levels)}, "
                f"octree={len(self.octree)}, device={self.grid.device!r})")

