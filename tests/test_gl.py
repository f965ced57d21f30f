"""The OpenGL backend (device="gl") against the CPU backend and the oracles.

Runs for real on whatever EGL OpenGL 4.5 driver is there (Mesa llvmpipe in
CI, the NVIDIA driver on a GPU machine); skipped only where no context can be
created at all.  Differences from the CPU are printed (``-s`` shows them);
every difference must be a floating-point tie (tests/ref_gl.py), and at least
99.99% of voxels must agree.  On a driver with GL_NV_conservative_raster the
conservative tests run with it and with the geometry-shader dilation.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox
import ref_gl
import reference as ref
from hivox import scenes
from hivox.grid import BitGrid

gl = pytest.importorskip("hivox.gl", reason="the GL backend needs moderngl")

_REASON = gl.unavailable_reason()
pytestmark = [pytest.mark.gl,
              pytest.mark.skipif(_REASON is not None, reason=f"no EGL OpenGL 4.5 context: {_REASON}")]

CONSERVATIVE_RASTERS = ["dilate"] + (["nv"] if _REASON is None and gl.info()["nv_conservative_raster"]
                                     else [])
AGREEMENT = 0.9999
# the paper's raw pipeline decides coverage on vertices snapped to 1/256 pixel
# (float positions, fixed-point rasterizer) and depth in float: ties are wider
RASTER_DELTA = 1.0 / 64.0


@pytest.fixture(autouse=True)
def _default_options():
    prev = gl.set_options(sampling="exact", conservative_raster="auto", writer="atomic", tile=False)
    yield
    gl.set_options(**prev)


def test_renderer():
    info = gl.info()
    print(f"GL_RENDERER: {info['renderer']}; GL_VERSION: {info['version']}; "
          f"NV_conservative_raster: {info['nv_conservative_raster']}")
    assert info["version_code"] >= 450
    assert info["max_3d_texture"] >= 256


# ------------------------------------------------------------------ helpers

def _grid(shape, origin=(0.0, 0.0, 0.0), pitch=1.0):
    return BitGrid.empty(shape, origin, pitch)


def both(verts, faces, shape, origin, pitch, method, **kw):
    """(cpu dense, gl dense) voxelized into the same placement."""
    a = hivox.voxelize(verts, faces, out=_grid(shape, origin, pitch), method=method, **kw)
    b = hivox.voxelize(verts, faces, out=_grid(shape, origin, pitch), method=method, device="gl", **kw)
    return ref.dense(a), ref.dense(b), a


def assert_agree(cpu, glr, grid, verts, faces, method, label, uv=None, alpha=None, threshold=0.5,
                 delta=ref_gl.DELTA, agreement=AGREEMENT):
    """At least `agreement` of voxels agree and every difference is a tie."""
    tris = grid.to_grid_units(np.asarray(verts, np.float64))[np.asarray(faces)]
    if method == "conservative":
        def verdicts(vox):
            return ref_gl.conservative_verdicts(tris, vox, delta)
    else:
        uvc = None
        if uv is not None:
            uvc = np.asarray(uv, np.float64)
            uvc = uvc[np.asarray(faces)] if uvc.ndim == 2 else uvc

        def verdicts(vox):
            return ref_gl.sampling_verdicts(tris, vox, grid.shape, method == "paper", delta,
                                            uvc, alpha, threshold)
    agree, gl_wrong, _ = ref_gl.compare(cpu, glr, verdicts, label)
    assert len(gl_wrong) == 0, f"{label}: GL voxels that are not floating-point ties: {gl_wrong[:8].tolist()}"
    assert agree >= agreement


def _alpha_of(texture):
    t = np.asarray(texture)
    a = t[:, :, 3] if t.ndim == 3 else t
    return a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32)


# ------------------------------------------------------------ paper scenes

_SCENES = {}


def scene(name):
    if name not in _SCENES:
        if name == "tree":
            _SCENES[name] = scenes.tree(return_texture=True)
        else:
            _SCENES[name] = scenes.SCENES[name]()
    return _SCENES[name]


@pytest.mark.parametrize("name,res", [("spheres", 64), ("knot", (48, 40, 70)), ("tree", 32)])
@pytest.mark.parametrize("method", ["conservative", "paper", "single-axis"])
def test_paper_scenes_equal_cpu(name, res, method):
    data = scene(name)
    verts, faces = data[0], data[1]
    kw = {}
    if name == "tree" and method != "conservative":
        kw = dict(uv=data[2], texture=data[3])
    a = hivox.voxelize(verts, faces, resolution=res, method=method, **kw)
    b = hivox.voxelize(verts, faces, resolution=res, method=method, device="gl", **kw)
    assert b.same_placement(a)
    assert_agree(ref.dense(a), ref.dense(b), a, verts, faces, method, f"{name} {res} {method}",
                 uv=kw.get("uv"), alpha=_alpha_of(kw["texture"]) if kw else None)


@pytest.mark.parametrize("name", ["spheres", "knot"])
def test_paper_scenes_raster_sampling(name):
    """The paper's raw pipeline (rasterizer fill rule, float depth)."""
    verts, faces = scene(name)[:2]
    gl.set_options(sampling="raster")
    for method in ("paper", "single-axis"):
        a = hivox.voxelize(verts, faces, resolution=48, method=method)
        b = hivox.voxelize(verts, faces, resolution=48, method=method, device="gl")
        assert_agree(ref.dense(a), ref.dense(b), a, verts, faces, method, f"{name} raster {method}",
                     delta=RASTER_DELTA)


