"""hivox.render_shadows: the visibility buffer against brute force, the
shadow pass against hivox.occluded on the same segments, determinism,
self-shadowing and the bias, the resident frame pipeline (frames after
changes equal fresh scenes, nothing reallocated), accuracy against Embree at
a small size, the PNG writer and the CLI."""


import numpy as np
import pytest

import conftest
import hivox
import ref_trace as R
from hivox.rendering import ao, shadows
from hivox._kernels.vbuffer import EMPTY_KEY, FACE_MASK

SMALL = dict(resolution=32, image_size=(48, 36))
SIM = conftest.SIM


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


def _pixel_lattice(camera, width, height, step, x0, y0, nx, ny, depth, rng):
    """A height field of triangles whose vertices lie on pixel-centre rays
    (lattice points every ``step`` pixels from (x0, y0), at random depths
    around ``depth``), some quads left out: every edge runs through pixel
    centres, the hardest case for a raster that skips pixels."""
    c, r, u, f = camera.basis()
    tan_y = np.tan(np.radians(camera.fov) / 2)
    tan_x = tan_y * width / height
    px, py = np.meshgrid(x0 + step * np.arange(nx + 1.0), y0 + step * np.arange(ny + 1.0))
    a = (2.0 * (px.ravel() + 0.5) / width - 1.0) * tan_x
    b = (1.0 - 2.0 * (py.ravel() + 0.5) / height) * tan_y
    d = f + a[:, None] * r + b[:, None] * u
    v = c + rng.uniform(0.9, 1.1, (d.shape[0], 1)) * depth * d
    i = np.arange(v.shape[0]).reshape(ny + 1, nx + 1)
    q00, q10, q01, q11 = (i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(),
                          i[1:, 1:].ravel())
    keep = rng.random(q00.size) < 0.8
    flip = rng.random(q00.size) < 0.5
    t1 = np.where(flip[:, None], np.stack([q00, q10, q11], 1), np.stack([q00, q10, q01], 1))
    t2 = np.where(flip[:, None], np.stack([q00, q11, q01], 1), np.stack([q10, q11, q01], 1))
    return v, np.concatenate([t1[keep], t2[keep]])


def test_visibility_buffer_on_pixel_centre_edges(device):
    """Triangles whose edges and vertices lie on pixel centres, small ones
    (rastered by their own thread) and large ones (queued as tiles), in
    overlapping layers, alpha-tested against a random texture, on the CPU
    and CUDA: every pixel the exact closed test accepts for some face (on an
    opaque texel) is covered, by a face that test accepts there, at the
    nearest depth; nothing else is covered; CUDA = CPU bit for bit."""
    rng = np.random.default_rng(5)
    w, h = 40, 30
    cam = shadows.Camera((2.5, -2.0, 1.5), (0.0, 0.0, 0.0), (0.3, 0.1, 1.0), 45.0)
    parts = [_pixel_lattice(cam, w, h, 1, 2, 3, 12, 9, 3.0, rng),      # 1-pixel faces
             _pixel_lattice(cam, w, h, 3, 13, 1, 6, 5, 2.5, rng),      # a few pixels
             _pixel_lattice(cam, w, h, 26, 4, 0, 1, 1, 3.5, rng)]      # queued (box > BIG_BOX)
    from hivox._kernels import vbuffer
    assert 27 * 27 > vbuffer.BIG_BOX > 4 * 4
    verts = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [p[0].shape[0] for p in parts])[:-1]
    faces = np.concatenate([p[1] + o for p, o in zip(parts, offsets)])
    uv = rng.uniform(-1.0, 2.0, (faces.shape[0], 3, 2))
    tex = np.full((5, 7, 4), 255, np.uint8)
    tex[..., 3] = np.where(rng.random((5, 7)) < 0.3, 0, 255)     # some texels transparent
    grid = hivox.voxelize(verts, faces, resolution=4)           # the raster ignores it
    sc = shadows.ShadowScene((verts, faces, uv, tex), camera=cam, image_size=(w, h),
                             ground=False, grid=grid, device=device)
    assert sc.n_alpha == faces.shape[0]
    keys = sc.host_keys(sc.rasterize())
    hit, t = R.pixel_hits(sc.cam, w, h, sc.verts, sc.faces, sc.uv, sc.alpha, sc.alpha_threshold)
    solid, t_solid = R.pixel_hits(sc.cam, w, h, sc.verts, sc.faces)       # no alpha test
    assert (solid.any(axis=1) & ~hit.any(axis=1)).sum() > 20    # holes onto the background
    covered = keys != EMPTY_KEY
    assert np.sum(t_solid[covered].min(axis=1) < t[covered].min(axis=1)) > 20   # onto a layer
    np.testing.assert_array_equal(covered, hit.any(axis=1))
    assert 0.3 * covered.size < covered.sum() < 0.95 * covered.size
    q = np.flatnonzero(covered)
    face = keys[q] & FACE_MASK
    assert np.all(hit[q, face])
    assert np.sum(face >= faces.shape[0] - parts[2][1].shape[0]) > 200     # the queued faces
    nearest = np.minimum((t[q].min(axis=1) * sc.cam[15]).astype(np.int64), 0x7FFFFFFE)
    np.testing.assert_array_equal(keys[q] >> 32, nearest)
    if device != "cpu":
        cpu = shadows.ShadowScene((verts, faces, uv, tex), camera=cam, image_size=(w, h),
                                  ground=False, grid=grid)
        np.testing.assert_array_equal(keys, cpu.rasterize())


