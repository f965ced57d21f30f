"""CUDA backend on a real GPU (marked ``cuda``, skipped cleanly without one):

    python -m pytest tests -m cuda

CPU and CUDA results are compared word for word: the paper's three scenes
at 128^3 and 256^3 with every method (the tree's leaves alpha-tested for the
sampling methods), adversarial random meshes, points, lines, both pyramids;
GPU inputs (numba, PyTorch, CuPy: each only if installed), zero-copy
exports, ``out=`` reuse, a dynamic frame, and the 2048^3 grid.

Without a GPU this file still checks the failure message, that importing
hivox does not import numba-cuda, and the DLPack writer and reader; the
compiled kernels' code is checked by tests/test_ptx.py.
"""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

import hivox
from hivox import scenes

from adversarial import BOX, adversarial_meshes
from conftest import cuda_available

HERE = os.path.dirname(os.path.abspath(__file__))
METHODS = ("conservative", "paper", "single-axis")
HAS_GPU = cuda_available()
gpu = pytest.mark.gpu          # a real GPU: full-size inputs, compiled-code checks


def cpu_twin(g, v, f, **kw):
    """The CPU voxelization of (v, f) into a grid placed exactly like g."""
    return hivox.voxelize(v, f, out=hivox.BitGrid.empty(g.shape, g.origin, g.pitch), **kw)


def _env():
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(HERE), "src")
    if os.path.isdir(os.path.join(src, "hivox")):
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    return env


# ------------------------------------------------------- without a GPU

def test_import_hivox_does_not_import_numba_cuda():
    code = "import sys, hivox; sys.exit('numba.cuda' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], env=_env()).returncode == 0


@pytest.mark.skipif(HAS_GPU, reason="a GPU is present")
def test_missing_gpu_fails_at_the_call_with_the_install_hint():
    v, f = scenes.spheres(n=1)
    with pytest.raises((ImportError, RuntimeError), match=r"pip install 'hivox\[cuda\]'"):
        hivox.voxelize(v, f, resolution=8, device="cuda")
    with pytest.raises((ImportError, RuntimeError), match=r"pip install 'hivox\[cuda\]'"):
        hivox.BitGrid.empty((4, 4, 4), device="cuda:0")


class _HostExport:
    """Host memory exported through hivox's DLPack writer (device type CPU):
    the same code path as the GPU words, checkable with NumPy alone."""

    def __init__(self, a):
        self.a = a

    def __dlpack__(self, stream=None, **kw):
        from hivox.backends.cuda import dlpack as D
        return D.export_capsule(self.a.ctypes.data, self.a.shape,
                                self.a.strides if not self.a.flags.c_contiguous else None,
                                self.a.dtype, D.KDL_CPU, 0, self)

    def __dlpack_device__(self):
        return (1, 0)


def test_dlpack_export_is_zero_copy_and_keeps_its_owner_alive():
    import gc
    import weakref
    from hivox.backends.cuda import dlpack as D
    a = np.arange(2 * 3 * 5, dtype=np.uint32).reshape(2, 3, 5)
    for source in (a, a[:, ::2, 1:]):
        owner = _HostExport(source)
        b = np.from_dlpack(owner)
        assert b.ctypes.data == source.ctypes.data and b.strides == source.strides
        np.testing.assert_array_equal(b, source)
        alive = weakref.ref(owner)
        del owner
        gc.collect()
        assert alive() is not None          # the consumer still holds it
        del b
        gc.collect()
        assert alive() is None
    c = _HostExport(a).__dlpack__()          # never consumed: freed with the capsule
    del c
    gc.collect()
    assert not D._ALIVE


def test_dlpack_import_reads_a_producer_capsule():
    from hivox.backends.cuda import dlpack as D
    a = np.arange(12, dtype=np.float32).reshape(3, 4)[:, 1:]
    imp = D.Imported(a.__dlpack__())
    assert imp.shape == (3, 3) and imp.dtype == np.float32 and imp.device == (1, 0)
    assert imp.ptr == a.ctypes.data and imp.strides_bytes == a.strides
    imp.release()
    with pytest.raises(TypeError, match="dltensor"):
        D.Imported(a.__dlpack__(max_version=(1, 0)))    # versioned capsules are not read


# ------------------------------------------------------------ on a GPU

def _scene(name):
    if name == "tree":
        v, f, uv, tex = scenes.tree(return_texture=True)
        return v, f, uv, tex
    v, f = scenes.load(name)
    return v, f, None, None


def _alpha_kwargs(name, method, uv, tex):
    return dict(uv=uv, texture=tex) if name == "tree" and method != "conservative" else {}


@pytest.fixture(scope="module")
def scene_cache():
    return {}


def _get_scene(cache, name):
    if name not in cache:
        cache[name] = _scene(name)
    return cache[name]