@pytest.mark.parametrize("cr", CONSERVATIVE_RASTERS)
def test_conservative_raster_modes(cr):
    verts, faces = scene("knot")[:2]
    gl.set_options(conservative_raster=cr)
    a = hivox.voxelize(verts, faces, resolution=40)
    b = hivox.voxelize(verts, faces, resolution=40, device="gl")
    assert_agree(ref.dense(a), ref.dense(b), a, verts, faces, "conservative", f"knot conservative {cr}")


def test_auto_conservative_raster_picks_nv_only_below_the_size_limit():
    """"auto" uses NV_conservative_raster where the driver offers it and the
    grid's longest side is below NV_AUTO_BELOW (measured faster there), the
    dilation elsewhere; "nv" and "dilate" are obeyed at every size."""
    from types import SimpleNamespace
    from hivox.backends.gl import _pipeline as P
    n = P.NV_AUTO_BELOW
    for offered in (True, False):
        st = SimpleNamespace(caps=SimpleNamespace(nv_conservative_raster=offered, renderer="r"))
        auto = P.Options(conservative_raster="auto")
        assert P._use_nv(st, auto, (n - 1, 8, n - 1)) is offered
        assert P._use_nv(st, auto, (8, n, 8)) is False
        assert P._use_nv(st, auto, (4 * n, 4 * n, 4 * n)) is False
        assert P._use_nv(st, P.Options(conservative_raster="dilate"), (8, 8, 8)) is False
        if offered:
            assert P._use_nv(st, P.Options(conservative_raster="nv"), (4 * n, 8, 8)) is True
        else:
            with pytest.raises(RuntimeError, match="GL_NV_conservative_raster"):
                P._use_nv(st, P.Options(conservative_raster="nv"), (8, 8, 8))


# --------------------------------------------------- adversarial triangles

