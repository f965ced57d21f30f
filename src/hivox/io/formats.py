"""The one registry of grid file formats: ``save`` and ``load`` by extension.

=========  ======  =====  ============================================================
extension  read    write  what
=========  ======  =====  ============================================================
.npz       yes     yes    hivox's own: packed words + shape, origin, pitch (lossless)
.binvox    yes     yes    Patrick Min's binvox (ShapeNet); cubic grids only
.vox       yes     yes    MagicaVoxel; one plain model up to 256 per axis, larger grids
                          split into models placed by a scene graph
.ply       yes     yes    voxel centres as a point cloud (placement in comments);
                          ``surface=True``: the voxel-face mesh below
.obj       yes     yes    voxel-face surface mesh: closed, outward, 2-manifold (vertices
                          split where voxels touch only along an edge or at a corner);
                          placement in comments
.glb       yes     yes    the same mesh as binary glTF; placement in the scene extras
.stl       yes     yes    the same mesh as binary STL; placement in the 80-byte header
.npy       yes     yes    dense bool (nx, ny, nz) array
.tif       yes     yes    dense uint8 z-stack (tifffile, optional)
.nrrd      yes     yes    dense uint8 volume with placement (pynrrd, optional)
=========  ======  =====  ============================================================

Formats that do not store a placement (``.vox``, ``.npy``, ...) load with
origin 0 and pitch 1; ``load(path, origin=..., pitch=...)`` sets one.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import import_module
from typing import TYPE_CHECKING, Any

from . import FormatError
from .._typing import ArrayLike, PathLike

if TYPE_CHECKING:
    from ..grid import BitGrid


@dataclass(frozen=True)
class Format:
    """One registered format: reader and writer are ``"module:function"``
    strings inside :mod:`hivox.io`, imported only when used."""

    name: str
    extensions: tuple[str, ...]
    reader: str
    writer: str
    description: str
    lossless: bool = True
    needs: tuple[str, ...] = field(default_factory=tuple)

    def _resolve(self, target: str) -> Callable[..., Any]:
        module, func = target.split(":")
        return getattr(import_module(f"hivox.io.{module}"), func)

    def read(self, path: PathLike, **options: Any) -> BitGrid:
        return self._resolve(self.reader)(path, **options)

    def write(self, grid: BitGrid, path: PathLike, **options: Any) -> None:
        return self._resolve(self.writer)(grid, path, **options)


FORMATS: dict[str, Format] = {}   # extension (lower case, with the dot) -> its format


def register(fmt: Format) -> Format:
    """Add a :class:`Format` (later registrations win for an extension)."""
    for ext in fmt.extensions:
        FORMATS[ext.lower()] = fmt
    return fmt


register(Format("npz", (".npz",), "npz:load_npz", "npz:save_npz",
                "hivox's packed words plus placement"))
register(Format("binvox", (".binvox",), "binvox:read_binvox", "binvox:write_binvox",
                "binvox (Patrick Min); cubic grids"))
register(Format("vox", (".vox",), "vox:read_vox", "vox:write_vox",
                "MagicaVoxel .vox (plain up to 256 per axis, else a scene graph)", lossless=False))
register(Format("ply", (".ply",), "ply:read_ply", "ply:write_ply",
                "voxel centres as a point cloud (surface=True: the voxel-face mesh)"))
for _ext in (".obj", ".glb", ".stl"):
    register(Format(_ext[1:], (_ext,), "meshes:read_voxel_mesh", "meshes:write_voxel_mesh",
                    f"closed, manifold voxel-face surface mesh ({_ext[1:]})", needs=("trimesh",)))
register(Format("npy", (".npy",), "dense:read_npy", "dense:write_npy",
                "dense bool (nx, ny, nz) array", lossless=False))
register(Format("tif", (".tif", ".tiff"), "dense:read_tif", "dense:write_tif",
                "dense uint8 z-stack (tifffile)", needs=("tifffile",)))
register(Format("nrrd", (".nrrd",), "dense:read_nrrd", "dense:write_nrrd",
                "dense uint8 volume (pynrrd)", needs=("pynrrd",)))


def format_for(path: PathLike, format: str | None = None) -> Format:
    """The :class:`Format` for ``path`` (by extension) or for the name
    ``format`` ("binvox", ".binvox", ...)."""
    if format is not None:
        key = str(format).lower()
        key = key if key.startswith(".") else "." + key
        if key not in FORMATS:
            raise ValueError(f"`format` must be one of {', '.join(names())}, got {format!r}")
        return FORMATS[key]
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in FORMATS:
        raise ValueError(f"cannot tell the format of {os.fspath(path)!r} from its extension "
                         f"{ext or '(none)'!r}; known: {', '.join(sorted(FORMATS))} "
                         f"(or pass format=...)")
    return FORMATS[ext]


def names() -> list[str]:
    """Format names, in registration order, without duplicates."""
    seen = []
    for fmt in FORMATS.values():
        if fmt.name not in seen:
            seen.append(fmt.name)
    return seen


def save(grid: BitGrid, path: PathLike, *, format: str | None = None, **options: Any) -> str:
    """Write ``grid`` to ``path`` in the format its extension names (or
    ``format``), atomically: an interrupted save never leaves a truncated file
    where a good one was.  ``options`` go to the format's writer (for example
    ``compress=False`` for .npz, ``color=(r, g, b)`` for .vox, ``surface=True``
    for the voxel-face mesh as .ply).

    Returns the path written.
    """
    from ..grid import BitGrid
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    fmt = format_for(path, format)
    fmt.write(grid, path, **options)
    return os.fspath(path)


def load(path: PathLike, *, format: str | None = None, origin: ArrayLike | None = None,
         pitch: ArrayLike | None = None, **options: Any) -> BitGrid:
    """Read a grid from ``path`` (format by extension, or ``format``).

    ``origin`` / ``pitch`` replace the file's placement (useful for formats
    that store none, such as .vox and .npy).  ``options`` go to the reader.

    Raises
    ------
    FileNotFoundError
        No such file.
    hivox.io.FormatError (a ValueError)
        The file is not valid: the message names the file and the problem.
    MemoryError
        The header claims a grid larger than the memory available.
    """
    path = os.fspath(path)
    fmt = format_for(path, format)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such file: {path}")
    reader = fmt._resolve(fmt.reader)
    params = inspect.signature(reader).parameters
    # a reader that takes origin/pitch itself (.ply: the pitch to voxelize
    # foreign points at) gets them; for the others they replace the placement
    for key, value in (("origin", origin), ("pitch", pitch)):
        if key in params and value is not None:
            options[key] = value
            if key == "origin":
                origin = None
            else:
                pitch = None
    try:
        grid = reader(path, **options)
    except (FormatError, MemoryError, FileNotFoundError, ImportError, TypeError):
        raise
    except ValueError as exc:
        if str(exc).startswith(path):
            raise
        raise FormatError(f"{path}: {exc}") from exc
    except (OSError, EOFError, UnicodeDecodeError, OverflowError, IndexError, KeyError) as exc:
        # last line of defence: a reader met something it did not check for
        raise FormatError(f"{path}: not a valid {fmt.name} file ({type(exc).__name__}: {exc})") from exc
    if origin is not None or pitch is not None:
        from ..grid import BitGrid
        grid = BitGrid(grid.words, grid.shape, grid.origin if origin is None else origin,
                       grid.pitch if pitch is None else pitch, device=grid.device)
    return grid
