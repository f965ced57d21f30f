"""Bad input gets a clear error naming the argument, raised before any
voxelization kernel runs; empty and degenerate input is valid."""

import numpy as np
import pytest

import hivox
from hivox import BitGrid
from hivox.backends import cpu
from hivox.backends.cpu import voxelize as cpu_voxelize

TRI_V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
TRI_F = np.array([[0, 1, 2]])


@pytest.fixture
def no_kernels(monkeypatch):
    """Fail the test if a voxelization kernel is reached."""
    def boom(*a, **k):
        raise AssertionError("a kernel ran before the input was validated")
    for name in ("voxelize_triangles_into", "voxelize_points_into", "voxelize_lines_into",
                 "voxelize_window"):
        monkeypatch.setattr(cpu.CPUBackend, name, boom)
    for name in ("voxelize_window", "voxelize_points"):
        monkeypatch.setattr(cpu_voxelize, name, boom)


def _raises(exc, match, *args, **kwargs):
    with pytest.raises(exc, match=match) as info:
        hivox.voxelize(*args, **kwargs)
    return str(info.value)


# ---------------------------------------------------------------- vertices

@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_vertices(no_kernels, bad):
    v = np.repeat(TRI_V, 3, axis=0)
    v[4, 1] = bad
    msg = _raises(ValueError, "`vertices` must be finite", v, TRI_F)
    assert "row 4" in msg


def test_vertex_shapes_and_dtypes(no_kernels):
    _raises(ValueError, r"`vertices` must have shape \(N, 3\), got \(3, 2\)", TRI_V[:, :2], TRI_F)
    _raises(ValueError, r"`vertices`.*shape", TRI_V[None], TRI_F)
    _raises(TypeError, "`vertices` must hold real numbers", TRI_V.astype(str), TRI_F)
    _raises(TypeError, "`vertices` must hold real numbers", TRI_V.astype(complex), TRI_F)
    _raises(TypeError, "`vertices` must hold real numbers", TRI_V > 0, TRI_F)
    _raises(TypeError, "`vertices`", [[0, 0, 0], [1, 2]], TRI_F)          # ragged
    _raises(TypeError, "`faces` is required", TRI_V)


# ------------------------------------------------------------------- faces

def test_face_indices_out_of_range(no_kernels):
    msg = _raises(ValueError, "`faces` holds vertex index 3", TRI_V, [[0, 1, 3]])
    assert "only 3 vertices" in msg
    _raises(ValueError, r"`faces` holds a negative vertex index \(-1\)", TRI_V, [[0, -1, 2]])
    # a uint64 index past 2**63 is reported as it is, not wrapped to a negative one
    _raises(ValueError, f"`faces` holds vertex index {2**63}, but", TRI_V,
            np.array([[0, 1, 2**63]], np.uint64))


def test_uint64_face_index_reports_the_real_value(no_kernels):
    msg = _raises(ValueError, f"`faces` holds vertex index {2**64 - 1}", TRI_V,
                  np.array([[0, 1, 2**64 - 1]], np.uint64))
    assert "-1" not in msg and "only 3 vertices" in msg


@pytest.mark.parametrize("faces", [[[0, 1, 2], [0, 1]], [[0, 1, 2], [0, [1], 2]], [[0, 1, 2], 5]])
def test_ragged_faces_name_the_argument(no_kernels, faces):
    _raises(ValueError, "`faces` must be an \\(F, 3\\) array of vertex indices, but its rows",
            TRI_V, faces)


def test_face_shapes_and_dtypes():
    _raises(TypeError, "`faces` must be integer vertex indices, got dtype float64", TRI_V, [[0.0, 1.0, 2.0]])
    _raises(ValueError, r"`faces` must have shape \(F, 3\), got \(1, 4\)", TRI_V, [[0, 1, 2, 0]])
    _raises(ValueError, r"`faces` must have shape \(F, 3\), got \(3,\)", TRI_V, [0, 1, 2])
    _raises(TypeError, "`faces`", TRI_V, [["a", "b", "c"]])
    # other integer index types are fine
    want = hivox.voxelize(TRI_V, TRI_F, resolution=4)
    for dt in (np.uint32, np.int32, np.int16, np.uint8):
        assert hivox.voxelize(TRI_V, TRI_F.astype(dt), resolution=4) == want


