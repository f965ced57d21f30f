"""The fast winding-number fill (``fill="winding"``, ``_kernels/winding.py``)
against the exact O(voxels x triangles) sum of the triangles' solid angles:
the library's exact kernel (``winding_exact``, which the fast path must
match at every voxel) and the float64 NumPy oracle of ``ref_apps`` (which it
must match at every voxel centre farther than 1e-3 voxel from the mesh).

Meshes: closed, holed, open sheets, loose soups, nested and reversed shells,
self-intersecting and duplicated faces, triangles passing within a few
thousandths of a voxel of voxel centres, and voxel centres exactly on faces
and edges.  Grids use origin 0 and pitch 1, so vertices are grid units.
"""

import os
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import conftest
import hivox
from hivox import _devices
from hivox.apps import fill as F
from hivox.backends.cpu import winding as W
from hivox.grid import BitGrid
from hivox._kernels import winding as KW

from ref_apps import centres, mesh_distance, uv_sphere, winding_numbers

SIM = conftest.SIM
SCALE = float(os.environ.get("HIVOX_HYPOTHESIS_SCALE", "1"))   # 10: ten times the examples


def exact_words(v, f, shape):
    return _devices.apps("cpu").winding_exact(np.asarray(v, np.float64), np.asarray(f, np.int64),
                                              shape)


def fast(v, f, shape, device="cpu"):
    return F.interior(v, f, like=BitGrid.empty(shape, 0.0, 1.0, device=device), fill="winding")


def dense(words, shape):
    return BitGrid(np.asarray(words), shape).to_dense()


def knot(segments=40, sides=8, n=18, seed=0):
    """A small knot in grid units on an n^3 grid, shifted off the lattice."""
    v, f = hivox.scenes.knot(segments=segments, sides=sides)
    rng = np.random.default_rng(seed)
    lo, hi = v.min(0), v.max(0)
    h = (hi - lo).max() / (n - 2)
    return (v - lo) / h + 1.0 - rng.uniform(0, 1, 3), f, (n, n, n)


def loose(v, f, shrink=0.97):
    """Every triangle on its own vertices, shrunk about its centroid: a soup
    with no shared edge."""
    t = v[f]
    t = t.mean(axis=1, keepdims=True) + shrink * (t - t.mean(axis=1, keepdims=True))
    return t.reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3)


def sphere(radius, centre, slices=10, stacks=6):
    return uv_sphere(radius, slices, stacks, centre)


