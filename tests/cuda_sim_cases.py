"""CUDA backend under the numba-cuda simulator: every kernel executed on tiny
inputs with 4-thread blocks and 3-block grid-stride grids (so tiny grids
span several blocks and the stride loops iterate), compared bit for bit with
the CPU backend.

Not collected by a plain ``pytest`` run (the name does not start with
``test_``): ``tests/test_cuda_sim.py`` runs this file in a separate process
with ``NUMBA_ENABLE_CUDASIM=1 NUMBA_DISABLE_JIT=1 HIVOX_CUDA_BLOCK=4
HIVOX_CUDA_GRID=3`` and small work items (see ``test_cuda_sim.py``).  Under
``NUMBA_DISABLE_JIT`` both backends run the same Python bodies; the compiled GPU parity (no FMA contraction, atomics) is
what ``tests/test_cuda.py -m cuda`` checks on a GPU.
"""

import os

import numpy as np
import pytest

if os.environ.get("NUMBA_ENABLE_CUDASIM") != "1":
    pytest.skip("run through tests/test_cuda_sim.py (needs the CUDA simulator)",
                allow_module_level=True)

from numba import cuda  # noqa: E402

import hivox  # noqa: E402
from hivox import scenes  # noqa: E402
from hivox.backends import cuda as hc  # noqa: E402
from hivox.backends import cuda_kernels as K  # noqa: E402
from hivox.backends import cuda_runtime as RT  # noqa: E402
from hivox.voxelize import METHODS as METHOD_CODES  # noqa: E402

import reference  # noqa: E402

# pure-Python uint32 arithmetic of the shared bodies overflows harmlessly
pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")

METHODS = ("conservative", "paper", "single-axis")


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


def test_config_is_tiny():
    assert K.BLOCK == 4 and RT.get_device(0).grid_blocks == 3
    assert K.item_sizes(10) == K.item_sizes(1 << 20) == (64, 8, 64)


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


@pytest.mark.parametrize("method", METHODS)
def test_huge_triangles_take_the_item_path(method):
    """A ground quad and a slanted triangle spanning the whole grid next to
    small ones: the big ones become several work items (second kernel)."""
    v = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                  [-1, -1, 1], [1, 1, 0.2], [0.1, 0.1, 0.1], [0.12, 0.1, 0.1], [0.1, 0.13, 0.12]])
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5], [6, 7, 8]])
    dev = RT.get_device(0)
    slot = dev.slot
    a = hivox.voxelize(v, f, resolution=(20, 17, 45), method=method)
    b = hivox.voxelize(v, f, resolution=(20, 17, 45), method=method, device="cuda")
    assert_same(a, b)
    # the call used the item path (its counter is left for the next call to
    # reset) and flipped to the other, zeroed counter
    counter = dev.counter.copy_to_host()
    assert dev.slot == 1 - slot
    assert counter[dev.slot] == 0
    used = int(counter[slot])
    assert used >> K.SLOT_SHIFT == 3            # three triangles were big
    assert used & K.ITEM_MASK >= 3 * 20 // K.item_sizes(len(f))[1]


@pytest.mark.parametrize("split", [True, False])
def test_paper_as_one_kernel_or_three_projections(split, monkeypatch):
    """The paper's method as one kernel (small jobs) or as its three
    one-projection launches (big jobs): the CPU's voxels either way, and
    their union is the whole method (each projection alone sets fewer)."""
    monkeypatch.setattr(K, "PAPER_SPLIT_WORK", 1 if split else 1 << 62)
    v, f = random_mesh(3, nv=8, nf=10, scale=1.0)
    a = hivox.voxelize(v, f, resolution=(13, 9, 37), method="paper")
    b = hivox.voxelize(v, f, resolution=(13, 9, 37), method="paper", device="cuda")
    assert_same(a, b)
    single = hivox.voxelize(v, f, resolution=(13, 9, 37), method="single-axis")
    assert single.count() < a.count()


