"""Distance fields from bit grids: the paper's "coarse distance fields,
multi-bit voxels" (section 3.2).

:func:`distance_field` is the EXACT Euclidean distance between voxel centres,
in world units with the grid's (possibly anisotropic) pitch: the same numbers
as ``scipy.ndimage.distance_transform_edt(~dense, sampling=pitch)`` up to
float32 rounding, computed by the separable transform of Felzenszwalb and
Huttenlocher (``_kernels/distance.py``) in three passes over the grid, on the
CPU (Numba, parallel over planes) or on CUDA (one thread per line).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import _devices
from .._typing import DTypeLike
from ..grid import BitGrid

DTYPES = ("float32", "uint8")


def distance_field(grid: BitGrid, max_distance: float | None = None, signed: bool = False,
                   dtype: DTypeLike = "float32") -> Any:
    """Distance from every voxel centre to the nearest set voxel's centre.

    Parameters
    ----------
    grid : BitGrid
        On the CPU or a CUDA device.
    max_distance : float, optional
        Clamp distances to ``[-max_distance, max_distance]`` (world units).
        With ``dtype="uint8"`` it also sets the quantization step
        ``max_distance / 255``.
    signed : bool
        ``False``: 0 on set voxels, the distance to the nearest set voxel
        elsewhere.  ``True`` (give a SOLID grid, e.g. ``voxelize(...,
        fill="parity")``): ``d_out - d_in``, where ``d_in`` is the distance of
        a set voxel to the nearest unset one, so set voxels are negative
        (``-pitch`` on the solid's boundary layer) and unset ones positive.
    dtype : {"float32", "uint8"}
        ``"float32"``: world units (``inf`` where the grid has no set voxel
        and ``max_distance`` is None).  ``"uint8"``: the coarse multi-bit
        voxel, ``min(round(d / step), 255)`` with ``step = max_distance / 255``,
        or the smallest pitch (distance in voxels) without ``max_distance``.

    Returns
    -------
    (nx, ny, nz) array
        NumPy for a CPU grid, a CUDA device array for a CUDA grid.
    """
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    name = np.dtype(dtype).name if not isinstance(dtype, str) else dtype
    if name not in DTYPES:
        raise ValueError(f"`dtype` must be 'float32' or 'uint8', got {dtype!r}")
    if max_distance is not None:
        try:
            md = float(max_distance)
        except (TypeError, ValueError):
            raise TypeError(f"`max_distance` must be a number, got {max_distance!r}") from None
        if not (md > 0.0 and math.isfinite(md)):
            raise ValueError(f"`max_distance` must be positive and finite, got {max_distance!r}")
    else:
        md = math.inf
    if signed and name == "uint8":
        raise ValueError("a signed distance field needs dtype='float32' (uint8 has no sign)")
    step = None
    if name == "uint8":
        step = md / 255.0 if max_distance is not None else float(grid.pitch.min())
    return _devices.apps(grid.device).distance_field(grid.words, grid.shape, grid.pitch, bool(signed),
                                             md, step)


__all__ = ["distance_field"]
