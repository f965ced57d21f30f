"""hivox.voxelize / voxelize_points / voxelize_lines against the float64
oracles of tests/reference.py, plus the voxelizers' invariants (translation,
symmetry, containment between methods, thread-count independence).

Grids are small (<= ~40 per axis); nz runs past 32 and 64 so that columns
span several words, and past a non-multiple of 32 so that the last word is
partial.
"""

import os

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import hivox
from hivox import BitGrid

import reference as ref

METHODS = ("conservative", "paper", "single-axis")
# HIVOX_HYPOTHESIS_SCALE=10 runs ten times the examples (a thorough local run)
SCALE = float(os.environ.get("HIVOX_HYPOTHESIS_SCALE", "1"))


def examples(n):
    return settings(max_examples=max(1, int(n * SCALE)))


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One Numba thread for the many small calls of this module: on a loaded
    machine every parallel launch waits for a worker to be scheduled
    (~20 ms).  The parallel paths are exercised, with every thread count,
    by the race-freedom tests, which set the thread count themselves."""
    import numba
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


# ----------------------------------------------------------------- helpers

def run(verts, faces, shape, origin, pitch, method, **kw):
    """Voxelize into a grid placed exactly (out= fixes shape/origin/pitch)."""
    g = BitGrid.empty(shape, origin, pitch)
    r = hivox.voxelize(np.asarray(verts, np.float64), np.asarray(faces, np.int64),
                       method=method, out=g, **kw)
    assert r is g
    return ref.dense(g)


def tolerance(verts, faces, origin, pitch):
    """1e-6 voxel, scaled up for coordinates beyond 1000 voxels from the
    origin: float64 rounding grows with the magnitude (far vertices are
    tested for clipping, not for 1e-6 voxel accuracy)."""
    u = np.abs(ref.grid_units(verts, origin, pitch)[np.asarray(faces, np.int64).ravel()])
    return ref.TOLERANCE * max(1.0, float(u.max(initial=0.0)) / 1000.0)


def assert_conservative_ok(d, verts, faces, shape, origin, pitch, tol=None):
    """Implementation between the shrunk and grown reference (1e-6 voxel)."""
    tol = tolerance(verts, faces, origin, pitch) if tol is None else tol
    lo, hi = ref.conservative_bounds(verts, faces, shape, origin, pitch, tol=tol)
    missing = np.argwhere(lo & ~d)
    extra = np.argwhere(d & ~hi)
    assert missing.size == 0 and extra.size == 0, (
        f"conservative: {len(missing)} voxels missing (e.g. {missing[:4].tolist()}), "
        f"{len(extra)} extra beyond 1e-6 voxel (e.g. {extra[:4].tolist()}); shape {tuple(shape)}, "
        f"triangles in grid units {ref.grid_units(verts, origin, pitch)[np.asarray(faces)].tolist()}")


def assert_sampled_ok(d, verts, faces, shape, origin, pitch, method, tol=None, **alpha):
    """Implementation between the certain and possible fragments (rounding
    below 1e-6 voxel); returns the count of voxels that differ from the exact
    reference (ties decided the other way)."""
    tol = tolerance(verts, faces, origin, pitch) if tol is None else tol
    certain, possible = ref.sampled_bounds(verts, faces, shape, origin, pitch, method, tol=tol,
                                           **alpha)
    missing = np.argwhere(certain & ~d)
    extra = np.argwhere(d & ~possible)
    assert missing.size == 0 and extra.size == 0, (
        f"{method}: {len(missing)} voxels missing (e.g. {missing[:4].tolist()}), {len(extra)} "
        f"extra (e.g. {extra[:4].tolist()}); shape {tuple(shape)}, triangles in grid units "
        f"{ref.grid_units(verts, origin, pitch)[np.asarray(faces)].tolist()}")
    exact = ref.sampled_bounds(verts, faces, shape, origin, pitch, method, tol=0.0, **alpha)[0]
    return int((exact != d).sum())


# dyadic pitches keep grid units exact (ties land exactly on faces/centres)
PITCHES = st.one_of(st.sampled_from([0.25, 0.5, 1.0, 1.5, 2.0, 0.125]),
                    st.floats(0.05, 4.0, allow_nan=False, allow_infinity=False))


@st.composite
def placements(draw, max_xy=14, max_z=70):
    shape = (draw(st.integers(1, max_xy)), draw(st.integers(1, max_xy)), draw(st.integers(1, max_z)))
    pitch = np.array([draw(PITCHES) for _ in range(3)])
    origin = np.array([draw(st.one_of(st.integers(-4, 4).map(float), st.floats(-5, 5))) for _ in range(3)])
    return shape, origin, pitch


def coord(n):
    """A grid-unit coordinate on an axis of n voxels: anywhere around the grid,
    on integers (voxel faces), halves (pixel centres), or just off them."""
    return st.one_of(
        st.floats(-3.0, n + 3.0, allow_nan=False),
        st.integers(-2, n + 2).map(float),
        st.integers(-4, 2 * n + 4).map(lambda k: k / 2.0),
        st.tuples(st.integers(0, n), st.sampled_from([-1e-7, 1e-7, -1e-12, 1e-12, 4e-16])).map(sum),
        st.sampled_from([-1e9, 1e9, -1e6, 1e6]),          # far: clipped exactly
    )


@st.composite
def triangles(draw, shape, max_tris=4):
    """Grid-unit triangles, including degenerate and axis-aligned ones."""
    tris = []
    for _ in range(draw(st.integers(1, max_tris))):
        t = np.array([[draw(coord(shape[a])) for a in range(3)] for _ in range(3)])
        kind = draw(st.sampled_from(["free", "free", "free", "small", "flat", "dup", "line"]))
        if kind == "small":   # a triangle within about a voxel
            t[1:] = t[0] + np.array([[draw(st.floats(-1.5, 1.5)) for _ in range(3)] for _ in range(2)])
        elif kind == "flat":  # constant coordinate along one axis
            a = draw(st.integers(0, 2))
            t[:, a] = t[0, a]
        elif kind == "dup":   # two equal vertices
            t[2] = t[1]
        elif kind == "line":  # collinear
            t[2] = t[0] + draw(st.floats(-2, 2)) * (t[1] - t[0])
        tris.append(t)
    return np.concatenate(tris)


def world(gu, origin, pitch):
    return origin + gu * pitch


@st.composite
def scenes_(draw, max_xy=14, max_z=70, max_tris=4):
    shape, origin, pitch = draw(placements(max_xy, max_z))
    gu = draw(triangles(shape, max_tris))
    verts = world(gu, origin, pitch)
    faces = np.arange(len(verts)).reshape(-1, 3)
    return verts, faces, shape, origin, pitch


# ---------------------------------------------------------- reference checks

def test_reference_known_cases():
    shape, o, p = (4, 4, 40), np.zeros(3), np.ones(3)
    f = [[0, 1, 2]]
    # inside one voxel
    d = ref.conservative([[1.2, 1.2, 33.2], [1.7, 1.3, 33.4], [1.3, 1.8, 33.9]], f, shape, o, p)
    assert np.argwhere(d).tolist() == [[1, 1, 33]]
    # on the face z = 33: both closed boxes touch it
    d = ref.conservative([[1.2, 1.2, 33], [1.7, 1.3, 33], [1.3, 1.8, 33]], f, shape, o, p)
    assert np.argwhere(d).tolist() == [[1, 1, 32], [1, 1, 33]]
    # a point on a voxel corner touches 8 boxes
    d = ref.conservative([[2, 2, 32]] * 3, f, shape, o, p)
    assert d.sum() == 8
    # shrinking by the tolerance drops face contacts, growing keeps them
    lo, hi = ref.conservative_bounds([[2, 2, 32]] * 3, f, shape, o, p)
    assert lo.sum() == 0 and hi.sum() == 8
    # sampled: a pixel centre on an edge counts (closed), depth on a face floors
    tri = [[1.5, 1.5, 7.0], [3.5, 1.5, 7.0], [1.5, 3.5, 7.0]]
    d = ref.sampled(tri, f, shape, o, p, "single-axis")
    assert sorted(map(tuple, np.argwhere(d).tolist())) == [(1, 1, 7), (1, 2, 7), (1, 3, 7),
                                                            (2, 1, 7), (2, 2, 7), (3, 1, 7)]
    # a depth exactly on the max face belongs to the last voxel
    d = ref.sampled([[0, 0, 40], [4, 0, 40], [0, 4, 40]], f, shape, o, p, "single-axis")
    assert d[:, :, 39].sum() == 10 and d.sum() == 10


def test_reference_against_linear_programming():
    """The SAT oracle against an independent one: triangle ∩ box as a linear
    feasibility problem in barycentric coordinates (scipy's linprog)."""
    from scipy.optimize import linprog
    rng = np.random.default_rng(7)
    shape, o, p = (6, 6, 6), np.zeros(3), np.ones(3)
    checked = 0
    for _ in range(6):
        tri = rng.uniform(-0.5, 6.5, (3, 3))
        if _ == 5:
            tri[2] = tri[1]    # degenerate: a segment
        lo, hi = ref.conservative_bounds(tri, [[0, 1, 2]], shape, o, p, tol=1e-6)
        exact = ref.conservative(tri, [[0, 1, 2]], shape, o, p)
        for idx in np.ndindex(shape):
            box_lo, box_hi = np.array(idx) - 1e-9, np.array(idx) + 1 + 1e-9
            # lambda >= 0, sum = 1, box_lo <= lambda @ tri <= box_hi
            res = linprog(np.zeros(3), A_ub=np.vstack([tri.T, -tri.T]),
                          b_ub=np.concatenate([box_hi, -box_lo]), A_eq=np.ones((1, 3)),
                          b_eq=[1.0], bounds=[(0, None)] * 3, method="highs")
            feasible = res.status == 0
            if feasible:
                assert hi[idx], (tri, idx)
            else:
                assert not lo[idx], (tri, idx)
            assert exact[idx] == feasible or hi[idx] != lo[idx]
            checked += 1
    assert checked == 6 * 216


def test_reference_float_filter_agrees_with_exact_arithmetic():
    """The oracle's float64 fast path and its exact integer fallback give the
    same answer on every candidate voxel (ties and slivers included)."""
    from fractions import Fraction
    rng = np.random.default_rng(12)
    shape = (7, 6, 9)
    tris = [rng.uniform(-1, 8, (3, 3)) for _ in range(6)]
    tris += [np.round(rng.uniform(-1, 8, (3, 3)) * 2) / 2 for _ in range(6)]   # ties
    tris += [np.array([[0.5, 0.5, 1.1], [6.5, 5.5, 8.3], [3.5, 3.0, 4.7 + 1e-13]])]  # sliver
    for tri in tris:
        for h in (Fraction(1, 2), Fraction(1, 2) + Fraction(1e-6), Fraction(1, 2) - Fraction(1e-6)):
            idx = ref._box_grid(np.zeros(3, np.int64), np.array(shape) - 1)
            fast = ref._sat_hits(tri, idx, h)
            exact = ref._ExactTriangle(tri)
            np.testing.assert_array_equal(fast, [exact.hits(q, h) for q in idx])


def test_reference_detects_wrong_answers():
    """The comparisons fail on a deliberately wrong answer."""
    rng = np.random.default_rng(3)
    shape, o, p = (10, 9, 37), np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.4, 0.3])
    verts = o + rng.uniform(0, 1, (3, 3)) * np.array(shape) * p
    f = [[0, 1, 2]]
    d = run(verts, f, shape, o, p, "conservative")
    assert d.sum() > 10
    assert_conservative_ok(d, verts, f, shape, o, p)
    wrong = d.copy()
    wrong[tuple(np.argwhere(d)[0])] = False     # a hole
    with pytest.raises(AssertionError, match="1 voxels missing"):
        assert_conservative_ok(wrong, verts, f, shape, o, p)
    wrong = d.copy()
    wrong[tuple(np.argwhere(~d)[0])] = True     # a stray voxel
    with pytest.raises(AssertionError, match="1 extra"):
        assert_conservative_ok(wrong, verts, f, shape, o, p)
    # a sampling answer off by one voxel in depth is seen as mismatches
    s = run(verts, f, shape, o, p, "single-axis")
    r = ref.sampled(verts, f, shape, o, p, "single-axis")
    np.testing.assert_array_equal(s, r)
    assert (np.roll(s, 1, axis=2) != r).sum() > 0


