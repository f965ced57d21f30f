"""Shape repair through voxels (the paper's abstract: "shape repair").

:func:`repair` turns a broken triangle soup (holes, duplicated or flipped
faces, self-intersections, several overlapping parts) into a closed,
manifold, consistently outward-oriented mesh:

1. conservative surface voxelization (every voxel the surface touches: holes
   smaller than a voxel are closed by their neighbours' voxels);
2. solid fill (default ``"flood"``: what the shell encloses, blind to
   orientation; or any mode of :mod:`hivox.apps.fill`);
3. surface extraction, either the voxel faces (default, no dependency:
   :func:`hivox.io.meshes.voxel_faces`) or marching cubes (scikit-image,
   ``pip install 'hivox[repair]'``).

Guarantees of ``surface="faces"``: before extraction the solid is made
WELL-COMPOSED (Latecki 1997) by adding voxels until no two voxels touch only
along an edge or at a corner (the critical configurations C1 and C2, for the
solid and its complement); the boundary of such a union of cubes is a closed
2-manifold, so every edge of the output is shared by exactly two triangles
with opposite orientations.  The solid contains the input's solid and lies
within about two voxel diagonals of the input surface, so the volume error is
at most about ``area * 2 * sqrt(3) * pitch`` (positive: the repaired shape is
slightly fat).  ``surface="marching_cubes"`` is smoother, its surface passing
half way between set and unset voxel centres (Lewiner's topologically
consistent cases, which close on the zero padding).
"""

from __future__ import annotations

from typing import Literal, overload

import numpy as np

from .. import _devices
from .._inputs import as_faces, as_points
from ..io.mesh import load_mesh
from .._typing import ArrayLike, Device, Fill, Mesh, NDArray, Offset, Surface, Vec3
from ..grid import BitGrid

SURFACES = ("faces", "marching_cubes")
OFFSETS = ("outer", "mid")


class RepairWarning(UserWarning):
    """The repaired solid is probably not what was meant: nothing is
    enclosed, or a closing (``close=K``) left holes open (see
    ``CLOSED_FRACTION``)."""


PAD = 2           # empty voxels around the mesh (plus ``close``), so the outside is connected

#: ``repair(close=K)`` warns when the interior it encloses (solid voxels that
#: are not surface voxels) is less than this fraction of the interior that a
#: parity vote of the input finds (``fill="vote"``: the majority of the
#: parities along x, y and z, which a few holes do not change): then holes
#: wider than about ``2K`` voxels let the outside flood in, and the result is
#: mostly the thickened surface.  A closing only ever adds to what the flood
#: of the input encloses, so comparing with that flood says nothing once the
#: input leaks; the vote is the hole-tolerant estimate to compare with.
CLOSED_FRACTION = 0.5


def _placement(vertices, resolution, pad):
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float((hi - lo).max())
    if extent == 0.0:
        raise ValueError("the mesh has no extent (all its vertices coincide): nothing to repair")
    h = extent / resolution
    shape = np.maximum(np.ceil((hi - lo) / h - 1e-9).astype(int), 1) + 2 * pad
    centre = 0.5 * (lo + hi)
    origin = centre - 0.5 * shape * h
    return tuple(int(s) for s in shape), origin, h


def well_composed(solid: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], int]:
    """Add voxels to the dense bool array ``solid`` (a copy) until it has no
    critical configuration: no 2x2 square around an edge holding exactly one
    diagonal pair (C1), and no 2x2x2 cube holding exactly one antipodal pair
    or all but one antipodal pair (C2).  Returns (array, voxels added)."""
    s = solid.copy()
    added = 0
    while True:
        changed = 0
        for a, b in ((0, 1), (0, 2), (1, 2)):
            def q(da, db, a=a, b=b):
                """The 2x2 corner (da, db) of every square in the (a, b) planes."""
                idx = [slice(None)] * 3
                idx[a] = slice(da, s.shape[a] - 1 + da)
                idx[b] = slice(db, s.shape[b] - 1 + db)
                return tuple(idx)

            s00, s11, s01, s10 = s[q(0, 0)], s[q(1, 1)], s[q(0, 1)], s[q(1, 0)]
            diag = s00 & s11 & ~s01 & ~s10
            anti = s01 & s10 & ~s00 & ~s11
            if diag.any() or anti.any():
                view = s[q(0, 1)]
                view |= diag
                view = s[q(0, 0)]
                view |= anti
                changed += int(diag.sum() + anti.sum())
        corners = [(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)]

        def c(i, j, k):
            return s[i:s.shape[0] - 1 + i, j:s.shape[1] - 1 + j, k:s.shape[2] - 1 + k]

        count = sum(c(*p).astype(np.int8) for p in corners)
        for p in corners[:4]:
            o = tuple(1 - x for x in p)
            pair = c(*p) & c(*o)
            lonely = pair & (count == 2)           # an antipodal pair and nothing else
            holes = ~c(*p) & ~c(*o) & (count == 6)  # all but an antipodal pair
            if lonely.any():
                view = c(1 - p[0], p[1], p[2])      # a face neighbour of p joins them
                view |= lonely
                changed += int(lonely.sum())
            if holes.any():
                view = c(*p)
                view |= holes
                changed += int(holes.sum())
        if not changed:
            return s, added
        added += changed