def _lattice_mesh(rng, shape, n):
    """Triangles built to hit ties: vertices on voxel faces / pixel centres,
    axis-aligned (flat) triangles on voxel planes, vertices on the grid's max
    face, degenerate (repeated vertex, collinear), slivers, and triangles
    reaching far outside the grid."""
    hi = np.asarray(shape, np.float64)
    tris = []
    for t in range(n):
        kind = t % 8
        v = rng.integers(-2, 2 * hi.astype(int) + 3, (3, 3)) / 2.0
        if kind == 1:                       # flat on a voxel plane
            a = t % 3
            v[:, a] = np.round(v[0, a])
        elif kind == 2:                     # on the max faces
            v[0] = hi
            v[1, :2] = hi[:2]
        elif kind == 3:                     # repeated vertex: a segment
            v[2] = v[1]
        elif kind == 4:                     # collinear
            v[2] = v[0] + 0.5 * (v[1] - v[0])
        elif kind == 5:                     # sliver
            v[2] = v[1] + np.array([1e-3, -1e-3, 0.5e-3])
        elif kind == 6:                     # huge, through the grid
            v = rng.uniform(-5, 5, (3, 3)) * hi + hi / 2
        elif kind == 7:                     # small, off-lattice
            v = v[0] + rng.uniform(-1.2, 1.2, (3, 3))
        tris.append(v)
    verts = np.concatenate(tris)
    return verts, np.arange(len(verts)).reshape(-1, 3)


@pytest.mark.parametrize("shape", [(12, 9, 40), (7, 16, 5)])
def test_adversarial_conservative(shape):
    rng = np.random.default_rng(11)
    verts, faces = _lattice_mesh(rng, shape, 64)
    for cr in CONSERVATIVE_RASTERS:
        gl.set_options(conservative_raster=cr)
        cpu, glr, g = both(verts, faces, shape, (0, 0, 0), 1.0, "conservative")
        lo, hi = ref.conservative_bounds(verts, faces, shape, g.origin, g.pitch)
        missing, extra = np.argwhere(lo & ~glr), np.argwhere(glr & ~hi)
        assert missing.size == 0 and extra.size == 0, (cr, missing[:5].tolist(), extra[:5].tolist())
        assert_agree(cpu, glr, g, verts, faces, "conservative", f"lattice conservative {cr} {shape}",
                     agreement=0.0)   # ties by construction: only their kind is checked


@pytest.mark.parametrize("method", ["paper", "single-axis"])
@pytest.mark.parametrize("shape", [(12, 9, 40), (7, 16, 5)])
def test_adversarial_sampling(method, shape):
    rng = np.random.default_rng(12)
    verts, faces = _lattice_mesh(rng, shape, 64)
    cpu, glr, g = both(verts, faces, shape, (0, 0, 0), 1.0, method)
    tris = verts[faces]
    missing, extra = ref_gl.check_full(glr, lambda v: ref_gl.sampling_verdicts(
        tris, v, shape, method == "paper"), f"lattice {method} {shape} vs oracle")
    assert missing.size == 0 and extra.size == 0
    # exact sampling: the CPU's rule in the same double arithmetic; ties may
    # only round differently where GLSL division does not round correctly
    assert_agree(cpu, glr, g, verts, faces, method, f"lattice exact {method} {shape}", agreement=0.0)
    # the paper's raw pipeline: differences only on pixel centres on edges
    gl.set_options(sampling="raster")
    b = ref.dense(hivox.voxelize(verts, faces, out=_grid(shape), method=method, device="gl"))
    assert_agree(cpu, b, g, verts, faces, method, f"lattice raster {method} {shape}", delta=RASTER_DELTA,
                 agreement=0.0)   # ties by construction: only their kind is checked


def _anisotropic(rng, n=40):
    verts = rng.normal(size=(3 * n, 3)) * [1.0, 0.4, 2.0] + [0.1, -0.2, 0.3]
    return verts, np.arange(3 * n).reshape(-1, 3)


@pytest.mark.parametrize("method", ["conservative", "paper", "single-axis"])
def test_random_mesh_anisotropic_placement(method):
    rng = np.random.default_rng(5)
    verts, faces = _anisotropic(rng)
    a = hivox.voxelize(verts, faces, resolution=(20, 33, 65), method=method)
    b = hivox.voxelize(verts, faces, resolution=(20, 33, 65), method=method, device="gl")
    assert_agree(ref.dense(a), ref.dense(b), a, verts, faces, method, f"random {method}")


