"""Solid voxelization: the voxels whose CENTRE lies inside a mesh.

``hivox.voxelize(..., fill=...)`` returns the surface (its ``method``) OR the
interior computed here; :func:`interior` gives the interior alone and
:func:`fill_enclosed` closes a surface grid.  The maths is in
:mod:`hivox._kernels.fill`; the drivers in ``backends/cpu/apps.py`` and
``backends/cuda/apps.py``.

Fill modes (``fill=``)
----------------------
``"parity"``
    Parity along z on the packed columns, as in the single-pass solid
    voxelizations of Eisemann and Decoret (2008) and Schwarz and Seidel
    (2010): each triangle flips the bit of the first voxel above its crossing
    of every column-centre line it covers, then a prefix XOR per column makes
    the inside intervals.  Exact for closed meshes (every edge used by an even
    number of faces): shared edges and vertices are counted once (see the
    kernel's docstring).  A mesh that is not closed is REPORTED, not hidden:
    a :class:`NotWatertightWarning` says how many edges are open and how many
    column lines crossed it an odd number of times (their fill is wrong).
``"vote"``
    The parity along x, y and z, and the majority of the three: a crack that
    breaks one line leaves the other two right (for meshes with small holes).
    A voxel whose lines cross holes along two of the three axes is still
    wrong, so a mesh that is not closed is reported as for parity (a
    :class:`NotWatertightWarning`; its count of odd lines adds the three
    axes).
``"winding"``
    The generalized winding number (Jacobson et al. 2013) at every voxel
    centre, inside where ``|w| >= 0.5``: robust to holes, duplicated faces,
    open sheets and self-intersecting soups.  Every voxel gets the decision
    of the exact sum of the triangles' solid angles, without summing them
    all at every centre: the mesh is closed by small caps over its boundary
    loops, the closed part is an exact signed crossing count along the
    columns, and the caps' winding number is the fast winding number of
    Barill et al. (2018) with a proven error bound; the few voxels the bound
    leaves undecided, and those within 1e-4 voxel of the mesh, are summed
    exactly (see :mod:`hivox._kernels.winding`).  A closed mesh costs about
    what parity does; holes add the caps' tree walk near them; a soup of
    loose triangles is all cap, hence the slowest case.  Runs expected to
    take more than a few seconds show a progress bar (with tqdm installed;
    otherwise one line with the estimate).
``"flood"``
    Everything the conservative surface encloses: the voxels not reachable
    from outside the grid through unset voxels (6-connected).  Also fills
    internal cavities; closes holes smaller than a voxel; orientation-free.

A voxel centre exactly on the mesh is classified by a fixed perturbation
(parity modes), so it is deterministic; with the surface OR-ed in
(``voxelize(fill=...)``) such voxels are set anyway.
"""

from __future__ import annotations

import sys
import time
import warnings
from typing import Any

import numpy as np

from .. import _devices
from .._optional import require
from .._typing import ArrayLike, Device, Fill, LatticeLike, Mesh, NDArray, Resolution, Shape, Words
from .._inputs import as_faces, as_points, check_out_placement, is_gpu_array, place
from ..io.mesh import load_mesh
from ..grid import BitGrid

FILLS = ("parity", "vote", "winding", "flood")


class NotWatertightWarning(UserWarning):
    """A mesh given to ``fill="parity"`` or ``"vote"`` is not closed: its
    fill may be wrong."""


def check_fill(fill: Fill | None, vertices: object = None, faces: object = None) -> Fill | None:
    """Validate ``fill`` (None or one of :data:`FILLS`); a solid fill needs
    the mesh in host memory (GPU-resident meshes voxelize as surfaces)."""
    if fill is not None and fill not in FILLS:
        raise ValueError(f"`fill` must be None or one of {', '.join(map(repr, FILLS))}, got {fill!r}")
    if fill is not None:
        if is_gpu_array(vertices) or is_gpu_array(faces):
            raise ValueError(f"fill={fill!r} needs the mesh in host memory; GPU arrays are "
                             "voxelized as surfaces only (copy them to NumPy first)")
    return fill


