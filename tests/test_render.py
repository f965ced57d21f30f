"""Pictures: the render methods against a per-pixel float64 voxel walk
(tests/ref_io.py), camera and framing, hierarchy levels, slices."""

import numpy as np
import pytest

import hivox
from hivox.rendering import preview as R
from hivox.rendering.camera import ortho_basis

from ref_io import first_voxel_along


def _buffers(g, method, az=-35.0, el=30.0, size=40):
    view, right, up = ortho_basis(az, el)
    centre, px, diag = R._frame(g, view, right, up, size, size, 0.05)
    origins = R._pixel_rays(g, view, right, up, centre, px, size, size, diag)
    if method == "project":
        voxel, face = R._project(g, view, right, up, centre, px, size, size)
        voxel = R._snap(g, origins, view, voxel, face)
    else:
        import hivox.trace
        voxel, face = R._trace(g, origins, view, hivox.trace.first_hit)
    return origins, view, voxel, face


def _reference(g, origins, view):
    dense = g.to_dense()
    vox = np.full((len(origins), 3), -1)
    face = np.full(len(origins), -1)
    for p, o in enumerate(origins):
        v, axis = first_voxel_along(dense, g.origin, g.pitch, o, view)
        if v is not None:
            vox[p] = v
            face[p] = 2 * axis + (view[axis] < 0)
    return vox, face


@pytest.mark.parametrize("seed, shape, az, el", [(0, (6, 7, 5), -35.0, 30.0),
                                                 (1, (9, 4, 33), 120.0, 10.0),
                                                 (2, (5, 5, 5), 45.0, 89.0)])