@pytest.mark.parametrize("method", METHODS)
def test_balanced_and_per_triangle_schedules_agree(method):
    v, f = random_mesh(5, nv=6, nf=5, scale=1.0)
    a = hivox.voxelize(v, f, resolution=(16, 12, 33), method=method, device="cuda")
    b = hivox.BitGrid.empty(a.shape, a.origin, a.pitch, device="cuda")
    gu = cuda.to_device((v - a.origin) / a.pitch)
    RT.voxelize_grid_units(b, gu, cuda.to_device(f), METHOD_CODES[method],
                           balanced=False)
    np.testing.assert_array_equal(host(b), host(a))


def test_small_scenes_match_cpu():
    for name, (v, f) in {"spheres": scenes.spheres(n=3, slices=5, stacks=4),
                         "knot": scenes.knot(segments=24, sides=8)}.items():
        for method in METHODS:
            a = hivox.voxelize(v, f, resolution=24, method=method)
            b = hivox.voxelize(v, f, resolution=24, method=method, device="cuda")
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
    c = hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f), resolution=16,
                                  method=method, uv=cuda.to_device(uv[f]), texture=tex)
    assert_same(a, c)
    # per-vertex uv through the GPU gather
    d = hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f), resolution=16,
                                  method=method, uv=uv, texture=tex)
    assert_same(a, d)


def test_alpha_input_errors():
    v, f, uv, tex = _tree_sample()
    dv, df = cuda.to_device(v), cuda.to_device(f)
    bad = uv.copy()
    bad[3, 0] = np.nan
    for bad_uv in (bad, cuda.to_device(bad), cuda.to_device(bad[f])):
        with pytest.raises(ValueError, match="`uv` must be finite"):
            hc.voxelize_device_arrays(dv, df, resolution=8, method="paper", uv=bad_uv, texture=tex)
    with pytest.raises(ValueError, match=r"`uv` must be per-vertex"):
        hc.voxelize_device_arrays(dv, df, resolution=8, method="paper", uv=uv[:5], texture=tex)
    with pytest.raises(ValueError, match="needs both"):
        hc.voxelize_device_arrays(dv, df, resolution=8, method="paper", uv=uv)
    with pytest.raises(ValueError, match="`texture` must be"):
        hc.voxelize_device_arrays(dv, df, resolution=8, method="paper", uv=uv, texture=np.ones(3))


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
        hc.DeviceOps(0).clear(g.words)
    hc.rebuild_hierarchy([g.words for g in h_gpu.levels], [g.words for g in h_gpu.octree])
    check()
    for g in h_gpu.levels[1:] + h_gpu.octree[1:]:
        hc.DeviceOps(0).clear(g.words)
    for k in range(1, len(h_gpu.levels)):
        hc.mip_xy(h_gpu.levels[k - 1].words, h_gpu.levels[k].words)
    for k in range(1, len(h_gpu.octree)):
        hc.mip_xyz(h_gpu.octree[k - 1].words, h_gpu.octree[k].words)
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
    assert isinstance(g.words, hc.DeviceWords) and g.words.shape == cpu_grid.words.shape
    assert g.to("cuda") is g
    assert g.count() == cpu_grid.count()
    assert g.to("cpu") == cpu_grid
    c = g.copy()
    assert c.words.array is not g.words.array and c.to("cpu") == cpu_grid
    np.testing.assert_array_equal(g.to_dense(), cpu_grid.to_dense())
    hc.DeviceOps(0).clear(c.words)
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
        r = hc.voxelize_device_arrays(cuda.to_device(v2), cuda.to_device(f2), out=g, method="paper")
        assert r is g and g.words.array is words
        assert_same(cpu_twin(g, v2, f2, method="paper"), g)


# ---------------------------------------------------- GPU array inputs

