"""Hostile files, one attack per test: every reader checks a declared size
against the bytes present and against memory before it allocates, and
refuses a bad file with an error naming the file and the field.

Files that could exhaust memory are read in a child process under a 1 GiB
address-space limit (:mod:`hostile_worker`): a reader that allocates or
inflates what a header claims fails there with a ``MemoryError`` (or dies)
instead of taking the machine down, so these tests fail on such a reader
rather than hang."""

import bz2
import importlib.util
import os
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hivox
from hivox.io import FormatError

from hostile_files import (deflate, deflate_bomb, glb_triangle, gzip_stream, member, npy_bytes,
                           npy_header, npz_file, npz_members, nrrd_file, tiff_file, vox_file,
                           vox_instances, zip_archive)
from hostile_worker import Worker, judge


@pytest.fixture(scope="module")
def worker():
    w = Worker(timeout=60.0)
    yield w
    w.close()


#: a refused file may not make the reader hold more than this at once
MAX_PEAK = 64 << 20


def _read(worker, tmp_path, name, data, reader, **options):
    path = tmp_path / name
    path.write_bytes(data)
    answer = worker.read(reader, path, trace=True, **options)
    verdict = judge(answer, path, reader)
    assert verdict is None, verdict
    return answer


def _refused(worker, tmp_path, name, data, reader, *words, **options):
    """Read ``data`` as ``name``: it must be refused from what it declares,
    with an error naming the file and containing each of ``words``, without
    running out of memory on the way (no MemoryError inside, and at most
    :data:`MAX_PEAK` held at once)."""
    answer = _read(worker, tmp_path, name, data, reader, **options)
    assert answer["outcome"] == "error", f"{name} was read as {answer}"
    assert "MemoryError" not in answer["message"], answer["message"]
    assert answer["peak"] <= MAX_PEAK, f"{name}: {answer['peak']} bytes held before refusing"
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


# ---------------------------------------------------------------------- .nrrd

NRRD = {"type": "uint8", "dimension": 3, "sizes": "2 2 2", "encoding": "raw"}
VOXELS = bytes([1, 0, 0, 1, 0, 1, 1, 0])


def _nrrd(**fields):
    return {**NRRD, **{k.replace("_", " "): v for k, v in fields.items()}}


needs_nrrd = pytest.mark.skipif(importlib.util.find_spec("nrrd") is None,
                                reason="pynrrd not installed")


@needs_nrrd
def test_nrrd_gzip_bomb_is_inflated_no_further_than_its_sizes(worker, tmp_path):
    """sizes 2 2 2, and 4 GiB of gzip'd zeros: at most 8 bytes (+1) inflated."""
    data = nrrd_file(_nrrd(encoding="gzip"), gzip_stream(deflate_bomb(VOXELS, 2 ** 32)))
    _refused(worker, tmp_path, "bomb.nrrd", data, "nrrd", "more than the 8 bytes")


@needs_nrrd
def test_nrrd_bzip2_bomb_is_inflated_no_further_than_its_sizes(worker, tmp_path):
    data = nrrd_file(_nrrd(encoding="bzip2"), bz2.compress(bytes(1 << 24)))
    _refused(worker, tmp_path, "bomb.nrrd", data, "nrrd", "more than the 8 bytes")


@needs_nrrd
def test_nrrd_sizes_past_memory_are_refused_before_inflating(worker, tmp_path):
    """The words (1 GiB) would fit; the dense doubles pynrrd builds (32 GiB)
    do not, and the 4 MB gzip body could not hold them anyway."""
    data = nrrd_file(_nrrd(encoding="gzip", sizes="2048 2048 1024", type="double",
                           endian="little"), gzip_stream(deflate_bomb(b"", 2 ** 32)))
    answer = _refused(worker, tmp_path, "big.nrrd", data, "nrrd", "(2048, 2048, 1024)")
    assert answer["type"] in ("MemoryError", "FormatError")