def coord(n):
    return st.one_of(st.floats(-2.0, n + 2.0, allow_nan=False),
                     st.integers(-1, n + 1).map(float),
                     st.integers(-2, 2 * n + 2).map(lambda k: k / 2.0))


@st.composite
def tri_scenes(draw):
    shape = (draw(st.integers(1, 10)), draw(st.integers(1, 10)), draw(st.integers(1, 70)))
    n = draw(st.integers(1, 5))
    gu = np.array([[draw(coord(shape[a])) for a in range(3)] for _ in range(3 * n)])
    return gu, np.arange(3 * n).reshape(-1, 3), shape


@settings(max_examples=12)
@given(tri_scenes(), st.sampled_from(["conservative", "paper", "single-axis"]))
def test_hypothesis_triangles(data, method):
    verts, faces, shape = data
    cpu, glr, g = both(verts, faces, shape, (0, 0, 0), 1.0, method)
    assert_agree(cpu, glr, g, verts, faces, method, f"hypothesis {method} {shape}", agreement=0.99)


# ------------------------------------------------------------ alpha testing

@pytest.mark.parametrize("method", ["paper", "single-axis"])
def test_alpha_random_texture(method):
    rng = np.random.default_rng(3)
    verts, faces = _anisotropic(rng, 60)
    uv = rng.uniform(-1.5, 2.5, (len(verts), 2))
    tex = (rng.uniform(size=(7, 5)) * 255).astype(np.uint8)
    shape = (24, 24, 40)
    a = hivox.voxelize(verts, faces, resolution=shape, method=method, uv=uv, texture=tex, alpha_threshold=0.4)
    b = hivox.voxelize(verts, faces, resolution=shape, method=method, uv=uv, texture=tex, alpha_threshold=0.4,
                       device="gl")
    assert_agree(ref.dense(a), ref.dense(b), a, verts, faces, method, f"alpha {method}", uv=uv,
                 alpha=_alpha_of(tex), threshold=0.4)
    assert ref.dense(b).sum() < ref.dense(hivox.voxelize(verts, faces, resolution=shape, method=method,
                                                        device="gl")).sum()


# ------------------------------------------------------------ tiling

@pytest.mark.parametrize("method", ["conservative", "paper", "single-axis"])
def test_tiles_equal_one_pass(method):
    """Forced small tiles (x, y and z split) give the words of one pass."""
    verts, faces = scene("spheres")
    shape = (37, 29, 100)
    whole = hivox.voxelize(verts, faces, resolution=shape, method=method, device="gl")
    gl.set_options(tile=(8, 11, 64))
    tiled = hivox.voxelize(verts, faces, resolution=shape, method=method, device="gl")
    np.testing.assert_array_equal(tiled.words, whole.words)
    p = np.random.default_rng(0).uniform(-1, 1, (3000, 3))
    np.testing.assert_array_equal(hivox.voxelize_points(p, resolution=shape, device="gl").words,
                                  hivox.voxelize_points(p, resolution=shape).words)


def test_tiles_alpha_and_lines():
    verts, faces, uv, tex = scene("tree")
    sel = slice(0, 20000)
    f = faces[sel]
    segs = np.random.default_rng(1).uniform(-1, 1, (200, 2, 3))
    shape = (30, 21, 70)
    whole = hivox.voxelize(verts, f, resolution=shape, method="paper", uv=uv, texture=tex, device="gl")
    lines = hivox.voxelize_lines(segs, resolution=shape, device="gl")
    gl.set_options(tile=(9, 8, 32))
    tiled = hivox.voxelize(verts, f, resolution=shape, method="paper", uv=uv, texture=tex, device="gl")
    np.testing.assert_array_equal(tiled.words, whole.words)
    np.testing.assert_array_equal(hivox.voxelize_lines(segs, resolution=shape, device="gl").words, lines.words)


