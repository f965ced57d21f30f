"""hivox.batch: a dataset batch on a real Dask LocalCluster (loopback, worker
processes), broken inputs, a worker killed mid-batch, resuming, GPU pinning.

Worker processes compile the voxelizer once into a Numba cache folder made
fresh for this test session (so nothing stale is ever loaded), warmed by one
task before the batches run: the second worker and the restarted one load it
instead of compiling again.
"""

import os
import sys

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="needs dask.distributed (pip install 'hivox[dask]')")
trimesh = pytest.importorskip("trimesh")

import cloudpickle  # noqa: E402

import hivox  # noqa: E402
from hivox.scale import batch  # noqa: E402
from hivox.io.npz import load_npz  # noqa: E402

# the kill plugin below runs in the workers, which cannot import this file
cloudpickle.register_pickle_by_value(sys.modules[__name__])

RES = 12


# ------------------------------------------------------------------ meshes

def write_meshes(folder, n_good=10):
    """Small good meshes (.obj and .stl, in two subfolders) and broken ones.
    Returns (good paths, bad paths)."""
    rng = np.random.default_rng(7)
    good = []
    for n in range(n_good):
        kind = n % 3
        m = (trimesh.creation.box(extents=rng.uniform(0.5, 2.0, 3)) if kind == 0 else
             trimesh.creation.icosphere(subdivisions=1, radius=rng.uniform(0.3, 1.0)) if kind == 1 else
             trimesh.creation.cylinder(radius=0.4, height=1.5, sections=8))
        m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
        sub = folder / ("a" if n % 2 else "b")
        sub.mkdir(parents=True, exist_ok=True)
        path = sub / f"mesh{n:02d}.{'obj' if n % 2 else 'stl'}"
        m.export(path)
        good.append(str(path))
    bad_dir = folder / "bad"
    bad_dir.mkdir(parents=True, exist_ok=True)
    unreadable = bad_dir / "unreadable.stl"
    unreadable.write_bytes(b"\x00\x01 this is not a mesh \xff")
    nan = bad_dir / "nan.obj"
    nan.write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out_of_range = bad_dir / "out_of_range.obj"
    out_of_range.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    missing = bad_dir / "missing.obj"
    return good, [str(unreadable), str(nan), str(out_of_range), str(missing)]


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    return write_meshes(tmp_path_factory.mktemp("meshes"))


@pytest.fixture(scope="module")
def worker_env(tmp_path_factory):
    # a Numba cache made fresh for this session: compiled once, loaded by the rest
    return {"HIVOX_JIT_CACHE": "1", "HIVOX_CACHE_DIR": str(tmp_path_factory.mktemp("jit-cache"))}


def _warm(client, meshes):
    """Compile the voxelizer on one worker (into the shared cache), then load
    it on the others, so that every worker is ready when a batch starts."""
    for addr in sorted(client.scheduler_info()["workers"]):
        client.submit(hivox.voxelize, meshes[0][0], resolution=RES, workers=[addr],
                      pure=False).result()


@pytest.fixture(scope="module")
def client(meshes, worker_env):
    with batch.local_cpu_cluster(2, memory_limit="2GiB", env=worker_env) as cluster, \
            distributed.Client(cluster) as cl:
        _warm(cl, meshes)
        yield cl


def expected_grid(client, path):
    """The in-memory voxelization of one input (computed on a worker, where
    the voxelizer is compiled)."""
    return client.submit(hivox.voxelize, path, resolution=RES, pure=False).result()


def listing(folder):
    return sorted(os.path.relpath(os.path.join(d, f), folder)
                  for d, _, files in os.walk(folder) for f in files)


# ------------------------------------------------------------------ worker kill

class KillOnce(distributed.WorkerPlugin):
    """Kills the first worker (os._exit) to finish its ``after``-th batch
    task, right then, before the result reaches the scheduler: the output is
    on disk but the scheduler must run the task again elsewhere.  Whichever
    worker gets there (a fixed one may be given too few tasks by the
    scheduler, and the test would prove nothing); the marker file, created
    exclusively, lets exactly one worker die, once."""

    idempotent = True

    def __init__(self, after, marker):
        self.after, self.marker = after, marker

    def setup(self, worker):
        self.done = 0

    def transition(self, key, start, finish, **kwargs):
        if finish == "memory" and str(key).startswith("hivox-voxelize"):
            self.done += 1
            if self.done >= self.after and not os.path.exists(self.marker):
                try:
                    os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                except FileExistsError:
                    return          # another worker is the one
                os._exit(1)


