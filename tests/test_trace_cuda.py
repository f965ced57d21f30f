"""The CUDA kernels of the ray queries and the shadow renderer against the
CPU drivers and the float64 reference, on tiny inputs with tiny thread blocks
(8 threads: every launch spans several blocks).  Marked ``cuda``: run on a GPU
and in the numba-cuda simulator (see conftest.py).  The compiled code itself
(no local memory, no float64 FMA) is checked by tests/test_ptx.py."""

import numpy as np
import pytest

import hivox
import ref_trace as R
from hivox import trace
from hivox._config import override
from hivox.backends.cpu import trace as trace_cpu
from hivox.grid import BitGrid
from hivox.hierarchy import Hierarchy
from hivox.rendering import ao, shadows

pytestmark = [pytest.mark.cuda,
              pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")]

def _cuda_trace():
    """The CUDA drivers (imported here: numba-cuda only where CUDA runs)."""
    from hivox.backends.cuda import trace as T
    return T


@pytest.fixture
def small_blocks():
    with override(trace_threads=8):       # every launch spans several blocks
        yield


def test_queries_match_cpu_and_reference(small_blocks):
    from numba import cuda
    rng = np.random.default_rng(7)
    dense = rng.random((7, 5, 37)) < 0.12          # odd sizes, nz past one word
    g = BitGrid.from_dense(dense, origin=(0.5, -1.0, 0.25), pitch=(0.5, 0.5, 0.25))
    h = g.hierarchy()

    def gu(p):
        return (p - g.origin) / g.pitch

    lo = g.origin - 1.0
    hi = g.bounds[1] + 1.0
    n = 150
    o = rng.uniform(lo, hi, (n, 3))
    e = rng.uniform(lo, hi, (n, 3))
    # adversarial rows: axis-aligned on faces, +/-0, zero length, outside
    start = [[1, 2, 3], [2, 2, 0], [0, 0, 0], [3, 1, 5], [-1, -1, -1], [7, 5, 37]]
    step = [[5, 0, 0], [0, 0, 37], [7, 5, 37], [0, 0, 0], [-1, 0, 0], [-7, -5, -37]]
    o[:6] = g.origin + np.array(start) * g.pitch
    e[:6] = o[:6] + np.array(step) * g.pitch

    ref = R.segment_occluded(dense, gu(o), gu(e))
    rob = R.robust(dense, gu(o), gu(e) - gu(o), 1.0)
    rob[:6] = True
    for traversal in trace.TRAVERSALS:
        p_gpu = trace.pack(h, traversal, device="cuda")
        p_cpu = trace.pack(h, traversal, device="cpu")
        occ_gpu = _cuda_trace().occluded(p_gpu, o, e)
        occ_cpu = trace_cpu.occluded(p_cpu, o, e)
        np.testing.assert_array_equal(occ_gpu, occ_cpu)
        np.testing.assert_array_equal(occ_gpu[rob], ref[rob])
        d = e - o
        d[1] = (-0.0, -0.0, 1.0)       # the notorious -0 components
        d[4] = (1e-9, -1e-9, 0.5)
        tm = np.full(n, 1.0)
        tm[7] = np.inf
        t_gpu, v_gpu = _cuda_trace().first_hit(p_gpu, o, d, tm)
        t_cpu, v_cpu = trace_cpu.first_hit(p_cpu, o, d, tm)
        np.testing.assert_array_equal(t_gpu, t_cpu)
        np.testing.assert_array_equal(v_gpu, v_cpu)
        t_ref, _ = R.box_hits(dense, gu(o), d / g.pitch, tm)
        ok = R.robust(dense, gu(o), d / g.pitch, tm)
        np.testing.assert_allclose(t_gpu[ok], t_ref[ok], rtol=0, atol=1e-9)
        assert ok.sum() > 0.9 * n

    # a hierarchy whose words already live on the device: the on-device pack
    dev_levels = [BitGrid(cuda.to_device(lv.words), lv.shape, lv.origin, lv.pitch, device="cuda:0")
                  for lv in h.levels]
    hd = Hierarchy(dev_levels[0], dev_levels, dev_levels[:1])
    p_dev = trace.pack(hd, "hierarchical")
    np.testing.assert_array_equal(np.asarray(p_dev.pyr.copy_to_host()),
                                  np.asarray(trace.pack(h, "hierarchical", "cpu").pyr))
    np.testing.assert_array_equal(_cuda_trace().occluded(p_dev, o, e), occ_cpu)


@pytest.mark.parametrize("traversal", trace.TRAVERSALS)
def test_adversarial_rays_match_cpu_and_reference(small_blocks, traversal):
    """Rays grazing voxel faces, along and across edges, through corners,
    parallel to the axes and starting inside set voxels (exact quotients:
    ties are real ties): ``occluded`` and ``first_hit`` give on CUDA exactly
    the CPU's answers, and both the closed-box definition's."""
    rng = np.random.default_rng(11)
    dense = rng.random((9, 6, 40)) < 0.1           # odd sizes, two words per column
    dense[4, 3, 31:33] = True                      # a run across the word boundary
    o, d = R.adversarial_rays(dense, 250, seed=5)
    e = o + d
    g = BitGrid.from_dense(dense)
    p_gpu = trace.pack(g, traversal, device="cuda")
    p_cpu = trace.pack(g, traversal, device="cpu")
    occ = trace_cpu.occluded(p_cpu, o, e)
    np.testing.assert_array_equal(_cuda_trace().occluded(p_gpu, o, e), occ)
    np.testing.assert_array_equal(occ, R.segment_occluded(dense, o, e))
    assert 0.2 < occ.mean() < 1.0
    tm = np.ones(len(o))
    t_gpu, v_gpu = _cuda_trace().first_hit(p_gpu, o, d, tm)
    t_cpu, v_cpu = trace_cpu.first_hit(p_cpu, o, d, tm)
    np.testing.assert_array_equal(t_gpu, t_cpu)
    np.testing.assert_array_equal(v_gpu, v_cpu)
    R.check_first_hit(dense, o, d, tm, t_cpu, v_cpu)


def test_renderer_passes_match_cpu(small_blocks):
    """The visibility buffer and both renderers' frames, CUDA against the
    CPU, bit for bit, for every schedule of the rays kernel: one ray per
    thread (several chunks per pixel, each adding to the pixel's count), a
    loop per lane with one chunk, and with several."""
    v, f = hivox.scenes.spheres(n=2, slices=5, stacks=4, radius=0.08, spacing=0.2, amplitude=0.1)
    grid = hivox.voxelize(v, f, resolution=12)
    kw = dict(image_size=(13, 9), grid=grid, bias=1.0)
    for Scene in (shadows.ShadowScene, ao.AOScene):
        sc_cpu = Scene((v, f), device="cpu", **kw)
        sc_gpu = Scene((v, f), device="cuda", **kw)
        img_c, vis_c = sc_cpu.draw(3, seed=1)
        assert (vis_c >= 0).sum() > 20 and 0 < vis_c[vis_c >= 0].mean() < 1
        for launch in (dict(mapping="ray"), dict(mapping="pixel"), dict(mapping="pixel", chunk=2),
                       dict(mapping="ray", many=True), dict(mapping="pixel", many=True)):
            # many: the pass counted as one of many rays (the capped rays kernel)
            many = dict(trace_many_rays=1, trace_max_registers_many=64) \
                if launch.pop("many", False) else {}
            with override(**many):
                img_g, vis_g = sc_gpu.draw(3, seed=1, **launch)
            np.testing.assert_array_equal(sc_gpu.host_keys(), sc_cpu.host_keys())
            np.testing.assert_array_equal(vis_g.copy_to_host(), vis_c)
            np.testing.assert_array_equal(img_g.copy_to_host(), img_c)


def test_the_rays_kernel_register_cap_follows_the_pass_size():
    """``rays_cap``: the many-rays cap from ``trace_many_rays`` slots on, the
    few-rays one below, and the few-rays one everywhere when the many-rays
    cap is off."""
    T = _cuda_trace()
    with override(trace_max_registers=0, trace_max_registers_many=64, trace_many_rays=1000):
        assert [T.rays_cap(n) for n in (1, 999, 1000, 10 ** 9)] == [0, 0, 64, 64]
    with override(trace_max_registers=96, trace_max_registers_many=0, trace_many_rays=1000):
        assert [T.rays_cap(n) for n in (1, 10 ** 9)] == [96, 96]


@pytest.mark.gpu
def test_ray_walk_kernels_compile_to_one_back_edge_per_loop():
    """On a GPU, the machine code the driver made here of each ray walk's
    kernel (the queries, both renderers' one-ray-per-thread kernels, uncapped
    and with the many-rays pass's register cap): every
    loop has one back edge, so the lanes of a warp that took different
    steps meet again before the next (``lint.check_walk``; with several, a
    warp's lanes part for good and the shadow pass ran 2-8x as long)."""
    from hivox.backends.cuda import lint
    T = _cuda_trace()
    v, f = hivox.scenes.spheres(n=2, slices=5, stacks=4, radius=0.08, spacing=0.2, amplitude=0.1)
    grid = hivox.voxelize(v, f, resolution=12)
    for Scene in (shadows.ShadowScene, ao.AOScene):
        Scene((v, f), device="cuda", image_size=(13, 9), grid=grid).draw(3, seed=1, mapping="ray")
        with override(trace_many_rays=1, trace_max_registers_many=64):   # the capped kernel
            Scene((v, f), device="cuda", image_size=(13, 9), grid=grid).draw(3, seed=1,
                                                                            mapping="ray")
    o = np.zeros((4, 3)) + grid.origin
    hivox.occluded(grid, o, o + 1.0, device="cuda")
    hivox.first_hit(grid, o, np.ones((4, 3)), device="cuda")
    checked = 0
    many = T.kernels(64)           # as the override above
    for name, kernel in [(n, T.kernels()[n]) for n in ("occluded", "first_hit", "shadow_ray",
                                                       "ao_ray")] + \
            [(n + " (many rays)", many[n]) for n in ("shadow_ray", "ao_ray")]:
        for sig in kernel.overloads:
            try:
                code = kernel.inspect_sass(sig)
            except Exception as exc:  # noqa: BLE001 - no nvdisasm on this machine
                pytest.skip(f"no machine code to read here ({str(exc)[:100]})")
            assert lint.check_walk(code) == [], name
            assert lint.back_edges(code), f"{name}: no loop found (the parser is broken)"
            if "many" in name:
                assert kernel.overloads[sig].regs_per_thread <= 64, name
            checked += 1
    assert checked >= 6
