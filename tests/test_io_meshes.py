"""Voxel-face surface meshes: closed, outward, manifold, exact -- checked
against slow references (tests/ref_io.py: the exposed faces looked up voxel
by voxel, the Euler characteristic of the 6-connected solid counted cell by
cell, manifoldness checked triangle by triangle, the solid recovered from
the mesh by float64 winding numbers) on random and adversarial grids; the
files (.obj, .glb, .stl, .ply) read back exactly, with their placement, by
hivox and by trimesh; errors come before any work; writes are atomic."""

import itertools
import os
import struct
import tempfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox
from hivox.io import FormatError
from hivox.io.meshes import (_vertex_tables, read_voxel_mesh, to_mesh, voxel_faces,
                             write_voxel_mesh)

from ref_io import exposed_faces, manifold_problems, surface_euler, winding_numbers

trimesh = pytest.importorskip("trimesh")

FORMATS = ("obj", "glb", "stl", "ply")
KEEP_VERTICES = ("obj", "glb", "ply")     # STL stores triangles alone: readers merge corners


# ------------------------------------------------------------------ grids

def _pinched(shape):
    """Two voxels touching along an edge, joined by other voxels around both
    ends of that edge: the case the vertex table cannot split alone."""
    d = np.zeros(shape, bool)
    d[0, 0, 1] = d[1, 1, 1] = True                  # the diagonal pair along the z edge (1, 1)
    d[0, 0, 0] = d[0, 1, 0] = d[1, 1, 0] = True     # joined below ...
    d[0, 0, 2] = d[1, 0, 2] = d[1, 1, 2] = True     # ... and above
    return d


@st.composite
def dense_grids(draw, max_side=5):
    kind = draw(st.sampled_from(["random", "dense", "checker", "checker2d", "diagonal", "single",
                                 "full", "empty", "pinched"]))
    nz = draw(st.sampled_from([1, 2, 3, 5, 31, 32, 33, 40]))
    shape = (draw(st.integers(1, max_side)), draw(st.integers(1, max_side)), nz)
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    i, j, k = np.indices(shape)
    if kind == "random":
        d = rng.random(shape) < draw(st.floats(0.05, 0.95))
    elif kind == "dense":                           # empty pairs inside solid: pinched edges
        d = rng.random(shape) < draw(st.floats(0.75, 0.97))
    elif kind == "checker":
        d = (i + j + k) % 2 == draw(st.integers(0, 1))
    elif kind == "checker2d":
        d = (i + j) % 2 == 0
    elif kind == "diagonal":                        # voxels that share no face
        d = ((i + j + k) % 2 == 0) & (rng.random(shape) < 0.5)
    elif kind == "single":
        d = np.zeros(shape, bool)
        d[tuple(rng.integers(0, s) for s in shape)] = True
    elif kind == "full":
        d = np.ones(shape, bool)
    elif kind == "empty":
        d = np.zeros(shape, bool)
    else:
        shape = (max(shape[0], 2), max(shape[1], 2), max(nz, 3))
        d = _pinched(shape) | (rng.random(shape) < draw(st.sampled_from([0.0, 0.1])))
    return d


def _quads(vertices, faces, origin, pitch):
    """{(i, j, k, axis, sign): area in voxel-face units} of a voxel surface's
    triangles, each put in the face it lies in by its float64 centroid."""
    tri = (vertices[faces] - origin) / pitch
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.sign(n[np.arange(len(n)), axis]).astype(int)
    c = tri.mean(axis=1)
    cell = np.floor(c).astype(int)
    plane = np.round(c[np.arange(len(c)), axis]).astype(int)
    cell[np.arange(len(c)), axis] = plane - (sign > 0)
    out = {}
    for key, area in zip(map(tuple, np.column_stack([cell, axis, sign])),
                         0.5 * np.abs(n[np.arange(len(n)), axis])):
        out[key] = out.get(key, 0.0) + area
    return out


