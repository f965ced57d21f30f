"""Fuzzing the readers: mutated valid files (bytes flipped, set, inserted,
deleted, truncated) must give either a well-formed grid or a FormatError /
MemoryError that names the file; never another exception, never a partial
grid.  Inputs that once broke a reader are kept below as regression cases."""

import importlib.util
import io
import os
import tempfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox
from hivox.grid import words_shape
from hivox.io import FormatError
from hivox.io.binvox import read_binvox
from hivox.io.dense import read_npy
from hivox.io.npz import load_npz
from hivox.io.ply import read_ply
from hivox.io.vox import read_vox

READERS = {"binvox": read_binvox, "vox": read_vox, "ply": read_ply, "npz": load_npz, "npy": read_npy}
if importlib.util.find_spec("nrrd"):
    from hivox.io.dense import read_nrrd
    READERS["nrrd"] = read_nrrd


def _valid_files():
    rng = np.random.default_rng(7)
    dense = rng.random((6, 6, 6)) < 0.4
    g = hivox.BitGrid.from_dense(dense, origin=(1, 2, 3), pitch=0.5)
    small = hivox.BitGrid.from_dense(rng.random((3, 2, 5)) < 0.5)
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for ext in READERS:
            for label, grid in (("a", g), ("b", small if ext != "binvox" else g)):
                p = os.path.join(d, f"{label}.{ext}")
                hivox.save(grid, p)
                with open(p, "rb") as fh:
                    out.setdefault(ext, []).append(fh.read())
    return out


VALID = _valid_files()


def _check_grid(g):
    assert isinstance(g, hivox.BitGrid)
    assert g.words.dtype == np.uint32 and tuple(g.words.shape) == words_shape(g.shape)
    nz = g.shape[2]
    if nz % 32:
        assert not np.any(g.words[:, :, -1] >> np.uint32(nz % 32))
    assert np.all(np.isfinite(g.origin)) and np.all(g.pitch > 0)


def _read(ext, data, tmp_path):
    path = tmp_path / f"fuzz.{ext}"
    path.write_bytes(data)
    try:
        g = READERS[ext](path)
    except FormatError as exc:
        assert str(path) in str(exc)
        return None
    except MemoryError as exc:
        assert str(path) in str(exc)
        return None
    _check_grid(g)
    return g


mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 20), st.integers(0, 7)),
    st.tuples(st.just("set"), st.integers(0, 1 << 20), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 20), st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 20), st.integers(1, 16)),
    st.tuples(st.just("truncate"), st.integers(0, 1 << 20), st.just(0)),
)


def _mutate(data, ops):
    b = bytearray(data)
    for kind, pos, arg in ops:
        if not b:
            break
        pos %= len(b)
        if kind == "flip":
            b[pos] ^= 1 << arg
        elif kind == "set":
            b[pos] = arg
        elif kind == "insert":
            b[pos:pos] = arg
        elif kind == "delete":
            del b[pos:pos + arg]
        else:
            del b[pos:]
    return bytes(b)


@pytest.mark.parametrize("ext", sorted(READERS))
@settings(max_examples=int(os.environ.get("HIVOX_FUZZ_EXAMPLES", "80")))
@given(which=st.integers(0, 1), ops=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_files_never_crash_the_reader(tmp_path_factory, ext, which, ops):
    tmp = tmp_path_factory.mktemp("fuzz")
    _read(ext, _mutate(VALID[ext][which], ops), tmp)


@pytest.mark.parametrize("ext", sorted(READERS))
def test_unmutated_files_read_back(tmp_path, ext):
    for data in VALID[ext]:
        assert _read(ext, data, tmp_path) is not None


@pytest.mark.parametrize("ext", sorted(READERS))
def test_every_truncation_is_an_error_or_a_complete_grid(tmp_path, ext):
    """No prefix of a valid file may read as a grid different from the whole
    file's (a partial grid)."""
    data = VALID[ext][0]
    whole = _read(ext, data, tmp_path)
    step = max(1, len(data) // 97)
    for n in range(0, len(data), step):
        g = _read(ext, data[:n], tmp_path)
        if g is not None:
            assert g == whole, f"prefix of {n} bytes read as a different grid"


def _npy(a):
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


# Regression cases: inputs that once raised something other than FormatError.
REGRESSIONS = [
    # vox: XYZI before any SIZE chunk indexed an empty list
    ("vox", b"VOX " + (150).to_bytes(4, "little") + b"MAIN" + (0).to_bytes(4, "little")
     + (16).to_bytes(4, "little") + b"XYZI" + (4).to_bytes(4, "little") + (0).to_bytes(4, "little")
     + (0).to_bytes(4, "little")),
    # vox: a chunk whose content size is negative
    ("vox", b"VOX " + (150).to_bytes(4, "little") + b"MAIN" + (0).to_bytes(4, "little")
     + (12).to_bytes(4, "little") + b"SIZE" + b"\xff\xff\xff\xff" + (0).to_bytes(4, "little")),
    # binvox: a dim with thousands of digits (int() refuses > 4300 digits)
    ("binvox", b"#binvox 1\ndim " + b"9" * 5000 + b" 1 1\ndata\n\x00\x01"),
    # binvox: dim 0
    ("binvox", b"#binvox 1\ndim 0 0 0\ndata\n"),
    # ply: element count that is not a number
    ("ply", b"ply\nformat binary_little_endian 1.0\nelement vertex x\nend_header\n"),
    # ply: comments claiming a grid the points fall outside of
    ("ply", b"ply\nformat ascii 1.0\ncomment hivox shape 1 1 1\ncomment hivox origin 0 0 0\n"
            b"comment hivox pitch 1 1 1\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n5 5 5\n"),
    # nrrd: a 'space origin' with 2 numbers for a 3D volume (found by the fuzzer:
    # the origin arithmetic raised a broadcasting ValueError)
    ("nrrd", b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n"
             b"space origin: (0,0)\n\n\x01"),
    # npz: a plain .npy saved under a .npz name
    ("npz", _npy(np.ones((1, 1, 1), bool))),
    # npy: a 2D array
    ("npy", _npy(np.ones((2, 2), bool))),
    # npy: an object array (would need pickle)
    ("npy", _npy(np.array([[[None]]], dtype=object))),
    # npy: a header claiming far more than memory
    ("npy", _npy(np.ones((1, 1, 1), bool)).replace(b"(1, 1, 1)", b"(9999999, 99999, 9)")),
]


@pytest.mark.parametrize("ext, data", REGRESSIONS)
def test_regressions(tmp_path, ext, data):
    if ext not in READERS:
        pytest.skip(f"no {ext} reader here (optional dependency missing)")
    assert _read(ext, data, tmp_path) is None


def test_npz_header_claiming_a_huge_grid(tmp_path):
    buf = io.BytesIO()
    np.savez(buf, words=np.zeros((1, 1, 1), np.uint32), shape=np.array([10 ** 6] * 3),
             origin=np.zeros(3), pitch=np.ones(3), format_version=np.int64(1))
    (tmp_path / "huge.npz").write_bytes(buf.getvalue())
    with pytest.raises(MemoryError, match="huge.npz"):
        load_npz(tmp_path / "huge.npz")
