"""Benchmark of several GPUs of one host: in ONE call, the dataset
batch and the tree at 4096^3 tiled, each on 1 GPU and on all N GPUs (one Dask
worker per card, pinned with CUDA_VISIBLE_DEVICES and the resource GPU=1),
reporting the speed-up, its fraction of linear (target: batch >= 0.8 x N) and
each GPU's share of the work (tasks and compute seconds, from Dask's task
stream), and checking that the N-GPU results equal the 1-GPU ones.

    python bench/bench_multigpu.py --json multigpu.json            # all visible GPUs
    python bench/bench_multigpu.py --gpus 4 --meshes 800 -r 256 --tiled 4096
    python bench/bench_multigpu.py --quick                        # small, any GPU count >= 1

Each cluster is warmed first (every worker compiles its kernels on a small
batch and a small tiled grid); timings exclude that.  The tiled stores go to
``--store-dir`` (default a temporary folder; 4096^3 of the tree writes a few
GiB) and are removed afterwards.
"""

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import write_json  # noqa: E402
import hivox  # noqa: E402
from hivox.scale import batch, tiled  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from bench_batch import shares, write_meshes  # noqa: E402


def gpu_names():
    import subprocess
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=index,name,memory.total", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [line.strip() for line in out.splitlines() if line.strip()]


def warm_worker(mesh, resolution, method, device):
    """Compile every kernel a task runs on this worker's own card."""
    import zarr
    hivox.voxelize(mesh, resolution=resolution, method=method, device=device)
    v, f = hivox.scenes.knot()
    tiled.voxelize_tiled(v, f, resolution=96, tile=32, method=method, device=device,
                         store=zarr.open_group(zarr.storage.MemoryStore(), mode="w"))
    return True


def run(n, inputs, warm, tree, args, tmp):
    import distributed
    res = {}
    with batch.local_gpu_cluster(gpu_ids=args.gpu_ids[:n]) as cluster, \
            distributed.Client(cluster) as client:
        client.wait_for_workers(n)
        names = {a: str(w["name"]) for a, w in client.scheduler_info()["workers"].items()}
        opts = dict(resolution=args.resolution, method=args.method, device=args.device,
                    resources={"GPU": 1})
        client.run(warm_worker, warm[0], args.resolution, args.method, args.device)   # on every worker at once
        v, f = tree

        out = os.path.join(tmp, f"batch-{n}")
        with distributed.get_task_stream(client) as ts:
            t0 = time.perf_counter()
            rows = batch.voxelize_many(inputs, out, client=client, progress=False, manifest=None, **opts)
            seconds = time.perf_counter() - t0
        res["batch"] = dict(gpus=n, seconds=seconds, meshes_per_s=len(inputs) / seconds,
                            failed=sum(r["status"] == "error" for r in rows),
                            share={names.get(w, w): s for w, s in shares(ts.data).items()})
        res["batch_out"] = out

        store = os.path.join(tmp, f"tree-{args.tiled}-{n}gpu.zarr")
        shutil.rmtree(store, ignore_errors=True)
        with distributed.get_task_stream(client) as ts:
            t0 = time.perf_counter()
            tg = tiled.voxelize_tiled(v, f, resolution=args.tiled, tile=args.tile, store=store,
                                      method=args.method, device=args.device, client=client,
                                      pyramids=not args.no_pyramids)
            seconds = time.perf_counter() - t0
        res["tiled"] = dict(gpus=n, resolution=args.tiled, tile=list(tg.tile), seconds=seconds,
                            voxels=tg.count(), nonempty_tiles=int(np.count_nonzero(tg.tile_voxels)),
                            tiles=int(tg.tile_voxels.size),
                            share={names.get(w, w): s for w, s in shares(ts.data, "hivox-tile").items()})
        res["tiled_store"] = store
    return res


def same_outputs(a, b):
    """Whether two batch output folders hold byte-identical files."""
    fa = sorted(os.path.relpath(os.path.join(d, f), a) for d, _, fs in os.walk(a) for f in fs)
    fb = sorted(os.path.relpath(os.path.join(d, f), b) for d, _, fs in os.walk(b) for f in fs)
    if fa != fb:
        return False
    for rel in fa:
        with open(os.path.join(a, rel), "rb") as x, open(os.path.join(b, rel), "rb") as y:
            if x.read() != y.read():
                return False
    return True