def _check_closed_manifold(dense, v, f, unit=1.0):
    """The properties every voxel surface must have, against the references."""
    problems = manifold_problems(f)
    assert not problems, problems[:5]
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.is_volume
    assert m.volume == dense.sum() * unit, (m.volume, dense.sum() * unit)
    assert m.euler_number == surface_euler(dense)
    # no edge of more than two triangles, through trimesh's own grouping
    groups = trimesh.grouping.group_rows(m.edges_sorted)
    assert len(groups) == len(m.edges_unique) and all(len(g) == 2 for g in groups)


# ------------------------------------------------------------------ the surface

@given(dense_grids())
def test_surface_is_closed_outward_manifold_and_exact(dense):
    g = hivox.BitGrid.from_dense(dense, origin=(-3.0, 1.0, 2.0), pitch=0.5)
    v, f = voxel_faces(g)
    assert v.dtype == np.float64 and f.dtype == np.int64
    faces = _quads(v, f, g.origin, g.pitch)
    # the exposed faces, each covered once, wound outward (the sign says which side is set)
    assert set(faces) == exposed_faces(dense)
    np.testing.assert_allclose(list(faces.values()) or [1.0], 1.0, rtol=1e-12)
    if not dense.any():
        assert len(v) == 0 and len(f) == 0
        return
    # exact signed volume: in grid units every vertex is a multiple of 1/2
    lat = np.round((v - g.origin) / g.pitch * 2).astype(np.int64)
    t = lat[f]
    six_v = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum()
    assert six_v == 6 * 8 * int(dense.sum())
    _check_closed_manifold(dense, v, f, unit=0.125)


@settings(max_examples=25)
@given(dense_grids(max_side=4))
def test_mesh_encloses_exactly_the_set_voxels(dense):
    """The slow way back: the winding number of the mesh (float64, no
    lattice) at every voxel centre is 1 where the voxel is set, 0 elsewhere."""
    g = hivox.BitGrid.from_dense(dense, origin=(0.25, -1.5, 7.0), pitch=(0.5, 0.25, 2.0))
    v, f = voxel_faces(g)
    centres = g.origin + (np.argwhere(np.ones(dense.shape, bool)) + 0.5) * g.pitch
    w = winding_numbers(v, f, centres) if len(f) else np.zeros(len(centres))
    np.testing.assert_allclose(w, dense.ravel().astype(float), atol=1e-9)


def test_every_vertex_configuration():
    """All 256 configurations of the 2 x 2 x 2 voxels around a vertex, alone
    and inside a solid block (where the empty voxels carve the surface)."""
    copy, copies, _ = _vertex_tables()
    assert copies.max() == 4 and copies[0] == 0 and copies[255] == 0
    for cfg in range(256):
        d = np.array([(cfg >> (a + 2 * b + 4 * c)) & 1
                      for a, b, c in itertools.product((0, 1), repeat=3)], bool).reshape(2, 2, 2)
        for dense in (d, ~np.pad(~d, 1, constant_values=False)):
            if not dense.any():
                continue
            v, f = voxel_faces(hivox.BitGrid.from_dense(dense))
            assert set(_quads(v, f, 0.0, 1.0)) == exposed_faces(dense), cfg
            _check_closed_manifold(dense, v, f)


@pytest.mark.parametrize("name", ["edge", "corner", "pinched", "checker", "ring"])
def test_adversarial_contacts_split_the_vertices(name):
    d = np.zeros((4, 4, 4), bool)
    if name == "edge":                  # two voxels along one edge: two boxes, 16 vertices
        d[0, 0, 0] = d[1, 1, 0] = True
        shells, verts = 2, 16
    elif name == "corner":              # two voxels at one corner
        d[0, 0, 0] = d[1, 1, 1] = True
        shells, verts = 2, 16
    elif name == "pinched":
        d = _pinched((3, 3, 4))
        shells, verts = 1, None
    elif name == "checker":             # 32 voxels, no two sharing a face
        d = np.indices(d.shape).sum(axis=0) % 2 == 0
        shells, verts = 32, 32 * 8
    else:                               # a ring of 8 voxels around a hole: a torus
        d[:3, :3, 0] = True
        d[1, 1, 0] = False
        shells, verts = 1, None
    v, f = voxel_faces(hivox.BitGrid.from_dense(d))
    _check_closed_manifold(d, v, f)
    m = trimesh.Trimesh(v, f, process=False)
    assert len(m.split(only_watertight=True)) == shells
    if verts is not None:
        assert len(v) == verts
    if name == "ring":
        assert m.euler_number == 0