@pytest.mark.cuda
@gpu
@pytest.mark.parametrize("resolution", [128, 256])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["spheres", "knot", "tree"])
def test_paper_scenes_match_cpu(scene_cache, name, method, resolution):
    from numba import cuda
    v, f, uv, tex = _get_scene(scene_cache, name)
    kw = _alpha_kwargs(name, method, uv, tex)
    a = hivox.voxelize(v, f, resolution=resolution, method=method, **kw)
    b = hivox.voxelize(v, f, resolution=resolution, method=method, device="cuda", **kw)
    print(f"{name} {method} {resolution}^3: {a.count()} voxels")
    assert a.count() > 0
    np.testing.assert_array_equal(b.to("cpu").words, a.words)
    # the same mesh as GPU arrays (checked and converted on the GPU)
    c = hivox.voxelize(cuda.to_device(v), cuda.to_device(f), resolution=resolution,
                       method=method, device="cuda", **kw)
    np.testing.assert_array_equal(c.to("cpu").words, a.words)


@pytest.mark.cuda
@gpu
def test_compiled_kernels_have_no_fma_contraction():
    """The kernels this process compiled (numba-cuda here, whatever its
    version) carry no float64 FMA: the strict-fp hook took effect."""
    from hivox.backends.cuda import voxelize as V
    v, f = scenes.knot(segments=40, sides=8)
    for method in METHODS:
        hivox.voxelize(v, f, resolution=64, method=method, device="cuda")
    checked = 0
    for kernels in V.compiled_triangle_kernels():
        for kernel in kernels:
            for sig, ptx in kernel.inspect_asm().items():
                assert "fma.rn.f64" not in ptx, f"{kernel.py_func.__name__}{sig} contracts FMAs"
                loose = re.findall(r"\b(?:add|sub|mul)(?:\.ftz)?(?:\.sat)?\.f(?:32|64)\b", ptx)
                assert not loose, f"{kernel.py_func.__name__}{sig}: {len(loose)} unrounded ops"
                checked += 1
    assert checked >= 3


@pytest.mark.cuda
@gpu
@pytest.mark.parametrize("method", METHODS)
def test_adversarial_random_meshes_match_cpu(method):
    """Vertices snapped to voxel faces and half-voxels, repeated indices
    (degenerate triangles, segments, points), slivers, huge triangles: where
    any difference in rounding (FMA contraction) would flip voxels."""
    for trial, v, f, res in adversarial_meshes():
        a = hivox.voxelize(v, f, bounds=BOX, resolution=res, method=method)
        b = hivox.voxelize(v, f, bounds=BOX, resolution=res, method=method, device="cuda")
        np.testing.assert_array_equal(b.to("cpu").words, a.words, err_msg=f"trial {trial}")


@pytest.mark.cuda
@gpu
def test_fused_rounding_case_matches_cpu():
    """The first voxel the GPU flipped (H100/H200, numba-cuda 0.30 with LTO):
    in grid units the row x = 14.5 crosses edge c-a at t = 0.8, and the depth
    15.75 + t * -15 is 3.75 with two roundings but 3.7499999999999996 fused,
    which moved a fragment at the voxel boundary z = 6 from voxel 5 to 6."""
    u = np.array([[17.0, 15.25, 0.75], [17.0, 5.5, 12.0], [4.5, 6.25, 15.75]])
    v = u * 0.125 - 1.0            # the grid of `bounds` below, 16^3
    f = np.array([[0, 1, 2]])
    box = [[-1.0] * 3, [1.0] * 3]
    for method in ("single-axis", "paper"):
        a = hivox.voxelize(v, f, bounds=box, resolution=16, method=method)
        b = hivox.voxelize(v, f, bounds=box, resolution=16, method=method, device="cuda")
        if method == "single-axis":   # (the paper's other projections set (14, 11, 6) too)
            assert a.to_dense()[14, 11, 5] and not a.to_dense()[14, 11, 6]
        np.testing.assert_array_equal(b.to("cpu").words, a.words)


@pytest.mark.cuda
@gpu
def test_huge_triangles_beside_small_ones_match_cpu():
    v, f = scenes.knot()
    ground = np.array([[-1.5, -1.5, -0.6], [1.5, -1.5, -0.6], [1.5, 1.5, -0.45], [-1.5, 1.5, -0.45]])
    v2 = np.r_[v, ground]
    f2 = np.r_[f, [[len(v), len(v) + 1, len(v) + 2], [len(v), len(v) + 2, len(v) + 3]]]
    for method in METHODS:
        a = hivox.voxelize(v2, f2, resolution=384, method=method)
        b = hivox.voxelize(v2, f2, resolution=384, method=method, device="cuda")
        np.testing.assert_array_equal(b.to("cpu").words, a.words)