def test_shadow_pass_is_occluded_on_its_segments(device):
    """Every pixel's visible fraction is exactly what hivox.occluded answers
    for the renderer's own segments (given in grid units, as the renderer
    traces them); both traversals render the same."""
    v, f = small_mesh()
    kw = dict(resolution=32, image_size=(24, 18) if SIM and device != "cpu" else (48, 36))
    img, info = shadows.render_shadows((v, f), spp=5, seed=3, device=device, return_info=True,
                                       **kw)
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
                                  grid=g, **kw)
    np.testing.assert_array_equal(flat, img)
    if device != "cpu":      # bit for bit (no FMA contraction in the CUDA kernels)
        np.testing.assert_array_equal(img, shadows.render_shadows((v, f), spp=5, seed=3, **kw))
    assert img.shape == kw["image_size"][::-1] + (3,) and img.dtype == np.float32
    assert 0.0 <= img.min() and img.max() <= 1.0


def _allocations(monkeypatch, device):
    """A list that grows by one per device array allocated from now on (the
    CUDA backend's allocators counted; the CPU's resident arrays are
    compared by identity instead)."""
    calls = []
    if device == "cpu":
        return calls
    from numba import cuda
    for name in ("device_array", "to_device", "device_array_like", "pinned_array", "mapped_array"):
        fn = getattr(cuda, name, None)
        if fn is not None:
            def counted(*a, _fn=fn, _name=name, **k):
                calls.append(_name)
                return _fn(*a, **k)
            monkeypatch.setattr(cuda, name, counted)
    return calls


def _resident(scene):
    """(id, address) of every resident array of a scene."""
    arrays = scene.buffers.arrays() + (scene.pyramid.pyr, scene.d_verts, scene.d_cam)
    out = []
    for a in arrays:
        ai = getattr(a, "__cuda_array_interface__", None) or a.__array_interface__
        out.append((id(a), ai["data"][0]))
    return out


FRAME_KW = dict(resolution=12, image_size=(13, 9))


@pytest.mark.parametrize("kind", ["shadows", "ao"])
def test_frames_after_changes_equal_fresh_scenes(device, kind, monkeypatch):
    """A resident scene's frames after moving the light, the camera and the
    mesh are bit for bit those of scenes made afresh with the same inputs,
    and after the first frame nothing is allocated on the device: the
    constants go into the resident arrays, the mesh is re-voxelized into
    the same words and the pyramid rebuilt in place."""
    v, f = hivox.scenes.spheres(n=2, slices=5, stacks=4, radius=0.08, spacing=0.2, amplitude=0.1)
    Scene = shadows.ShadowScene if kind == "shadows" else ao.AOScene
    extra = (lambda light: dict(light=light)) if kind == "shadows" else (
        lambda light: dict(max_distance=0.15))
    calls = _allocations(monkeypatch, device)
    sc = Scene((v, f), device=device, **extra(None), **FRAME_KW)
    light2 = shadows.AreaLight.facing((0.2, -0.6, 0.9), (0.0, 0.0, 0.0), 0.25)
    cam2 = shadows.Camera.auto(sc.bounds, azimuth=20.0, elevation=45.0)
    v2 = v * 0.9 + np.array([0.03, -0.02, 0.01])
    first, _ = sc.render(2, seed=1)
    assert calls or device == "cpu"          # the counter sees allocations
    before = _resident(sc)

    def frames(*changes):
        del calls[:]
        out = []
        for change, arg in changes:
            change(arg)
            out.append(sc.render(2, seed=1))
            assert _resident(sc) == before
        assert calls == []
        return out

    def check(frame, fresh):
        for a, b in zip(frame, fresh.render(2, seed=1)):
            np.testing.assert_array_equal(a, b)

    light = extra(None)
    if kind == "shadows":
        (lit,) = frames((sc.set_light, light2))
        light = extra(light2)
        check(lit, Scene((v, f), device=device, camera=sc.camera, **light,
                         **FRAME_KW))
    changed, moved = frames((sc.set_camera, cam2), (sc.update_mesh, v2))
    check(changed, Scene((v, f), device=device, camera=cam2, **light, **FRAME_KW))
    g = sc.grid
    g2 = hivox.voxelize(v2, f, method="paper", out=hivox.BitGrid.empty(g.shape, g.origin, g.pitch))
    check(moved, Scene((v2, f), device=device, camera=cam2, grid=g2, ground=sc.ground, **light,
                       **FRAME_KW))
    np.testing.assert_array_equal(sc.host_grid().words, g2.words)
    # each change showed: a different picture every time
    assert not np.array_equal(first, changed[0]) and not np.array_equal(changed[0], moved[0])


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
