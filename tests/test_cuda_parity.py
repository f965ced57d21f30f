"""The CUDA backend against the CPU, bit for bit, on small inputs: every
kernel and schedule (work items, the paper's split, GPU array inputs, the
hierarchy, the words' operations, the prepared-launch cache).

Marked ``cuda``: run on a real GPU (``pytest -m cuda``) and in the numba-cuda
simulator, the second pytest invocation of ``.ci/run``::

    NUMBA_ENABLE_CUDASIM=1 NUMBA_DISABLE_JIT=1 HIVOX_CUDA_BLOCK=4 HIVOX_CUDA_GRID=3 \
    HIVOX_CUDA_VOX_BLOCK=4 HIVOX_CUDA_BIG_UNITS=16 python -m pytest -m "cuda and not gpu"

(4-thread blocks and 3-block grid-stride grids, so tiny grids span several
blocks, the stride loops iterate and the pipeline's prefix sums run over
several batches; a small big-triangle threshold, so tiny meshes use the
queue).  Under ``NUMBA_DISABLE_JIT`` both backends run the same
Python bodies; the compiled GPU parity (no FMA contraction, the atomics) is
what the same tests check on a GPU.
"""

import numpy as np
import pytest

import conftest

if conftest.CUDA_MODE is None:
    pytest.skip("needs a CUDA GPU or the numba-cuda simulator", allow_module_level=True)

from numba import cuda  # noqa: E402

import hivox  # noqa: E402
from hivox import _devices, scenes  # noqa: E402
from hivox._config import config, override  # noqa: E402
from hivox._inputs import METHODS as METHOD_CODES  # noqa: E402
from hivox.backends.cuda import DeviceWords  # noqa: E402
from hivox.backends.cuda import runtime as RT  # noqa: E402
from hivox.backends.cuda import voxelize as V  # noqa: E402

import reference  # noqa: E402

pytestmark = [pytest.mark.cuda,
              # pure-Python uint32 arithmetic of the shared bodies overflows harmlessly
              pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")]

METHODS = ("conservative", "paper", "single-axis")
SIM = conftest.CUDA_MODE == "sim"


def gpu():
    return _devices.backend("cuda")


def on_gpu(v, f, **kw):
    """hivox.voxelize of GPU arrays (the device path)."""
    return hivox.voxelize(v, f, device="cuda", **kw)


def host(g):
    assert g.device == "cuda:0"
    return g.to("cpu").words


def assert_same(cpu_grid, gpu_grid):
    assert gpu_grid.same_placement(cpu_grid)
    np.testing.assert_array_equal(host(gpu_grid), cpu_grid.words)


def cpu_twin(g, v, f, **kw):
    """The CPU voxelization of (v, f) into a grid placed exactly like g."""
    return hivox.voxelize(v, f, out=hivox.BitGrid.empty(g.shape, g.origin, g.pitch), **kw)


def random_mesh(seed, nv=9, nf=12, scale=1.0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-scale, scale, (nv, 3)), rng.integers(0, nv, (nf, 3))


@pytest.mark.skipif(not SIM, reason="the simulator run's configuration")
def test_config_is_tiny():
    assert config.cuda_block == 4 and RT.get_device(0).grid_blocks == 3
    assert V.block_size() == 4 and V.big_units() == 16


# ------------------------------------------------------------ triangles

@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed,resolution", [(0, 9), (1, (7, 5, 40)), (2, (3, 11, 70))])
def test_random_meshes_match_cpu(method, seed, resolution):
    v, f = random_mesh(seed)
    a = hivox.voxelize(v, f, resolution=resolution, method=method)
    b = hivox.voxelize(v, f, resolution=resolution, method=method, device="cuda")
    assert a.count() > 0
    assert_same(a, b)
    assert b.count() == a.count()


def _queue_items_of_last_call():
    """(items queued, items taken) by the last voxelizer call on cuda:0."""
    dev = RT.get_device(0)
    counters = dev.queue[3].copy_to_host()
    used = 1 - dev.slot
    return int(counters[2 * used]), int(counters[2 * used + 1])


@pytest.mark.parametrize("method", METHODS)
def test_huge_triangles_are_queued_and_shared(method):
    """A ground quad and a slanted triangle spanning the whole grid next to
    small ones: the big ones are cut into queued items, every item is taken,
    and the voxels are the CPU's."""
    v = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                  [-1, -1, 1], [1, 1, 0.2], [0.1, 0.1, 0.1], [0.12, 0.1, 0.1], [0.1, 0.13, 0.12]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5], [6, 7, 8]])
    a = hivox.voxelize(v, f, resolution=(20, 17, 45), method=method)
    with override(cuda_big_units=64):
        b = hivox.voxelize(v, f, resolution=(20, 17, 45), method=method, device="cuda")
    assert_same(a, b)
    queued, taken = _queue_items_of_last_call()
    assert queued >= 3 and taken == queued


