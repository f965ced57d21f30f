"""hivox.repair: broken meshes (faces deleted, duplicated and flipped, big
holes) come out watertight, manifold and outward, with the volume of the
intact mesh within the stated tolerance."""

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

import hivox
from hivox.grid import BitGrid
from hivox.io.meshes import voxel_faces
from hivox.apps.repair import RepairWarning, repair, well_composed

from ref_apps import torus

SQRT3 = np.sqrt(3.0)


def break_mesh(v, f, n_delete, seed):
    """Delete faces, flip 10% of the rest, duplicate 5%."""
    rng = np.random.default_rng(seed)
    keep = np.ones(len(f), bool)
    keep[rng.choice(len(f), n_delete, replace=False)] = False
    g = f[keep].copy()
    flip = rng.choice(len(g), len(g) // 10, replace=False)
    g[flip] = g[flip][:, ::-1]
    return v, np.concatenate([g, g[rng.choice(len(g), len(g) // 20, replace=False)]])


def check_closed(rv, rf):
    m = trimesh.Trimesh(rv, rf, process=False)
    assert m.is_watertight
    assert m.is_winding_consistent
    assert m.volume > 0            # outward
    return m


@pytest.mark.parametrize("offset, surface", [("outer", "faces"), ("mid", "faces"),
                                             ("outer", "marching_cubes"),
                                             ("mid", "marching_cubes")])
def test_broken_knot_is_repaired_within_the_stated_volume_tolerance(offset, surface):
    if surface == "marching_cubes":
        pytest.importorskip("skimage", reason="surface='marching_cubes' needs scikit-image")
    v, f = hivox.scenes.knot(segments=96, sides=16)
    intact = trimesh.Trimesh(v, f, process=False)
    assert not trimesh.Trimesh(*break_mesh(v, f, 40, 0), process=False).is_watertight
    res = 64
    rv, rf, solid = repair(*break_mesh(v, f, 40, 0), resolution=res, offset=offset,
                           surface=surface, return_grid=True)
    m = check_closed(rv, rf)
    h = (v.max(0) - v.min(0)).max() / res
    dv = m.volume - intact.volume
    if offset == "outer":
        # the solid contains the input's and stays within two voxel diagonals
        assert solid.contains(v).all()
        assert -0.05 * h * intact.area <= dv <= 2 * SQRT3 * h * intact.area
    else:
        # the middle of the shell: a quarter voxel of area (measured: 0.1)
        assert abs(dv) <= 0.25 * h * intact.area


def test_hole_wider_than_voxels_needs_close():
    v, f = torus(1.0, 0.4, 48, 24)
    # a hole of 3 x 3 quads (about 0.4 wide; the voxels are 0.06)
    centre = np.array([1.4, 0.0, 0.0])
    near = np.linalg.norm(v[f].mean(axis=1) - centre, axis=1) < 0.22
    assert near.sum() >= 12
    broken = f[~near]
    with pytest.warns(RepairWarning, match="nothing is enclosed"):
        repair(v, broken, resolution=48)
    with pytest.raises(ValueError, match="nothing is enclosed"):
        repair(v, broken, resolution=48, offset="mid")
    intact = trimesh.Trimesh(v, f, process=False)
    h = 2.8 / 48
    for offset, lo, hi in (("outer", 0.0, 2 * SQRT3), ("mid", -0.25, 0.6)):
        rv, rf = repair(v, broken, resolution=48, close=4, offset=offset)
        m = check_closed(rv, rf)
        dv = (m.volume - intact.volume) / (h * intact.area)
        assert lo <= dv <= hi, (offset, dv)


def test_other_fills_and_a_mesh_object():
    v, f = hivox.scenes.knot(segments=48, sides=10)
    check_closed(*repair(trimesh.Trimesh(v, f, process=False), resolution=32, fill="parity"))


def critical_c1():
    a = np.zeros((4, 4, 3), bool)
    a[1, 1, 1] = a[2, 2, 1] = True        # only an edge in common
    return a


def critical_c2():
    a = np.zeros((4, 4, 4), bool)
    a[1, 1, 1] = a[2, 2, 2] = True        # only a corner in common
    return a


def critical_c2_complement():
    a = np.zeros((6, 6, 6), bool)
    a[1:5, 1:5, 1:5] = True
    a[2, 2, 2] = a[3, 3, 3] = False       # two cavities touching at a corner
    return a


@pytest.mark.parametrize("make", [critical_c1, critical_c2, critical_c2_complement])
def test_critical_configurations_become_manifold(make):
    a = make()
    # voxel_faces splits the vertices of the contact; merged by position, as a
    # point set, the surface has an edge of four faces (c1) or a pinched vertex
    raw = trimesh.Trimesh(*voxel_faces(BitGrid.from_dense(a)))
    assert not raw.is_watertight or make is critical_c2 or make is critical_c2_complement
    fixed, added = well_composed(a)
    assert added > 0 and not (a & ~fixed).any()
    check_manifold(fixed)


def check_manifold(a):
    v, f = voxel_faces(BitGrid.from_dense(np.pad(a, 1)))
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert np.isclose(m.volume, a.sum())
    # every vertex is a single disc: its faces form one cycle (vertex manifold)
    edges = m.edges_sorted
    for vid in np.unique(f):
        ring = f[np.any(f == vid, axis=1)]
        others = [tuple(sorted(set(t) - {vid})) for t in ring]
        nbr = {}
        for e in others:
            for x in e:
                nbr.setdefault(x, []).append(e)
        # walk the link of the vertex: a connected cycle through all its faces
        seen, stack = {others[0]}, [others[0]]
        while stack:
            e = stack.pop()
            for x in e:
                for e2 in nbr[x]:
                    if e2 not in seen:
                        seen.add(e2)
                        stack.append(e2)
        assert len(seen) == len(others), f"vertex {vid} is not manifold"
    assert len(edges)


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), density=st.sampled_from([0.2, 0.5, 0.8]))
def test_well_composed_random_sets_give_manifold_surfaces(seed, density):
    rng = np.random.default_rng(seed)
    a = rng.random(tuple(rng.integers(1, 6, 3))) < density
    fixed, _ = well_composed(np.pad(a, 1))
    assert not (np.pad(a, 1) & ~fixed).any()
    if fixed.any():
        check_manifold(fixed)


def test_bad_arguments():
    v, f = hivox.scenes.knot(segments=24, sides=6)
    with pytest.raises(ValueError, match="`surface`"):
        repair(v, f, surface="smooth")
    with pytest.raises(ValueError, match="`fill`"):
        repair(v, f, fill="inside")
    with pytest.raises(ValueError, match="`resolution`"):
        repair(v, f, resolution=0)
    with pytest.raises(ValueError, match="`close`"):
        repair(v, f, close=-1)
    with pytest.raises(ValueError, match="close"):
        repair(v, f, close=2, fill="parity")
    with pytest.raises(ValueError, match="`offset`"):
        repair(v, f, offset="inner")
    with pytest.raises(ValueError, match="no faces"):
        repair(v, f[:0])


def test_cli_repair(tmp_path):
    from hivox.cli import main
    v, f = break_mesh(*hivox.scenes.knot(segments=48, sides=10), 10, 1)
    src = tmp_path / "broken.ply"
    trimesh.Trimesh(v, f, process=False).export(src)
    out = tmp_path / "fixed.obj"
    assert main(["repair", str(src), str(out), "-r", "32", "--offset", "mid"]) == 0
    m = trimesh.load(out, process=False)
    assert m.is_watertight and m.volume > 0
    assert main(["repair", str(tmp_path / "missing.ply"), str(out)]) == 1
