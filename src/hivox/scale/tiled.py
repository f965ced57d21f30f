"""Grids larger than memory: voxelized tile by tile into a chunked Zarr store,
and read back lazily.

``voxelize_tiled`` splits the grid into tiles of ``tile = (tx, ty, tz)``
voxels (the paper's tiling of depth ranges, generalized to 3D), bins the
triangles to the tiles they may touch (vectorized, closed bounding boxes
padded by ``BIN_PAD`` voxel, so a triangle on a tile face belongs to both
tiles), voxelizes each tile into its own words and writes them to one Zarr
array chunked by tile.  Tiles left empty are never written: the store is
sparse, with fill value 0.  With a Dask ``client`` the tiles run as tasks on
the cluster (each task writes its own chunks).

Bit-identical to :func:`hivox.voxelize`
---------------------------------------
The grid is placed once, by :func:`hivox.voxelize.place` (the same
``resolution`` / ``pitch`` / ``bounds`` give the same shape, origin and
pitch), and the vertices are converted to the WHOLE grid's units once, with
the same routine :func:`hivox.voxelize` uses.  A tile is a window of that
grid: the kernel below runs the per-row steps of :mod:`hivox._kernels.raster`
in absolute grid units (voxel centres ``i + 0.5`` of the whole grid, the
whole grid's closed max face) and keeps the voxels inside the window.  So
every decision is the one the in-memory voxelizer makes, and the tiles
together hold exactly its words.  ``tz`` must be a multiple of 32 (a tile
holds whole words) unless one tile spans all of z.

Store layout (a Zarr v3 group, format version 2)
------------------------------------------------
``attrs["hivox"]``
    ``format`` ("hivox-tiled"), ``version``, ``generation`` (the group that
    holds the grid), ``shape``, ``origin``, ``pitch``, ``tile``, ``tiles``
    (tile counts per axis), ``method``, ``voxels``, ``nonempty_tiles``,
    ``pyramids`` (whether per-tile pyramids are stored), ``complete``,
    ``writer`` (pid, host, start time of the process that wrote it) and
    ``finished``.  On a first write, until it is complete: ``complete``
    false and the ``writer``.
``<generation>/words``
    ``(nx, ny, ceil(nz/32))`` uint32, chunks ``(tx, ty, tz/32)``: the grid's
    words (the convention of :mod:`hivox.grid`).
``<generation>/pyramids``
    ``(tiles..., P)`` uint32, one chunk per tile: the tile's own
    :class:`hivox.Hierarchy` (xy-mip ``levels`` 1.. then ``octree`` 1.., each
    level's words in C order, packed one after the other as the traversal
    packs them: ``pack_pyramid``), so a tile's whole pyramid is one read.
    Traversals use it instead of rebuilding it.
``<generation>/tiles/words``, ``tiles/levels/<k>``, ``tiles/octree/<k>``, ``tiles/voxels``
    The top pyramid: a :class:`hivox.BitGrid` over the tiles (bit set =
    tile non-empty; pitch = tile size * pitch), its hierarchy, and the voxel
    count of every tile.  Queries skip empty tiles without reading them.

Every chunk is Zstandard-compressed and carries a CRC-32C.  A voxelization
writes a new generation and publishes it with one write of the root's
attributes; one writer at a time holds the lock file ``<store>.lock``
(:mod:`hivox.scale.store` states the rules).  Version 1 stores (the arrays
at the root, no generation) are still read.

``hivox.open(path)`` returns a :class:`TiledGrid` whose ``contains``,
``occluded`` and ``first_hit`` read only the tiles the points and rays need
(``TiledGrid.reads`` counts tile reads), after checking the store's metadata
against its arrays.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import prange

from .. import _devices
from .._inputs import (METHODS, WORD_BITS, alpha_inputs, as_faces, as_points, check_method,
                       check_placement, check_shape, levels_shapes, octree_shapes, place,
                       words_nbytes, words_shape)
from .._jit import jit, pjit
from .._kernels.traverse import box_entry
from .._optional import require
from ..grid import BitGrid
from ..io import FormatError
from ..io.mesh import load_mesh
from .._typing import (ArrayLike, Device, Mesh, Method, NDArray, Resolution, Shape, ShapeLike,
                       Words)

if TYPE_CHECKING:
    from ..hierarchy import Hierarchy
from .store import (StoreBusyError, StoreChangedError, WriterLock, check_array, check_meta,
                    describe, new_generation, present_chunks, writer_state)

FORMAT = "hivox-tiled"
VERSION = 2         # 2: generations, checksummed chunks; 1 (arrays at the root) is read too
BIN_PAD = 1.0        # voxels: bins are padded so rounding can never drop a triangle
QUERY_PAD = 1e-7     # tiles: rays are tested against tiles padded by this
DEFAULT_TILE = (256, 256, 256)


def require_zarr(what="tiled grids"):
    zarr = require("zarr", what)
    if int(zarr.__version__.split(".")[0]) < 3:
        raise ImportError(f"{what} need zarr 3 or newer, found {zarr.__version__}: "
                          "pip install 'zarr>=3'")
    return zarr


def voxelize_window(verts: NDArray[np.float64], faces: NDArray[np.int64], shape: Shape,
                    start: Sequence[int], size: Sequence[int], method: int,
                    uv: NDArray[np.float64] | None = None, alpha: NDArray[np.float32] | None = None,
                    threshold: float = 0.5, device: Device = "cpu") -> Words:
    """Words (size[0], size[1], ceil(size[2]/32)) of the window of a
    ``shape`` grid starting at voxel ``start`` (start[2] a multiple of 32),
    from triangles with vertices in the whole grid's units, on ``device``:
    the backend's one triangle driver, which takes the whole grid as the
    window (0, 0, 0), so a tiled grid holds exactly the untiled voxels."""
    words = np.zeros(words_shape(tuple(size)), np.uint32)
    if faces.shape[0]:
        _devices.backend(device).require("tiles", "tiled voxelization").voxelize_window(
            verts, faces, words, shape, start, method, uv, alpha, threshold)
    return words


# ================================================================== tiling

def as_tile(tile: ShapeLike, shape: Shape) -> Shape:
    """The tile shape for a grid of ``shape``: each axis clamped to the grid;
    z a multiple of 32 unless one tile spans all of z."""
    t = np.asarray(tile)
    if t.dtype == object or not np.issubdtype(t.dtype, np.integer):
        raise TypeError(f"`tile` must be a positive integer or 3 positive integers, got {tile!r}")
    if t.ndim == 0:
        t = np.full(3, int(t))
    if t.shape != (3,) or np.any(t < 1):
        raise ValueError(f"`tile` must be a positive integer or 3 positive integers, got {tile!r}")
    t = tuple(min(int(a), int(n)) for a, n in zip(t, shape))
    if t[2] < shape[2] and t[2] % WORD_BITS:
        raise ValueError(f"`tile` z size must be a multiple of 32 (a tile holds whole words of "
                         f"32 z voxels) or cover the grid's nz={shape[2]}, got {t[2]}")
    check_shape(t, "tile")
    return t


def tiles_shape(shape: Shape, tile: Shape) -> Shape:
    return tuple(-(-int(n) // int(t)) for n, t in zip(shape, tile))


def tile_window(index: Sequence[int], shape: Shape, tile: Shape
                ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(start, size) in voxels of tile ``index`` (3 ints)."""
    start = tuple(int(a) * int(t) for a, t in zip(index, tile))
    size = tuple(min(int(t), int(n) - s) for t, n, s in zip(tile, shape, start))
    return start, size