@pytest.mark.parametrize("method", ["conservative", "paper", "single-axis"])
def test_logic_op_writer_equals_atomic(method, monkeypatch):
    """The paper's writer (logic-op OR into RGBA32UI targets + union pass):
    the atomic writer's words, also in depth chunks (one target of 128 bits
    for 160-deep tiles of a 300-deep grid)."""
    verts, faces = scene("spheres")
    shape = (21, 26, 300)
    atomic = hivox.voxelize(verts, faces, resolution=shape, method=method, device="gl")
    gl.set_options(writer="logic-op")
    np.testing.assert_array_equal(hivox.voxelize(verts, faces, resolution=shape, method=method,
                                                 device="gl").words, atomic.words)
    monkeypatch.setattr("hivox.backends.gl._pipeline.MAX_TARGETS", 1)
    gl.set_options(tile=(16, 20, 160))
    np.testing.assert_array_equal(hivox.voxelize(verts, faces, resolution=shape, method=method,
                                                 device="gl").words, atomic.words)
    if method != "conservative":
        gl.set_options(sampling="raster", tile=False)
        b = hivox.voxelize(verts, faces, resolution=shape, method=method, device="gl")
        gl.set_options(writer="atomic")
        np.testing.assert_array_equal(b.words, hivox.voxelize(verts, faces, resolution=shape, method=method,
                                                              device="gl").words)


# ------------------------------------------------------------ points and lines

def test_points_equal_cpu():
    rng = np.random.default_rng(4)
    shape = (13, 24, 70)
    pts = np.concatenate([
        rng.uniform(-0.2, 1.2, (4000, 3)) * shape,                     # inside and outside
        rng.integers(0, 2 * np.array(shape) + 1, (500, 3)) / 2.0,      # faces and centres
        np.array([shape, [0, 0, 0], [shape[0], 0, shape[2]], [-1e-12, 0, 0], [shape[0] + 1e-9, 1, 1]]),
    ]).astype(np.float64)
    g = _grid(shape, (0.5, -1.0, 2.0), (0.5, 0.25, 2.0))
    world = g.origin + pts * g.pitch
    a = hivox.voxelize_points(world, out=_grid(shape, g.origin, g.pitch))
    b = hivox.voxelize_points(world, out=_grid(shape, g.origin, g.pitch), device="gl")
    np.testing.assert_array_equal(b.words, a.words)
    np.testing.assert_array_equal(ref.dense(b), ref.points(world, shape, g.origin, g.pitch))


def test_lines_vs_oracle_and_cpu():
    rng = np.random.default_rng(6)
    shape = (12, 17, 40)
    s = rng.integers(-2, 2 * np.array(shape) + 3, (300, 2, 3)) / 2.0    # lattice: ties galore
    s[:40] = rng.uniform(-3, 45, (40, 2, 3))
    s[40:60, 1] = s[40:60, 0]                                          # points
    s[60:90, 1, :2] = s[60:90, 0, :2]                                   # along z
    s[90:110, 1, 1:] = s[90:110, 0, 1:]                                 # along x
    for cr in CONSERVATIVE_RASTERS:
        gl.set_options(conservative_raster=cr)
        a = hivox.voxelize_lines(s, out=_grid(shape))
        b = hivox.voxelize_lines(s, out=_grid(shape), device="gl")
        glr = ref.dense(b)
        lo = ref.segments(s, shape, b.origin, b.pitch, -1e-6)
        hi = ref.segments(s, shape, b.origin, b.pitch, +1e-6)
        missing, extra = np.argwhere(lo & ~glr), np.argwhere(glr & ~hi)
        assert missing.size == 0 and extra.size == 0, (cr, missing[:5].tolist(), extra[:5].tolist())
        tris = np.stack([s[:, 0], s[:, 1], s[:, 1]], axis=1)
        agree, gl_wrong, _ = ref_gl.compare(ref.dense(a), glr, lambda v: ref_gl.conservative_verdicts(tris, v),
                                            f"lines {cr}")
        assert len(gl_wrong) == 0 and agree >= 0.999


