"""hivox.occluded / hivox.first_hit against the float64 brute force of
tests/ref_trace.py, on random, adversarial and metamorphic inputs, for both
traversals (hierarchical xy-mip walk and the flat baseline) and every
available device."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox
import ref_trace as R
from hivox import trace

TRAVERSALS = trace.TRAVERSALS


def random_dense(shape, density, seed):
    return np.random.default_rng(seed).random(shape) < density


grids = st.tuples(st.integers(1, 17), st.integers(1, 17), st.integers(1, 70),
                  st.sampled_from([0.02, 0.08, 0.3]), st.integers(0, 2 ** 31))


def random_segments(shape, n, seed, margin=3.0):
    """Segments with ends inside, outside and across the grid."""
    rng = np.random.default_rng(seed)
    hi = np.asarray(shape, float)
    o = rng.uniform(-margin, hi + margin, (n, 3))
    e = rng.uniform(-margin, hi + margin, (n, 3))
    short = rng.random(n) < 0.3                      # short segments near o
    e[short] = o[short] + rng.normal(0, 1.5, (short.sum(), 3))
    return o, e


def occluded(dense, o, e, traversal="hierarchical", device="cpu"):
    return hivox.occluded(hivox.BitGrid.from_dense(dense), o, e, traversal=traversal,
                          device=device)


# ------------------------------------------------------------------ the oracles

@settings(max_examples=15)
@given(grids)
def test_oracles_agree(params):
    """The brute-force box test and the Amanatides-Woo walk agree on robust
    rays: each oracle vouches for the other."""
    nx, ny, nz, density, seed = params
    dense = random_dense((nx, ny, nz), density, seed)
    o, e = random_segments(dense.shape, 40, seed)
    t_box, _ = R.box_hits(dense, o, e - o, 1.0)
    rob = R.robust(dense, o, e - o, 1.0)
    for r in np.flatnonzero(rob):
        t, v = R.amanatides_woo(dense, o[r], e[r] - o[r], 1.0)
        assert np.isfinite(t) == np.isfinite(t_box[r])
        if np.isfinite(t):
            assert abs(t - t_box[r]) < 1e-9
            assert dense[v]


# ------------------------------------------------------------------ random rays

@pytest.mark.parametrize("traversal", TRAVERSALS)
@settings(max_examples=40)
@given(grids)
def test_random_segments_match_bruteforce(traversal, params):
    nx, ny, nz, density, seed = params
    dense = random_dense((nx, ny, nz), density, seed)
    o, e = random_segments(dense.shape, 150, seed)
    got = occluded(dense, o, e, traversal)
    ref = R.segment_occluded(dense, o, e)
    rob = R.robust(dense, o, e - o, 1.0)
    assert rob.mean() > 0.97                  # the exemption stays rare
    np.testing.assert_array_equal(got[rob], ref[rob])


def _check_first_hit(dense, o, d, t_max, t, vox, only=None):
    t_ref, _ = R.box_hits(dense, o, d, t_max)
    keep = R.robust(dense, o, d, t_max) if only is None else only
    np.testing.assert_array_equal(np.isfinite(t[keep]), np.isfinite(t_ref[keep]))
    np.testing.assert_allclose(t[keep], t_ref[keep], rtol=0, atol=1e-9)
    miss = ~np.isfinite(t)
    assert np.all(vox[miss] == -1)
    # the voxel reported is set, and the ray enters it at the t reported
    for r in np.flatnonzero(keep & ~miss):
        i, j, k = vox[r]
        assert dense[i, j, k]
        one = np.zeros_like(dense)
        one[i, j, k] = True
        tv, _ = R.box_hits(one, o[r:r + 1], d[r:r + 1], t_max[r:r + 1])
        assert abs(tv[0] - t[r]) < 1e-9


@pytest.mark.parametrize("traversal", TRAVERSALS)
@settings(max_examples=30)
@given(grids)
def test_random_first_hit_match_bruteforce(traversal, params):
    nx, ny, nz, density, seed = params
    dense = random_dense((nx, ny, nz), density, seed)
    rng = np.random.default_rng(seed + 1)
    o, e = random_segments(dense.shape, 120, seed)
    d = (e - o) * rng.uniform(0.1, 3.0, (len(o), 1))          # not normalized
    t_max = np.where(rng.random(len(o)) < 0.5, np.inf, rng.uniform(0, 2, len(o)))
    t, vox = hivox.first_hit(hivox.BitGrid.from_dense(dense), o, d, t_max, traversal=traversal)
    _check_first_hit(dense, o, d, t_max, t, vox)


# ------------------------------------------------------------------ adversarial rays

def dyadic_rays(shape, n, seed):
    """Origins on the quarter-voxel lattice (faces, edges, corners, outside)
    and directions with components in {0, -0, +-2^k}: every quotient the
    walk forms is exact, so these rays must be answered exactly, ties,
    corner crossings and face-grazing included."""
    rng = np.random.default_rng(seed)
    hi = np.asarray(shape)
    o = rng.integers(-8, 4 * hi + 9, (n, 3)) / 4.0
    comp = np.array([0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0, 4.0, -4.0, 8.0, -8.0])
    d = rng.choice(comp, (n, 3))
    d[rng.random(n) < 0.2] = 0.0                           # zero-length segments
    return o, d


@pytest.mark.parametrize("traversal", TRAVERSALS)
@settings(max_examples=40)
@given(grids)
def test_dyadic_rays_exact(traversal, params):
    nx, ny, nz, density, seed = params
    dense = random_dense((nx, ny, nz), density, seed)
    o, d = dyadic_rays(dense.shape, 200, seed)
    e = o + d
    got = occluded(dense, o, e, traversal)
    np.testing.assert_array_equal(got, R.segment_occluded(dense, o, e))
    t_max = np.full(len(o), 1.0)
    t, vox = hivox.first_hit(hivox.BitGrid.from_dense(dense), o, d, t_max, traversal=traversal)
    _check_first_hit(dense, o, d, t_max, t, vox, only=np.ones(len(o), bool))


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_axis_aligned_rays_both_ways(traversal):
    """Every line parallel to an axis at integer (on faces and edges) and
    half-integer offsets, crossing the whole grid in both directions."""
    dense = random_dense((9, 6, 37), 0.12, 3)
    vals = np.arange(-2, 21) * 0.5
    o, e = [], []
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        for x in vals:
            for y in vals:
                for sgn in (1.0, -1.0):
                    p = np.zeros(3)
                    p[b], p[c] = x, y
                    q = p.copy()
                    p[a], q[a] = (-2.0, dense.shape[a] + 2.0)[::int(sgn)]
                    o.append(p)
                    e.append(q)
    o, e = np.array(o), np.array(e)
    got = occluded(dense, o, e, traversal)
    np.testing.assert_array_equal(got, R.segment_occluded(dense, o, e))
    assert 0 < got.sum() < len(got)


def test_signed_zero_and_tiny_components():
    """+0 and -0 give the same answers (the notorious -0 of NanoVDB's HDDA),
    and 1e-9 components behave like the nearly-parallel rays they are."""
    dense = random_dense((11, 8, 40), 0.1, 5)
    g = hivox.BitGrid.from_dense(dense)
    rng = np.random.default_rng(0)
    o = rng.uniform(-1, 12, (400, 3))
    d = rng.choice([0.0, 1.0, -1.0, 3.5, 1e-9, -1e-9], (400, 3))
    d[np.all(d == 0, axis=1), 2] = 1.0
    neg = np.where(d == 0.0, -0.0, d)
    assert np.signbit(neg[d == 0.0]).all()
    t_pos, v_pos = hivox.first_hit(g, o, d, 50.0)
    t_neg, v_neg = hivox.first_hit(g, o, neg, 50.0)
    np.testing.assert_array_equal(t_pos, t_neg)
    np.testing.assert_array_equal(v_pos, v_neg)
    t_max = np.full(len(o), 50.0)
    _check_first_hit(dense, o, d, t_max, t_pos, v_pos)


def test_points_and_segments_outside(device):
    """Zero-length segments are closed point queries (a lattice point is in
    up to 8 voxels); segments that miss the grid box never occlude."""
    dense = random_dense((6, 7, 33), 0.2, 9)
    g = hivox.BitGrid.from_dense(dense)
    rng = np.random.default_rng(4)
    p = np.concatenate([rng.integers(-1, 35, (300, 3)) / 1.0, rng.uniform(-1, 34, (300, 3))])
    got = hivox.occluded(g, p, p, device=device)
    pad = np.pad(dense, 1)
    want = np.zeros(len(p), bool)
    for r, q in enumerate(p):
        lo = np.ceil(q).astype(int) - 1          # closed: cells k with k <= q <= k + 1
        hi = np.floor(q).astype(int)
        lo, hi = np.maximum(lo, -1), np.minimum(hi, np.array(dense.shape))
        if np.all(lo <= hi):
            want[r] = pad[lo[0] + 1:hi[0] + 2, lo[1] + 1:hi[1] + 2, lo[2] + 1:hi[2] + 2].any()
    np.testing.assert_array_equal(got, want)
    full = hivox.BitGrid.from_dense(np.ones((6, 7, 33), bool))
    o = np.array([[-1.0, 0, 0], [7.0, 8, 40], [-0.5, -0.5, 5], [3, 3, 33.0001], [6.0001, 0, 0]])
    e = np.array([[-1.0, 7, 33], [7.0, -1, -1], [-0.5, 9, 5], [3, 3, 50.0], [6.5, 7, 33]])
    assert not hivox.occluded(full, o, e, device=device).any()
    t, v = hivox.first_hit(full, o, e - o, 1.0, device=device)
    assert np.all(np.isinf(t)) and np.all(v == -1)


def test_empty_never_full_always(device):
    shape = (5, 9, 45)
    o, e = random_segments(shape, 500, 11)
    empty = hivox.BitGrid.empty(shape)
    assert not hivox.occluded(empty, o, e, device=device).any()
    t, v = hivox.first_hit(empty, o, e - o, device=device)
    assert np.all(np.isinf(t)) and np.all(v == -1)
    full = hivox.BitGrid.from_dense(np.ones(shape, bool))
    box = np.ones((1, 1, 1), bool)
    touches = R.segment_occluded(box, o / np.array(shape), e / np.array(shape))
    np.testing.assert_array_equal(hivox.occluded(full, o, e, device=device), touches)
    inside = np.all((o >= 0) & (o <= shape), axis=1)
    t, v = hivox.first_hit(full, o, e - o, device=device)
    assert np.all(t[inside] == 0.0)


# ------------------------------------------------------------------ metamorphic

def _meta_rays(shape, seed):
    o, e = random_segments(shape, 150, seed)
    o2, d2 = dyadic_rays(shape, 150, seed + 7)
    return np.concatenate([o, o2]), np.concatenate([e, o2 + d2])


@settings(max_examples=25)
@given(grids)
def test_metamorphic(params):
    """Mirroring grid and rays on an axis, swapping x and y, reversing the
    segments and translating by whole voxels leave every answer unchanged."""
    nx, ny, nz, density, seed = params
    dense = random_dense((nx, ny, nz), density, seed)
    o, e = _meta_rays(dense.shape, seed)
    base = occluded(dense, o, e)
    keep = R.robust(dense, o, e - o, 1.0)
    keep[150:] = True                        # the dyadic rays: exact, no exemption
    n = np.asarray(dense.shape, float)
    for a in range(3):
        flip = np.flip(dense, axis=a).copy()
        om, em = o.copy(), e.copy()
        om[:, a] = n[a] - o[:, a]
        em[:, a] = n[a] - e[:, a]
        np.testing.assert_array_equal(occluded(flip, om, em)[keep], base[keep])
    swap = np.ascontiguousarray(dense.transpose(1, 0, 2))
    got = occluded(swap, o[:, [1, 0, 2]], e[:, [1, 0, 2]])
    np.testing.assert_array_equal(got[keep], base[keep])
    np.testing.assert_array_equal(occluded(dense, e, o)[keep], base[keep])
    shift = np.array([3.0, -2.0, 5.0])
    pitch = np.array([0.5, 0.25, 2.0])
    g = hivox.BitGrid.from_dense(dense, origin=shift * pitch, pitch=pitch)
    got = hivox.occluded(g, (o + shift) * pitch, (e + shift) * pitch)
    np.testing.assert_array_equal(got[keep], base[keep])
    np.testing.assert_array_equal(occluded(dense, o, e, "flat")[keep], base[keep])


# ------------------------------------------------------------------ semantics

def test_first_hit_parameter_and_t_max():
    dense = np.zeros((8, 8, 8), bool)
    dense[5, 2, 2] = True
    g = hivox.BitGrid.from_dense(dense, origin=(-1.0, 0.0, 0.0), pitch=0.5)
    o = np.array([[-1.0, 1.25, 1.25]] * 4 + [[1.75, 1.25, 1.25], [0.0, 0.0, 0.0]])
    d = np.array([[1.0, 0, 0], [2.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0]])
    t, v = hivox.first_hit(g, o, d, np.array([np.inf, np.inf, 2.4, np.inf, np.inf, np.inf]))
    # voxel 5 spans x in [1.5, 2.0]: t = 2.5 along a unit direction, 1.25 along 2x
    np.testing.assert_array_equal(t, [2.5, 1.25, np.inf, np.inf, 0.0, np.inf])
    np.testing.assert_array_equal(v[:2], [[5, 2, 2], [5, 2, 2]])
    np.testing.assert_array_equal(v[2:4], -1)
    np.testing.assert_array_equal(v[4], [5, 2, 2])
    t, _ = hivox.first_hit(g, o[:1], d[:1], 2.5)          # closed at t_max
    assert t[0] == 2.5


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_devices_and_inputs_agree(device, traversal):
    """Same answers from a BitGrid and its Hierarchy, on every device, with
    an anisotropic placement and a non-power-of-two shape."""
    dense = random_dense((13, 6, 50), 0.05, 2)
    g = hivox.BitGrid.from_dense(dense, origin=(1.0, -2.0, 0.5), pitch=(0.3, 0.7, 0.1))
    o, e = random_segments(dense.shape, 300, 2)
    ow, ew = g.origin + o * g.pitch, g.origin + e * g.pitch
    ref = R.segment_occluded(dense, g.to_grid_units(ow), g.to_grid_units(ew))
    rob = R.robust(dense, g.to_grid_units(ow), g.to_grid_units(ew) - g.to_grid_units(ow), 1.0)
    got = hivox.occluded(g, ow, ew, device=device, traversal=traversal)
    np.testing.assert_array_equal(got[rob], ref[rob])
    np.testing.assert_array_equal(hivox.occluded(g.hierarchy(), ow, ew, device=device,
                                                 traversal=traversal), got)
    t, v = hivox.first_hit(g, ow, ew - ow, 1.0, device=device, traversal=traversal)
    t_cpu, v_cpu = hivox.first_hit(g, ow, ew - ow, 1.0, traversal=traversal)
    # bit for bit: the CUDA kernels are compiled without FMA contraction
    np.testing.assert_array_equal(t, t_cpu)
    np.testing.assert_array_equal(v, v_cpu)
    np.testing.assert_array_equal(got, hivox.occluded(g, ow, ew, traversal=traversal))


def test_bad_inputs():
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))
    p = np.zeros((3, 3))
    with pytest.raises(TypeError, match="`h`"):
        hivox.occluded(np.ones((2, 2, 2)), p, p)
    with pytest.raises(ValueError, match="`origins`"):
        hivox.occluded(g, np.zeros((3, 2)), p)
    with pytest.raises(ValueError, match="same shape"):
        hivox.occluded(g, p, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="`ends` must be finite"):
        hivox.occluded(g, p, np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="`directions` must be finite"):
        hivox.first_hit(g, p, np.full((3, 3), np.inf))
    with pytest.raises(ValueError, match="`t_max`"):
        hivox.first_hit(g, p, p, -1.0)
    with pytest.raises(ValueError, match="`t_max`"):
        hivox.first_hit(g, p, p, np.zeros(2))
    with pytest.raises(ValueError, match="`traversal`"):
        hivox.occluded(g, p, p, traversal="octree")
    with pytest.raises(ValueError, match="`device`"):
        hivox.occluded(g, p, p, device="tpu")
    # no grid coordinate: 1e308 / 0.25 overflows (the kernels work in voxels)
    fine = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool), pitch=0.25)
    far = np.array([[1e308, 0.0, 0.0]])
    with pytest.raises(ValueError, match="`origins` row 0 .* float range"):
        hivox.first_hit(fine, far, [[-1.0, 0, 0]])
    with pytest.raises(ValueError, match="`ends` row 0 .* float range"):
        hivox.occluded(fine, [[0.1, 0.1, 0.1]], -far)
    assert hivox.first_hit(g, far, [[-1.0, 0, 0]])[1].tolist() == [[1, 0, 0]]
    assert hivox.occluded(g, np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)


# ------------------------------------------------------------ extreme magnitudes
#
# Rays whose coordinates span the whole float64 range (1e-300 .. 1e308,
# subnormals, mixed in one ray, origins 2**1000 voxels away) against an
# EXACT reference: the world floats as Fractions, every slab parameter a
# rational, so the reference never rounds.  Placements are exact in grid
# units (origin 0 or dyadic, pitch a power of two), so the answer asked for
# is the exact one; rays whose answer changes when every box grows or
# shrinks by 2**-30 voxel (they graze an edge or a corner) are exempt.

from fractions import Fraction  # noqa: E402

EPS = Fraction(1, 2 ** 30)


def _axis_params(o, d, n, eps):
    """Per cell c = 0..n-1 of one axis: the exact parameter interval in
    which the ray is inside [c - eps, c + 1 + eps] (None: always / never)."""
    out = []
    for c in range(n):
        lo, hi = Fraction(c) - eps, Fraction(c + 1) + eps
        if d == 0:
            out.append(None if lo <= o <= hi else False)
        else:
            a, b = (lo - o) / d, (hi - o) / d
            out.append((min(a, b), max(a, b)))
    return out


def exact_first_hit(dense, origin, pitch, o_w, d_w, t_max, eps=Fraction(0)):
    """(t, voxel) of the first set voxel met by the exact ray (Fractions;
    t = None: no hit), boxes grown by ``eps`` voxel."""
    o = [(Fraction(float(o_w[a])) - Fraction(float(origin[a]))) / Fraction(float(pitch[a]))
         for a in range(3)]
    d = [(d_w[a] if isinstance(d_w[a], Fraction) else Fraction(float(d_w[a])))
         / Fraction(float(pitch[a])) for a in range(3)]
    tm = None if t_max == np.inf else Fraction(float(t_max))
    per = [_axis_params(o[a], d[a], dense.shape[a], eps) for a in range(3)]
    best = None
    for i, j, k in np.argwhere(dense):
        lo, hi = Fraction(0), tm
        ok = True
        for a, c in enumerate((i, j, k)):
            p = per[a][c]
            if p is False:
                ok = False
                break
            if p is None:
                continue
            lo = max(lo, p[0])
            hi = p[1] if hi is None else min(hi, p[1])
        if ok and (hi is None or lo <= hi):
            if best is None or lo < best[0]:
                best = (lo, (int(i), int(j), int(k)))
    return best if best is not None else (None, (-1, -1, -1))


def _robust_exact(dense, origin, pitch, o, d, t_max):
    a = exact_first_hit(dense, origin, pitch, o, d, t_max, EPS)
    b = exact_first_hit(dense, origin, pitch, o, d, t_max, -EPS)
    return (a[0] is None) == (b[0] is None) and a[1] == b[1]


def _magnitude(draw, lo=-1074, hi=1020):
    return draw(st.integers(lo, hi))


@st.composite
def extreme_rays(draw, shape):
    """One ray (o, d) in grid units = world units (placement exact)."""
    n = np.asarray(shape, float)
    kind = draw(st.sampled_from(["scaled", "mixed", "far", "subnormal"]))
    dyadic = st.integers(-16, 16).map(lambda v: v / 4.0)
    o = np.array([draw(st.floats(-2.0, float(n[a]) + 2.0)) if draw(st.booleans())
                  else draw(dyadic) % (n[a] + 2) for a in range(3)])
    if kind == "scaled":                      # an ordinary direction times 2**k
        u = np.array([draw(st.sampled_from([0.0, draw(st.floats(-1, 1))])) for _ in range(3)])
        d = np.ldexp(u, _magnitude(draw, -1000, 1020))
    elif kind == "mixed":                     # each component its own magnitude
        d = np.array([0.0 if draw(st.booleans()) and a else
                      draw(st.sampled_from([-1.0, 1.0])) * np.ldexp(draw(st.floats(0.5, 1.0)),
                                                                    _magnitude(draw))
                      for a in range(3)])
    elif kind == "subnormal":
        d = np.array([draw(st.integers(-3, 3)) * 5e-324 for _ in range(3)])
    else:                                     # from 2**K voxels away along one axis
        a = draw(st.integers(0, 2))
        K = draw(st.integers(40, 1015))
        m = _magnitude(draw, -400, 400)
        sign = draw(st.sampled_from([-1.0, 1.0]))
        o[a] = o[a] + sign * 2.0 ** K
        d = np.array([np.ldexp(draw(dyadic), m - K) for _ in range(3)])
        d[a] = -sign * 2.0 ** m
    if not np.any(d):
        d[draw(st.integers(0, 2))] = 1.0
    return o, d


@pytest.mark.parametrize("traversal", TRAVERSALS)
@settings(max_examples=60)
@given(data=st.data(), shape=st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 40)),
       density=st.sampled_from([0.05, 0.2]), seed=st.integers(0, 2 ** 31), pitch_exp=st.integers(-3, 3))
def test_extreme_magnitudes_give_the_exact_answer(traversal, data, shape, density, seed, pitch_exp):
    dense = random_dense(shape, density, seed)
    pitch = np.full(3, 2.0 ** pitch_exp)
    origin = np.array([0.0, -0.5, 2.0]) * pitch
    g = hivox.BitGrid.from_dense(dense, origin=origin, pitch=pitch)
    rays = [data.draw(extreme_rays(shape)) for _ in range(8)]
    o = np.array([r[0] for r in rays]) * pitch + origin
    d = np.array([r[1] for r in rays])
    t, vox = hivox.first_hit(g, o, d, traversal=traversal)
    for r in range(len(rays)):
        if not _robust_exact(dense, origin, pitch, o[r], d[r], np.inf):
            continue
        t_ref, v_ref = exact_first_hit(dense, origin, pitch, o[r], d[r], np.inf)
        assert (t_ref is None) == (t[r] == np.inf), (o[r], d[r], t[r], t_ref)
        if t_ref is None:
            assert tuple(vox[r]) == (-1, -1, -1)
            continue
        assert tuple(vox[r]) == v_ref, (o[r], d[r], vox[r], v_ref)
        want = float(t_ref) if t_ref < Fraction(1.7976931348623157e308) else 1.7976931348623157e308
        assert t[r] == pytest.approx(want, rel=1e-12, abs=1e-300), (o[r], d[r])


@pytest.mark.parametrize("traversal", TRAVERSALS)
@settings(max_examples=40)
@given(data=st.data(), shape=st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 40)),
       seed=st.integers(0, 2 ** 31))
def test_extreme_segments_give_the_exact_answer(traversal, data, shape, seed):
    """``occluded`` of segments from extreme origins to extreme ends: the
    segment is its two float end points, exactly (their difference is never
    rounded in the reference)."""
    dense = random_dense(shape, 0.15, seed)
    g = hivox.BitGrid.from_dense(dense)
    rays = [data.draw(extreme_rays(shape)) for _ in range(8)]
    o = np.array([r[0] for r in rays])
    scale = np.array([2.0 ** data.draw(st.integers(-60, 60)) for _ in rays])
    with np.errstate(over="ignore"):
        e = np.clip(o + np.array([r[1] for r in rays]) * scale[:, None], -1.7e308, 1.7e308)
    # some segments end inside the grid, wherever they start
    inside = np.array([data.draw(st.booleans()) for _ in rays])
    e[inside] = np.array([[data.draw(st.floats(0, n)) for n in shape] for _ in range(inside.sum())]
                         ).reshape(-1, 3)
    got = hivox.occluded(g, o, e, traversal=traversal)
    zero, one = np.zeros(3), np.ones(3)
    for r in range(len(rays)):
        seg = [Fraction(float(e[r, a])) - Fraction(float(o[r, a])) for a in range(3)]
        if not _robust_exact(dense, zero, one, o[r], seg, 1.0):
            continue
        t_ref, _ = exact_first_hit(dense, zero, one, o[r], seg, 1.0)
        assert got[r] == (t_ref is not None), (o[r], e[r])


def test_huge_direction_no_hit_at_t0_off_the_ray():
    """A direction of 1e308 overflowed the conversion to grid units and
    reported a hit at t=0 on a voxel off the ray; both traversals now agree
    on the exact answer."""
    dense = np.zeros((6, 6, 8), bool)
    dense[2, 2, 5] = True
    dense[4, 0, 1] = True
    g = hivox.BitGrid.from_dense(dense, pitch=0.5)
    o = np.array([[0.25, 0.25, 2.75], [0.25, 0.25, 0.75], [2.75, 0.25, 0.75]])
    d = np.array([[1e308, 1e308, 0.0], [1e308, -1e308, 0.0], [-1e308, 1e-300, 0.0]])
    res = [hivox.first_hit(g, o, d, traversal=tr) for tr in TRAVERSALS]
    for t, v in res:
        np.testing.assert_array_equal(v, [[2, 2, 5], [-1, -1, -1], [4, 0, 1]])
        assert t[0] == pytest.approx(0.75 / 1e308, rel=1e-14) and np.isinf(t[1])
        assert t[2] == pytest.approx(0.25 / 1e308, rel=1e-14)
    np.testing.assert_array_equal(res[0][0], res[1][0])
    assert hivox.occluded(g, o[:1], o[:1] + [[1.0, 1.0, 0.0]]).all()


def test_far_origins_walk_the_whole_row():
    """From 2**1000 voxels away along -x the ray must still meet the first
    set voxel of its row (cancellation in o + t d used to lose the row)."""
    dense = np.zeros((9, 3, 5), bool)
    dense[2, 1, 3] = dense[6, 1, 3] = True
    g = hivox.BitGrid.from_dense(dense)
    o = np.array([[2.0 ** 1000, 1.5, 3.5], [-1.5e308, 1.5, 3.5], [1e300, 1.5 + 2.0 ** -40, 3.5]])
    d = np.array([[-1.0, 0, 0], [1e308, 0, 0], [-1.0, -2.0 ** -1040, 0]])
    for tr in TRAVERSALS:
        t, v = hivox.first_hit(g, o, d, traversal=tr)
        np.testing.assert_array_equal(v, [[6, 1, 3], [2, 1, 3], [6, 1, 3]])
        assert t[0] == 2.0 ** 1000 - 7 and t[1] == pytest.approx(1.5, rel=1e-15)
        assert hivox.occluded(g, o[:1], o[:1] + [[-2.0 ** 1001, 0, 0]], traversal=tr).all()


def test_t_max_scaled_with_the_direction():
    """t_max is compared in the direction's own parameter whatever its
    magnitude: a tiny direction with a huge t_max, a huge one with a tiny."""
    dense = np.zeros((4, 1, 1), bool)
    dense[3] = True
    g = hivox.BitGrid.from_dense(dense)
    o = np.array([[0.5, 0.5, 0.5]] * 4)
    d = np.array([[1e-300, 0, 0], [1e-300, 0, 0], [1e300, 0, 0], [1e300, 0, 0]])
    t, v = hivox.first_hit(g, o, d, np.array([2.6e300, 2.4e300, 2.6e-300, 2.4e-300]))
    assert np.isfinite(t).tolist() == [True, False, True, False]
    assert t[0] == pytest.approx(2.5e300) and t[2] == pytest.approx(2.5e-300)
    # a direction that overflows in grid units (1e308 / 0.25)
    g = hivox.BitGrid.from_dense(dense, pitch=0.25)
    o = np.array([[0.125, 0.125, 0.125]] * 3)
    d = np.array([[1e308, 0, 0]] * 3)
    t, v = hivox.first_hit(g, o, d, np.array([7e-309, 6e-309, np.inf]))
    assert np.isfinite(t).tolist() == [True, False, True]
    assert t[0] == t[2] == pytest.approx(0.625 / 1e308, rel=1e-14)
    np.testing.assert_array_equal(v[[0, 2]], [[3, 0, 0], [3, 0, 0]])


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_extreme_rays_cuda_matches_cpu(device, traversal):
    """The CUDA kernels run the same scaled walk: bit for bit the CPU's."""
    rng = np.random.default_rng(7)
    dense = random_dense((5, 6, 40), 0.1, 3)
    g = hivox.BitGrid.from_dense(dense, origin=(0.5, -1.0, 2.0), pitch=0.25)
    o = rng.uniform(-2, 8, (24, 3))
    # origins as far as grid coordinates go: (p - origin) / pitch must be a float
    o[:6, 0] = [1e300, -1e300, 2.0 ** 900, 4e307, -4.4e307, 5e-324]
    d = rng.normal(size=(24, 3)) * np.ldexp(1.0, rng.integers(-1070, 1020, (24, 1)))
    d[6:10] = [[1e308, 1e308, 0], [5e-324, -5e-324, 1e-300], [-1e308, 1e-300, 0], [0, 0, 1e308]]
    t, v = hivox.first_hit(g, o, d, device=device, traversal=traversal)
    t_cpu, v_cpu = hivox.first_hit(g, o, d, traversal=traversal)
    np.testing.assert_array_equal(t, t_cpu)
    np.testing.assert_array_equal(v, v_cpu)
    with np.errstate(over="ignore"):
        e = np.clip(o + d, -4.4e307, 4.4e307)
    np.testing.assert_array_equal(hivox.occluded(g, o, e, device=device, traversal=traversal),
                                  hivox.occluded(g, o, e, traversal=traversal))
