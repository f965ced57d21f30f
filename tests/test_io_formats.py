"""Round trips through every registered format (odd shapes, empty and full
grids), the voxel-face mesh, MagicaVoxel's multi-model scenes, the registry,
atomic writes and the PNG writer."""

import importlib.util
import os
import struct

import numpy as np
import pytest

import hivox
from hivox.io import FormatError, formats
from hivox.io.meshes import voxel_faces
from hivox.io.png import png_bytes, write_png

from ref_io import exposed_face_count

HAVE = {m: importlib.util.find_spec(m) is not None for m in ("trimesh", "tifffile", "nrrd", "PIL")}
NEEDS = {"obj": "trimesh", "glb": "trimesh", "stl": "trimesh", "tif": "tifffile", "nrrd": "nrrd"}

# placement kept exactly / not at all (the voxel meshes store theirs: the
# obj and ply comments, the glb scene extras, the stl header)
EXACT = {"npz", "ply", "obj", "glb", "stl", "tif", "nrrd"}
NO_PLACEMENT = {"vox", "npy"}


def _formats():
    out = []
    for name in formats.names():
        need = NEEDS.get(name)
        marks = [pytest.mark.skipif(not HAVE[need], reason=f"{need} not installed")] if need else []
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def _grids(rng):
    yield "odd", rng.random((5, 7, 33)) < 0.4
    yield "thin", rng.random((1, 3, 65)) < 0.5
    yield "full", np.ones((3, 4, 5), bool)
    yield "one", np.pad(np.ones((1, 1, 1), bool), ((2, 1), (0, 3), (4, 0)))


@pytest.mark.parametrize("name", _formats())
def test_round_trip(tmp_path, rng, name):
    for label, dense in _grids(rng):
        pitch = (0.1, 0.2, 0.05)
        if name == "binvox":                      # binvox holds cubic grids of cubic voxels
            d = max(dense.shape)
            dense = np.pad(dense, [(0, d - s) for s in dense.shape])
            pitch = 0.1
        g = hivox.BitGrid.from_dense(dense, origin=(0.5, -2.0, 3.25), pitch=pitch)
        path = tmp_path / f"{label}.{name}"
        hivox.save(g, path)
        back = hivox.load(path)
        assert back.shape == dense.shape, label
        np.testing.assert_array_equal(back.to_dense(), dense, err_msg=label)
        if name in EXACT:
            np.testing.assert_array_equal(back.origin, g.origin)
            np.testing.assert_array_equal(back.pitch, g.pitch)
        elif name == "binvox":                    # pitch = (pitch * d) / d: one rounding
            np.testing.assert_array_equal(back.origin, g.origin)
            np.testing.assert_allclose(back.pitch, g.pitch, rtol=1e-15)
        else:
            np.testing.assert_array_equal(back.pitch, 1.0)


@pytest.mark.parametrize("name", _formats())
def test_empty_grid_round_trip(tmp_path, name):
    g = hivox.BitGrid.empty((4, 4, 4) if name == "binvox" else (3, 5, 2), origin=(1, 2, 3), pitch=0.5)
    path = tmp_path / f"empty.{name}"
    hivox.save(g, path)
    back = hivox.load(path)
    assert back.shape == g.shape and back.count() == 0


def test_load_sets_placement_for_formats_without_one(tmp_path, rng):
    dense = rng.random((4, 5, 6)) < 0.5
    hivox.save(hivox.BitGrid.from_dense(dense), tmp_path / "g.npy")
    g = hivox.load(tmp_path / "g.npy", origin=(1, 2, 3), pitch=0.25)
    np.testing.assert_array_equal(g.origin, [1, 2, 3])
    np.testing.assert_array_equal(g.pitch, 0.25)
    np.testing.assert_array_equal(g.to_dense(), dense)


def test_npy_reads_other_dtypes_and_fortran_order(tmp_path, rng):
    a = (rng.random((4, 6, 35)) * 3).astype(np.int16)
    np.save(tmp_path / "i.npy", np.asfortranarray(a))
    np.testing.assert_array_equal(hivox.load(tmp_path / "i.npy").to_dense(), a != 0)
    np.save(tmp_path / "f.npy", a.astype(np.float32))
    np.testing.assert_array_equal(hivox.load(tmp_path / "f.npy").to_dense(), a != 0)