def cases():
    """(name, vertices, faces, shape) of the fixed adversarial meshes."""
    v, f, shape = knot()
    out = [("closed knot", v, f, shape)]
    keep = np.arange(len(f)) % 23 != 0
    out.append(("holed knot", v, f[keep], shape))
    out.append(("half knot", v, f[: len(f) // 2], shape))
    out.append(("checkerboard knot", v, f[::2], shape))
    sv, sf = loose(v, f)
    out.append(("loose soup", sv, sf, shape))
    a, af = sphere(5.0, (8.3, 8.1, 8.2))
    b, bf = sphere(2.5, (8.2, 8.4, 7.9))
    out.append(("nested shells", np.r_[a, b], np.r_[af, bf + len(a)], (17, 17, 17)))
    out.append(("reversed inner shell", np.r_[a, b], np.r_[af, bf[:, ::-1] + len(a)],
                (17, 17, 17)))
    c, cf = sphere(4.0, (10.1, 8.3, 8.2))
    out.append(("self-intersecting pair", np.r_[a, c], np.r_[af, cf + len(a)], (17, 17, 17)))
    out.append(("duplicated faces", a, np.r_[af, af[::3]], (17, 17, 17)))
    return out


CASES = cases()


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_fast_fill_equals_the_exact_kernel_at_every_voxel(name):
    _, v, f, shape = next(c for c in CASES if c[0] == name)
    want = dense(exact_words(v, f, shape), shape)
    got = fast(v, f, shape).to_dense()
    assert want.any() and not want.all()
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("name", ["closed knot", "nested shells", "checkerboard knot"])
def test_fast_fill_equals_the_numpy_oracle_away_from_the_mesh(name):
    _, v, f, shape = next(c for c in CASES if c[0] == name)
    p = centres(shape, 0.0, 1.0).reshape(-1, 3)
    w = winding_numbers(v, f, p).reshape(shape)
    far = mesh_distance(v, f, p).reshape(shape) > 1e-3
    got = fast(v, f, shape).to_dense()
    np.testing.assert_array_equal(got[far], np.abs(w[far]) >= 0.5)


def test_centres_exactly_on_faces_and_edges_match_the_exact_kernel():
    # a box with its faces through voxel centres and a fan of triangles whose
    # edges run through column centres: every tie of the crossing count is hit
    c = np.array([[x, y, z] for x in (1.5, 4.5) for y in (1.5, 4.5) for z in (1.5, 4.5)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([(a, b, c_) for a, b, c_, d in quads] + [(a, c_, d) for a, b, c_, d in quads])
    for faces in (f, f[1:], f[::2]):
        want = dense(exact_words(c, faces, (6, 6, 6)), (6, 6, 6))
        np.testing.assert_array_equal(fast(c, faces, (6, 6, 6)).to_dense(), want)


def test_the_fast_path_sums_few_voxels_exactly():
    # the point of the fast path: the exact O(triangles) sum runs only for the
    # voxels near the mesh or undecided by the bound, not at every centre
    v, f, shape = knot(n=24)
    seen = {}

    def progress(done, total, exact=None):
        seen["calls"] = seen.get("calls", 0) + 1
        if exact is not None:
            seen["exact"] = exact

    keep = np.arange(len(f)) % 23 != 0
    words = _devices.apps("cpu").winding(v, f[keep], shape, progress=progress)
    np.testing.assert_array_equal(words, exact_words(v, f[keep], shape))
    assert seen["calls"] > 2
    assert seen["exact"] <= 0.01 * np.prod(shape), seen


def test_the_truncation_bound_holds_on_random_soups():
    rng = np.random.default_rng(7)
    for trial in range(4):
        tris = rng.uniform(0, 10, (300, 3, 3))
        tris = tris[:, :1] + 0.15 * (tris - tris[:, :1])       # small triangles
        v, f = tris.reshape(-1, 3), np.arange(900).reshape(-1, 3)
        nodes, links, ktri = W.build_tree(v, f)
        p = rng.uniform(-2, 12, (400, 3))
        want = winding_numbers(v, f, p)
        for beta in (2.0, 3.0):
            for q, w in zip(p, want):
                got, err = KW.tree_winding(nodes, links, ktri, q[0], q[1], q[2], beta)
                assert abs(got - w) <= err + 1e-12, (trial, beta, q, got, w, err)
                b = KW.tree_bound(nodes, links, ktri, q[0], q[1], q[2], q[2], np.inf)
                assert abs(w) <= b + 1e-12


def test_the_expansion_is_second_order():
    # the far field is the Taylor series of the dipole kernel to second order:
    # its error, relative to the cluster's size A / (4 pi R^2), falls as
    # (r / R)^3 (a wrong quadrupole or octupole term makes it fall as r / R or
    # (r / R)^2)
    rng = np.random.default_rng(3)
    tris = rng.uniform(-1, 1, (60, 3, 3))
    tris = tris[:, :1] + 0.5 * (tris - tris[:, :1])
    v, f = tris.reshape(-1, 3), np.arange(180).reshape(-1, 3)
    nodes, _, _ = W.build_tree(v, f)
    r, p = nodes[0, KW.N_R], nodes[0, KW.N_P:KW.N_P + 3]
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    err = {}
    for k in (4, 16):
        q = p + k * r * d
        far = np.array([KW.far_field(nodes, 0, *(p - x)) for x in q])
        err[k] = np.abs(far - winding_numbers(v, f, q)).max() * 4 * np.pi * (k * r) ** 2 \
            / nodes[0, KW.N_AREA]
    assert err[4] < 5e-3 and err[16] < err[4] / 30, err


def test_the_cap_closes_the_mesh():
    v, f, _ = knot()
    keep = np.arange(len(f)) % 23 != 0
    chain, flag_only, cap = W.boundary_cap(v, f[keep])
    # each hole is one removed triangle: its cap is that triangle, reversed
    removed = {tuple(sorted(t)) for t in f[~keep]}
    assert {tuple(sorted(t)) for t in cap} == removed and len(cap) == len(removed)
    assert len(F.open_edges(chain)) == 0 and len(flag_only) == 0
    # a closed mesh needs no cap; a soup of loose triangles is all cap, and all of
    # it cancels out of the closed part
    assert len(W.boundary_cap(v, f)[2]) == 0
    sv, sf = loose(v, f)
    chain, flag_only, cap = W.boundary_cap(sv, sf)
    assert len(chain) == 0 and len(flag_only) == len(sf) == len(cap)


def test_progress_reports_the_estimate_of_a_long_fill(monkeypatch, capsys):
    v, f, shape = knot(n=16)
    monkeypatch.setattr(F.Progress, "after", 0.0)
    monkeypatch.setitem(sys.modules, "tqdm", None)       # tqdm missing: one line
    fast(v, f[::2], shape)
    err = capsys.readouterr().err
    assert "fill='winding' on 16x16x16: about" in err and "pip install" in err


def test_progress_bar_with_tqdm(monkeypatch, capsys):
    pytest.importorskip("tqdm")
    v, f, shape = knot(n=16)
    monkeypatch.setattr(F.Progress, "after", 0.0)
    fast(v, f[::2], shape)
    assert "column" in capsys.readouterr().err


# ------------------------------------------------------------- hypothesis

def _near_centre_triangles(rng, shape, k):
    """k triangles each passing 0.002 to 0.05 voxel from a voxel centre."""
    out = []
    for _ in range(k):
        c = rng.integers(0, shape) + 0.5
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        p = c + n * rng.uniform(2e-3, 5e-2) * rng.choice([-1, 1])
        u = np.cross(n, rng.normal(size=3))
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        ang = rng.uniform(0, 2 * np.pi) + np.array([0, 2.1, 4.2])
        r = rng.uniform(0.3, 3.0, 3)
        out.append(p + (r * np.cos(ang))[:, None] * u + (r * np.sin(ang))[:, None] * w)
    return np.array(out)


def random_mesh(seed, kind):
    rng = np.random.default_rng(seed)
    shape = tuple(int(s) for s in rng.integers(4, 9, 3))
    ext = np.array(shape, float)
    if kind == "soup":
        t = rng.uniform(-1, 1, (int(rng.integers(1, 40)), 3, 3)) * ext * 0.6 + ext / 2
    elif kind == "near":
        t = _near_centre_triangles(rng, shape, int(rng.integers(1, 12)))
    elif kind == "sheet":
        v, f = sphere(rng.uniform(1, 0.6 * ext.min()), ext / 2 + rng.uniform(-1, 1, 3),
                      int(rng.integers(4, 10)), int(rng.integers(3, 7)))
        f = f[rng.random(len(f)) < rng.uniform(0.3, 0.95)]
        t = v[f]
    else:                     # nested shells, random orientations and overlaps
        parts = []
        for _ in range(int(rng.integers(1, 4))):
            v, f = sphere(rng.uniform(0.8, 0.5 * ext.min()), ext / 2 + rng.uniform(-2, 2, 3),
                          int(rng.integers(4, 9)), int(rng.integers(3, 6)))
            parts.append(v[f if rng.random() < 0.5 else f[:, ::-1]])
        t = np.concatenate(parts)
        if rng.random() < 0.5:
            t = np.concatenate([t, t[: len(t) // 3]])       # duplicated faces
    v = t.reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    if kind in ("sheet", "shells") and rng.random() < 0.5:
        # shared vertices: merge equal coordinates (the fast path must not care)
        v, inv = np.unique(v, axis=0, return_inverse=True)
        f = inv.reshape(-1, 3)
    return v, f, shape


@settings(max_examples=int(40 * SCALE))
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["soup", "near", "sheet", "shells"]))
def test_random_meshes_match_the_exact_sum(seed, kind):
    v, f, shape = random_mesh(seed, kind)
    got = fast(v, f, shape).to_dense()
    np.testing.assert_array_equal(got, dense(exact_words(v, f, shape), shape))
    p = centres(shape, 0.0, 1.0).reshape(-1, 3)
    far = mesh_distance(v, f, p).reshape(shape) > 1e-3
    w = winding_numbers(v, f, p).reshape(shape)
    np.testing.assert_array_equal(got[far], np.abs(w[far]) >= 0.5)


# ------------------------------------------------------------- CUDA

@pytest.mark.cuda
def test_cuda_fast_fill_equals_the_cpu():
    v, f = sphere(2.5, (3.2, 3.1, 3.3), 8, 5)
    meshes = [(v, f, (7, 6, 7)), (v, f[1:], (7, 6, 7)), loose(v, f[:12]) + ((7, 6, 7),),
              (v, f[::2], (7, 6, 7))]
    if not SIM:
        kv, kf, shape = knot(segments=96, sides=16, n=48)
        meshes += [(kv, kf, shape), (kv, kf[np.arange(len(kf)) % 23 != 0], shape),
                   loose(kv, kf) + (shape,)]
    for mv, mf, shape in meshes:
        cpu = fast(mv, mf, shape).to_dense()
        gpu = fast(mv, mf, shape, device="cuda:0")
        assert gpu.device == "cuda:0"
        np.testing.assert_array_equal(gpu.to_dense(), cpu)