def test_faces_with_a_mesh_object_or_path(no_kernels, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.Trimesh(TRI_V, TRI_F, process=False)
    _raises(ValueError, "`faces` must be omitted", m, TRI_F)
    _raises(FileNotFoundError, "mesh file not found", tmp_path / "missing.obj")
    _raises(ValueError, "`faces` must be omitted", str(tmp_path / "missing.obj"), TRI_F)


# --------------------------------------------------------------- placement

@pytest.mark.parametrize("res", [0, -3, (4, 0, 4), (4, -1, 4)])
def test_resolution_not_positive(no_kernels, res):
    _raises(ValueError, "`resolution` must be", TRI_V, TRI_F, resolution=res)


@pytest.mark.parametrize("res", [2.5, "64", (4, 4.5, 4), [None]])
def test_resolution_not_integer(no_kernels, res):
    _raises(TypeError, "`resolution` must be a positive integer", TRI_V, TRI_F, resolution=res)


def test_resolution_wrong_length(no_kernels):
    _raises(ValueError, "`resolution` must be a positive integer or 3", TRI_V, TRI_F, resolution=(4, 4))


def test_resolution_and_pitch_both(no_kernels):
    msg = _raises(ValueError, "`resolution` or `pitch`, not both", TRI_V, TRI_F, resolution=8, pitch=0.1)
    assert "resolution" in msg and "pitch" in msg


@pytest.mark.parametrize("pitch", [0.0, -0.1, np.nan, np.inf, (0.1, 0.1), (0.1, 0.0, 0.1)])
def test_bad_pitch(no_kernels, pitch):
    _raises(ValueError, "`pitch` must be a positive number", TRI_V, TRI_F, pitch=pitch)


def test_words_exceeding_memory_say_how_much(no_kernels):
    msg = _raises(MemoryError, "needs 128.0 PiB of words", TRI_V, TRI_F, resolution=(2**20,) * 3)
    assert "2**20" not in msg and "1048576x1048576x1048576" in msg
    assert "available" in msg
    _raises(MemoryError, "needs", TRI_V, TRI_F, resolution=2**20)
    _raises(MemoryError, "needs", TRI_V, TRI_F, pitch=1e-7)
    with pytest.raises(MemoryError, match="needs"):
        hivox.voxelize_points(TRI_V, resolution=2**20)
    with pytest.raises(MemoryError, match="needs"):
        BitGrid.empty((2**20, 2**20, 2**20))


def test_empty_bounds():
    point = np.array([[1.0, 2.0, 3.0]] * 3)
    msg = _raises(ValueError, "`bounds` are empty", point, TRI_F, resolution=8)
    assert "pitch" in msg                   # says what to do instead
    _raises(ValueError, "`bounds` are empty", point, TRI_F, resolution=(8, 8, 8))
    _raises(ValueError, "`bounds` are empty", TRI_V, TRI_F, resolution=8, bounds=[[1, 1, 1], [1, 1, 1]])
    # with a pitch, a point still gets its one voxel
    g = hivox.voxelize_points(point[:1], pitch=0.5)
    assert g.shape == (1, 1, 1) and g.count() == 1
    np.testing.assert_array_equal(g.origin, point[0])


@pytest.mark.parametrize("bounds", ["abc", [["a", "b", "c"], [1, 1, 1]], [[0, 0, 0], None],
                                    [[0, 0, 0], [1, 1]]])
def test_non_numeric_bounds_name_the_argument(no_kernels, bounds):
    with pytest.raises((TypeError, ValueError), match="`bounds` must be"):
        hivox.voxelize(TRI_V, TRI_F, bounds=bounds)


@pytest.mark.parametrize("bounds", [[[-1e308] * 3, [1e308] * 3], [[1e308] * 3, [1.7e308] * 3],
                                    [[-1.7e308, 0, 0], [-1e308, 1, 1]]])
def test_bounds_whose_extent_or_centre_overflows_are_refused(no_kernels, bounds):
    """Never a NaN origin: max - min (the extent) and max + min (twice the
    centre) must be finite."""
    for kw in (dict(resolution=8), dict(resolution=(8, 8, 8)), dict(pitch=1e300)):
        msg = _raises(ValueError, "`bounds` .* overflows", TRI_V, TRI_F, bounds=bounds, **kw)
        assert "nan" not in msg.lower()


def test_vertices_whose_bounding_box_overflows_are_refused(no_kernels):
    v = np.array([[-1e308, 0, 0], [1e308, 0, 0], [0, 1, 1]])
    _raises(ValueError, "bounding box of the input .* overflows", v, TRI_F)


def test_tiny_pitch_says_how_big_the_grid_would_be(no_kernels):
    """A pitch giving a grid past the float range: a MemoryError that can
    print its size, never an OverflowError."""
    msg = _raises((MemoryError, ValueError), "needs|gives", TRI_V, TRI_F, pitch=1e-300)
    assert "pitch" in msg or "PiB" in msg


# the checks of place() live in the placement arguments' own helpers
# (as_resolution, as_pitch, pitch_shape): voxelize_tiled calls them before it
# places a grid, hivox.voxelize through place()
BAD_PLACEMENT = [
    (dict(resolution=np.inf), ValueError, "`resolution` must be finite"),
    (dict(resolution=float("nan")), ValueError, "`resolution` must be finite"),
    (dict(resolution=(8, np.inf, 8)), ValueError, "`resolution` must be finite"),
    (dict(resolution=2 ** 70), ValueError, "`resolution` must be at most 2\\*\\*62"),
    (dict(pitch=5e-324), ValueError, "`pitch` 5e-324 over an extent of 1.0 gives"),
    (dict(pitch=1e-300), ValueError, "`pitch` 1e-300 over an extent of 1.0 gives"),
    (dict(pitch="0.1"), TypeError, "`pitch` must be a positive number or 3 positive numbers, got the string"),
    (dict(pitch=["a", 1, 1]), TypeError, "`pitch` must be a positive number"),
]


@pytest.mark.parametrize("kw, exc, match", BAD_PLACEMENT)
def test_placement_helpers_name_the_argument(kw, exc, match):
    from hivox import _inputs
    with pytest.raises(exc, match=match):
        _inputs.check_placement(**kw)
        if "pitch" in kw:
            _inputs.pitch_shape(np.ones(3), _inputs.as_pitch(kw["pitch"]))


@pytest.mark.parametrize("kw, exc, match", BAD_PLACEMENT)
def test_voxelize_tiled_placement_names_the_argument(kw, exc, match, tmp_path):
    pytest.importorskip("zarr", minversion="3")
    if "pitch" in kw and exc is ValueError:
        pytest.skip("the extent is known inside place() only")
    with pytest.raises(exc, match=match):
        hivox.voxelize_tiled(TRI_V, TRI_F, store=tmp_path / "g.zarr", **kw)


@pytest.mark.parametrize("kw, exc, match", BAD_PLACEMENT)
def test_voxelize_placement_names_the_argument(no_kernels, kw, exc, match):
    _raises(exc, match, TRI_V, TRI_F, **kw)


@pytest.mark.parametrize("method", [["paper"], ("paper",), {"paper": 1}, b"paper", 1, None])
def test_method_of_the_wrong_type_names_the_argument(no_kernels, method):
    _raises(ValueError, "`method` must be one of", TRI_V, TRI_F, method=method)


def test_bad_bounds(no_kernels):
    _raises(ValueError, "`bounds` max must be >= min", TRI_V, TRI_F, bounds=[[0, 0, 0], [1, -1, 1]])
    _raises(ValueError, r"`bounds` must be \[\[xmin", TRI_V, TRI_F, bounds=[0, 0, 0, 1, 1, 1])
    _raises(ValueError, "`bounds` must be finite", TRI_V, TRI_F, bounds=[[0, 0, 0], [1, np.nan, 1]])


# ------------------------------------------------------- methods and alpha

def test_unknown_method_and_device(no_kernels):
    msg = _raises(ValueError, "`method` must be one of", TRI_V, TRI_F, method="supercover")
    assert "conservative" in msg and "paper" in msg and "single-axis" in msg and "supercover" in msg
    _raises(ValueError, "`device` must be one of", TRI_V, TRI_F, device="tpu")
    _raises(TypeError, "`device` must be a string", TRI_V, TRI_F, device=0)


def test_alpha_with_conservative_names_the_sampling_methods(no_kernels):
    uv = np.zeros((3, 2))
    msg = _raises(ValueError, "sampling method", TRI_V, TRI_F, uv=uv, texture=np.ones((2, 2)))
    assert "'paper'" in msg and "'single-axis'" in msg


def test_bad_alpha_inputs(no_kernels):
    kw = dict(method="paper")
    _raises(ValueError, "both `uv` and `texture`", TRI_V, TRI_F, uv=np.zeros((3, 2)), **kw)
    _raises(ValueError, "both `uv` and `texture`", TRI_V, TRI_F, texture=np.ones((2, 2)), **kw)
    _raises(ValueError, "`uv` must be per-vertex", TRI_V, TRI_F, uv=np.zeros((4, 2)),
            texture=np.ones((2, 2)), **kw)
    _raises(ValueError, "`uv` must be finite", TRI_V, TRI_F, uv=np.full((3, 2), np.nan),
            texture=np.ones((2, 2)), **kw)
    _raises(ValueError, "`texture` must be", TRI_V, TRI_F, uv=np.zeros((3, 2)),
            texture=np.ones((2, 2, 3)), **kw)
    _raises(ValueError, "`texture` must not be empty", TRI_V, TRI_F, uv=np.zeros((3, 2)),
            texture=np.ones((0, 2)), **kw)
    _raises(ValueError, "`alpha_threshold` must be finite", TRI_V, TRI_F, uv=np.zeros((3, 2)),
            texture=np.ones((2, 2)), alpha_threshold=np.nan, **kw)


# -------------------------------------------------------------------- out=

def test_out_with_placement_arguments(no_kernels):
    g = BitGrid.empty((4, 4, 4))
    for kw in (dict(resolution=4), dict(pitch=0.5), dict(bounds=[[0, 0, 0], [1, 1, 1]])):
        _raises(ValueError, "`out` fixes the placement", TRI_V, TRI_F, out=g, **kw)
        with pytest.raises(ValueError, match="`out` fixes the placement"):
            hivox.voxelize_points(TRI_V, out=g, **kw)
        with pytest.raises(ValueError, match="`out` fixes the placement"):
            hivox.voxelize_lines(TRI_V[:2][None], out=g, **kw)
    _raises(TypeError, "`out` must be a hivox.BitGrid", TRI_V, TRI_F, out=np.zeros((4, 4, 1), np.uint32))


def test_out_is_not_touched_by_a_bad_call():
    g = hivox.voxelize(TRI_V, TRI_F, resolution=8)
    before = g.words.copy()
    with pytest.raises(ValueError):
        hivox.voxelize(TRI_V * np.nan, TRI_F, out=g)
    with pytest.raises(ValueError):
        hivox.voxelize(TRI_V, [[0, 1, 5]], out=g)
    np.testing.assert_array_equal(g.words, before)


# ------------------------------------------------------ points and lines

def test_points_and_segments_errors(no_kernels):
    with pytest.raises(ValueError, match="`points` must be finite"):
        hivox.voxelize_points([[0, 0, 0], [np.nan, 1, 1]])
    with pytest.raises(ValueError, match=r"`points` must have shape \(N, 3\)"):
        hivox.voxelize_points(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"`segments` must have shape \(S, 2, 3\)"):
        hivox.voxelize_lines(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="`segments` must be finite"):
        hivox.voxelize_lines([[[0, 0, 0], [1, np.inf, 1]]])
    with pytest.raises(ValueError, match="`resolution`"):
        hivox.voxelize_lines([[[0, 0, 0], [1, 1, 1]]], resolution=0)


# ------------------------------------------------- empty, degenerate: valid

def test_empty_mesh_gives_empty_grid():
    for v, f in ((np.zeros((0, 3)), np.zeros((0, 3), np.int64)), ([], []),
                 (TRI_V, np.zeros((0, 3), np.int64)), (TRI_V, [])):
        for method in ("conservative", "paper", "single-axis"):
            g = hivox.voxelize(v, f, resolution=8, method=method)
            assert g.count() == 0 and g.shape == (8, 8, 8)
    # the bounds of a mesh with vertices but no faces are still its vertices'
    g = hivox.voxelize(TRI_V, [], resolution=(4, 4, 4))
    np.testing.assert_allclose(g.bounds, [[0, 0, 0], [1, 1, 1]])
    assert hivox.voxelize_points(np.zeros((0, 3)), resolution=4).count() == 0
    assert hivox.voxelize_lines(np.zeros((0, 2, 3)), resolution=4).count() == 0
    g = BitGrid.empty((4, 4, 4))
    assert hivox.voxelize([], [], out=g) is g and g.count() == 0


def test_degenerate_triangles_are_valid():
    pt = np.array([[0.3, 0.3, 0.3]] * 3)
    box = [[0, 0, 0], [1, 1, 1]]
    g = hivox.voxelize(pt, TRI_F, resolution=4, bounds=box)
    assert g.indices().tolist() == [[1, 1, 1]]     # the voxel holding the point
    # a segment (repeated vertex) marks the voxels the segment crosses
    a, b = [0.1, 0.2, 0.15], [0.9, 0.7, 0.8]
    g = hivox.voxelize(np.array([a, b]), [[0, 1, 1]], resolution=4, bounds=box)
    assert g == hivox.voxelize_lines([[a, b]], resolution=4, bounds=box)
    assert g.contains([a, b]).all() and 4 <= g.count() <= 10
    for method in ("paper", "single-axis"):   # zero-area projections: nothing
        assert hivox.voxelize(pt, TRI_F, resolution=4, bounds=box, method=method).count() == 0