@needs_nrrd
def test_nrrd_detached_data_file_is_not_opened(worker, tmp_path):
    """'data file: /dev/zero' would make the reader read forever."""
    data = nrrd_file(_nrrd(data_file="/dev/zero"), b"")
    _refused(worker, tmp_path, "detached.nrrd", data, "nrrd", "'data file'")


@needs_nrrd
def test_nrrd_line_skip_past_the_end_is_refused(worker, tmp_path):
    """'line skip: 10**12' on a short file: one readline per skipped line
    (pynrrd's loop) never ends."""
    data = nrrd_file(_nrrd(line_skip=10 ** 12), VOXELS)
    _refused(worker, tmp_path, "skip.nrrd", data, "nrrd", "'line skip'")


@needs_nrrd
@pytest.mark.parametrize("body, words", [(VOXELS[:7], "truncated"), (VOXELS + b"\0", "more than")])
def test_nrrd_raw_body_must_match_its_sizes(worker, tmp_path, body, words):
    _refused(worker, tmp_path, "raw.nrrd", nrrd_file(_nrrd(), body), "nrrd", words)


@needs_nrrd
def test_nrrd_ascii_sizes_past_the_bytes_present_are_refused(worker, tmp_path):
    data = nrrd_file(_nrrd(encoding="ascii", sizes="1000 1000 1000"), b"1 0 0 1\n0 1 1 0\n")
    _refused(worker, tmp_path, "ascii.nrrd", data, "nrrd", "truncated")


@needs_nrrd
@pytest.mark.parametrize("fields, body", [
    ({}, VOXELS), ({"encoding": "gzip"}, gzip_stream(deflate(VOXELS), VOXELS)),
    ({"encoding": "bzip2"}, bz2.compress(VOXELS)), ({"encoding": "ascii"}, b"1 0 0 1\n0 1\n1 0\n"),
    ({"byte skip": -1}, b"junk" + VOXELS), ({"byte skip": 3, "line skip": 1}, b"x\nabc" + VOXELS),
    ({"type": "short", "endian": "big"}, np.array(list(VOXELS), ">i2").tobytes()),
])
def test_nrrd_encodings_read_as_pynrrd_reads_them(worker, tmp_path, fields, body):
    answer = _read(worker, tmp_path, "ok.nrrd", nrrd_file({**NRRD, **fields}, body), "nrrd",
                   reference=True)
    assert answer["outcome"] == "grid" and answer["count"] == 4
    assert answer["reference"]["outcome"] == "grid"


# ----------------------------------------------------------------- .npy, .tif

def test_npy_header_length_field_is_bounded(worker, tmp_path):
    data = b"\x93NUMPY\x02\x00" + struct.pack("<I", 2 ** 31) + bytes(100)
    _refused(worker, tmp_path, "h.npy", data, "npy", "header of 2147483648 bytes")


def test_npy_shape_past_the_bytes_present_is_refused(worker, tmp_path):
    data = npy_header((4096, 4096, 4096), "|b1") + bytes(100)
    _refused(worker, tmp_path, "big.npy", data, "npy", "truncated")


needs_tifffile = pytest.mark.skipif(importlib.util.find_spec("tifffile") is None,
                                    reason="tifffile not installed")


@needs_tifffile
def test_tif_header_claiming_more_than_the_file_holds_is_refused_before_allocating(
        worker, tmp_path):
    """65535 x 65535 pixels from a 138-byte file: tifffile would allocate
    the 4 GiB page before reading its 16-byte strip."""
    _refused(worker, tmp_path, "big.tif", tiff_file(65535, 65535), "tif", "(65535, 65535)")


@needs_tifffile
def test_tif_compressed_page_claiming_more_than_its_ratio_is_refused(worker, tmp_path):
    strip = zlib.compress(bytes(1 << 24), 9)
    _refused(worker, tmp_path, "bomb.tif", tiff_file(65535, 32768, compression=8, strip=strip),
             "tif", "compressed bytes")