@pytest.mark.parametrize("spread", [1, 2, 3, 7, 40, 1000])
def test_spread_order_takes_every_triangle(spread):
    """The triangles taken phase by phase (config.cuda_spread, with phases
    of uneven length, and more phases than triangles), on a mesh the phases
    apply to (V.spread_phases, any size with config.cuda_spread_load 0):
    every triangle is voxelized.
    Each triangle sits apart from the others, so one skipped would change
    the voxels.  (That each comes only once: R.phase_face's own test.)"""
    n = 61
    corner = 3.0 * np.stack(np.unravel_index(np.arange(n), (6, 4, 3)), 1)
    tri = np.array([[0.2, 0.2, 0.4], [1.1, 0.3, 0.9], [0.4, 1.2, 1.6]])
    v = (corner[:, None, :] + tri[None]).reshape(-1, 3)
    f = np.arange(3 * n).reshape(n, 3)
    box = dict(pitch=1.0, bounds=[[0, 0, 0], [18, 12, 9]])
    a = hivox.voxelize(v, f, **box)
    with override(cuda_spread=spread, cuda_spread_load=0):
        dev = RT.get_device(0)
        grid, tpb = V.schedule(dev, n)
        words = np.zeros((18, 12, 1), np.uint32)
        assert V.spread_phases(dev, words, n, grid * V.block_size()) == min(spread, n)
        b = hivox.voxelize(v, f, device="cuda", **box)
    assert_same(a, b)
    for t in range(n):      # each triangle's own voxels are set
        i, j, k = (int(c) for c in corner[t])
        assert (a.words[i, j, 0] >> k) & 1


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["all queued", "none queued", "queue overflows"])
def test_schedules_agree(method, case):
    """Every triangle through the queue, none, or a queue too small for the
    items (its triangles stay in their chunks): the CPU's voxels each time."""
    v, f = random_mesh(5, nv=6, nf=5, scale=1.0)
    a = hivox.voxelize(v, f, resolution=(16, 12, 33), method=method)
    kw = {"all queued": dict(cuda_big_units=1), "none queued": dict(cuda_big_units=10 ** 9),
          "queue overflows": dict(cuda_big_units=1, cuda_queue_items=2)}[case]
    with override(**kw):
        b = hivox.voxelize(v, f, resolution=(16, 12, 33), method=method, device="cuda")
        queued, taken = _queue_items_of_last_call()
    assert_same(a, b)
    assert taken == min(queued, kw.get("cuda_queue_items", queued))
    assert (queued > 0) == (case != "none queued")


def test_paper_is_the_union_of_its_three_projections():
    """The paper's method (one launch, three passes) equals the union of
    its projections run alone (-z = single-axis, -y, -x), each one pass."""
    from hivox._kernels import raster
    v, f = random_mesh(3, nv=8, nf=10, scale=1.0)
    a = hivox.voxelize(v, f, resolution=(13, 9, 37), method="paper")
    single = hivox.voxelize(v, f, resolution=(13, 9, 37), method="single-axis")
    assert single.count() < a.count()
    union = np.zeros_like(a.words)
    gu = cuda.to_device((v - a.origin) / a.pitch)
    for code in (2, raster.PROJECTION_Y, raster.PROJECTION_X):
        g = hivox.BitGrid.empty(a.shape, a.origin, a.pitch, device="cuda")
        V.voxelize_grid_units(g, gu, cuda.to_device(f), code)
        union |= host(g)
    np.testing.assert_array_equal(union, a.words)


def test_small_scenes_match_cpu():
    # the simulator runs Python per thread: smaller there, the paper scenes on a GPU
    res = 16 if SIM else 24
    for name, (v, f) in {"spheres": scenes.spheres(n=2 if SIM else 3, slices=5, stacks=4),
                         "knot": scenes.knot(segments=12 if SIM else 24, sides=6 if SIM else 8)
                         }.items():
        for method in METHODS:
            a = hivox.voxelize(v, f, resolution=res, method=method)
            b = hivox.voxelize(v, f, resolution=res, method=method, device="cuda")
            assert a.count() > 0, (name, method)
            assert_same(a, b)


