"""Input checks and grid placement: the bottom layer every front end and
backend builds on.

Every public function of hivox validates its arguments here, before any
kernel runs, and every error names the argument and what is wrong with it
(a sentence a user can act on).  Nothing here imports a backend or a front
end: the arrows point down to this module.

Method codes
------------
``METHODS`` maps the public method names to the codes the kernels take:
0 conservative, 1 paper, 2 single-axis (see :mod:`hivox.voxelize`).
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np

from numba import prange

from ._jit import jit, pjit
from ._typing import ArrayLike, LatticeLike, NDArray, Resolution, Shape, ShapeLike, Vec3

METHODS = {"conservative": 0, "paper": 1, "single-axis": 2}
SAMPLING_METHODS = ("paper", "single-axis")
DEFAULT_RESOLUTION = 128


def check_method(method: str, name: str = "method") -> int:
    """The kernel code of voxelization method ``method``."""
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"`{name}` must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    return METHODS[method]


def is_gpu_array(a: object) -> bool:
    """Whether ``a`` is a GPU array rather than host memory: it exports
    ``__cuda_array_interface__``, is a numba device array (the numba-cuda
    simulator's too), or says through DLPack that it lives on a CUDA device."""
    if isinstance(a, np.ndarray):
        return False
    if hasattr(a, "__cuda_array_interface__") or getattr(a, "__cuda_ndarray__", False):
        return True
    dlpack_device = getattr(a, "__dlpack_device__", None)
    if callable(dlpack_device):
        try:
            return int(dlpack_device()[0]) in (2, 13)     # kDLCUDA, kDLCUDAManaged
        except Exception:  # noqa: BLE001 - not a usable DLPack producer: host input
            return False
    return False


def as_points(points: ArrayLike, name: str, width: int = 3) -> NDArray[np.float64]:
    """Validate an (N, width) finite float array (host arrays only)."""
    try:
        a = np.asarray(points)
    except Exception as exc:  # noqa: BLE001 - report what the user passed
        raise TypeError(f"`{name}` must be an array of shape (N, {width}), got {type(points).__name__}") from exc
    if a.size == 0 and a.ndim == 1:
        a = np.zeros((0, width))             # an empty list: no points
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"`{name}` must hold real numbers, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"`{name}` must have shape (N, {width}), got {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float64)
    finite_bounds(a, name)
    return a


def finite_bounds(a: NDArray[np.float64], name: str) -> NDArray[np.float64] | None:
    """Bounding box (2, 3) of the (N, 3) float64 array ``a``, computed in the
    same parallel pass that checks every value is finite (ValueError naming
    ``name`` and the first bad row otherwise); None when ``a`` is empty."""
    if a.shape[0] == 0:
        return None
    if a.shape[1] != 3:
        if not np.all(np.isfinite(a)):
            bad = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise ValueError(f"`{name}` must be finite, but row {bad} is {a[bad].tolist()}")
        return None
    lo, hi, bad = bounds_and_first_bad(a)
    if bad >= 0:
        raise ValueError(f"`{name}` must be finite, but row {bad} is {a[bad].tolist()}")
    return np.stack([lo, hi])


def as_faces(faces: ArrayLike, n_vertices: int, name: str = "faces") -> NDArray[np.int64]:
    try:
        a = np.asarray(faces)
    except (ValueError, TypeError) as exc:   # ragged rows: NumPy refuses to make an array
        raise ValueError(f"`{name}` must be an (F, 3) array of vertex indices, but its rows "
                         f"differ in length or type ({exc})") from None
    if a.size == 0 and (a.ndim == 1 or (a.ndim == 2 and a.shape[1] == 3)):
        return np.zeros((0, 3), np.int64)    # no triangles (an empty list has dtype float)
    if a.dtype == object or not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"`{name}` must be integer vertex indices, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"`{name}` must have shape (F, 3), got {a.shape}")
    if a.size:
        # the range on the given dtype, before the cast to int64 (which
        # would wrap a uint64 index past 2**63 to a negative one)
        lo, hi = int(a.min()), int(a.max())
        if lo < 0:
            raise ValueError(f"`{name}` holds a negative vertex index ({lo})")
        if hi >= n_vertices:
            raise ValueError(f"`{name}` holds vertex index {hi}, but there are only {n_vertices} vertices")
    return np.ascontiguousarray(a, dtype=np.int64)


# --------------------------------------------------------------- placement

def _numbers(value: object, name: str, what: str) -> NDArray[np.float64]:
    """``value`` as a float64 array; a TypeError naming ``name`` for
    anything that is not numbers (strings, ragged lists, None...)."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"`{name}` must be {what}, got the string {value!r}")
    try:
        a = np.asarray(value)
    except (ValueError, TypeError):
        raise TypeError(f"`{name}` must be {what}, got {value!r}") from None
    if a.dtype == object or a.dtype.kind not in "biuf":
        raise TypeError(f"`{name}` must be {what}, got {value!r}")
    return a.astype(np.float64)


def as_bounds(bounds, points):
    """``bounds`` checked as a (2, 3) finite box whose extent and centre are
    finite too, or the bounding box of ``points`` (the unit cube when there
    are none)."""
    if bounds is None:
        if points.shape[0] == 0:
            return np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
        b = finite_bounds(points, "points")
        name = "vertices"
    else:
        b = _numbers(bounds, "bounds", "[[xmin, ymin, zmin], [xmax, ymax, zmax]] numbers")
        if b.shape != (2, 3):
            raise ValueError(f"`bounds` must be [[xmin, ymin, zmin], [xmax, ymax, zmax]], got shape {b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError(f"`bounds` must be finite, got {b.tolist()}")
        if np.any(b[1] < b[0]):
            raise ValueError(f"`bounds` max must be >= min on every axis, got {b.tolist()}")
        name = "bounds"
    with np.errstate(over="ignore"):
        extent, mid = b[1] - b[0], b[1] + b[0]
    if not (np.all(np.isfinite(extent)) and np.all(np.isfinite(mid))):
        what = "`bounds`" if name == "bounds" else "the bounding box of the input (the default `bounds`)"
        raise ValueError(f"{what} {b.tolist()} spans more than the largest float "
                         f"(max - min or max + min overflows); give `bounds` within +-8.9e307")
    return b


MAX_AXIS = 1 << 62          # voxels per axis: indices are int64


def as_resolution(resolution: object) -> int | tuple[int, ...]:
    """``resolution`` as an int (N^3 grid) or a 3-tuple of ints; a TypeError
    or ValueError naming it otherwise (strings, fractions, infinities)."""
    if isinstance(resolution, (str, bytes)):
        raise TypeError(f"`resolution` must be a positive integer or 3 positive integers, "
                        f"got {resolution!r}")
    big = [r for r in (resolution if isinstance(resolution, (list, tuple)) else [resolution])
           if isinstance(r, int) and not isinstance(r, bool) and r > MAX_AXIS]
    if big:                                  # Python ints past int64: NumPy makes objects of them
        raise ValueError(f"`resolution` must be at most 2**62 voxels per axis (hivox indexes "
                         f"voxels with int64), got {resolution!r}")
    try:
        res = np.asarray(resolution)
    except (ValueError, TypeError):
        raise TypeError(f"`resolution` must be a positive integer or 3 positive integers, "
                        f"got {resolution!r}") from None
    if res.dtype.kind == "f" and not np.all(np.isfinite(res)):
        raise ValueError(f"`resolution` must be finite, got {resolution!r}")
    if res.dtype == object or not np.issubdtype(res.dtype, np.integer) and not (
            np.issubdtype(res.dtype, np.floating) and np.all(res == np.round(res))):
        raise TypeError(f"`resolution` must be a positive integer or 3 positive integers, "
                        f"got {resolution!r}")
    if res.ndim == 0:
        n = int(res)
        if n < 1:
            raise ValueError(f"`resolution` must be positive, got {resolution!r}")
        if n > MAX_AXIS:
            raise ValueError(f"`resolution` must be at most 2**62 voxels per axis (hivox indexes "
                             f"voxels with int64), got {resolution!r}")
        return n
    if res.shape != (3,) or np.any(res < 1):
        raise ValueError(f"`resolution` must be a positive integer or 3 positive integers, "
                         f"got {resolution!r}")
    out = tuple(int(r) for r in res)
    if max(out) > MAX_AXIS:
        raise ValueError(f"`resolution` must be at most 2**62 voxels per axis (hivox indexes "
                         f"voxels with int64), got {resolution!r}")
    return out


def as_pitch(pitch: object) -> NDArray[np.float64]:
    """``pitch`` as (3,) positive finite float64; a TypeError or ValueError
    naming it otherwise."""
    p = _numbers(pitch, "pitch", "a positive number or 3 positive numbers")
    if p.ndim == 0:
        p = np.full(3, float(p))
    if p.shape != (3,) or not np.all(np.isfinite(p)) or np.any(p <= 0):
        raise ValueError(f"`pitch` must be a positive number or 3 positive numbers, got {pitch!r}")
    return p


def pitch_shape(extent: NDArray[np.float64], pitch: NDArray[np.float64]) -> Shape:
    """The shape ``ceil(extent / pitch)`` (at least 1 per axis) of a grid of
    voxels of ``pitch`` over ``extent``, in exact integers: a pitch so small
    that the quotient overflows gives a (huge) shape, which the memory check
    then refuses, never an OverflowError."""
    from fractions import Fraction
    shape = []
    for e, h in zip(extent, pitch):
        with np.errstate(over="ignore"):
            q = float(e) / float(h)
        if math.isfinite(q) and q < 2.0 ** 52:
            shape.append(max(1, int(math.ceil(q - 1e-9))))
        else:                                # exact: no float quotient to overflow
            shape.append(max(1, math.ceil(Fraction(float(e)) / Fraction(float(h)))))
    if max(shape) > MAX_AXIS:
        axis = "xyz"[shape.index(max(shape))]
        raise ValueError(f"`pitch` {float(pitch[shape.index(max(shape))])!r} over an extent of "
                         f"{float(extent[shape.index(max(shape))])!r} gives about "
                         f"2**{max(shape).bit_length() - 1} voxels along {axis}: more than the "
                         f"2**62 per axis hivox can index; "
                         f"give a larger `pitch`")
    return tuple(shape)


def check_placement(resolution: object = None, pitch: object = None) -> None:
    """The placement arguments' types and ranges, checked before a grid is
    placed (the messages :func:`place` gives for them, raised up front)."""
    if resolution is not None and pitch is not None:
        raise ValueError("give `resolution` or `pitch`, not both")
    if resolution is not None:
        as_resolution(resolution)
    if pitch is not None:
        as_pitch(pitch)


def place(points: NDArray[np.float64], *, resolution: Resolution | None = None,
          pitch: ArrayLike | None = None, bounds: ArrayLike | None = None,
          lattice: LatticeLike | None = None,
          check_memory: bool = True) -> tuple[Shape, Vec3, Vec3]:
    """Grid placement ``(shape, origin, pitch)`` for the voxelizers.

    - ``resolution=N``: N^3 cubic voxels over the cube enclosing ``bounds``,
      centred on it.
    - ``resolution=(nx, ny, nz)``: exactly that shape over ``bounds``
      (per-axis pitch).  An axis along which ``bounds`` is flat gets the
      largest pitch of the other axes, centred.
    - ``pitch=h`` (or 3 values): shape ``ceil(extent / h)`` per axis (at
      least 1), origin at the ``bounds`` min.

    ``bounds`` defaults to the bounding box of ``points``.

    ``lattice`` picks where the voxel boxes lie, so that a grid lines up
    with another tool's voxels (it needs ``pitch``, the other tool's voxel
    size, and takes no ``resolution``):

    - ``None`` or ``"hivox"``: the placements above (the default).
    - ``"open3d"``: Open3D's ``VoxelGrid.create_from_triangle_mesh(mesh,
      voxel_size)`` and ``create_from_point_cloud``: origin at ``min -
      pitch / 2``, ``round((max + pitch/2 - (min - pitch/2)) / pitch)``
      voxels per axis (C++ ``std::round``), the same float arithmetic, so
      hivox's voxel ``(i, j, k)`` is Open3D's grid index ``(i, j, k)`` with
      the same ``origin`` and ``voxel_size``.
    - ``"trimesh"``: ``trimesh``'s ``mesh.voxelized(pitch)``: voxel centres on
      the integer multiples of ``pitch``, from ``round(min / pitch)`` to
      ``round(max / pitch)`` (NumPy's rounding), so ``grid.transform`` is the
      transform of trimesh's ``VoxelGrid`` (to the last bit where a float
      origin allows it, else one ulp off; the index of the centre ``m *
      pitch`` is ``m - round(min / pitch)``).
    - a point ``(x, y, z)``: voxel corners on ``point + Z^3 * pitch``; the
      grid is the fewest such voxels whose union covers ``bounds`` (grids
      placed with the same point and pitch share one lattice).

    On a lattice the grid is never nudged: ``bounds`` a hair outside it (at
    most rounding) clip as any geometry outside a grid does.
    ``check_memory=False`` skips the check that the words fit in memory
    (:func:`hivox.voxelize_tiled` places grids it never holds whole).
    """
    if lattice is not None and not (isinstance(lattice, str) and lattice == "hivox"):
        return _place_on_lattice(points, resolution, pitch, bounds, lattice, check_memory)
    if resolution is not None and pitch is not None:
        raise ValueError("give `resolution` or `pitch`, not both")
    b = as_bounds(bounds, points)
    lo, hi = b
    extent = hi - lo
    if pitch is not None:
        p = as_pitch(pitch)
        shape = check_shape(pitch_shape(extent, p), check_memory=check_memory)
        return (shape,) + _cover(lo, hi, shape, lo.copy(), p)
    res = as_resolution(DEFAULT_RESOLUTION if resolution is None else resolution)
    if isinstance(res, int):
        n = res
        size = float(extent.max())
        if size == 0.0:
            raise ValueError(f"`bounds` are empty (zero extent on every axis: {b.tolist()}); "
                             "give `bounds` with a volume or use `pitch`")
        h = size / n
        centre = 0.5 * (lo + hi)
        shape = check_shape((n, n, n), "resolution", check_memory)
        return (shape,) + _cover(lo, hi, shape, centre - 0.5 * n * h, np.full(3, h))
    shape = check_shape(res, "resolution", check_memory)
    n = np.asarray(shape, dtype=np.float64)
    p = extent / n
    if np.all(p == 0.0):
        raise ValueError(f"`bounds` are empty (zero extent on every axis: {b.tolist()}); "
                         "give `bounds` with a volume or use `pitch`")
    flat = p == 0.0
    p[flat] = p.max()
    centre = 0.5 * (lo + hi)
    origin = np.where(flat, centre - 0.5 * n * p, lo)
    return (shape,) + _cover(lo, hi, shape, origin, p)


def _cover(lo, hi, shape, origin, pitch):
    """``(origin, pitch)`` nudged by a few ulps so that the grid units of the
    bounds, ``(lo - origin) / pitch`` and ``(hi - origin) / pitch`` computed
    exactly as the kernels compute them, lie in ``[0, n]``: without this,
    rounding puts the extremes of the input (a mesh's bounding faces, the
    extreme points) a hair outside the grid, where they are clipped."""
    origin = np.array(origin, dtype=np.float64)
    pitch = np.array(pitch, dtype=np.float64)
    for a in range(3):
        step = 1.0
        for _ in range(64):     # steps of 1, 2, 4, ... ulps
            low_ok = (lo[a] - origin[a]) / pitch[a] >= 0.0
            high_ok = (hi[a] - origin[a]) / pitch[a] <= shape[a]
            if low_ok and high_ok:
                break
            if not low_ok:
                origin[a] -= step * np.spacing(max(abs(origin[a]), abs(lo[a]), pitch[a]))
            if not high_ok:
                pitch[a] += step * np.spacing(pitch[a])
            step *= 2.0
    return origin, pitch


LATTICES = ("hivox", "open3d", "trimesh")


def _std_round(x):
    """C++ ``std::round`` of a non-negative float: halves away from zero."""
    f = math.floor(x)
    return int(f) + (1 if x - f >= 0.5 else 0)


def _origin_for_centre(centre, half):
    """An origin o, within a few ulps of ``centre - half``, with ``o + half
    == centre`` exactly where one exists (so ``BitGrid.transform``, which
    adds half a pitch, gives ``centre`` to the last bit; where o's ulp is
    coarser than the centre's, every other centre has no such o)."""
    o = centre - half
    for _ in range(4):
        if o + half == centre:
            return o
        o = np.nextafter(o, np.inf if o + half < centre else -np.inf)
    return centre - half


def _place_on_lattice(points, resolution, pitch, bounds, lattice, check_memory):
    """``place`` for ``lattice="open3d"``, ``"trimesh"`` or an anchor point."""
    if isinstance(lattice, str):
        if lattice not in LATTICES:
            raise ValueError(f"`lattice` must be one of {', '.join(map(repr, LATTICES))} or a "
                             f"point (x, y, z), got {lattice!r}")
        anchor = None
    else:
        try:
            anchor = np.asarray(lattice, dtype=np.float64)
        except (TypeError, ValueError):
            anchor = None
        if anchor is None or anchor.shape != (3,) or not np.all(np.isfinite(anchor)):
            raise ValueError(f"`lattice` must be one of {', '.join(map(repr, LATTICES))} or a "
                             f"finite point (x, y, z), got {lattice!r}")
    if resolution is not None:
        raise ValueError(f"lattice={lattice!r} is set by `pitch` (the voxel size): leave "
                         "`resolution` unset")
    if pitch is None:
        raise ValueError(f"lattice={lattice!r} needs `pitch` (the voxel size"
                         + (", Open3D's voxel_size)" if lattice == "open3d" else ")"))
    h = as_pitch(pitch)
    lo, hi = as_bounds(bounds, points)
    if anchor is None and lattice == "open3d":
        origin = lo - h * 0.5
        size = (hi + h * 0.5) - origin
        shape = tuple(max(1, _std_round(size[a] / h[a])) for a in range(3))
    elif anchor is None:                                     # trimesh
        first = np.round(lo / h)
        last = np.round(hi / h)
        shape = tuple(int(n) for n in last - first + 1)
        origin = np.array([_origin_for_centre(first[a] * h[a], 0.5 * h[a]) for a in range(3)])
    else:
        k = np.floor((lo - anchor) / h)
        origin = anchor + k * h
        for a in range(3):      # the fewest lattice voxels whose union covers [lo, hi]
            while (lo[a] - origin[a]) / h[a] < 0.0:
                k[a] -= 1
                origin[a] = anchor[a] + k[a] * h[a]
            while (lo[a] - (anchor[a] + (k[a] + 1) * h[a])) / h[a] >= 0.0:
                k[a] += 1
                origin[a] = anchor[a] + k[a] * h[a]
        shape = tuple(max(1, int(math.ceil((hi[a] - origin[a]) / h[a]))) for a in range(3))
    shape = check_shape(shape, "pitch", check_memory)
    return shape, np.asarray(origin, dtype=np.float64), h


def alpha_inputs(uv: ArrayLike | None, texture: ArrayLike | None, faces: NDArray[np.int64],
                 n_vertices: int, alpha_threshold: float, method: str
                 ) -> tuple[NDArray[np.float64], NDArray[np.float32]] | tuple[None, None]:
    """Per-corner (F, 3, 2) float64 texture coordinates and the (H, W) float32
    alpha image of alpha-tested triangles, or (None, None) without them."""
    if uv is None and texture is None:
        return None, None
    if uv is None or texture is None:
        raise ValueError("alpha testing needs both `uv` and `texture`")
    if method not in SAMPLING_METHODS:
        raise ValueError(f"alpha-tested triangles need a sampling method ({', '.join(map(repr, SAMPLING_METHODS))}); "
                         f"method={method!r} keeps every voxel a triangle touches")
    u = np.asarray(uv, dtype=np.float64)
    if u.ndim == 2 and u.shape == (n_vertices, 2):
        u = u[faces]
    elif not (u.ndim == 3 and u.shape == (faces.shape[0], 3, 2)):
        raise ValueError(f"`uv` must be per-vertex ({n_vertices}, 2) or per-corner "
                         f"({faces.shape[0]}, 3, 2), got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("`uv` must be finite")
    t = np.asarray(texture)
    if t.ndim == 3 and t.shape[2] == 4:
        t = t[:, :, 3]
    elif t.ndim != 2:
        raise ValueError(f"`texture` must be (H, W) alpha or (H, W, 4) RGBA, got shape {t.shape}")
    if t.shape[0] < 1 or t.shape[1] < 1:
        raise ValueError(f"`texture` must not be empty, got shape {t.shape}")
    alpha = t.astype(np.float32) / 255.0 if t.dtype == np.uint8 else t.astype(np.float32)
    thr = float(alpha_threshold)
    if not math.isfinite(thr):
        raise ValueError(f"`alpha_threshold` must be finite, got {alpha_threshold!r}")
    return np.ascontiguousarray(u), np.ascontiguousarray(alpha)


def check_out_placement(resolution: object, pitch: object, bounds: object, name: str = "out") -> None:
    """A given ``out`` (or ``like``) grid fixes the placement: the placement
    arguments must then be left unset."""
    if resolution is not None or pitch is not None or bounds is not None:
        raise ValueError(f"`{name}` fixes the placement: leave `resolution`, `pitch` and "
                         f"`bounds` unset")


# ---------------------------------------------------------- grid shape and memory

WORD_BITS = 32


def words_shape(shape: Shape) -> Shape:
    """Shape ``(nx, ny, ceil(nz / 32))`` of the words of a grid of ``shape``."""
    nx, ny, nz = shape
    return (nx, ny, -(-nz // WORD_BITS))


def words_nbytes(shape: Shape) -> int:
    s = words_shape(shape)
    return 4 * s[0] * s[1] * s[2]


def _read(path: str) -> str | None:
    """A small /proc or /sys file's text (None when it cannot be read).
    Plain ``os`` calls: a text-mode ``open`` costs several times as much, and
    a memory check reads up to a dozen such files."""
    import os
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        chunks = []
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            chunks.append(chunk)
    except OSError:
        return None
    finally:
        os.close(fd)
    return b"".join(chunks).decode("utf-8", "replace")


def _proc_status(field: str) -> int | None:
    """A ``kB`` field of /proc/self/status in bytes (None when unknown)."""
    text = _read("/proc/self/status") or ""
    for line in text.splitlines():
        if line.startswith(field + ":"):
            try:
                return int(line.split()[1]) * 1024
            except (IndexError, ValueError):
                return None
    return None


def _cgroup_limits(root: str = "/sys/fs/cgroup") -> list[tuple[int, str]]:
    """``(bytes left, where)`` of every cgroup memory limit above this
    process: v2 ``memory.max`` minus the usage that cannot be reclaimed
    (``memory.current`` less the inactive page cache of ``memory.stat``),
    at each level of its cgroup path (a parent's limit binds too); v1
    ``memory.limit_in_bytes`` minus ``memory.usage_in_bytes`` likewise."""
    import os
    out = []
    text = _read("/proc/self/cgroup") or ""
    v2, v1 = None, None
    for line in text.splitlines():
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        if parts[0] == "0" and parts[1] == "":
            v2 = parts[2]
        elif "memory" in parts[1].split(","):
            v1 = parts[2]

    def levels(base, rel):
        rel = (rel or "/").strip("/")
        seen = []
        while True:
            folder = os.path.join(base, rel) if rel else base
            if folder not in seen:
                seen.append(folder)
            if not rel:
                break
            rel = rel.rpartition("/")[0]
        if base not in seen:
            seen.append(base)
        return seen

    def stat_field(folder, name):
        for line in (_read(os.path.join(folder, "memory.stat")) or "").splitlines():
            k, _, v = line.partition(" ")
            if k == name:
                try:
                    return int(v)
                except ValueError:
                    return 0
        return 0

    if v2 is not None or os.path.exists(os.path.join(root, "memory.max")):
        for folder in levels(root, v2):
            limit = (_read(os.path.join(folder, "memory.max")) or "").strip()
            used = (_read(os.path.join(folder, "memory.current")) or "").strip()
            if not limit or limit == "max" or not used:
                continue
            try:
                left = int(limit) - (int(used) - stat_field(folder, "inactive_file"))
            except ValueError:
                continue
            out.append((max(0, left), f"the cgroup limit ({folder}/memory.max)"))
    base = os.path.join(root, "memory")
    for folder in levels(base, v1) if os.path.isdir(base) else []:
        limit = (_read(os.path.join(folder, "memory.limit_in_bytes")) or "").strip()
        used = (_read(os.path.join(folder, "memory.usage_in_bytes")) or "").strip()
        try:
            limit, used = int(limit), int(used)
        except ValueError:
            continue
        if limit >= 1 << 60:                 # "no limit" in cgroup v1
            continue
        left = limit - (used - stat_field(folder, "total_inactive_file"))
        out.append((max(0, left), f"the cgroup limit ({folder}/memory.limit_in_bytes)"))
    return out


def memory_limits() -> list[tuple[int, str]]:
    """Every limit on how much more this process can allocate, as
    ``(bytes, what)`` pairs: the system's ``MemAvailable``, the cgroup
    limits (:func:`_cgroup_limits`), ``RLIMIT_AS`` less the address space in
    use, ``RLIMIT_DATA`` less the data in use."""
    import os
    out = []
    meminfo = _read("/proc/meminfo")
    if meminfo:
        for line in meminfo.splitlines():
            if line.startswith("MemAvailable:"):
                out.append((int(line.split()[1]) * 1024, "the system's available memory"))
                break
    else:
        try:
            out.append((os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"),
                        "the physical memory"))
        except (ValueError, OSError, AttributeError):
            pass
    out += _cgroup_limits()
    try:
        import resource
    except ImportError:
        return out
    for name, field, what in (("RLIMIT_AS", "VmSize", "the address-space limit (ulimit -v)"),
                              ("RLIMIT_DATA", "VmData", "the data-size limit (ulimit -d)")):
        lim = getattr(resource, name, None)
        if lim is None:
            continue
        try:
            soft, _ = resource.getrlimit(lim)
        except (ValueError, OSError):
            continue
        if soft == resource.RLIM_INFINITY or soft < 0:
            continue
        used = _proc_status(field) or 0
        out.append((max(0, soft - used), what))
    return out


_reading = threading.local()


@contextlib.contextmanager
def one_memory_reading() -> Iterator[None]:
    """Within this block (on this thread), :func:`memory_limit` reads the
    limits once and answers every later check with that reading.  For the
    checks of one call made before it allocates anything (the grid's shape,
    its voxelization's peak): they see the same memory, and the files under
    /proc and /sys are read once, not once per check (~0.25 ms each)."""
    outer = getattr(_reading, "value", None)
    if outer is None:
        _reading.value = ()          # () = not read yet in this block
    try:
        yield
    finally:
        if outer is None:
            _reading.value = None


def memory_limit() -> tuple[int, str] | tuple[None, None]:
    """``(bytes, what)``: the smallest of :func:`memory_limits`, or
    ``(None, None)`` when none is known (once per :func:`one_memory_reading`
    block)."""
    held = getattr(_reading, "value", None)
    if held:
        return held
    limits = memory_limits()
    best = min(limits, key=lambda x: x[0]) if limits else (None, None)
    if held is not None:
        _reading.value = best
    return best


def available_memory() -> int | None:
    """Bytes this process can still allocate: the smallest of the available
    memory, the cgroup limits and the rlimits (None when unknown)."""
    return memory_limit()[0]


def human_bytes(n: int | float) -> str:
    """``12.5 GiB``, for any size (integer arithmetic: a size past the
    float range is ``1.23E+290 PiB``, not an OverflowError)."""
    n = int(n)
    if n < 1024:
        return f"{n} B"
    for k, unit in enumerate(("KiB", "MiB", "GiB", "TiB"), start=1):
        if n < 1024 ** (k + 1):
            return f"{n / 1024 ** k:.1f} {unit}"
    if n < 10 ** 300:
        return f"{n / 1024 ** 5:.1f} PiB"
    from decimal import Decimal
    return f"{Decimal(n) / Decimal(1024 ** 5):.2E} PiB"


def check_fits(nbytes: int, needs: str, detail: str = "", advice: str = "") -> int:
    """The one host-memory check, made before anything is allocated: a
    ``MemoryError`` when ``nbytes`` exceed what this process may still
    allocate (:func:`memory_limit`), reading "{needs} {nbytes}{detail}, but
    only {bytes} of memory is available ({the limit}){advice}".  Returns
    ``nbytes``."""
    have, what = memory_limit()
    if have is not None and nbytes > have:
        raise MemoryError(f"{needs} {human_bytes(nbytes)}{detail}, but only {human_bytes(have)} "
                          f"of memory is available ({what}){advice}")
    return nbytes


def check_shape(shape: ShapeLike, name: str = "shape", check_memory: bool = True) -> Shape:
    """Validate a grid shape and (unless ``check_memory=False``, for tiled
    grids that never hold all their words) that its words fit in memory
    (the smallest of the limits of :func:`memory_limits`)."""
    try:
        shape = tuple(int(s) for s in shape)
    except (TypeError, ValueError, OverflowError):
        raise TypeError(f"`{name}` must be three positive integers, got {shape!r}") from None
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"`{name}` must be three positive integers, got {shape!r}")
    if check_memory:
        check_fits(words_nbytes(shape), f"a {shape[0]}x{shape[1]}x{shape[2]} grid needs",
                   " of words", "; lower the resolution or use hivox.voxelize_tiled")
    return shape


# ------------------------------------------------- voxelization peak memory

#: bytes per work item of the CPU triangle driver (``backends/cpu/voxelize.py``:
#: its (face, piece) int64 pair), and its rows per item
CPU_ITEM_BYTES = 16
CPU_ROWS_PER_ITEM = 8


@pjit
def _cpu_items(verts, faces, origin_x, pitch_x, nx, out):
    """Per face, the CPU driver's work items: its rows (the x voxels its
    closed bounding box meets, clipped to the grid, one more each side for
    rounding) in pieces of CPU_ROWS_PER_ITEM."""
    for f in prange(faces.shape[0]):
        lo = np.inf
        hi = -np.inf
        for c in range(3):
            x = (verts[faces[f, c], 0] - origin_x) / pitch_x
            lo = min(lo, x)
            hi = max(hi, x)
        if hi < -1.0 or lo > nx + 1.0:
            out[f] = 0
            continue
        r0 = max(0, int(math.floor(max(lo, -1.0))) - 1)
        r1 = min(nx - 1, int(math.floor(min(hi, nx + 1.0))) + 1)
        out[f] = 0 if r1 < r0 else (r1 - r0) // CPU_ROWS_PER_ITEM + 1


def voxelization_bytes(shape: Shape, device_kind: str = "cpu", *,
                       vertices: NDArray[np.float64] | None = None,
                       faces: NDArray[np.int64] | None = None,
                       origin: NDArray[np.float64] | None = None,
                       pitch: NDArray[np.float64] | None = None, n_vertices: int | None = None,
                       n_faces: int | None = None, uv: bool = False, alpha_bytes: int = 0,
                       queue_items: int = 1 << 18) -> dict[str, int]:
    """Peak bytes a triangle voxelization into a new ``shape`` grid
    allocates, on each memory: ``{"host": bytes, "gpu": bytes}``.

    Counted (measured against the drivers' allocations):

    ``cpu``  the words; the vertices in grid units (24 B each); per face
             an int64 item count and offset (16 B); the work items, 16 B
             each, one per 8 rows of the grid a triangle's bounding box
             spans (computed from ``vertices``/``faces``/``origin``/``pitch``
             when given, else one item per 8 rows of the grid per face).
             A long thin grid (nx huge, ny and nz small) needs 1.5x its
             words: its items are half as large as its words.
    ``cuda`` on the GPU: the words, the vertices (24 B each) and faces
             (24 B each), per-corner uv (48 B per face) and the alpha
             texture, the queue of big-triangle items (20 B each); on the
             host: the vertices in grid units.
    ``gl``   the host words and the vertices in grid units (the GL pipeline's
             textures are bounded by its tile size).

    What was allocated before the check (the validated vertices and faces)
    is already counted by the OS and is not counted again.
    """
    from ._config import config  # noqa: F401 - the foundations may read the config
    words = words_nbytes(shape)
    nv = int(n_vertices if n_vertices is not None else
             (0 if vertices is None else vertices.shape[0]))
    nf = int(n_faces if n_faces is not None else (0 if faces is None else faces.shape[0]))
    grid_units = 24 * nv
    if device_kind == "cuda":
        gpu = words + 24 * nv + 24 * nf + (48 * nf if uv else 0) + int(alpha_bytes) \
            + 20 * int(queue_items)
        return {"host": grid_units, "gpu": gpu}
    if device_kind != "cpu":
        return {"host": words + grid_units, "gpu": 0}
    nx = int(shape[0])
    if vertices is not None and faces is not None and origin is not None and pitch is not None \
            and nf:
        counts = np.empty(nf, np.int64)
        _cpu_items(np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(faces),
                   float(origin[0]), float(pitch[0]), nx, counts)
        items = int(counts.sum())
    else:
        items = nf * ((nx - 1) // CPU_ROWS_PER_ITEM + 1)
    return {"host": words + grid_units + 16 * (nf + 1) + CPU_ITEM_BYTES * items, "gpu": 0}


def check_voxelization_memory(shape: Shape, device_kind: str = "cpu", *, gpu_free: int | None = None,
                              **counts: Any) -> dict[str, int]:
    """Refuse, before anything is allocated, a voxelization whose peak
    (:func:`voxelization_bytes`) exceeds what this process may still
    allocate (:func:`check_fits`: the available memory, the cgroup limits,
    ``RLIMIT_AS``) or, for ``cuda``, the GPU's free memory ``gpu_free``.
    The MemoryError says how much is needed and what to do instead."""
    need = voxelization_bytes(shape, device_kind, **counts)
    nx, ny, nz = shape
    words = words_nbytes(shape)
    scratch = human_bytes(need["host"] - words) if device_kind == "cpu" else "the rest"
    check_fits(need["host"], f"voxelizing a {nx}x{ny}x{nz} grid needs",
               f" of memory ({human_bytes(words)} of words and {scratch} of scratch)",
               "; lower the resolution or use hivox.voxelize_tiled")
    if device_kind == "cuda" and gpu_free is not None and need["gpu"] > gpu_free:
        raise MemoryError(
            f"voxelizing a {nx}x{ny}x{nz} grid on the GPU needs {human_bytes(need['gpu'])} of "
            f"GPU memory ({human_bytes(words_nbytes(shape))} of words), but only "
            f"{human_bytes(gpu_free)} is free; lower the resolution or use hivox.voxelize_tiled")
    return need


# ------------------------------------------------- finite check and bounds (fast)

@pjit
def _bounds_rows(points, lo, hi, bad):
    """Per-chunk min/max and first non-finite row of an (N, 3) array."""
    n = points.shape[0]
    chunks = lo.shape[0]
    step = (n + chunks - 1) // chunks
    for c in prange(chunks):
        l0 = l1 = l2 = np.inf
        h0 = h1 = h2 = -np.inf
        first = -1
        for p in range(c * step, min((c + 1) * step, n)):
            x, y, z = points[p, 0], points[p, 1], points[p, 2]
            if first < 0 and not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                first = p
            l0 = min(l0, x)
            l1 = min(l1, y)
            l2 = min(l2, z)
            h0 = max(h0, x)
            h1 = max(h1, y)
            h2 = max(h2, z)
        lo[c, 0], lo[c, 1], lo[c, 2] = l0, l1, l2
        hi[c, 0], hi[c, 1], hi[c, 2] = h0, h1, h2
        bad[c] = first


def bounds_and_first_bad(points: NDArray[np.float64]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """(lo, hi, first non-finite row or -1) of an (N, 3) float64 array, in
    one parallel pass."""
    chunks = max(1, min(64, points.shape[0] // 4096))
    lo = np.empty((chunks, 3))
    hi = np.empty((chunks, 3))
    bad = np.empty(chunks, np.int64)
    _bounds_rows(points, lo, hi, bad)
    firsts = bad[bad >= 0]
    return lo.min(axis=0), hi.max(axis=0), int(firsts.min()) if firsts.size else -1


@jit
def first_bits_past(words, past):
    """``(i, j)`` of the first column whose last word has a bit of ``past``
    set (bits past nz), ``(-1, -1)`` when none: one pass, no allocation."""
    last = words.shape[2] - 1
    for i in range(words.shape[0]):
        for j in range(words.shape[1]):
            if words[i, j, last] & past:
                return i, j
    return -1, -1


# ------------------------------------------------------------ level storage

def levels_size(shapes: list[Shape]) -> int:
    """Words of arrays of ``shapes`` stored back to back (see level_views)."""
    return sum(int(np.prod(s)) for s in shapes)


def level_views(flat: Any, shapes: list[Shape]) -> list[Any]:
    """Views of the 1-D word array ``flat`` as arrays of ``shapes``, back to
    back from its start (the storage of a hierarchy's levels)."""
    views, lo = [], 0
    for s in shapes:
        n = int(np.prod(s))
        views.append(flat[lo:lo + n].reshape(tuple(int(x) for x in s)))
        lo += n
    return views


def levels_shapes(shape: Shape) -> list[tuple[int, int, int]]:
    """Shapes of the xy-mip pyramid's levels 0..K (see :mod:`hivox.hierarchy`)."""
    nx, ny, nz = shape
    out = [(nx, ny, nz)]
    while out[-1][0] > 1 or out[-1][1] > 1:
        x, y, _ = out[-1]
        out.append((-(-x // 2), -(-y // 2), nz))
    return out


def octree_shapes(shape: Shape) -> list[Shape]:
    """Shapes of the octree's levels 0.. until 1 x 1 x 1."""
    out = [tuple(shape)]
    while max(out[-1]) > 1:
        out.append(tuple(-(-s // 2) for s in out[-1]))
    return out
