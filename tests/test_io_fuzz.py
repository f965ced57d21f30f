"""Fuzzing the readers with hostile files: valid files mutated (bits flipped,
bytes set, inserted, deleted, truncated; header fields and numbers edited to
huge, negative and zero values; members and chunks dropped, duplicated and
swapped), each read in a child process under a 1 GiB address-space limit
and a timeout (:mod:`hostile_worker`).  Every outcome must be

- a ``ValueError`` (``FormatError`` included) or ``MemoryError`` whose
  message names the file, or
- a self-consistent grid (words of the right dtype and shape, no bit past
  nz, ``count()`` equal to the popcount, finite origin, positive pitch)
  equal to what the trusted reference decoder of :mod:`ref_decode` reads
  from the same bytes (NumPy, pynrrd, tifffile, trimesh, or a slow loop
  written from the specification),

never a crash (a signal), a hang, another exception type or a grid the
reference disagrees with.  One child serves every case of the module, so
thousands of cases cost about a second of start-up; a crash or a hang is
reported with the case and a fresh child serves the next one.

Scale
-----
The example counts are small for CI (the module runs in well under a
minute on two cores).  ``HIVOX_FUZZ_SCALE`` (an integer, default 1)
multiplies every example count for a long run, e.g.::

    HIVOX_FUZZ_SCALE=50 python -m pytest tests/test_io_fuzz.py -q

Hypothesis is derandomized by the test profile (``conftest.py``), so a run
is repeatable; inputs that once broke a reader are kept below as regression
cases.
"""

import importlib.util
import io
import os
import re
import struct
import tempfile
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox

from hostile_files import member, npy_bytes, zip_archive
from hostile_worker import Worker, judge

SCALE = max(1, int(os.environ.get("HIVOX_FUZZ_SCALE", "1")))

READERS = ["binvox", "vox", "ply", "npz", "npy"]
if importlib.util.find_spec("nrrd"):
    READERS.append("nrrd")
if importlib.util.find_spec("tifffile"):
    READERS.append("tif")


def examples(n):
    return settings(max_examples=n * SCALE)


def _valid_files():
    rng = np.random.default_rng(7)
    g = hivox.BitGrid.from_dense(rng.random((6, 6, 6)) < 0.4, origin=(1, 2, 3), pitch=0.5)
    small = hivox.BitGrid.from_dense(rng.random((3, 2, 37)) < 0.5, origin=(-1, 0, 2),
                                     pitch=(0.5, 0.25, 2.0))
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for ext in READERS:
            for label, grid in (("a", g), ("b", small if ext != "binvox" else g)):
                p = os.path.join(d, f"{label}.{ext}")
                options = {"compress": label == "a"} if ext == "npz" else {}
                if ext == "ply" and label == "b":
                    options = {"ascii": True}
                hivox.save(grid, p, **options)
                with open(p, "rb") as fh:
                    out.setdefault(ext, []).append(fh.read())
        # a grid past 256 voxels: models placed by a scene graph
        big = np.zeros((258, 2, 3), bool)
        big[[0, 1, 256, 257], [0, 1, 0, 1], [0, 2, 1, 2]] = True
        p = os.path.join(d, "c.vox")
        hivox.save(hivox.BitGrid.from_dense(big), p)
        with open(p, "rb") as fh:
            out["vox"].append(fh.read())
    return out


VALID = _valid_files()


@pytest.fixture(scope="module")
def worker():
    w = Worker(timeout=15.0)
    yield w
    w.close()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def _check(worker, folder, ext, data, name="case"):
    """Read ``data`` as a .ext file in the child; fail with the verdict and
    the input (hypothesis then shrinks it) unless the outcome is acceptable."""
    path = folder / f"{name}.{ext}"
    path.write_bytes(data)
    answer = worker.read(ext, path, reference=True)
    verdict = judge(answer, path, ext)
    assert verdict is None, f"{verdict}\ninput ({len(data)} bytes): {data[:400]!r}"
    return answer


# ------------------------------------------------------------------ mutations

#: values a hostile header field takes: zero, negative, huge, boundaries
INTS = [0, 1, -1, 2, 255, 256, 257, 65535, 2 ** 31 - 1, -2 ** 31, 2 ** 32 - 1, 2 ** 24, 10 ** 9]
NUMBERS = [b"0", b"-1", b"1", b"-0", b"256", b"257", b"65536", b"2147483648", b"99999999999999",
           b"1e308", b"-1e308", b"5e-324", b"nan", b"inf", b"-inf", b"0.0", b"1.5", b"9" * 400,
           b"x", b""]

