"""Hostile sizes: one estimate of a voxelization's peak memory, checked
before anything is allocated against the smallest of the available memory,
the cgroup limits and the rlimits (hivox._inputs).

The rlimit tests run a REAL process under ``RLIMIT_AS`` (set from inside the
child, after it has compiled its kernels, relative to the address space it
then uses), with the JIT cache shared through a session folder."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import hivox
from hivox import _inputs

CHILD = r"""
import json, resource, sys
import numpy as np
import hivox
from hivox import _inputs
args = json.loads(sys.argv[1])
V, F = np.eye(3), np.array([[0, 1, 2]])
hivox.voxelize(V, F, resolution=(64, 1, 1))                  # compile before the limit
shape = tuple(args["shape"])
_, origin, pitch = _inputs.place(V, resolution=shape, check_memory=False)
need = _inputs.voxelization_bytes(shape, "cpu", vertices=V, faces=F, origin=origin, pitch=pitch)
words = _inputs.words_nbytes(shape)
used = _inputs._proc_status("VmSize")
budget = int(words + args["fraction"] * (need["host"] - words)) + args["slack"]
resource.setrlimit(resource.RLIMIT_AS, (used + budget, resource.getrlimit(resource.RLIMIT_AS)[1]))
out = dict(need=need["host"], words=words, limit=_inputs.memory_limit()[1])
try:
    if args["what"] == "check":
        _inputs.check_voxelization_memory(shape, "cpu", vertices=V, faces=F, origin=origin,
                                          pitch=pitch)
    else:
        g = hivox.voxelize(V, F, resolution=shape)
        out["ends"] = [int(g.words[0, 0, 0]), int(g.words[-1, 0, 0])]   # count() needs scratch
    out["ok"] = True
except MemoryError as exc:
    out["ok"] = False
    out["error"] = str(exc)
