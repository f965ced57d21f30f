"""``lattice=`` (:func:`hivox.place`): grids that line up with Open3D's and
trimesh's voxels, and with a lattice through a given point.

What "identical" means, library by library:

Open3D (``VoxelGrid.create_from_triangle_mesh(mesh, voxel_size)``,
``create_from_point_cloud``)
    The same origin and voxel size to the last bit, and the SAME set of grid
    indices: Open3D tests every voxel box of its grid against every triangle
    (Akenine-Moller's box/triangle overlap, touching counts), which is
    hivox's conservative method on the same lattice; for points, both take
    ``floor((p - origin) / voxel_size)``.
trimesh (``mesh.voxelized(pitch)``, the "subdivide" voxelizer)
    The same lattice and placement (``grid.transform`` equals the VoxelGrid's
    transform, to the last bit where a float origin allows it and else one
    ulp off; the dense shapes are equal), and hivox's conservative set is a
    SUPERSET of trimesh's: trimesh keeps the voxels of the vertices of a
    subdivided copy of the mesh (each lies on a triangle, so its voxel meets
    the triangle), and misses voxels a triangle only crosses between
    samples.  For points both assign ``p`` to the centre nearest it
    (trimesh rounds, hivox floors from the corner: the same voxel but for
    points exactly on a voxel face).

Meshes are jittered off any tie (a vertex exactly on a voxel face could go
either way under two different float formulas).
"""

import numpy as np
import pytest

import hivox
from hivox import place
from hivox.grid import BitGrid

from ref_apps import uv_sphere


def meshes():
    rng = np.random.default_rng(11)
    kv, kf = hivox.scenes.knot(segments=40, sides=8)
    sv, sf = uv_sphere(0.8, 12, 8, (0.11, -0.07, 0.05))
    tri = rng.uniform(-1, 1, (40, 3, 3))
    tri = tri[:, :1] + 0.4 * (tri - tri[:, :1])
    flat = np.array([[0.013, 0.021, 0.3071], [1.27, 0.05, 0.3071], [0.31, 0.93, 0.3071]])
    return [("knot", kv + rng.uniform(-1e-3, 1e-3, 3), kf),
            ("sphere", sv * 1.7 + 3.1, sf),
            ("soup", tri.reshape(-1, 3), np.arange(120).reshape(-1, 3)),
            ("flat triangle", flat, np.array([[0, 1, 2]]))]


MESHES = meshes()


def indices(grid):
    return {tuple(int(x) for x in i) for i in grid.indices()}


@pytest.mark.parametrize("name", [m[0] for m in MESHES])
@pytest.mark.parametrize("h", [0.0913, 0.23])
def test_open3d_triangle_mesh_voxels_are_identical(name, h):
    o3d = pytest.importorskip("open3d")
    _, v, f = next(m for m in MESHES if m[0] == name)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    ref = o3d.geometry.VoxelGrid.create_from_triangle_mesh(mesh, voxel_size=h)
    grid = hivox.voxelize(v, f, pitch=h, lattice="open3d")
    np.testing.assert_array_equal(grid.origin, np.asarray(ref.origin))
    np.testing.assert_array_equal(grid.pitch, np.full(3, ref.voxel_size))
    want = {tuple(int(x) for x in vx.grid_index) for vx in ref.get_voxels()}
    assert len(want) > 0
    assert indices(grid) == want


@pytest.mark.parametrize("h", [0.05, 0.173])
def test_open3d_point_cloud_voxels_are_identical(h):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(4)
    p = rng.normal(size=(3000, 3)) * (1.0, 0.4, 2.0)
    ref = o3d.geometry.VoxelGrid.create_from_point_cloud(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)), voxel_size=h)
    grid = hivox.voxelize_points(p, pitch=h, lattice="open3d")
    np.testing.assert_array_equal(grid.origin, np.asarray(ref.origin))
    assert indices(grid) == {tuple(int(x) for x in vx.grid_index) for vx in ref.get_voxels()}