byte_mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 20), st.integers(0, 7)),
    st.tuples(st.just("set"), st.integers(0, 1 << 20), st.integers(0, 255)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 20), st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 20), st.integers(1, 16)),
    st.tuples(st.just("truncate"), st.integers(0, 1 << 20), st.just(0)),
    # a binary header field (any offset, any width) set to a hostile value
    st.tuples(st.just("field"), st.integers(0, 1 << 20),
              st.tuples(st.sampled_from(["<i", "<I", "<h", "<H", "<q", ">i", ">I", ">H"]),
                        st.sampled_from(INTS))),
    # a number in a text header replaced
    st.tuples(st.just("number"), st.integers(0, 1 << 10), st.sampled_from(NUMBERS)),
)

_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|nan|inf)")


def _header_end(b):
    for mark in (b"\ndata\n", b"end_header\n", b"\n\n"):
        at = b.find(mark)
        if 0 <= at < 4096:
            return at + len(mark)
    return min(len(b), 512)


def _mutate(data, ops):
    b = bytearray(data)
    for kind, pos, arg in ops:
        if not b:
            break
        if kind == "number":
            head = bytes(b[:_header_end(bytes(b))])
            spans = [m.span() for m in _NUMBER.finditer(head)]
            if spans:
                s, e = spans[pos % len(spans)]
                b[s:e] = arg
            continue
        pos %= len(b)
        if kind == "flip":
            b[pos] ^= 1 << arg
        elif kind == "set":
            b[pos] = arg
        elif kind == "insert":
            b[pos:pos] = arg
        elif kind == "delete":
            del b[pos:pos + arg]
        elif kind == "field":
            fmt, value = arg
            try:
                raw = struct.pack(fmt, value)
            except struct.error:
                raw = struct.pack(fmt, value & ((1 << (8 * struct.calcsize(fmt) - 1)) - 1))
            b[pos:pos + len(raw)] = raw
        else:
            del b[pos:]
    return bytes(b)


@pytest.mark.parametrize("ext", READERS)
@examples(200)
@given(which=st.integers(0, 1), ops=st.lists(byte_mutation, min_size=1, max_size=4))
def test_mutated_files_give_an_error_or_the_reference_grid(worker, scratch, ext, which, ops):
    _check(worker, scratch, ext, _mutate(VALID[ext][which], ops))


@pytest.mark.parametrize("ext", READERS)
def test_unmutated_files_read_as_the_reference_reads_them(worker, scratch, ext):
    for data in VALID[ext]:
        assert _check(worker, scratch, ext, data)["outcome"] == "grid"