def test_project_matches_a_voxel_walk_per_pixel(seed, shape, az, el):
    rng = np.random.default_rng(seed)
    g = hivox.BitGrid.from_dense(rng.random(shape) < 0.3, origin=(1.0, -2.0, 0.5),
                                 pitch=(0.5, 0.3, 0.4))
    origins, view, voxel, face = _buffers(g, "project", az, el)
    ref_vox, ref_face = _reference(g, origins, view)
    # splatting samples faces: a pixel straddling the edge of a face may take
    # that face although its centre ray misses it.  Away from every edge of
    # the reference picture (pixels whose 3x3 neighbourhood sees one voxel
    # face) the answers must be the same.
    size = int(np.sqrt(len(face)))
    ident = np.where(ref_face >= 0, ref_face + 6 * (1 + np.ravel_multi_index(
        np.maximum(ref_vox, 0).T, g.shape)), -1).reshape(size, size)
    pad = np.pad(ident, 1, mode="edge")
    interior = np.ones_like(ident, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            interior &= pad[1 + dy:1 + dy + size, 1 + dx:1 + dx + size] == ident
    interior = interior.ravel()
    assert interior.sum() > 0.25 * len(face)
    np.testing.assert_array_equal(face[interior], ref_face[interior])
    np.testing.assert_array_equal(voxel[interior], ref_vox[interior])
    assert np.mean((face >= 0) == (ref_face >= 0)) > 0.9


def test_trace_matches_the_voxel_walk():
    if not hasattr(hivox, "first_hit"):
        pytest.importorskip("hivox.trace")
    rng = np.random.default_rng(3)
    g = hivox.BitGrid.from_dense(rng.random((7, 6, 9)) < 0.3, pitch=(0.5, 0.3, 0.4))
    origins, view, voxel, face = _buffers(g, "trace")
    ref_vox, ref_face = _reference(g, origins, view)
    assert np.mean(face == ref_face) > 0.99
    assert np.mean(np.all(voxel == ref_vox, axis=1)) > 0.99


def test_camera_is_orthonormal_and_right_handed():
    for az, el in [(0, 0), (-35, 30), (200, -60), (10, 90), (10, -90)]:
        for up in "xyz":
            v, r, u = ortho_basis(az, el, up)
            np.testing.assert_allclose([v @ v, r @ r, u @ u], 1.0)
            np.testing.assert_allclose([v @ r, v @ u, r @ u], 0.0, atol=1e-12)
            np.testing.assert_allclose(np.cross(r, u), -v, atol=1e-12)
    with pytest.raises(ValueError, match="elevation"):
        ortho_basis(0, 95)
    with pytest.raises(ValueError, match="`up`"):
        ortho_basis(0, 0, "w")


def test_picture_is_framed_on_the_voxels_and_blank_when_empty():
    dense = np.zeros((20, 20, 20), bool)
    dense[3:6, 12:15, 2:4] = True              # a small block off-centre
    img = R.render(hivox.BitGrid.from_dense(dense), size=(80, 60), method="project")
    assert img.shape == (60, 80, 3) and img.dtype == np.uint8
    ys, xs = np.nonzero(np.any(img != 255, axis=2))
    # framed to fill the picture within the 5% margin, on both axes at least one way
    assert xs.min() <= 6 or ys.min() <= 6
    assert abs((xs.min() + xs.max()) / 2 - 40) <= 2 and abs((ys.min() + ys.max()) / 2 - 30) <= 2
    blank = R.render(hivox.BitGrid.empty((4, 4, 4)), size=16, method="project")
    assert np.all(blank == 255)


def test_faces_get_distinct_shades():
    img = R.render(hivox.BitGrid.from_dense(np.ones((3, 3, 3), bool)), size=64,
                   azimuth=-35, elevation=30, method="project")
    colours = {tuple(c) for c in img.reshape(-1, 3) if tuple(c) != (255, 255, 255)}
    assert len(colours) >= 3


def test_level_renders_the_hierarchy_level():
    dense = np.zeros((16, 16, 16), bool)
    dense[5, 6, 7] = True
    g = hivox.BitGrid.from_dense(dense)
    lv = R._level_grid(g, 2, "octree")
    assert lv.shape == (4, 4, 4) and lv.count() == 1
    img = R.render(g, level=2, size=32, method="project")
    assert np.any(img != 255)
    with pytest.raises(ValueError, match="`level`"):
        R.render(g, level=9)
    with pytest.raises(ValueError, match="`pyramid`"):
        R.render(g, level=1, pyramid="quad")


def test_slices_montage_shows_each_slice():
    dense = np.zeros((5, 4, 3), bool)
    dense[4, 0, 0] = True                      # x = 4 (right), y = 0 (bottom) of slice z = 0
    dense[0, 3, 2] = True                      # x = 0 (left), y = 3 (top) of slice z = 2
    img = R.slices(hivox.BitGrid.from_dense(dense), count=3, columns=3, max_width=200,
                   labels=False)
    dark = np.all(img == (38, 58, 110), axis=2)
    gap, tw, th = 4, 5, 4
    scale = (200 - 4 * gap) // (3 * tw)
    assert img.shape == (th * scale + 2 * gap, 3 * tw * scale + 4 * gap, 3)
    tile0 = dark[gap:gap + th * scale, gap:gap + tw * scale]
    tile2 = dark[gap:gap + th * scale, 3 * gap + 2 * tw * scale:3 * gap + 3 * tw * scale]
    assert tile0[-1, -1] and tile0.sum() == scale * scale
    assert tile2[0, 0] and tile2.sum() == scale * scale
    assert not dark[gap:gap + th * scale, 2 * gap + tw * scale:2 * gap + 2 * tw * scale].any()


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_slices_along_each_axis(axis):
    dense = np.zeros((3, 4, 5), bool)
    dense[1, 2, 3] = True
    img = R.slices(hivox.BitGrid.from_dense(dense), count=50, axis=axis, labels=False)
    assert np.all(img == (38, 58, 110), axis=2).any()


def test_render_argument_errors():
    g = hivox.BitGrid.empty((2, 2, 2))
    with pytest.raises(ValueError, match="`method`"):
        R.render(g, method="magic")
    with pytest.raises(ValueError, match="`size`"):
        R.render(g, size=0)
    with pytest.raises(TypeError, match="BitGrid"):
        R.render(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="`count`"):
        R.slices(g, count=0)