# ------------------------------------------------------------ GPU hierarchy

@pytest.mark.parametrize("shape", [(33, 17, 70), (5, 9, 1), (1, 1, 100), (64, 64, 64)])
def test_gpu_hierarchy_equals_oracle(shape):
    """Both pyramids built by compute passes on the GPU equal the dense
    NumPy OR-reductions of tests/reference.py, level by level."""
    verts, faces = scene("knot")[:2]
    g = gl.voxelize_to_texture(verts, faces, resolution=shape, method="paper")
    try:
        h = g.hierarchy()
        got = h.to_hierarchy()
        dense = ref.dense(got.grid)
        levels, octree = ref.mip_levels(dense), ref.octree_levels(dense)
        assert len(h.levels) == len(got.levels) == len(levels)
        assert len(h.octree) == len(got.octree) == len(octree)
        for k in range(1, len(levels)):
            np.testing.assert_array_equal(ref.dense(got.levels[k]), levels[k], err_msg=f"levels[{k}]")
            assert np.allclose(got.levels[k].pitch, g.pitch * [2 ** k, 2 ** k, 1])
        for k in range(1, len(octree)):
            np.testing.assert_array_equal(ref.dense(got.octree[k]), octree[k], err_msg=f"octree[{k}]")
            assert np.allclose(got.octree[k].pitch, g.pitch * 2 ** k)
        assert h.octree[-1].texture.size == (1, 1, 1)
        assert len({x.glo for x in h.levels + h.octree}) == len(h.levels) + len(h.octree) - 1
    finally:
        g.release()


# ------------------------------------------------------------ texture API

def test_voxelize_to_texture_api():
    verts, faces = scene("spheres")
    g = gl.voxelize_to_texture(verts, faces, resolution=40, method="conservative", timed=True)
    try:
        assert isinstance(g.glo, int) and g.glo > 0
        assert g.texture.size == (2, 40, 40) and g.texture.dtype == "u4"
        # a GL timer query, where the driver gives a valid one (llvmpipe often does not)
        assert g.gpu_time_ns is None or g.gpu_time_ns > 0
        host = hivox.voxelize(verts, faces, resolution=40)
        assert g.to_bitgrid() == host
        glo = g.glo
        # re-voxelize in place: same texture, other method; the pyramid follows
        levels1 = g.hierarchy().levels[1].to_bitgrid()
        np.testing.assert_array_equal(ref.dense(levels1), ref.mip_levels(ref.dense(host))[1])
        r = gl.voxelize_to_texture(verts * 0.5, faces, out=g, method="single-axis")
        assert r is g and g.glo == glo
        small = hivox.voxelize(verts * 0.5, faces, out=BitGrid.empty(g.shape, g.origin, g.pitch),
                               method="single-axis")
        assert g.to_bitgrid() == small
        np.testing.assert_array_equal(ref.dense(g.hierarchy().levels[1].to_bitgrid()),
                                      ref.mip_levels(ref.dense(small))[1])
        # geometry resident on the GPU (world units, converted in the vertex shader)
        mesh = gl.GLMesh(verts, faces)
        m = gl.voxelize_to_texture(mesh, resolution=40, method="paper")
        a = hivox.voxelize(verts, faces, resolution=40, method="paper")
        assert_agree(ref.dense(a), ref.dense(m.to_bitgrid()), a, verts, faces, "paper", "GLMesh paper")
        # empty fragment shader: fragments dropped, nothing written
        e = gl.voxelize_to_texture(mesh, out=m, method="paper", empty_fragment=True)
        assert e.to_bitgrid().count() == 0
        m.release()
        mesh.release()
        # points and lines
        p = np.random.default_rng(2).normal(size=(500, 3))
        assert gl.voxelize_points_to_texture(p, resolution=20).to_bitgrid() == hivox.voxelize_points(p, resolution=20)
        s = np.random.default_rng(2).normal(size=(50, 2, 3))
        assert (gl.voxelize_lines_to_texture(s, resolution=20).to_bitgrid()
                == hivox.voxelize_lines(s, resolution=20, device="gl"))
    finally:
        g.release()