def test_a_large_surface_is_fast_enough():
    """About 10^6 triangles: vectorized, no Python loop per voxel."""
    import time
    # every voxel touches others only along edges and at corners: 1.6 M triangles
    g = hivox.BitGrid.from_dense(np.indices((64, 64, 96)).sum(axis=0) % 3 == 0)
    t = time.perf_counter()
    v, f = voxel_faces(g)
    elapsed = time.perf_counter() - t
    assert len(f) > 10 ** 6
    assert elapsed < 60, elapsed       # a few seconds on a 2-core machine; generous for CI


def test_to_mesh_carries_the_placement():
    g = hivox.BitGrid.from_dense(np.ones((2, 3, 4), bool), origin=(1, 2, 3), pitch=(0.5, 1, 2))
    m = to_mesh(g)
    assert m.metadata["hivox"] == {"shape": [2, 3, 4], "origin": [1.0, 2.0, 3.0],
                                   "pitch": [0.5, 1.0, 2.0]}
    assert m.is_volume and m.volume == 24.0


# ------------------------------------------------------------------ files

@settings(max_examples=30)
@given(dense_grids(max_side=4), st.sampled_from([(0.5, (0.0, 0.0, 0.0)),
                                                 ((0.1, 0.2, 0.05), (0.5, -2.0, 3.25)),
                                                 (1e-3, (1e3, -7.0, 0.1))]))
def test_files_round_trip_with_their_placement(dense, placement):
    pitch, origin = placement
    g = hivox.BitGrid.from_dense(dense, origin=origin, pitch=pitch)
    with tempfile.TemporaryDirectory() as d:
        for ft in FORMATS:
            path = os.path.join(d, f"g.{ft}")
            write_voxel_mesh(g, path)
            back = read_voxel_mesh(path)
            assert back == g, ft                 # words, shape, origin and pitch, exactly
            np.testing.assert_array_equal(back.origin, g.origin)
            np.testing.assert_array_equal(back.pitch, g.pitch)
            if ft in KEEP_VERTICES and dense.any():
                m = trimesh.load(path, process=False, force="mesh")
                assert m.is_watertight and m.is_winding_consistent and m.is_volume, ft
                assert not manifold_problems(m.faces), ft
                np.testing.assert_allclose(m.volume, dense.sum() * np.prod(g.pitch), rtol=1e-6)


def test_hivox_save_and_load_every_mesh_format(tmp_path, rng):
    dense = rng.random((5, 4, 35)) < 0.5
    g = hivox.BitGrid.from_dense(dense, origin=(0.5, -2.0, 3.25), pitch=(0.1, 0.2, 0.05))
    for ft in ("obj", "glb", "stl"):
        assert hivox.load(hivox.save(g, tmp_path / f"g.{ft}")) == g
    # .ply is the point cloud unless surface=True; both read back
    hivox.save(g, tmp_path / "s.ply", surface=True)
    hivox.save(g, tmp_path / "p.ply")
    assert b"element face" in (tmp_path / "s.ply").read_bytes()[:1024]
    assert b"element face" not in (tmp_path / "p.ply").read_bytes()[:1024]
    assert hivox.load(tmp_path / "s.ply") == g and hivox.load(tmp_path / "p.ply") == g