def test_batch_survives_a_killed_worker(client, meshes, tmp_path):
    good, bad = meshes
    inputs = good[:5] + bad[:2] + good[5:] + bad[2:]
    marker = str(tmp_path / "killed")
    client.register_plugin(KillOnce(2, marker), name="kill-once")
    try:
        rows = batch.voxelize_many(inputs, tmp_path / "out", client=client, resolution=RES,
                                   progress=False, manifest="manifest.csv")
    finally:
        client.unregister_worker_plugin("kill-once")
    assert os.path.exists(marker), "the worker was never killed: the test proved nothing"

    assert [r["input"] for r in rows] == inputs
    by_input = {r["input"]: r for r in rows}
    for path in good:
        r = by_input[path]
        assert r["status"] == "ok", r
        assert r["error"] == "" and r["triangles"] > 0 and r["seconds"] >= 0
        grid = load_npz(r["output"])
        assert grid == expected_grid(client, path)
        assert r["voxels"] == grid.count() > 0
    for path in bad:
        r = by_input[path]
        assert r["status"] == "error" and r["error"], r
        assert not os.path.exists(r["output"])
    assert "finite" in by_input[bad[1]]["error"]
    assert "missing.obj" in by_input[bad[3]]["error"]
    # exactly one output per good input, no temporary file of the dead worker
    out = tmp_path / "out"
    expected = sorted(os.path.relpath(by_input[p]["output"], out) for p in good) + ["manifest.csv"]
    assert listing(out) == expected
    # the manifest on disk says the same as the returned rows
    saved = batch.read_manifest(out / "manifest.csv")
    assert [(r["input"], r["status"], r["voxels"]) for r in saved] == \
        [(r["input"], r["status"], r["voxels"]) for r in rows]


def test_skip_existing_resumes_to_the_uninterrupted_result(client, meshes, tmp_path):
    good, bad = meshes
    inputs = good + bad
    full = tmp_path / "full"
    batch.voxelize_many(inputs, full, client=client, resolution=RES, progress=False, chunk=3)

    part = tmp_path / "part"
    # "interrupted": only the first half ran, one output was lost, and a dead
    # writer left a temporary file behind
    batch.voxelize_many(inputs[:6], part, client=client, resolution=RES, progress=False)
    lost = batch.output_paths(inputs, part, "npz")[2]
    os.unlink(lost)
    kept = batch.output_paths(inputs, part, "npz")[0]
    stale = os.path.join(os.path.dirname(kept), "." + os.path.basename(kept) + ".abcd1234.tmp")  # mkstemp's pattern
    open(stale, "wb").write(b"partial")
    before = os.stat(kept).st_mtime_ns

    rows = batch.voxelize_many(inputs, part, client=client, resolution=RES, progress=False,
                               skip_existing=True)
    assert listing(part) == listing(full)
    for rel in listing(full):
        if rel.endswith(".npz"):
            assert (part / rel).read_bytes() == (full / rel).read_bytes(), rel
    assert os.stat(kept).st_mtime_ns == before, "an existing output was rewritten"
    status = {r["input"]: r["status"] for r in rows}
    assert [status[p] for p in inputs[:6] if p != inputs[2]] == ["skipped"] * 5
    assert status[inputs[2]] == "ok"
    assert all(status[p] == "error" for p in bad)
    # stats of skipped inputs are carried over from the earlier manifest
    assert rows[0]["voxels"] == load_npz(kept).count()


def test_output_names_mirror_input_folders(tmp_path):
    a = tmp_path / "in" / "x" / "model.obj"
    b = tmp_path / "in" / "y" / "model.obj"
    outs = batch.output_paths([a, b], tmp_path / "out", "npz")
    assert outs == [str(tmp_path / "out" / "x" / "model.npz"), str(tmp_path / "out" / "y" / "model.npz")]
    with pytest.raises(ValueError, match="would both write"):
        batch.output_paths([a, tmp_path / "in" / "x" / "model.stl"], tmp_path / "out", "npz")


