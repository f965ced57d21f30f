"""Tests of hivox.scenes (NumPy only, no optional dependencies)."""

from __future__ import annotations

import numpy as np
import pytest

from hivox import scenes


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def _check_basic(v, f):
    assert isinstance(v, np.ndarray) and isinstance(f, np.ndarray)
    assert v.dtype == np.float64 and f.dtype == np.int64
    assert v.ndim == 2 and v.shape[1] == 3
    assert f.ndim == 2 and f.shape[1] == 3
    assert np.isfinite(v).all()
    assert f.min() >= 0 and f.max() < len(v)
    # every vertex is used
    assert np.unique(f).size == len(v)
    # no repeated index in a face, no zero-area triangle
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 0] != f[:, 2]).all()
    a = v[f]
    area = 0.5 * np.linalg.norm(np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]), axis=1)
    diag = np.linalg.norm(v.max(0) - v.min(0))
    assert area.min() > 1e-10 * diag**2
    # fits in [-1, 1]^3
    assert np.abs(v).max() <= 1.0


def _is_watertight(f, n_verts):
    """Every directed edge occurs once and its reverse occurs once.

    Equivalent to: every undirected edge is shared by exactly two faces that
    traverse it in opposite directions (a closed, consistently oriented
    2-manifold surface, possibly with several components).
    """
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)
    key = e[:, 0] * n_verts + e[:, 1]
    rkey = e[:, 1] * n_verts + e[:, 0]
    if np.unique(key).size != key.size:  # an edge used twice in the same direction
        return False
    return bool(np.isin(rkey, key).all())


def _signed_volume(v, f):
    a = v[f]
    return float(np.einsum("ij,ij->i", a[:, 0], np.cross(a[:, 1], a[:, 2])).sum() / 6.0)