def test_glb_stores_the_placement_in_the_scene_extras(tmp_path):
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool), origin=(1e3, 2.5, -3), pitch=0.1)
    write_voxel_mesh(g, tmp_path / "g.glb")
    scene = trimesh.load(tmp_path / "g.glb", process=False)
    assert scene.metadata["hivox"] == {"shape": [2, 2, 2], "origin": [1000.0, 2.5, -3.0],
                                       "pitch": [0.1, 0.1, 0.1]}
    node = scene.graph[scene.graph.nodes_geometry[0]][0]
    np.testing.assert_array_equal(node[:3, 3], g.origin)      # positions relative to it
    v = scene.to_geometry().vertices
    np.testing.assert_allclose(v.min(axis=0), g.origin, atol=1e-9)
    np.testing.assert_allclose(v.max(axis=0), g.origin + 0.2, rtol=1e-7)


def test_stl_stores_the_placement_in_its_header(tmp_path):
    g = hivox.BitGrid.from_dense(np.pad(np.ones((1, 1, 1), bool), 2), origin=(1, 2, 3),
                                 pitch=(0.5, 0.25, 2.0))
    write_voxel_mesh(g, tmp_path / "g.stl")
    data = (tmp_path / "g.stl").read_bytes()
    assert data[:16] == b"hivox placement\0" and not data.startswith(b"solid")
    assert struct.unpack_from("<3I6d", data, 16) == (5, 5, 5, 1.0, 2.0, 3.0, 0.5, 0.25, 2.0)
    assert len(data) == 84 + 50 * 12 and struct.unpack_from("<I", data, 80) == (12,)
    assert read_voxel_mesh(tmp_path / "g.stl") == g
    # trimesh reads it as an ordinary binary STL, normals outward
    m = trimesh.load(tmp_path / "g.stl", force="mesh")
    assert m.is_volume and m.volume == pytest.approx(0.25)


def test_a_mesh_without_placement_is_cropped_unless_told(tmp_path):
    """An STL written elsewhere (trimesh's own header): the placement is
    inferred, so empty border layers are lost; shape/origin/pitch restore it."""
    dense = np.zeros((6, 5, 4), bool)
    dense[2:4, 1:3, 1] = True
    dense[3, 2, 2] = True
    g = hivox.BitGrid.from_dense(dense, origin=(1.0, 2.0, 3.0), pitch=0.5)
    to_mesh(g).export(tmp_path / "foreign.stl")
    assert not (tmp_path / "foreign.stl").read_bytes().startswith(b"hivox")
    cropped = read_voxel_mesh(tmp_path / "foreign.stl")
    assert cropped.shape == (2, 2, 2)
    np.testing.assert_allclose(cropped.origin, g.origin + np.array([2, 1, 1]) * 0.5)
    np.testing.assert_array_equal(cropped.to_dense(), dense[2:4, 1:3, 1:3])
    told = read_voxel_mesh(tmp_path / "foreign.stl", shape=g.shape, origin=g.origin, pitch=0.5)
    assert told == g
    assert hivox.load(tmp_path / "foreign.stl", shape=g.shape, origin=g.origin, pitch=0.5) == g
    # an explicit placement also overrides the stored one
    write_voxel_mesh(g, tmp_path / "g.obj")
    moved = read_voxel_mesh(tmp_path / "g.obj", shape=(7, 5, 4))
    assert moved.shape == (7, 5, 4) and moved.count() == g.count()


def test_split_vertices_survive_in_the_files(tmp_path):
    d = _pinched((3, 3, 4))
    d[2, 2, 3] = True                     # and a corner contact with (1, 1, 2)
    g = hivox.BitGrid.from_dense(d)
    v, f = voxel_faces(g)
    for ft in KEEP_VERTICES:
        write_voxel_mesh(g, tmp_path / f"g.{ft}")
        m = trimesh.load(tmp_path / f"g.{ft}", process=False, force="mesh")
        assert len(m.vertices) == len(v) and len(m.faces) == len(f), ft
        assert not manifold_problems(m.faces), ft


# ------------------------------------------------------------------ errors

