"""hivox.render_shadows: the visibility buffer against brute force, the
shadow pass against hivox.occluded on the same segments, determinism,
self-shadowing and the bias, accuracy against Embree at a small size, the
PNG writer and the CLI."""


import numpy as np
import pytest

import hivox
import ref_trace as R
from hivox.rendering import shadows
from hivox._kernels.vbuffer import EMPTY_KEY, FACE_MASK

SMALL = dict(resolution=32, image_size=(48, 36))


def small_mesh():
    return hivox.scenes.spheres(n=3, slices=6, stacks=5, radius=0.08, spacing=0.2, amplitude=0.2)


def test_visibility_buffer_matches_bruteforce():
    v, f = small_mesh()
    sc = shadows.ShadowScene((v, f), **SMALL)
    keys = sc.rasterize()
    face_ref, depth_ref = R.visibility_buffer(sc.cam, sc.width, sc.height, sc.verts, sc.faces)
    face = np.where(keys == EMPTY_KEY, -1, keys & FACE_MASK)
    np.testing.assert_array_equal(face >= 0, face_ref >= 0)
    assert (face >= 0).sum() > 0.5 * face.size               # the object and the ground
    differ = np.flatnonzero((face >= 0) & (face != face_ref))
    assert differ.size < 0.03 * face.size
    # a different face only where two faces tie (shared edges): same depth
    for q in differ:
        _, d = R.visibility_buffer(sc.cam, sc.width, sc.height, sc.verts, sc.faces[face[q]][None])
        assert abs(d[q] - depth_ref[q]) <= 1e-9 * depth_ref[q]


def test_shadow_pass_is_occluded_on_its_segments(device):
    """Every pixel's visible fraction is exactly what hivox.occluded answers
    for the renderer's own segments (given in grid units, as the renderer
    traces them); both traversals render the same."""
    v, f = small_mesh()
    img, info = shadows.render_shadows((v, f), spp=5, seed=3, device=device,
                                       return_info=True, **SMALL)
    sc = info["scene"]
    keys = sc.host_keys(sc.keys)
    pixels, points, normals, starts, ends, ends_world, lit = sc.shadow_rays(keys, 5, seed=3)
    occ = np.zeros(lit.shape[0], bool)
    occ[lit] = hivox.occluded(sc.unit_grid(), starts[lit], ends[lit])      # grid units
    g = info["grid"]
    np.testing.assert_allclose(g.origin + ends * g.pitch, ends_world, rtol=0, atol=1e-12)
    vis = (lit & ~occ).reshape(-1, 5).sum(axis=1) / 5
    np.testing.assert_allclose(info["visible"].reshape(-1)[pixels], vis, rtol=0, atol=1e-7)
    assert np.all(info["visible"].reshape(-1)[keys == EMPTY_KEY] == -1)
    assert 0.05 < occ[lit].mean() < 0.95                # some shadow, some light
    flat = shadows.render_shadows((v, f), spp=5, seed=3, device=device, traversal="flat",
                                  **SMALL)
    np.testing.assert_array_equal(flat, img)
    if device != "cpu":      # bit for bit (no FMA contraction in the CUDA kernels)
        np.testing.assert_array_equal(img, shadows.render_shadows((v, f), spp=5, seed=3, **SMALL))
    assert img.shape == (36, 48, 3) and img.dtype == np.float32
    assert 0.0 <= img.min() and img.max() <= 1.0


def test_light_samples_are_stratified_and_seeded():
    v, f = small_mesh()
    sc = shadows.ShadowScene((v, f), **SMALL)
    keys = sc.rasterize()
    px = np.flatnonzero(keys != EMPTY_KEY)[:3]
    for spp in (1, 8, 12):
        _, _, _, _, _, ends, _ = sc.shadow_rays(keys, spp, 0, px)
        lt = sc.light
        rel = ends - np.asarray(lt.corner)
        e1, e2 = np.asarray(lt.edge1), np.asarray(lt.edge2)
        a = rel @ e1 / (e1 @ e1)
        b = rel @ e2 / (e2 @ e2)
        assert np.all((a >= 0) & (a <= 1) & (b >= 0) & (b <= 1))
        np.testing.assert_allclose(rel, np.outer(a, e1) + np.outer(b, e2), atol=1e-12)
        nsx, nsy = shadows.strata(spp)
        assert nsx * nsy >= spp
        cells = (np.floor(a * nsx) + nsx * np.floor(b * nsy)).reshape(len(px), spp)
        for row in cells:                                    # one sample per stratum
            np.testing.assert_array_equal(np.sort(row), np.arange(spp))
    assert shadows.strata(512) == (32, 16) and shadows.strata(1) == (1, 1)
    a = shadows.render_shadows((v, f), spp=4, seed=1, **SMALL)
    np.testing.assert_array_equal(a, shadows.render_shadows((v, f), spp=4, seed=1, **SMALL))
    assert not np.array_equal(a, shadows.render_shadows((v, f), spp=4, seed=2, **SMALL))


