"""Ambient occlusion (hivox.ao): the hemisphere sampling, analytic
configurations, and agreement with Embree on the same rays."""

import numpy as np
import pytest

import hivox
from hivox.rendering import ao
from hivox.grid import BitGrid


def test_hemisphere_directions_are_cosine_weighted_and_deterministic():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(500, 3))
    n[0] = (0, 0, -1.0)                   # the frame's special case
    n[1] = (0, 0, 1.0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = ao.hemisphere_directions(n, 16, seed=3)
    assert d.shape == (500 * 16, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    cos = np.sum(d * np.repeat(n, 16, axis=0), axis=1)
    assert cos.min() >= 0.0
    # cosine-weighted: E[cos] = 2/3, E[cos^2] = 1/2
    assert abs(cos.mean() - 2 / 3) < 0.01 and abs((cos ** 2).mean() - 0.5) < 0.01
    np.testing.assert_array_equal(d, ao.hemisphere_directions(n, 16, seed=3))
    assert not np.array_equal(d, ao.hemisphere_directions(n, 16, seed=4))


def test_ao_pass_is_occluded_on_its_segments(device):
    """Every pixel's ambient visibility is exactly the escaping fraction of
    its own segments (the renderer's, bit for bit, in grid units) as
    hivox.occluded answers them; the segments are cosine-weighted
    hemisphere rays of ``max_distance``; CUDA renders the CPU's image."""
    v, f = hivox.scenes.spheres(n=3, slices=6, stacks=5, radius=0.08, spacing=0.2, amplitude=0.2)
    kw = dict(rays=5, seed=3, resolution=16, image_size=(24, 18), max_distance=0.3)
    img, info = ao.ambient_occlusion((v, f), device=device, return_info=True, **kw)
    sc = info["scene"]
    pixels, points, normals, starts, ends = sc.ao_rays(sc.keys, 5, seed=3)
    occ = hivox.occluded(sc.unit_grid(), starts, ends)
    vis = 1.0 - occ.reshape(-1, 5).mean(axis=1)
    np.testing.assert_allclose(info["ao"].reshape(-1)[pixels], vis, rtol=0, atol=1e-7)
    assert 0.05 < occ.mean() < 0.95
    g = info["grid"]
    seg = (ends - starts) * g.pitch                      # world units
    np.testing.assert_allclose(np.linalg.norm(seg, axis=1), 0.3, rtol=1e-12)
    assert np.all(np.sum(seg * normals, axis=1) >= 0)   # the camera-facing hemisphere
    np.testing.assert_allclose(g.origin + starts * g.pitch,
                               points + sc.bias_world * normals, rtol=0, atol=1e-12)
    assert info["rays"] == 5 * len(pixels)
    if device != "cpu":
        np.testing.assert_array_equal(img, ao.ambient_occlusion((v, f), **kw))


def test_occlusion_in_analytic_configurations():
    # a floor slab (z in [0, 1)) with a wall along x = 10 (x in [10, 11))
    A = np.zeros((20, 20, 12), bool)
    A[:, :, 0] = True
    A[10, :, :] = True
    g = BitGrid.from_dense(A)
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    pts = np.array([[4.5, 10.0, 1.0],      # open floor: nothing above within reach
                    [9.999, 10.0, 1.0],    # at the foot of the wall: half the sky
                    [4.5, 10.0, 1.0]])
    vis = ao.occlusion(g, pts[:2], up[:2], rays=256, max_distance=3.0, bias=0.01, seed=1)
    assert vis[0] == 1.0
    # cosine-weighted directions towards +x are exactly half of them
    assert abs(vis[1] - 0.5) < 0.05
    # facing the wall half a voxel away, rays 3 long: only those with
    # cos < 0.49 / 3 miss it, a fraction 0.163^2 = 2.7% of cosine-weighted rays
    vis = ao.occlusion(g, [[9.5, 10.0, 6.0]], [[1.0, 0.0, 0.0]], rays=256, max_distance=3.0,
                       bias=0.01)
    assert vis[0] <= 0.06
    # the default bias (2 voxels) jumps over a 1-voxel wall: light leaking, documented
    assert ao.occlusion(g, [[9.5, 10.0, 6.0]], [[1.0, 0.0, 0.0]], max_distance=3.0)[0] == 1.0


def test_matches_embree_on_the_same_rays():
    r = ao.compare_with_embree("knot", rays=8, resolution=64, image_size=(64, 48))
    assert r["rays"] == 8 * r["pixels"] and r["pixels"] > 1000
    # voxels are conservative: what they miss (occluders within the bias) is rare
    assert r["agreement"] >= 0.97
    assert r["exact_only"] <= 0.005
    assert r["ao_mae"] <= 0.03


def test_ambient_occlusion_image():
    img, info = ao.ambient_occlusion("spheres", rays=4, resolution=48, image_size=(48, 36),
                                     return_info=True, seed=2)
    assert img.shape == (36, 48, 3) and img.dtype == np.float32
    a = info["ao"]
    covered = a >= 0
    assert covered.any() and (~covered).any()
    assert a[covered].min() >= 0 and a[covered].max() <= 1 and a[covered].min() < 0.9
    # background pixels are the background colour, untouched
    bg = img[~covered]
    np.testing.assert_allclose(bg, bg[0][None, :].repeat(len(bg), 0))
    assert info["rays"] == 4 * covered.sum()
    again = ao.ambient_occlusion("spheres", rays=4, resolution=48, image_size=(48, 36), seed=2)
    np.testing.assert_array_equal(img, again)


def test_render_grid_ao_and_cli(tmp_path):
    from hivox.cli import main
    from hivox.rendering.preview import render
    g = hivox.voxelize(*hivox.scenes.knot(segments=48, sides=10), resolution=24)
    plain = render(g, size=40, method="trace")
    np.testing.assert_array_equal(ao.render_grid_ao(g, size=40, strength=0.0), plain)
    dark = ao.render_grid_ao(g, size=40, rays=8)
    assert dark.dtype == np.uint8 and (dark <= plain).all() and (dark < plain).any()
    hivox.save(g, tmp_path / "k.npz")
    out = tmp_path / "k_ao.png"
    assert main(["render", str(tmp_path / "k.npz"), "-o", str(out), "--ao", "--ao-rays", "4",
                 "--size", "32"]) == 0
    assert out.stat().st_size > 100


def test_bad_arguments():
    g = BitGrid.empty((2, 2, 2))
    with pytest.raises(ValueError, match="`rays`"):
        ao.occlusion(g, [[0, 0, 0]], [[0, 0, 1]], rays=0)
    with pytest.raises(ValueError, match="`max_distance`"):
        ao.occlusion(g, [[0, 0, 0]], [[0, 0, 1]], max_distance=-1)
    with pytest.raises(ValueError, match="same shape"):
        ao.occlusion(g, [[0, 0, 0]], [[0, 0, 1], [0, 0, 1]])
    with pytest.raises(TypeError, match="`grid`"):
        ao.render_grid_ao(np.zeros((2, 2, 2)))