@needs_tifffile
def test_tif_hand_made_page_reads(worker, tmp_path):
    answer = _read(worker, tmp_path, "ok.tif", tiff_file(4, 4, strip=bytes([0, 255] * 8)), "tif",
                   reference=True)
    assert answer["outcome"] == "grid" and answer["shape"] == [4, 4, 1] and answer["count"] == 8


# -------------------------------------------------------------------- binvox

def _binvox(dim="4 4 4", scale="1.0", body=bytes([0, 64]), extra=""):
    return (f"#binvox 1\ndim {dim}\ntranslate 0 0 0\nscale {scale}\n{extra}data\n".encode("ascii")
            + body)


def test_binvox_scale_too_small_for_its_dim_is_refused_naming_the_file(worker, tmp_path):
    """scale 5e-324 over dim 4 is a voxel size of 0."""
    _refused(worker, tmp_path, "tiny.binvox", _binvox(scale="5e-324"), "binvox", "'scale'")


def test_binvox_second_dim_line_is_refused(worker, tmp_path):
    data = _binvox(extra="dim 8 8 8\n", body=bytes([0, 255, 0, 255]) + bytes([0, 2]))
    _refused(worker, tmp_path, "two.binvox", data, "binvox", "two 'dim' lines")


@pytest.mark.parametrize("body, words", [(bytes([0, 255, 1, 255]), "overrun"),
                                         (bytes([0, 63]), "truncated"),
                                         (bytes([0, 0, 0, 64]), "count 0"),
                                         (bytes([2, 64]), "value 2")])
def test_binvox_runs_must_cover_exactly_the_declared_voxels(worker, tmp_path, body, words):
    _refused(worker, tmp_path, "runs.binvox", _binvox(body=body), "binvox", words)


def test_binvox_dim_past_memory_is_refused_before_allocating(worker, tmp_path):
    data = _binvox(dim="100000 100000 100000", body=bytes([0, 255]) * 16)
    answer = _refused(worker, tmp_path, "big.binvox", data, "binvox", "100000^3")
    assert answer["type"] == "MemoryError"


# ----------------------------------------------------------------------- .vox

FULL_64 = np.argwhere(np.ones((64, 64, 64), bool)).astype(np.uint8)


def test_vox_model_instanced_over_itself_is_refused_before_writing(worker, tmp_path):
    """One full 64^3 model placed 4096 times at the same spot by 280 KB of
    scene graph: 10^9 voxel writes (24 GiB of indices) into a 64^3 grid."""
    data = vox_file([((64, 64, 64), FULL_64)], vox_instances(0, 4096))
    _refused(worker, tmp_path, "instances.vox", data, "vox", "placed models")


def test_vox_model_instanced_a_few_times_side_by_side_reads(worker, tmp_path):
    one = np.array([[0, 0, 0], [1, 1, 1]], np.uint8)
    data = vox_file([((2, 2, 2), one)], vox_instances(0, 3))
    answer = _read(worker, tmp_path, "three.vox", data, "vox", reference=True)
    assert answer["outcome"] == "grid" and answer["count"] == 2


@pytest.mark.parametrize("patch, words", [
    ((24, struct.pack("<i", 10 ** 9)), "more than its parent holds"),     # SIZE content size
    ((32, struct.pack("<iii", 0, 4, 4)), "sizes are 1..256"),              # SIZE values
    ((56, struct.pack("<i", 10 ** 8)), "claims 100000000 voxels"),         # XYZI count
])
def test_vox_header_fields_past_the_bytes_present_are_refused(worker, tmp_path, patch, words):
    data = bytearray(vox_file([((4, 4, 4), np.array([[1, 2, 3]], np.uint8))]))
    at, value = patch
    data[at:at + len(value)] = value
    _refused(worker, tmp_path, "patched.vox", bytes(data), "vox", words)


