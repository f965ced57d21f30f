"""Converters: trimesh VoxelGrid (same world placement), open3d, dense torch
tensors in Kaolin's (B, X, Y, Z) layout.  Tests of libraries not installed
skip; the CUDA ones need a GPU (``-m cuda``)."""

import importlib.util

import numpy as np
import pytest

import hivox
from hivox.io import convert


HAVE_TRIMESH = importlib.util.find_spec("trimesh") is not None
HAVE_TORCH = importlib.util.find_spec("torch") is not None
HAVE_O3D = importlib.util.find_spec("open3d") is not None


def _grid(rng, shape=(5, 7, 37), origin=(0.5, -1.0, 2.0), pitch=(0.1, 0.2, 0.3)):
    return hivox.BitGrid.from_dense(rng.random(shape) < 0.4, origin=origin, pitch=pitch)


@pytest.mark.skipif(not HAVE_TRIMESH, reason="trimesh not installed")
def test_trimesh_round_trip_keeps_placement(rng):
    g = _grid(rng)
    vg = g.to_trimesh()
    np.testing.assert_array_equal(vg.transform, g.transform)
    np.testing.assert_array_equal(np.asarray(vg.matrix), g.to_dense())
    # trimesh's points are the voxel centres in world space
    np.testing.assert_allclose(np.sort(vg.points, axis=0), np.sort(g.points(), axis=0), atol=1e-12)
    back = hivox.from_trimesh_voxels(vg)
    assert back.shape == g.shape
    np.testing.assert_array_equal(back.to_dense(), g.to_dense())
    np.testing.assert_allclose(back.origin, g.origin, atol=1e-12)
    np.testing.assert_allclose(back.pitch, g.pitch, atol=1e-15)


@pytest.mark.skipif(not HAVE_TRIMESH, reason="trimesh not installed")
def test_from_trimesh_voxelized_mesh_contains_its_points():
    import trimesh
    vg = trimesh.creation.icosphere(subdivisions=2).voxelized(0.1)
    g = hivox.from_trimesh_voxels(vg)
    assert g.count() == int(np.asarray(vg.matrix).sum())
    assert g.contains(vg.points).all()


@pytest.mark.skipif(not HAVE_TRIMESH, reason="trimesh not installed")
def test_from_trimesh_negative_scale_flips_and_keeps_world_points(rng):
    import trimesh
    dense = rng.random((4, 3, 5)) < 0.5
    m = np.diag([-0.5, 0.25, 2.0, 1.0])
    m[:3, 3] = [3.0, -1.0, 0.0]
    vg = trimesh.voxel.VoxelGrid(dense, transform=m)
    g = hivox.from_trimesh_voxels(vg)
    np.testing.assert_allclose(np.sort(g.points(), axis=0), np.sort(vg.points, axis=0), atol=1e-12)
    np.testing.assert_array_equal(g.pitch, [0.5, 0.25, 2.0])


@pytest.mark.skipif(not HAVE_TRIMESH, reason="trimesh not installed")
def test_from_trimesh_rejects_rotation_and_other_types():
    import trimesh
    m = np.eye(4)
    m[:3, :3] = trimesh.transformations.rotation_matrix(0.3, [0, 0, 1])[:3, :3]
    vg = trimesh.voxel.VoxelGrid(np.ones((2, 2, 2), bool), transform=m)
    with pytest.raises(ValueError, match="axis-aligned"):
        hivox.from_trimesh_voxels(vg)
    with pytest.raises(TypeError, match="VoxelGrid"):
        hivox.from_trimesh_voxels(np.ones((2, 2, 2)))


# --------------------------------------------------------------------- torch