@pytest.mark.parametrize("method", METHODS)
def test_device_arrays_match_host_path(method):
    v, f = random_mesh(13)
    a = hivox.voxelize(v, f, resolution=(9, 8, 34), method=method)
    b = hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f.astype(np.int32)),
                                  resolution=(9, 8, 34), method=method)
    assert_same(a, b)
    c = hc.voxelize_device_arrays(cuda.to_device(v.astype(np.float32)), cuda.to_device(f),
                                  resolution=(9, 8, 34), method=method)
    assert_same(hivox.voxelize(v.astype(np.float32), f, resolution=(9, 8, 34), method=method), c)
    box = [[-0.5, -0.4, -0.3], [0.6, 0.5, 0.4]]
    d = hc.voxelize_device_arrays(cuda.to_device(v), f, pitch=0.1, bounds=box, method=method)
    assert_same(hivox.voxelize(v, f, pitch=0.1, bounds=box, method=method), d)


def test_device_array_errors_name_the_argument_and_leave_out_alone():
    v, f = random_mesh(14)
    g = hivox.voxelize(v, f, resolution=8, device="cuda")
    before = host(g).copy()
    bad = v.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"`vertices` must be finite, but row 4"):
        hc.voxelize_device_arrays(cuda.to_device(bad), cuda.to_device(f), out=g)
    with pytest.raises(ValueError, match=r"`faces` holds vertex index 9, but there are only 9"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(np.r_[f, [[0, 1, 9]]]), out=g)
    with pytest.raises(ValueError, match=r"negative vertex index \(-1\)"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(np.r_[f, [[0, -1, 2]]]), out=g)
    with pytest.raises(ValueError, match=r"`vertices` must have shape \(N, 3\)"):
        hc.voxelize_device_arrays(cuda.to_device(v[:, :2].copy()), cuda.to_device(f), out=g)
    with pytest.raises(TypeError, match="`faces` must hold integer"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f.astype(np.float64)), out=g)
    with pytest.raises(ValueError, match="`out` fixes the placement"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f), out=g, resolution=8)
    with pytest.raises(ValueError, match="`out` lives on 'cpu'"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f), out=g.to("cpu"))
    with pytest.raises(ValueError, match="sampling method"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f), out=g,
                                  uv=np.zeros((9, 2)), texture=np.ones((2, 2)))
    with pytest.raises(ValueError, match=r"`method` must be one of"):
        hc.voxelize_device_arrays(cuda.to_device(v), cuda.to_device(f), out=g, method="fast")
    np.testing.assert_array_equal(host(g), before)


def test_empty_inputs():
    g = hc.voxelize_device_arrays(cuda.to_device(np.zeros((0, 3))),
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
    from hivox.backends import cuda_dlpack
    g = hivox.BitGrid.from_dense(np.ones((2, 3, 40), bool)).to("cuda")
    assert g.words.__dlpack_device__() == (cuda_dlpack.KDL_CUDA, 0)
    with pytest.raises(BufferError):
        g.words.__dlpack__(dl_device=(1, 0))
    with pytest.raises(BufferError):
        g.words.__dlpack__(copy=True)


# ------------------------------------------------------ adversarial meshes

from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=30)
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


# ------------------------------------------------- prepared-launch cache

class _FakeKernel:
    """Stands in for a numba dispatcher: counts plain launches."""

    def __init__(self):
        self.plain = []

    def __getitem__(self, config):
        return lambda *args: self.plain.append(config)


def test_prepared_launch_cache_hits_misses_and_never_keeps_arrays_alive(monkeypatch):
    import gc
    monkeypatch.setattr(RT, "FAST_LAUNCH", True)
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
    launcher.broken = False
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
    monkeypatch.setattr(RT, "FAST_LAUNCH", False)
    launcher(0, 4, 8, (a, 1, half))       # switched off: plain launches
    assert counts() == (9, 3)


def test_prepared_launch_cache_turns_itself_off_on_surprises(monkeypatch):
    monkeypatch.setattr(RT, "FAST_LAUNCH", True)

    def prepare(self, *args):
        raise AttributeError("numba-cuda internals changed")

    monkeypatch.setattr(RT._Launcher, "_prepare", prepare)
    k = _FakeKernel()
    launcher = RT._Launcher(k)
    launcher.broken = False
    x = np.zeros(1)
    for _ in range(4):
        launcher(0, 1, 1, (x,))
    assert launcher.broken and len(k.plain) == 4