print(json.dumps(out))
"""

SHAPE = (1 << 25, 1, 1)        # 128 MiB of words, 64 MiB of work items: a long thin grid


@pytest.fixture(scope="module")
def child_env(tmp_path_factory):
    cache = tmp_path_factory.getbasetemp() / "hivox-jit"
    cache.mkdir(exist_ok=True)
    return dict(os.environ, HIVOX_JIT_CACHE="1", HIVOX_CACHE_DIR=str(cache),
                NUMBA_NUM_THREADS="1", HIVOX_COMPILE_NOTICE="0")


def _child(env, what, fraction, slack=0):
    args = dict(shape=SHAPE, what=what, fraction=fraction, slack=slack)
    p = subprocess.run([sys.executable, "-c", CHILD, json.dumps(args)], env=env,
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_long_thin_grid_needs_words_and_scratch():
    """The estimate counts the CPU driver's work items: half the words
    again for a long thin grid (one 16-byte item per 8 rows of 4 bytes)."""
    need = _inputs.voxelization_bytes(SHAPE, "cpu", n_faces=1, n_vertices=3)
    words = _inputs.words_nbytes(SHAPE)
    assert words == 4 * SHAPE[0]                         # one 32-bit word per column
    # counted from the documented model, not from the module's constants: the
    # words, 24 B per vertex in grid units, 16 B per face (and one more) of
    # item counts and offsets, one 16-byte item per 8 rows of x per face (so
    # half the words again: 16 B per 8 columns of 4 B)
    assert need["host"] == words + 24 * 3 + 16 * 2 + 16 * (SHAPE[0] // 8)
    # many triangles over a cube: the words dominate
    cube = _inputs.voxelization_bytes((512, 512, 512), "cpu", n_faces=10, n_vertices=30)
    cube_words = 512 * 512 * (512 // 32) * 4
    assert _inputs.words_nbytes((512, 512, 512)) == cube_words
    assert cube["host"] == cube_words + 24 * 30 + 16 * 11 + 16 * 10 * (512 // 8)
    assert cube["host"] < 1.01 * cube_words
    gpu = _inputs.voxelization_bytes((512, 512, 512), "cuda", n_faces=10, n_vertices=30)
    assert gpu["gpu"] > _inputs.words_nbytes((512, 512, 512)) > gpu["host"]


def test_estimate_uses_the_rows_the_triangles_span():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 1], [0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    f = np.array([[0, 1, 2], [3, 4, 5]])
    shape = (4096, 4, 4)
    full = _inputs.voxelization_bytes(shape, "cpu", n_faces=2, n_vertices=6)
    exact = _inputs.voxelization_bytes(shape, "cpu", vertices=v, faces=f, origin=np.zeros(3),
                                       pitch=np.array([1 / 4096, 0.25, 0.25]))
    # the small triangle spans a few rows: about half the items of two full ones
    assert exact["host"] < full["host"]
    assert exact["host"] - _inputs.words_nbytes(shape) > 16 * 4096 // 8


def test_check_refuses_a_voxelization_whose_scratch_does_not_fit_under_rlimit_as(child_env):
    """Under RLIMIT_AS with room for the words but not the scratch: refused
    before anything is allocated, saying how much is needed and naming the
    limit and voxelize_tiled."""
    out = _child(child_env, "check", fraction=0.5)
    assert not out["ok"]
    assert "needs 192.0 MiB of memory (128.0 MiB of words" in out["error"]
    assert "address-space limit" in out["error"] and "voxelize_tiled" in out["error"]


def test_estimate_is_enough_under_rlimit_as(child_env):
    """With the estimate (and a little slack for Python) the voxelization
    runs under RLIMIT_AS: the estimate is not short of the real peak."""
    out = _child(child_env, "voxelize", fraction=1.0, slack=24 << 20)
    assert out["ok"], out
    assert out["ends"] == [1, 1]


def test_voxelize_refuses_what_does_not_fit_under_rlimit_as(child_env):
    out = _child(child_env, "voxelize", fraction=0.5)
    assert not out["ok"] and "voxelize_tiled" in out["error"], out


# ------------------------------------------------------------------ the limits

def _fake_cgroup(root, v2=None, v1=None):
    if v2 is not None:
        limit, current, inactive = v2
        (root / "memory.max").write_text(f"{limit}\n")
        (root / "memory.current").write_text(f"{current}\n")
        (root / "memory.stat").write_text(f"anon 1\ninactive_file {inactive}\nactive_file 5\n")
    if v1 is not None:
        limit, usage, inactive = v1
        m = root / "memory"
        m.mkdir()
        (m / "memory.limit_in_bytes").write_text(f"{limit}\n")
        (m / "memory.usage_in_bytes").write_text(f"{usage}\n")
        (m / "memory.stat").write_text(f"total_inactive_file {inactive}\n")


def test_cgroup_v2_limit_less_unreclaimable_usage(tmp_path):
    _fake_cgroup(tmp_path, v2=(1_000_000, 400_000, 100_000))
    limits = _inputs._cgroup_limits(str(tmp_path))
    assert (700_000, f"the cgroup limit ({tmp_path}/memory.max)") in limits


def test_cgroup_v2_without_a_limit_and_v1(tmp_path):
    (tmp_path / "memory.max").write_text("max\n")
    (tmp_path / "memory.current").write_text("123\n")
    _fake_cgroup(tmp_path, v1=(2_000_000, 500_000, 0))
    limits = _inputs._cgroup_limits(str(tmp_path))
    assert [b for b, _ in limits] == [1_500_000]
    _fake = tmp_path / "memory" / "memory.limit_in_bytes"
    _fake.write_text(str(1 << 62))                 # v1's "no limit"
    assert _inputs._cgroup_limits(str(tmp_path)) == []


def test_memory_limit_is_the_smallest_and_named_in_the_error(monkeypatch):
    monkeypatch.setattr(_inputs, "_cgroup_limits", lambda root="": [(1 << 20, "the cgroup limit (x)")])
    have, what = _inputs.memory_limit()
    assert have == 1 << 20 and what == "the cgroup limit (x)"
    with pytest.raises(MemoryError, match=r"needs 2\.0 MiB of words, but only 1\.0 MiB of memory "
                                          r"is available \(the cgroup limit \(x\)\)"):
        hivox.BitGrid.empty((64, 64, 128 * 32))
    with pytest.raises(MemoryError, match="voxelize_tiled"):
        _inputs.check_voxelization_memory((64, 64, 4096), "cpu", n_faces=1, n_vertices=3)


def test_one_call_reads_the_limits_once_and_a_later_call_reads_them_again(monkeypatch):
    reads = []
    limits = [(1 << 40, "the system's available memory")]
    monkeypatch.setattr(_inputs, "memory_limits", lambda: reads.append(1) or list(limits))
    v, f = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1.0]]), np.array([[0, 1, 2]])
    hivox.voxelize(v, f, resolution=16)      # place, the peak, the grid: one reading
    assert len(reads) == 1
    hivox.voxelize(v, f, resolution=16)
    assert len(reads) == 2
    with _inputs.one_memory_reading():
        _inputs.check_fits(10, "x needs")
        with _inputs.one_memory_reading():           # nested: still the outer block's reading
            limits[0] = (5, "the cgroup limit (y)")
            _inputs.check_fits(10, "x needs")
        _inputs.check_fits(10, "x needs")
    assert len(reads) == 3
    with pytest.raises(MemoryError, match=r"the cgroup limit \(y\)"):
        _inputs.check_fits(10, "x needs")             # outside: read afresh
    assert len(reads) == 4


def test_proc_files_are_read_whole(tmp_path):
    big = tmp_path / "stat"
    text = "".join(f"field{i} {i}\n" for i in range(20_000))   # past one 64 KiB read
    big.write_text(text)
    assert _inputs._read(str(big)) == text
    assert _inputs._read(str(tmp_path / "missing")) is None
    assert _inputs._read(str(tmp_path)) is None                   # a folder: not readable


def test_gpu_voxelization_is_checked_against_the_gpus_free_memory():
    with pytest.raises(MemoryError, match=r"on the GPU needs .* but only 1\.0 MiB is free"):
        _inputs.check_voxelization_memory((256, 256, 256), "cuda", n_faces=1, n_vertices=3,
                                          gpu_free=1 << 20)
    need = _inputs.check_voxelization_memory((8, 8, 8), "cuda", n_faces=1, n_vertices=3,
                                             gpu_free=1 << 30)
    assert need["gpu"] > 0


def test_sizes_past_the_float_range_print():
    assert _inputs.human_bytes(10 ** 400).endswith("E+384 PiB")
    assert _inputs.human_bytes(2 ** 57) == "128.0 PiB"
    assert _inputs.human_bytes(1023) == "1023 B"