def marching_cubes_surface(solid: NDArray[np.bool_], origin: ArrayLike, pitch: Vec3
                           ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    try:
        from skimage.measure import marching_cubes
    except ImportError:
        raise ImportError("surface='marching_cubes' needs scikit-image: pip install 'hivox[repair]' "
                          "(or pip install scikit-image), or use surface='faces'") from None
    s = np.pad(solid, 1).astype(np.float32)
    verts, faces, _, _ = marching_cubes(s, level=0.5, spacing=tuple(float(p) for p in pitch),
                                        allow_degenerate=False)
    vertices = np.asarray(origin) + verts - np.asarray(pitch) * 0.5
    faces = np.ascontiguousarray(faces[:, ::-1], dtype=np.int64)   # outward
    return vertices.astype(np.float64), faces


def dilate(a: NDArray[np.bool_], r: int) -> NDArray[np.bool_]:
    """Dense bool ``a`` dilated by the (2r+1)^3 box (separable shifts)."""
    out = a.copy()
    for axis in range(3):
        src = out.copy()
        n = a.shape[axis]
        for d in range(1, min(r, n - 1) + 1):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(0, n - d), slice(d, n)
            out[tuple(hi)] |= src[tuple(lo)]
            out[tuple(lo)] |= src[tuple(hi)]
    return out


def _exterior(shell):
    g = BitGrid.from_dense(shell)
    outside, _ = _devices.apps("cpu").exterior(g.words, g.shape[2])
    return BitGrid(outside, g.shape).to_dense()


def _check_closing(vertices, faces, grid, shell, inner, close):
    """Warn (RepairWarning) when the closing enclosed far less than a parity
    vote of the input finds inside (the rule of ``CLOSED_FRACTION``)."""
    import warnings

    from .fill import NotWatertightWarning, interior
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotWatertightWarning)   # it is broken: that is the point
        voted = interior(vertices, faces, fill="vote", like=grid).to_dense() & ~shell
    expected, got = int(voted.sum()), int(inner.sum())
    if expected and got < CLOSED_FRACTION * expected:
        warnings.warn(
            f"close={close} enclosed {got} interior voxels, only {100.0 * got / expected:.0f} % of "
            f"the {expected} that a parity vote of the input finds inside: holes wider than about "
            f"{2 * close} voxels are still open and the result is mostly the thickened surface; "
            f"pass a larger close, a lower resolution, or fill='winding'", RepairWarning,
            stacklevel=3)


@overload
def repair(mesh_or_vertices: Mesh, faces: ArrayLike | None = ..., *, resolution: int = ...,
           fill: Fill = ..., close: int = ..., offset: Offset = ..., surface: Surface = ...,
           device: Device = ..., return_grid: Literal[False] = ...
           ) -> tuple[NDArray[np.float64], NDArray[np.int64]]: ...
@overload
def repair(mesh_or_vertices: Mesh, faces: ArrayLike | None = ..., *, resolution: int = ...,
           fill: Fill = ..., close: int = ..., offset: Offset = ..., surface: Surface = ...,
           device: Device = ..., return_grid: Literal[True]
           ) -> tuple[NDArray[np.float64], NDArray[np.int64], BitGrid]: ...
@overload
def repair(mesh_or_vertices: Mesh, faces: ArrayLike | None = ..., *, resolution: int = ...,
           fill: Fill = ..., close: int = ..., offset: Offset = ..., surface: Surface = ...,
           device: Device = ..., return_grid: bool = ...
           ) -> (tuple[NDArray[np.float64], NDArray[np.int64]]
                 | tuple[NDArray[np.float64], NDArray[np.int64], BitGrid]): ...
