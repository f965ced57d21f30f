"""``BitGrid``: one bit per voxel, z packed into 32-bit words.

The grid convention (the one place it is defined; everything else links here)
-----------------------------------------------------------------------------
- ``shape = (nx, ny, nz)``: any positive sizes.
- ``origin``: world position of the MIN CORNER of voxel (0, 0, 0).
- ``pitch``: voxel edge lengths per axis (anisotropic allowed).
- Voxel ``(i, j, k)`` is the CLOSED box
  ``origin + [i, i+1] x [j, j+1] x [k, k+1] * pitch``; its centre is
  ``origin + (i + 0.5, j + 0.5, k + 0.5) * pitch``.
- ``transform`` is the 4x4 matrix taking an index ``(i, j, k, 1)`` to that
  CENTRE (the matrix ``trimesh.voxel.VoxelGrid`` expects).
- ``words`` has shape ``(nx, ny, ceil(nz / 32))``, dtype ``uint32``, C order:
  bit ``b`` of ``words[i, j, w]`` is voxel ``(i, j, 32*w + b)``, the paper's
  column of voxels in the channels of one texel.  Bits past ``nz`` in the
  last word are always 0.
- Grid units: ``u = (world - origin) / pitch``; a point belongs to voxel
  ``floor(u)``, except that a point exactly on the grid's max face belongs to
  the last voxel (the grid is closed).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from . import _devices
from ._inputs import (WORD_BITS, as_points, check_shape, first_bits_past,  # noqa: F401
                      words_nbytes, words_shape)
from ._typing import ArrayLike, Device, NDArray, PathLike, Shape, ShapeLike, Vec3, Words

if TYPE_CHECKING:
    import trimesh

    from .hierarchy import Hierarchy


def _vec3(value: ArrayLike, name: str, positive: bool = False) -> Vec3:
    # a copy: a grid never shares its placement with the caller's array
    a = np.array(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise ValueError(f"`{name}` must be a scalar or 3 numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"`{name}` must be finite, got {a.tolist()}")
    if positive and np.any(a <= 0):
        raise ValueError(f"`{name}` must be positive, got {a.tolist()}")
    return a


def check_words(words: Words, shape: Shape, device: Device = "cpu", name: str = "words",
                scan: bool = True) -> Words:
    """``words`` checked as the words of a ``shape`` grid on ``device``:
    ``(nx, ny, ceil(nz/32))`` uint32, in the device's memory (a NumPy array
    for host devices, a GPU array for CUDA), and, for host words, no bit set
    past ``nz`` in the last word (one pass over that word of every column,
    no allocation; such bits would count as voxels).  Returns ``words``."""
    ws = words_shape(shape)
    got = getattr(words, "shape", None)
    if got is None or tuple(got) != ws:
        raise ValueError(f"`{name}` must have shape {ws} for a grid of shape {tuple(shape)}, "
                         f"got {None if got is None else tuple(got)}")
    if np.dtype(getattr(words, "dtype", None)) != np.uint32:
        raise ValueError(f"`{name}` must be uint32, got {getattr(words, 'dtype', None)}")
    host = _devices.backend(device).host_words
    if host != isinstance(words, np.ndarray):
        where = "a NumPy array in host memory" if host else "a GPU array"
        raise ValueError(f"`{name}` must be {where} for a grid on {device!r}, got "
                         f"{type(words).__name__}")
    tail = shape[2] % WORD_BITS
    if host and tail and scan and words.size:
        i, j = first_bits_past(words, np.uint32((0xFFFFFFFF << tail) & 0xFFFFFFFF))
        if i >= 0:
            last = words[:, :, -1]
            raise ValueError(
                f"`{name}` has bits set past nz={shape[2]} (column ({i}, {j}), word "
                f"{ws[2] - 1} = {int(last[i, j]):#010x}); bits {tail}..31 of the last word must "
                f"be 0 (the grid convention)")
    return words


class BitGrid:
    """A binary voxel grid, one bit per voxel (see the module docstring for
    the convention).

    Parameters
    ----------
    words : (nx, ny, ceil(nz/32)) uint32 array
        The packed columns; used as is (not copied).  A CUDA device array for
        grids on the GPU.  Host words with bits set past ``nz`` are refused
        (``hivox.grid.check_words``).
    shape : (3,) ints
    origin : (3,) float, optional
        World position of the min corner of voxel (0, 0, 0); default 0.
    pitch : float or (3,) float, optional
        Voxel edge lengths; default 1.
    """

    __slots__ = ("_words", "shape", "origin", "pitch", "device", "_hierarchy", "_stale")

    _words: Words
    shape: Shape
    origin: Vec3
    pitch: Vec3
    device: str
    _hierarchy: Hierarchy | None
    _stale: bool

    def __init__(self, words: Words, shape: ShapeLike, origin: ArrayLike = (0.0, 0.0, 0.0),
                 pitch: ArrayLike = 1.0, *, device: Device = "cpu") -> None:
        self._setup(words, shape, origin, pitch, device, True)

    def _setup(self, words: Words, shape: ShapeLike, origin: ArrayLike, pitch: ArrayLike,
               device: Device, scan: bool) -> None:
        try:
            shape = tuple(int(s) for s in shape)
        except (TypeError, ValueError, OverflowError):
            raise TypeError(f"`shape` must be three positive integers, got {shape!r}") from None
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"`shape` must be three positive integers, got {shape!r}")
        self.shape = shape
        self.origin = _vec3(origin, "origin")
        self.pitch = _vec3(pitch, "pitch", positive=True)
        self.device = _devices.normalize(device)
        self._words = check_words(words, shape, self.device, scan=scan)
        self._hierarchy = None
        self._stale = False

    @property
    def words(self) -> Words:
        """The packed columns (see the convention).  Assigning new words
        checks them like the constructor does: shape, dtype, the device's
        memory, and no bits set past ``nz``."""
        return self._words

    @words.setter
    def words(self, words: Words) -> None:
        self._words = check_words(words, self.shape, self.device)

    # ------------------------------------------------------------ creation
    @classmethod
    def empty(cls, shape: ShapeLike, origin: ArrayLike = (0.0, 0.0, 0.0), pitch: ArrayLike = 1.0,
              *, device: Device = "cpu") -> BitGrid:
        """An all-zero grid."""
        shape = check_shape(shape)
        words = _devices.backend(device).zeros(words_shape(shape))
        # fresh zeros: checked for shape, dtype and device, not scanned (a
        # scan would touch every page of the calloc'd words at once)
        g = cls.__new__(cls)
        g._setup(words, shape, origin, pitch, device, False)
        return g

    @classmethod
    def from_dense(cls, a: ArrayLike, origin: ArrayLike = (0.0, 0.0, 0.0),
                   pitch: ArrayLike = 1.0) -> BitGrid:
        """Pack a dense (nx, ny, nz) array (nonzero = set) into a grid."""
        a = np.asarray(a)
        if a.ndim != 3 or min(a.shape) < 1:
            raise ValueError(f"`a` must be a non-empty 3D array, got shape {a.shape}")
        nx, ny, nz = a.shape
        nw = -(-nz // WORD_BITS)
        padded = np.zeros((nx, ny, nw * WORD_BITS), np.bool_)
        padded[:, :, :nz] = a != 0
        packed = np.packbits(padded, axis=-1, bitorder="little")
        words = np.ascontiguousarray(packed).view("<u4").astype(np.uint32, copy=False)
        return cls(np.ascontiguousarray(words.reshape(nx, ny, nw)), (nx, ny, nz), origin, pitch)

    # ------------------------------------------------------------ placement
    @property
    def transform(self) -> NDArray[np.float64]:
        """4x4 matrix taking index (i, j, k, 1) to the voxel CENTRE."""
        m = np.eye(4)
        m[:3, :3] = np.diag(self.pitch)
        m[:3, 3] = self.origin + 0.5 * self.pitch
        return m

    @property
    def bounds(self) -> NDArray[np.float64]:
        """(2, 3) world box covered by the grid: min corner, max corner."""
        return np.stack([self.origin, self.origin + np.asarray(self.shape) * self.pitch])

    @property
    def nbytes(self) -> int:
        return words_nbytes(self.shape)

    def to_grid_units(self, points: ArrayLike) -> NDArray[np.float64]:
        points = np.asarray(points, dtype=np.float64)
        return (points - self.origin) / self.pitch

    def same_placement(self, other: BitGrid) -> bool:
        return (self.shape == other.shape and np.array_equal(self.origin, other.origin)
                and np.array_equal(self.pitch, other.pitch))

    # ------------------------------------------------------------ contents
    @property
    def on_host(self) -> bool:
        """Whether the words are a NumPy array in host memory."""
        return _devices.backend(self.device).host_words

    def _host(self) -> BitGrid:
        return self if self.on_host else self.to("cpu")

    def to_dense(self) -> NDArray[np.bool_]:
        """Dense bool (nx, ny, nz) array (copies to the host)."""
        words = np.ascontiguousarray(self._host().words)
        bits = np.unpackbits(words.view(np.uint8), axis=-1, bitorder="little")
        return bits[:, :, : self.shape[2]].astype(np.bool_)

    def count(self) -> int:
        """Number of set voxels."""
        return _devices.backend(self.device).count(self.words)

    def indices(self) -> NDArray[np.int64]:
        """(K, 3) int64 indices of the set voxels, in C order."""
        return _devices.backend("cpu").indices(self._host().words)

    def points(self) -> NDArray[np.float64]:
        """(K, 3) float64 world centres of the set voxels."""
        return self.origin + (self.indices() + 0.5) * self.pitch

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each world point (P, 3) lies in a set voxel (floor rule,
        closed max face, see the convention); points outside give False."""
        pts = as_points(points, "points")
        return _devices.backend("cpu").contains(self._host().words, self.to_grid_units(pts),
                                                self.shape)

    def hierarchy(self) -> Hierarchy:
        """The OR pyramids over this grid (:class:`hivox.Hierarchy`), built on
        first use and cached; after ``voxelize(..., out=self)`` (or
        :meth:`invalidate`) the same object is rebuilt in place, into the
        same buffers, on the next call."""
        if self._hierarchy is None:
            from .hierarchy import Hierarchy
            self._hierarchy = Hierarchy.build(self)
        elif self._stale:
            self._hierarchy.rebuild()
        self._stale = False
        return self._hierarchy

    def invalidate(self) -> None:
        """Mark cached derived data stale (call after writing ``words`` in
        place): the next :meth:`hierarchy` rebuilds it."""
        self._stale = True

    # ------------------------------------------------------------ copies
    def copy(self) -> BitGrid:
        return BitGrid(_devices.backend(self.device).copy(self.words), self.shape, self.origin,
                       self.pitch, device=self.device)

    def to(self, device: Device) -> BitGrid:
        """This grid on another device ("cpu", "cuda", "cuda:N"); self when
        already there."""
        target = _devices.backend(device).grid_device
        if target == self.device:
            return self
        host = _devices.backend(self.device).to_host(self.words)
        words = _devices.backend(target).from_host(host)
        return BitGrid(words, self.shape, self.origin, self.pitch, device=target)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BitGrid):
            return NotImplemented
        return self.same_placement(other) and np.array_equal(
            np.asarray(self._host().words), np.asarray(other._host().words))

    __hash__ = None  # type: ignore[assignment]  # unhashable: mutable, and == compares contents

    # boolean operators (same placement, same device): hivox/apps/ops.py
    def __or__(self, other: BitGrid) -> BitGrid:
        from .apps.ops import union
        return union(self, other)

    def __and__(self, other: BitGrid) -> BitGrid:
        from .apps.ops import intersection
        return intersection(self, other)

    def __sub__(self, other: BitGrid) -> BitGrid:
        from .apps.ops import difference
        return difference(self, other)

    def __xor__(self, other: BitGrid) -> BitGrid:
        from .apps.ops import symmetric_difference
        return symmetric_difference(self, other)

    def __invert__(self) -> BitGrid:
        from .apps.ops import complement
        return complement(self)

    # files and other libraries: hivox/io/formats.py, hivox/io/convert.py
    def save(self, path: PathLike, **options: Any) -> str:
        """Write this grid to ``path`` (format by extension): :func:`hivox.save`."""
        from .io.formats import save
        return save(self, path, **options)

    def to_trimesh(self) -> trimesh.voxel.VoxelGrid:
        """``trimesh.voxel.VoxelGrid`` with the same placement: :func:`hivox.io.convert.to_trimesh`."""
        from .io.convert import to_trimesh
        return to_trimesh(self)

    def to_open3d(self, **options: Any) -> Any:
        """``open3d.geometry.VoxelGrid``: :func:`hivox.io.convert.to_open3d`."""
        from .io.convert import to_open3d
        return to_open3d(self, **options)

    def to_torch(self, **options: Any) -> Any:
        """Dense (1, X, Y, Z) torch tensor, on this grid's GPU for CUDA grids:
        :func:`hivox.to_torch`."""
        from .io.convert import to_torch
        return to_torch(self, **options)

    def to_cupy(self, **options: Any) -> Any:
        """Dense (1, X, Y, Z) cupy array: :func:`hivox.io.convert.to_cupy`."""
        from .io.convert import to_cupy
        return to_cupy(self, **options)

    def _repr_html_(self) -> str | None:
        """The interactive viewer in notebooks (:func:`hivox.viewer.repr_html`:
        size-capped through the pyramid; None, hence the plain repr, if the
        page cannot be made)."""
        from .viewer import repr_html
        return repr_html(self)

    def __repr__(self) -> str:
        nx, ny, nz = self.shape
        return (f"BitGrid(shape=({nx}, {ny}, {nz}), origin={self.origin.tolist()}, "
                f"pitch={self.pitch.tolist()}, device={self.device!r})")