@pytest.mark.parametrize("ext", READERS)
def test_every_truncation_is_an_error_or_the_complete_grid(worker, scratch, ext):
    """No prefix of a valid file may read as a grid different from the whole
    file's (a partial grid)."""
    data = VALID[ext][0]
    whole = _check(worker, scratch, ext, data)
    step = max(1, len(data) // (97 * SCALE))
    for n in range(0, len(data), step):
        answer = _check(worker, scratch, ext, data[:n])
        if answer["outcome"] == "grid":
            assert answer["digest"] == whole["digest"] and answer["shape"] == whole["shape"], \
                f"a prefix of {n} bytes read as a different grid"


# ----------------------------------------------------- .npz: members and zip

def _npz_members(data):
    with np.load(io.BytesIO(data)) as z:
        return {k: npy_bytes(z[k]) for k in z.files}


MEMBERS = {i: _npz_members(d) for i, d in enumerate(VALID["npz"])}

member_edit = st.one_of(
    st.tuples(st.just("drop"), st.sampled_from(sorted(MEMBERS[0])), st.just(None)),
    st.tuples(st.just("twice"), st.sampled_from(sorted(MEMBERS[0])), st.just(None)),
    st.tuples(st.just("extra"), st.sampled_from(["junk.npy", "words", "shape.npy/x"]),
              st.binary(max_size=64)),
    # the member's .npy bytes (header dict numbers included) mutated
    st.tuples(st.just("bytes"), st.sampled_from(sorted(MEMBERS[0])),
              st.lists(byte_mutation, min_size=1, max_size=3)),
    # the member replaced by another array: hostile dtypes and shapes
    st.tuples(st.just("array"), st.sampled_from(sorted(MEMBERS[0])), st.sampled_from([
        np.array([4.0, 4, 4]), np.array([1 + 1j, 1, 1]), np.int64(-1), np.int64(0),
        np.int64(2 ** 62), np.array([0, 4, 4]), np.array([-4, 4, 4]), np.array([2 ** 40] * 3),
        np.array([np.nan, 0, 0]), np.array([np.inf, 1, 1]), np.array([0.0, 1, 1]),
        np.array([True, True, True]), np.zeros((6, 6, 2), np.uint32), np.zeros(2),
        np.zeros((6, 6, 1), np.int64), np.full((6, 6, 1), 1 << 30, np.uint32),
        np.zeros((6, 6, 1), ">u4"), np.asfortranarray(np.zeros((6, 6, 1), np.uint32))])),
    # the zip entry's declared size or CRC edited
    st.tuples(st.just("size"), st.sampled_from(sorted(MEMBERS[0])), st.sampled_from(INTS[:-2])),
    st.tuples(st.just("crc"), st.sampled_from(sorted(MEMBERS[0])), st.integers(0, 2 ** 32 - 1)),
)


def _npz_case(which, edits, stored):
    members = dict(MEMBERS[which])
    listed = [[k + ".npy", v, {}] for k, v in members.items()]
    for kind, key, arg in edits:
        entry = next((e for e in listed if e[0] == key + ".npy"), None)
        if kind == "extra":
            listed.append([key, arg, {}])
        elif entry is None:
            continue
        elif kind == "drop":
            listed.remove(entry)
        elif kind == "twice":
            listed.append(list(entry))
        elif kind == "bytes":
            entry[1] = _mutate(entry[1], arg)
        elif kind == "array":
            entry[1] = npy_bytes(arg)
        elif kind == "size":
            entry[2]["file_size"] = arg & 0xFFFFFFFF
        else:
            entry[2]["crc"] = arg
    ms = []
    for name, data, over in listed:
        method = 0 if stored else 8
        m = member(name, data, method=method)
        if "file_size" in over:
            m["file_size"] = over["file_size"]
        if "crc" in over:
            m["crc"] = over["crc"]
        ms.append(m)
    return zip_archive(ms)


@examples(400)
@given(which=st.integers(0, 1), edits=st.lists(member_edit, min_size=1, max_size=3),
       stored=st.booleans())
def test_npz_with_edited_members_gives_an_error_or_the_reference_grid(worker, scratch, which,
                                                                        edits, stored):
    _check(worker, scratch, "npz", _npz_case(which, edits, stored))


# ---------------------------------------------------------- .vox: chunks

def _vox_chunks(data):
    """(start, end) of MAIN's children, with their content-size offsets."""
    n, m = struct.unpack_from("<ii", data, 12)
    pos, end, out = 20, 20 + n + m, []
    while pos < end:
        cn, cm = struct.unpack_from("<ii", data, pos + 4)
        out.append((pos, pos + 12 + cn + cm))
        pos += 12 + cn + cm
    return out


VOX_CHUNKS = {i: _vox_chunks(d) for i, d in enumerate(VALID["vox"])}

chunk_edit = st.one_of(
    st.tuples(st.sampled_from(["drop", "twice", "first", "last"]), st.integers(0, 63)),
    # a chunk's content or children size, or an int inside its content
    st.tuples(st.just("field"), st.integers(0, 63), st.integers(0, 15), st.sampled_from(INTS)),
)


def _vox_case(which, edits):
    data = VALID["vox"][which]
    chunks = [bytearray(data[s:e]) for s, e in VOX_CHUNKS[which]]
    for edit in edits:
        kind, i = edit[0], edit[1] % len(chunks)
        if kind == "drop" and len(chunks) > 1:
            chunks.pop(i)
        elif kind == "twice":
            chunks.insert(i, bytearray(chunks[i]))
        elif kind == "first":
            chunks.insert(0, chunks.pop(i))
        elif kind == "last":
            chunks.append(chunks.pop(i))
        elif kind == "field":
            c = chunks[i]
            at = 4 + 4 * (edit[2] % max(1, (len(c) - 4) // 4))
            c[at:at + 4] = struct.pack("<i", max(-2 ** 31, min(2 ** 31 - 1, edit[3])))
    body = b"".join(chunks)
    return data[:8] + b"MAIN" + struct.pack("<ii", 0, len(body)) + body


@examples(400)
@given(which=st.integers(0, len(VALID["vox"]) - 1),
       edits=st.lists(chunk_edit, min_size=1, max_size=4))
def test_vox_with_edited_chunks_gives_an_error_or_the_reference_grid(worker, scratch, which,
                                                                      edits):
    _check(worker, scratch, "vox", _vox_case(which, edits))


# ----------------------------------------------------------- regressions

def _npy(a):
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def _npz_needing_zip_version(version):
    data = bytearray(VALID["npz"][0])
    at = data.find(b"PK\x01\x02") + 6                  # "version needed to extract"
    data[at:at + 2] = struct.pack("<H", version)
    return bytes(data)


# Regression cases: inputs that once broke a reader.
REGRESSIONS = [
    # (found by this fuzzer) ply: a 400-digit size in the placement comment overflowed
    # the float in check_shape's message (OverflowError)
    ("ply", b"ply\nformat ascii 1.0\ncomment hivox shape " + b"9" * 400 + b" 1 1\n"
            b"comment hivox origin 0 0 0\ncomment hivox pitch 1 1 1\nelement vertex 0\n"
            b"property float x\nproperty float y\nproperty float z\nend_header\n"),
    # (found by this fuzzer) ply: a vertical tab for the magic line's break
    # (str.splitlines took it for one)
    ("ply", b"ply\x0bformat ascii 1.0\ncomment hivox shape 1 1 1\ncomment hivox origin 0 0 0\n"
            b"comment hivox pitch 1 1 1\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n0.5 0.5 0.5\n"),
    # (found by this fuzzer) ply: a vertical tab between two numbers of an ascii body
    ("ply", b"ply\nformat ascii 1.0\ncomment hivox shape 1 1 1\ncomment hivox origin 0 0 0\n"
            b"comment hivox pitch 1 1 1\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n0.5\x0b0.5 0.5\n"),
    # binvox: the same through 'dim' (OverflowError)
    ("binvox", b"#binvox 1\ndim " + b" ".join([b"9" * 300] * 3) + b"\ndata\n\x00\x01"),
    # (found by this fuzzer) npz: an entry needing zip version 25.5 (NotImplementedError)
    ("npz", _npz_needing_zip_version(255)),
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
    # binvox: a scale that underflows to a voxel size of 0 over its dim
    ("binvox", b"#binvox 1\ndim 2 2 2\nscale 5e-324\ndata\n\x00\x08"),
    # ply: element count that is not a number
    ("ply", b"ply\nformat binary_little_endian 1.0\nelement vertex x\nend_header\n"),
    # ply: element count of thousands of digits
    ("ply", b"ply\nformat ascii 1.0\nelement vertex " + b"9" * 5000 + b"\nend_header\n"),
    # ply: comments claiming a grid the points fall outside of
    ("ply", b"ply\nformat ascii 1.0\ncomment hivox shape 1 1 1\ncomment hivox origin 0 0 0\n"
            b"comment hivox pitch 1 1 1\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n5 5 5\n"),
    # nrrd: a 'space origin' with 2 numbers for a 3D volume (found by the fuzzer:
    # the origin arithmetic raised a broadcasting ValueError)
    ("nrrd", b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n"
             b"space origin: (0,0)\n\n\x01"),
    # nrrd: a line skip no file is long enough for (pynrrd's loop never ended)
    ("nrrd", b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n"
             b"line skip: 1000000000000\n\n\x01"),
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
def test_regressions(worker, scratch, ext, data):
    if ext not in READERS:
        pytest.skip(f"no {ext} reader here (optional dependency missing)")
    assert _check(worker, scratch, ext, data)["outcome"] == "error"


def test_npz_header_claiming_a_huge_grid(tmp_path):
    buf = io.BytesIO()
    np.savez(buf, words=np.zeros((1, 1, 1), np.uint32), shape=np.array([10 ** 6] * 3),
             origin=np.zeros(3), pitch=np.ones(3), format_version=np.int64(1))
    (tmp_path / "huge.npz").write_bytes(buf.getvalue())
    from hivox.io.npz import load_npz
    with pytest.raises(MemoryError, match="huge.npz"):
        load_npz(tmp_path / "huge.npz")


def test_zip_builder_makes_what_numpy_reads():
    """The fuzzer's own .npz builder agrees with NumPy (else its cases test
    the builder, not the reader)."""
    members = MEMBERS[0]
    data = zip_archive([member(k + ".npy", v) for k, v in members.items()])
    with np.load(io.BytesIO(data)) as z:
        for k, v in members.items():
            assert npy_bytes(z[k]) == v
    assert zlib.crc32(data) != 0
