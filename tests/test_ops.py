"""Boolean grid operators and resampling (hivox.ops) against dense NumPy."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

import hivox
from hivox.grid import BitGrid
from hivox.apps.ops import resample

from ref_apps import centres, uv_sphere


def random_pair(rng, shape, density=0.4, origin=(0.25, -1.0, 3.0), pitch=(0.5, 1.0, 0.25)):
    A = rng.random(shape) < density
    B = rng.random(shape) < density
    return A, B, BitGrid.from_dense(A, origin, pitch), BitGrid.from_dense(B, origin, pitch)


@given(seed=st.integers(0, 2**31 - 1), nx=st.integers(1, 6), ny=st.integers(1, 6),
       nz=st.integers(1, 100))
def test_operators_match_dense(seed, nx, ny, nz):
    rng = np.random.default_rng(seed)
    A, B, a, b = random_pair(rng, (nx, ny, nz))
    for got, want in ((a | b, A | B), (a & b, A & B), (a - b, A & ~B), (a ^ b, A ^ B), (~a, ~A)):
        assert got.same_placement(a) and got.device == "cpu"
        np.testing.assert_array_equal(got.to_dense(), want)
        # bits past nz stay clear (count() reads whole words)
        assert got.count() == int(want.sum())


def test_operators_are_new_grids():
    rng = np.random.default_rng(0)
    A, B, a, b = random_pair(rng, (3, 4, 33))
    c = a | b
    c.words[:] = 0
    np.testing.assert_array_equal(a.to_dense(), A)


@pytest.mark.parametrize("other, word", [
    (BitGrid.empty((3, 4, 34), (0.25, -1.0, 3.0), (0.5, 1.0, 0.25)), "shapes"),
    (BitGrid.empty((3, 4, 33), (0.25, -1.0, 3.5), (0.5, 1.0, 0.25)), "origins"),
    (BitGrid.empty((3, 4, 33), (0.25, -1.0, 3.0), (0.5, 1.0, 0.5)), "pitches"),
])
def test_different_placements_are_refused_with_the_difference_named(other, word):
    a = BitGrid.empty((3, 4, 33), (0.25, -1.0, 3.0), (0.5, 1.0, 0.25))
    for op in (lambda: a | other, lambda: a & other, lambda: a - other, lambda: a ^ other):
        with pytest.raises(ValueError, match=f"{word} differ.*hivox.resample"):
            op()


def test_operator_with_a_non_grid():
    a = BitGrid.empty((2, 2, 2))
    with pytest.raises(TypeError):
        a | np.zeros((2, 2, 1), np.uint32)


def ref_resample_centre(A, origin_s, pitch_s, shape_t, origin_t, pitch_t):
    u = (centres(shape_t, origin_t, pitch_t) - origin_s) / pitch_s
    n = np.asarray(A.shape)
    inside = np.all((u >= 0) & (u <= n), axis=-1)
    idx = np.minimum(np.floor(np.where(inside[..., None], u, 0)).astype(int), n - 1)
    return inside & A[idx[..., 0], idx[..., 1], idx[..., 2]]


def ref_resample_overlap(A, origin_s, pitch_s, shape_t, origin_t, pitch_t):
    out = np.zeros(shape_t, bool)
    src = np.argwhere(A)
    lo_s = origin_s + src * pitch_s
    hi_s = lo_s + pitch_s
    for idx in np.ndindex(*shape_t):
        lo = origin_t + np.asarray(idx) * pitch_t
        hi = lo + pitch_t
        eps = 1e-9 * np.asarray(pitch_s)
        ov = np.all((np.minimum(hi, hi_s) - np.maximum(lo, lo_s)) > eps, axis=1)
        out[idx] = ov.any()
    return out


@given(seed=st.integers(0, 2**31 - 1))
def test_resample_centre_matches_reference(seed):
    rng = np.random.default_rng(seed)
    A = rng.random(tuple(rng.integers(1, 9, 3))) < 0.5
    os_, ps = rng.normal(size=3), rng.uniform(0.3, 2.0, 3)
    g = BitGrid.from_dense(A, os_, ps)
    shape_t = tuple(rng.integers(1, 40, 3))
    ot, pt = os_ + rng.normal(size=3), rng.uniform(0.1, 1.5, 3)
    got = resample(g, like=BitGrid.empty(shape_t, ot, pt))
    assert got.same_placement(BitGrid.empty(shape_t, ot, pt))
    np.testing.assert_array_equal(got.to_dense(), ref_resample_centre(A, os_, ps, shape_t, ot, pt))


@given(seed=st.integers(0, 2**31 - 1))
def test_resample_overlap_matches_reference(seed):
    rng = np.random.default_rng(seed)
    A = rng.random(tuple(rng.integers(1, 7, 3))) < 0.3
    os_, ps = rng.normal(size=3), rng.uniform(0.3, 2.0, 3)
    g = BitGrid.from_dense(A, os_, ps)
    shape_t = tuple(rng.integers(1, 9, 3))
    ot, pt = os_ + rng.normal(size=3), rng.uniform(0.3, 2.5, 3)
    got = resample(g, like=BitGrid.empty(shape_t, ot, pt), rule="overlap")
    np.testing.assert_array_equal(got.to_dense(), ref_resample_overlap(A, os_, ps, shape_t, ot, pt))


def test_resample_exact_coarsening_keeps_every_voxel_and_identity_is_exact():
    rng = np.random.default_rng(3)
    A = rng.random((8, 6, 70)) < 0.05
    g = BitGrid.from_dense(A, (1.0, 2.0, 3.0), 0.5)
    coarse = resample(g, like=BitGrid.empty((4, 3, 35), (1.0, 2.0, 3.0), 1.0), rule="overlap")
    want = A.reshape(4, 2, 3, 2, 35, 2).any(axis=(1, 3, 5))
    np.testing.assert_array_equal(coarse.to_dense(), want)
    assert resample(g, like=g) == g
    assert resample(g, like=g, rule="overlap") == g


def test_resample_bad_arguments():
    g = BitGrid.empty((2, 2, 2))
    with pytest.raises(ValueError, match="`rule`"):
        resample(g, like=g, rule="nearest")
    with pytest.raises(TypeError, match="`like`"):
        resample(g, like=(2, 2, 2))


def test_csg_of_solids_matches_the_analytic_sets():
    # two spheres voxelized as solids on one placement: union, intersection
    # and difference are the sets of voxels inside by the formula, except in
    # the shell of surface voxels
    box = np.array([[-1.2, -1.2, -1.2], [1.6, 1.2, 1.2]])
    va, fa = uv_sphere(1.0, 48, 32)
    vb, fb = uv_sphere(0.8, 48, 32, centre=(0.7, 0.0, 0.1))
    a = hivox.voxelize(va, fa, bounds=box, resolution=40, fill="parity")
    b = hivox.voxelize(vb, fb, bounds=box, resolution=40, fill="parity")
    p = centres(a.shape, a.origin, a.pitch)
    da = np.linalg.norm(p, axis=-1) - 1.0
    db = np.linalg.norm(p - (0.7, 0.0, 0.1), axis=-1) - 0.8
    sure = (np.abs(da) > a.pitch[0] * 1.8) & (np.abs(db) > a.pitch[0] * 1.8)
    for got, want in ((a | b, (da < 0) | (db < 0)), (a & b, (da < 0) & (db < 0)),
                      (a - b, (da < 0) & (db >= 0))):
        np.testing.assert_array_equal(got.to_dense()[sure], want[sure])