def test_contexts():
    """Another moderngl context made current in between does not get hivox's
    calls; use_context renders into a caller's context (textures shared
    with its renderer)."""
    import moderngl
    verts, faces = scene("spheres")
    expect = hivox.voxelize(verts, faces, resolution=24, device="gl")
    other = moderngl.create_standalone_context(backend="egl", require=450)   # now current
    try:
        assert hivox.voxelize(verts, faces, resolution=24, device="gl") == expect
        gl.use_context(other)
        try:
            t = gl.voxelize_to_texture(verts, faces, resolution=24)
            assert t.texture.ctx is other and t.to_bitgrid() == expect
            t.release()
        finally:
            gl.use_context(None)
        with pytest.raises(TypeError, match="moderngl.Context"):
            gl.use_context("nope")
        assert hivox.voxelize(verts, faces, resolution=24, device="gl") == expect
        gl.release_resources()
    finally:
        other.release()


def test_out_grid_and_empty_inputs():
    verts, faces = scene("spheres")
    out = BitGrid.empty((20, 20, 20), (-1, -1, -1), 0.1)
    out.words[:] = 0xFFFFFFFF   # cleared by voxelize
    r = hivox.voxelize(verts, faces, out=out, device="gl")
    assert r is out
    assert out == hivox.voxelize(verts, faces, out=BitGrid.empty((20, 20, 20), (-1, -1, -1), 0.1))
    e = hivox.voxelize(np.zeros((0, 3)), np.zeros((0, 3), np.int64), resolution=8, device="gl")
    assert e.count() == 0
    assert hivox.voxelize_points(np.zeros((0, 3)), resolution=8, device="gl").count() == 0
    assert hivox.voxelize_lines(np.zeros((0, 2, 3)), resolution=8, device="gl").count() == 0
    # every triangle outside the grid
    far = hivox.voxelize(verts + 10, faces, bounds=[[-1, -1, -1], [1, 1, 1]], resolution=8, device="gl")
    assert far.count() == 0


def test_errors():
    verts, faces = scene("spheres")
    with pytest.raises(TypeError, match="host"):
        hivox._devices.backend("gl").device_mesh(verts, faces)
    with pytest.raises(ValueError, match="sampling"):
        gl.set_options(sampling="nope")
    with pytest.raises(ValueError, match="conservative_raster"):
        gl.set_options(conservative_raster="nope")
    with pytest.raises(TypeError, match="GLGrid"):
        gl.voxelize_to_texture(verts, faces, out=BitGrid.empty((4, 4, 4)))
    with pytest.raises(ValueError, match="does not fit one GL texture"):
        gl.voxelize_to_texture(verts, faces, resolution=(gl.info()["max_3d_texture"] + 1, 1, 1))
    with pytest.raises(ValueError, match="sampling method"):
        gl.voxelize_to_texture(gl.GLMesh(verts[:3], faces[:1] * 0, uv=np.zeros((3, 2)),
                                         texture=np.ones((2, 2))), resolution=4, method="conservative")
    if not gl.info()["nv_conservative_raster"]:
        gl.set_options(conservative_raster="nv")
        with pytest.raises(RuntimeError, match="NV_conservative_raster"):
            hivox.voxelize(verts, faces, resolution=8, device="gl")