@pytest.mark.parametrize("name", [m[0] for m in MESHES])
@pytest.mark.parametrize("h", [0.0913, 0.23])
def test_trimesh_voxelized_lattice_is_identical_and_covered(name, h):
    trimesh = pytest.importorskip("trimesh")
    _, v, f = next(m for m in MESHES if m[0] == name)
    ref = trimesh.Trimesh(v, f, process=False).voxelized(h)
    grid = hivox.voxelize(v, f, pitch=h, lattice="trimesh")
    # the same to the last bit where a float origin allows it, else one ulp off
    np.testing.assert_allclose(grid.transform, ref.transform, rtol=0,
                               atol=np.spacing(np.abs(ref.transform).max()))
    np.testing.assert_array_equal(np.diag(grid.transform), np.diag(ref.transform))
    assert grid.shape == tuple(ref.shape)
    theirs = {tuple(int(x) for x in i) for i in ref.sparse_indices}
    ours = indices(grid)
    assert theirs <= ours
    # what trimesh's sampling misses: measured, not promised (see the module docstring)
    assert len(theirs) >= 0.5 * len(ours)
    np.testing.assert_allclose(grid.points()[np.lexsort(grid.indices().T[::-1])].min(0),
                               ref.points.min(0), rtol=0, atol=1e-12 * (1 + np.abs(v).max()))


def test_trimesh_points_go_to_the_nearest_lattice_centre():
    rng = np.random.default_rng(5)
    p = rng.uniform(-3, 2, (2000, 3))
    h = 0.137
    grid = hivox.voxelize_points(p, pitch=h, lattice="trimesh")
    first = np.round(p.min(0) / h)
    want = {tuple(int(x) for x in i) for i in np.round(p / h) - first}
    assert indices(grid) == want
    np.testing.assert_allclose(grid.transform[:3, 3], first * h, rtol=0, atol=1e-15)


def test_a_lattice_point_aligns_grids_of_different_meshes():
    anchor = (0.31, -0.2, 7.0)
    h = 0.05
    for _, v, f in MESHES:
        shape, origin, p = place(v, pitch=h, lattice=anchor)
        k = (origin - anchor) / h
        np.testing.assert_allclose(k, np.round(k), rtol=0, atol=1e-6)
        u_lo, u_hi = (v.min(0) - origin) / p, (v.max(0) - origin) / p
        assert np.all(u_lo >= 0) and np.all(u_lo < 1)                 # the fewest voxels
        assert np.all(u_hi <= shape) and np.all(u_hi > np.asarray(shape) - 1 - 1e-9)
        grid = hivox.voxelize(v, f, pitch=h, lattice=anchor)
        assert grid.shape == shape and grid.count() > 0


def test_interior_and_lines_take_the_lattice():
    v, f = uv_sphere(1.0, 12, 8, (0.013, 0.02, -0.01))
    g = hivox.apps.fill.interior(v, f, pitch=0.1, lattice="open3d", fill="winding")
    assert np.array_equal(g.origin, v.min(0) - 0.05) and g.count() > 0
    seg = np.array([[[0.0, 0.0, 0.0], [1.0, 0.3, 0.2]]])
    g = hivox.voxelize_lines(seg, pitch=0.1, lattice="trimesh")
    np.testing.assert_allclose(g.transform[:3, 3], np.round(seg[0].min(0) / 0.1) * 0.1, rtol=0,
                               atol=1e-15)


def test_default_lattice_is_todays_placement():
    v, _ = uv_sphere(1.0, 8, 6, (0.3, 0.1, 0.2))
    for kw in (dict(resolution=17), dict(resolution=(5, 9, 4)), dict(pitch=0.13)):
        a, b = place(v, **kw), place(v, lattice="hivox", **kw)
        assert a[0] == b[0] and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])


@pytest.mark.parametrize("kw, match", [
    (dict(lattice="open3d"), "needs `pitch`.*voxel_size"),
    (dict(lattice="trimesh", resolution=8), "leave `resolution` unset"),
    (dict(lattice="blender", pitch=0.1), "`lattice` must be one of"),
    (dict(lattice=(0.0, np.nan, 0.0), pitch=0.1), "finite point"),
    (dict(lattice=(0.0, 1.0), pitch=0.1), "finite point"),
    (dict(lattice="open3d", pitch=-1.0), "`pitch` must be a positive"),
])
def test_lattice_errors_name_the_argument(kw, match):
    v, f = uv_sphere(1.0, 6, 4)
    with pytest.raises(ValueError, match=match):
        hivox.voxelize(v, f, **kw)


def test_out_and_like_fix_the_placement():
    v, f = uv_sphere(1.0, 6, 4)
    out = BitGrid.empty((4, 4, 4), -1.0, 0.5)
    with pytest.raises(ValueError, match="leave `lattice` unset"):
        hivox.voxelize(v, f, out=out, lattice="open3d")
    with pytest.raises(ValueError, match="leave `lattice` unset"):
        hivox.apps.fill.interior(v, f, like=out, lattice="trimesh")