# ----------------------------------------------------------------------- .ply

PLY_HEAD = ("ply\nformat {fmt} 1.0\ncomment hivox shape 4 4 4\ncomment hivox origin 0 0 0\n"
            "comment hivox pitch 1 1 1\nelement vertex {count}\n{props}{more}end_header\n")
XYZ = "property float x\nproperty float y\nproperty float z\n"


def _ply(count="1", body=b"0.5 0.5 0.5\n", fmt="ascii", props=XYZ, more=""):
    return PLY_HEAD.format(fmt=fmt, count=count, props=props, more=more).encode("ascii") + body


def test_ply_element_count_of_thousands_of_digits_is_refused_naming_the_file(worker, tmp_path):
    _refused(worker, tmp_path, "digits.ply", _ply(count="9" * 5000), "ply", "element")


def test_ply_vertex_property_named_twice_is_refused(worker, tmp_path):
    _refused(worker, tmp_path, "twice.ply", _ply(props=XYZ + "property float x\n"), "ply",
             "two properties named 'x'")


@pytest.mark.parametrize("fmt, body", [("ascii", b"0.5 0.5 0.5\n"),
                                       ("binary_little_endian", bytes(12))])
def test_ply_vertex_count_past_the_bytes_present_is_refused(worker, tmp_path, fmt, body):
    _refused(worker, tmp_path, "count.ply", _ply(count=str(10 ** 15), fmt=fmt, body=body), "ply",
             "truncated")


def test_ply_later_elements_with_list_properties_are_skipped(worker, tmp_path):
    more = "element face 1\nproperty list uchar int vertex_indices\n"
    data = _ply(count="2", body=b"0.5 0.5 0.5\n1.5 2.5 3.5\n3 0 1 1\n", more=more)
    answer = _read(worker, tmp_path, "mesh.ply", data, "ply")
    assert answer["outcome"] == "grid" and answer["count"] == 2


# --------------------------------------------------------------------- meshes

EMPTY_MESHES = {"empty.obj": b"", "comments.obj": b"# nothing\n# here\n",
                "vertices.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\n",
                "empty.stl": b"solid empty\nendsolid empty\n"}


@pytest.mark.skipif(importlib.util.find_spec("trimesh") is None, reason="trimesh not installed")
@pytest.mark.parametrize("name", sorted(EMPTY_MESHES))
def test_mesh_file_without_triangles_is_an_error_naming_the_file(tmp_path, name):
    from hivox.io import FormatError
    from hivox.io.mesh import load_mesh_file
    path = tmp_path / name
    path.write_bytes(EMPTY_MESHES[name])
    with pytest.raises(FormatError, match="holds no triangles") as info:
        load_mesh_file(path)
    assert str(path) in str(info.value)
    with pytest.raises(FormatError, match="holds no triangles"):
        hivox.voxelize(str(path), resolution=8)


@pytest.mark.skipif(importlib.util.find_spec("trimesh") is None, reason="trimesh not installed")
def test_cli_voxelize_of_an_empty_mesh_file_exits_non_zero(tmp_path, capsys):
    from hivox.cli import main
    (tmp_path / "e.obj").write_bytes(b"")
    assert main(["voxelize", str(tmp_path / "e.obj"), "-o", str(tmp_path / "e.npz"),
                 "-r", "8", "--no-progress"]) == 1
    assert not (tmp_path / "e.npz").exists()
    assert "holds no triangles" in capsys.readouterr().err


needs_trimesh = pytest.mark.skipif(importlib.util.find_spec("trimesh") is None,
                                   reason="trimesh not installed")


@needs_trimesh
def test_glb_bufferless_accessor_claiming_more_than_the_file_is_refused(worker, tmp_path):
    """A bufferless accessor is zeros of its declared count: 2**31 VEC3
    floats (24 GiB) from a 600-byte file."""
    data = glb_triangle(count=2 ** 31, buffer_view=False)
    _refused(worker, tmp_path, "zeros.glb", data, "mesh", "no buffer view")