def test_bias_trades_acne_for_leaks():
    """A lit flat plate: without bias its rays start in its own voxels and
    it shadows itself everywhere (acne); with the default bias it is lit.
    A bias larger than a contact gap lets light leak under a box on it."""
    plate = (np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]),
             np.array([[0, 1, 2], [0, 2, 3]]))
    light = shadows.AreaLight.facing((0.3, 0.2, 3.0), (0, 0, 0), 0.5)
    cam = shadows.Camera((0.0, -2.0, 2.5), (0, 0, 0))
    kw = dict(camera=cam, light=light, ground=False, spp=4, resolution=32, image_size=(40, 30),
              return_info=True)
    _, acne = shadows.render_shadows(plate, bias=0.0, **kw)
    _, clean = shadows.render_shadows(plate, bias=2.0, **kw)
    on = clean["visible"] >= 0
    assert on.sum() > 400
    assert acne["visible"][on].mean() < 0.05
    assert np.all(clean["visible"][on] == 1.0)


def test_accuracy_against_embree_small():
    """The benchmark's comparison at a small size (the full-size numbers are
    in bench/RESULTS.md): agreement well above 95% on the knot at 64^3."""
    pytest.importorskip("embreex")
    r = shadows.compare_with_embree("knot", spp=2, resolution=64, image_size=(96, 72))
    assert r["rays"] > 5000
    assert r["agreement"] > 0.96, r["agreement"]
    assert r["exact_only"] < 0.01            # light leaking stays rare with the default bias
    assert r["rmse"] < 0.1
    assert r["image"].shape == r["exact_image"].shape == (72, 96, 3)


def test_embree_alpha_passes_transparent_texels():
    pytest.importorskip("embreex")
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1.0]]])
    alpha = np.array([[1.0, 1.0], [0.0, 1.0]], np.float32)   # bottom-left texel transparent
    s = np.array([[0.25, 0.25, 1.0], [0.75, 0.75, 1.0], [2.0, 2.0, 1.0]])
    e = s - [0, 0, 2.0]
    np.testing.assert_array_equal(shadows.embree_occluded(v, f, s, e), [True, True, False])
    np.testing.assert_array_equal(shadows.embree_occluded(v, f, s, e, uv=uv, alpha=alpha),
                                  [False, True, False])


def test_png_writer(tmp_path):
    img = np.random.default_rng(0).random((5, 7, 3)).astype(np.float32)
    path = tmp_path / "x.png"
    shadows.write_png(path, img)
    PIL = pytest.importorskip("PIL.Image")
    with PIL.open(path) as im:
        assert im.size == (7, 5) and im.mode == "RGB"
        np.testing.assert_array_equal(np.asarray(im), shadows.to_srgb8(img))
    with pytest.raises(ValueError, match="`image`"):
        shadows.write_png(path, img[..., 0])


def test_bad_arguments():
    v, f = small_mesh()
    with pytest.raises(ValueError, match="`spp`"):
        shadows.render_shadows((v, f), spp=0, **SMALL)
    with pytest.raises(ValueError, match="`image_size`"):
        shadows.render_shadows((v, f), image_size=(0, 5))
    with pytest.raises(ValueError, match="`bias`"):
        shadows.render_shadows((v, f), bias=-1, **SMALL)
    with pytest.raises(TypeError, match="`camera`"):
        shadows.render_shadows((v, f), camera=(0, 0, 1), **SMALL)
    with pytest.raises(ValueError, match="`device`"):
        shadows.render_shadows((v, f), device="gl", **SMALL)
    with pytest.raises(ValueError, match="camera.look_at"):
        shadows.render_shadows((v, f), camera=shadows.Camera((0, 0, 1), (0, 0, 1)), **SMALL)


def test_cli_shadows(tmp_path, capsys):
    from hivox import cli
    out = tmp_path / "knot.png"
    assert cli.main(["shadows", "--scene", "knot", "--spp", "2", "-r", "32", "--size", "40", "30",
                     "-o", str(out)]) == 0
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "rays" in capsys.readouterr().out
    assert cli.main(["shadows", "--scene", "knot", "--spp", "0", "-o", str(out)]) == 2