@pytest.mark.cuda
@gpu
def test_points_and_lines_match_cpu():
    rng = np.random.default_rng(7)
    p = rng.uniform(-1, 1, (100000, 3))
    a = hivox.voxelize_points(p, resolution=(200, 100, 77))
    b = hivox.voxelize_points(p, resolution=(200, 100, 77), device="cuda")
    np.testing.assert_array_equal(b.to("cpu").words, a.words)
    s = rng.uniform(-1, 1, (3000, 2, 3))
    a = hivox.voxelize_lines(s, resolution=150)
    b = hivox.voxelize_lines(s, resolution=150, device="cuda")
    np.testing.assert_array_equal(b.to("cpu").words, a.words)


@pytest.mark.cuda
@gpu
@pytest.mark.parametrize("resolution", [128, (256, 200, 97)])
def test_hierarchy_matches_cpu(resolution):
    from hivox import _devices
    from hivox.backends.cuda import runtime as RT
    gpu = _devices.backend("cuda")
    v, f = scenes.knot()
    a = hivox.voxelize(v, f, resolution=resolution)
    b = hivox.voxelize(v, f, resolution=resolution, device="cuda")
    ha, hb = a.hierarchy(), b.hierarchy()
    for x, y in zip(ha.levels + ha.octree, hb.levels + hb.octree):
        np.testing.assert_array_equal(y.to("cpu").words, x.words)
    # the fused rebuild and the per-level kernels agree
    for g in hb.levels[1:] + hb.octree[1:]:
        gpu.clear(g.words)
    gpu.rebuild_hierarchy([g.words for g in hb.levels], [g.words for g in hb.octree])
    for x, y in zip(ha.levels + ha.octree, hb.levels + hb.octree):
        np.testing.assert_array_equal(y.to("cpu").words, x.words)
    for k in range(1, len(hb.levels)):
        RT.mip_xy(hb.levels[k - 1].words, hb.levels[k].words)
    for k in range(1, len(hb.octree)):
        RT.mip_xyz(hb.octree[k - 1].words, hb.octree[k].words)
    for x, y in zip(ha.levels + ha.octree, hb.levels + hb.octree):
        np.testing.assert_array_equal(y.to("cpu").words, x.words)


@pytest.mark.cuda
@gpu
def test_out_reuses_buffers_and_matches_fresh_grids():
    from numba import cuda
    from hivox.backends.cuda import runtime as RT
    v, f = scenes.knot()
    dv, df = cuda.to_device(v), cuda.to_device(f)
    g = hivox.voxelize(dv, df, resolution=128, device="cuda", method="paper")
    ptr = g.words.__cuda_array_interface__["data"][0]
    h = g.hierarchy()
    level_ptrs = [x.words.__cuda_array_interface__["data"][0] for x in h.levels + h.octree]
    buffers = None
    for step in range(4):
        moved = v * (1.0 - 0.05 * step) + 0.01 * step
        dv.copy_to_device(moved)
        r = hivox.voxelize(dv, df, out=g, device="cuda", method="paper")
        h.rebuild()
        assert r is g and g.words.__cuda_array_interface__["data"][0] == ptr
        assert [x.words.__cuda_array_interface__["data"][0] for x in h.levels + h.octree] == level_ptrs
        now = {k: b.__cuda_array_interface__["data"][0] for k, b in RT.get_device(0).buffers.items()}
        if buffers is not None:
            assert now == buffers          # no reallocation after the first call
        buffers = now
        ref = cpu_twin(g, moved, f, method="paper")
        np.testing.assert_array_equal(g.to("cpu").words, ref.words)
        href = ref.hierarchy()
        for x, y in zip(href.levels + href.octree, h.levels + h.octree):
            np.testing.assert_array_equal(y.to("cpu").words, x.words)


@pytest.mark.cuda
@gpu
def test_gpu_input_errors_are_raised_before_the_grid_is_touched():
    from numba import cuda
    v, f = scenes.knot(segments=60, sides=8)
    g = hivox.voxelize(v, f, resolution=32, device="cuda")
    before = g.to("cpu").words.copy()
    bad = v.copy()
    bad[123, 2] = np.inf
    with pytest.raises(ValueError, match=r"`vertices` must be finite, but row 123"):
        hivox.voxelize(cuda.to_device(bad), cuda.to_device(f), out=g, device="cuda")
    with pytest.raises(ValueError, match=r"`faces` holds vertex index"):
        hivox.voxelize(cuda.to_device(v), cuda.to_device(f + 1), out=g, device="cuda")
    np.testing.assert_array_equal(g.to("cpu").words, before)