def _tree_sample():
    v, f, uv, tex = scenes.tree(return_texture=True)
    # a few branch faces and a few leaves (the leaves come last, two per quad)
    keep = np.r_[0:12, len(f) - 24:len(f)]
    used, inverse = np.unique(f[keep], return_inverse=True)
    return v[used], inverse.reshape(-1, 3), uv[used], tex


@pytest.mark.parametrize("method", ["paper", "single-axis"])
def test_alpha_tested_tree_leaves_match_cpu(method):
    v, f, uv, tex = _tree_sample()
    a = hivox.voxelize(v, f, resolution=16, method=method, uv=uv, texture=tex)
    b = hivox.voxelize(v, f, resolution=16, method=method, uv=uv, texture=tex, device="cuda")
    assert_same(a, b)
    full = hivox.voxelize(v, f, resolution=16, method=method)
    assert a.count() < full.count()        # the alpha test killed something
    # per-corner uv, given as GPU arrays to the device path
    c = on_gpu(cuda.to_device(v), cuda.to_device(f), resolution=16,
                                  method=method, uv=cuda.to_device(uv[f]), texture=tex)
    assert_same(a, c)
    # per-vertex uv through the GPU gather
    d = on_gpu(cuda.to_device(v), cuda.to_device(f), resolution=16,
                                  method=method, uv=uv, texture=tex)
    assert_same(a, d)


def test_alpha_input_errors():
    v, f, uv, tex = _tree_sample()
    dv, df = cuda.to_device(v), cuda.to_device(f)
    bad = uv.copy()
    bad[3, 0] = np.nan
    for bad_uv in (bad, cuda.to_device(bad), cuda.to_device(bad[f])):
        with pytest.raises(ValueError, match="`uv` must be finite"):
            on_gpu(dv, df, resolution=8, method="paper", uv=bad_uv, texture=tex)
    with pytest.raises(ValueError, match=r"`uv` must be per-vertex"):
        on_gpu(dv, df, resolution=8, method="paper", uv=uv[:5], texture=tex)
    with pytest.raises(ValueError, match="needs both"):
        on_gpu(dv, df, resolution=8, method="paper", uv=uv)
    with pytest.raises(ValueError, match="`texture` must be"):
        on_gpu(dv, df, resolution=8, method="paper", uv=uv, texture=np.ones(3))


# -------------------------------------------------------- points, lines

def test_points_match_cpu():
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (40, 3))
    p[0] = p.max(axis=0)        # exactly on the max face: the last voxel
    for res in (8, (5, 9, 37)):
        a = hivox.voxelize_points(p, resolution=res)
        b = hivox.voxelize_points(p, resolution=res, device="cuda")
        assert_same(a, b)
    out = hivox.voxelize_points(p, bounds=[[-0.5] * 3, [0.5] * 3], resolution=6, device="cuda")
    assert_same(hivox.voxelize_points(p, bounds=[[-0.5] * 3, [0.5] * 3], resolution=6), out)


def test_lines_match_cpu():
    rng = np.random.default_rng(4)
    s = rng.uniform(-1, 1, (6, 2, 3))
    s[0, 1] = s[0, 0]           # a point-like segment
    a = hivox.voxelize_lines(s, resolution=(10, 6, 35))
    b = hivox.voxelize_lines(s, resolution=(10, 6, 35), device="cuda")
    assert_same(a, b)


# ------------------------------------------------------------ hierarchy

