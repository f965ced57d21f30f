"""hivox.BitGrid: the words layout and the grid convention (hivox/grid.py)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import hivox
from hivox import BitGrid
from hivox.grid import words_nbytes, words_shape

import reference as ref


@st.composite
def dense_grids(draw, max_xy=9, max_z=100):
    shape = (draw(st.integers(1, max_xy)), draw(st.integers(1, max_xy)),
             draw(st.sampled_from([1, 5, 31, 32, 33, 63, 64, 65, 97])) if draw(st.booleans())
             else draw(st.integers(1, max_z)))
    fill = draw(st.sampled_from([0.0, 0.05, 0.5, 1.0]))
    seed = draw(st.integers(0, 2**31))
    return np.random.default_rng(seed).random(shape) < fill


placements = st.tuples(
    hnp.arrays(np.float64, 3, elements=st.floats(-10, 10)),
    hnp.arrays(np.float64, 3, elements=st.floats(0.01, 5)))


# ------------------------------------------------------------------ layout

def test_words_layout_bit_b_of_word_w_is_voxel_32w_plus_b():
    dense = np.zeros((3, 2, 70), bool)
    dense[1, 0, 0] = dense[1, 0, 31] = dense[1, 0, 32] = dense[2, 1, 69] = True
    g = BitGrid.from_dense(dense)
    assert g.words.shape == (3, 2, 3) and g.words.dtype == np.uint32
    assert g.words.flags.c_contiguous
    assert g.words[1, 0, 0] == (1 | (1 << 31))
    assert g.words[1, 0, 1] == 1
    assert g.words[2, 1, 2] == 1 << (69 - 64)
    assert g.words.sum(dtype=np.uint64) == (1 | (1 << 31)) + 1 + (1 << 5)
    # the same by hand: setting a bit in the words sets that voxel
    h = BitGrid.empty((3, 2, 70))
    h.words[2, 1, 1] |= np.uint32(1 << 7)
    assert np.argwhere(h.to_dense()).tolist() == [[2, 1, 39]]


@given(dense_grids())
def test_dense_round_trip_and_queries(dense):
    g = BitGrid.from_dense(dense)
    nx, ny, nz = dense.shape
    assert g.shape == dense.shape
    assert g.words.shape == words_shape(dense.shape) == (nx, ny, -(-nz // 32))
    # bit b of words[i, j, w] is voxel (i, j, 32w + b), decoded independently
    np.testing.assert_array_equal(ref.unpack(g.words, nz), dense)
    np.testing.assert_array_equal(ref.dense(g), dense)   # also: bits past nz are 0
    assert g.count() == int(dense.sum())
    np.testing.assert_array_equal(g.indices(), np.argwhere(dense))   # C order
    assert g.indices().dtype == np.int64
    np.testing.assert_array_equal(BitGrid.from_dense(g.to_dense()).words, g.words)


def test_from_dense_nonzero_is_set_and_validates():
    a = np.zeros((2, 3, 4), np.int32)
    a[0, 1, 2] = -7
    a[1, 2, 3] = 3
    g = BitGrid.from_dense(a, origin=(1, 2, 3), pitch=0.5)
    assert g.indices().tolist() == [[0, 1, 2], [1, 2, 3]]
    np.testing.assert_array_equal(g.origin, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(g.pitch, [0.5, 0.5, 0.5])
    assert g.origin.dtype == g.pitch.dtype == np.float64
    with pytest.raises(ValueError, match="`a`"):
        BitGrid.from_dense(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="`a`"):
        BitGrid.from_dense(np.zeros((2, 0, 3)))


def test_bits_past_nz_stay_zero_after_voxelizing():
    """Geometry spanning the whole last word never sets its unused bits."""
    for nz in (1, 5, 31, 33, 63, 65, 97):
        v = np.array([[-1.0, -1.0, -5.0], [9.0, -1.0, nz + 5.0], [-1.0, 9.0, nz + 5.0],
                      [9.0, 9.0, -5.0]])
        f = [[0, 1, 2], [1, 2, 3]]
        for method in ("conservative", "paper", "single-axis"):
            g = hivox.voxelize(v, f, method=method, out=BitGrid.empty((8, 8, nz)))
            ref.dense(g)
        g = hivox.voxelize_lines([[[0.5, 0.5, -3.0], [0.5, 0.5, nz + 3.0]]],
                                 out=BitGrid.empty((2, 2, nz)))
        assert ref.dense(g)[0, 0].all()
        g = hivox.voxelize_points([[0.5, 0.5, nz], [0.5, 0.5, nz + 0.5]], out=BitGrid.empty((2, 2, nz)))
        assert g.indices().tolist() == [[0, 0, nz - 1]]


# --------------------------------------------------------------- placement

@given(dense_grids(max_xy=5, max_z=40), placements)
def test_points_are_centres_and_transform_maps_index_to_centre(dense, placement):
    origin, pitch = placement
    g = BitGrid.from_dense(dense, origin=origin, pitch=pitch)
    idx = g.indices()
    np.testing.assert_allclose(g.points(), origin + (idx + 0.5) * pitch, rtol=0, atol=1e-12)
    homog = np.c_[idx, np.ones(len(idx))]
    np.testing.assert_allclose((g.transform @ homog.T).T[:, :3], g.points(), atol=1e-12)
    assert g.transform.shape == (4, 4)
    np.testing.assert_array_equal(g.transform[3], [0, 0, 0, 1])
    # every centre is contained, and lands in its own voxel
    assert g.contains(g.points()).all()
    np.testing.assert_array_equal(ref.point_indices(g.points(), g.shape, origin, pitch), idx)
    np.testing.assert_allclose(g.bounds, [origin, origin + np.array(dense.shape) * pitch])


def test_transform_matches_trimesh_voxelgrid():
    trimesh = pytest.importorskip("trimesh")
    rng = np.random.default_rng(4)
    dense = rng.random((5, 6, 7)) < 0.3
    g = BitGrid.from_dense(dense, origin=(-1.0, 2.0, 0.5), pitch=(0.5, 0.25, 2.0))
    vg = trimesh.voxel.VoxelGrid(trimesh.voxel.encoding.DenseEncoding(dense), transform=g.transform)
    got = np.asarray(vg.points)
    np.testing.assert_allclose(got[np.lexsort(got.T[::-1])], g.points(), atol=1e-12)


def test_contains_floor_rule_closed_max_face_and_outside():
    dense = np.zeros((2, 3, 40), bool)
    dense[1, 2, 39] = True     # the max corner voxel
    dense[0, 0, 0] = True      # the min corner voxel
    dense[1, 1, 32] = True
    o, p = np.array([1.0, -2.0, 0.0]), np.array([0.5, 1.0, 0.25])
    g = BitGrid.from_dense(dense, origin=o, pitch=p)
    u = np.array([
        [2.0, 3.0, 40.0],      # max corner of the grid: last voxel (closed grid)
        [0.0, 0.0, 0.0],       # min corner
        [1.0, 1.0, 32.0],      # min corner of voxel (1, 1, 32): floor rule
        [1.0, 1.0, 31.999],    # just below: voxel (1, 0, 31), empty
        [0.99, 1.5, 32.5],     # voxel (0, 1, 32), empty
        [2.0000001, 2.5, 39.5],    # just past the max face: outside
        [-1e-9, 0.5, 0.5],     # just before the min face: outside
        [1.5, 2.5, -0.01],
        [1.5, 2.5, 1e9],
    ])
    pts = o + u * p
    np.testing.assert_array_equal(g.contains(pts),
                                  [True, True, True, False, False, False, False, False, False])
    np.testing.assert_array_equal(g.contains(pts), g.to_dense()[tuple(
        np.maximum(ref.point_indices(pts, g.shape, o, p), 0).T)] & (ref.point_indices(
            pts, g.shape, o, p) >= 0).all(axis=1))
    assert g.contains(np.zeros((0, 3))).shape == (0,)
    assert g.contains([[1.2, -1.5, 0.1]]).tolist() == [True]       # lists are fine
    with pytest.raises(ValueError, match="points"):
        g.contains(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="points"):
        g.contains([[np.nan, 0, 0]])


@given(dense_grids(max_xy=6, max_z=70), placements, st.integers(0, 2**31))
@settings(max_examples=40)
def test_contains_matches_floor_rule(dense, placement, seed):
    origin, pitch = placement
    g = BitGrid.from_dense(dense, origin=origin, pitch=pitch)
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (200, 3)) * 1.2 * np.array(dense.shape) + 0.5 * np.array(dense.shape)
    u[:50] = np.round(u[:50])      # exactly on faces, corners, the max face
    pts = origin + u * pitch
    idx = ref.point_indices(pts, g.shape, origin, pitch)
    inside = (idx >= 0).all(axis=1)
    want = np.zeros(len(pts), bool)
    want[inside] = dense[tuple(idx[inside].T)]
    np.testing.assert_array_equal(g.contains(pts), want)


# ---------------------------------------------------------- equality, copy

def test_equality_and_copy_independence():
    rng = np.random.default_rng(0)
    dense = rng.random((4, 5, 33)) < 0.4
    g = BitGrid.from_dense(dense, origin=(1, 2, 3), pitch=(0.5, 1, 2))
    h = BitGrid.from_dense(dense, origin=(1, 2, 3), pitch=(0.5, 1, 2))
    assert g == h and not (g != h)
    assert g != BitGrid.from_dense(dense, origin=(1, 2, 3.5), pitch=(0.5, 1, 2))
    assert g != BitGrid.from_dense(dense, origin=(1, 2, 3), pitch=(0.5, 1, 2.5))
    assert g != BitGrid.from_dense(dense[:, :, :32], origin=(1, 2, 3), pitch=(0.5, 1, 2))
    other = dense.copy()
    other[3, 4, 32] ^= True
    assert g != BitGrid.from_dense(other, origin=(1, 2, 3), pitch=(0.5, 1, 2))
    assert (g == "a grid") is False
    with pytest.raises(TypeError):
        hash(g)
    c = g.copy()
    assert c == g and c.words is not g.words
    assert not np.shares_memory(c.words, g.words)
    c.words[0, 0, 0] ^= np.uint32(1)
    assert c != g
    np.testing.assert_array_equal(g.to_dense(), dense)
    c.origin[0] = 99.0          # placement arrays are not shared either
    assert g.origin[0] == 1.0
    assert g.to("cpu") is g


def test_constructor_validates_words_and_placement():
    w = np.zeros((2, 3, 2), np.uint32)
    g = BitGrid(w, (2, 3, 40))
    assert g.words is w                # used as is, not copied
    np.testing.assert_array_equal(g.origin, 0.0)
    np.testing.assert_array_equal(g.pitch, 1.0)
    with pytest.raises(ValueError, match="`words`"):
        BitGrid(np.zeros((2, 3, 1), np.uint32), (2, 3, 40))
    with pytest.raises(ValueError, match="`words`"):
        BitGrid(np.zeros((2, 3, 2), np.int32), (2, 3, 40))
    with pytest.raises(ValueError, match="`shape`"):
        BitGrid(np.zeros((2, 3, 2), np.uint32), (2, 3))
    with pytest.raises(ValueError, match="`pitch`"):
        BitGrid(w, (2, 3, 40), pitch=0.0)
    with pytest.raises(ValueError, match="`pitch`"):
        BitGrid(w, (2, 3, 40), pitch=(1, -1, 1))
    with pytest.raises(ValueError, match="`origin`"):
        BitGrid(w, (2, 3, 40), origin=(0, np.inf, 0))
    with pytest.raises(ValueError, match="`origin`"):
        BitGrid(w, (2, 3, 40), origin=(0, 0))
    with pytest.raises(ValueError, match="`shape`"):
        BitGrid.empty((0, 3, 4))


@pytest.mark.parametrize("nz, bit", [(40, 8), (40, 31), (1, 1), (33, 1), (63, 31)])
def test_constructor_refuses_bits_past_nz(nz, bit):
    """Bits past nz would be counted as voxels (count(), indices()): the
    constructor refuses them, naming the column and the word."""
    w = np.zeros(words_shape((3, 2, nz)), np.uint32)
    w[2, 1, -1] = np.uint32(1 << bit)
    with pytest.raises(ValueError, match=r"bits set past nz=%d \(column \(2, 1\)" % nz):
        BitGrid(w, (3, 2, nz))
    w[2, 1, -1] = np.uint32((1 << (nz % 32)) - 1) if nz % 32 else 0   # the last valid bits: fine
    assert BitGrid(w, (3, 2, nz)).count() == (nz % 32 if nz % 32 else 0)


def test_whole_last_word_is_valid_when_nz_is_a_multiple_of_32():
    w = np.full((2, 2, 2), 0xFFFFFFFF, np.uint32)
    assert BitGrid(w, (2, 2, 64)).count() == 2 * 2 * 64


def test_replaced_words_are_checked_like_the_constructor():
    """``grid.words = ...`` (and so ``voxelize(..., out=grid)`` after it) can
    never hold words of another shape, dtype, device or with bits past nz."""
    g = BitGrid.empty((4, 5, 40))
    good = np.zeros((4, 5, 2), np.uint32)
    g.words = good
    assert g.words is good
    for bad, match in ((np.zeros((4, 5, 1), np.uint32), "shape"),
                       (np.zeros((4, 5, 2), np.int64), "uint32"),
                       ([[0]], "shape"),
                       (np.full((4, 5, 2), 0xFFFFFFFF, np.uint32), "past nz")):
        with pytest.raises(ValueError, match=f"`words`.*{match}"):
            g.words = bad
        assert g.words is good
    tri = np.array([[0.0, 0, 0], [4, 0, 0], [0, 5, 40]])
    out = hivox.voxelize(tri, [[0, 1, 2]], out=g)
    assert out is g and g.count() > 0


@pytest.mark.cuda
def test_replaced_words_must_stay_on_the_grids_device():
    g = BitGrid.empty((4, 5, 40), device="cuda")
    with pytest.raises(ValueError, match="`words` must be a GPU array"):
        g.words = np.zeros((4, 5, 2), np.uint32)
    h = BitGrid.empty((4, 5, 40))
    with pytest.raises(ValueError, match="`words` must be a NumPy array"):
        h.words = g.words


def test_empty_and_repr():
    g = BitGrid.empty((3, 4, 65), origin=(1, 1, 1), pitch=2.0)
    assert g.words.shape == (3, 4, 3) and not g.words.any() and g.count() == 0
    assert g.indices().shape == (0, 3) and g.points().shape == (0, 3)
    assert "3, 4, 65" in repr(g)
    assert g.nbytes == 3 * 4 * 3 * 4


def test_2048_cubed_fits_in_one_gib_of_words():
    # checked arithmetically: the grid is never allocated here
    assert words_shape((2048, 2048, 2048)) == (2048, 2048, 64)
    assert words_nbytes((2048, 2048, 2048)) == 2**30
    assert words_nbytes((2048, 2048, 2049)) > 2**30    # one more z word per column
    assert words_nbytes((1, 1, 1)) == 4


def test_hierarchy_is_cached_and_invalidated():
    g = BitGrid.from_dense(np.ones((4, 4, 4), bool))
    h = g.hierarchy()
    assert g.hierarchy() is h
    words = [x.words for x in h.levels + h.octree]
    g.words.fill(0)
    g.invalidate()
    # stale: the same object, rebuilt in place into the same buffers
    assert g.hierarchy() is h
    assert all(a is x.words for a, x in zip(words, h.levels + h.octree))
    assert not any(x.words.any() for x in h.levels + h.octree)
    assert g.hierarchy() is h
