"""Ray queries against a voxel grid: ``occluded`` (shadow segments) and
``first_hit`` (first set voxel along rays), on the CPU and on CUDA.

Both walk the grid's xy-mip pyramid (``grid.hierarchy().levels``, paper
section 3.1.1) top-down with the adaptive column mask; the algorithm and its
robustness rules are documented in :mod:`hivox._kernels.traverse`.  The
answers are exact for the closed geometry of :mod:`hivox.grid`: a set voxel
is its closed box, a segment is closed, so touching a face, an edge or a
corner counts.  Rounding can only matter for rays passing within about
1e-12 voxel of a voxel edge or corner (relative to the grid's extent; for
an origin far outside the grid, relative to the distance its ray travels
across the other axes to reach the grid).  That holds for coordinates of
any magnitude: directions of 1e-300 or 1e308, subnormal components,
origins 2^1000 voxels away and any ``t_max`` (the kernels scale each
direction by a power of two and walk far rays from where they enter the
grid, see :mod:`hivox._kernels.traverse`).  Origins and ends must have
float grid coordinates: ``(p - origin) / pitch`` beyond the float range is
refused.

``traversal="flat"`` runs the baseline the benchmark compares against: the
same walk at the finest level only (a column DDA over level 0, with the same
column mask), no hierarchy.

The pyramid is packed into one flat word array per call (the levels are
separate arrays); the copy is about 1.33x the grid's words, small next to a
real batch of rays.  Results come back as NumPy arrays on the host.
"""

from typing import Any

import numpy as np

from . import _devices
from ._inputs import as_points
from .grid import BitGrid
from .hierarchy import Hierarchy
from ._typing import ArrayLike, Device, NDArray, Traversal

TRAVERSALS = ("hierarchical", "flat")