def test_bad_arguments_fail_before_running(tmp_path):
    with pytest.raises(TypeError, match="`inputs`"):
        batch.voxelize_many("one.obj", tmp_path)
    with pytest.raises(ValueError, match="`inputs` is empty"):
        batch.voxelize_many([], tmp_path)
    with pytest.raises(ValueError, match="`method`"):
        batch.voxelize_many(["a.obj"], tmp_path, method="nope")
    with pytest.raises(ValueError, match="`resolution`"):
        batch.voxelize_many(["a.obj"], tmp_path, resolution=0)
    with pytest.raises(ValueError, match="`chunk`"):
        batch.voxelize_many(["a.obj"], tmp_path, chunk=0)
    with pytest.raises(ValueError, match="at most one of"):
        batch.voxelize_many(["a.obj"], tmp_path, workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="`resources` needs a Dask cluster"):
        batch.voxelize_many(["a.obj"], tmp_path, resources={"GPU": 1})
    with pytest.raises(ValueError, match="`device`"):
        batch.voxelize_many(["a.obj"], tmp_path, device="tpu")
    with pytest.raises(ValueError, match="`fill`"):
        batch.voxelize_many(["a.obj"], tmp_path, fill="solid")
    with pytest.raises(ValueError, match="`lattice`"):
        batch.voxelize_many(["a.obj"], tmp_path, lattice="blender")
    # outputs that would replace an input: planned names and existing files
    mesh = tmp_path / "in" / "m.obj"
    with pytest.raises(ValueError, match="`out_dir`: the output .*m.obj is the input"):
        batch.voxelize_many([mesh], tmp_path / "in", format="obj")
    mesh.parent.mkdir()
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    os.link(mesh, tmp_path / "in" / "hard.npz")
    with pytest.raises(ValueError, match="`outputs`: the output .*hard.npz is the input"):
        batch.voxelize_many([mesh], tmp_path, outputs=[tmp_path / "in" / "hard.npz"])
    assert mesh.read_text().startswith("v 0 0 0")
    os.unlink(tmp_path / "in" / "hard.npz")
    os.unlink(mesh)
    os.rmdir(mesh.parent)
    assert not os.listdir(tmp_path)


def test_fill_and_lattice_reach_every_input(meshes, tmp_path):
    """In this process (no cluster): each output is hivox.voxelize's grid with
    the same fill and lattice, a solid (more voxels than the surface)."""
    good = meshes[0][:3]
    rows = batch.voxelize_many(good, tmp_path, pitch=0.15, fill="flood", lattice="open3d",
                               progress=False, manifest=None)
    assert [r["status"] for r in rows] == ["ok"] * 3
    for path, row in zip(good, rows):
        solid = hivox.voxelize(path, pitch=0.15, fill="flood", lattice="open3d")
        assert load_npz(row["output"]) == solid
        assert solid.count() > hivox.voxelize(path, pitch=0.15, lattice="open3d").count()


def test_cuda_batch_on_cpu_workers_is_refused(client, tmp_path):
    # tasks asking for GPU=1 on a cluster without GPU workers would wait forever
    with pytest.raises(ValueError, match="GPU=1"):
        batch.voxelize_many(["a.obj"], tmp_path, client=client, device="cuda", progress=False)


# ------------------------------------------------------------------ GPU pinning

def test_task_resources():
    assert batch.task_resources("cuda:0") == {"GPU": 1}
    assert batch.task_resources("cpu") is None
    assert batch.task_resources("cpu", {"GPU": 1}) == {"GPU": 1}
    with pytest.raises(ValueError, match="`resources`"):
        batch.task_resources("cpu", {"GPU": -1})