def test_npy_file_is_a_plain_bool_array(tmp_path, rng):
    dense = rng.random((3, 4, 40)) < 0.5
    hivox.save(hivox.BitGrid.from_dense(dense), tmp_path / "g.npy")
    a = np.load(tmp_path / "g.npy")
    assert a.dtype == np.bool_
    np.testing.assert_array_equal(a, dense)


# --------------------------------------------------------------------- meshes

@pytest.mark.parametrize("shape, p", [((1, 1, 1), 1.0), ((4, 5, 6), 0.5), ((3, 2, 70), 0.3),
                                      ((6, 6, 6), 0.9)])
def test_voxel_faces_closed_outward_and_counted(rng, shape, p):
    dense = rng.random(shape) < p
    g = hivox.BitGrid.from_dense(dense, origin=(1.0, -1.0, 2.0), pitch=(0.5, 0.25, 2.0))
    v, f = voxel_faces(g)
    if not len(f):
        assert exposed_face_count(dense) == 0
        return
    tri = v[f]
    # the triangles cover the exposed faces, each once (two triangles a face,
    # more for the faces split at a pinched edge: tests/test_io_meshes.py)
    tg = (tri - g.origin) / g.pitch
    area = 0.5 * np.linalg.norm(np.cross(tg[:, 1] - tg[:, 0], tg[:, 2] - tg[:, 0]), axis=1)
    np.testing.assert_allclose(area.sum(), exposed_face_count(dense), rtol=1e-12)
    assert len(f) >= 2 * exposed_face_count(dense)
    # signed volume (divergence theorem) = set voxels x voxel volume: closed, wound outward
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    np.testing.assert_allclose(vol, dense.sum() * np.prod(g.pitch), rtol=1e-12)
    # each normal points away from a set voxel into an empty one (or outside)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    unit = np.round(n / np.linalg.norm(n, axis=1, keepdims=True)).astype(int)
    c = (tri.mean(axis=1) - g.origin) / g.pitch
    inside = np.floor(c - 0.25 * unit).astype(int)
    outside = np.floor(c + 0.25 * unit).astype(int)
    pad = np.pad(dense, 1)
    assert pad[tuple((inside + 1).T)].all()
    assert not pad[tuple((outside + 1).T)].any()
    # every edge shared by faces of opposite orientation: as many a->b as b->a
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = e[:, 0] * (len(v) + 1) + e[:, 1]
    rev = e[:, 1] * (len(v) + 1) + e[:, 0]
    np.testing.assert_array_equal(np.sort(key), np.sort(rev))


@pytest.mark.skipif(not HAVE["trimesh"], reason="trimesh not installed")
def test_trimesh_sees_a_watertight_solid(rng):
    dense = np.zeros((5, 5, 5), bool)
    dense[1:4, 1:4, 1:4] = True
    dense[2, 2, 4] = True
    from hivox.io.meshes import to_mesh
    m = to_mesh(hivox.BitGrid.from_dense(dense, pitch=0.5))
    assert m.is_watertight and m.is_winding_consistent
    np.testing.assert_allclose(m.volume, dense.sum() * 0.125)


@pytest.mark.skipif(not HAVE["trimesh"], reason="trimesh not installed")
def test_voxel_mesh_with_bad_winding_is_rejected(tmp_path):
    import trimesh
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))
    v, f = voxel_faces(g)
    trimesh.Trimesh(v, f[:, ::-1], process=False).export(tmp_path / "inv.stl")
    with pytest.raises(FormatError, match="outward-wound"):
        hivox.load(tmp_path / "inv.stl")


# ------------------------------------------------------------------ MagicaVoxel

def _vox_chunks(data):
    assert data[:4] == b"VOX "
    n, m = struct.unpack_from("<ii", data, 12)
    pos, end, out = 20, 20 + m, []
    while pos < end:
        cid = data[pos:pos + 4]
        n, m = struct.unpack_from("<ii", data, pos + 4)
        out.append((cid, data[pos + 12:pos + 12 + n]))
        pos += 12 + n + m
    return out