def repair(mesh_or_vertices: Mesh, faces: ArrayLike | None = None, *, resolution: int = 128,
           fill: Fill = "flood", close: int = 0, offset: Offset = "outer",
           surface: Surface = "faces", device: Device = "cpu", return_grid: bool = False
           ) -> (tuple[NDArray[np.float64], NDArray[np.int64]]
                 | tuple[NDArray[np.float64], NDArray[np.int64], BitGrid]):
    """A watertight, manifold, outward-oriented mesh rebuilt from a broken one.

    Parameters
    ----------
    mesh_or_vertices, faces
        As in :func:`hivox.voxelize` (arrays, a trimesh object, or a file).
    resolution : int
        Voxels along the longest side of the mesh's bounding box; details
        finer than ``extent / resolution`` are lost, holes smaller than that
        are closed.
    fill : {"flood", "parity", "vote", "winding"}
        How the inside is found (:mod:`hivox.apps.fill`); "flood" ignores
        orientation and closes holes below the voxel size.
    close : int
        With "flood": also close holes up to about ``2 * close`` voxels wide
        (a morphological closing of radius ``close`` voxels: the shell is
        dilated before the flood, the outside dilated back after it; also
        fills concave gaps narrower than that).  Warns (``RepairWarning``)
        when the closing left holes open (``CLOSED_FRACTION``).
    offset : {"outer", "mid"}
        ``"outer"``: keep the whole shell of surface voxels (the output
        contains the input; volume error up to ``area * 2 * sqrt(3) *
        pitch``).  ``"mid"``: keep the shell voxels closer to the inside
        than to the outside (distance fields, :func:`hivox.distance_field`),
        so the output surface runs through the middle of the shell: about
        ten times smaller volume bias, but parts thinner than about two voxels
        may vanish.
    surface : {"faces", "marching_cubes"}
        Output surface (see the module docstring).
    device : {"cpu", "cuda", "cuda:N"}
        Where the voxelization and fill run.
    return_grid : bool
        Also return the solid grid.

    Returns
    -------
    vertices : (V, 3) float64
    faces : (F, 3) int64
    grid : BitGrid
        Only with ``return_grid=True``: the solid the surface was taken from.
    """
    import warnings

    from .distance import distance_field
    from .fill import FILLS, NotWatertightWarning
    from ..voxelize import voxelize
    if surface not in SURFACES:
        raise ValueError(f"`surface` must be one of {', '.join(map(repr, SURFACES))}, got {surface!r}")
    if fill not in FILLS:
        raise ValueError(f"`fill` must be one of {', '.join(map(repr, FILLS))}, got {fill!r}")
    if offset not in OFFSETS:
        raise ValueError(f"`offset` must be 'outer' or 'mid', got {offset!r}")
    for name, value, low in (("resolution", resolution, 1), ("close", close, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"`{name}` must be an integer >= {low}, got {value!r}")
    if close and fill != "flood":
        raise ValueError("`close` works with fill='flood' only")
    device = _devices.backend(device).require("apps", "solid fill").name
    vertices, faces = load_mesh(mesh_or_vertices, faces)
    vertices = as_points(vertices, "vertices")
    faces = as_faces(faces, vertices.shape[0])
    if faces.shape[0] == 0:
        raise ValueError("the mesh has no faces: nothing to repair")
    # the closing's dilation must not reach the grid's faces, or it walls off the outside
    shape, origin, h = _placement(vertices[np.unique(faces)], int(resolution), PAD + int(close))
    grid = BitGrid.empty(shape, origin, h, device=device)
    shell = voxelize(vertices, faces, out=grid, device=device).to_dense()
    if fill == "flood":
        outside = _exterior(dilate(shell, close) if close else shell)
        if close:
            outside = dilate(outside, close)
    else:
        with warnings.catch_warnings():
            # a broken input is what repair is for: no parity warning here
            warnings.simplefilter("ignore", NotWatertightWarning)
            solid = voxelize(vertices, faces, out=grid, device=device, fill=fill).to_dense()
        outside = ~solid
    solid = ~outside
    inner = solid & ~shell
    if not inner.any():
        advice = ("nothing is enclosed at this resolution: the input has holes wider than a "
                  "voxel (pass close=2 or more, a lower resolution, or fill='winding') or is "
                  "thinner than two voxels")
        if offset == "mid":
            raise ValueError(advice + "; offset='mid' would return nothing")
        warnings.warn(advice + "; the result is the thickened surface", RepairWarning, stacklevel=2)
    elif close:
        _check_closing(vertices, faces, grid, shell, inner, close)
    if offset == "mid":
        d_out = distance_field(BitGrid.from_dense(outside, origin, h))
        d_in = distance_field(BitGrid.from_dense(inner, origin, h))
        solid = inner | (solid & shell & (d_out >= d_in))
    if surface == "faces":
        solid, _ = well_composed(solid)
        from ..io.meshes import voxel_faces
        out_v, out_f = voxel_faces(BitGrid.from_dense(solid, origin, h))
    else:
        out_v, out_f = marching_cubes_surface(solid, origin, np.full(3, h))
    if return_grid:
        return out_v, out_f, BitGrid.from_dense(solid, origin, h)
    return out_v, out_f


__all__ = ["repair", "RepairWarning", "CLOSED_FRACTION", "well_composed", "dilate"]
