"""Hostile files, one attack per test: every reader checks a declared size
against the bytes present and against memory before it allocates, and
refuses a bad file with an error naming the file and the field.

Files that could exhaust memory are read in a child process under a 1 GiB
address-space limit (:mod:`hostile_worker`): a reader that allocates or
inflates what a header claims fails there with a ``MemoryError`` (or dies)
instead of taking the machine down, so these tests fail on such a reader
rather than hang."""

import gzip
import os
import struct
import zlib

import numpy as np
import pytest

import hivox
from hivox.io import FormatError

from hostile_files import (deflate_bomb, glb_triangle, member, npy_bytes, npy_header,
                           npz_file, npz_members, zip_archive)
from hostile_worker import Worker, judge


@pytest.fixture(scope="module")
def worker():
    w = Worker(timeout=60.0)
    yield w
    w.close()


def _read(worker, tmp_path, name, data, reader, **options):
    path = tmp_path / name
    path.write_bytes(data)
    answer = worker.read(reader, path, **options)
    verdict = judge(answer, path, reader)
    assert verdict is None, verdict
    return answer


def _refused(worker, tmp_path, name, data, reader, *words, **options):
    """Read ``data`` as ``name``: it must be refused with an error naming the
    file and containing each of ``words``."""
    answer = _read(worker, tmp_path, name, data, reader, **options)
    assert answer["outcome"] == "error", f"{name} was read as {answer}"
    for w in words:
        assert w in answer["message"], answer["message"]
    return answer


WORDS = np.zeros((4, 4, 1), np.uint32)
GOOD = npz_members(WORDS, (4, 4, 4))


def _npz_with(key, data=None, **member_options):
    ms = [member(k + ".npy", v) for k, v in GOOD.items() if k != key]
    return zip_archive(ms + [member(key + ".npy", data, **member_options)])


# ----------------------------------------------------------------------- .npz

def test_npz_small_member_bomb_is_refused_before_inflating(worker, tmp_path):
    """4 MB of file, a 'shape' member declaring (2**29,) int64 = 4 GiB of
    deflated zeros: refused from the zip directory's declared size."""
    header = npy_header((2 ** 29,), "<i8")
    bomb = deflate_bomb(header, 2 ** 29 * 8)
    assert len(bomb) < 5 << 20
    data = _npz_with("shape", compressed=bomb, file_size=len(header) + 2 ** 32, crc=0)
    _refused(worker, tmp_path, "bomb.npz", data, "npz", "'shape.npy'", "declares")


def test_npz_small_member_header_is_checked_before_its_body(worker, tmp_path):
    """The zip entry declares a small size, but the .npy header claims 2**29
    values (a reader trusting the header allocates 4 GiB)."""
    header = npy_header((2 ** 29,), "<i8")
    data = _npz_with("shape", compressed=deflate_bomb(header, 1 << 20),
                     file_size=len(header) + 24, crc=zlib.crc32(header + bytes(24)))
    _refused(worker, tmp_path, "claims.npz", data, "npz", "'shape'", "at most 3")


def test_npz_npy_header_length_field_is_bounded(worker, tmp_path):
    """A 'words' member (which may be as large as memory) whose .npy 2.0
    header length field says 2 GiB: NumPy's header reader reads the whole
    declared length before it checks it; this reader reads none of it."""
    header = b"\x93NUMPY\x02\x00" + struct.pack("<I", 2 ** 31)
    data = _npz_with("words", compressed=deflate_bomb(header, 2 ** 31),
                     file_size=len(header) + 2 ** 31, crc=0)
    _refused(worker, tmp_path, "header.npz", data, "npz", "header of 2147483648 bytes")


def test_npz_member_compressed_another_way_is_refused_before_its_decoder_allocates(
        worker, tmp_path):
    """An LZMA member whose properties ask for a 4 GiB dictionary: zipfile's
    decoder would allocate it on opening the member."""
    props = struct.pack("<BBH", 9, 4, 5) + bytes([0x5D]) + struct.pack("<I", 0xFFFFFFFF)
    data = _npz_with("shape", compressed=props + bytes(64), method=14, file_size=152, crc=0)
    _refused(worker, tmp_path, "lzma.npz", data, "npz", "compression method 14")


def test_npz_member_declaring_more_than_its_compressed_bytes_hold_is_refused(worker, tmp_path):
    data = _npz_with("words", GOOD["words"], file_size=2 ** 40)
    _refused(worker, tmp_path, "lies.npz", data, "npz", "'words.npy'", "declares")


def test_npz_member_stream_longer_than_declared_is_never_inflated(worker, tmp_path):
    """A 'shape' member whose deflate stream goes on for 4 GiB past the bytes
    its entry declares: the reader reads exactly what is declared."""
    body = GOOD["shape"]
    data = _npz_with("shape", compressed=deflate_bomb(body, 2 ** 32), file_size=len(body),
                     crc=zlib.crc32(body))
    answer = _read(worker, tmp_path, "longer.npz", data, "npz")
    assert answer["outcome"] == "grid" and answer["shape"] == [4, 4, 4]