@pjit
def _bin_ranges(verts, faces, shape, tile, nt, pad, t0, t1, counts):
    """Per face: the range of tiles its padded closed bounding box meets
    (t0..t1 per axis) and how many tiles that is (0: outside the grid)."""
    for f in prange(faces.shape[0]):
        n = 1
        for a in range(3):
            x0 = verts[faces[f, 0], a]
            x1 = verts[faces[f, 1], a]
            x2 = verts[faces[f, 2], a]
            lo = min(x0, min(x1, x2)) - pad
            hi = max(x0, max(x1, x2)) + pad
            if hi < 0.0 or lo > shape[a]:
                n = 0
            a0 = min(max(int(np.floor(lo / tile[a])), 0), nt[a] - 1)
            a1 = min(max(int(np.floor(hi / tile[a])), 0), nt[a] - 1)
            t0[f, a] = a0
            t1[f, a] = a1
            n *= a1 - a0 + 1
        counts[f] = n


@pjit
def _bin_fill(t0, t1, nt, offsets, pair_tile, pair_face):
    for f in prange(t0.shape[0]):
        p = offsets[f]
        if offsets[f + 1] == p:
            continue
        for a in range(t0[f, 0], t1[f, 0] + 1):
            for b in range(t0[f, 1], t1[f, 1] + 1):
                for c in range(t0[f, 2], t1[f, 2] + 1):
                    pair_tile[p] = (a * nt[1] + b) * nt[2] + c
                    pair_face[p] = f
                    p += 1