@needs_trimesh
def test_glb_accessor_count_past_its_buffer_view_is_refused(worker, tmp_path):
    _refused(worker, tmp_path, "count.glb", glb_triangle(count=2 ** 31), "mesh",
             "from buffer view 0")


@needs_trimesh
@pytest.mark.parametrize("uri", ["/dev/zero", "../../../../etc/hostname", "fifo"])
def test_mesh_reads_no_file_outside_its_folder_nor_a_device(worker, tmp_path, uri):
    os.mkfifo(tmp_path / "fifo")
    _refused(worker, tmp_path, "uri.glb", glb_triangle(uri=uri), "mesh", "not a file in the")


@needs_trimesh
def test_glb_nested_json_is_refused(worker, tmp_path):
    js = b"[" * 100000 + b"]" * 100000
    data = struct.pack("<4sII", b"glTF", 2, 20 + len(js)) + struct.pack("<I4s", len(js), b"JSON") + js
    _refused(worker, tmp_path, "deep.glb", data, "mesh", "nested too deeply")


@needs_trimesh
def test_voxel_mesh_claiming_a_large_grid_builds_no_dense_array(worker, tmp_path):
    """'# hivox shape 1024 1024 1024' and no faces: an empty 1024^3 grid
    (128 MiB of words), without the 1 GiB int8 column array (and its 2 GiB
    running sum) a dense decoder builds."""
    data = b"# hivox shape 1024 1024 1024\n# hivox origin 0 0 0\n# hivox pitch 1 1 1\n"
    answer = _read(worker, tmp_path, "claim.obj", data, "voxel_mesh")
    assert answer["outcome"] == "grid" and answer["count"] == 0
    assert answer["peak"] < (128 << 20) + MAX_PEAK


@needs_trimesh
@pytest.mark.parametrize("line, words", [(b"# hivox shape 4 -1 4\n", "three positive integers"),
                                         (b"# hivox pitch nan 1 1\n", "`pitch`")])
def test_voxel_mesh_bad_placement_comments_are_refused_naming_the_file(worker, tmp_path, line,
                                                                       words):
    lines = {b"shape": b"# hivox shape 4 4 4\n", b"origin": b"# hivox origin 0 0 0\n",
             b"pitch": b"# hivox pitch 1 1 1\n"}
    lines[line.split()[2]] = line
    _refused(worker, tmp_path, "bad.obj", b"".join(lines.values()), "voxel_mesh", words)


def _dense_runs(key, shape):
    """The column rule the slow, obvious way: a dense running sum per column."""
    nx, ny, nz = shape
    delta = np.zeros((nx, ny, nz + 1), np.int64)
    for i, j, k, s in key:
        delta[i, j, k] += 1 if s < 0 else -1
    run = np.cumsum(delta, axis=2)
    if run.min(initial=0) < 0 or run.max(initial=0) > 1 or np.any(run[:, :, -1]):
        return None
    return hivox.BitGrid.from_dense(run[:, :, :nz] > 0).words


@given(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 1), st.integers(0, 70),
                          st.sampled_from([-1, 1])), max_size=24, unique=True))
@settings(max_examples=300)
def test_voxel_mesh_column_rule_matches_the_dense_running_sum(key):
    from hivox.io.meshes import _runs_to_words
    shape = (3, 2, 70)
    key = np.unique(np.array(key, np.int64).reshape(-1, 4), axis=0)
    want = _dense_runs(key, shape)
    if want is None:
        with pytest.raises(FormatError, match="do not pair up"):
            _runs_to_words(key, shape, "f.obj")
    else:
        np.testing.assert_array_equal(_runs_to_words(key, shape, "f.obj"), want)
