"""Boolean operators on grids and resampling between placements.

``a | b`` (union), ``a & b`` (intersection), ``a - b`` (difference),
``a ^ b`` (symmetric difference) and ``~a`` (complement within the grid's
box) work word by word on grids with the SAME placement (shape, origin and
pitch, compared exactly) on the same device, CPU or CUDA; anything else is a
clear error that points to :func:`resample`.  On solid grids
(``voxelize(..., fill=...)``) they are constructive solid geometry::

    a = hivox.voxelize(mesh_a, bounds=box, resolution=128, fill="parity")
    b = hivox.voxelize(mesh_b, bounds=box, resolution=128, fill="parity")
    carved = a - b

(the same ``bounds`` and ``resolution`` give the same placement).
"""

from __future__ import annotations

import numpy as np

from .. import _devices
from .._typing import Rule
from ..grid import BitGrid

OPS = {"|": 0, "&": 1, "-": 2, "^": 3}
RULES = {"centre": 0, "center": 0, "overlap": 1}


def check_same_placement(a: BitGrid, b: BitGrid, what: str) -> None:
    """Raise a ValueError naming the first difference between the placements
    (or devices) of grids ``a`` and ``b``."""
    for name, g in (("a", a), ("b", b)):
        if not isinstance(g, BitGrid):
            raise TypeError(f"`{name}` of {what} must be a hivox.BitGrid, got {type(g).__name__}")
    hint = "; align them with hivox.resample(b, like=a)"
    if a.shape != b.shape:
        raise ValueError(f"{what} needs grids with the same placement, but the shapes differ: "
                         f"{a.shape} and {b.shape}{hint}")
    if not np.array_equal(a.origin, b.origin):
        raise ValueError(f"{what} needs grids with the same placement, but the origins differ: "
                         f"{a.origin.tolist()} and {b.origin.tolist()}{hint}")
    if not np.array_equal(a.pitch, b.pitch):
        raise ValueError(f"{what} needs grids with the same placement, but the pitches differ: "
                         f"{a.pitch.tolist()} and {b.pitch.tolist()}{hint}")
    if a.device != b.device:
        raise ValueError(f"{what} needs grids on the same device, got {a.device!r} and "
                         f"{b.device!r}; move one with grid.to(device)")


def _binary(a: BitGrid, b: BitGrid, symbol: str) -> BitGrid:
    check_same_placement(a, b, f"`a {symbol} b`")
    words = _devices.apps(a.device).combine(OPS[symbol], a.words, b.words)
    return BitGrid(words, a.shape, a.origin, a.pitch, device=a.device)


def union(a: BitGrid, b: BitGrid) -> BitGrid:
    """Voxels set in ``a`` or ``b`` (``a | b``)."""
    return _binary(a, b, "|")


def intersection(a: BitGrid, b: BitGrid) -> BitGrid:
    """Voxels set in both (``a & b``)."""
    return _binary(a, b, "&")


def difference(a: BitGrid, b: BitGrid) -> BitGrid:
    """Voxels of ``a`` not in ``b`` (``a - b``)."""
    return _binary(a, b, "-")


def symmetric_difference(a: BitGrid, b: BitGrid) -> BitGrid:
    """Voxels set in exactly one (``a ^ b``)."""
    return _binary(a, b, "^")


def complement(a: BitGrid) -> BitGrid:
    """Voxels of ``a``'s box not set in ``a`` (``~a``); bits past ``nz`` stay 0."""
    if not isinstance(a, BitGrid):
        raise TypeError(f"`a` must be a hivox.BitGrid, got {type(a).__name__}")
    words = _devices.apps(a.device).invert(a.words, a.shape[2])
    return BitGrid(words, a.shape, a.origin, a.pitch, device=a.device)


def resample(grid: BitGrid, like: BitGrid, *, rule: Rule = "centre") -> BitGrid:
    """``grid`` resampled into the placement (and device) of ``like``.

    Parameters
    ----------
    grid : BitGrid
    like : BitGrid
        Gives the shape, origin, pitch and device of the result.
    rule : {"centre", "overlap"}
        ``"centre"``: a voxel is set when its centre lies in a set voxel of
        ``grid`` (floor rule, closed max face, as :meth:`BitGrid.contains`).
        ``"overlap"``: when its box overlaps a set voxel of ``grid`` with a
        positive volume (conservative: coarsening never loses a voxel).

    Returns
    -------
    BitGrid
        Voxels outside ``grid``'s box are unset.
    """
    for name, g in (("grid", grid), ("like", like)):
        if not isinstance(g, BitGrid):
            raise TypeError(f"`{name}` must be a hivox.BitGrid, got {type(g).__name__}")
    if rule not in RULES:
        raise ValueError(f"`rule` must be 'centre' or 'overlap', got {rule!r}")
    src = grid.to(like.device)
    scale = like.pitch / grid.pitch
    offset = (like.origin - grid.origin) / grid.pitch
    words = _devices.apps(like.device).resample(src.words, grid.shape, like.shape, scale, offset,
                                        RULES[rule])
    return BitGrid(words, like.shape, like.origin, like.pitch, device=like.device)


__all__ = ["union", "intersection", "difference", "symmetric_difference", "complement", "resample",
           "check_same_placement"]