@pytest.mark.parametrize("shape", [(5, 7, 70), (1, 1, 40), (9, 3, 1), (6, 6, 64)])
def test_hierarchy_matches_cpu_and_reference(shape):
    rng = np.random.default_rng(sum(shape))
    dense = rng.random(shape) < 0.05
    cpu_grid = hivox.BitGrid.from_dense(dense)
    gpu_grid = cpu_grid.to("cuda")
    h_cpu = cpu_grid.hierarchy()
    h_gpu = gpu_grid.hierarchy()
    assert len(h_gpu.levels) == len(h_cpu.levels) and len(h_gpu.octree) == len(h_cpu.octree)
    ref_levels = reference.mip_levels(dense)
    ref_octree = reference.octree_levels(dense)

    def check():
        for a, b, r in zip(h_cpu.levels, h_gpu.levels, ref_levels):
            np.testing.assert_array_equal(host(b), a.words)
            np.testing.assert_array_equal(b.to_dense(), r)
        for a, b, r in zip(h_cpu.octree, h_gpu.octree, ref_octree):
            np.testing.assert_array_equal(host(b), a.words)
            np.testing.assert_array_equal(b.to_dense(), r)

    check()
    # the per-level kernels and the fused rebuild give the same levels
    for g in h_gpu.levels[1:] + h_gpu.octree[1:]:
        gpu().clear(g.words)
    gpu().rebuild_hierarchy([g.words for g in h_gpu.levels], [g.words for g in h_gpu.octree])
    check()
    for g in h_gpu.levels[1:] + h_gpu.octree[1:]:
        gpu().clear(g.words)
    for k in range(1, len(h_gpu.levels)):
        RT.mip_xy(h_gpu.levels[k - 1].words, h_gpu.levels[k].words)
    for k in range(1, len(h_gpu.octree)):
        RT.mip_xyz(h_gpu.octree[k - 1].words, h_gpu.octree[k].words)
    check()


def test_hierarchy_rebuild_in_place_after_out():
    v, f = random_mesh(7)
    g = hivox.voxelize(v, f, resolution=12, device="cuda")
    h = g.hierarchy()
    arrays = [x.words.array for x in h.levels[1:] + h.octree[1:]]
    v2, f2 = random_mesh(8)
    hivox.voxelize(v2, f2, out=g, device="cuda")
    h.rebuild()
    assert [x.words.array for x in h.levels[1:] + h.octree[1:]] == arrays
    c = cpu_twin(g, v2, f2)
    hc_ = c.hierarchy()
    for a, b in zip(hc_.levels + hc_.octree, h.levels + h.octree):
        np.testing.assert_array_equal(host(b), a.words)


# ------------------------------------------------- words on the device

def test_to_from_device_copy_count_clear():
    rng = np.random.default_rng(9)
    cpu_grid = hivox.BitGrid.from_dense(rng.random((7, 5, 45)) < 0.3, origin=(1, 2, 3), pitch=0.5)
    g = cpu_grid.to("cuda")
    assert isinstance(g.words, DeviceWords) and g.words.shape == cpu_grid.words.shape
    assert g.to("cuda") is g
    assert g.count() == cpu_grid.count()
    assert g.to("cpu") == cpu_grid
    c = g.copy()
    assert c.words.array is not g.words.array and c.to("cpu") == cpu_grid
    np.testing.assert_array_equal(g.to_dense(), cpu_grid.to_dense())
    gpu().clear(c.words)
    assert c.count() == 0 and g.count() == cpu_grid.count()
    e = hivox.BitGrid.empty((3, 4, 33), device="cuda:0")
    assert e.count() == 0 and e.words.shape == (3, 4, 2)
    with pytest.raises(TypeError, match="copy_to_host"):
        np.asarray(g.words)


def test_out_reuses_the_device_words():
    v, f = random_mesh(10)
    g = hivox.voxelize(v, f, resolution=10, method="paper", device="cuda")
    words = g.words.array
    for seed in (11, 12):
        v2, f2 = random_mesh(seed)
        r = hivox.voxelize(v2, f2, out=g, method="paper", device="cuda")
        assert r is g and g.words.array is words
        assert_same(cpu_twin(g, v2, f2, method="paper"), g)
        r = on_gpu(cuda.to_device(v2), cuda.to_device(f2), out=g, method="paper")
        assert r is g and g.words.array is words
        assert_same(cpu_twin(g, v2, f2, method="paper"), g)


# ---------------------------------------------------- GPU array inputs

@pytest.mark.parametrize("method", METHODS)
def test_device_arrays_match_host_path(method):
    v, f = random_mesh(13)
    a = hivox.voxelize(v, f, resolution=(9, 8, 34), method=method)
    b = on_gpu(cuda.to_device(v), cuda.to_device(f.astype(np.int32)),
                                  resolution=(9, 8, 34), method=method)
    assert_same(a, b)
    c = on_gpu(cuda.to_device(v.astype(np.float32)), cuda.to_device(f),
                                  resolution=(9, 8, 34), method=method)
    assert_same(hivox.voxelize(v.astype(np.float32), f, resolution=(9, 8, 34), method=method), c)
    box = [[-0.5, -0.4, -0.3], [0.6, 0.5, 0.4]]
    d = on_gpu(cuda.to_device(v), f, pitch=0.1, bounds=box, method=method)
    assert_same(hivox.voxelize(v, f, pitch=0.1, bounds=box, method=method), d)