class Pyramid:
    """The packed pyramid a kernel reads (see :mod:`hivox._kernels.traverse`):
    ``pyr`` flat uint32 words of levels ``0..top``, ``meta`` (L, 3) int64
    ``(offset, X_L, Y_L)``, ``top`` the level walks start at, ``nz``, ``nw``,
    ``origin`` and ``pitch`` (3,) float64 of the grid; arrays on ``device``."""

    __slots__ = ("pyr", "meta", "top", "nz", "nw", "origin", "pitch", "device", "shape")

    def __init__(self, pyr: Any, meta: Any, top: int, shape: tuple[int, int, int], origin: Any,
                 pitch: Any, device: str) -> None:
        self.pyr = pyr
        self.meta = meta
        self.top = int(top)
        self.shape = tuple(shape)
        self.nz = int(shape[2])
        self.nw = -(-int(shape[2]) // 32)
        self.origin = origin
        self.pitch = pitch
        self.device = device


def _check_h(h, name="h"):
    if not isinstance(h, (Hierarchy, BitGrid)):
        raise TypeError(f"`{name}` must be a hivox.Hierarchy or hivox.BitGrid, "
                        f"got {type(h).__name__}")


def as_hierarchy(h, name="h"):
    """``h`` itself, or a BitGrid's (cached) hierarchy."""
    _check_h(h, name)
    return h if isinstance(h, Hierarchy) else h.hierarchy()


def _levels_meta(levels):
    meta = np.zeros((len(levels), 3), np.int64)
    off = 0
    for k, lv in enumerate(levels):
        meta[k] = off, lv.shape[0], lv.shape[1]
        off += lv.shape[0] * lv.shape[1] * (-(-lv.shape[2] // 32))
    return meta, off


def _check_traversal(traversal):
    if traversal not in TRAVERSALS:
        raise ValueError(f"`traversal` must be one of {', '.join(map(repr, TRAVERSALS))}, "
                         f"got {traversal!r}")


def pack(h: Hierarchy | BitGrid, traversal: Traversal = "hierarchical",
         device: Device | None = None) -> Pyramid:
    """Pack hierarchy ``h`` (or a BitGrid's) for the kernels, on ``device``
    (default the hierarchy's)."""
    _check_h(h)
    _check_traversal(traversal)
    if device is not None:
        device = _devices.backend(device).require("trace", "ray queries").name
    if traversal == "flat":                  # the finest level only: no pyramid needed
        grid = _grid_of(h)
        levels = [grid]
    else:
        h = as_hierarchy(h)
        grid = h.grid
        levels = h.levels
    device = grid.device if device is None else device
    meta, total = _levels_meta(levels)
    origin = np.ascontiguousarray(grid.origin, np.float64)
    pitch = np.ascontiguousarray(grid.pitch, np.float64)
    pyr, meta, origin, pitch = _devices.backend(device).trace.pack(
        [lv.words for lv in levels], meta, total, origin, pitch, device, not grid.on_host)
    return Pyramid(pyr, meta, len(levels) - 1, grid.shape, origin, pitch, device)


def _as_rays(a, name):
    return as_points(a, name)


def _grid_of(h):
    return h.grid if isinstance(h, Hierarchy) else h


def check_in_range(grid, points, name):
    """Refuse points whose grid coordinates ``(p - origin) / pitch`` are
    beyond the float range (possible only for a pitch below 1, within a
    factor of the pitch of the float range's end): the kernels place every
    point in grid units."""
    if points.shape[0] == 0:
        return
    with np.errstate(over="ignore", invalid="ignore"):
        g = (points - np.asarray(grid.origin, np.float64)) / np.asarray(grid.pitch, np.float64)
    bad = ~np.isfinite(g)
    if bad.any():
        r = int(np.argwhere(bad)[0, 0])
        raise ValueError(f"`{name}` row {r} is {points[r].tolist()}: beyond the float range in "
                         f"the grid's voxels ((p - origin) / pitch overflows with pitch "
                         f"{np.asarray(grid.pitch).tolist()})")


def as_ray_pair(origins, other, other_name):
    """Validated ``(origins, other)`` ray arrays (``other`` the ends or the
    directions, called ``other_name`` in errors) of the same shape."""
    o = _as_rays(origins, "origins")
    e = _as_rays(other, other_name)
    if o.shape != e.shape:
        raise ValueError(f"`origins` and `{other_name}` must have the same shape, "
                         f"got {o.shape} and {e.shape}")
    return o, e


def as_t_max(t_max, n):
    """``t_max`` (a number or n numbers, each >= 0, inf allowed) as (n,) floats."""
    tm = np.asarray(t_max, dtype=np.float64)
    if tm.ndim == 0:
        tm = np.full(n, float(tm))
    if tm.shape != (n,):
        raise ValueError(f"`t_max` must be a number or have shape ({n},), got {tm.shape}")
    if np.any(np.isnan(tm)) or np.any(tm < 0):
        raise ValueError("`t_max` must be >= 0 (inf allowed), got a negative or NaN value")
    return tm


def _backend(device):
    return _devices.backend(device).trace


def occluded(h: Hierarchy | BitGrid, origins: ArrayLike, ends: ArrayLike, *,
             device: Device | None = None, traversal: Traversal = "hierarchical"
             ) -> NDArray[np.bool_]:
    """Whether each closed segment meets a set voxel.

    Parameters
    ----------
    h : Hierarchy or BitGrid
        The occupancy; a BitGrid's cached ``hierarchy()`` is used.
    origins, ends : (R, 3) float arrays
        Segment end points in world coordinates (anywhere: inside, outside or
        on the grid, any float whose grid coordinate is one;
        ``origins[i] == ends[i]`` is a point query).
    device : {None, "cpu", "cuda", "cuda:N"}
        Where the rays are traced; default the hierarchy's device (a
        hierarchy on another device is copied there for the call).
    traversal : {"hierarchical", "flat"}
        The xy-mip pyramid walk (default) or the finest-level baseline; both
        give the same answers.

    Returns
    -------
    (R,) bool ndarray
        True where some set voxel's closed box meets the closed segment.
    """
    _check_h(h)
    o, e = as_ray_pair(origins, ends, "ends")
    check_in_range(_grid_of(h), o, "origins")
    check_in_range(_grid_of(h), e, "ends")
    _check_traversal(traversal)
    p = pack(h, traversal, device)
    return _backend(p.device).occluded(p, o, e)


def first_hit(h: Hierarchy | BitGrid, origins: ArrayLike, directions: ArrayLike,
              t_max: ArrayLike = np.inf, *, device: Device | None = None,
              traversal: Traversal = "hierarchical"
              ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The first set voxel along each ray ``origins + t * directions``,
    ``0 <= t <= t_max``.

    Parameters
    ----------
    h : Hierarchy or BitGrid
    origins, directions : (R, 3) float arrays
        World coordinates.  Directions are used AS GIVEN, not normalized,
        of any magnitude: ``t`` is the ray parameter, a world distance only
        for unit directions.  A zero direction asks whether the origin lies
        in a set voxel (``t = 0``).
    t_max : float or (R,) floats, optional
        Largest parameter searched (``>= 0``, may be ``inf``, the default).
    device, traversal : as in :func:`occluded`

    Returns
    -------
    t : (R,) float64 ndarray
        Parameter where the ray enters the first set voxel's closed box
        (0 when the origin is inside one); ``inf`` where none is met.  A hit
        whose parameter is beyond the float range (a direction of 1e-320
        voxel per unit, say) is reported at the largest float, 1.8e308.
    voxel : (R, 3) int64 ndarray
        Index of that voxel (one of them when several are entered at the same
        ``t``); -1 where none.
    """
    _check_h(h)
    o, d = as_ray_pair(origins, directions, "directions")
    check_in_range(_grid_of(h), o, "origins")
    tm = np.ascontiguousarray(as_t_max(t_max, o.shape[0]))
    _check_traversal(traversal)
    p = pack(h, traversal, device)
    return _backend(p.device).first_hit(p, o, d, tm)


__all__ = ["occluded", "first_hit", "pack", "Pyramid", "TRAVERSALS"]