# --------------------------------------------------- property tests: methods

@given(scenes_())
@examples(150)
def test_conservative_matches_reference(case):
    verts, faces, shape, origin, pitch = case
    d = run(verts, faces, shape, origin, pitch, "conservative")
    assert_conservative_ok(d, verts, faces, shape, origin, pitch)


@pytest.mark.parametrize("method", ["paper", "single-axis"])
@given(case=scenes_())
@examples(100)
def test_sampling_matches_reference(method, case):
    verts, faces, shape, origin, pitch = case
    d = run(verts, faces, shape, origin, pitch, method)
    assert_sampled_ok(d, verts, faces, shape, origin, pitch, method)


@pytest.mark.parametrize("ties", [False, True], ids=["generic", "ties"])
@pytest.mark.parametrize("method", ["paper", "single-axis"])
def test_sampling_agreement_sweep(method, ties, record_property):
    """Many random triangles and placements; reports the mismatch count
    against the exact reference.  ``ties``: vertices on a 1/4-voxel lattice
    with dyadic pitches, so pixel centres fall exactly on edges and depths
    exactly on faces, where only exact arithmetic is sure to agree."""
    rng = np.random.default_rng(11)
    bad = total = 0
    for _ in range(40):
        shape = tuple(int(s) for s in rng.integers([3, 3, 20], [30, 30, 90]))
        pitch = rng.choice([0.25, 0.5, 1.0, 2.0], 3) if ties else rng.uniform(0.2, 2.0, 3)
        origin = rng.integers(-3, 3, 3).astype(float) if ties else rng.uniform(-3, 3, 3)
        gu = rng.uniform(-0.3, 1.3, (12, 3)) * np.array(shape)
        if ties:
            gu = np.round(gu * 4) / 4
        verts = world(gu, origin, pitch)
        faces = np.arange(12).reshape(4, 3)
        d = run(verts, faces, shape, origin, pitch, method)
        bad += assert_sampled_ok(d, verts, faces, shape, origin, pitch, method)
        total += d.size
    record_property("mismatched_voxels", bad)
    record_property("voxels", total)
    print(f"\n{method} ({'ties' if ties else 'generic'}): {bad} mismatched voxels of {total} "
          f"({100 * (1 - bad / total):.5f} % agree)")
    assert bad <= 1e-4 * total