@pytest.mark.cuda
@gpu
def test_torch_interop_zero_copy():
    torch = pytest.importorskip("torch")
    if not torch.cuda.is_available():
        pytest.skip("torch has no CUDA")
    v, f = scenes.knot()
    ref = hivox.voxelize(v, f, resolution=128)
    tv = torch.as_tensor(v, device="cuda")
    for tf in (torch.as_tensor(f, device="cuda"), torch.as_tensor(f.astype(np.int32), device="cuda")):
        g = hivox.voxelize(tv, tf, resolution=128, device="cuda")
        np.testing.assert_array_equal(g.to("cpu").words, ref.words)
    # float32 vertices: the same as the CPU given the same float32 values
    g32 = hivox.voxelize(tv.float(), tf, resolution=128, device="cuda")
    np.testing.assert_array_equal(g32.to("cpu").words,
                                  hivox.voxelize(v.astype(np.float32), f, resolution=128).words)
    t = torch.from_dlpack(g.words)
    assert t.data_ptr() == g.words.__cuda_array_interface__["data"][0]
    assert tuple(t.shape) == g.words.shape and t.dtype == torch.uint32
    np.testing.assert_array_equal(t.view(torch.int32).cpu().numpy().view(np.uint32), ref.words)
    # a consumer on its own (non-default) stream
    s = torch.cuda.Stream()
    with torch.cuda.stream(s):
        t2 = torch.from_dlpack(g.words)
        total = int(t2.view(torch.int32).sum())
    assert total == int(ref.words.view(np.int32).sum())
    try:
        t3 = torch.as_tensor(g.words, device="cuda")      # __cuda_array_interface__
    except TypeError:   # torch builds whose CUDA-array-interface import lacks uint32
        t3 = torch.as_tensor(g.words.view(np.int32), device="cuda")
    assert t3.data_ptr() == t.data_ptr()


@pytest.mark.cuda
@gpu
def test_cupy_interop_zero_copy():
    cp = pytest.importorskip("cupy")
    v, f = scenes.spheres()
    ref = hivox.voxelize(v, f, resolution=128)
    g = hivox.voxelize(cp.asarray(v), cp.asarray(f), resolution=128, device="cuda")
    np.testing.assert_array_equal(g.to("cpu").words, ref.words)
    w = cp.asarray(g.words)
    assert w.data.ptr == g.words.__cuda_array_interface__["data"][0]
    np.testing.assert_array_equal(cp.asnumpy(w), ref.words)
    w2 = cp.from_dlpack(g.words)
    assert w2.data.ptr == w.data.ptr


@pytest.mark.cuda
@gpu
def test_words_roundtrip_and_count():
    v, f = scenes.knot()
    a = hivox.voxelize(v, f, resolution=200)
    b = a.to("cuda")
    assert b.count() == a.count()
    assert b.to("cpu") == a
    assert b.copy().to("cpu") == a


@pytest.mark.cuda
@gpu
def test_dynamic_frame_deformed_on_the_gpu():
    from numba import cuda
    from hivox.backends.cuda import runtime as RT
    v, f = scenes.knot()
    base = cuda.to_device(v)
    moved = cuda.device_array_like(base)

    @cuda.jit
    def wobble(src, dst, t):
        i = cuda.grid(1)
        if i < src.shape[0]:
            dst[i, 0] = src[i, 0]
            dst[i, 1] = src[i, 1]
            dst[i, 2] = src[i, 2] + 0.1 * src[i, 0] * t

    wobble[(len(v) + 127) // 128, 128](base, moved, 0.5)
    g = hivox.BitGrid.empty((160, 160, 160), origin=(-1.2, -1.2, -1.2), pitch=2.4 / 160,
                            device="cuda")
    h = g.hierarchy()
    hivox.voxelize(moved, cuda.to_device(f), out=g, device="cuda")
    h.rebuild()
    host_moved = moved.copy_to_host()
    ref = cpu_twin(g, host_moved, f)
    np.testing.assert_array_equal(g.to("cpu").words, ref.words)
    href = ref.hierarchy()
    for x, y in zip(href.levels + href.octree, h.levels + h.octree):
        np.testing.assert_array_equal(y.to("cpu").words, x.words)
    RT.synchronize()


@pytest.mark.cuda
@gpu
def test_2048_cubed_knot_fits_and_voxelizes():
    v, f = scenes.knot()
    g = hivox.voxelize(v, f, resolution=2048, device="cuda")
    assert g.words.nbytes == 2048 * 2048 * 64 * 4      # 1 GiB of words
    n = g.count()
    print(f"knot at 2048^3: {n} voxels")
    assert n > 0
    h = g.hierarchy()
    assert h.octree[-1].count() == 1
    ref = hivox.voxelize(v, f, resolution=2048)
    assert ref.count() == n
    np.testing.assert_array_equal(g.to("cpu").words, ref.words)