def test_npz_unknown_members_are_ignored_without_inflating(worker, tmp_path):
    junk = member("junk.npy", compressed=deflate_bomb(npy_header((2 ** 29,)), 2 ** 32),
                  file_size=2 ** 32 + 128, crc=0)
    data = zip_archive([member(k + ".npy", v) for k, v in GOOD.items()] + [junk])
    answer = _read(worker, tmp_path, "extra.npz", data, "npz")
    assert answer["outcome"] == "grid" and answer["shape"] == [4, 4, 4]


def test_npz_with_thousands_of_entries_is_refused_before_the_directory_is_parsed(
        worker, tmp_path):
    ms = [member(k + ".npy", v) for k, v in GOOD.items()]
    data = zip_archive(ms + [member(f"x{i}", b"") for i in range(2000)])
    _refused(worker, tmp_path, "many.npz", data, "npz", "2005 zip entries")


def test_npz_member_present_twice_is_refused(worker, tmp_path):
    ms = [member(k + ".npy", v) for k, v in GOOD.items()]
    data = zip_archive(ms + [member("shape.npy", npy_bytes(np.array([8, 8, 8])))])
    _refused(worker, tmp_path, "twice.npz", data, "npz", "'shape.npy'", "2 times")


BAD_NPZ = {
    "float_shape": ({"shape": npy_bytes(np.array([4.0, 4.0, 4.0]))}, "'shape' must hold integers"),
    "complex_pitch": ({"pitch": npy_bytes(np.array([1 + 1j, 1, 1]))}, "'pitch' must hold real"),
    "negative_version": ({"format_version": npy_bytes(np.int64(-3))}, "'format_version'"),
    "zero_version": ({"format_version": npy_bytes(np.int64(0))}, "'format_version'"),
    "absurd_version": ({"format_version": npy_bytes(np.int64(2 ** 62))}, "newer"),
    "float_version": ({"format_version": npy_bytes(np.float64(1.0))}, "'format_version'"),
    "nan_origin": ({"origin": npy_bytes(np.array([np.nan, 0, 0]))}, "'origin'"),
    "inf_origin": ({"origin": npy_bytes(np.array([0, -np.inf, 0]))}, "'origin'"),
    "nan_pitch": ({"pitch": npy_bytes(np.array([1, np.nan, 1]))}, "'pitch'"),
    "inf_pitch": ({"pitch": npy_bytes(np.array([np.inf, 1, 1]))}, "'pitch'"),
    "zero_pitch": ({"pitch": npy_bytes(np.array([0.0, 1, 1]))}, "'pitch'"),
    "negative_pitch": ({"pitch": npy_bytes(np.array([1, 1, -0.5]))}, "'pitch'"),
    "two_numbers_origin": ({"origin": npy_bytes(np.zeros(2))}, "'origin'"),
    "zero_shape": ({"shape": npy_bytes(np.array([4, 0, 4])),
                    "words": npy_bytes(np.zeros((4, 0, 1), np.uint32))}, "'shape'"),
    "negative_shape": ({"shape": npy_bytes(np.array([4, -4, 4]))}, "'shape'"),
    "absurd_shape": ({"shape": npy_bytes(np.array([2 ** 40, 2 ** 40, 2 ** 40]))}, "grid"),
    "shape_of_four": ({"shape": npy_bytes(np.array([4, 4, 4, 4]))}, "'shape'"),
    "bool_shape": ({"shape": npy_bytes(np.array([True, True, True]))}, "'shape'"),
    "words_too_long": ({"words": npy_bytes(np.zeros((4, 4, 2), np.uint32))}, "'words'"),
    "words_int64": ({"words": npy_bytes(np.zeros((4, 4, 1), np.int64))}, "'words'"),
    "bits_past_nz": ({"words": npy_bytes(np.full((4, 4, 1), 1 << 20, np.uint32))}, "past nz=4"),
    "missing_pitch": ({"pitch": None}, "missing pitch"),
}


@pytest.mark.parametrize("case", sorted(BAD_NPZ))
def test_npz_bad_member_is_refused_naming_the_member(worker, tmp_path, case):
    replace, words = BAD_NPZ[case]
    data = npz_file(npz_members(WORDS, (4, 4, 4), replace=replace))
    _refused(worker, tmp_path, f"{case}.npz", data, "npz", words)


def test_npz_words_in_either_byte_order_load(tmp_path, rng):
    dense = rng.random((3, 4, 37)) < 0.5
    g = hivox.BitGrid.from_dense(dense, origin=(1, 2, 3), pitch=0.5)
    big = np.asarray(g.words).astype(">u4")
    members = npz_members(g.words, g.shape, g.origin, g.pitch,
                          replace={"words": npy_header(big.shape, ">u4") + big.tobytes()})
    (tmp_path / "be.npz").write_bytes(npz_file(members))
    assert hivox.load(tmp_path / "be.npz") == g
    fortran = np.asfortranarray(g.words)
    members = npz_members(g.words, g.shape, g.origin, g.pitch,
                          replace={"words": npy_bytes(fortran)})
    (tmp_path / "f.npz").write_bytes(npz_file(members))
    assert hivox.load(tmp_path / "f.npz") == g