def test_vox_layout_and_palette(tmp_path):
    dense = np.zeros((3, 2, 4), bool)
    dense[2, 1, 3] = True
    hivox.save(hivox.BitGrid.from_dense(dense), tmp_path / "g.vox", color=(10, 20, 30))
    chunks = _vox_chunks((tmp_path / "g.vox").read_bytes())
    # one plain model: no scene graph for a grid that fits one
    assert [c for c, _ in chunks] == [b"SIZE", b"XYZI", b"RGBA"]
    assert struct.unpack("<iii", chunks[0][1]) == (3, 2, 4)
    assert chunks[1][1] == struct.pack("<i", 1) + bytes([2, 1, 3, 1])
    assert chunks[-1][1][:4] == bytes([10, 20, 30, 255]) and len(chunks[-1][1]) == 1024


def test_vox_splits_large_grids_into_placed_models(tmp_path, rng):
    dense = np.zeros((300, 3, 520), bool)
    idx = np.stack([rng.integers(0, s, 400) for s in dense.shape], axis=1)
    dense[tuple(idx.T)] = True
    dense[0, 0, 0] = dense[299, 2, 519] = dense[256, 1, 256] = dense[255, 0, 255] = True
    hivox.save(hivox.BitGrid.from_dense(dense), tmp_path / "big.vox")
    chunks = _vox_chunks((tmp_path / "big.vox").read_bytes())
    sizes = [struct.unpack("<iii", c) for i, c in chunks if i == b"SIZE"]
    assert sorted(sizes) == sorted([(sx, 3, sz) for sx in (256, 44) for sz in (256, 256, 8)])
    assert max(max(s) for s in sizes) <= 256
    back = hivox.load(tmp_path / "big.vox")
    assert back.shape == dense.shape
    np.testing.assert_array_equal(back.to_dense(), dense)


def test_vox_reader_places_models_by_their_centre(tmp_path):
    """Hand-made file: a 3x3x3 model with one voxel at local (0, 0, 0),
    translated to (10, 0, 0): it lands at 10 - floor(3/2) = 9."""
    from hivox.io.vox import _chunk, _dict
    model = _chunk(b"SIZE", struct.pack("<iii", 3, 3, 3)) + _chunk(
        b"XYZI", struct.pack("<i", 1) + bytes([0, 0, 0, 5]))
    model2 = _chunk(b"SIZE", struct.pack("<iii", 1, 1, 1)) + _chunk(
        b"XYZI", struct.pack("<i", 1) + bytes([0, 0, 0, 5]))
    graph = (_chunk(b"nTRN", struct.pack("<i", 0) + _dict({}) + struct.pack("<iiii", 1, -1, -1, 1) + _dict({}))
             + _chunk(b"nGRP", struct.pack("<i", 1) + _dict({}) + struct.pack("<iii", 2, 2, 4))
             + _chunk(b"nTRN", struct.pack("<i", 2) + _dict({}) + struct.pack("<iiii", 3, -1, 0, 1)
                      + _dict({"_t": "10 0 0"}))
             + _chunk(b"nSHP", struct.pack("<i", 3) + _dict({}) + struct.pack("<ii", 1, 0) + _dict({}))
             + _chunk(b"nTRN", struct.pack("<i", 4) + _dict({}) + struct.pack("<iiii", 5, -1, 0, 1)
                      + _dict({"_t": "0 0 0", "_r": "4"}))
             + _chunk(b"nSHP", struct.pack("<i", 5) + _dict({}) + struct.pack("<ii", 1, 1) + _dict({})))
    (tmp_path / "h.vox").write_bytes(b"VOX " + struct.pack("<i", 150) + _chunk(b"MAIN", b"", model + model2 + graph))
    g = hivox.load(tmp_path / "h.vox")
    # union of [9, 12) x [-1, 2) x [-1, 2) and [0, 1)^3
    np.testing.assert_array_equal(g.origin, [0, -1, -1])
    assert g.shape == (12, 3, 3)
    np.testing.assert_array_equal(g.indices(), [[0, 1, 1], [9, 0, 0]])


