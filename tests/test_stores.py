"""Tiled stores that cannot be torn (hivox.scale.store): one writer at a
time, generations published in one step, readers that keep their
generation, checksummed chunks, metadata cross-checked on open.

The concurrency tests run REAL processes (``python -c`` on a small worker,
the JIT cache shared through a session folder so that only the first one
compiles); grids are small (48^3 in 16 x 16 x 32 tiles) and a worker can be slowed
per tile (it wraps ``tiled.tile_task``) so that the interleavings tested
happen for sure."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

zarr = pytest.importorskip("zarr", minversion="3", reason="needs zarr 3 (pip install 'hivox[zarr]')")

import hivox  # noqa: E402
from hivox.io import FormatError  # noqa: E402
from hivox.scale import store as S  # noqa: E402
from hivox.scale import tiled  # noqa: E402

RES, TILE = 48, (16, 16, 32)
MESHES = ("knot", "spheres")

WORKER = r"""
import json, os, sys, time
args = json.loads(sys.argv[1])
from hivox import scenes
from hivox.scale import tiled
v, f = getattr(scenes, args["mesh"])()
real = tiled.tile_task
done = [0]
def slow(*a, **k):
    out = real(*a, **k)
    done[0] += 1
    if args.get("mark") and done[0] == args.get("mark_after", 1):
        with open(args["mark"] + ".tmp", "w") as fh:
            fh.write(str(os.getpid()))
        os.replace(args["mark"] + ".tmp", args["mark"])
        while args.get("hold") and not os.path.exists(args["hold"]):
            time.sleep(0.02)
    time.sleep(args.get("sleep", 0.0))
    return out
tiled.tile_task = slow
try:
    tiled.voxelize_tiled(v, f, resolution=args["res"], tile=args["tile"], store=args["store"],
                         overwrite=True, wait=args.get("wait", 0.0))
except tiled.StoreBusyError as exc:
    print("BUSY", exc, flush=True)
    sys.exit(3)
print("DONE", os.getpid(), flush=True)
"""


@pytest.fixture(scope="module")
def worker_env(tmp_path_factory):
    """Environment of the worker processes: the JIT cache on, in a folder of
    this session (keyed on the sources: never stale), one thread each; a
    first worker compiles everything the others load."""
    cache = tmp_path_factory.mktemp("jit")
    env = dict(os.environ, HIVOX_JIT_CACHE="1", HIVOX_CACHE_DIR=str(cache), NUMBA_NUM_THREADS="1",
               HIVOX_COMPILE_NOTICE="0")
    warm = tmp_path_factory.mktemp("warm") / "warm.zarr"
    p = _start(env, "knot", warm)
    out, _ = p.communicate(timeout=900)
    assert p.returncode == 0, out
    return env


def _start(env, mesh, store, **kw):
    args = dict(mesh=mesh, store=str(store), res=RES, tile=TILE, **kw)
    return subprocess.Popen([sys.executable, "-c", WORKER, json.dumps(args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for(path, proc, timeout=300):
    t0 = time.monotonic()
    while not os.path.exists(path):
        if proc.poll() is not None:
            raise AssertionError(f"the worker ended before {path}: {proc.stdout.read()}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"no {path} after {timeout} s")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def grids():
    """The in-memory grid of each mesh (what a complete store must equal)."""
    return {m: hivox.voxelize(*getattr(hivox.scenes, m)(), resolution=RES) for m in MESHES}


def _which(tg, grids):
    """The mesh whose grid ``tg`` holds exactly (None: neither)."""
    words = tg.to_grid().words
    found = [m for m, g in grids.items() if np.array_equal(words, g.words)]
    return found[0] if found else None


def _generations(path):
    return sorted(n for n in os.listdir(path) if S.GENERATION.match(n))


# ================================================================ two writers

def test_two_writers_one_store_the_second_is_refused_naming_the_first(tmp_path, worker_env,
                                                                       grids):
    store = tmp_path / "shared.zarr"
    a = _start(worker_env, "knot", store, mark=str(tmp_path / "a"), hold=str(tmp_path / "go"))
    _wait_for(tmp_path / "a", a)
    # a first write in progress: open says who writes it, not "interrupted"
    with pytest.raises(S.StoreBusyError, match=rf"being written by pid {a.pid} on host .* since"):
        hivox.open(store)
    b = _start(worker_env, "spheres", store)
    out_b, _ = b.communicate(timeout=300)
    (tmp_path / "go").write_text("")
    out_a, _ = a.communicate(timeout=300)
    assert a.returncode == 0, out_a
    assert b.returncode == 3 and f"being written by pid {a.pid}" in out_b, out_b
    tg = hivox.open(store)
    assert _which(tg, grids) == "knot"
    assert tg.meta["writer"]["pid"] == a.pid
    assert len(_generations(store)) == 1 and not os.path.exists(str(store) + ".lock")


def test_two_writers_one_store_the_second_waits_and_every_read_is_one_grid(tmp_path, worker_env,
                                                                           grids):
    """The second writer waits for the first; meanwhile and afterwards every
    store a reader opens is exactly one mesh's grid (or a clear error)."""
    store = tmp_path / "shared.zarr"
    tiled.voxelize_tiled(*hivox.scenes.spheres(), resolution=RES, tile=TILE, store=store)
    a = _start(worker_env, "knot", store, mark=str(tmp_path / "a"), hold=str(tmp_path / "go"),
               sleep=0.05)
    _wait_for(tmp_path / "a", a)
    b = _start(worker_env, "spheres", store, wait=300, sleep=0.05)
    time.sleep(1.0)
    (tmp_path / "go").write_text("")
    seen, errors = set(), 0
    while a.poll() is None or b.poll() is None:
        try:
            tg = hivox.open(store)
            seen.add(_which(tg, grids))
        except S.StoreChangedError:
            errors += 1            # replaced between open and read: said, never mixed
        time.sleep(0.05)
    out_a, _ = a.communicate()
    out_b, _ = b.communicate()
    assert a.returncode == 0 and b.returncode == 0, (out_a, out_b)
    assert seen and None not in seen and seen <= set(MESHES), seen
    tg = hivox.open(store)
    assert tg.meta["writer"]["pid"] == b.pid and _which(tg, grids) == "spheres"
    assert len(_generations(store)) == 1


