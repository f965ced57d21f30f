"""Solid fill (hivox.fill, voxelize(fill=...)) against float64 references:
ray parity at voxel centres on watertight meshes, the analytic solids of a
sphere and a torus, and the watertight tie rules on adversarial placements."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import ConvexHull

import hivox
from hivox.apps import fill as F
from hivox.grid import BitGrid

from ref_apps import (centres, chord_error, majority_vote, parity_inside, sphere_sdf, torus,
                      torus_sdf, uv_sphere)


def small_knot():
    return hivox.scenes.knot(segments=96, sides=16)


def jittered_like(v, n, seed):
    """A cubic grid of n^3 over the mesh with a random sub-voxel shift (generic
    position: no centre exactly on the mesh)."""
    rng = np.random.default_rng(seed)
    lo, hi = v.min(0), v.max(0)
    h = (hi - lo).max() / (n - 2)
    origin = lo - h + rng.uniform(0, h, 3)
    return BitGrid.empty((n, n, n), origin, h)


def test_parity_knot_matches_ray_parity():
    v, f = small_knot()
    like = jittered_like(v, 40, 1)
    got = F.interior(v, f, like=like).to_dense()
    ref = parity_inside(v, f, like.shape, like.origin, like.pitch)
    assert ref.sum() > 1000
    np.testing.assert_array_equal(got, ref)


def test_parity_spheres_scene_anisotropic():
    v, f = hivox.scenes.spheres()
    rng = np.random.default_rng(2)
    shape = (45, 38, 29)
    lo, hi = v.min(0) - 0.05, v.max(0) + 0.05
    pitch = (hi - lo) / shape
    origin = lo + rng.uniform(0, 1, 3) * pitch * 0.5
    like = BitGrid.empty(shape, origin, pitch)
    got = F.interior(v, f, like=like).to_dense()
    ref = parity_inside(v, f, shape, origin, pitch)
    assert ref.sum() > 100
    np.testing.assert_array_equal(got, ref)


def cube(lo, hi):
    """Closed axis-aligned box, 12 triangles, each face split on a diagonal."""
    c = np.array([[x, y, z] for x in (lo, hi) for y in (lo, hi) for z in (lo, hi)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [(a, b, c_) for a, b, c_, d in quads] + [(a, c_, d) for a, b, c_, d in quads]
    return c, np.array(f, np.int64)


def test_parity_column_through_shared_diagonal_counts_once():
    # Guards against the "diagonal streak": the column centres (i+.5, i+.5)
    # lie exactly on the diagonal edge shared by the two triangles of the top
    # and bottom faces; counted twice, those columns would come out empty.
    v, f = cube(0.0, 4.0)
    like = BitGrid.empty((6, 6, 6), (-1.0, -1.0, -1.0), 1.0)
    got = F.interior(v, f, like=like).to_dense()
    want = np.zeros((6, 6, 6), bool)
    want[1:5, 1:5, 1:5] = True
    np.testing.assert_array_equal(got, want)


def test_parity_centres_on_the_surface_follow_the_documented_perturbation():
    # every face of the box [0.5, 3.5]^3 passes through voxel centres: the
    # perturbation (+x, +y, -z) puts x = 0.5, y = 0.5, z = 3.5 inside and
    # x = 3.5, y = 3.5, z = 0.5 outside, exactly 3^3 voxels
    v, f = cube(0.5, 3.5)
    got = F.interior(v, f, like=BitGrid.empty((5, 5, 5))).to_dense()
    want = np.zeros((5, 5, 5), bool)
    want[0:3, 0:3, 1:4] = True
    np.testing.assert_array_equal(got, want)
    # vote: each axis has its own perturbation, so only the centres off the
    # surface are fixed; none outside the closed box is ever set
    vote = F.interior(v, f, like=BitGrid.empty((5, 5, 5)), fill="vote").to_dense()
    assert vote[1:3, 1:3, 1:3].all() and not vote[4].any() and not vote[:, 4].any()
    assert not vote[:, :, 4].any()


def test_parity_pole_vertex_on_a_column_centre():
    # 24 triangles meet at each pole, exactly on the column centre (4.5, 4.5)
    v, f = uv_sphere(3.3, slices=24, stacks=12, centre=(4.5, 4.5, 4.75))
    got = F.interior(v, f, like=BitGrid.empty((9, 9, 10))).to_dense()
    p = centres((9, 9, 10), (0, 0, 0), 1.0)
    sdf = sphere_sdf(p, 3.3, (4.5, 4.5, 4.75))
    band = chord_error(v, f, lambda q: sphere_sdf(q, 3.3, (4.5, 4.5, 4.75)))
    sure = np.abs(sdf) > band
    np.testing.assert_array_equal(got[sure], (sdf < 0)[sure])
    assert got[4, 4].sum() >= 5      # the pole column is filled, not inverted


@pytest.mark.parametrize("fill", ["parity", "vote"])
def test_analytic_torus_and_sphere(fill):
    tv, tf = torus(1.0, 0.4, 64, 32)
    sv, sf = uv_sphere(0.9, 48, 32, centre=(0.0, 0.0, 1.2))
    v = np.concatenate([tv, sv])
    f = np.concatenate([tf, sf + len(tv)])
    like = BitGrid.empty((36, 36, 40), (-1.53, -1.51, -0.47), 0.086)
    got = F.interior(v, f, like=like, fill=fill).to_dense()
    p = centres(like.shape, like.origin, like.pitch)
    inside = (torus_sdf(p) < 0) | (sphere_sdf(p, 0.9, (0, 0, 1.2)) < 0)
    band = max(chord_error(tv, tf, torus_sdf),
               chord_error(sv, sf, lambda q: sphere_sdf(q, 0.9, (0, 0, 1.2))))
    sure = (np.abs(torus_sdf(p)) > band) & (np.abs(sphere_sdf(p, 0.9, (0, 0, 1.2))) > band)
    assert sure.mean() > 0.8 and inside[sure].sum() > 1000
    np.testing.assert_array_equal(got[sure], inside[sure])


def hull(points):
    return points, ConvexHull(points).simplices.astype(np.int64)


@settings(max_examples=15)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(4, 24))
def test_parity_random_hulls_match_reference(seed, n):
    rng = np.random.default_rng(seed)
    parts = [hull(rng.normal(size=(n, 3)) * rng.uniform(0.3, 1.0) + rng.normal(size=3) * 0.8)
             for _ in range(2)]
    v = np.concatenate([parts[0][0], parts[1][0]])
    f = np.concatenate([parts[0][1], parts[1][1] + len(parts[0][0])])
    shape = tuple(rng.integers(3, 24, 3))
    lo = v.min(0) - rng.uniform(-0.5, 0.5, 3)
    pitch = (v.max(0) + rng.uniform(-0.5, 0.5, 3) - lo) / shape
    pitch = np.abs(pitch) + 0.05
    got = F.interior(v, f, like=BitGrid.empty(shape, lo, pitch)).to_dense()
    # overlapping hulls: parity makes their intersection outside, in both
    np.testing.assert_array_equal(got, parity_inside(v, f, shape, lo, pitch))


def broken_knot(seed, n_delete):
    v, f = small_knot()
    rng = np.random.default_rng(seed)
    keep = np.ones(len(f), bool)
    keep[rng.choice(len(f), n_delete, replace=False)] = False
    return v, f[keep]


def test_vote_is_the_majority_of_three_parities_and_fixes_cracks():
    v, f = broken_knot(3, 6)
    like = jittered_like(v, 32, 4)
    args = (like.shape, like.origin, like.pitch)
    with pytest.warns(F.NotWatertightWarning):
        parity = F.interior(v, f, like=like).to_dense()
    with pytest.warns(F.NotWatertightWarning, match="fill='vote' is wrong where"):
        vote = F.interior(v, f, like=like, fill="vote").to_dense()
    np.testing.assert_array_equal(vote, majority_vote(v, f, *args))
    intact = parity_inside(*small_knot(), *args)
    assert (vote != intact).sum() < (parity != intact).sum()


def test_winding_number_matches_parity_when_closed_and_survives_holes():
    v, f = hivox.scenes.knot(segments=48, sides=10)
    like = jittered_like(v, 20, 5)
    ref = parity_inside(v, f, like.shape, like.origin, like.pitch)
    np.testing.assert_array_equal(F.interior(v, f, like=like, fill="winding").to_dense(), ref)
    keep = np.ones(len(f), bool)
    keep[::37] = False                        # 26 holes
    holed = F.interior(v, f[keep], like=like, fill="winding").to_dense()
    assert (holed != ref).sum() <= 0.02 * ref.sum()


def test_flood_encloses_the_parity_interior():
    v, f = small_knot()
    like = jittered_like(v, 40, 6)
    surface = hivox.voxelize(v, f, out=like.copy())
    flood = (hivox.voxelize(v, f, out=like.copy(), fill="flood")).to_dense()
    parity = hivox.voxelize(v, f, out=like.copy(), fill="parity").to_dense()
    assert not (parity & ~flood).any()
    extra = flood & ~parity                   # outside pockets walled in by the shell
    assert extra.sum() <= 0.01 * parity.sum()
    np.testing.assert_array_equal(F.fill_enclosed(surface).to_dense(), flood)


def test_voxelize_fill_is_surface_or_interior():
    v, f = small_knot()
    like = jittered_like(v, 24, 7)
    surface = hivox.voxelize(v, f, out=like.copy(), method="paper").to_dense()
    solid = hivox.voxelize(v, f, out=like.copy(), method="paper", fill="parity").to_dense()
    np.testing.assert_array_equal(solid, surface | parity_inside(v, f, like.shape, like.origin,
                                                                  like.pitch))


def test_parity_reports_open_meshes_and_not_closed_ones():
    v, f = small_knot()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hivox.voxelize(v, f, resolution=16, fill="parity")
    with pytest.warns(F.NotWatertightWarning, match=r"3 edge\(s\)"):
        hivox.voxelize(v, f[1:], resolution=16, fill="parity")
    dup = np.concatenate([f, f[:1]])          # a duplicated face opens its 3 edges too
    with pytest.warns(F.NotWatertightWarning):
        F.interior(v, dup, resolution=16)
    assert F.open_edges(f).shape == (0, 2)
    assert F.open_edges(f[1:]).shape == (3, 2)


def test_bad_fill_is_refused_before_any_work():
    v, f = small_knot()
    with pytest.raises(ValueError, match="`fill` must be"):
        hivox.voxelize(v, f, resolution=8, fill="inside")
    with pytest.raises(ValueError, match="`fill` must be"):
        F.interior(v, f, resolution=8, fill=None)
    with pytest.raises(TypeError, match="`like`"):
        F.interior(v, f, like=np.zeros((2, 2, 2)))
    with pytest.raises(TypeError, match="`grid`"):
        F.fill_enclosed("grid")


def test_empty_mesh_and_mesh_outside_the_grid():
    like = BitGrid.empty((4, 5, 40))
    assert F.interior(np.zeros((0, 3)), np.zeros((0, 3), np.int64), like=like).count() == 0
    v, f = cube(0.0, 1.0)
    # entirely below the grid in z: every column line crosses it twice below
    got = F.interior(v + [1, 1, -5], f, like=like)
    assert got.count() == 0
    # straddling the top: crossings above the grid are counted, nothing leaks
    got = F.interior(v * [2, 2, 10] + [1, 1, 35], f, like=like).to_dense()
    want = np.zeros(like.shape, bool)
    want[1:3, 1:3, 35:] = True
    np.testing.assert_array_equal(got, want)