def open_edges(faces: ArrayLike) -> NDArray[np.int64]:
    """(E, 2) int64 vertex pairs of the edges used by an ODD number of faces.

    Empty for a closed mesh in the sense parity needs (every edge shared by
    an even number of faces; a watertight manifold shares each by two).
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.size == 0:
        return np.zeros((0, 2), np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    e = e[e[:, 0] != e[:, 1]]                 # a collapsed edge bounds nothing
    n = int(f.max()) + 1
    key = np.sort(e[:, 0] * n + e[:, 1])
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, key.size])
    odd = key[starts[counts % 2 == 1]]
    return np.stack([odd // n, odd % n], axis=1)


def _report_open(faces: NDArray[np.int64], odd_lines: int, fill: Fill) -> None:
    n_open = open_edges(faces).shape[0]
    if n_open == 0 and odd_lines == 0:
        return
    if fill == "vote":
        what = (f"{odd_lines} lines of the grid along x, y and z cross it an odd number of "
                f"times; fill='vote' is wrong where two of a voxel's three lines do")
        advice = "use 'winding' or 'flood' for broken meshes"
    else:
        what = (f"{odd_lines} column line(s) of the grid cross it an odd number of times (their "
                f"fill={fill!r} is unreliable)")
        advice = "use fill='vote' for small cracks, 'winding' or 'flood' for broken meshes"
    warnings.warn(f"the mesh is not watertight: {n_open} edge(s) are used by an odd number of "
                  f"faces, and {what}; {advice}", NotWatertightWarning, stacklevel=4)


def interior_words(grid: BitGrid, verts_gu: Any, faces: NDArray[np.int64], fill: Fill) -> Words:
    """Words (on ``grid.device``) of the voxels of ``grid``'s placement whose
    centre is inside the mesh (vertices in grid units) by ``fill``; for
    "flood", ``grid`` must hold the surface.  Warns for parity and vote on
    an open mesh."""
    apps = _devices.apps(grid.device)
    shape = grid.shape
    if fill == "parity":
        words, odd = apps.parity(verts_gu, faces, shape, 2, grid.device)
        _report_open(faces, odd, fill)
        return words
    if fill == "vote":
        votes = [apps.parity(verts_gu, faces, shape, axis, grid.device) for axis in (0, 1, 2)]
        _report_open(faces, sum(int(odd) for _, odd in votes), fill)
        return apps.majority(*(words for words, _ in votes))
    if fill == "winding":
        return apps.winding(verts_gu, faces, shape, grid.device, progress=Progress(shape))
    outside, _ = apps.exterior(grid.words, shape[2])
    return apps.enclosed(grid.words, outside, shape[2])


class Progress:
    """Progress of a long solid fill, ``progress(done, total)`` after each
    chunk of columns: silent while the run is expected to be short; once the
    rate of the chunks after the first (which carries any JIT compile, left
    out of the estimate) puts the rest of the run above :attr:`after`
    seconds, a tqdm bar on stderr (when tqdm is installed) or one line with
    the estimate."""

    after = 3.0
    label: str
    first: tuple[float, int] | None     # (time, done) after the first chunk
    bar: Any                            # the tqdm bar, once shown
    told: bool

    def __init__(self, shape: Shape, what: str = "fill='winding'") -> None:
        self.label = f"{what} on {shape[0]}x{shape[1]}x{shape[2]}"
        self.first = None
        self.bar = None
        self.told = False

    def __call__(self, done: int, total: int, exact: object = None) -> None:
        now = time.perf_counter()
        if exact is not None:
            if self.bar is not None:
                self.bar.close()
            return
        if self.first is None:
            self.first = (now, done)
            return
        t1, d1 = self.first
        if self.bar is None and not self.told and done > d1 and now > t1:
            left = (total - done) * (now - t1) / (done - d1)
            if now - t1 + left > self.after:
                self._open(done, total, left)
        if self.bar is not None:
            self.bar.update(done - self.bar.n)

    def _open(self, done: int, total: int, left: float) -> None:
        try:
            tqdm = require("tqdm", "the progress bar").tqdm
        except ImportError as exc:
            print(f"hivox: {self.label}: about {left:.0f} s left ({str(exc).split(': ', 1)[1]} "
                  "for a progress bar)", file=sys.stderr)
            self.told = True
            return
        self.bar = tqdm(total=total, initial=done, unit="column", desc=self.label,
                        file=sys.stderr, leave=False, dynamic_ncols=True)


def _grid_units(vertices: NDArray[np.float64], grid: BitGrid) -> Any:
    return _devices.backend(grid.device).to_grid_units(vertices, grid.origin, grid.pitch)


def fill_into(grid: BitGrid, vertices: NDArray[np.float64], faces: NDArray[np.int64],
              fill: Fill | None) -> BitGrid:
    """OR the interior by ``fill`` into ``grid`` (which holds the surface):
    the dispatch of ``voxelize(..., fill=...)``.  ``vertices`` in world units."""
    if fill is None:
        return grid
    check_fill(fill)
    words = interior_words(grid, _grid_units(vertices, grid), faces, fill)
    _devices.apps(grid.device).or_into(grid.words, words)
    grid.invalidate()
    return grid


def interior(mesh_or_vertices: Mesh, faces: ArrayLike | None = None, *, fill: Fill = "parity",
             like: BitGrid | None = None, resolution: Resolution | None = None,
             pitch: ArrayLike | None = None, bounds: ArrayLike | None = None,
             device: Device = "cpu", lattice: LatticeLike | None = None) -> BitGrid:
    """The voxels whose centre lies inside the mesh, without the surface.

    Parameters
    ----------
    mesh_or_vertices, faces
        As in :func:`hivox.voxelize`.
    fill : {"parity", "vote", "winding", "flood"}
        See the module docstring ("flood" voxelizes the conservative surface
        first and returns what it encloses, minus the surface).
    like : BitGrid, optional
        Use this grid's placement (and device) instead of ``resolution`` /
        ``pitch`` / ``bounds`` / ``lattice``.
    resolution, pitch, bounds, device, lattice
        As in :func:`hivox.voxelize`.

    Returns
    -------
    BitGrid
    """
    if fill not in FILLS:
        raise ValueError(f"`fill` must be one of {', '.join(map(repr, FILLS))}, got {fill!r}")
    vertices, faces = load_mesh(mesh_or_vertices, faces)
    vertices = as_points(vertices, "vertices")
    faces = as_faces(faces, vertices.shape[0])
    if like is not None:
        if not isinstance(like, BitGrid):
            raise TypeError(f"`like` must be a hivox.BitGrid, got {type(like).__name__}")
        check_out_placement(resolution, pitch, bounds, "like")
        if lattice is not None:
            raise ValueError("`like` fixes the placement: leave `lattice` unset")
        shape, origin, p, device = like.shape, like.origin, like.pitch, like.device
    else:
        device = _devices.backend(device).require("apps", "solid fill").name
        shape, origin, p = place(vertices, resolution=resolution, pitch=pitch, bounds=bounds,
                                 lattice=lattice)
    grid = BitGrid.empty(shape, origin, p, device=device)
    if fill == "flood":         # the conservative surface first: what it encloses
        _devices.backend(device).voxelize_triangles_into(
            grid, _grid_units(vertices, grid), faces, 0, None, None, 0.5)
        words = interior_words(grid, _grid_units(vertices, grid), faces, fill)
        return BitGrid(words, shape, origin, p, device=device)
    words = interior_words(grid, _grid_units(vertices, grid), faces, fill)
    return BitGrid(words, shape, origin, p, device=device)


def fill_enclosed(grid: BitGrid) -> BitGrid:
    """``grid`` plus every voxel it encloses: the unset voxels not reachable
    from outside the grid through unset voxels (6-connected flood from the
    grid's faces).  Turns a closed surface shell into a solid; holes in the
    shell let the outside in.  A new grid on the same device."""
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    apps = _devices.apps(grid.device)
    outside, _ = apps.exterior(grid.words, grid.shape[2])
    words = apps.enclosed(grid.words, outside, grid.shape[2])
    apps.or_into(words, grid.words)
    return BitGrid(words, grid.shape, grid.origin, grid.pitch, device=grid.device)


__all__ = ["FILLS", "NotWatertightWarning", "interior", "fill_enclosed", "open_edges", "fill_into",
           "check_fill"]
