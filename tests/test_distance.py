"""hivox.distance_field against scipy.ndimage.distance_transform_edt."""

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.ndimage import distance_transform_edt as edt

from hivox.apps.distance import distance_field
from hivox.grid import BitGrid

from ref_apps import centres, torus_sdf

RTOL = 2e-6      # float32 storage of the squared distances


def check(A, pitch, **kw):
    g = BitGrid.from_dense(A, (0.3, -2.0, 1.0), pitch)
    got = distance_field(g, **kw)
    assert got.shape == A.shape
    return got


@given(seed=st.integers(0, 2**31 - 1), nx=st.integers(1, 12), ny=st.integers(1, 12),
       nz=st.integers(1, 70), density=st.sampled_from([0.002, 0.03, 0.3, 0.9]))
def test_unsigned_matches_scipy_anisotropic(seed, nx, ny, nz, density):
    rng = np.random.default_rng(seed)
    A = rng.random((nx, ny, nz)) < density
    A.flat[rng.integers(A.size)] = True
    pitch = rng.uniform(0.2, 3.0, 3)
    got = check(A, pitch)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, edt(~A, sampling=pitch), rtol=RTOL, atol=0)


@given(seed=st.integers(0, 2**31 - 1))
def test_signed_is_outside_minus_inside(seed):
    rng = np.random.default_rng(seed)
    A = rng.random(tuple(rng.integers(2, 14, 3))) < 0.5
    A.flat[0], A.flat[-1] = True, False
    pitch = rng.uniform(0.2, 3.0, 3)
    got = check(A, pitch, signed=True)
    np.testing.assert_allclose(got, edt(~A, sampling=pitch) - edt(A, sampling=pitch),
                               rtol=RTOL, atol=1e-6)


def test_solid_torus_signed_field():
    # a solid grid (voxel centres inside a torus), anisotropic voxels
    shape, pitch = (48, 45, 20), np.array([0.06, 0.065, 0.05])
    p = centres(shape, (-1.44, -1.46, -0.5), pitch)
    A = torus_sdf(p) < 0
    solid = BitGrid.from_dense(A, (-1.44, -1.46, -0.5), pitch)
    got = distance_field(solid, signed=True)
    ref = edt(~A, sampling=pitch) - edt(A, sampling=pitch)
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=1e-6)
    assert (got[A] < 0).all() and (got[~A] > 0).all()
    # a coarse distance field approximates the analytic one to a voxel
    assert np.abs(got - torus_sdf(p)).max() < 1.5 * pitch.max()


def test_max_distance_clamps_and_uint8_quantizes():
    rng = np.random.default_rng(5)
    A = rng.random((20, 18, 45)) < 0.004
    pitch = (0.5, 0.7, 0.3)
    ref = edt(~A, sampling=pitch)
    got = check(A, pitch, max_distance=2.0)
    np.testing.assert_allclose(got, np.minimum(ref, 2.0), rtol=RTOL)
    u8 = check(A, pitch, max_distance=2.0, dtype="uint8")
    assert u8.dtype == np.uint8
    want = np.minimum(np.floor(np.minimum(ref, 2.0) / (2.0 / 255) + 0.5), 255)
    near_half = np.abs((np.minimum(ref, 2.0) / (2.0 / 255)) % 1.0 - 0.5) < 1e-4
    np.testing.assert_array_equal(u8[~near_half], want[~near_half])
    assert np.abs(u8.astype(int) - want).max() <= 1
    # default step: the smallest pitch, so codes are distances in voxels
    u8 = check(A, pitch, dtype=np.uint8)
    want = np.minimum(np.floor(ref / 0.3 + 0.5), 255)
    near_half = np.abs((ref / 0.3) % 1.0 - 0.5) < 1e-4
    np.testing.assert_array_equal(u8[~near_half], want[~near_half])


def test_empty_and_full_grids():
    empty = BitGrid.empty((3, 4, 5))
    assert np.isinf(distance_field(empty)).all()
    assert (distance_field(empty, max_distance=1.5) == np.float32(1.5)).all()
    assert (distance_field(empty, dtype="uint8") == 255).all()
    full = BitGrid.from_dense(np.ones((3, 4, 5), bool))
    assert (distance_field(full) == 0).all()
    assert np.isneginf(distance_field(full, signed=True)).all()


def test_bad_arguments():
    g = BitGrid.empty((2, 2, 2))
    with pytest.raises(ValueError, match="`dtype`"):
        distance_field(g, dtype="float64")
    with pytest.raises(ValueError, match="`max_distance`"):
        distance_field(g, max_distance=0)
    with pytest.raises(TypeError, match="`max_distance`"):
        distance_field(g, max_distance="far")
    with pytest.raises(ValueError, match="signed"):
        distance_field(g, signed=True, dtype="uint8")
    with pytest.raises(TypeError, match="`grid`"):
        distance_field(np.zeros((2, 2, 2), bool))