def test_device_array_errors_name_the_argument_and_leave_out_alone():
    v, f = random_mesh(14)
    g = hivox.voxelize(v, f, resolution=8, device="cuda")
    before = host(g).copy()
    bad = v.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"`vertices` must be finite, but row 4"):
        on_gpu(cuda.to_device(bad), cuda.to_device(f), out=g)
    with pytest.raises(ValueError, match=r"`faces` holds vertex index 9, but there are only 9"):
        on_gpu(cuda.to_device(v), cuda.to_device(np.r_[f, [[0, 1, 9]]]), out=g)
    with pytest.raises(ValueError, match=r"negative vertex index \(-1\)"):
        on_gpu(cuda.to_device(v), cuda.to_device(np.r_[f, [[0, -1, 2]]]), out=g)
    with pytest.raises(ValueError, match=r"`vertices` must have shape \(N, 3\)"):
        on_gpu(cuda.to_device(v[:, :2].copy()), cuda.to_device(f), out=g)
    with pytest.raises(TypeError, match="`faces` must hold integer"):
        on_gpu(cuda.to_device(v), cuda.to_device(f.astype(np.float64)), out=g)
    with pytest.raises(ValueError, match="`out` fixes the placement"):
        on_gpu(cuda.to_device(v), cuda.to_device(f), out=g, resolution=8)
    with pytest.raises(ValueError, match="`out` lives on 'cpu'"):
        on_gpu(cuda.to_device(v), cuda.to_device(f), out=g.to("cpu"))
    with pytest.raises(ValueError, match="sampling method"):
        on_gpu(cuda.to_device(v), cuda.to_device(f), out=g,
                                  uv=np.zeros((9, 2)), texture=np.ones((2, 2)))
    with pytest.raises(ValueError, match=r"`method` must be one of"):
        on_gpu(cuda.to_device(v), cuda.to_device(f), out=g, method="fast")
    np.testing.assert_array_equal(host(g), before)


def test_empty_inputs():
    g = on_gpu(cuda.to_device(np.zeros((0, 3))),
                                  cuda.to_device(np.zeros((0, 3), np.int64)), resolution=4)
    assert g.count() == 0 and g.shape == (4, 4, 4)
    v, f = random_mesh(15)
    g = hivox.voxelize(v, f[:0], resolution=5, device="cuda")
    assert g.count() == 0
    assert hivox.voxelize_points(np.zeros((0, 3)), resolution=3, device="cuda").count() == 0


def test_count_kernel_over_many_blocks():
    rng = np.random.default_rng(16)
    cpu_grid = hivox.BitGrid.from_dense(rng.random((9, 9, 100)) < 0.5)
    assert cpu_grid.to("cuda").count() == cpu_grid.count()


def test_dlpack_export_shape_and_pointer():
    """The capsule describes the words (the simulator has no device
    memory to share, so only the description is checked here)."""
    from hivox.backends.cuda import dlpack as cuda_dlpack
    g = hivox.BitGrid.from_dense(np.ones((2, 3, 40), bool)).to("cuda")
    assert g.words.__dlpack_device__() == (cuda_dlpack.KDL_CUDA, 0)
    with pytest.raises(BufferError):
        g.words.__dlpack__(dl_device=(1, 0))
    with pytest.raises(BufferError):
        g.words.__dlpack__(copy=True)


# ------------------------------------------------------ adversarial meshes

