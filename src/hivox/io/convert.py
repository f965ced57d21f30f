"""Converters to and from the libraries users already work in.

========================  ==============================================================
function                  result
========================  ==============================================================
to_trimesh(grid)          ``trimesh.voxel.VoxelGrid``, same world placement:
                          its ``transform`` is ``grid.transform`` (index -> voxel centre)
from_trimesh_voxels(vg)   BitGrid from an axis-aligned trimesh VoxelGrid
to_open3d(grid)           ``open3d.geometry.VoxelGrid`` (cubic voxels only), its
                          ``origin`` the grid's min corner, ``voxel_size`` the pitch
from_open3d(vg)           BitGrid from an open3d VoxelGrid
to_torch(grids)           (B, X, Y, Z) torch tensor, Kaolin's voxelgrid layout
to_cupy(grids)            (B, X, Y, Z) cupy array
from_torch(t)             BitGrid (or a list, for a batch) from a dense tensor
========================  ==============================================================

Dense tensors index ``[b, i, j, k]`` = voxel ``(i, j, k)`` of grid ``b``
(x, y, z, as in :mod:`hivox.grid`).  For grids on a CUDA device the bits are
unpacked (and packed) by tensor operations on that device: the words never
leave the GPU.  Every optional library is imported inside the function that
needs it, with an install hint.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .. import _devices
from .._inputs import check_shape, words_shape
from .._optional import require as _require
from ..grid import BitGrid
from .._typing import ArrayLike, ShapeLike

if TYPE_CHECKING:
    import trimesh




def _check_grid(grid: object, name: str = "grid") -> BitGrid:
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`{name}` must be a hivox.BitGrid, got {type(grid).__name__}")
    return grid


# ----------------------------------------------------------------- trimesh

def to_trimesh(grid: BitGrid) -> trimesh.voxel.VoxelGrid:
    """The grid as a ``trimesh.voxel.VoxelGrid`` with the same world
    placement (``vg.points`` are the centres of the set voxels)."""
    _check_grid(grid)
    from .mesh import require_trimesh
    trimesh = require_trimesh("to_trimesh")
    return trimesh.voxel.VoxelGrid(grid.to_dense(), transform=grid.transform)


def from_trimesh_voxels(vg: trimesh.voxel.VoxelGrid) -> BitGrid:
    """A :class:`BitGrid` from a ``trimesh.voxel.VoxelGrid``.

    Its transform must be axis-aligned (a diagonal scale plus a translation);
    a negative scale flips that axis so the world placement is kept.
    """
    if not (hasattr(vg, "encoding") and hasattr(vg, "transform")):
        raise TypeError(f"`vg` must be a trimesh.voxel.VoxelGrid, got {type(vg).__name__}")
    m = np.asarray(vg.transform, np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"`vg.transform` must be a finite 4x4 matrix, got shape {m.shape}")
    a = m[:3, :3]
    scale = np.diag(a).copy()
    if np.any(np.abs(a - np.diag(scale)) > 1e-12 * max(1.0, float(np.abs(scale).max()))) \
            or np.any(scale == 0) or np.any(m[3] != (0, 0, 0, 1)):
        raise ValueError("`vg.transform` must be an axis-aligned scale and translation (no rotation "
                         f"or shear) to become a BitGrid, got {m.tolist()}")
    dense = np.asarray(vg.encoding.dense, dtype=bool)
    if dense.ndim != 3 or min(dense.shape) < 1:
        raise ValueError(f"`vg` must hold a non-empty 3D grid, got shape {dense.shape}")
    centre0 = m[:3, 3].copy()
    for axis in np.flatnonzero(scale < 0):
        dense = np.flip(dense, axis=int(axis))
        centre0[axis] += scale[axis] * (dense.shape[axis] - 1)
    pitch = np.abs(scale)
    return BitGrid.from_dense(dense, origin=centre0 - 0.5 * pitch, pitch=pitch)


# ------------------------------------------------------------------ open3d

def to_open3d(grid: BitGrid, color: Sequence[float] = (0.42, 0.62, 0.90)) -> Any:
    """The grid as an ``open3d.geometry.VoxelGrid`` (needs one pitch on every
    axis: open3d has a single ``voxel_size``)."""
    _check_grid(grid)
    p = grid.pitch
    if not np.allclose(p, p[0], rtol=1e-9, atol=0.0):
        raise ValueError(f"open3d voxel grids have one voxel_size; this grid's pitch is {p.tolist()}")
    o3d = _require("open3d", "to_open3d")
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(grid.points())
    pcd.paint_uniform_color(list(color))
    lo, hi = grid.bounds
    # voxel index = floor((centre - min_bound) / voxel_size): exactly the grid's index
    return o3d.geometry.VoxelGrid.create_from_point_cloud_within_bounds(pcd, float(p[0]), lo, hi)


def from_open3d(vg: Any, shape: ShapeLike | None = None) -> BitGrid:
    """A :class:`BitGrid` from an ``open3d.geometry.VoxelGrid`` (shape: the
    given one, else just enclosing its voxels)."""
    if not (hasattr(vg, "get_voxels") and hasattr(vg, "voxel_size")):
        raise TypeError(f"`vg` must be an open3d.geometry.VoxelGrid, got {type(vg).__name__}")
    idx = np.array([v.grid_index for v in vg.get_voxels()], np.int64).reshape(-1, 3)
    if shape is None:
        shape = tuple(int(s) for s in (idx.max(axis=0) + 1)) if len(idx) else (1, 1, 1)
    from ._words import words_from_indices
    shape = check_shape(shape)
    if len(idx) and (idx.min() < 0 or np.any(idx.max(axis=0) >= shape)):
        raise ValueError(f"`vg` holds voxels outside `shape` {shape}")
    return BitGrid(words_from_indices(shape, idx), shape, np.asarray(vg.origin, np.float64),
                   float(vg.voxel_size))


# ------------------------------------------------------------ dense tensors

def _grids(grids: BitGrid | Iterable[BitGrid]) -> list[BitGrid]:
    gs = [grids] if isinstance(grids, BitGrid) else list(grids)
    if not gs:
        raise ValueError("`grids` must hold at least one BitGrid")
    for i, g in enumerate(gs):
        _check_grid(g, f"grids[{i}]")
        if g.shape != gs[0].shape:
            raise ValueError(f"`grids` must share one shape for a (B, X, Y, Z) batch; grids[0] is "
                             f"{gs[0].shape}, grids[{i}] is {g.shape}")
    return gs


def _cuda_index(device):
    return _devices.index(device)


def _words_int32(words):
    """The words reinterpreted as int32 (bit patterns unchanged), on their
    device: tensor libraries shift int32 everywhere, uint32 not always.
    CUDA words (``DeviceWords`` or numba arrays) give a numba device array,
    which torch reads in place through ``__cuda_array_interface__``."""
    if isinstance(words, np.ndarray):
        return np.ascontiguousarray(words).view(np.int32)
    return words.view(np.int32)


def to_torch(grids: BitGrid | Iterable[BitGrid], *, dtype: Any = None, device: Any = None) -> Any:
    """Dense ``(B, X, Y, Z)`` torch tensor of one grid or a batch.

    Parameters
    ----------
    grids : BitGrid or sequence of BitGrid (one shape)
        A single grid gives B = 1.
    dtype : torch dtype, optional
        Default ``torch.bool``; e.g. ``torch.float32`` for Kaolin / networks.
    device : torch device, optional
        Default: where the grids are (``"cuda:N"`` grids stay on that GPU,
        unpacked there).
    """
    torch = _require("torch", "to_torch")
    gs = _grids(grids)
    nx, ny, nz = gs[0].shape
    dev0 = gs[0].device
    tdev = torch.device("cpu") if _cuda_index(dev0) is None else torch.device(dev0)
    out = torch.empty((len(gs), nx, ny, nz), dtype=torch.bool, device=tdev)
    shifts = torch.arange(32, dtype=torch.int32, device=tdev)
    rows = max(1, (1 << 24) // max(1, ny * nz))
    for b, g in enumerate(gs):
        if g.device != dev0:
            raise ValueError(f"`grids` must live on one device; grids[0] is on {dev0!r}, "
                             f"grids[{b}] on {g.device!r}")
        w = torch.as_tensor(_words_int32(g.words), device=tdev)
        for x0 in range(0, nx, rows):
            blk = w[x0:x0 + rows]
            bits = ((blk.unsqueeze(-1) >> shifts) & 1).reshape(blk.shape[0], ny, -1)[:, :, :nz]
            out[b, x0:x0 + rows] = bits.bool()
    if dtype is not None or device is not None:
        out = out.to(device=device if device is not None else out.device,
                     dtype=dtype if dtype is not None else out.dtype)
    return out


def to_cupy(grids: BitGrid | Iterable[BitGrid], *, dtype: Any = None) -> Any:
    """Dense ``(B, X, Y, Z)`` cupy array (bool unless ``dtype``), unpacked on
    the GPU; CPU grids are copied there first (as packed words)."""
    cp = _require("cupy", "to_cupy")
    gs = _grids(grids)
    nx, ny, nz = gs[0].shape
    out = cp.empty((len(gs), nx, ny, nz), dtype=cp.bool_)
    shifts = cp.arange(32, dtype=cp.uint32)
    for b, g in enumerate(gs):
        w = cp.asarray(g.words)
        out[b] = (((w[..., None] >> shifts) & 1).reshape(nx, ny, -1)[:, :, :nz]).astype(cp.bool_)
    return out if dtype is None else out.astype(dtype)


def from_torch(tensor: Any, *, origin: ArrayLike = (0.0, 0.0, 0.0),
               pitch: ArrayLike = 1.0) -> BitGrid | list[BitGrid]:
    """A :class:`BitGrid` from a dense (X, Y, Z) tensor (nonzero = set), or a
    list of grids from a (B, X, Y, Z) batch.  CUDA tensors are packed on their
    GPU and give CUDA grids."""
    torch = _require("torch", "from_torch")
    if not isinstance(tensor, torch.Tensor):
        raise TypeError(f"`tensor` must be a torch.Tensor, got {type(tensor).__name__}")
    if tensor.dim() == 4:
        # each (X, Y, Z) item gives one grid
        return [cast(BitGrid, from_torch(t, origin=origin, pitch=pitch)) for t in tensor]
    if tensor.dim() != 3 or min(tensor.shape) < 1:
        raise ValueError(f"`tensor` must be (X, Y, Z) or (B, X, Y, Z), got shape {tuple(tensor.shape)}")
    shape = tuple(int(s) for s in tensor.shape)
    if not tensor.is_cuda:
        return BitGrid.from_dense(tensor.detach().cpu().numpy() != 0, origin, pitch)
    nx, ny, nz = shape
    nw = words_shape(shape)[2]
    bits = torch.zeros((nx, ny, nw * 32), dtype=torch.int64, device=tensor.device)
    bits[:, :, :nz] = (tensor != 0).to(torch.int64)
    shifts = torch.arange(32, dtype=torch.int64, device=tensor.device)
    v = (bits.reshape(nx, ny, nw, 32) << shifts).sum(-1)
    v = torch.where(v >= 2 ** 31, v - 2 ** 32, v).to(torch.int32).contiguous()
    device = f"cuda:{tensor.device.index or 0}"
    words = _devices.backend(device).adopt(v)           # keeps the tensor alive as its owner
    return BitGrid(words, shape, origin, pitch, device=device)
