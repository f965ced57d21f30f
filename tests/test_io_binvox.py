"""binvox: the specification's axis order and placement, round trips, and
every malformed-file error."""

import numpy as np
import pytest

import hivox
from hivox.io import FormatError
from hivox.io.binvox import read_binvox, write_binvox

from ref_io import binvox_bytes


def _grid(dense, origin=(0.0, 0.0, 0.0), pitch=1.0):
    return hivox.BitGrid.from_dense(dense, origin=origin, pitch=pitch)


@pytest.mark.parametrize("d", [1, 2, 5, 31, 32, 33, 70])
def test_round_trip_matches_the_reference_writer_byte_for_byte(tmp_path, rng, d):
    dense = rng.random((d, d, d)) < 0.35
    g = _grid(dense, origin=(-1.5, 2.0, 0.25), pitch=0.125)
    path = tmp_path / "g.binvox"
    write_binvox(g, path)
    assert path.read_bytes() == binvox_bytes(dense, (-1.5, 2.0, 0.25), 0.125 * d)
    back = read_binvox(path)
    np.testing.assert_array_equal(back.to_dense(), dense)
    np.testing.assert_allclose(back.origin, g.origin, rtol=0, atol=0)
    np.testing.assert_allclose(back.pitch, g.pitch, rtol=1e-15)


@pytest.mark.parametrize("fill", [False, True])
def test_empty_and_full_grids_use_maximal_runs(tmp_path, fill):
    d = 40                                    # 64000 voxels: 250 full runs + one of 250
    dense = np.full((d, d, d), fill)
    path = tmp_path / "g.binvox"
    write_binvox(_grid(dense), path)
    body = path.read_bytes().split(b"data\n", 1)[1]
    pairs = np.frombuffer(body, np.uint8).reshape(-1, 2)
    assert np.all(pairs[:, 0] == fill) and pairs[:, 1].sum() == d ** 3
    assert np.all(pairs[:-1, 1] == 255)
    np.testing.assert_array_equal(read_binvox(path).to_dense(), dense)


def test_axis_order_y_fastest_then_z_then_x(tmp_path):
    """One voxel at (x, y, z) = (1, 2, 3) of a 4^3 grid is stream number
    x*16 + z*4 + y = 31: a hand-made file must read back exactly there."""
    d = 4
    stream = np.zeros(d ** 3, np.uint8)
    stream[1 * 16 + 3 * 4 + 2] = 1
    runs = [(0, 30), (1, 1), (0, 64 - 31)]
    body = bytes(b for v, n in runs for b in (v, n))
    path = tmp_path / "one.binvox"
    path.write_bytes(b"#binvox 1\ndim 4 4 4\ntranslate 0 0 0\nscale 1\ndata\n" + body)
    g = read_binvox(path)
    np.testing.assert_array_equal(g.indices(), [[1, 2, 3]])
    # and writing it gives the same runs back
    write_binvox(g, tmp_path / "again.binvox")
    assert (tmp_path / "again.binvox").read_bytes().endswith(body)


def test_asymmetric_grid_round_trips_and_matches_the_reference(tmp_path, rng):
    d = 6
    dense = np.zeros((d, d, d), bool)
    dense[0, :, 0] = True          # a line along y
    dense[5, 1, :3] = True         # a short line along z
    dense[:4, 5, 5] = True         # a line along x
    path = tmp_path / "a.binvox"
    write_binvox(_grid(dense), path)
    assert path.read_bytes() == binvox_bytes(dense, (0.0, 0.0, 0.0), float(d))
    np.testing.assert_array_equal(read_binvox(path).to_dense(), dense)


def test_placement_is_the_specifications_not_trimeshs(tmp_path):
    """Spec: centre of voxel i is ((i + 0.5) / d) * scale + translate.
    trimesh's loader uses a pitch of scale / (d - 1) with voxel 0's centre at
    translate; this test pins both so the difference stays documented."""
    d, scale, t = 8, 2.0, np.array([1.0, -3.0, 0.5])
    dense = np.zeros((d, d, d), bool)
    dense[0, 0, 0] = dense[7, 3, 5] = True
    path = tmp_path / "p.binvox"
    path.write_bytes(binvox_bytes(dense, t, scale))
    g = read_binvox(path)
    spec_centres = ((np.array([[0, 0, 0], [7, 3, 5]]) + 0.5) / d) * scale + t
    np.testing.assert_allclose(g.points(), spec_centres, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.bounds, [t, t + scale], atol=1e-12)
    trimesh = pytest.importorskip("trimesh")
    vg = trimesh.load(str(path))
    np.testing.assert_array_equal(np.asarray(vg.matrix), dense)     # same axis order
    np.testing.assert_allclose(vg.points, [[0, 0, 0], [7, 3, 5]] * np.array(scale / (d - 1)) + t)
    assert not np.allclose(vg.points, spec_centres)