from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=12 if SIM else 100)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from(METHODS), st.sampled_from([None, 8, 2]))
def test_adversarial_meshes_match_cpu(seed, method, snap):
    """Vertices on voxel faces / centres (snap to 1/8 or 1/2 voxel), repeated
    vertices (degenerate triangles) and a fixed box, so grid units are exact."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-1, 1, (7, 3))
    if snap:
        v = np.round(v * 8 * snap) / (8 * snap)     # pitch 1/8 at resolution 16
    f = rng.integers(0, 7, (10, 3))
    box = [[-1.0] * 3, [1.0] * 3]
    a = hivox.voxelize(v, f, bounds=box, resolution=16, method=method)
    b = hivox.voxelize(v, f, bounds=box, resolution=16, method=method, device="cuda")
    assert_same(a, b)


@pytest.mark.parametrize("method", METHODS)
def test_dense_cluster_and_face_slivers_match_cpu(method):
    """Many small triangles inside one block's window (every batch full, the
    block-level box skip never fires) next to slivers lying exactly in voxel
    faces and along voxel edges, where the inclusive/exclusive edge rules of
    the setups decide every voxel."""
    rng = np.random.default_rng(7)
    centre = np.array([0.1, -0.2, 0.05])
    cluster = centre + rng.uniform(-0.12, 0.12, (24, 3, 3))
    k = np.arange(-6, 7) / 8.0                       # voxel faces at resolution 16
    slivers = []
    for a in k[::4]:
        # in the plane x = a, thin in y
        slivers.append([[a, -0.9, -0.9], [a, -0.9 + 1e-7, 0.9], [a, 0.5, 0.1]])
        # an edge along z at y = a, z = a
        slivers.append([[-0.8, a, a], [0.8, a, a], [0.8, a, a + 1e-9]])
        # in the plane z = a, a needle exactly on a voxel edge line
        slivers.append([[-0.75, 0.25, a], [0.75, 0.25, a], [0.0, 0.25 + 1e-6, a]])
    tris = np.concatenate([cluster, np.asarray(slivers)])
    v = tris.reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    box = [[-1.0] * 3, [1.0] * 3]
    a = hivox.voxelize(v, f, bounds=box, resolution=16, method=method)
    b = hivox.voxelize(v, f, bounds=box, resolution=16, method=method, device="cuda")
    assert a.count() > 0
    assert_same(a, b)


# ------------------------------------------------- prepared-launch cache

class _FakeKernel:
    """Stands in for a numba dispatcher: counts plain launches."""

    def __init__(self):
        self.plain = []

    def __getitem__(self, config):
        return lambda *args: self.plain.append(config)


def test_prepared_launch_cache_hits_misses_and_never_keeps_arrays_alive(monkeypatch):
    import gc
    fast = []

    def prepare(self, griddim, blockdim, args):
        e = RT._Prepared()
        e.refs = RT._refs(args)
        e.launch = lambda *a: fast.append(a)
        # like numba's marshalled arguments: numbers only, no array references
        e.stream, e.config, e.function, e.args = "s", (griddim, blockdim), "f", [len(args)]
        return e

    monkeypatch.setattr(RT._Launcher, "_prepare", prepare)
    k = _FakeKernel()
    launcher = RT._Launcher(k)
    launcher.preparable = True
    a, b = np.zeros(3), np.zeros(3)
    half = np.float32(0.5)

    def counts():
        return len(k.plain), len(fast)

    launcher(0, 4, 8, (a, 1, half))       # first sighting: plain
    launcher(0, 4, 8, (a, 1, half))       # second: plain, then prepared
    assert counts() == (2, 0)
    launcher(0, 4, 8, (a, 1, half))       # the same objects and values: the cached launch
    assert counts() == (2, 1)
    launcher(0, 4, 8, (a, 2, half))       # another scalar value: a miss
    launcher(0, 4, 8, (b, 1, half))       # another array: a miss
    launcher(1, 4, 8, (a, 1, half))       # another device: a miss
    launcher(0, 5, 8, (a, 1, half))       # another grid: a miss
    assert counts() == (6, 1)
    launcher(0, 4, 8, (a, 1, half))
    assert counts() == (6, 2)
    launcher(0, 4, 8, (b, 1, half))       # b's second sighting: prepared
    launcher(0, 4, 8, (b, 1, half))
    assert counts() == (7, 3)
    ref = RT.weakref.ref(b)
    del b
    gc.collect()
    assert ref() is None                  # neither the cache nor the seen list held it
    c = np.zeros(3)
    launcher(0, 4, 8, (c, 1, half))       # maybe b's id(): still a miss
    assert counts() == (8, 3)
    with override(cuda_fast_launch=False):
        launcher(0, 4, 8, (a, 1, half))   # switched off: plain launches
    assert counts() == (9, 3)


def test_prepared_launch_cache_turns_itself_off_on_surprises(monkeypatch):
    def prepare(self, *args):
        raise AttributeError("numba-cuda internals changed")

    monkeypatch.setattr(RT._Launcher, "_prepare", prepare)
    k = _FakeKernel()
    launcher = RT._Launcher(k)
    launcher.preparable = True
    x = np.zeros(1)
    for _ in range(4):
        launcher(0, 1, 1, (x,))
    assert launcher.broken and len(k.plain) == 4
