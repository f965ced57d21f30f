"""hivox.collide against the dense AND (same placement) and against the exact
float64 closed-box test of every voxel pair (rigid transforms)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import hivox
from hivox.apps.collide import collide
from hivox.grid import BitGrid

from ref_apps import box_pairs, rigid


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), density=st.sampled_from([0.0, 0.001, 0.01, 0.2]))
def test_same_placement_is_the_dense_and(seed, density):
    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(1, 40, 3))
    A = rng.random(shape) < density
    B = rng.random(shape) < density
    a, b = BitGrid.from_dense(A), BitGrid.from_dense(B)
    r = collide(a, b)
    assert bool(r) == (A & B).any()
    r = collide(a, b, contacts=True)
    assert bool(r) == (A & B).any() and r.pairs == (A & B).sum()
    np.testing.assert_array_equal(r.a.to_dense(), A & B)
    np.testing.assert_array_equal(r.b.to_dense(), A & B)


def test_knot_against_a_moving_copy_every_answer_is_the_dense_and():
    v, f = hivox.scenes.knot(segments=96, sides=16)
    box = np.array([[-3.2, -1.5, -1.0], [3.2, 1.5, 1.0]])
    a = hivox.voxelize(v, f, bounds=box, resolution=(80, 38, 25))
    A = a.to_dense()
    b = a.copy()
    hits = 0
    for step in range(16):
        offset = np.array([1.0, 0.3 * np.sin(2 * step), 0.2 * np.sin(step)]) * (0.15 * step)
        hivox.voxelize(v + offset, f, out=b)
        r = collide(a, b, contacts=True)
        dense = A & b.to_dense()
        assert bool(r) == dense.any()
        assert bool(collide(a, b)) == dense.any()
        np.testing.assert_array_equal(r.a.to_dense(), dense)
        hits += bool(r)
    assert 3 < hits < 16       # both answers occur


def knot_grid(n):
    v, f = hivox.scenes.knot(segments=96, sides=16)
    return hivox.voxelize(v, f, resolution=n)


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31 - 1), spread=st.sampled_from([0.3, 1.0, 2.0]),
       frontier=st.sampled_from([1, 7, None, 10**9]))
def test_rigid_transform_never_misses_and_reports_no_extra(seed, spread, frontier):
    # frontier: pairs before the parallel depth-first walks take over (1: at
    # once; 10**9: breadth first down to the voxels)
    from hivox._config import override
    with override(cpu_rigid_frontier=frontier or 0):
        a = knot_grid(14)
        b = BitGrid.from_dense(a.to_dense()[:, ::-1], a.origin + 0.1, a.pitch * 1.3)
        T = rigid(seed, spread)
        exact = box_pairs(a.to_dense(), a.origin, a.pitch, b.to_dense(), b.origin, b.pitch, T)
        r = collide(a, b, transform=T, contacts=True)
        assert bool(r) == (len(exact) > 0)
        assert bool(collide(a, b, transform=T)) == (len(exact) > 0)
        want_a = np.zeros(a.shape, bool)
        want_b = np.zeros(b.shape, bool)
        if len(exact):
            want_a[tuple(exact[:, 0].T)] = True
            want_b[tuple(exact[:, 1].T)] = True
        got_a, got_b = r.a.to_dense(), r.b.to_dense()
        # never a miss ...
        assert not (want_a & ~got_a).any() and not (want_b & ~got_b).any()
        # ... and the extra contacts against the exact answer (only boxes closer
        # than the 1e-9 slack could add any): none at generic placements
        assert r.pairs == len(exact)
        np.testing.assert_array_equal(got_a, want_a)
        np.testing.assert_array_equal(got_b, want_b)


def test_touching_faces_are_contacts():
    # b's grid moved by exactly its width: the boxes of its first layer touch
    # a's last layer face to face (closed boxes: a contact)
    A = np.zeros((4, 3, 5), bool)
    A[3, 1, 2] = True
    B = np.zeros((4, 3, 5), bool)
    B[0, 1, 2] = True
    a, b = BitGrid.from_dense(A, pitch=0.3), BitGrid.from_dense(B, pitch=0.3)
    T = np.eye(4)
    T[0, 3] = 4 * 0.3
    r = collide(a, b, transform=T, contacts=True)
    assert r and r.pairs == 1
    T[0, 3] += 1e-6
    assert not collide(a, b, transform=T)
    # a quarter turn about the touching voxels' shared face centre keeps contact
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    c = np.array([1.2, 0.45, 0.75])
    T[:3, 3] = c - T[:3, :3] @ (c - [1.2, 0, 0] + [0.0, 0, 0])
    exact = box_pairs(A, a.origin, a.pitch, B, b.origin, b.pitch, T)
    assert bool(collide(a, b, transform=T)) == (len(exact) > 0)


def test_identity_transform_includes_the_and_and_touching_neighbours():
    rng = np.random.default_rng(4)
    A = rng.random((9, 8, 40)) < 0.02
    B = rng.random((9, 8, 40)) < 0.02
    a, b = BitGrid.from_dense(A), BitGrid.from_dense(B)
    r = collide(a, b, transform=np.eye(4), contacts=True)
    assert not ((A & B) & ~r.a.to_dense()).any()
    exact = box_pairs(A, a.origin, a.pitch, B, b.origin, b.pitch, np.eye(4))
    assert r.pairs == len(exact)
    # different placements without a transform: compared in the shared world frame
    c = BitGrid.from_dense(B, origin=(0.5, 0.0, 0.0))
    exact = box_pairs(A, a.origin, a.pitch, B, c.origin, c.pitch, np.eye(4))
    assert collide(a, c, contacts=True).pairs == len(exact)


def test_accepts_hierarchies_and_refuses_bad_input():
    a = knot_grid(8)
    assert collide(a.hierarchy(), a)
    with pytest.raises(TypeError, match="`b`"):
        collide(a, a.to_dense())
    with pytest.raises(ValueError, match="4x4"):
        collide(a, a, transform=np.eye(3))
    with pytest.raises(ValueError, match="rigid"):
        collide(a, a, transform=np.diag([2.0, 1.0, 1.0, 1.0]))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ValueError, match="rigid"):
        collide(a, a, transform=bad)
    with pytest.raises(ValueError, match="`slack`"):
        collide(a, a, transform=np.eye(4), slack=-1.0)


def test_octree_read_in_place_and_hand_built_hierarchies():
    # the queries read h.octree_flat, the levels' own storage: a rebuilt
    # hierarchy is seen at once; a hierarchy assembled by hand (no flat
    # storage) has its levels packed per query and answers the same
    from hivox.hierarchy import Hierarchy
    rng = np.random.default_rng(5)
    A = rng.random((20, 9, 70)) < 0.05
    B = rng.random((20, 9, 70)) < 0.05
    a, b = BitGrid.from_dense(A), BitGrid.from_dense(B)
    ha, hb = a.hierarchy(), b.hierarchy()
    assert all(np.shares_memory(g.words, ha.octree_flat) for g in ha.octree[1:])
    r = collide(a, b, contacts=True)
    assert r.pairs == (A & B).sum() > 0
    hand = Hierarchy(a, ha.levels, ha.octree)
    assert hand.octree_flat is None
    assert collide(hand, b, contacts=True).pairs == r.pairs
    exact = box_pairs(A, a.origin, a.pitch, B, b.origin, b.pitch, np.eye(4))
    assert collide(hand, hb, transform=np.eye(4), contacts=True).pairs == len(exact)
    b.words.fill(0)
    hb.rebuild()
    assert not collide(a, b) and not collide(a, b, transform=np.eye(4))