# ================================================================ readers

def test_reader_opened_before_an_overwrite_never_reads_the_new_grid(tmp_path, worker_env, grids):
    store = tmp_path / "g.zarr"
    tiled.voxelize_tiled(*hivox.scenes.spheres(), resolution=RES, tile=TILE, store=store)
    early = hivox.open(store)
    index = tuple(early.nonempty_tiles()[0])
    cached = early.tile_words(index)                   # read before the overwrite
    p = _start(worker_env, "knot", store)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0, out
    with pytest.raises(S.StoreChangedError, match="changed since it was opened"):
        early.to_grid()
    # what it read before is the old grid's, and a new reader gets the new one
    start, size = early.tile_window(index)
    old = grids["spheres"].words[start[0]:start[0] + size[0], start[1]:start[1] + size[1],
                                 start[2] // 32:(start[2] + size[2] + 31) // 32]
    np.testing.assert_array_equal(cached, old)
    assert _which(hivox.open(store), grids) == "knot"


def test_reader_keeps_its_generation_while_a_writer_works(tmp_path, grids):
    """Until a new grid is published the old one reads exactly as it was."""
    store = tmp_path / "g.zarr"
    tiled.voxelize_tiled(*hivox.scenes.knot(), resolution=RES, tile=TILE, store=store)
    early = hivox.open(store)
    real = tiled.tile_task
    checked = []

    def check_then_write(*a, **k):
        if not checked:
            assert _which(early, grids) == "knot"      # mid-overwrite: still the knot
            assert _which(hivox.open(store), grids) == "knot"
            checked.append(True)
        return real(*a, **k)

    tiled.tile_task = check_then_write
    try:
        tiled.voxelize_tiled(*hivox.scenes.spheres(), resolution=RES, tile=TILE, store=store,
                             overwrite=True)
    finally:
        tiled.tile_task = real
    assert checked
    assert _which(hivox.open(store), grids) == "spheres"


# ================================================================ kill -9

def test_writer_killed_mid_overwrite_leaves_the_old_grid(tmp_path, worker_env, grids):
    store = tmp_path / "g.zarr"
    tiled.voxelize_tiled(*hivox.scenes.spheres(), resolution=RES, tile=TILE, store=store)
    a = _start(worker_env, "knot", store, mark=str(tmp_path / "a"), mark_after=3, sleep=0.5)
    _wait_for(tmp_path / "a", a)
    os.kill(a.pid, signal.SIGKILL)
    a.wait(timeout=60)
    assert len(_generations(store)) == 2                # the old grid and the dead one's
    assert _which(hivox.open(store), grids) == "spheres"
    h, state = S.writer_state(str(store))
    assert h["pid"] == a.pid and state == "gone"        # its lock file, no longer held
    # the next writer takes the dead writer's lock and clears its generation
    tiled.voxelize_tiled(*hivox.scenes.knot(), resolution=RES, tile=TILE, store=store,
                         overwrite=True)
    assert _which(hivox.open(store), grids) == "knot"
    assert len(_generations(store)) == 1 and not os.path.exists(str(store) + ".lock")


def test_writer_killed_on_a_new_store_leaves_a_store_open_refuses(tmp_path, worker_env):
    store = tmp_path / "g.zarr"
    a = _start(worker_env, "knot", store, mark=str(tmp_path / "a"), mark_after=2, sleep=0.5)
    _wait_for(tmp_path / "a", a)
    with pytest.raises(S.StoreBusyError, match=f"being written by pid {a.pid}"):
        hivox.open(store)
    os.kill(a.pid, signal.SIGKILL)
    a.wait(timeout=60)
    with pytest.raises(ValueError, match=rf"incomplete: its voxelization by pid {a.pid} .* "
                                         "was interrupted"):
        hivox.open(store)
    with pytest.raises(FileExistsError, match="overwrite=True"):
        tiled.voxelize_tiled(*hivox.scenes.knot(), resolution=RES, tile=TILE, store=store)


# ================================================================ locks

def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_exclusive_lock_file_of_a_dead_holder_is_broken(tmp_path, monkeypatch):
    """Where flock is missing the lock is an exclusively created file; a
    dead holder's is broken, a live one's waits a bounded time, then is an
    error naming the holder."""
    monkeypatch.setattr(S.WriterLock, "_try_flock", lambda self: None)
    store = tmp_path / "g.zarr"
    lock = str(store) + ".lock"
    dead = dict(S.holder("g-" + "0" * 32), pid=_dead_pid())
    with open(lock, "w") as fh:
        json.dump(dead, fh)
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 1]])
    tiled.voxelize_tiled(tri, [[0, 1, 2]], resolution=8, store=store)
    assert not os.path.exists(lock)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = dict(S.holder(""), pid=sleeper.pid, pid_start=S._process_start(sleeper.pid))
        with open(lock, "w") as fh:
            json.dump(live, fh)
        t0 = time.monotonic()
        with pytest.raises(S.StoreBusyError, match=f"being written by pid {sleeper.pid}"):
            tiled.voxelize_tiled(tri, [[0, 1, 2]], resolution=8, store=store, overwrite=True,
                                 wait=0.5)
        assert time.monotonic() - t0 >= 0.5
    finally:
        sleeper.kill()
        sleeper.wait()
    assert os.path.exists(lock)                         # a live holder's lock is left alone