# ------------------------------------------------------- adversarial cases

REGRESSIONS = [
    # a near-collinear triangle (a sliver): its float normal points anywhere,
    # and the normal axis of the separating-axis test wrongly separated boxes
    # the triangle passes through (holes)
    ("conservative", (2, 1, 2), [[5.0, 1.0, 0.0], [0.0, -1e-07, 2.0], [-2.5, -0.50000015, 3.0]]),
    ("conservative", (7, 1, 3), [[0.0, 0.0, 0.0], [10.0, 1.0, 3.0], [3.75, 0.37500000000000006, 1.125]]),
    ("conservative", (6, 7, 40), [[0.3, 0.2, 1.5], [5.6, 6.1, 38.3], [2.95, 3.15, 19.9]]),
    # a triangle at constant x on a voxel face: the -x projection's slab test
    # rejected the row its fragments belong to (rounding at the slab face)
    ("paper", (3, 1, 1), [[3.0, 0.0, 0.0], [3.0, -2.0, 0.0], [3.0, 2.00001, 1.0]]),
    ("paper", (5, 4, 6), [[2.0, 0.3, 0.1], [2.0, 3.9, 1.4], [2.0, 1.1, 5.7]]),
    # a row the triangle misses gives the empty interval (inf, -inf), and
    # converting inf to an int (undefined in LLVM) set a stray voxel
    ("single-axis", (7, 1, 1), [[6.0, 0.0, 0.0], [6.5, -1e-07, 0.0], [6.0, -5.168613567005017e-164, 0.0]]),
]


@pytest.mark.parametrize("method, shape, tri", REGRESSIONS)
def test_regressions(method, shape, tri):
    gu, o, p = np.array(tri), np.zeros(3), np.ones(3)
    d = run(gu, [[0, 1, 2]], shape, o, p, method)
    if method == "conservative":
        assert_conservative_ok(d, gu, [[0, 1, 2]], shape, o, p)
    else:
        assert_sampled_ok(d, gu, [[0, 1, 2]], shape, o, p, method)
    assert d.any() == (shape != (7, 1, 1))      # the last case is empty


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("offset", [0.0, 4e-16, -4e-16, 1e-12, 0.5])
def test_axis_aligned_triangle_on_and_near_faces(method, axis, offset):
    """A triangle at constant coordinate 3 + offset along ``axis`` (its own
    dominant projection): one sheet of voxels, never a hole from rounding."""
    shape = (8, 9, 40)
    gu = np.array([[0.2, 0.3, 1.1], [7.7, 0.4, 30.5], [0.5, 8.6, 38.2]])
    gu[:, axis] = 3.0 + offset
    o, p = np.zeros(3), np.ones(3)
    f = [[0, 1, 2]]
    d = run(gu, f, shape, o, p, method)
    if method == "conservative":
        assert_conservative_ok(d, gu, f, shape, o, p)
        return
    r = ref.sampled(gu, f, shape, o, p, method)
    if method == "single-axis" and axis != 2:
        assert r.sum() == 0 and d.sum() == 0   # zero-area -z projection
        return
    np.testing.assert_array_equal(d, r)
    # one layer exactly where the plane is
    layer = int(np.floor(3.0 + offset))
    assert d.any() and np.all(np.argwhere(d)[:, axis] == layer)


@pytest.mark.parametrize("method", METHODS)
def test_huge_triangle_spanning_many_work_items(method):
    """One triangle across the whole grid (split into many row items)."""
    shape, o, p = (37, 33, 70), np.array([-1.0, 2.0, 0.5]), np.array([0.3, 0.25, 0.2])
    gu = np.array([[-5.0, -3.0, 2.0], [45.0, 3.0, 68.0], [10.0, 40.0, 35.0]])
    v = world(gu, o, p)
    d = run(v, [[0, 1, 2]], shape, o, p, method)
    assert d.sum() > 800
    if method == "conservative":
        assert_conservative_ok(d, v, [[0, 1, 2]], shape, o, p)
    else:
        assert assert_sampled_ok(d, v, [[0, 1, 2]], shape, o, p, method) <= 1e-4 * d.size


FAR_AND_HUGE = {   # grid units; far past int64 once converted to voxel indices
    "far": [[1e25, 1e25, 1e25], [2e25, 1e25, 1e25], [1e25, 2e25, 1e25]],
    "far_negative": [[-1e25, -1e25, 3.0], [-2e25, -1e25, 3.0], [-1e25, -2e25, 3.0]],
    "huge_ground_plane": [[-1e22, -1e22, 3.3], [3e22, -1e22, 3.3], [-1e22, 3e22, 3.3]],
    "huge_wall": [[4.3, -1e20, -1e20], [4.3, 3e20, -1e20], [4.3, -1e20, 3e20]],
    "huge_tilted": [[-1e20, -1e20, -1e20], [3e20, -1e20, 1e20], [-1e20, 3e20, 2e20]],
    "large_ground_plane": [[-1e12, -1e12, 3.3], [3e12, -1e12, 3.3], [-1e12, 3e12, 3.3]],
}


def test_interval_helpers_clamp_before_int_conversion():
    """The interval -> index helpers clamp before converting to int: a float
    past int64, or the empty interval (inf, -inf), is undefined behaviour in
    compiled code (LLVM fptosi), and an interval covering the grid once came
    out empty."""
    import math
    from hivox._kernels import raster as R
    assert R.centre_span(-1e30, 1e30, 5) == (0, 4)
    assert R.centre_span(-1e30, 2.2, 5) == (0, 1)
    j0, j1 = R.centre_span(1e30, 2e30, 5)
    assert j0 > j1
    for lo, hi in ((math.inf, -math.inf), (math.nan, math.nan)):
        j0, j1 = R.centre_span(lo, hi, 5)
        assert j0 > j1 and j1 >= -1      # empty, and no garbage index
    assert R.triangle_row_span(-1e22, 3e22, -1e22, 8) == (0, 7)
    r0, r1 = R.triangle_row_span(1e25, 2e25, 1e25, 8)
    assert r0 > r1


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", sorted(FAR_AND_HUGE))
def test_far_and_huge_triangles(method, name):
    """Valid input whose voxel indices overflow int64: clipped exactly, a
    huge ground plane still fills its layer (float -> int of such values is
    undefined, so it must be clamped before the conversion)."""
    tri, shape, o, p = np.array(FAR_AND_HUGE[name]), (8, 9, 40), np.zeros(3), np.ones(3)
    d = run(tri, [[0, 1, 2]], shape, o, p, method)
    if method == "conservative":
        assert_conservative_ok(d, tri, [[0, 1, 2]], shape, o, p, tol=ref.TOLERANCE)
    else:
        assert_sampled_ok(d, tri, [[0, 1, 2]], shape, o, p, method, tol=ref.TOLERANCE)
    if name == "huge_ground_plane":
        assert d[:, :, 3].all() and d.sum() == 72