def test_visible_gpus_follow_cuda_visible_devices(monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3,GPU-1234")
    assert batch.visible_gpus() == ["3", "GPU-1234"]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    assert batch.visible_gpus() == []
    with pytest.raises(ValueError, match="no GPU found"):
        batch.local_gpu_cluster()
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4")
    with pytest.raises(ValueError, match="only 1 GPUs are visible"):
        batch.local_gpu_cluster(2)


def test_gpu_worker_specs_pin_one_card_each():
    specs = batch.gpu_worker_specs(["0", "1"])
    assert sorted(specs) == ["gpu-0", "gpu-1"]
    for g in ("0", "1"):
        opts = specs[f"gpu-{g}"]["options"]
        assert opts["env"]["CUDA_VISIBLE_DEVICES"] == g
        assert opts["resources"] == {"GPU": 1} and opts["nthreads"] == 1


def _pinned_task(seconds):
    import time
    t0 = time.monotonic()
    time.sleep(seconds)
    return os.getenv("CUDA_VISIBLE_DEVICES"), t0, time.monotonic()


def test_gpu_workers_are_pinned_and_share_the_batch(meshes, tmp_path):
    """Two fake GPUs: each worker sees only its own CUDA_VISIBLE_DEVICES and
    offers GPU=1, so tasks asking for GPU=1 never share a card and spread over
    both; a batch's tasks ask for it and record the card they ran on.  (No
    voxelizing here: inputs that fail before any kernel keep this test free
    of Numba compiles; the CPU-cluster tests above voxelize for real.)"""
    _, bad = meshes
    with batch.local_gpu_cluster(gpu_ids=["3", "5"], memory_limit="1GiB") as cluster, \
            distributed.Client(cluster) as cl:
        seen = cl.run(os.getenv, "CUDA_VISIBLE_DEVICES")
        info = cl.scheduler_info()["workers"]
        names = {addr: str(w["name"]) for addr, w in info.items()}
        assert {names[a]: v for a, v in seen.items()} == {"gpu-3": "3", "gpu-5": "5"}
        assert all(w["resources"] == {"GPU": 1} for w in info.values())

        spans = cl.gather([cl.submit(_pinned_task, 0.3, resources={"GPU": 1}, pure=False)
                           for _ in range(6)])
        assert {g for g, _, _ in spans} == {"3", "5"}
        for g in ("3", "5"):
            mine = sorted((a, b) for gg, a, b in spans if gg == g)
            assert all(b0 <= a1 for (_, b0), (a1, _) in zip(mine, mine[1:])), "two tasks shared a card"

        inputs = [bad[0], bad[3]] * 3
        inputs = [f"{p[:-4]}{n}{p[-4:]}" for n, p in enumerate(inputs)]   # distinct outputs
        rows = batch.voxelize_many(inputs, tmp_path / "out", client=cl, resources={"GPU": 1},
                                   progress=False)
    assert [r["status"] for r in rows] == ["error"] * len(inputs)
    assert all(r["worker"] == f"gpu-{r['gpu']}" for r in rows)


# ------------------------------------------------------------------ the CLI

def test_cli_routes_to_the_cluster(client, meshes, tmp_path, capsys):
    from hivox.cli import main
    good, bad = meshes
    out = tmp_path / "cli"
    address = client.scheduler.address
    rc = main(["voxelize", *good[:3], bad[1], "--out-dir", str(out), "-r", str(RES),
               "--scheduler", address, "--no-progress"])
    assert rc == 1, "a failed input must make the exit code non-zero"
    captured = capsys.readouterr()
    assert "4 inputs: 3 voxelized, 0 skipped, 1 failed" in captured.out
    assert "nan.obj" in captured.err
    for path in good[:3]:
        name = os.path.splitext(os.path.basename(path))[0] + ".npz"
        assert load_npz(out / name) == expected_grid(client, path)
    rows = batch.read_manifest(next(p for p in out.iterdir() if p.name.startswith("manifest")))
    assert [r["status"] for r in rows] == ["ok", "ok", "ok", "error"]
    rc = main(["voxelize", *good[:3], "--out-dir", str(out), "-r", str(RES), "--scheduler", address,
               "--no-progress", "--skip-existing"])
    assert rc == 0 and "3 skipped" in capsys.readouterr().out


def test_cli_dask_usage_errors(tmp_path):
    from hivox.cli import main
    assert main(["voxelize", "--scene", "knot", "--out-dir", str(tmp_path), "--workers", "2"]) == 2
    assert main(["voxelize", "a.obj", "--out-dir", str(tmp_path), "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert main(["voxelize", "a.obj", "--out-dir", str(tmp_path), "--workers", "0"]) == 2
