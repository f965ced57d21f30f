"""The CUDA kernels of the ray queries and the shadow renderer, executed by
the numba-cuda simulator in a separate process (``NUMBA_ENABLE_CUDASIM=1``
with ``NUMBA_DISABLE_JIT=1``, so the shared njit bodies run as Python) on
tiny inputs with tiny thread blocks (8 threads: every launch spans several
blocks).  Each kernel's answers must equal the reference's and the CPU
drivers' (which run as Python too in that process).

A second child compiles the real CUDA kernels to PTX for sm_90 with
numba-cuda's NVVM (no GPU needed: the simulator cannot catch CUDA typing
errors) and checks they need no local-memory arrays and contain no fused
multiply-add in float64 (so the GPU rounds as the CPU does).

Run directly (``python tests/test_trace_cuda_sim.py [--ptx]``) it is a child.
"""

import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def test_cuda_kernels_in_simulator():
    pytest.importorskip("numba.cuda")
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1", NUMBA_DISABLE_JIT="1", HIVOX_JIT_CACHE="0")
    src = os.path.join(os.path.dirname(HERE), "src")
    env["PYTHONPATH"] = os.pathsep.join([src, HERE, env.get("PYTHONPATH", "")])
    res = subprocess.run([sys.executable, os.path.abspath(__file__)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    assert "ALL OK" in res.stdout


def test_cuda_kernels_compile_to_ptx():
    pytest.importorskip("numba.cuda")
    env = dict(os.environ, HIVOX_JIT_CACHE="0")
    env.pop("NUMBA_ENABLE_CUDASIM", None)
    src = os.path.join(os.path.dirname(HERE), "src")
    env["PYTHONPATH"] = os.pathsep.join([src, HERE, env.get("PYTHONPATH", "")])
    res = subprocess.run([sys.executable, os.path.abspath(__file__), "--ptx"], env=env,
                         capture_output=True, text=True, timeout=900)
    if "NO NVVM" in res.stdout:
        pytest.skip("numba-cuda cannot find its NVVM/NVRTC libraries here "
                    "(pip install 'hivox[cuda]')")
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    assert "ALL OK" in res.stdout


def _ptx_child():
    """Compile every ray/renderer kernel for compute capability 9.0."""
    import re

    from numba import cuda
    from numba import types as t
    import numba.cuda.dispatcher as dispatcher

    class _Device:                    # device functions ask the current device for its
        compute_capability = (9, 0)   # compute capability; there is no GPU here
    dispatcher.get_current_device = lambda: _Device()
    from hivox.backends import trace_cuda as TC
    TC._strict_fp()

    def A(dt, nd):
        return t.Array(dt, nd, "C")
    P, M, F1, F2, I = A(t.uint32, 1), A(t.int64, 2), A(t.float64, 1), A(t.float64, 2), t.int64
    sigs = {
        "occluded": (TC._occluded_k, (P, M, I, I, I, F1, F1, F2, F2, A(t.boolean, 1))),
        "first_hit": (TC._first_hit_k, (P, M, I, I, I, F1, F1, F2, F2, F1, F1, A(t.int64, 2))),
        "raster": (TC._raster_k, (F1, F2, A(t.int64, 2), A(t.float64, 3), A(t.float32, 2),
                                  t.float32, I, A(I, 1), A(I, 1), A(I, 1), A(I, 1), A(I, 1), I, I)),
        "setup": (TC._setup_k, (F1, F1, F2, A(I, 2), A(t.float64, 3), A(t.uint8, 3), F2, A(I, 1),
                                F1, F1, F1, I, I, I, F2, A(t.float32, 2), A(t.float32, 1),
                                A(t.int32, 1))),
        "rays": (TC._rays_k, (P, M, I, I, I, F1, F1, I, F2, A(t.float32, 1), A(t.int32, 1), I, I)),
        "finish": (TC._finish_k, (I, F2, A(t.float32, 2), A(t.float32, 1), A(t.int32, 1))),
        "rays_pixel": (TC._rays_pixel_k, (P, M, I, I, I, F1, F1, I, F2, A(t.float32, 2),
                                          A(t.float32, 1), I, I)),
    }
    for name, (fn, sig) in sigs.items():
        try:
            ptx, _ = cuda.compile_ptx(fn, sig, cc=(9, 0))
        except Exception as exc:  # noqa: BLE001 - tell a missing toolchain from a real failure
            text = f"{type(exc).__name__} {exc}".lower()
            if any(key in text for key in ("nvvm", "nvrtc", "dynamiclibnotfound")):
                print("NO NVVM", exc)
                return
            raise
        local = re.findall(r"\.local\s[^\n]*", ptx)
        assert not local, (name, local[:3])
        assert "fma.rn.f64" not in ptx, f"{name}: float64 FMA contraction is on"
        print(name, "ok", len(ptx), "chars of PTX", flush=True)
    print("ALL OK")


def _child():
    import numpy as np
    from numba import cuda

    import hivox
    import ref_trace as R
    from hivox import trace
    from hivox.backends import trace_cpu, trace_cuda
    from hivox.grid import BitGrid
    from hivox.hierarchy import Hierarchy

    assert cuda.is_available()
    trace_cuda.THREADS = 8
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
        occ_gpu = trace_cuda.occluded(p_gpu, o, e, threads=8)
        occ_cpu = trace_cpu.occluded(p_cpu, o, e)
        np.testing.assert_array_equal(occ_gpu, occ_cpu)
        np.testing.assert_array_equal(occ_gpu[rob], ref[rob])
        d = e - o
        d[1] = (-0.0, -0.0, 1.0)       # the notorious -0 components
        d[4] = (1e-9, -1e-9, 0.5)
        tm = np.full(n, 1.0)
        tm[7] = np.inf
        t_gpu, v_gpu = trace_cuda.first_hit(p_gpu, o, d, tm, threads=8)
        t_cpu, v_cpu = trace_cpu.first_hit(p_cpu, o, d, tm)
        np.testing.assert_array_equal(t_gpu, t_cpu)
        np.testing.assert_array_equal(v_gpu, v_cpu)
        t_ref, _ = R.box_hits(dense, gu(o), d / g.pitch, tm)
        ok = R.robust(dense, gu(o), d / g.pitch, tm)
        np.testing.assert_allclose(t_gpu[ok], t_ref[ok], rtol=0, atol=1e-9)
        assert ok.sum() > 0.9 * n
        print("queries", traversal, int(occ_gpu.sum()), "hits ok", flush=True)

    # a hierarchy whose words already live on the device: the on-device pack
    dev_levels = [BitGrid(cuda.to_device(lv.words), lv.shape, lv.origin, lv.pitch, device="cuda:0")
                  for lv in h.levels]
    hd = Hierarchy(dev_levels[0], dev_levels, dev_levels[:1])
    p_dev = trace.pack(hd, "hierarchical")
    np.testing.assert_array_equal(np.asarray(p_dev.pyr.copy_to_host()),
                                  np.asarray(trace.pack(h, "hierarchical", "cpu").pyr))
    np.testing.assert_array_equal(trace_cuda.occluded(p_dev, o, e, threads=8), occ_cpu)
    print("device pack ok", flush=True)

    # the renderer: visibility buffer and shadow pass, CUDA vs CPU
    from hivox import shadows
    v, f = hivox.scenes.spheres(n=2, slices=5, stacks=4, radius=0.08, spacing=0.2, amplitude=0.1)
    grid = hivox.voxelize(v, f, resolution=12)
    kw = dict(image_size=(13, 9), grid=grid, bias=1.0)
    sc_cpu = shadows.ShadowScene((v, f), device="cpu", **kw)
    sc_gpu = shadows.ShadowScene((v, f), device="cuda", **kw)
    k_cpu = sc_cpu.rasterize()
    k_gpu = sc_gpu.rasterize().copy_to_host()
    np.testing.assert_array_equal(k_gpu, k_cpu)
    assert (k_cpu != shadows.np.iinfo(np.int64).max).sum() > 20
    img_c, vis_c = sc_cpu.shade(k_cpu, 3, seed=1)
    for mapping in trace_cuda.MAPPINGS:       # a thread per ray, a thread per pixel
        img_g, vis_g = sc_gpu.shade(cuda.to_device(k_cpu), 3, seed=1, threads=8, mapping=mapping)
        np.testing.assert_array_equal(vis_g.copy_to_host(), vis_c)
        np.testing.assert_array_equal(img_g.copy_to_host(), img_c)
    print("renderer ok", int((vis_c >= 0).sum()), "pixels", flush=True)
    print("ALL OK")


if __name__ == "__main__":
    _ptx_child() if "--ptx" in sys.argv else _child()
