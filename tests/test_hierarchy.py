"""The two OR pyramids (hivox/hierarchy.py) against the OR of the dense grid."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox
from hivox import BitGrid
from hivox._kernels.bits import pair_or_compress, popcount32

import reference as ref


@st.composite
def dense_grids(draw):
    shape = (draw(st.integers(1, 19)), draw(st.integers(1, 19)),
             draw(st.sampled_from([1, 2, 3, 31, 32, 33, 64, 65, 97, 130])))
    fill = draw(st.sampled_from([0.0, 0.01, 0.1, 0.6, 1.0]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    return rng.random(shape) < fill


def _check(g):
    h = g.hierarchy()
    dense = ref.dense(g)
    want_levels = ref.mip_levels(dense)
    want_octree = ref.octree_levels(dense)
    assert len(h.levels) == len(want_levels) and len(h.octree) == len(want_octree)
    assert h.levels[0] is g and h.octree[0] is g
    for k, (lvl, want) in enumerate(zip(h.levels, want_levels)):
        assert lvl.shape == want.shape == (-(-g.shape[0] // 2**k), -(-g.shape[1] // 2**k), g.shape[2])
        np.testing.assert_array_equal(ref.dense(lvl), want, err_msg=f"levels[{k}]")
        np.testing.assert_array_equal(lvl.pitch, g.pitch * [2.0**k, 2.0**k, 1.0])
        np.testing.assert_array_equal(lvl.origin, g.origin)
    for k, (lvl, want) in enumerate(zip(h.octree, want_octree)):
        assert lvl.shape == want.shape == tuple(-(-s // 2**k) for s in g.shape)
        np.testing.assert_array_equal(ref.dense(lvl), want, err_msg=f"octree[{k}]")
        np.testing.assert_array_equal(lvl.pitch, g.pitch * 2.0**k)
    assert h.levels[-1].shape[:2] == (1, 1)
    assert h.octree[-1].shape == (1, 1, 1)
    assert len(h.levels) == int(np.ceil(np.log2(max(g.shape[:2])))) + 1
    assert len(h.octree) == int(np.ceil(np.log2(max(g.shape)))) + 1
    return h


@given(dense_grids())
@settings(max_examples=80)
def test_pyramids_are_or_of_dense_grid(dense):
    _check(BitGrid.from_dense(dense, origin=(0.5, -1.0, 2.0), pitch=(0.25, 0.5, 1.0)))


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 1, 100), (1, 7, 1), (7, 1, 33), (2, 2, 2),
                                   (17, 9, 65), (16, 16, 64), (3, 5, 97)])
def test_odd_and_edge_shapes_single_voxels(shape):
    """Every single voxel, alone, reaches exactly one voxel of every level
    (catches a mis-indexed child, a lost last odd row or last z word)."""
    rng = np.random.default_rng(sum(shape))
    cells = [tuple(s - 1 for s in shape), (0, 0, 0)] + [
        tuple(int(rng.integers(0, s)) for s in shape) for _ in range(6)]
    for cell in cells:
        dense = np.zeros(shape, bool)
        dense[cell] = True
        h = _check(BitGrid.from_dense(dense))
        for k, lvl in enumerate(h.octree):
            assert lvl.indices().tolist() == [[c >> k for c in cell]]
        for k, lvl in enumerate(h.levels):
            assert lvl.indices().tolist() == [[cell[0] >> k, cell[1] >> k, cell[2]]]


def test_voxelized_scene_hierarchy():
    v, f = hivox.scenes.knot()
    g = hivox.voxelize(v, f, resolution=(37, 30, 70))
    _check(g)


def test_rebuild_in_place_after_revoxelizing():
    v, f = hivox.scenes.spheres()
    g = hivox.voxelize(v, f, resolution=(24, 20, 40))
    h = g.hierarchy()
    words = [lvl.words for lvl in h.levels + h.octree]
    hivox.voxelize(v * 0.5, f, out=g)
    # the cached pyramids were invalidated; rebuild() refreshes the old ones in place
    assert h.rebuild() is h
    assert all(a is b.words for a, b in zip(words, h.levels + h.octree))
    np.testing.assert_array_equal(ref.dense(h.levels[2]), ref.mip_levels(ref.dense(g))[2])
    np.testing.assert_array_equal(ref.dense(h.octree[3]), ref.octree_levels(ref.dense(g))[3])
    _check(g)


def test_built_from_words_never_dense(monkeypatch):
    """The pyramids come from the words by bitwise ORs: no dense array."""
    g = BitGrid.from_dense(np.random.default_rng(1).random((9, 10, 70)) < 0.2)
    want = [ref.dense(lvl) for lvl in _check(g).octree]
    g.invalidate()

    def no_dense(*a, **k):
        raise AssertionError("hierarchy went through a dense array")
    monkeypatch.setattr(BitGrid, "to_dense", no_dense)
    monkeypatch.setattr(np, "unpackbits", no_dense)
    h = g.hierarchy()
    monkeypatch.undo()
    for lvl, w in zip(h.octree, want):
        np.testing.assert_array_equal(ref.dense(lvl), w)


def test_bit_tricks_against_reference():
    rng = np.random.default_rng(9)
    xs = [0, 1, 2, 3, 0xFFFFFFFF, 0x80000000, 0x55555555, 0xAAAAAAAA] + [
        int(x) for x in rng.integers(0, 2**32, 500)]
    for x in xs:
        bits = [(x >> b) & 1 for b in range(32)]
        want = sum((bits[2 * b] | bits[2 * b + 1]) << b for b in range(16))
        assert pair_or_compress(x) == want, hex(x)
        assert popcount32(x) == sum(bits), hex(x)
    # a wrong answer is seen: the reference of a shifted grid differs
    dense = np.zeros((2, 2, 4), bool)
    dense[0, 0, 1] = True
    assert not np.array_equal(ref.octree_levels(dense)[1], ref.octree_levels(np.roll(dense, 1, 2))[1])