@pytest.mark.skipif(not HAVE_TORCH, reason="torch not installed")
def test_to_torch_batch_layout_and_round_trip(rng):
    import torch
    grids = [_grid(rng) for _ in range(3)]
    t = hivox.to_torch(grids)
    assert t.shape == (3, 5, 7, 37) and t.dtype == torch.bool
    for b, g in enumerate(grids):
        np.testing.assert_array_equal(t[b].numpy(), g.to_dense())
    f = grids[0].to_torch(dtype=torch.float32)
    assert f.shape == (1, 5, 7, 37) and f.dtype == torch.float32
    back = convert.from_torch(t, origin=grids[0].origin, pitch=grids[0].pitch)
    assert isinstance(back, list) and back[1].same_placement(grids[1])
    assert all(a == b for a, b in zip(back, grids))


@pytest.mark.skipif(not HAVE_TORCH, reason="torch not installed")
def test_to_torch_word_boundaries_and_high_bit(rng):
    dense = np.zeros((2, 2, 64), bool)
    dense[0, 0, 31] = dense[1, 1, 32] = dense[0, 1, 63] = dense[1, 0, 0] = True
    g = hivox.BitGrid.from_dense(dense)
    np.testing.assert_array_equal(hivox.to_torch(g)[0].numpy(), dense)


@pytest.mark.skipif(not HAVE_TORCH, reason="torch not installed")
def test_to_torch_errors(rng):
    with pytest.raises(ValueError, match="share one shape"):
        hivox.to_torch([_grid(rng), _grid(rng, shape=(2, 2, 2))])
    with pytest.raises(ValueError, match="at least one"):
        hivox.to_torch([])
    with pytest.raises(TypeError, match=r"grids\[1\]"):
        hivox.to_torch([_grid(rng), "x"])
    import torch
    with pytest.raises(ValueError, match="`tensor`"):
        convert.from_torch(torch.zeros(2, 2))


def test_missing_optional_library_says_how_to_install(monkeypatch, rng):
    import builtins
    real = builtins.__import__

    def fake(name, *a, **k):
        if name in ("torch", "open3d", "cupy"):
            raise ImportError(name)
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", fake)
    g = _grid(rng, pitch=0.1)
    with pytest.raises(ImportError, match="pip install torch"):
        hivox.to_torch(g)
    with pytest.raises(ImportError, match="pip install open3d"):
        g.to_open3d()
    with pytest.raises(ImportError, match="pip install cupy"):
        g.to_cupy()


@pytest.mark.skipif(not HAVE_O3D, reason="open3d not installed")
def test_open3d_round_trip(rng):
    g = _grid(rng, pitch=0.25)
    vg = g.to_open3d()
    np.testing.assert_allclose(vg.origin, g.origin)
    assert vg.voxel_size == pytest.approx(0.25)
    assert convert.from_open3d(vg, shape=g.shape) == g


def test_open3d_needs_cubic_voxels(rng):
    with pytest.raises(ValueError, match="one voxel_size"):
        _grid(rng).to_open3d()


# ---------------------------------------------------------------- on the GPU

@pytest.mark.cuda
@pytest.mark.gpu
@pytest.mark.skipif(not HAVE_TORCH, reason="torch not installed")
def test_to_torch_cuda_stays_on_the_gpu(rng):
    import torch
    if not torch.cuda.is_available():
        pytest.skip("this torch has no CUDA")
    g = _grid(rng, shape=(9, 5, 70))
    gc = g.to("cuda")
    t = gc.to_torch()
    assert t.device.type == "cuda"
    np.testing.assert_array_equal(t[0].cpu().numpy(), g.to_dense())
    back = convert.from_torch(t[0], origin=g.origin, pitch=g.pitch)
    assert back.device.startswith("cuda") and back.to("cpu") == g


@pytest.mark.cuda
@pytest.mark.gpu
def test_to_cupy_cuda(rng):
    cp = pytest.importorskip("cupy")
    g = _grid(rng, shape=(9, 5, 70))
    a = convert.to_cupy([g.to("cuda"), g])
    assert a.shape == (2, 9, 5, 70)
    np.testing.assert_array_equal(cp.asnumpy(a[0]), g.to_dense())
    np.testing.assert_array_equal(cp.asnumpy(a[1]), g.to_dense())