def test_bad_arguments_are_refused_before_any_work(tmp_path, monkeypatch):
    from hivox.io import meshes
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))

    def no_work(*args, **kwargs):
        raise AssertionError("the surface was built for a bad argument")
    monkeypatch.setattr(meshes, "_surface", no_work)
    with pytest.raises(ValueError, match="`file_type` must be one of obj, glb, stl, ply"):
        write_voxel_mesh(g, tmp_path / "g.xyz")
    with pytest.raises(ValueError, match="`file_type`"):
        write_voxel_mesh(g, tmp_path / "g.obj", file_type="fbx")
    with pytest.raises(TypeError, match="`grid` must be a hivox.BitGrid"):
        write_voxel_mesh(np.ones((2, 2, 2)), tmp_path / "g.obj")
    with pytest.raises(TypeError, match="`grid`"):
        voxel_faces(np.ones((2, 2, 2)))
    with pytest.raises(ValueError, match="`dtype`"):
        hivox.save(g, tmp_path / "g.ply", surface=True, dtype="int8")
    with pytest.raises(ValueError, match="`ascii`"):
        hivox.save(g, tmp_path / "g.ply", surface=True, ascii=True)
    assert os.listdir(tmp_path) == []
    # read: the arguments are checked before the file is even looked for
    for kw, words in [({"shape": (4, 0, 4)}, "`shape`"), ({"shape": 3}, "`shape`"),
                      ({"origin": (1, 2)}, "`origin`"), ({"pitch": -1}, "`pitch`"),
                      ({"pitch": (1, np.nan, 1)}, "`pitch`")]:
        with pytest.raises((ValueError, TypeError), match=words):
            read_voxel_mesh(tmp_path / "missing.obj", **kw)
    with pytest.raises(FileNotFoundError):
        read_voxel_mesh(tmp_path / "missing.obj")


@pytest.mark.parametrize("data, words", [
    (b"hivox placement\0" + b"\0" * 20, "truncated"),
    (b"hivox placement\0" + struct.pack("<3I6d", 2, 0, 2, 0, 0, 0, 1, 1, 1) + b"\0" * 8
     + struct.pack("<I", 0), "three positive integers"),
    (b"hivox placement\0" + struct.pack("<3I6d", 2, 2, 2, 0, 0, 0, 1, -1, 1) + b"\0" * 8
     + struct.pack("<I", 0), "`pitch`"),
])
def test_bad_stl_placement_is_a_format_error_naming_the_file(tmp_path, data, words):
    path = tmp_path / "bad.stl"
    path.write_bytes(data)
    with pytest.raises(FormatError, match=words) as info:
        read_voxel_mesh(path)
    assert str(path) in str(info.value)


def test_bad_glb_placement_is_a_format_error_naming_the_file(tmp_path):
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))
    write_voxel_mesh(g, tmp_path / "g.glb")
    data = (tmp_path / "g.glb").read_bytes()
    bad = data.replace(b'"shape":[2,2,2]', b'"shape":[2,"x",2]')
    assert bad != data
    (tmp_path / "bad.glb").write_bytes(bad)
    with pytest.raises(FormatError, match="bad.glb.*malformed hivox placement"):
        read_voxel_mesh(tmp_path / "bad.glb")


@pytest.mark.parametrize("ft", FORMATS)
def test_an_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch, ft):
    from hivox.io import meshes
    path = tmp_path / f"g.{ft}"
    g = hivox.BitGrid.from_dense(np.ones((3, 3, 3), bool))
    write_voxel_mesh(g, path)
    before = path.read_bytes()
    real = meshes._WRITERS[ft]

    def half_then_interrupt(grid, lattice, faces, fh):
        fh.write(b"half a file")
        raise KeyboardInterrupt
    monkeypatch.setitem(meshes._WRITERS, ft, half_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        write_voxel_mesh(hivox.BitGrid.empty((3, 3, 3)), path)
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == [f"g.{ft}"]
    monkeypatch.setitem(meshes._WRITERS, ft, real)
