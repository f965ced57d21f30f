"""Hierarchical collision detection between two voxelized shapes (paper
section 3.2: "hierarchical collision detection").

:func:`collide` walks the two octrees (``Hierarchy.octree``) from the coarsest
level down, descending only where both shapes are set, so empty space is
discarded a whole node at a time and a yes/no query stops at the first
contact.  The maths is in ``_kernels/collide.py``; the drivers in
``backends/cpu/apps.py`` and ``backends/cuda/apps.py``.

What a contact is
-----------------
Same placement: a voxel set in both grids (the answer equals the dense
``a & b``).  Rigid transform ``T``: a pair of set voxels, one of ``a`` and one
of ``b`` (its box moved by ``T``), whose CLOSED boxes intersect.  The node
tests are conservative (every comparison widened by ``slack``): no contact
is ever missed; boxes that miss each other by less than ``slack`` may be
reported (measured against the exact float64 box test in the tests and the
benchmark).  Voxelized shapes are conservative covers of their meshes, so a
mesh contact always shows as a voxel contact; the converse holds within a
voxel.
"""

from __future__ import annotations

import numpy as np

from .. import _devices
from .._typing import ArrayLike, NDArray
from ..grid import BitGrid
from ..hierarchy import Hierarchy

START_ITEMS = 1 << 12       # a work item per node of the finest level with at most this many


class Collision:
    """Result of :func:`collide`: true when the shapes touch.

    Attributes
    ----------
    hit : bool
    pairs : int
        Contact voxels (same placement) or contact voxel pairs (transform)
        found; only a lower bound (>= 1 when hit) unless contacts were asked
        for, since a yes/no query stops early.
    a, b : BitGrid or None
        With ``contacts=True``: the voxels of ``a`` touching ``b``, in ``a``'s
        placement, and the voxels of ``b`` touching ``a``, in ``b``'s.
    """

    __slots__ = ("hit", "pairs", "a", "b")

    hit: bool
    pairs: int
    a: BitGrid | None
    b: BitGrid | None

    def __init__(self, hit: object, pairs: int, a: BitGrid | None = None,
                 b: BitGrid | None = None) -> None:
        self.hit = bool(hit)
        self.pairs = int(pairs)
        self.a = a
        self.b = b

    def __bool__(self) -> bool:
        return self.hit

    def __repr__(self) -> str:
        return f"Collision(hit={self.hit}, pairs={self.pairs})"


def _hierarchy(x: BitGrid | Hierarchy, name: str) -> Hierarchy:
    if isinstance(x, Hierarchy):
        return x
    if isinstance(x, BitGrid):
        return x.hierarchy()
    raise TypeError(f"`{name}` must be a hivox.BitGrid or hivox.Hierarchy, got {type(x).__name__}")