@pytest.mark.parametrize("method", METHODS)
def test_geometry_outside_is_clipped_not_wrapped(method):
    shape, o, p = (8, 8, 40), np.zeros(3), np.ones(3)
    # entirely outside on every side, some close (within a voxel of the grid)
    outside = []
    for axis in range(3):
        for lo in (-3.0, shape[axis] + 0.01):
            t = np.array([[1.2, 1.3, 1.4], [6.5, 2.2, 30.1], [2.2, 6.7, 12.3]])
            t[:, axis] = lo + np.array([0.0, 1.0, 2.5]) * (1.0 if lo > 0 else 0.9)
            if lo < 0:
                t[:, axis] = np.minimum(t[:, axis], -0.01)
            outside.append(t)
    v = np.concatenate(outside)
    f = np.arange(len(v)).reshape(-1, 3)
    assert run(v, f, shape, o, p, method).sum() == 0
    # half inside: only the inside part, nothing wrapped to the far side
    t = np.array([[-20.0, 1.2, 20.3], [20.0, 4.2, 25.3], [0.0, 7.5, 60.0]])
    d = run(t, [[0, 1, 2]], shape, o, p, method)
    assert d.any()
    if method == "conservative":
        assert_conservative_ok(d, t, [[0, 1, 2]], shape, o, p)
    else:
        assert assert_sampled_ok(d, t, [[0, 1, 2]], shape, o, p, method) == 0


@pytest.mark.parametrize("method", ["paper", "single-axis"])
def test_max_face_belongs_to_last_voxel(method):
    """The top face of a box mesh sits exactly on the grid's max face with the
    default placement; it must not vanish (closed grid)."""
    import trimesh
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    g = hivox.voxelize(box, resolution=8, method=method)
    d = ref.dense(g)
    assert d[:, :, 7].all() and d[:, :, 0].all()   # top and bottom faces
    r = ref.sampled(box.vertices, box.faces, g.shape, g.origin, g.pitch, method)
    np.testing.assert_array_equal(d, r)


def test_degenerate_triangles_conservative():
    """Zero-area triangles are valid: a point marks the voxel(s) holding it,
    a segment the voxels it crosses."""
    shape, o, p = (6, 7, 40), np.array([0.5, -1.0, 2.0]), np.array([0.5, 0.25, 0.125])
    pt = o + np.array([2.3, 4.6, 35.2]) * p
    g = hivox.voxelize(np.array([pt, pt, pt]), [[0, 1, 2]], out=BitGrid.empty(shape, o, p))
    assert np.argwhere(ref.dense(g)).tolist() == [[2, 4, 35]]
    g1 = hivox.voxelize(np.array([pt, pt, pt]), [[0, 0, 0]], out=BitGrid.empty(shape, o, p))
    assert g1 == g
    # on a voxel corner: the 8 boxes that touch it (closed boxes)
    corner = o + np.array([3.0, 2.0, 33.0]) * p
    g = hivox.voxelize(np.array([corner] * 3), [[0, 1, 2]], out=BitGrid.empty(shape, o, p))
    assert ref.dense(g).sum() == 8
    # a segment as a degenerate triangle equals voxelize_lines and the oracle
    a, b = o + np.array([0.3, 0.2, 1.5]) * p, o + np.array([5.6, 6.1, 38.3]) * p
    for tri in ([a, b, b], [a, a, b], [a, b, 0.5 * (a + b)]):
        g = hivox.voxelize(np.array(tri), [[0, 1, 2]], out=BitGrid.empty(shape, o, p))
        lo = ref.segments([[a, b]], shape, o, p, -1e-6)
        hi = ref.segments([[a, b]], shape, o, p, 1e-6)
        d = ref.dense(g)
        assert (lo <= d).all() and (d <= hi).all()
        assert d.sum() >= 40
    # sampling methods: zero-area projections produce nothing
    for m in ("paper", "single-axis"):
        g = hivox.voxelize(np.array([a, b, b]), [[0, 1, 2]], method=m,
                           out=BitGrid.empty(shape, o, p))
        assert g.count() == 0


# ------------------------------------------------------------ points, lines

@given(placements(), st.lists(st.tuples(st.floats(-2, 80), st.floats(-2, 80), st.floats(-2, 80)),
                              max_size=40), st.booleans())
def test_points_match_reference(placement, pts_gu, on_faces):
    shape, origin, pitch = placement
    gu = np.array(pts_gu, dtype=np.float64).reshape(-1, 3)
    if on_faces:
        gu = np.round(gu)          # exactly on faces, including the max face
    pts = world(gu, origin, pitch)
    g = hivox.voxelize_points(pts, out=BitGrid.empty(shape, origin, pitch))
    np.testing.assert_array_equal(ref.dense(g), ref.points(pts, shape, origin, pitch))


def test_points_floor_rule_and_max_face():
    shape, o, p = (4, 4, 33), np.zeros(3), np.ones(3)
    pts = [[0, 0, 0], [4, 4, 33], [1.999999, 2.0, 32.5], [-1e-300, 1, 1], [4.0000001, 1, 1],
           [2, 2, 33.0000001]]
    g = hivox.voxelize_points(pts, out=BitGrid.empty(shape, o, p))
    assert sorted(map(tuple, g.indices().tolist())) == [(0, 0, 0), (1, 2, 32), (3, 3, 32)]


