"""hivox.voxelize_tiled / hivox.open: tiles bit-identical to the in-memory
grid, sparse stores, per-tile and top pyramids, lazy queries that read only
the tiles they need, tiles on Dask."""

import os
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

zarr = pytest.importorskip("zarr", minversion="3", reason="needs zarr 3 (pip install 'hivox[zarr]')")

import hivox  # noqa: E402
from hivox.scale import tiled  # noqa: E402
from hivox.hierarchy import Hierarchy  # noqa: E402

METHODS = ["conservative", "paper", "single-axis"]


@pytest.fixture(scope="module")
def knot():
    return hivox.scenes.knot()


def memory_store():
    return zarr.open_group(zarr.storage.MemoryStore(), mode="w")


def generation(path):
    """The folder of the generation a local store publishes."""
    return os.path.join(path, zarr.open_group(path, mode="r").attrs["hivox"]["generation"])


# ---------------------------------------------------------------- bit identity

@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("tile", [(64, 64, 64), (96, 80, 32), (37, 256, 128)])
def test_tiled_knot_is_bit_identical_at_256(knot, method, tile):
    v, f = knot
    expected = hivox.voxelize(v, f, resolution=256, method=method)
    tg = tiled.voxelize_tiled(v, f, resolution=256, tile=tile, store=memory_store(), method=method,
                              pyramids=False)
    assert tg.shape == expected.shape
    np.testing.assert_array_equal(tg.origin, expected.origin)
    np.testing.assert_array_equal(tg.pitch, expected.pitch)
    assert tg.count() == expected.count()
    got = tg.to_grid()
    np.testing.assert_array_equal(got.words, expected.words)


@pytest.mark.parametrize("method", METHODS)
def test_geometry_on_tile_faces_lands_in_both_tiles(method):
    """A box whose faces lie exactly on tile boundaries (integer grid
    coordinates): the conservative method sets the voxels on both sides, a
    sampled depth exactly on a tile face belongs to the upper tile (the
    whole grid's floor rule, not a tile's closed max face)."""
    import trimesh
    box = trimesh.creation.box(bounds=[[32.0, 16.0, 32.0], [64.0, 48.0, 96.0]])
    kw = dict(resolution=(96, 80, 100), bounds=[[0, 0, 0], [96, 80, 100]], method=method)
    expected = hivox.voxelize(box.vertices, box.faces, **kw)
    for tile in [(32, 16, 32), (64, 48, 64), (16, 8, 32)]:
        tg = tiled.voxelize_tiled(box.vertices, box.faces, tile=tile, store=memory_store(),
                                  pyramids=False, **kw)
        np.testing.assert_array_equal(tg.to_grid().words, expected.words)
    assert expected.count() > 0


def _tiles_assembled(verts_gu, faces, shape, tile, method):
    words = np.zeros(hivox.grid.words_shape(shape), np.uint32)
    tiles, starts, face_ids = tiled.bin_triangles(verts_gu, faces, shape, tile)
    nt = tiled.tiles_shape(shape, tile)
    for n, t in enumerate(tiles):
        index = np.unravel_index(t, nt)
        start, size = tiled.tile_window(index, shape, tile)
        w = tiled.voxelize_window(verts_gu, faces[face_ids[starts[n]:starts[n + 1]]], shape, start,
                                  size, method)
        w0 = start[2] // 32
        words[start[0]:start[0] + size[0], start[1]:start[1] + size[1], w0:w0 + w.shape[2]] = w
    return words


@settings(max_examples=12)
@given(seed=st.integers(0, 2 ** 31 - 1), tx=st.integers(3, 40), ty=st.integers(3, 40),
       tzw=st.integers(1, 3), method=st.sampled_from([0, 1, 2]),
       snap=st.booleans())
