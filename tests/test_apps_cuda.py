"""The applications' CUDA drivers (solid fill, operators, resampling,
distance fields, collision) against the CPU's, on tiny inputs in the
simulator and larger ones on a GPU (marked ``cuda``: see conftest.py).

Every CUDA answer must equal the CPU's exactly (distances: within float32
rounding, as both run the same float64 maths on float32 storage).
"""

import numpy as np
import pytest

import conftest
import hivox
from hivox._config import config, override
from hivox.apps import fill as F
from hivox.apps.collide import collide
from hivox.apps.distance import distance_field
from hivox.apps.ops import resample
from hivox.grid import BitGrid

from ref_apps import rigid, uv_sphere

pytestmark = [pytest.mark.cuda,
              pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")]

SIM = conftest.SIM
N = 8 if SIM else 40          # grid size (the simulator runs Python per thread)
DEV = "cuda:0"


def host(a):
    if isinstance(a, BitGrid):
        return a.to_dense()
    return a if isinstance(a, np.ndarray) else a.copy_to_host()


def mesh():
    """A sphere (fat: a real interior at 8^3) and a small knot beside it."""
    sv, sf = uv_sphere(1.0, 10, 6) if SIM else uv_sphere(1.0, 32, 20)
    kv, kf = hivox.scenes.knot(segments=24 if SIM else 96, sides=6 if SIM else 16)
    return np.concatenate([sv, kv + (1.9, 0.0, 0.0)]), np.concatenate([sf, kf + len(sv)])


def like(device):
    v, _ = mesh()
    lo, hi = v.min(0), v.max(0)
    h = (hi - lo).max() / (N - 2)
    return BitGrid.empty((N, N - 1, N + 35), lo - h * 0.77, (h, h * 1.1, h * 0.9), device=device)


def test_fill_interior_matches_cpu():
    v, f = mesh()
    f_open = f[1:]
    for fill in ("parity", "vote", "winding", "flood"):
        if fill == "winding" and SIM:
            f_use = f[:100]               # the sphere alone: the tree walk runs as Python here
        else:
            f_use = f
        cpu = F.interior(v, f_use, like=like("cpu"), fill=fill)
        gpu = F.interior(v, f_use, like=like(DEV), fill=fill)
        assert gpu.device == DEV
        assert cpu.count() >= (2 if fill in ("winding", "flood") else 10), (fill, cpu.count())
        np.testing.assert_array_equal(host(gpu), host(cpu), err_msg=fill)
    import warnings
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        F.interior(v, f_open, like=like(DEV))
    assert any(issubclass(x.category, F.NotWatertightWarning) for x in w)


def test_voxelize_fill_and_fill_enclosed_match_cpu():
    v, f = mesh()
    cpu = hivox.voxelize(v, f, out=like("cpu"), fill="parity")
    gpu = hivox.voxelize(v, f, out=like(DEV), device=DEV, fill="parity")
    np.testing.assert_array_equal(host(gpu), host(cpu))
    enclosed = F.fill_enclosed(hivox.voxelize(v, f, out=like(DEV), device=DEV))
    np.testing.assert_array_equal(host(enclosed), host(F.fill_enclosed(
        hivox.voxelize(v, f, out=like("cpu")))))


def test_operators_and_resample_match_cpu():
    rng = np.random.default_rng(0)
    A = rng.random((5, 4, 37)) < 0.4
    B = rng.random((5, 4, 37)) < 0.4
    a, b = BitGrid.from_dense(A, (0, 1, 2), 0.5), BitGrid.from_dense(B, (0, 1, 2), 0.5)
    ga, gb = a.to(DEV), b.to(DEV)
    for got, want in ((ga | gb, A | B), (ga & gb, A & B), (ga - gb, A & ~B), (ga ^ gb, A ^ B),
                      (~ga, ~A)):
        assert got.device == DEV
        np.testing.assert_array_equal(host(got), want)
    assert (~ga).count() == int((~A).sum())
    try:
        ga | b
    except ValueError as exc:
        assert "device" in str(exc)
    else:
        raise AssertionError("mixing devices must fail")
    target = BitGrid.empty((7, 3, 20), (0.1, 0.9, 1.7), (0.4, 0.7, 0.55))
    for rule in ("centre", "overlap"):
        want = resample(a, like=target, rule=rule)
        got = resample(ga, like=target.to(DEV), rule=rule)
        np.testing.assert_array_equal(host(got), host(want), err_msg=rule)
        got = resample(a, like=target.to(DEV), rule=rule)          # host grid, device target
        np.testing.assert_array_equal(host(got), host(want), err_msg=rule)


def test_distance_fields_match_cpu():
    rng = np.random.default_rng(1)
    A = rng.random((6, 5, 40) if SIM else (40, 33, 70)) < 0.05
    g = BitGrid.from_dense(A, (0.0, 0.0, 0.0), (0.5, 1.5, 0.7))
    gg = g.to(DEV)
    for kw in (dict(), dict(signed=True), dict(max_distance=2.0), dict(dtype="uint8"),
               dict(max_distance=3.0, dtype="uint8")):
        want = distance_field(g, **kw)
        got = host(distance_field(gg, **kw))
        assert got.dtype == want.dtype, kw
        if want.dtype == np.uint8:
            assert np.abs(got.astype(int) - want.astype(int)).max() <= 0, kw
        else:
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=0, err_msg=str(kw))


def test_collide_same_placement_and_rigid_match_cpu():
    rng = np.random.default_rng(2)
    shape = (6, 7, 40) if SIM else (30, 31, 70)
    A = rng.random(shape) < 0.03
    B = rng.random(shape) < 0.03
    a, b = BitGrid.from_dense(A), BitGrid.from_dense(B)
    ga, gb = a.to(DEV), b.to(DEV)
    r = collide(ga, gb, contacts=True)
    assert bool(r) == (A & B).any() and r.pairs == (A & B).sum()
    np.testing.assert_array_equal(host(r.a), A & B)
    assert bool(collide(ga, gb)) == (A & B).any()
    for seed in range(4 if SIM else 20):
        T = rigid(seed, 3.0)
        # odd seeds: a tiny frontier, so the depth-first kernel does the work
        with override(collide_frontier=2 if seed % 2 else config.collide_frontier):
            want = collide(a, b, transform=T, contacts=True)
            got = collide(ga, gb, transform=T, contacts=True)
            assert bool(got) == bool(want) and got.pairs == want.pairs, seed
            np.testing.assert_array_equal(host(got.a), host(want.a))
            np.testing.assert_array_equal(host(got.b), host(want.b))
            assert bool(collide(ga, gb, transform=T)) == bool(want)
    # a miss right after a hit: nothing of the hit survives in the cached buffers
    far = np.eye(4)
    far[:3, 3] = 1e3
    assert collide(ga, gb) and not collide(ga, gb, transform=far)
    assert collide(ga, gb, transform=np.eye(4)) and not collide(ga, gb, transform=far)
    # a hierarchy assembled by hand (its levels packed per query) answers the same
    from hivox.hierarchy import Hierarchy
    ha = ga.hierarchy()
    hand = Hierarchy(ga, ha.levels, ha.octree)
    assert collide(hand, gb, contacts=True).pairs == r.pairs
    # the octree is read in place: a rebuilt hierarchy is seen by the next query
    hb = gb.hierarchy()
    hivox._devices.backend(gb.device).clear(gb.words)
    hb.rebuild()
    assert not collide(ga, gb) and not collide(ga, gb, transform=np.eye(4))