def _rigid(transform: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    T = np.asarray(transform, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"`transform` must be a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("`transform` must be finite")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
        raise ValueError(f"`transform` must be rigid (last row 0 0 0 1), got last row {T[3].tolist()}")
    R = T[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > 1e-6:
        raise ValueError(f"`transform` must be rigid (a rotation and a translation), but its 3x3 "
                         f"part is {err:.2g} away from orthonormal; scale the grid instead")
    return np.ascontiguousarray(R), np.ascontiguousarray(T[:3, 3])


def _octree_arrays(h, apps):
    """``(w0, buf, table)`` of h's octree for the backend ``apps`` (see
    ``_kernels/collide.py``): the grid's words (flat), the words of levels 1 and up
    back to back, and the level table.  For a hierarchy from
    ``Hierarchy.build`` the buffer is the levels' own storage
    (``h.octree_flat``), so this is cached on h and never goes stale; a
    hierarchy assembled by hand has its levels packed into a fresh buffer."""
    cached = h._packed.get(apps.__name__)
    if cached is not None:
        return cached
    oc = h.octree
    sizes = [int(np.prod(g.words.shape)) for g in oc]
    table = np.zeros((len(oc), 5), np.int64)
    table[2:, 0] = np.cumsum(sizes[1:-1], dtype=np.int64)   # level l at sum(sizes[1:l])
    for l, g in enumerate(oc):
        table[l, 1:4] = g.shape
        table[l, 4] = g.words.shape[2]
    w0, table = apps.words_array(oc[0].words), apps.table(table, oc[0].words)
    if h.octree_flat is None:
        return w0, apps.pack_levels(oc[1:]), table
    out = w0, apps.words_array(h.octree_flat), table
    h._packed[apps.__name__] = out
    return out


def _start_level(octree: list[BitGrid]) -> int:
    for l, g in enumerate(octree):
        if np.prod(g.shape) <= START_ITEMS:
            return l
    return len(octree) - 1


def collide(a: BitGrid | Hierarchy, b: BitGrid | Hierarchy, *, transform: ArrayLike | None = None,
            contacts: bool = False, slack: float | None = None) -> Collision:
    """Whether two voxelized shapes touch.

    Parameters
    ----------
    a, b : BitGrid or Hierarchy
        On the same device (CPU or CUDA).  Their octrees are built (and
        cached) by ``grid.hierarchy()`` when grids are given.
    transform : (4, 4) array, optional
        Rigid transform taking ``b``'s world frame into ``a``'s.  Without it,
        grids with the same placement use the direct AND descent; grids with
        different placements are compared in the shared world frame.
    contacts : bool
        Also return the contact voxels (visits every contact instead of
        stopping at the first).
    slack : float, optional
        World-unit widening of the box tests of the transformed query
        (default ``1e-9`` times the scene's coordinate scale).

    Returns
    -------
    Collision
        Truthy when they touch; ``.a`` / ``.b`` hold the contacts on request.
    """
    ha = _hierarchy(a, "a")
    hb = _hierarchy(b, "b")
    ga, gb = ha.grid, hb.grid
    if ga.device != gb.device:
        raise ValueError(f"`a` and `b` must be on the same device, got {ga.device!r} and {gb.device!r}")
    apps = _devices.apps(ga.device)
    want = bool(contacts)
    if transform is None and ga.same_placement(gb):
        ls = _start_level(ha.octree)
        items = int(np.prod(ha.octree[ls].shape))
        hit, pairs, words = apps.collide_same(_octree_arrays(ha, apps), _octree_arrays(hb, apps),
                                              ls, items, want, ga.words.shape)
        if not want:
            return Collision(hit, pairs)
        grid = BitGrid(words, ga.shape, ga.origin, ga.pitch, device=ga.device)
        return Collision(hit, pairs, grid, BitGrid(apps.copy_words(words), gb.shape, gb.origin,
                                                   gb.pitch, device=gb.device))
    R, t = _rigid(np.eye(4) if transform is None else transform)
    if slack is None:
        scale = max(np.abs(ga.bounds).max(), np.abs(gb.bounds).max() + np.abs(t).max(), 1.0)
        slack = 1e-9 * scale
    else:
        slack = float(slack)
        if not (slack >= 0.0 and np.isfinite(slack)):
            raise ValueError(f"`slack` must be a non-negative number, got {slack!r}")
    hit, pairs, wa, wb = apps.collide_rigid(
        _octree_arrays(ha, apps) + (ga.origin, ga.pitch, len(ha.octree) - 1, ga.words.shape),
        _octree_arrays(hb, apps) + (gb.origin, gb.pitch, len(hb.octree) - 1, gb.words.shape),
        R, t, slack, want)
    if not want:
        return Collision(hit, pairs)
    return Collision(hit, pairs, BitGrid(wa, ga.shape, ga.origin, ga.pitch, device=ga.device),
                     BitGrid(wb, gb.shape, gb.origin, gb.pitch, device=gb.device))


__all__ = ["collide", "Collision"]