def test_a_reused_pid_is_not_a_live_holder():
    me = S.holder("")
    assert S.alive(me) is True
    if me["pid_start"] is None:
        pytest.skip("no /proc start times here")
    assert S.alive(dict(me, pid_start=me["pid_start"] + 1)) is False
    assert S.alive(dict(me, host=me["host"] + "-elsewhere")) is None
    assert S.alive(dict(me, pid=_dead_pid())) is False


def test_memory_store_has_one_writer_per_process():
    group = zarr.open_group(zarr.storage.MemoryStore(), mode="w")
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 1]])
    with S.WriterLock(group, "<memory>"):
        with pytest.raises(S.StoreBusyError, match="another thread"):
            tiled.voxelize_tiled(tri, [[0, 1, 2]], resolution=8, store=group)
    assert tiled.voxelize_tiled(tri, [[0, 1, 2]], resolution=8, store=group).count() > 0


def test_overwrite_never_replaces_what_is_not_a_zarr_group(tmp_path):
    tri = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 1]])
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "cat.jpg").write_bytes(b"\xff\xd8")
    with pytest.raises(FileExistsError, match="not a Zarr group"):
        tiled.voxelize_tiled(tri, [[0, 1, 2]], resolution=8, store=folder, overwrite=True)
    assert (folder / "cat.jpg").read_bytes() == b"\xff\xd8"
    (tmp_path / "f.zarr").write_bytes(b"x")
    with pytest.raises(FileExistsError, match="is a file"):
        tiled.voxelize_tiled(tri, [[0, 1, 2]], resolution=8, store=tmp_path / "f.zarr",
                             overwrite=True)