def test_random_triangles_tiles_equal_whole_grid(seed, tx, ty, tzw, method, snap):
    """Random (and grid-snapped: vertices on voxel and tile faces) triangles,
    partly outside the grid, random tile shapes: the assembled tiles equal the
    whole-grid kernel word for word."""
    from hivox.backends.cpu.voxelize import voxelize_window
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(16, 40)), int(rng.integers(16, 40)), int(rng.integers(20, 90)))
    verts = rng.uniform(-5, np.array(shape) + 5, (30, 3))
    if snap:
        verts = np.round(verts / 4) * 4
    faces = rng.integers(0, 30, (25, 3)).astype(np.int64)
    tile = tiled.as_tile((tx, ty, 32 * tzw), shape)
    whole = np.zeros(hivox.grid.words_shape(shape), np.uint32)
    voxelize_window(verts, faces, whole, shape, (0, 0, 0), method)
    np.testing.assert_array_equal(_tiles_assembled(verts, faces, shape, tile, method), whole)


def test_alpha_tested_triangles_match_in_memory():
    v, f, uv, tex = hivox.scenes.tree(return_texture=True)
    ff = f[-20000:]     # leaves
    kw = dict(resolution=(64, 64, 96), bounds=[v.min(0), v.max(0)], method="paper", uv=uv,
              texture=tex)
    expected = hivox.voxelize(v, ff, **kw)
    tg = tiled.voxelize_tiled(v, ff, tile=(24, 40, 32), store=memory_store(), pyramids=False, **kw)
    assert expected.count() > 0
    np.testing.assert_array_equal(tg.to_grid().words, expected.words)


def test_grid_larger_than_memory_places_and_writes_only_touched_tiles(tmp_path):
    """A 32768 x 32768 x 4096 grid (512 GiB of words) holding one small
    triangle: one tile is voxelized and written, equal to the in-memory grid
    of that tile's placement."""
    tri = np.array([[100.0, 120.0, 200.0], [130.0, 101.0, 230.0], [111.0, 150.0, 260.5]])
    faces = np.array([[0, 1, 2]])
    big = dict(resolution=(32768, 32768, 4096), bounds=[[0, 0, 0], [32768, 32768, 4096]])
    with pytest.raises(MemoryError, match="voxelize_tiled"):
        hivox.voxelize(tri, faces, **big)
    tg = tiled.voxelize_tiled(tri, faces, tile=(512, 512, 512), store=tmp_path / "big.zarr", **big)
    assert tg.nbytes == 512 * 2 ** 30
    assert tg.nonempty_tiles().tolist() == [[0, 0, 0]]
    small = hivox.voxelize(tri, faces, resolution=(512, 512, 512), bounds=[[0, 0, 0], [512, 512, 512]])
    np.testing.assert_array_equal(tg.tile_words((0, 0, 0)), small.words)
    chunks = [name for _, _, files in os.walk(os.path.join(generation(tmp_path / "big.zarr"), "words"))
              for name in files if name != "zarr.json"]
    assert len(chunks) == 1


# ---------------------------------------------------------------- the store

@pytest.fixture(scope="module")
def stored(knot, tmp_path_factory):
    """The knot at 128^3 in 32^3 tiles in a local store, and in memory."""
    v, f = knot
    path = tmp_path_factory.mktemp("tiled") / "knot.zarr"
    tiled.voxelize_tiled(v, f, resolution=128, tile=32, store=path)
    return path, hivox.voxelize(v, f, resolution=128)


def test_store_is_sparse_and_complete(stored):
    path, grid = stored
    tg = hivox.open(path)
    dense = grid.to_dense()
    blocks = dense.reshape(4, 32, 4, 32, 4, 32).sum(axis=(1, 3, 5))
    np.testing.assert_array_equal(tg.tile_voxels, blocks)
    np.testing.assert_array_equal(tg.occupancy.to_dense(), blocks > 0)
    assert 0 < np.count_nonzero(blocks) < blocks.size
    files = [name for _, _, names in os.walk(os.path.join(generation(path), "words"))
             for name in names if name != "zarr.json"]
    assert len(files) == np.count_nonzero(blocks), "empty tiles must not be written"
    meta = zarr.open_group(path, mode="r").attrs["hivox"]
    assert meta["complete"] and meta["voxels"] == grid.count()
    assert meta["nonempty_tiles"] == np.count_nonzero(blocks)