def bin_triangles(verts: NDArray[np.float64], faces: NDArray[np.int64], shape: Shape, tile: Shape,
                  pad: float = BIN_PAD
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Which tiles each triangle may touch: its closed bounding box (grid
    units), padded by ``pad`` voxel, against the closed tile boxes.

    Returns ``(tiles, starts, face_ids)``: the linear indices (C order over
    the tile grid) of the tiles that received triangles, increasing, and
    the faces of tile ``tiles[n]`` as ``face_ids[starts[n]:starts[n+1]]``
    (in increasing face order).  Triangles entirely outside the grid are
    dropped.
    """
    nt = np.asarray(tiles_shape(shape, tile), np.int64)
    F = faces.shape[0]
    t0 = np.empty((F, 3), np.int64)
    t1 = np.empty((F, 3), np.int64)
    counts = np.empty(F, np.int64)
    if F:
        _bin_ranges(verts, faces, np.asarray(shape, np.float64), np.asarray(tile, np.float64),
                    nt, float(pad), t0, t1, counts)
    offsets = np.zeros(F + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    pt = np.empty(offsets[-1], np.int64)
    pf = np.empty(offsets[-1], np.int64)
    if F:
        _bin_fill(t0, t1, nt, offsets, pt, pf)
    order = np.argsort(pt, kind="stable")               # faces stay in increasing order
    pt, pf = pt[order], pf[order]
    tiles, first = np.unique(pt, return_index=True)
    starts = np.append(first, pt.shape[0]).astype(np.int64)
    return tiles.astype(np.int64), starts, pf


# ----------------------------------------------------------- pyramids layout

def pyramid_shapes(size):
    """Shapes of levels 1.. of the two pyramids of a tile of ``size`` voxels
    (the xy-mip ``levels`` first, then the ``octree``), as stored."""
    return levels_shapes(size)[1:], octree_shapes(size)[1:]


def pyramid_words(size):
    """Words of a tile's packed pyramid: its levels 1.. then octree 1..,
    each level's words in C order, one after the other."""
    levels, octree = pyramid_shapes(size)
    return sum(int(np.prod(words_shape(s))) for s in levels + octree)


def pack_pyramid(h):
    """A tile hierarchy's levels 1.. and octree 1.. as one flat word array."""
    parts = [np.ascontiguousarray(g.words).ravel() for g in h.levels[1:] + h.octree[1:]]
    return np.concatenate(parts) if parts else np.zeros(0, np.uint32)


def unpack_pyramid(flat, grid):
    """The :class:`hivox.Hierarchy` of tile ``grid`` from its packed pyramid."""
    from ..hierarchy import Hierarchy
    levels_s, octree_s = pyramid_shapes(grid.shape)
    levels, octree = [grid], [grid]
    off = 0
    for shapes, out, scale in ((levels_s, levels, (1, 1, 0)), (octree_s, octree, (1, 1, 1))):
        for k, s in enumerate(shapes, start=1):
            ws = words_shape(s)
            n = int(np.prod(ws))
            w = np.ascontiguousarray(flat[off:off + n]).reshape(ws)
            off += n
            p = grid.pitch * np.array([2.0 ** (k * f) for f in scale])
            out.append(BitGrid(w, s, grid.origin, p))
    return Hierarchy(grid, levels, octree)


# ================================================================ the task

def tile_task(store: Any, index: Sequence[int], verts: NDArray[np.float64],
              faces: NDArray[np.int64], shape: Shape, tile: Shape, method: int,
              uv: NDArray[np.float64] | None = None, alpha: NDArray[np.float32] | None = None,
              threshold: float = 0.5, pyramids: bool = True, device: Device = "cpu",
              run: str = "") -> tuple[tuple[int, ...], int]:
    """Voxelize tile ``index`` (3 ints) from ``faces`` (the ones binned to
    it; ``verts`` in the whole grid's units) and write its chunks into the
    generation ``run`` of the Zarr group ``store`` (its ``<run>/words`` and
    ``<run>/pyramids`` arrays); nothing is written for an empty tile.
    Returns ``(index, voxels)``.  A plain function of picklable arguments:
    a Dask task."""
    from .batch import limit_threads
    limit_threads()
    start, size = tile_window(index, shape, tile)
    words = voxelize_window(verts, faces, shape, start, size, method, uv, alpha, threshold, device)
    voxels = _devices.backend("cpu").count(words)
    if voxels == 0:
        return tuple(index), 0
    arrays = _arrays(store, run)
    w0 = start[2] // WORD_BITS
    arrays["words"][start[0]:start[0] + size[0], start[1]:start[1] + size[1],
                    w0:w0 + words.shape[2]] = words
    if pyramids:
        from ..hierarchy import Hierarchy
        flat = pack_pyramid(Hierarchy.build(BitGrid(words, size)))
        if flat.size:
            arrays["pyramids"][index[0], index[1], index[2], :flat.size] = flat
    return tuple(index), int(voxels)


_ARRAYS: OrderedDict[Any, Any] = OrderedDict()


def _arrays(store, run):
    """The ``words`` and ``pyramids`` arrays of generation ``run`` of the
    store, opened once per generation and process (a Dask worker runs many
    tiles of one store)."""
    zarr = require_zarr()
    group = store if isinstance(store, zarr.Group) else None
    key = (run, str(group.store_path) if group is not None else os.fspath(store)
           if isinstance(store, (str, os.PathLike)) else id(store))
    got = _ARRAYS.get(key)
    if got is None:
        if group is None:
            group = zarr.open_group(store=store, mode="r+")
        base = group[run] if run else group
        got = {name: base[name] for name in ("words", "pyramids") if name in base}
        _ARRAYS[key] = got
        while len(_ARRAYS) > 8:
            _ARRAYS.popitem(last=False)
    return got


# ============================================================ voxelize_tiled

def _codecs():
    """Every chunk: Zstandard, then a CRC-32C of the compressed bytes (a
    damaged chunk fails its checksum instead of decoding to garbage)."""
    zarr = require_zarr()
    return dict(compressors=(zarr.codecs.ZstdCodec(level=0), zarr.codecs.Crc32cCodec()))


def _where(store):
    """How messages name ``store``."""
    if isinstance(store, (str, os.PathLike)):
        return repr(os.fspath(store))
    zarr = require_zarr()
    if isinstance(store, zarr.Group):
        return repr(str(store.store_path))
    return f"<{type(store).__name__}>"


def _open_for_writing(store, overwrite, where):
    """The root group to write a new generation into: created when missing;
    an existing store with anything in it needs ``overwrite=True`` (and is
    left untouched until the new generation is published)."""
    zarr = require_zarr()
    if isinstance(store, zarr.Group):
        root = store
    else:
        if isinstance(store, (str, os.PathLike)):
            path = os.fspath(store)
            if os.path.isfile(path):
                raise FileExistsError(f"`store` {where} is a file, not a Zarr folder; hivox does "
                                      "not replace it")
            if (os.path.isdir(path) and os.listdir(path)
                    and not os.path.exists(os.path.join(path, "zarr.json"))):
                raise FileExistsError(f"`store` {where} is a folder that is not a Zarr group; "
                                      "hivox does not replace it (give a new or empty folder)")
            store = path
        try:
            root = zarr.open_group(store=store, mode="a")
        except (zarr.errors.ContainsArrayError, zarr.errors.NodeTypeValidationError) as exc:
            raise FileExistsError(f"`store` {where} holds a Zarr array, not a group; hivox does "
                                  f"not replace it ({exc})") from None
    used = bool(list(root.keys())) or "hivox" in root.attrs
    if used and not overwrite:
        raise FileExistsError(f"`store` {where} already holds data; pass overwrite=True to "
                              "replace it")
    return root


def _published(root):
    """The metadata of the complete grid ``root`` holds now, or None."""
    meta = root.attrs.get("hivox")
    if isinstance(meta, dict) and meta.get("format") == FORMAT and meta.get("complete") is True:
        return dict(meta)
    return None


def _create_generation(root, generation, shape, tile, pyramids):
    gen = root.create_group(generation)
    tw = -(-tile[2] // WORD_BITS)
    nt = tiles_shape(shape, tile)
    kw = dict(dtype="uint32", fill_value=0, **_codecs())
    gen.create_array("words", shape=words_shape(shape), chunks=(tile[0], tile[1], tw), **kw)
    if pyramids:
        n = max(1, pyramid_words(tile))
        gen.create_array("pyramids", shape=tuple(nt) + (n,), chunks=(1, 1, 1, n), **kw)
    return gen


def _write_top(gen, tile_voxels, origin, pitch, tile):
    """The top pyramid over the tiles and the per-tile voxel counts."""
    from ..hierarchy import Hierarchy
    occ = BitGrid.from_dense(tile_voxels > 0, origin, pitch * np.asarray(tile, np.float64))
    h = Hierarchy.build(occ)
    kw = _codecs()
    gen.create_array("tiles/voxels", data=tile_voxels.astype(np.int64), **kw)
    gen.create_array("tiles/words", data=occ.words, **kw)
    for k, g in enumerate(h.levels[1:], start=1):
        gen.create_array(f"tiles/levels/{k}", data=g.words, **kw)
    for k, g in enumerate(h.octree[1:], start=1):
        gen.create_array(f"tiles/octree/{k}", data=g.words, **kw)


def _drop_old(root, generation, previous, exclusive):
    """After publishing ``generation``: delete what the store held before.
    Under the file lock (``exclusive``) nobody else writes, so every other
    member goes (the previous grid, generations of killed writers, what an
    overwritten store held); otherwise only the previous grid's arrays."""
    if exclusive:
        doomed = [k for k in root.keys() if k != generation]
    elif previous is None:
        doomed = []
    elif previous.get("version", 1) >= 2:
        doomed = [previous.get("generation")] if previous.get("generation") != generation else []
    else:
        doomed = ["words", "pyramids", "tiles"]
    for key in doomed:
        with contextlib.suppress(KeyError, FileNotFoundError):
            del root[key]


def voxelize_tiled(mesh_or_vertices: Mesh, faces: ArrayLike | None = None, *, store: Any,
                   resolution: Resolution | None = None, pitch: ArrayLike | None = None,
                   bounds: ArrayLike | None = None, tile: ShapeLike = DEFAULT_TILE,
                   method: Method = "conservative", device: Device = "cpu", client: Any = None,
                   uv: ArrayLike | None = None, texture: ArrayLike | None = None,
                   alpha_threshold: float = 0.5, pyramids: bool = True, overwrite: bool = False,
                   progress: bool = False, wait: float = 0.0) -> TiledGrid:
    """Voxelize a mesh tile by tile into a Zarr store: for grids larger than
    memory, bit-identical to :func:`hivox.voxelize` with the same arguments.

    Parameters
    ----------
    mesh_or_vertices, faces, resolution, pitch, bounds, method, uv, texture, alpha_threshold
        As in :func:`hivox.voxelize` (the grid's words never need to fit in
        memory: only one tile per worker at a time does).
    store : path, zarr store or zarr.Group
        Where the grid goes (a path makes a local Zarr v3 store; with a Dask
        ``client`` the workers must reach it, e.g. a shared folder).
    tile : int or (3,) ints
        Tile shape in voxels (default 256^3); z a multiple of 32 unless it
        covers the grid's nz.  A tile's words (tx*ty*tz/8 bytes) and pyramid
        are what a worker holds at once.
    device : {"cpu", "cuda", "cuda:N"}
        Where tiles are voxelized (the words come back to the host to be
        written).  With a ``client`` and a CUDA device every tile task asks
        for the resource ``GPU=1`` and runs on its worker's own card (see
        :func:`hivox.batch.local_gpu_cluster`).
    client : dask.distributed.Client, optional
        Run the tiles as tasks on this cluster (the triangles are broadcast
        once; each task writes its own chunks).
    pyramids : bool
        Store per-tile pyramids beside the words (default).
    overwrite : bool
        Replace what ``store`` holds (otherwise a non-empty store is an
        error).  The old grid stays readable until the new one is complete,
        and is then replaced in one step (:mod:`hivox.scale.store`).
    progress : bool
        A progress bar over tiles (tqdm, when installed).
    wait : float
        Seconds to wait while another process writes ``store`` (default 0:
        :class:`hivox.scale.store.StoreBusyError` at once).

    Returns
    -------
    TiledGrid
        The grid, opened lazily on ``store``.
    """
    require_zarr()
    code = check_method(method)
    backend = _devices.backend(device).require("tiles", "tiled voxelization")
    device = backend.name         # a missing numba-cuda or GPU is a clear error here
    vertices, faces = load_mesh(mesh_or_vertices, faces)
    vertices = as_points(vertices, "vertices")
    faces = as_faces(faces, vertices.shape[0])
    uv_c, alpha = alpha_inputs(uv, texture, faces, vertices.shape[0], alpha_threshold, method)
    check_placement(resolution, pitch)
    shape, origin, pitch_v = place(vertices, resolution=resolution, pitch=pitch, bounds=bounds,
                                   check_memory=False)
    tile = as_tile(tile, shape)
    if not isinstance(wait, (int, float)) or isinstance(wait, bool) or not wait >= 0:
        raise ValueError(f"`wait` must be a number of seconds >= 0, got {wait!r}")
    # the whole grid's units, by the conversion hivox.voxelize uses
    verts = backend.to_grid_units(vertices, origin, pitch_v) if vertices.shape[0] else vertices
    threshold = float(alpha_threshold)

    if client is not None:
        from .batch import _check_resources, task_resources
        _check_resources(client, task_resources(device))

    tiles, starts, face_ids = bin_triangles(verts, faces, shape, tile)
    nt = tiles_shape(shape, tile)
    where = _where(store)
    generation = new_generation()
    with WriterLock(store, where, wait=float(wait), generation=generation) as lock:
        root = _open_for_writing(store, overwrite, where)
        previous = _published(root)
        if previous is None:         # a first write: open() says who is writing it
            root.attrs.put({"hivox": dict(format=FORMAT, version=VERSION, complete=False,
                                          generation=generation, writer=lock.holder)})
        gen = _create_generation(root, generation, shape, tile, pyramids)
        tile_voxels = np.zeros(nt, np.int64)
        jobs = [(tuple(int(v) for v in np.unravel_index(t, nt)), starts[n], starts[n + 1])
                for n, t in enumerate(tiles)]
        bar = _progress(progress, len(jobs))
        try:
            if client is None:
                for index, s, e in jobs:
                    sub = faces[face_ids[s:e]]
                    _, v = tile_task(root, index, verts, sub, shape, tile, code,
                                     None if uv_c is None else uv_c[face_ids[s:e]], alpha,
                                     threshold, pyramids, device, generation)
                    tile_voxels[index] = v
                    if bar is not None:
                        bar.update(1)
            else:
                _run_tiles_on(client, root, jobs, verts, faces, face_ids, uv_c, alpha, threshold,
                              shape, tile, code, pyramids, device, generation, tile_voxels, bar)
        finally:
            if bar is not None:
                bar.close()
        _write_top(gen, tile_voxels, origin, pitch_v, tile)
        meta = dict(format=FORMAT, version=VERSION, generation=generation, shape=list(shape),
                    origin=origin.tolist(), pitch=pitch_v.tolist(), tile=list(tile), tiles=list(nt),
                    method=method, pyramids=bool(pyramids), voxels=int(tile_voxels.sum()),
                    nonempty_tiles=int(np.count_nonzero(tile_voxels)), complete=True,
                    writer=lock.holder,
                    finished=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()))
        root.attrs.put({"hivox": meta})          # the one step that publishes the new grid
        _drop_old(root, generation, previous, exclusive=bool(lock.path))
    return TiledGrid(root)


def _progress(progress, total):
    if not progress:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    import sys
    return tqdm(total=total, unit="tile", desc="tiles", file=sys.stderr, dynamic_ncols=True)


def _run_tiles_on(client, root, jobs, verts, faces, face_ids, uv_c, alpha, threshold, shape, tile,
                  code, pyramids, device, run, tile_voxels, bar):
    from distributed import as_completed
    from .batch import task_resources
    import uuid
    resources = task_resources(device)
    verts_f = client.scatter(verts, broadcast=True)
    alpha_f = None if alpha is None else client.scatter(alpha, broadcast=True)
    token = uuid.uuid4().hex[:8]
    futures = []
    for index, s, e in jobs:
        sel = face_ids[s:e]
        futures.append(client.submit(
            tile_task, root, index, verts_f, faces[sel], shape, tile, code,
            None if uv_c is None else uv_c[sel], alpha_f, threshold, pyramids, device, run,
            key=f"hivox-tile-{token}-{index[0]}-{index[1]}-{index[2]}", resources=resources,
            pure=False))
    for fut in as_completed(futures):
        index, v = fut.result()
        tile_voxels[index] = v
        if bar is not None:
            bar.update(1)


# ================================================================ reading

class TiledGrid:
    """A tiled grid in a Zarr store, read lazily, tile by tile.

    Attributes
    ----------
    shape, origin, pitch : the grid's placement (:mod:`hivox.grid`)
    tile : (3,) ints, the tile shape; ``tiles`` : tile counts per axis
    tile_voxels : (tiles) int64, set voxels per tile (0: empty, never read)
    occupancy : BitGrid over the tiles (the top pyramid's level 0)
    reads : int, tile reads so far (a tile's words, or its stored pyramid)
    generation : str, the generation of the store this reader reads

    ``cache_tiles`` tiles are kept in memory (least recently used dropped).
    The store is checked when it is opened (every metadata field against
    the arrays, the chunks present against the per-tile counts) and every
    tile when it is read (its checksum, its voxel count, its pyramid): see
    :mod:`hivox.scale.store`.  A reader keeps reading the generation it
    opened; once an overwrite has replaced it, a tile read raises
    :class:`hivox.scale.store.StoreChangedError`.
    """

    def __init__(self, group: Any, *, cache_tiles: int = 64, where: str | None = None) -> None:
        zarr = require_zarr()
        if not isinstance(group, zarr.Group):
            raise TypeError(f"expected a zarr.Group, got {type(group).__name__}")
        where = self.where = where or _where(group)
        meta = _complete_meta(group, where)
        m = check_meta(meta, where, format_name=FORMAT, version=VERSION, methods=tuple(METHODS))
        self.group = group
        self.meta = meta
        self.generation = m["generation"]
        try:
            self._open(m)
        except Exception as exc:  # noqa: BLE001 - an overwrite while opening, or damage
            changed = self._changed()
            if changed is not None:
                raise changed from exc
            raise
        self.cache_tiles = int(cache_tiles)
        self._cache: OrderedDict[tuple[int, ...], Hierarchy] = OrderedDict()
        self.reads = 0

    def _open(self, m):
        """The arrays of the generation opened, checked against ``m``."""
        group, where = self.group, self.where
        self.shape, self.tile, self.tiles = m["shape"], m["tile"], m["tiles"]
        self.origin, self.pitch = m["origin"], m["pitch"]
        self.method = m["method"]
        self.has_pyramids = m["pyramids"]
        if self.generation:
            try:
                base = group[self.generation]
            except KeyError:
                raise FormatError(f"{where}: `generation` names {self.generation!r}, which the "
                                  "store does not hold") from None
        else:
            base = group                      # format version 1: the arrays at the root
        tw = -(-self.tile[2] // WORD_BITS)
        self._words = check_array(base, "words", where, "shape", shape=words_shape(self.shape),
                                  dtype=np.uint32, chunks=(self.tile[0], self.tile[1], tw),
                                  chunks_field="tile")
        self._pyramids = None
        if self.has_pyramids:
            n = max(1, pyramid_words(self.tile))
            self._pyramids = check_array(base, "pyramids", where, "tiles",
                                         shape=tuple(self.tiles) + (n,), dtype=np.uint32,
                                         chunks=(1, 1, 1, n), chunks_field="tile")
        self.tile_voxels = self._check_counts(base, m)
        self._check_chunks()
        self.occupancy = BitGrid.from_dense(self.tile_voxels > 0, self.origin,
                                            self.pitch * np.asarray(self.tile, np.float64))
        self._check_top(base)
        self._top = self._load_top()

    # ---------------------------------------------------------------- checks
    def _check_counts(self, base, m):
        """The per-tile voxel counts, checked against the metadata."""
        where = self.where
        a = check_array(base, "tiles/voxels", where, "tiles", shape=self.tiles, dtype=np.int64)
        counts = np.asarray(a[...], np.int64)
        sizes = np.ones(self.tiles, np.int64)
        for axis, (n, t) in enumerate(zip(self.shape, self.tile)):
            edge = np.full(self.tiles[axis], t, np.int64)
            edge[-1] = n - t * (self.tiles[axis] - 1)
            sizes = sizes * edge.reshape([-1 if k == axis else 1 for k in range(3)])
        if np.any(counts < 0) or np.any(counts > sizes):
            bad = tuple(int(i) for i in np.argwhere((counts < 0) | (counts > sizes))[0])
            raise FormatError(f"{where}: `tiles/voxels` says tile {bad} holds {counts[bad]} "
                              f"voxels, but it has room for {sizes[bad]}")
        if int(counts.sum()) != m["voxels"]:
            raise FormatError(f"{where}: `voxels` in the store's attributes is {m['voxels']}, but "
                              f"the per-tile counts (`tiles/voxels`) add up to {int(counts.sum())}")
        if int(np.count_nonzero(counts)) != m["nonempty_tiles"]:
            raise FormatError(f"{where}: `nonempty_tiles` in the store's attributes is "
                              f"{m['nonempty_tiles']}, but `tiles/voxels` has "
                              f"{int(np.count_nonzero(counts))} non-empty tiles")
        return counts

    def _check_chunks(self):
        """Exactly the non-empty tiles have chunks (words and pyramids)."""
        want = {tuple(int(i) for i in t) for t in np.argwhere(self.tile_voxels > 0)}
        arrays = [("words", self._words)]
        if self._pyramids is not None:
            arrays.append(("pyramids", self._pyramids))
        for name, array in arrays:
            have = {c[:3] for c in present_chunks(array)}
            missing = sorted(want - have)
            if missing:
                t = missing[0]
                raise FormatError(f"{self.where}: tile {t} holds {self.tile_voxels[t]} voxels "
                                  f"(`tiles/voxels`), but its `{name}` chunk is missing "
                                  f"({len(missing)} tile(s) missing)")
            extra = sorted(have - want)
            if extra:
                raise FormatError(f"{self.where}: tile {extra[0]} has a `{name}` chunk, but "
                                  f"`tiles/voxels` says it is empty ({len(extra)} such tile(s))")

    def _check_top(self, base):
        """The stored top pyramid is the one the per-tile counts give."""
        from ..hierarchy import Hierarchy
        h = Hierarchy.build(self.occupancy)
        stored = [("tiles/words", self.occupancy)]
        stored += [(f"tiles/levels/{k}", g) for k, g in enumerate(h.levels[1:], start=1)]
        stored += [(f"tiles/octree/{k}", g) for k, g in enumerate(h.octree[1:], start=1)]
        for name, g in stored:
            a = check_array(base, name, self.where, "tiles", shape=g.words.shape, dtype=np.uint32)
            if not np.array_equal(np.asarray(a[...], np.uint32), g.words):
                raise FormatError(f"{self.where}: the stored top pyramid `{name}` does not match "
                                  "the per-tile counts (`tiles/voxels`)")
        self._octree = h.octree

    def _changed(self):
        """StoreChangedError when the store no longer publishes the
        generation this reader opened (None otherwise)."""
        if not self.generation:
            return None
        zarr = require_zarr()
        try:
            now = zarr.open_group(store=self.group.store, path=self.group.store_path.path,
                                  mode="r").attrs.get("hivox")
        except Exception:  # noqa: BLE001 - the store itself is gone: it changed
            now = None
        if isinstance(now, dict) and now.get("generation") == self.generation:
            return None
        by = ""
        if isinstance(now, dict):
            by = f" (it now holds generation {now.get('generation')!r}"
            if isinstance(now.get("writer"), dict):
                by += f", written by {describe(now['writer'])}"
            by += ")"
        return StoreChangedError(
            f"{self.where} changed since it was opened: the generation {self.generation!r} this "
            f"reader reads was replaced{by}; open the store again")

    def _bad_tile(self, index, what, cause=None):
        """The error for tile ``index`` whose ``what`` is not what the store
        says: the store changed, or it is damaged."""
        changed = self._changed()
        if changed is not None:
            return changed
        detail = f" ({type(cause).__name__}: {cause})" if cause is not None else ""
        return FormatError(f"{self.where}: tile {tuple(index)}: {what}{detail}; the store is "
                           "damaged (voxelize it again with overwrite=True)")

    # ---------------------------------------------------------------- placement
    @property
    def bounds(self) -> NDArray[np.float64]:
        return np.stack([self.origin, self.origin + np.asarray(self.shape) * self.pitch])

    @property
    def nbytes(self) -> int:
        """Bytes of the whole grid's words (what loading it would take)."""
        return words_nbytes(self.shape)

    def count(self) -> int:
        return int(self.tile_voxels.sum())

    def nonempty_tiles(self) -> NDArray[np.int64]:
        """(K, 3) indices of the tiles holding set voxels."""
        return np.argwhere(self.tile_voxels > 0)

    def tile_window(self, index: Sequence[int]) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """(start, size) in voxels of tile ``index``."""
        return tile_window(index, self.shape, self.tile)

    # ---------------------------------------------------------------- tiles
    def _load_top(self):
        """The top pyramid over the tiles (its octree levels, checked against
        the stored ones) as dense occupancy arrays packed for the ray/tile
        search."""
        dense = [self.tile_voxels > 0] + [g.to_dense() for g in self._octree[1:]]
        meta = np.zeros((len(dense), 4), np.int64)
        off = 0
        for k, d in enumerate(dense):
            meta[k] = off, d.shape[0], d.shape[1], d.shape[2]
            off += d.size
        flat = np.concatenate([d.ravel() for d in dense]).astype(np.uint8)
        return flat, meta

    def tile_words(self, index: Sequence[int]) -> Words:
        """Words of tile ``index`` (an empty tile is zeros, not read)."""
        index = tuple(int(i) for i in index)
        start, size = self.tile_window(index)
        if self.tile_voxels[index] == 0:
            return np.zeros(words_shape(size), np.uint32)
        w0 = start[2] // WORD_BITS
        self.reads += 1
        try:
            words = self._words[start[0]:start[0] + size[0], start[1]:start[1] + size[1],
                                w0:w0 + words_shape(size)[2]]
        except Exception as exc:  # noqa: BLE001 - a checksum or decoding failure: said below
            raise self._bad_tile(index, "its `words` chunk cannot be read", exc) from exc
        words = np.ascontiguousarray(words, np.uint32)
        # a missing chunk reads as zeros: the popcount must be the stored count
        got = _devices.backend("cpu").count(words)
        if got != self.tile_voxels[index]:
            raise self._bad_tile(index, f"its `words` hold {got} voxels, but `tiles/voxels` says "
                                        f"{int(self.tile_voxels[index])}")
        return words

    def tile_grid(self, index: Sequence[int]) -> BitGrid:
        """Tile ``index`` as an in-memory BitGrid placed where it lies."""
        return self._cached(tuple(int(i) for i in index)).grid

    def tile_hierarchy(self, index: Sequence[int]) -> Hierarchy:
        """Tile ``index``'s :class:`hivox.Hierarchy`, from the stored per-tile
        pyramid (built from its words when the store has none)."""
        return self._cached(tuple(int(i) for i in index))

    def _cached(self, index):
        h = self._cache.get(index)
        if h is not None:
            self._cache.move_to_end(index)
            return h
        h = self._read_tile(index)
        self._cache[index] = h
        while len(self._cache) > max(1, self.cache_tiles):
            self._cache.popitem(last=False)
        return h

    def _read_tile(self, index):
        from ..hierarchy import Hierarchy
        start, size = self.tile_window(index)
        origin = self.origin + np.asarray(start, np.float64) * self.pitch
        grid = BitGrid(self.tile_words(index), size, origin, self.pitch)
        if not self.has_pyramids or self.tile_voxels[index] == 0:
            return Hierarchy.build(grid)
        n = pyramid_words(size)
        try:
            flat = np.asarray(self._pyramids[index[0], index[1], index[2], :n], np.uint32)
        except Exception as exc:  # noqa: BLE001 - a checksum or decoding failure: said below
            raise self._bad_tile(index, "its `pyramids` chunk cannot be read", exc) from exc
        h = unpack_pyramid(flat, grid)
        # the pyramid's coarsest level must be the OR of the tile's columns
        # (a missing chunk reads as zeros)
        top = h.levels[-1].words if len(h.levels) > 1 else h.octree[-1].words
        want = (np.bitwise_or.reduce(grid.words.reshape(-1, grid.words.shape[2]), axis=0)
                if len(h.levels) > 1 else Hierarchy.build(grid).octree[-1].words)
        if not np.array_equal(top.reshape(-1), np.asarray(want).reshape(-1)):
            raise self._bad_tile(index, "its stored pyramid does not match its words")
        return h

    def to_grid(self) -> BitGrid:
        """The whole grid in memory (when it fits)."""
        words = np.zeros(words_shape(check_shape(self.shape)), np.uint32)
        for index in self.nonempty_tiles():
            start, size = self.tile_window(index)
            w0 = start[2] // WORD_BITS
            w = self.tile_words(index)
            words[start[0]:start[0] + size[0], start[1]:start[1] + size[1], w0:w0 + w.shape[2]] = w
        return BitGrid(words, self.shape, self.origin, self.pitch)

    # ---------------------------------------------------------------- queries
    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each world point (P, 3) lies in a set voxel (the rules of
        :meth:`hivox.BitGrid.contains`); reads only the tiles holding points."""
        pts = as_points(points, "points")
        idx = _devices.backend("cpu").voxel_indices((pts - self.origin) / self.pitch, self.shape)
        out = np.zeros(pts.shape[0], np.bool_)
        valid = np.all(idx >= 0, axis=1)
        sel = np.nonzero(valid)[0]
        if sel.size == 0:
            return out
        tid = idx[sel] // np.asarray(self.tile)
        lin = np.ravel_multi_index(tid.T, self.tiles)
        keep = self.tile_voxels.ravel()[lin] > 0
        sel, lin, tid = sel[keep], lin[keep], tid[keep]
        order = np.argsort(lin, kind="stable")
        sel, lin, tid = sel[order], lin[order], tid[order]
        bounds = np.flatnonzero(np.diff(lin)) + 1
        for group in np.split(np.arange(sel.size), bounds):
            if group.size == 0:
                continue
            index = tuple(tid[group[0]])
            words = self.tile_grid(index).words
            start, _ = self.tile_window(index)
            loc = idx[sel[group]] - np.asarray(start)
            w = words[loc[:, 0], loc[:, 1], loc[:, 2] >> 5]
            out[sel[group]] = ((w >> (loc[:, 2] & 31).astype(np.uint32)) & 1).astype(np.bool_)
        return out

    def _candidates(self, q0, qd, tmax):
        """(ray, tile linear index, entry t) of every (ray, non-empty tile)
        whose padded closed box the ray meets, sorted by ray then t."""
        flat, meta = self._top
        # tiles padded by QUERY_PAD, and by the rounding of positions along a
        # ray far from the grid (its tile search is then wide, never wrong)
        ray, tl, t = _ray_tiles(q0, qd, tmax, flat, meta, QUERY_PAD + self._rounding(q0))
        order = np.lexsort((t, ray))
        return ray[order], tl[order], t[order]

    def _walk(self, q0, qd, tmax, visit, stop):
        """Visit, front to back, the non-empty tiles each ray meets:
        ``visit(tile_index, rays)`` for rays grouped by tile, wave by wave
        (each active ray's next tile); ``stop(rays, next_t)`` says which rays
        need no further tile."""
        ray, tl, t = self._candidates(q0, qd, tmax)
        n = q0.shape[0]
        first = np.searchsorted(ray, np.arange(n), side="left")
        last = np.searchsorted(ray, np.arange(n), side="right")
        pos = first.copy()
        active = np.nonzero(pos < last)[0]
        while active.size:
            cur = tl[pos[active]]
            order = np.argsort(cur, kind="stable")
            active, cur = active[order], cur[order]
            cuts = np.flatnonzero(np.diff(cur)) + 1
            for group in np.split(np.arange(active.size), cuts):
                index = np.unravel_index(int(cur[group[0]]), self.tiles)
                visit(tuple(int(i) for i in index), active[group])
            pos[active] += 1
            active = active[pos[active] < last[active]]
            if active.size:
                active = active[~stop(active, t[pos[active]])]
        return None

    def _rays_in_tile_units(self, origins, vectors, t_max):
        """The rays in tile units for the tile search, each direction scaled
        by a power of two (exact) so its largest component is in [1, 2):
        ``(q0, qd, t_max, e, slack)`` with the search's parameter ``t * 2**-e``
        (``t_max`` scaled alike) and ``slack``, per ray, a bound on the
        rounding of a tile's entry parameter.  The tile queries themselves
        take the world rays as given (:func:`hivox.first_hit` scales them its
        own way); only the order tiles are read in, and when a ray stops,
        use these, so a tiny, huge or far ray reads the same tiles as any
        other and never stops before a nearer hit."""
        scale = self.pitch * np.asarray(self.tile, np.float64)
        with np.errstate(over="ignore", under="ignore"):
            q0 = (origins - self.origin) / scale
            # the direction in tile units, computed without overflow or underflow
            m = np.max(np.abs(vectors), axis=1)
            _, e0 = np.frexp(np.where(m > 0, m, 1.0))
            qd = np.ldexp(vectors, -e0[:, None]) / scale
            mq = np.max(np.abs(qd), axis=1)
            _, e1 = np.frexp(np.where(mq > 0, mq, 1.0))
            qd = np.ldexp(qd, 1 - e1[:, None])
            e = 1 - e1 - e0                          # qd = (vectors / scale) * 2**e
            tm = np.ldexp(np.asarray(t_max, np.float64), -e)
        return q0, qd, tm, e, self._rounding(q0)

    def _rounding(self, q0):
        """Per ray (tile units, direction scaled into [1, 2)): a bound on the
        rounding of a position or an entry parameter along it, which grows
        with the origin's distance from the grid."""
        return (np.max(np.abs(q0), axis=1) + float(max(self.tiles)) + 2.0) * 2.0 ** -48

    def _stop_before(self, best_t, e, slack):
        """``stop(rays, next_t)`` of :meth:`_walk`: a ray is done once its best
        hit comes before the next tile's entry, less the rounding slack."""
        def stop(rays, next_t):
            with np.errstate(over="ignore", under="ignore"):
                return np.ldexp(best_t[rays], -e[rays]) < next_t - slack[rays]
        return stop

    def occluded(self, origins: ArrayLike, ends: ArrayLike) -> NDArray[np.bool_]:
        """:func:`hivox.occluded` on the tiled grid: whether each closed
        segment meets a set voxel.  Tiles are read front to back along the
        segments, and a segment stops reading once it is occluded."""
        from ..trace import as_ray_pair
        from ..trace import occluded as trace_occluded
        o, e = as_ray_pair(origins, ends, "ends")
        out = np.zeros(o.shape[0], np.bool_)
        with np.errstate(over="ignore"):
            seg = e - o
        if not np.all(np.isfinite(seg)):       # ends far apart: halves, exactly representable
            seg = e * 0.5 - o * 0.5
            q0, qd, tm, _, _ = self._rays_in_tile_units(o, seg, np.full(o.shape[0], 2.0))
        else:
            q0, qd, tm, _, _ = self._rays_in_tile_units(o, seg, np.ones(o.shape[0]))

        def visit(index, rays):
            out[rays] |= trace_occluded(self.tile_hierarchy(index), o[rays], e[rays])

        self._walk(q0, qd, tm, visit, lambda rays, _t: out[rays])
        return out

    def first_hit(self, origins: ArrayLike, directions: ArrayLike, t_max: ArrayLike = np.inf
                  ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """:func:`hivox.first_hit` on the tiled grid: ``(t, voxel)`` of the
        first set voxel along each ray (voxel indices of the whole grid).
        Tiles are read in the order the rays enter them; a ray stops once it
        has a hit before the next tile's entry."""
        from ..trace import as_ray_pair, as_t_max
        from ..trace import first_hit as trace_first_hit
        o, d = as_ray_pair(origins, directions, "directions")
        tm = as_t_max(t_max, o.shape[0])
        best_t = np.full(o.shape[0], np.inf)
        best_v = np.full((o.shape[0], 3), -1, np.int64)
        q0, qd, tm_s, e, slack = self._rays_in_tile_units(o, d, tm)

        def visit(index, rays):
            t, v = trace_first_hit(self.tile_hierarchy(index), o[rays], d[rays], tm[rays])
            better = t < best_t[rays]
            r = rays[better]
            best_t[r] = t[better]
            start, _ = self.tile_window(index)
            best_v[r] = v[better] + np.asarray(start, np.int64)

        self._walk(q0, qd, tm_s, visit, self._stop_before(best_t, e, slack))
        return best_t, best_v

    def close(self) -> None:
        self._cache.clear()

    def __repr__(self):
        nx, ny, nz = self.shape
        done = int(np.count_nonzero(self.tile_voxels))
        return (f"TiledGrid(shape=({nx}, {ny}, {nz}), tile={self.tile}, "
                f"nonempty_tiles={done}/{self.tile_voxels.size}, origin={self.origin.tolist()}, "
                f"pitch={self.pitch.tolist()})")


# ------------------------------------------------------ ray / tile search

@jit
def _ray_tiles(q0, qd, tmax, flat, meta, pad):
    """Every (ray, tile, entry t) with the tile non-empty and its closed box,
    padded by ``pad[ray]`` tile, met by the ray (tile units): a descent of the
    top pyramid (octree over tile occupancy) from its 1x1x1 root, skipping
    empty nodes without looking below them."""
    n_levels = meta.shape[0]
    cap = max(16, 4 * q0.shape[0])
    out_r = np.empty(cap, np.int64)
    out_t = np.empty(cap, np.int64)
    out_p = np.empty(cap, np.float64)
    m = 0
    stack = np.empty((8 * n_levels + 8, 4), np.int64)
    nt0, nt1, nt2 = meta[0, 1], meta[0, 2], meta[0, 3]
    for r in range(q0.shape[0]):
        sp = 0
        stack[0, 0] = n_levels - 1
        stack[0, 1] = 0
        stack[0, 2] = 0
        stack[0, 3] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            k, I, J, K = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
            off, s1, s2 = meta[k, 0], meta[k, 2], meta[k, 3]
            if flat[off + (I * s1 + J) * s2 + K] == 0:
                continue
            size = 1 << k
            t = box_entry(q0[r, 0], q0[r, 1], q0[r, 2], qd[r, 0], qd[r, 1], qd[r, 2], tmax[r],
                             I * size - pad[r], J * size - pad[r], K * size - pad[r],
                             min((I + 1) * size, nt0) + pad[r], min((J + 1) * size, nt1) + pad[r],
                             min((K + 1) * size, nt2) + pad[r])
            if t < 0.0:
                continue
            if k == 0:
                if m == cap:
                    cap *= 2
                    nr = np.empty(cap, np.int64)
                    nt = np.empty(cap, np.int64)
                    npar = np.empty(cap, np.float64)
                    nr[:m] = out_r[:m]
                    nt[:m] = out_t[:m]
                    npar[:m] = out_p[:m]
                    out_r, out_t, out_p = nr, nt, npar
                out_r[m] = r
                out_t[m] = (I * s1 + J) * s2 + K
                out_p[m] = t
                m += 1
                continue
            c0, c1, c2 = meta[k - 1, 1], meta[k - 1, 2], meta[k - 1, 3]
            for ci in range(2 * I, min(2 * I + 2, c0)):
                for cj in range(2 * J, min(2 * J + 2, c1)):
                    for ck in range(2 * K, min(2 * K + 2, c2)):
                        stack[sp, 0] = k - 1
                        stack[sp, 1] = ci
                        stack[sp, 2] = cj
                        stack[sp, 3] = ck
                        sp += 1
    return out_r[:m].copy(), out_t[:m].copy(), out_p[:m].copy()


def _complete_meta(group, where):
    """``attrs["hivox"]`` of a complete store; for one that is not complete,
    a clear error saying whether it is being written (and by whom) or its
    voxelization was interrupted."""
    meta = group.attrs.get("hivox")
    h, state = writer_state(group)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        if state == "writing":
            raise StoreBusyError(f"{where} is being written by {describe(h)}; open it when that "
                                 "voxelization has finished")
        raise ValueError(f"{where} is not a hivox tiled grid (no hivox-tiled attributes in the "
                         "store)")
    if meta.get("complete") is True:
        return dict(meta)
    w = meta.get("writer") if isinstance(meta.get("writer"), dict) else None
    if state == "writing":
        raise StoreBusyError(f"{where} is being written by {describe(h)}; open it when that "
                             "voxelization has finished")
    who = describe(h or w) if (h or w) else "a process"
    if state == "unknown":
        raise ValueError(f"the tiled grid {where} is incomplete: it is being written by {who}, or "
                         "that voxelization was interrupted (its host cannot be asked from here)")
    raise ValueError(f"the tiled grid {where} is incomplete: its voxelization by {who} was "
                     "interrupted (that process no longer writes it); voxelize it again with "
                     "overwrite=True")


def open_tiled(store: Any, *, cache_tiles: int = 64) -> TiledGrid:
    """Open a tiled grid written by :func:`voxelize_tiled` (a path, zarr
    store or group) for lazy reading: :class:`TiledGrid`.  The store is
    checked first (:mod:`hivox.scale.store`): a store being written, an
    interrupted one, or one whose metadata disagree with its arrays is an
    error naming the problem."""
    zarr = require_zarr("opening tiled grids")
    if isinstance(store, zarr.Group):
        return TiledGrid(store, cache_tiles=cache_tiles)
    where = _where(store)
    if isinstance(store, (str, os.PathLike)):
        store = os.fspath(store)
        if not os.path.exists(store) and "://" not in store:
            raise FileNotFoundError(f"no tiled grid at {store}")
        if os.path.isfile(store):
            raise ValueError(f"{store} is a file; hivox.open reads tiled grids (Zarr folders) - "
                             "use hivox.load for .npz/.binvox/... files")
    for attempt in range(8):
        try:
            group = zarr.open_group(store=store, mode="r")
        except (FileNotFoundError, zarr.errors.GroupNotFoundError) as exc:
            h, state = writer_state(store)
            if state == "writing":
                raise StoreBusyError(f"{where} is being written by {describe(h)}; open it when "
                                     "that voxelization has finished") from None
            raise ValueError(f"{where} is not a Zarr group written by hivox.voxelize_tiled "
                             f"({exc})") from None
        try:
            return TiledGrid(group, cache_tiles=cache_tiles, where=where)
        except StoreChangedError:
            if attempt == 7:                  # replaced again and again while opening
                raise
            time.sleep(0.01 * (attempt + 1))  # a writer published a new grid: open that one
    raise AssertionError("unreachable: the last attempt returns or raises")


__all__ = ["voxelize_tiled", "open_tiled", "TiledGrid", "bin_triangles", "voxelize_window",
           "tile_task", "as_tile", "tile_window", "tiles_shape", "FORMAT", "VERSION",
           "StoreBusyError", "StoreChangedError"]