# ================================================================ damaged stores

@pytest.fixture(scope="module")
def pristine(tmp_path_factory, grids):
    """A complete store of the spheres (it has empty tiles) to copy and damage."""
    path = tmp_path_factory.mktemp("pristine") / "g.zarr"
    tg = tiled.voxelize_tiled(*hivox.scenes.spheres(), resolution=RES, tile=TILE, store=path)
    assert 0 < np.count_nonzero(tg.tile_voxels) < tg.tile_voxels.size
    return path


@pytest.fixture
def damaged(pristine, tmp_path):
    path = tmp_path / "g.zarr"
    shutil.copytree(pristine, path)
    return path


def _meta(path):
    with open(path / "zarr.json") as fh:
        return json.load(fh)


def _edit(path, **fields):
    doc = _meta(path)
    doc["attributes"]["hivox"].update(fields)
    with open(path / "zarr.json", "w") as fh:
        json.dump(doc, fh)


def _gen(path):
    return path / _meta(path)["attributes"]["hivox"]["generation"]


def _chunk(path, array, index):
    return _gen(path).joinpath(array, "c", *map(str, index))


def test_chunks_carry_crc32c_checksums(damaged):
    for name in ("words", "pyramids", "tiles/voxels"):
        with open(_gen(damaged) / name / "zarr.json") as fh:
            codecs = [c["name"] for c in json.load(fh)["codecs"]]
        assert codecs[-1] == "crc32c", (name, codecs)