def _plain_vox(path):
    """The voxels of a plain .vox file read the way readers that predate the
    scene graph do (py-vox-io: every chunk must be PACK, SIZE, XYZI, RGBA or
    MATT, models first, the palette last): (size, xyz, palette or None)."""
    chunks = _vox_chunks(path.read_bytes())
    ids = [c for c, _ in chunks]
    assert set(ids) <= {b"PACK", b"SIZE", b"XYZI", b"RGBA", b"MATT"}, ids
    assert ids[:2] == [b"SIZE", b"XYZI"] and b"RGBA" not in ids[:-1]
    size = struct.unpack("<iii", chunks[0][1])
    (k,) = struct.unpack_from("<i", chunks[1][1])
    xyzi = np.frombuffer(chunks[1][1], np.uint8, count=4 * k, offset=4).reshape(k, 4)
    return size, xyzi[:, :3], chunks[-1][1] if ids[-1] == b"RGBA" else None


@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 5, 33), (256, 2, 3), (2, 256, 256)])
def test_vox_grids_that_fit_one_model_are_plain_files(tmp_path, rng, shape):
    dense = rng.random(shape) < 0.3
    g = hivox.BitGrid.from_dense(dense)
    hivox.save(g, tmp_path / "g.vox")
    size, xyz, palette = _plain_vox(tmp_path / "g.vox")
    assert size == shape and len(palette) == 1024
    want = np.zeros(shape, bool)
    want[tuple(xyz.T.astype(np.int64))] = True
    np.testing.assert_array_equal(want, dense)
    back = hivox.load(tmp_path / "g.vox")
    assert back == g                          # origin 0, pitch 1: a plain model at its own coordinates


def test_vox_without_a_palette(tmp_path):
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))
    hivox.save(g, tmp_path / "g.vox", color=None)
    assert [c for c, _ in _vox_chunks((tmp_path / "g.vox").read_bytes())] == [b"SIZE", b"XYZI"]
    assert hivox.load(tmp_path / "g.vox") == g


@pytest.mark.parametrize("shape", [(257, 1, 1), (1, 1, 300), (2, 600, 2)])
def test_vox_splits_only_grids_past_256(tmp_path, shape):
    dense = np.zeros(shape, bool)
    dense[0, 0, 0] = dense[-1, -1, -1] = True
    hivox.save(hivox.BitGrid.from_dense(dense), tmp_path / "g.vox")
    ids = [c for c, _ in _vox_chunks((tmp_path / "g.vox").read_bytes())]
    assert ids.count(b"SIZE") == np.prod([-(-s // 256) for s in shape])
    assert b"nTRN" in ids and b"nSHP" in ids and b"nGRP" in ids
    back = hivox.load(tmp_path / "g.vox")
    assert back.shape == shape and back.count() == 2
    np.testing.assert_array_equal(back.origin, 0.0)
    np.testing.assert_array_equal(back.to_dense(), dense)


def test_vox_plain_file_reads_in_py_vox_io(tmp_path, rng):
    pyvox = pytest.importorskip("pyvox.parser")
    dense = rng.random((7, 4, 40)) < 0.4
    hivox.save(hivox.BitGrid.from_dense(dense), tmp_path / "g.vox", color=(10, 20, 30))
    vox = pyvox.VoxParser(str(tmp_path / "g.vox")).parse()
    (model,) = vox.models
    assert tuple(model.size) == dense.shape
    assert sorted((v.x, v.y, v.z) for v in model.voxels) == sorted(map(tuple, np.argwhere(dense)))
    assert {v.c for v in model.voxels} == {1} and tuple(vox.palette[0]) == (10, 20, 30, 255)


def test_vox_bad_color_is_refused_before_writing(tmp_path):
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))
    for color in [(1, 2), (0, 0, 300), "red", 5]:
        with pytest.raises(ValueError, match="`color`"):
            hivox.save(g, tmp_path / "g.vox", color=color)
    with pytest.raises(FileNotFoundError, match="`path`"):
        hivox.save(g, tmp_path / "missing" / "g.vox")
    assert os.listdir(tmp_path) == []


# --------------------------------------------------------------------- registry

def test_unknown_extension_and_format_names():
    g = hivox.BitGrid.empty((2, 2, 2))
    with pytest.raises(ValueError, match="extension"):
        hivox.save(g, "grid.xyz")
    with pytest.raises(ValueError, match="`format` must be one of"):
        hivox.save(g, "grid.npz", format="nope")
    with pytest.raises(ValueError, match="extension"):
        hivox.load("grid")
    with pytest.raises(TypeError, match="BitGrid"):
        hivox.save(np.zeros((2, 2, 2)), "grid.npz")
    assert {"npz", "binvox", "vox", "ply", "obj", "glb", "stl", "npy", "tif", "nrrd"} <= set(formats.names())


def test_format_option_overrides_the_extension(tmp_path):
    g = hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool))
    hivox.save(g, tmp_path / "g.dat", format="binvox")
    assert (tmp_path / "g.dat").read_bytes().startswith(b"#binvox 1")
    assert hivox.load(tmp_path / "g.dat", format="binvox") == hivox.BitGrid.from_dense(np.ones((2, 2, 2), bool), pitch=1.0)
    g.save(tmp_path / "m.npz")
    assert hivox.load(tmp_path / "m.npz") == g