def same_tiles(a, b):
    ga, gb = tiled.open_tiled(a), tiled.open_tiled(b)
    if not np.array_equal(ga.tile_voxels, gb.tile_voxels):
        return False
    return all(np.array_equal(ga.tile_words(t), gb.tile_words(t)) for t in ga.nonempty_tiles())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--gpus", type=int, default=None, help="N (default: every visible GPU)")
    ap.add_argument("--meshes", type=int, default=400)
    ap.add_argument("-r", "--resolution", type=int, default=256, help="batch resolution")
    ap.add_argument("--tiled", type=int, default=4096, help="tiled tree resolution")
    ap.add_argument("--tile", type=int, default=256)
    ap.add_argument("--method", default="conservative")
    ap.add_argument("--no-pyramids", action="store_true")
    ap.add_argument("--store-dir", default=None)
    ap.add_argument("--device", default="cuda", help="cuda (default); cpu with --fake-gpus for a dry run")
    ap.add_argument("--fake-gpus", type=int, default=0,
                    help="dry run of this script without GPUs: N pinned workers voxelizing on the CPU")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.meshes, args.resolution, args.tiled, args.tile = 48, 64, 512, 128
    visible = [str(i) for i in range(args.fake_gpus)] if args.fake_gpus else batch.visible_gpus()
    args.gpu_ids = visible
    n = args.gpus or len(visible)
    if n < 1 or len(visible) < n:
        sys.exit(f"bench_multigpu: needs {max(n, 1)} GPUs, sees {len(visible)} ({visible})")
    if n == 1:
        print("bench_multigpu: only one GPU: timing 1 GPU only (no speed-up to report)")

    tmp = tempfile.mkdtemp(prefix="hivox-bench-multigpu-", dir=args.store_dir)
    info = dict(gpus=gpu_names(), n=n, meshes=args.meshes, resolution=args.resolution,
                tiled=args.tiled, tile=args.tile, method=args.method, cores=os.cpu_count())
    try:
        inputs = write_meshes(os.path.join(tmp, "meshes"), args.meshes)
        warm = write_meshes(os.path.join(tmp, "warm"), 2 * n, seed=1, size="small")
        tree = hivox.scenes.tree()
        print(f"{n} GPU(s): {info['gpus']}; {len(inputs)} meshes at {args.resolution}^3; "
              f"tree ({tree[1].shape[0]} triangles) at {args.tiled}^3 in {args.tile}^3 tiles")
        one = run(1, inputs, warm, tree, args, tmp)
        info["one"] = {k: one[k] for k in ("batch", "tiled")}
        if n > 1:
            many = run(n, inputs, warm, tree, args, tmp)
            info["many"] = {k: many[k] for k in ("batch", "tiled")}
            for part in ("batch", "tiled"):
                s = one[part]["seconds"] / many[part]["seconds"]
                info[f"{part}_speedup"] = s
                info[f"{part}_efficiency"] = s / n
            info["batch_identical"] = same_outputs(one["batch_out"], many["batch_out"])
            info["tiled_identical"] = same_tiles(one["tiled_store"], many["tiled_store"])
        for label in ("one", "many"):
            if label not in info:
                continue
            for part in ("batch", "tiled"):
                r = info[label][part]
                share = ", ".join(f"{w}: {s['tasks']} tasks, {s['share']:.0%}" for w, s in r["share"].items())
                print(f"{part:5s} on {r['gpus']} GPU(s): {r['seconds']:.2f} s; {share}")
        if n > 1:
            print(f"batch speed-up {info['batch_speedup']:.2f} on {n} GPUs "
                  f"({info['batch_efficiency']:.0%} of linear; target 80%), "
                  f"identical outputs: {info['batch_identical']}")
            print(f"tiled speed-up {info['tiled_speedup']:.2f} on {n} GPUs "
                  f"({info['tiled_efficiency']:.0%} of linear), identical tiles: {info['tiled_identical']}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        write_json(args.json, info, indent=2)
    return info


if __name__ == "__main__":
    main()