@given(scenes_(max_tris=3))
@examples(80)
def test_lines_match_reference(case):
    verts, _, shape, origin, pitch = case
    segs = verts[: 2 * (len(verts) // 2)].reshape(-1, 2, 3)
    g = hivox.voxelize_lines(segs, out=BitGrid.empty(shape, origin, pitch))
    d = ref.dense(g)
    lo = ref.segments(segs, shape, origin, pitch, -ref.TOLERANCE)
    hi = ref.segments(segs, shape, origin, pitch, ref.TOLERANCE)
    assert (lo <= d).all() and (d <= hi).all(), (np.argwhere(lo & ~d)[:4], np.argwhere(d & ~hi)[:4])


def test_lines_placement_from_segments():
    segs = np.array([[[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0], [0.0, 2.0, 0.0]]])
    g = hivox.voxelize_lines(segs, resolution=16)
    assert g.shape == (16, 16, 16)
    d = ref.dense(g)
    # endpoints are in the grid (the default bounds are the segments' box)
    assert g.contains(segs.reshape(-1, 3)).all()
    assert d.sum() >= 16
    with pytest.raises(ValueError, match="segments"):
        hivox.voxelize_lines(np.zeros((3, 3)))


# ---------------------------------------------------------------- invariants

@given(placements(max_xy=10, max_z=40), st.data())
@examples(40)
def test_translation_by_whole_voxels_shifts_grid(placement, data):
    shape, origin, pitch = placement
    # dyadic everything: world <-> grid units is exact, so the shift is exact
    pitch = np.array([data.draw(st.sampled_from([0.25, 0.5, 1.0, 2.0])) for _ in range(3)])
    origin = np.round(origin * 4) / 4
    gu = np.round(data.draw(triangles(shape, 3)) * 64) / 64
    verts = world(gu, origin, pitch)
    faces = np.arange(len(verts)).reshape(-1, 3)
    t = np.array([data.draw(st.integers(-3, 3)) for _ in range(3)])
    method = data.draw(st.sampled_from(METHODS))
    # mesh and grid moved together: identical words, origin moved
    a = run(verts, faces, shape, origin, pitch, method)
    b = run(verts + t * pitch, faces, shape, origin + t * pitch, pitch, method)
    np.testing.assert_array_equal(a, b)
    # mesh moved inside a fixed grid: voxels shifted by t, except at exact
    # ties (a pixel centre on an edge, a face touched) that rounding may
    # decide differently at another position: those the reference marks
    big = tuple(s + 8 for s in shape)
    base = origin - 4 * pitch
    c = run(verts, faces, big, base, pitch, method)
    e = run(verts + t * pitch, faces, big, base, pitch, method)
    inner = tuple(slice(4, 4 + s) for s in shape)
    shifted = tuple(slice(4 + ti, 4 + ti + s) for ti, s in zip(t, shape))
    if method == "conservative":
        sure, maybe = ref.conservative_bounds(verts, faces, big, base, pitch)
    else:
        sure, maybe = ref.sampled_bounds(verts, faces, big, base, pitch, method)
    differ = c[inner] != e[shifted]
    assert not (differ & ~(maybe & ~sure)[inner]).any(), np.argwhere(differ).tolist()


def test_translation_with_default_placement():
    v, f = hivox.scenes.spheres()
    v = np.round(v * 1024) / 1024
    g = hivox.voxelize(v, f, resolution=(16, 32, 64), method="paper")
    # bounds and mesh moved by 5 voxels along x and -3 along z (dyadic: exact)
    shift = np.array([5, 0, -3]) * g.pitch
    h = hivox.voxelize(v + shift, f, resolution=(16, 32, 64), method="paper")
    np.testing.assert_array_equal(h.words, g.words)
    np.testing.assert_allclose(h.origin, g.origin + shift, atol=1e-12)


@pytest.fixture(scope="module")
def knot_grids():
    v, f = hivox.scenes.knot()
    return v, f, {m: hivox.voxelize(v, f, resolution=32, method=m) for m in METHODS}


def test_subset_chain_on_knot(knot_grids):
    _, _, g = knot_grids
    c, p, s = (ref.dense(g[m]) for m in METHODS)
    assert s.sum() > 0 and s.sum() < p.sum() < c.sum()
    assert not (p & ~c).any(), "paper must be a subset of conservative"
    assert not (s & ~p).any(), "single-axis must be a subset of paper"


@given(scenes_(max_tris=4))
@examples(60)
def test_subset_chain_random(case):
    verts, faces, shape, origin, pitch = case
    c, p, s = (run(verts, faces, shape, origin, pitch, m) for m in METHODS)
    assert not (s & ~p).any(), "single-axis must be a subset of paper"
    # paper fragments are points of the triangle: inside the grown conservative set
    _, hi = ref.conservative_bounds(verts, faces, shape, origin, pitch)
    assert not (p & ~hi).any()
    # ... and in the implementation's own conservative set, but for face ties
    lo, _ = ref.conservative_bounds(verts, faces, shape, origin, pitch, tol=1e-9)
    assert not (p & ~c & lo).any()


SLIVERS = [  # near-collinear triangles whose pixel centres lie on the long edge
    [[0.5, 0.5, 1.1227315004354124], [7.5, 7.5, 25.545116281025546],
     [4.674100283197158, 4.674100283197156, 15.685800533151303]],
    [[0.5, 0.5, 0.8261231308442313], [7.5, 7.5, 28.37085831238534],
     [3.5785561287478997, 3.578556128747902, 12.940125031968707]],
]


@pytest.mark.parametrize("method", ["paper", "single-axis"])
@pytest.mark.parametrize("tri", SLIVERS)
def test_sliver_fragments_stay_on_the_triangle(method, tri):
    """A fragment is a point of the triangle, so paper and single-axis stay
    inside conservative also for slivers, whose plane float64 cannot
    interpolate: extrapolating it put fragments voxels away from the triangle
    (fixed by interpolating along the pixel row's span, raster.span_depth)."""
    shape, o, p = (8, 8, 32), np.zeros(3), np.ones(3)
    tri = np.array(tri)
    d = run(tri, [[0, 1, 2]], shape, o, p, method)
    _, hi = ref.conservative_bounds(tri, [[0, 1, 2]], shape, o, p)
    assert d.any()
    assert not (d & ~hi).any(), np.argwhere(d & ~hi).tolist()


def _outside_component(solid):
    """6-connected flood fill of the empty voxels from outside the grid."""
    from scipy import ndimage
    free = np.pad(~solid, 1, constant_values=True)
    labels, _ = ndimage.label(free)            # default structure: 6-connected
    return (labels == labels[0, 0, 0])[1:-1, 1:-1, 1:-1]


def test_knot_shell_separates_inside_from_outside(knot_grids):
    v, f, g = knot_grids
    rings = v.reshape(552, 48, 3).mean(axis=1)    # centreline points, inside the tube
    out_c = _outside_component(ref.dense(g["conservative"]))
    idx = ref.point_indices(rings, g["conservative"].shape, g["conservative"].origin,
                            g["conservative"].pitch)
    assert (idx >= 0).all()
    reached = out_c[idx[:, 0], idx[:, 1], idx[:, 2]]
    assert not reached.any(), f"{reached.sum()} inside points reached from outside"
    # the fill is meaningful: it reaches most of the grid
    assert out_c.mean() > 0.5
    # single-axis leaks (Figure 2 of the paper): the fill reaches the inside
    out_s = _outside_component(ref.dense(g["single-axis"]))
    assert out_s[idx[:, 0], idx[:, 1], idx[:, 2]].any()


@pytest.mark.parametrize("resolution", [20, 37])
def test_spheres_shells_are_closed(resolution):
    v, f = hivox.scenes.spheres()
    g = hivox.voxelize(v, f, resolution=resolution, method="conservative")
    out = _outside_component(ref.dense(g))
    centres = v.reshape(81, -1, 3).mean(axis=1)
    idx = ref.point_indices(centres, g.shape, g.origin, g.pitch)
    assert not out[idx[:, 0], idx[:, 1], idx[:, 2]].any()


def test_single_axis_holes_on_steep_surface():
    """Figure 2 of the paper: a surface steep to z, voxelized along -z only,
    lets a 6-connected path through it; paper and conservative do not."""
    n = 24
    # the plane x = 0.2 z + 6 across the whole grid (two triangles)
    ys = [-1.0, n + 1.0]
    zs = [-1.0, n + 1.0]
    pts = np.array([[0.2 * z + 6.0, y, z] for z in zs for y in ys])
    faces = [[0, 1, 3], [0, 3, 2]]
    shape, o, p = (n, n, n), np.zeros(3), np.ones(3)
    for method, leaks in (("single-axis", True), ("paper", False), ("conservative", False)):
        d = run(pts, faces, shape, o, p, method)
        from scipy import ndimage
        labels, _ = ndimage.label(~d)
        # is the region in front of the plane connected to the one behind it?
        front, back = labels[0, n // 2, n // 2], labels[n - 1, n // 2, n // 2]
        assert front and back
        assert (front == back) == leaks, method
        if method == "single-axis":
            # holes: most z columns hold a single voxel where the plane crosses many
            assert d.sum() < ref.sampled(pts, faces, shape, o, p, "paper").sum() / 2


# ------------------------------------------------------------ race freedom

def test_race_free_and_thread_count_independent():
    import numba
    v, f = hivox.scenes.knot()
    threads = numba.config.NUMBA_NUM_THREADS
    old = numba.get_num_threads()
    try:
        for method in METHODS:
            results = []
            for n in sorted({1, 2, threads}):
                numba.set_num_threads(n)
                for _ in range(6 if n > 1 else 1):
                    results.append(hivox.voxelize(v, f, resolution=(61, 64, 70), method=method).words)
            for w in results[1:]:
                np.testing.assert_array_equal(w, results[0])
    finally:
        numba.set_num_threads(old)


def test_race_free_many_triangles_in_one_word():
    """Thousands of tiny triangles, each setting one bit of the same few
    words: a lost update would drop bits."""
    import numba
    rng = np.random.default_rng(5)
    k = rng.integers(0, 64, 20000)
    col = rng.integers(0, 2, 20000)
    # inside voxel (col, 0, k), covering its -z pixel centre: every method
    # sets exactly that voxel
    base = np.stack([col + 0.2, np.full(20000, 0.2), k + 0.2], axis=1)
    verts = np.concatenate([base, base + [0.7, 0.0, 0.1], base + [0.0, 0.7, 0.2]])
    n = len(base)
    faces = np.stack([np.arange(n), np.arange(n) + n, np.arange(n) + 2 * n], axis=1)
    want = np.zeros((2, 1, 64), bool)
    want[col, 0, k] = True
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        for _ in range(20):
            for method in METHODS:
                g = run(verts, faces, (2, 1, 64), np.zeros(3), np.ones(3), method)
                np.testing.assert_array_equal(g, want)
    finally:
        numba.set_num_threads(old)


# ------------------------------------------------------------------ alpha

def _leaf_texture():
    """64x64 alpha: an opaque disc with a transparent checker notch."""
    yy, xx = np.mgrid[0:64, 0:64]
    a = ((xx - 32) ** 2 + (yy - 32) ** 2 < 28 ** 2).astype(np.uint8) * 255
    a[(xx // 8 + yy // 8) % 3 == 0] = 0
    rgba = np.zeros((64, 64, 4), np.uint8)
    rgba[..., 1] = 120
    rgba[..., 3] = a
    return rgba


def _leaf_quads(rng, n, shape):
    """Tree-like leaves: randomly oriented quads with the full [0,1]^2 uv."""
    verts, uvs, faces = [], [], []
    for q in range(n):
        c = rng.uniform(0.2, 0.8, 3) * np.array(shape)
        e1, e2 = rng.normal(size=(2, 3))
        e1 *= rng.uniform(3, 8) / np.linalg.norm(e1)
        e2 = np.cross(e1, e2)
        e2 *= rng.uniform(3, 8) / np.linalg.norm(e2)
        verts += [c - e1 - e2, c + e1 - e2, c + e1 + e2, c - e1 + e2]
        uvs += [[0, 0], [1, 0], [1, 1], [0, 1]]
        faces += [[4 * q, 4 * q + 1, 4 * q + 2], [4 * q, 4 * q + 2, 4 * q + 3]]
    return np.array(verts), np.array(faces), np.array(uvs, float)


@pytest.mark.parametrize("method", ["paper", "single-axis"])
def test_alpha_killed_fragments_match_reference(method):
    rng = np.random.default_rng(2)
    shape, o, p = (32, 30, 40), np.array([-1.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0])
    v, f, uv = _leaf_quads(rng, 12, shape)
    tex = _leaf_texture()
    v = world(v, o, p)
    d = run(v, f, shape, o, p, method, uv=uv, texture=tex, alpha_threshold=0.5)
    alpha = tex[..., 3].astype(np.float32) / 255.0
    bad = assert_sampled_ok(d, v, f, shape, o, p, method, uv=uv[f], alpha=alpha, threshold=0.5)
    assert bad <= 1e-4 * d.size, bad
    full = run(v, f, shape, o, p, method)
    assert not (d & ~full).any()
    assert d.sum() < 0.9 * full.sum() and d.sum() > 0.2 * full.sum()   # a real cut
    # per-corner uv gives the same; an opaque texture kills nothing
    d2 = run(v, f, shape, o, p, method, uv=uv[f], texture=tex[..., 3])
    np.testing.assert_array_equal(d, d2)
    d3 = run(v, f, shape, o, p, method, uv=uv, texture=np.ones((4, 4), np.float32))
    np.testing.assert_array_equal(d3, full)
    # threshold above every alpha kills everything
    assert run(v, f, shape, o, p, method, uv=uv, texture=tex, alpha_threshold=1.5).sum() == 0


def test_alpha_on_tree_leaves():
    """A slice of the paper's tree scene (leaf quads and its texture)."""
    v, f, uv, tex = hivox.scenes.tree(return_texture=True)
    rng = np.random.default_rng(0)
    f = f[rng.choice(len(f), 300, replace=False)]
    g = hivox.voxelize(v, f, resolution=40, method="paper", uv=uv, texture=tex)
    alpha = tex[..., 3].astype(np.float32) / 255.0
    d = ref.dense(g)
    bad = assert_sampled_ok(d, v, f, g.shape, g.origin, g.pitch, "paper", uv=uv[f], alpha=alpha)
    assert bad <= 1e-4 * d.size
    assert d.sum() < hivox.voxelize(v, f, resolution=40, method="paper").count()


# ------------------------------------------------------------- input kinds

def test_accepts_trimesh_scene_and_files(tmp_path):
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    want = hivox.voxelize(np.asarray(m.vertices), np.asarray(m.faces), resolution=16)
    assert hivox.voxelize(m, resolution=16) == want
    # a Scene is flattened in world placement
    scene = trimesh.Scene()
    scene.add_geometry(m, transform=trimesh.transformations.translation_matrix([3.0, 0, 0]))
    scene.add_geometry(m.copy())
    both = np.concatenate([m.vertices, m.vertices + [3.0, 0, 0]])
    faces = np.concatenate([m.faces, m.faces + len(m.vertices)])
    assert hivox.voxelize(scene, resolution=24) == hivox.voxelize(both, faces, resolution=24)
    # files
    for ext in ("obj", "stl", "ply"):
        path = tmp_path / f"sphere.{ext}"
        m.export(path)
        g = hivox.voxelize(path, resolution=16)
        assert g.shape == (16, 16, 16)
        assert g == hivox.voxelize(str(path), resolution=16)
        # file formats may reorder/merge vertices, never move them
        np.testing.assert_allclose(g.origin, want.origin, atol=1e-6)
        assert abs(g.count() - want.count()) <= 0.02 * want.count()
    # int vertex arrays and lists are accepted
    g = hivox.voxelize([[0, 0, 0], [4, 0, 0], [0, 4, 4]], [[0, 1, 2]], resolution=4)
    assert g.count() > 0


# --------------------------------------------------------------- placement

def test_resolution_n_is_cube_centred_on_bounds():
    v = np.array([[0.0, 0.0, 0.0], [4.0, 2.0, 1.0], [1.0, 1.0, 0.5]])
    g = hivox.voxelize(v, [[0, 1, 2]], resolution=8)
    assert g.shape == (8, 8, 8)
    np.testing.assert_allclose(g.pitch, 0.5)
    centre = 0.5 * (g.bounds[0] + g.bounds[1])
    np.testing.assert_allclose(centre, [2.0, 1.0, 0.5])
    np.testing.assert_allclose(g.bounds[1] - g.bounds[0], 4.0)


def test_resolution_tuple_per_axis_pitch():
    v = np.array([[0.0, 0.0, 0.0], [4.0, 2.0, 1.0], [1.0, 1.0, 0.5]])
    g = hivox.voxelize(v, [[0, 1, 2]], resolution=(8, 5, 33))
    assert g.shape == (8, 5, 33)
    np.testing.assert_allclose(g.pitch, [0.5, 0.4, 1 / 33])
    np.testing.assert_allclose(g.bounds, [[0, 0, 0], [4, 2, 1]], atol=1e-12)


def test_pitch_shape_and_origin():
    v = np.array([[1.0, 2.0, 3.0], [2.05, 2.5, 3.0001], [1.0, 2.0, 3.3]])
    g = hivox.voxelize(v, [[0, 1, 2]], pitch=0.1)
    assert g.shape == (11, 5, 3)
    np.testing.assert_allclose(g.pitch, 0.1, rtol=1e-12)
    np.testing.assert_allclose(g.origin, [1.0, 2.0, 3.0])
    g = hivox.voxelize(v, [[0, 1, 2]], pitch=(0.5, 0.25, 1.0))
    assert g.shape == (3, 2, 1)
    # a flat mesh still gets one voxel on its flat axis
    flat = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    g = hivox.voxelize(flat, [[0, 1, 2]], pitch=0.25)
    assert g.shape == (4, 4, 1)
    assert g.contains(flat).all()


def test_explicit_bounds_align_grids():
    b = np.array([[-1.0, -1.0, -1.0], [3.0, 3.0, 3.0]])
    # 20-bit dyadic coordinates: v + 1 is exact, and no tie with a voxel face
    v = np.round(np.array([[0.1, 0.2, 0.3], [0.9, 0.2, 0.3], [0.1, 0.8, 0.7]]) * 2**20 + 0.37) / 2**20
    g1 = hivox.voxelize(v, [[0, 1, 2]], resolution=16, bounds=b)
    g2 = hivox.voxelize(v + 1.0, [[0, 1, 2]], resolution=16, bounds=b)
    assert g1.same_placement(g2)
    np.testing.assert_allclose(g1.origin, -1.0)
    np.testing.assert_allclose(g1.pitch, 0.25)
    d1, d2 = ref.dense(g1), ref.dense(g2)
    np.testing.assert_array_equal(d1[:-4, :-4, :-4], d2[4:, 4:, 4:])
    # bounds smaller than the mesh clip it
    g3 = hivox.voxelize(v, [[0, 1, 2]], resolution=(4, 4, 4), bounds=[[0, 0, 0], [0.5, 0.5, 0.5]])
    assert 0 < g3.count() < 64


def test_flat_axis_handling():
    flat = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    g = hivox.voxelize(flat, [[0, 1, 2]], resolution=8)
    assert g.shape == (8, 8, 8)
    assert g.count() > 0
    assert g.contains(flat).all()
    g = hivox.voxelize(flat, [[0, 1, 2]], resolution=(8, 4, 3))
    assert g.shape == (8, 4, 3)
    # the flat axis gets the largest other pitch, centred on the plane
    np.testing.assert_allclose(g.pitch, [0.25, 0.25, 0.25])
    np.testing.assert_allclose(g.origin[2] + 1.5 * g.pitch[2], 1.0)
    assert g.contains(flat).all()


@given(st.lists(st.tuples(*(st.floats(-1e3, 1e3, allow_nan=False),) * 3), min_size=1, max_size=6),
       st.sampled_from(["n", "tuple", "pitch"]), st.integers(1, 40))
@examples(200)
def test_default_placement_keeps_every_input_point(pts, mode, n):
    """The default bounds are the input's box: every input point lands in the
    grid, also the extremes, where rounding of (p - origin) / pitch could
    otherwise put them a hair outside."""
    pts = np.array(pts)
    ext = pts.max(0) - pts.min(0)
    if mode == "n":
        assume(ext.max() > 1e-6)
        kw = {"resolution": n}
    elif mode == "tuple":
        assume(ext.max() > 1e-6)
        kw = {"resolution": (n, max(1, n // 2), n + 3)}
    else:
        assume(ext.max() > 1e-6)
        kw = {"pitch": max(ext.max(), 1e-3) / n}
    g = hivox.voxelize_points(pts, **kw)
    assert g.contains(pts).all(), (g, pts, g.to_grid_units(pts))
    idx = ref.point_indices(pts, g.shape, g.origin, g.pitch)
    assert (idx >= 0).all()


@pytest.mark.parametrize("method", METHODS)
def test_default_placement_keeps_the_mesh_box_faces(method):
    """A box mesh with default placement: the faces on the min and max faces
    of the grid are kept on every axis, for awkward extents."""
    import trimesh
    for ext, n in (((0.3, 0.7, 1.1), 9), ((1e-3, 3.3, 0.1), (5, 7, 33)), ((2.2, 2.2, 2.2), 7)):
        box = trimesh.creation.box(extents=ext)
        box.apply_translation([0.1, -0.3, 0.7])
        g = hivox.voxelize(box, resolution=n, method=method)
        d = ref.dense(g)
        if method == "single-axis":
            assert d[:, :, 0].any() and d[:, :, -1].any()
            continue
        # resolution=N: only the longest axis spans the cube
        for a in ([int(np.argmax(ext))] if isinstance(n, int) else range(3)):
            if g.shape[a] == 1:
                continue
            assert np.take(d, 0, axis=a).any() and np.take(d, -1, axis=a).any(), (ext, n, a)


# ------------------------------------------------------------------- out=

def test_out_reuse_clears_and_keeps_words():
    v, f = hivox.scenes.spheres()
    g = hivox.voxelize(v, f, resolution=(20, 18, 40))
    words = g.words
    before = g.count()
    h = g.hierarchy()
    # another mesh, same grid: cleared first (no stale bits), same words array
    g2 = hivox.voxelize(v[:100] * 0.5, f[f.max(axis=1) < 100], out=g)
    assert g2 is g and g.words is words
    assert 0 < g.count() < before
    fresh = hivox.voxelize(v[:100] * 0.5, f[f.max(axis=1) < 100],
                           out=BitGrid.empty(g.shape, g.origin, g.pitch))
    np.testing.assert_array_equal(g.words, fresh.words)
    # the cached hierarchy is stale: rebuilt in place (same object, same
    # buffers) from the new words
    assert g.hierarchy() is h
    np.testing.assert_array_equal(ref.dense(g.hierarchy().levels[-1]), ref.dense(g).any(axis=(0, 1))[None, None])
    # points and lines reuse too
    hivox.voxelize_points(v[:10], out=g)
    assert g.words is words and g.count() <= 10
    hivox.voxelize_lines(v[:10].reshape(5, 2, 3), out=g)
    assert g.words is words and g.count() >= 1
    # method change into the same grid
    hivox.voxelize(v, f, method="single-axis", out=g)
    np.testing.assert_array_equal(
        g.words, hivox.voxelize(v, f, method="single-axis", out=fresh).words)


@pytest.mark.parametrize("method", METHODS)
def test_items_inside_set_voxels_are_skipped_exactly(method):
    """A work item whose bounding box (or, conservative, a row whose
    candidate columns) is all set already is skipped (raster.box_already_set,
    raster.all_set).  The skip must be invisible: a dense soup, where most
    triangles land inside voxels others set, equals the OR of its triangles
    voxelized one at a time (where nothing is ever skipped), whatever the
    face order, and duplicated faces change nothing."""
    rng = np.random.default_rng(11)
    shape, o, p = (10, 9, 40), np.zeros(3), np.ones(3)
    centres = rng.uniform([1, 1, 1], [9, 8, 39], (300, 3))
    verts = (centres[:, None, :] + rng.normal(scale=0.9, size=(300, 3, 3))).reshape(-1, 3)
    faces = np.arange(900).reshape(300, 3)
    alone = np.zeros(shape, bool)
    for f in faces:
        alone |= run(verts, f[None], shape, o, p, method)
    soup = run(verts, faces, shape, o, p, method)
    np.testing.assert_array_equal(soup, alone)
    if method == "conservative":
        assert soup.mean() > 0.3      # dense: the skips really happen
    np.testing.assert_array_equal(run(verts, faces[::-1], shape, o, p, method), alone)
    np.testing.assert_array_equal(run(verts, np.concatenate([faces, faces]), shape, o, p, method),
                                  alone)


def test_all_set_helpers_against_dense():
    """raster.box_already_set / all_set say True exactly when every voxel of
    the box is set (random boxes over word edges, boxes with one voxel
    missing), in the whole grid and in a window."""
    from hivox._kernels import raster as R
    rng = np.random.default_rng(3)
    shape = (6, 7, 70)
    for trial in range(300):
        dense = np.ones(shape, bool)
        lo = rng.integers(0, shape, 3)
        # z extents up to the whole column: boxes of one, two and three words
        hi = np.minimum(lo + rng.integers(0, (4, 4, 70)), np.array(shape) - 1)
        if trial % 2:
            dense[tuple(rng.integers(lo, hi + 1))] = False      # one hole in the box
        dense &= rng.random(shape) < 0.999 if trial % 3 == 0 else True
        g = BitGrid.from_dense(dense)
        want = bool(dense[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].all())
        # a triangle whose closed-cell extents are exactly the box in y and z
        ys = (lo[1] + 0.5, hi[1] + 0.5, lo[1] + 0.5)
        zs = (lo[2] + 0.5, lo[2] + 0.5, hi[2] + 0.5)
        got = R.box_already_set(*ys, *zs, int(lo[0]), int(hi[0]), g.words, shape[1], shape[2], 0, 0, 0)
        assert got == want, (lo, hi)
        rows = [R.all_set(g.words, i, i, int(lo[1]), int(hi[1]), int(lo[2]), int(hi[2]), 0)
                for i in range(lo[0], hi[0] + 1)]
        assert all(rows) == want
        box = R.all_set(g.words, int(lo[0]), int(hi[0]), int(lo[1]), int(hi[1]), int(lo[2]),
                        int(hi[2]), 0)
        assert box == want, ("all_set", lo, hi)
        # the same box seen through a window starting at (1, 2, 32)
        if lo[0] >= 1 and lo[1] >= 2 and lo[2] >= 32:
            win = g.words[1:, 2:, 1:].copy()
            got = R.box_already_set(*ys, *zs, int(lo[0]), int(hi[0]), win, shape[1], shape[2],
                                    1, 2, 32)
            assert got == want, ("window", lo, hi)
    # a box of more than SKIP_CHECK_WORDS words is not scanned (False, even fully set);
    # one of exactly that many is
    full = BitGrid.from_dense(np.ones((8, 8, 64), bool)).words
    assert R.SKIP_CHECK_WORDS == 4 * 8 * 2
    assert R.all_set(full, 0, 3, 0, 7, 0, 63, 0)
    assert not R.all_set(full, 0, 4, 0, 7, 0, 63, 0)
    assert not R.box_already_set(0.5, 7.5, 0.5, 0.5, 0.5, 63.5, 0, 4, full, 8, 64, 0, 0, 0)
    assert R.box_already_set(0.5, 7.5, 0.5, 0.5, 0.5, 63.5, 0, 3, full, 8, 64, 0, 0, 0)


def test_phase_face_takes_every_face_exactly_once():
    """The GPU voxelizer's order (``raster.phase_face``): for every number of
    faces and of phases (more phases than faces included), the slots' faces
    below F are 0 .. F-1, each exactly once."""
    from hivox._kernels import raster as R
    for nf in list(range(1, 70)) + [1000, 4099]:
        for spread in (1, 2, 3, 7, 16, 40, 5000):
            per = -(-nf // spread)
            got = [R.phase_face(x, per, spread) for x in range(per * spread)]
            assert sorted(got) == list(range(per * spread)), (nf, spread)
            kept = [g for g in got if g < nf]
            assert np.array_equal(np.bincount(kept, minlength=nf), np.ones(nf)), (nf, spread)
            if spread > 1 and nf >= 2 * spread:
                assert got[1] == spread        # the phases interleave: not the mesh order