def _euler(v, f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    n_edges = np.unique(e[:, 0] * len(v) + e[:, 1]).size
    return len(v) - n_edges + len(f)


def _components(f, n_verts):
    """Connected-component label of every vertex (min-label propagation)."""
    label = np.arange(n_verts)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    while True:
        m = np.minimum(label[e[:, 0]], label[e[:, 1]])
        new = label.copy()
        np.minimum.at(new, e[:, 0], m)
        np.minimum.at(new, e[:, 1], m)
        new = new[new]  # pointer jumping
        if np.array_equal(new, label):
            return label
        label = new


def _texel(uv, texture):
    h, w = texture.shape[:2]
    col = np.clip(np.floor(uv[..., 0] * w).astype(int), 0, w - 1)
    row = np.clip(np.floor((1.0 - uv[..., 1]) * h).astype(int), 0, h - 1)
    return texture[row, col]


@pytest.fixture(scope="module")
def tree_data():
    return scenes.tree(return_texture=True)


# --------------------------------------------------------------------------
# spheres
# --------------------------------------------------------------------------


def test_spheres_basic():
    v, f = scenes.spheres()
    _check_basic(v, f)
    assert abs(len(f) - 6848) <= 0.01 * 6848
    assert len(f) == 81 * 84


def test_spheres_each_watertight_and_outward():
    v, f = scenes.spheres()
    assert _is_watertight(f, len(v))
    label = _components(f, len(v))
    comps = np.unique(label)
    assert comps.size == 81
    face_label = label[f[:, 0]]
    centres, radii = [], []
    for c in comps:
        ff = f[face_label == c]
        assert _is_watertight(ff, len(v))
        used = np.unique(ff)
        sub = np.full(len(v), -1)
        sub[used] = np.arange(used.size)
        vs, fs = v[used], sub[ff]
        assert _euler(vs, fs) == 2  # topological sphere
        assert _signed_volume(vs, fs) > 0  # outward orientation
        centre = vs.mean(0)
        centres.append(centre)
        radii.append(np.linalg.norm(vs - centre, axis=1).max())
    centres, radii = np.array(centres), np.array(radii)
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    np.fill_diagonal(d, np.inf)
    assert (d > 2 * radii.max()).all()  # no two spheres intersect


def test_spheres_block_layout():
    # documented: sphere s owns a contiguous vertex block and face block
    v, f = scenes.spheres()
    vs, fs = len(v) // 81, len(f) // 81
    blocks = f.reshape(81, fs, 3) // vs
    assert (blocks == np.arange(81)[:, None, None]).all()


# --------------------------------------------------------------------------
# knot
# --------------------------------------------------------------------------


def test_knot_basic():
    v, f = scenes.knot()
    _check_basic(v, f)
    assert len(f) == 52_992
    assert len(v) == 552 * 48


def test_knot_watertight_outward_torus():
    v, f = scenes.knot()
    assert _is_watertight(f, len(v))
    assert _euler(v, f) == 0  # genus-1 closed surface
    assert np.unique(_components(f, len(v))).size == 1
    assert _signed_volume(v, f) > 0
    # every face normal points away from its ring centre (locally outward)
    centres = v.reshape(552, 48, 3).mean(1)
    a = v[f]
    n = np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
    ring = f[:, 0] // 48
    assert (np.einsum("ij,ij->i", n, a.mean(1) - centres[ring]) > 0).all()


def test_knot_no_self_intersection():
    v, f = scenes.knot()
    rings = v.reshape(552, 48, 3)
    centres = rings.mean(1)
    rho = np.linalg.norm(rings - centres[:, None], axis=2)
    assert rho.std() < 1e-6 * rho.mean()  # circular cross-sections
    # no vertex comes closer to any centreline sample than the tube radius
    d2 = (v**2).sum(1)[:, None] + (centres**2).sum(1)[None, :] - 2.0 * v @ centres.T
    assert np.sqrt(max(d2.min(), 0.0)) > 0.999 * rho.mean()


def test_knot_seam_is_clean():
    # the closing ring pair (551 -> 0) looks like any other pair: no twist jump
    v, f = scenes.knot()
    rings = v.reshape(552, 48, 3)
    lon = np.linalg.norm(np.roll(rings, -1, axis=0) - rings, axis=2).mean(1)  # (552,)
    assert abs(lon[-1] - lon[-2]) < 1e-3 * lon.mean()
    assert abs(lon[-1] - lon[0]) < 1e-3 * lon.mean()
    # and no longitudinal edge is much longer than the arc-length step
    assert lon.max() < 1.05 * lon.min()


def test_knot_params():
    v, f = scenes.knot(segments=828, sides=32)
    assert len(f) == 52_992
    assert _is_watertight(f, len(v))
    with pytest.raises(ValueError):
        scenes.knot(tube_radius=10.0)


# --------------------------------------------------------------------------
# tree
# --------------------------------------------------------------------------


def test_tree_basic(tree_data):
    v, f, uv, tex = tree_data
    _check_basic(v, f)
    assert abs(len(f) - 607_608) <= 0.01 * 607_608
    assert uv.shape == (len(v), 2) and uv.dtype == np.float64
    assert np.isfinite(uv).all() and uv.min() >= 0.0 and uv.max() <= 1.0
    assert tex.dtype == np.uint8 and tex.ndim == 3 and tex.shape[2] == 4
    assert tex.shape[:2] == scenes.TREE_TEXTURE_SIZE


def test_tree_default_returns_two(tree_data):
    out = scenes.tree()
    assert len(out) == 2
    np.testing.assert_array_equal(out[0], tree_data[0])
    np.testing.assert_array_equal(out[1], tree_data[1])


def test_tree_texture_alpha(tree_data):
    v, f, uv, tex = tree_data
    alpha = tex[..., 3]
    assert (alpha == 0).any() and (alpha == 255).any()
    assert np.isin(alpha, [0, 255]).all()  # binary alpha


def test_tree_leaves_use_alpha(tree_data):
    v, f, uv, tex = tree_data
    v_leaf_max = scenes.LEAF_UV_BOX[3]
    leaf = (uv[f][:, :, 1] <= v_leaf_max + 1e-12).all(1)
    assert leaf.sum() > 0.8 * len(f)  # the bulk of the tree is leaves
    lf = f[leaf]
    assert len(lf) % 2 == 0
    # sample every other leaf quad's two triangles on a barycentric grid
    rng = np.random.default_rng(1)
    quads = lf.reshape(-1, 2, 3)
    pick = quads[rng.choice(len(quads), size=min(2000, len(quads)), replace=False)]
    g = (np.arange(16) + 0.5) / 16
    b1, b2 = np.meshgrid(g, g, indexing="ij")
    keep = b1 + b2 < 1
    b1, b2 = b1[keep], b2[keep]
    tri_uv = uv[pick]  # (Q, 2, 3, 2)
    pts = (
        tri_uv[:, :, None, 0]
        + b1[None, None, :, None] * (tri_uv[:, :, None, 1] - tri_uv[:, :, None, 0])
        + b2[None, None, :, None] * (tri_uv[:, :, None, 2] - tri_uv[:, :, None, 0])
    )  # (Q, 2, S, 2)
    a = _texel(pts, tex)[..., 3].reshape(len(pick), -1)
    transparent = (a == 0).mean(1)
    assert (transparent > 0.15).all()  # a meaningful part of every leaf is cut out
    assert (transparent < 0.85).all()  # ... but the leaf is visible


def test_tree_branches_opaque(tree_data):
    v, f, uv, tex = tree_data
    v0 = scenes.BARK_UV_BOX[1]
    bark_faces = (uv[f][:, :, 1] > v0).all(1)
    leaf_faces = (uv[f][:, :, 1] <= scenes.LEAF_UV_BOX[3]).all(1)
    assert bark_faces.any()
    assert (bark_faces | leaf_faces).all()  # no face mixes the two regions
    bark_vert = np.unique(f[bark_faces])
    assert (_texel(uv[bark_vert], tex)[:, 3] == 255).all()
    # the bark strip is opaque over its whole width, so interpolated uvs are too
    h = tex.shape[0]
    rows = np.arange(h)[(1.0 - (np.arange(h) + 1.0) / h) >= v0 - 1e-12]
    assert (tex[rows, :, 3] == 255).all()


def test_tree_determinism_and_seed():
    v1, f1 = scenes.tree(seed=3)
    v2, f2 = scenes.tree(seed=3)
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(f1, f2)
    v3, _ = scenes.tree(seed=4)
    assert v3.shape == v1.shape and not np.array_equal(v1, v3)


def test_tree_fresh_arrays(tree_data):
    v, f = scenes.tree()
    v[:] = 0.0
    np.testing.assert_array_equal(scenes.tree()[0], tree_data[0])


# --------------------------------------------------------------------------
# registry / determinism of the small scenes
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["spheres", "knot"])
def test_determinism(name):
    a = scenes.load(name)
    b = scenes.load(name)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_registry_and_load():
    assert set(scenes.SCENES) == {"spheres", "knot", "tree"}
    for name in ("spheres", "knot"):
        out = scenes.load(name)
        assert len(out) == 2
    with pytest.raises(ValueError, match="spheres") as exc:
        scenes.load("teapot")
    msg = str(exc.value)
    assert "knot" in msg and "tree" in msg and "teapot" in msg


def test_uv_sphere_is_a_closed_outward_sphere():
    from hivox.scenes import uv_sphere
    v, f = uv_sphere(2.0, slices=9, stacks=5, centre=(1.0, -2.0, 3.0))
    assert v.shape == (2 + 4 * 9, 3) and f.shape == (2 * 9 * 4, 3)
    np.testing.assert_allclose(np.linalg.norm(v - [1.0, -2.0, 3.0], axis=1), 2.0)
    # every directed edge once, its reverse once: closed and consistently oriented
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    assert len({tuple(x) for x in e}) == len(e)
    assert {tuple(x) for x in e} == {tuple(x) for x in e[:, ::-1]}
    # outward: positive signed volume = 4/3 pi r^3 minus the faceting
    a, b, c = (v[f[:, k]] - [1.0, -2.0, 3.0] for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    assert 0.5 * (4 / 3 * np.pi * 8) < vol < 4 / 3 * np.pi * 8
    with pytest.raises(ValueError, match="slices"):
        uv_sphere(1.0, slices=2)