def test_per_tile_and_top_pyramids(stored):
    path, grid = stored
    tg = hivox.open(path)
    full = grid.hierarchy()
    for index in tg.nonempty_tiles()[:6]:
        h = tg.tile_hierarchy(index)
        start, size = tg.tile_window(index)
        built = Hierarchy.build(tg.tile_grid(index))
        assert len(h.levels) == len(built.levels) and len(h.octree) == len(built.octree)
        for k in range(len(h.levels)):
            np.testing.assert_array_equal(h.levels[k].words, built.levels[k].words)
            np.testing.assert_array_equal(h.levels[k].pitch, built.levels[k].pitch)
            # power-of-two tiles: a tile's level k is the whole grid's level k there
            s = [start[0] >> k, start[1] >> k]
            lw = h.levels[k].words
            w0 = start[2] // 32
            np.testing.assert_array_equal(lw, full.levels[k].words[s[0]:s[0] + lw.shape[0],
                                                                   s[1]:s[1] + lw.shape[1],
                                                                   w0:w0 + lw.shape[2]])
        for k in range(len(h.octree)):
            np.testing.assert_array_equal(h.octree[k].words, built.octree[k].words)
    top = Hierarchy.build(tg.occupancy)
    stored_top = zarr.open_group(generation(path), mode="r")
    for k in range(1, len(top.octree)):
        np.testing.assert_array_equal(stored_top[f"tiles/octree/{k}"][...], top.octree[k].words)
    for k in range(1, len(top.levels)):
        np.testing.assert_array_equal(stored_top[f"tiles/levels/{k}"][...], top.levels[k].words)


def test_contains_reads_only_the_tiles_holding_points(stored):
    path, grid = stored
    rng = np.random.default_rng(3)
    lo, hi = grid.bounds
    pts = rng.uniform(lo - 0.05, hi + 0.05, (5000, 3))
    pts = np.concatenate([pts, grid.points()[::7]])
    tg = hivox.open(path)
    np.testing.assert_array_equal(tg.contains(pts), grid.contains(pts))
    assert tg.reads == np.count_nonzero(tg.tile_voxels)

    tg = hivox.open(path)
    index = tuple(tg.nonempty_tiles()[0])
    start, size = tg.tile_window(index)
    inside = tg.origin + (np.asarray(start) + rng.uniform(0, 1, (100, 3)) * size) * tg.pitch
    np.testing.assert_array_equal(tg.contains(inside), grid.contains(inside))
    assert tg.reads == 1
    empty = tuple(np.argwhere(tg.tile_voxels == 0)[0])
    start, size = tg.tile_window(empty)
    there = tg.origin + (np.asarray(start) + rng.uniform(0, 1, (100, 3)) * size) * tg.pitch
    assert not tg.contains(there).any()
    assert tg.reads == 1, "an empty tile was read"