def test_version_2_values_become_set_voxels(tmp_path):
    body = bytes([0, 10, 7, 3, 255, 1, 0, 50])      # 10 + 3 + 1 + 50 = 64 = 4^3
    path = tmp_path / "v2.binvox"
    path.write_bytes(b"#binvox 2\ndim 4 4 4\ndata\n" + body)
    g = read_binvox(path)
    assert g.count() == 4
    np.testing.assert_array_equal(g.origin, 0.0)
    np.testing.assert_array_equal(g.pitch, 0.25)    # scale defaults to 1


def test_save_load_dispatch_and_header_with_crlf(tmp_path, rng):
    dense = rng.random((9, 9, 9)) < 0.5
    hivox.save(_grid(dense), tmp_path / "g.binvox")
    np.testing.assert_array_equal(hivox.load(tmp_path / "g.binvox").to_dense(), dense)
    raw = binvox_bytes(dense).replace(b"\n", b"\r\n", 4)
    (tmp_path / "crlf.binvox").write_bytes(raw)
    np.testing.assert_array_equal(read_binvox(tmp_path / "crlf.binvox").to_dense(), dense)


# ------------------------------------------------------------------ writing errors

def test_write_refuses_non_cubic_shape_and_pitch(tmp_path):
    with pytest.raises(ValueError, match="cubic grids"):
        write_binvox(_grid(np.ones((4, 4, 5), bool)), tmp_path / "x.binvox")
    with pytest.raises(ValueError, match="cubic voxels"):
        write_binvox(_grid(np.ones((4, 4, 4), bool), pitch=(1, 1, 2)), tmp_path / "x.binvox")
    assert not (tmp_path / "x.binvox").exists()
    assert list(tmp_path.iterdir()) == []          # no temporary file left behind


# ------------------------------------------------------------------ reading errors

HEADER = b"#binvox 1\ndim 2 2 2\ndata\n"


@pytest.mark.parametrize("data, message", [
    (b"PK\x03\x04 not binvox", "not a binvox file"),
    (b"", "not a binvox file"),
    (b"#binvox 3\ndim 2 2 2\ndata\n\x00\x08", "unsupported binvox version"),
    (b"#binvox 1\ndim 2 2 2\n", "no 'data' line"),
    (b"#binvox 1\ntranslate 0 0 0\ndata\n\x00\x08", "no 'dim' line"),
    (b"#binvox 1\ndim 2 2\ndata\n\x00\x08", "three positive integers"),
    (b"#binvox 1\ndim 2 x 2\ndata\n\x00\x08", "three integers"),
    (b"#binvox 1\ndim 2 2 3\ndata\n\x00\x0c", "not cubic"),
    (b"#binvox 1\ndim 2 2 2\nscale -1\ndata\n\x00\x08", "positive number"),
    (b"#binvox 1\ndim 2 2 2\ntranslate 0 nan 0\ndata\n\x00\x08", "finite"),
    (HEADER + b"\x00\x04\x01", "odd number of bytes"),
    (HEADER + b"\x00\x04", "truncated: its runs cover 4 of the 8"),
    (HEADER + b"\x00\x04\x01\x05", "overrun"),
    (HEADER + b"\x00\x00\x00\x08", "count 0"),
    (HEADER + b"\x02\x08", "value 2"),
    (b"#binvox 1\n" + b"comment\n" * 40 + b"dim 2 2 2\ndata\n\x00\x08", "first 32 lines"),
    (b"#binvox 1\ndim \xff\xfe 2 2\ndata\n\x00\x08", "not ASCII"),
])
def test_malformed_files_raise_a_clear_error_naming_the_file(tmp_path, data, message):
    path = tmp_path / "bad.binvox"
    path.write_bytes(data)
    with pytest.raises(FormatError, match=message) as info:
        read_binvox(path)
    assert str(path) in str(info.value)
    with pytest.raises(FormatError):
        hivox.load(path)


def test_header_claiming_more_than_memory_fails_before_allocating(tmp_path):
    path = tmp_path / "huge.binvox"
    path.write_bytes(b"#binvox 1\ndim 1000000 1000000 1000000\ndata\n\x00\xff")
    with pytest.raises(MemoryError, match="huge.binvox"):
        read_binvox(path)


def test_missing_file():
    with pytest.raises(FileNotFoundError):
        hivox.load("/nonexistent/x.binvox")