@pytest.mark.parametrize("array", ["words", "pyramids"])
@pytest.mark.parametrize("how", ["flip", "truncate"])
def test_corrupt_chunk_is_an_error_never_garbage(damaged, array, how):
    tg = hivox.open(damaged)
    index = tuple(int(i) for i in tg.nonempty_tiles()[0])
    chunk = _chunk(damaged, array, index if array == "words" else index + (0,))
    data = bytearray(chunk.read_bytes())
    if how == "flip":
        data[len(data) // 2] ^= 0x10
    else:
        data = data[: len(data) // 2]
    chunk.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=rf"tile \({index[0]}, {index[1]}, {index[2]}\): its "
                                          rf"`{array}` chunk cannot be read"):
        tg.tile_hierarchy(index)


@pytest.mark.parametrize("array", ["words", "pyramids"])
def test_missing_chunk_of_a_nonempty_tile_is_an_error_never_zeros(damaged, array):
    tg = hivox.open(damaged)
    index = tuple(int(i) for i in tg.nonempty_tiles()[0])
    _chunk(damaged, array, index if array == "words" else index + (0,)).unlink()
    # deleted under an open reader: its read says so
    what = "hold 0 voxels" if array == "words" else "stored pyramid does not match"
    with pytest.raises(FormatError, match=what):
        tg.tile_hierarchy(index)
    # and open refuses the store, naming the tile
    with pytest.raises(FormatError, match=rf"tile \({index[0]}, {index[1]}, {index[2]}\) holds "
                                          rf"\d+ voxels \(`tiles/voxels`\), but its `{array}` "
                                          "chunk is missing"):
        hivox.open(damaged)


def test_chunk_of_an_empty_tile_is_an_error(damaged):
    tg = hivox.open(damaged)
    full = tuple(int(i) for i in tg.nonempty_tiles()[0])
    empty = tuple(int(i) for i in np.argwhere(tg.tile_voxels == 0)[0])
    target = _chunk(damaged, "words", empty)
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(_chunk(damaged, "words", full), target)
    with pytest.raises(FormatError, match=r"has a `words` chunk, but `tiles/voxels` says it is "
                                          "empty"):
        hivox.open(damaged)


EDITS = [
    (dict(shape=[64, 64, 64]), r"`shape` \[64, 64, 64\] and `tile` \[16, 16, 32\] give"),
    (dict(shape=[64, 64, 64], tiles=[4, 4, 2]), r"`shape` in the store's attributes says the "
                                                r"`words` array has shape \(64, 64, 2\)"),
    (dict(shape=["48", "48", "48"]), r"`shape` in the store's attributes must be 3 integers"),
    (dict(tile=[16, "16", 32]), r"`tile` in the store's attributes must be 3 integers"),
    (dict(tile=[8, 8, 32], tiles=[6, 6, 2]), r"`tile` in the store's attributes says the "
                                             r"`words` array has chunks"),
    (dict(version="2"), r"`version` in the store's attributes must be an integer"),
    (dict(version=99), r"format version 99 is newer"),
    (dict(voxels="12"), r"`voxels` in the store's attributes must be an integer"),
    (dict(voxels=12), r"`voxels` in the store's attributes is 12, but the per-tile counts"),
    (dict(nonempty_tiles=1), r"`nonempty_tiles` in the store's attributes is 1"),
    (dict(pitch=[0.1, -0.1, 0.1]), r"`pitch` in the store's attributes must be 3 positive"),
    (dict(origin=["a", 0, 0]), r"`origin` in the store's attributes must be 3 finite"),
    (dict(origin=[1e308, 0, 0], pitch=[1e307, 1, 1]), r"`origin` \+ `shape` \* `pitch` overflows"),
    (dict(method="voodoo"), r"`method` in the store's attributes must be one of"),
    (dict(pyramids="yes"), r"`pyramids` in the store's attributes must be true or false"),
    (dict(generation="../../etc"), r"`generation` in the store's attributes must name"),
    (dict(generation="g-" + "0" * 32), r"`generation` names 'g-0+', which the store does not hold"),
    (dict(format="something"), r"not a hivox tiled grid"),
    (dict(complete=False), r"incomplete"),
    (dict(complete="yes"), r"incomplete"),
]


@pytest.mark.parametrize("fields, message", EDITS, ids=[
    "shape-64", "shape-and-tiles-64", "shape-strings", "tile-string", "tile-8", "version-string",
    "version-99", "voxels-string", "voxels-edited", "nonempty-edited", "pitch-negative",
    "origin-string", "origin-overflows", "method", "pyramids-string", "generation-path",
    "generation-missing", "format", "complete-false", "complete-string"])
def test_edited_metadata_is_refused_naming_the_field(damaged, fields, message):
    _edit(damaged, **fields)
    with pytest.raises(ValueError, match=message):
        hivox.open(damaged)


def test_deleted_metadata_field_is_named(damaged):
    doc = _meta(damaged)
    del doc["attributes"]["hivox"]["tile"]
    with open(damaged / "zarr.json", "w") as fh:
        json.dump(doc, fh)
    with pytest.raises(FormatError, match="no `tile` field"):
        hivox.open(damaged)


def test_zeroed_tile_voxels_are_refused(damaged):
    group = zarr.open_group(damaged, mode="r+")
    gen = group.attrs["hivox"]["generation"]
    a = group[gen + "/tiles/voxels"]
    a[...] = np.zeros(a.shape, np.int64)
    with pytest.raises(FormatError, match=r"`voxels` .* but the per-tile counts .* add up to 0"):
        hivox.open(damaged)
    _edit(damaged, voxels=0, nonempty_tiles=0)
    with pytest.raises(FormatError, match=r"has a `words` chunk, but `tiles/voxels` says it is "
                                          "empty"):
        hivox.open(damaged)


def test_edited_top_pyramid_is_refused(damaged):
    group = zarr.open_group(damaged, mode="r+")
    gen = group.attrs["hivox"]["generation"]
    a = group[gen + "/tiles/words"]
    a[...] = np.zeros(a.shape, np.uint32)
    with pytest.raises(FormatError, match=r"top pyramid `tiles/words` does not match"):
        hivox.open(damaged)


def test_format_version_1_stores_still_read(damaged, grids):
    """A store of the first layout (the arrays at the root, no generation)."""
    gen = _gen(damaged)
    for name in os.listdir(gen):
        if name != "zarr.json":
            shutil.move(str(gen / name), str(damaged / name))
    shutil.rmtree(gen)
    doc = _meta(damaged)
    meta = doc["attributes"]["hivox"]
    meta.pop("generation")
    meta["version"] = 1
    with open(damaged / "zarr.json", "w") as fh:
        json.dump(doc, fh)
    assert _which(hivox.open(damaged), grids) == "spheres"