def test_ray_queries_match_in_memory(stored):
    path, grid = stored
    rng = np.random.default_rng(5)
    lo, hi = grid.bounds
    o = rng.uniform(lo - 0.3, hi + 0.3, (1500, 3))
    e = rng.uniform(lo - 0.3, hi + 0.3, (1500, 3))
    # axis-aligned rays both ways, zero components, rays starting on tile faces
    k = 300
    e[:k] = o[:k]
    axis = rng.integers(0, 3, k)
    e[np.arange(k), axis] += rng.choice([-3.0, 3.0], k)
    face = grid.origin + 32 * grid.pitch
    o[k:k + 100, 0] = face[0]
    tg = hivox.open(path)
    np.testing.assert_array_equal(tg.occluded(o, e), hivox.occluded(grid, o, e))
    d = e - o
    t, v = tg.first_hit(o, d)
    t_ref, v_ref = hivox.first_hit(grid, o, d)
    np.testing.assert_array_equal(np.isfinite(t), np.isfinite(t_ref))
    fin = np.isfinite(t_ref)
    np.testing.assert_allclose(t[fin], t_ref[fin], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(v, v_ref)
    t2, v2 = tg.first_hit(o, d, t_max=0.5)
    t2_ref, v2_ref = hivox.first_hit(grid, o, d, t_max=0.5)
    np.testing.assert_array_equal(v2, v2_ref)


@pytest.mark.parametrize("scale", [5e-324, 1e-321, 1e-300, 1e300, 1e305])
def test_ray_queries_of_any_magnitude_match_in_memory(stored, scale):
    """Directions far from 1 (down to subnormals, up to near overflow) find
    the same first voxel as the whole grid: the tile search scales each
    direction by a power of two before converting it to tile units."""
    path, grid = stored
    rng = np.random.default_rng(11)
    lo, hi = grid.bounds
    o = rng.uniform(lo - 0.3, hi + 0.3, (400, 3))
    c = grid.indices()[rng.integers(0, grid.count(), 400)]
    d = (grid.origin + (c + 0.5) * grid.pitch - o) * scale       # aimed at set voxels
    tg = hivox.open(path)
    t, v = tg.first_hit(o, d)
    t_ref, v_ref = hivox.first_hit(grid, o, d)
    assert (v_ref[:, 0] >= 0).sum() > 100
    np.testing.assert_array_equal(v, v_ref)
    np.testing.assert_allclose(t, t_ref, rtol=1e-12)
    e = np.clip(o + d, -1e308, 1e308)
    np.testing.assert_array_equal(tg.occluded(o, e), hivox.occluded(grid, o, e))


def test_ray_queries_read_only_the_tiles_on_the_rays(stored):
    path, grid = stored
    tg = hivox.open(path)
    occupied = tg.tile_voxels > 0
    # a segment along x through the centre of a row of tiles: only that row
    # is a candidate, and occluded() stops at the first tile that occludes
    a, b = np.argwhere(occupied.any(axis=0))[0]
    y, z = (a + 0.5) * 32, (b + 0.5) * 32
    o = tg.origin + np.array([[-1.0, y, z]]) * tg.pitch
    e = tg.origin + np.array([[129.0, y, z]]) * tg.pitch
    row = np.count_nonzero(occupied[:, a, b])
    expected = hivox.occluded(grid, o, e)
    assert tg.occluded(o, e).tolist() == expected.tolist()
    if expected[0]:
        # stops at the tile holding the first hit: the occupied tiles before it, and it
        t_ref, v_ref = hivox.first_hit(grid, o, e - o)
        first = v_ref[0, 0] // 32
        assert tg.reads == 1 + np.count_nonzero(occupied[:first, a, b])
    else:
        assert tg.reads == row, "a miss must read every occupied tile on the row, no other"
    # rays missing the grid read nothing
    tg = hivox.open(path)
    far = np.array([[10.0, 10.0, 10.0]])
    assert not tg.occluded(far, far + 1).any()
    t, v = tg.first_hit(far, np.ones((1, 3)))
    assert t[0] == np.inf and v.tolist() == [[-1, -1, -1]]
    assert tg.reads == 0


# ---------------------------------------------------------------- Dask

def test_tiles_on_a_dask_cluster_match_in_process(knot, tmp_path):
    distributed = pytest.importorskip("distributed")
    v, f = knot
    local = tiled.voxelize_tiled(v, f, resolution=96, tile=(32, 48, 32), store=tmp_path / "a.zarr",
                                 method="paper")
    # threads in this process (the kernels are compiled here already); the
    # task and its arguments must still pickle for process workers
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, distributed.Client(cluster) as cl:
        remote = tiled.voxelize_tiled(v, f, resolution=96, tile=(32, 48, 32),
                                      store=str(tmp_path / "b.zarr"), method="paper", client=cl)
    np.testing.assert_array_equal(remote.to_grid().words, local.to_grid().words)
    np.testing.assert_array_equal(remote.tile_voxels, local.tile_voxels)
    import cloudpickle
    group = zarr.open_group(str(tmp_path / "b.zarr"), mode="r+")
    task = cloudpickle.loads(cloudpickle.dumps((tiled.tile_task, group)))
    assert task[0] is tiled.tile_task and task[1].store_path is not None
    pickle.dumps(group)


# ---------------------------------------------------------------- CUDA

@pytest.mark.cuda
def test_cuda_tile_driver_matches_cpu_in_memory():
    """The CUDA tile driver (the one triangle driver, given a window) against
    the CPU's in-memory grid: small, so it also runs in the simulator."""
    rng = np.random.default_rng(11)
    shape = (20, 24, 40)
    verts = rng.uniform(-2, 34, (12, 3))
    verts[:4] = np.round(verts[:4] / 8) * 8          # corners on tile faces
    faces = rng.integers(0, 12, (8, 3))
    for method in ("conservative", "paper", "single-axis"):
        kw = dict(resolution=shape, bounds=[[0, 0, 0], shape], method=method)
        expected = hivox.voxelize(verts, faces, **kw)
        tg = tiled.voxelize_tiled(verts, faces, tile=(8, 16, 32), store=memory_store(),
                                  device="cuda", pyramids=False, **kw)
        assert expected.count() > 0, method
        np.testing.assert_array_equal(tg.to_grid().words, expected.words)


@pytest.mark.cuda
@pytest.mark.gpu
@pytest.mark.parametrize("method", METHODS)
def test_cuda_tiles_equal_cpu_in_memory(knot, method):
    v, f = knot
    expected = hivox.voxelize(v, f, resolution=256, method=method)
    tg = tiled.voxelize_tiled(v, f, resolution=256, tile=(96, 80, 64), store=memory_store(),
                              method=method, device="cuda")
    np.testing.assert_array_equal(tg.to_grid().words, expected.words)


# ---------------------------------------------------------------- errors

def test_bad_arguments(knot, tmp_path):
    v, f = knot
    with pytest.raises(ValueError, match="multiple of 32"):
        tiled.voxelize_tiled(v, f, resolution=128, tile=(32, 32, 48), store=memory_store())
    with pytest.raises(ValueError, match="`tile`"):
        tiled.voxelize_tiled(v, f, resolution=128, tile=(0, 32, 32), store=memory_store())
    with pytest.raises(TypeError, match="`tile`"):
        tiled.voxelize_tiled(v, f, resolution=128, tile=(1.5, 32, 32), store=memory_store())
    with pytest.raises(ValueError, match="`method`"):
        tiled.voxelize_tiled(v, f, resolution=128, store=memory_store(), method="nope")
    with pytest.raises(ValueError, match="gl"):
        tiled.voxelize_tiled(v, f, resolution=128, store=memory_store(), device="gl")
    bad = v.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="`vertices` must be finite"):
        tiled.voxelize_tiled(bad, f, resolution=128, store=memory_store())
    path = tmp_path / "g.zarr"
    tri, one = v[f[0]], np.array([[0, 1, 2]])
    tiled.voxelize_tiled(tri, one, resolution=16, store=path)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        tiled.voxelize_tiled(tri, one, resolution=16, store=path)
    tiled.voxelize_tiled(tri, one, resolution=16, store=path, overwrite=True)
    # an interrupted voxelization cannot be opened
    group = zarr.open_group(path, mode="r+")
    meta = dict(group.attrs["hivox"], complete=False)
    group.attrs["hivox"] = meta
    with pytest.raises(ValueError, match="incomplete"):
        hivox.open(path)
    with pytest.raises(FileNotFoundError):
        hivox.open(tmp_path / "nothing.zarr")
    (tmp_path / "file.npz").write_bytes(b"x")
    with pytest.raises(ValueError, match="hivox.load"):
        hivox.open(tmp_path / "file.npz")
    zarr.open_group(tmp_path / "other.zarr", mode="w")
    with pytest.raises(ValueError, match="not a hivox tiled grid"):
        hivox.open(tmp_path / "other.zarr")