def test_interrupted_save_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "g.binvox"
    good = hivox.BitGrid.from_dense(np.ones((3, 3, 3), bool))
    hivox.save(good, path)
    before = path.read_bytes()
    from hivox.io import binvox

    def broken(words, shape):
        raise KeyboardInterrupt          # as if the user pressed ^C mid-write
    monkeypatch.setattr(binvox, "_encode", broken)
    with pytest.raises(KeyboardInterrupt):
        hivox.save(hivox.BitGrid.empty((3, 3, 3)), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["g.binvox"]


def test_ply_from_elsewhere_needs_a_pitch(tmp_path):
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.5]])
    header = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
              b"property double z\nend_header\n")
    (tmp_path / "p.ply").write_bytes(header + b"\n".join(b" ".join(b"%r" % float(v) for v in p) for p in pts) + b"\n")
    with pytest.raises(FormatError, match="pitch="):
        hivox.load(tmp_path / "p.ply")
    g = hivox.load(tmp_path / "p.ply", format="ply", pitch=0.5)
    np.testing.assert_allclose(g.points(), pts[np.lexsort(pts.T[::-1])], atol=1e-12)


def test_ply_ascii_option_round_trips(tmp_path, rng):
    dense = rng.random((4, 3, 5)) < 0.5
    g = hivox.BitGrid.from_dense(dense, origin=(0.1, 0.2, 0.3), pitch=0.7)
    hivox.save(g, tmp_path / "a.ply", ascii=True, dtype="float64")
    assert hivox.load(tmp_path / "a.ply") == g


# -------------------------------------------------------------------------- PNG

@pytest.mark.parametrize("channels", [1, 3, 4])
def test_builtin_png_writer_matches_pillow(tmp_path, rng, channels):
    img = rng.integers(0, 256, (7, 13, channels), dtype=np.uint8)
    if channels == 1:
        img = img[:, :, 0]
    write_png(tmp_path / "a.png", img, use_pillow=False)
    assert (tmp_path / "a.png").read_bytes() == png_bytes(img)
    if HAVE["PIL"]:
        from PIL import Image
        np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "a.png")), img)
        write_png(tmp_path / "b.png", img)
        np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "b.png")), img)


def test_png_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError, match="`image`"):
        write_png(tmp_path / "x.png", np.zeros((4, 4, 2)))


def test_saved_files_get_ordinary_permissions(tmp_path):
    """mkstemp makes 0600 files; a saved grid must be readable like any file."""
    old = os.umask(0o022)
    try:
        hivox.save(hivox.BitGrid.empty((2, 2, 2)), tmp_path / "g.npz")
        assert (tmp_path / "g.npz").stat().st_mode & 0o777 == 0o644
        os.chmod(tmp_path / "g.npz", 0o640)
        hivox.save(hivox.BitGrid.empty((2, 2, 2)), tmp_path / "g.npz")
        assert (tmp_path / "g.npz").stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(old)
