"""Benchmark of grids larger than memory: the paper's tree voxelized
tile by tile into a local Zarr store at 4096^3 and 8192^3 on this machine's
CPU (time, bytes written, non-empty tile fraction), beside the in-memory
voxelizer at 2048^3 (and the tiled path at 2048^3, to show its overhead).

Every timing excludes the JIT compile (a small warm-up run first).  The
in-memory case is the median of ``--repeat`` runs; a tiled run of a large
grid is one run (it is minutes), smaller tiled grids use ``--repeat``.  With
``--check`` the 2048^3 tiled grid is compared word for word with the
in-memory one (needs 2 x 1 GiB).

    python bench/bench_tiled.py --quick                  # 256^3/512^3, a minute
    python bench/bench_tiled.py --json tiled.json        # 2048^3 memory, 4096^3 + 8192^3 tiled
    python bench/bench_tiled.py --sizes 4096 --workers 2 # tiles on a 2-worker LocalCluster

Needs about 2.5 GiB of memory for the 2048^3 in-memory grid, one tile per
worker for the tiled ones, and free disk for the store (``--store-dir``,
default a temporary folder, removed afterwards unless ``--keep``).
"""

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import machine, write_json  # noqa: E402
import hivox  # noqa: E402
from hivox.scale import tiled  # noqa: E402


def du(path):
    total = 0
    for folder, _, files in os.walk(path):
        for name in files:
            total += os.path.getsize(os.path.join(folder, name))
    return total


def human(n):
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}"
        n /= 1024.0


def run_tiled(v, f, res, tile, method, store, client, pyramids, repeat):
    times = []
    for _ in range(repeat):
        shutil.rmtree(store, ignore_errors=True)
        t0 = time.perf_counter()
        tg = tiled.voxelize_tiled(v, f, resolution=res, tile=tile, store=store, method=method,
                                  client=client, pyramids=pyramids, progress=res >= 4096)
        times.append(time.perf_counter() - t0)
    nt = tg.tile_voxels.size
    nonempty = int(np.count_nonzero(tg.tile_voxels))
    return tg, dict(kind="tiled", resolution=res, tile=list(tg.tile), method=method,
                    pyramids=pyramids, seconds=statistics.median(times), runs=len(times),
                    voxels=tg.count(), bytes_written=du(store), words_bytes=tg.nbytes,
                    tiles=nt, nonempty_tiles=nonempty, nonempty_fraction=nonempty / nt,
                    workers=0 if client is None else len(client.scheduler_info()["workers"]))


def _warm_worker(v, f, tmp, method):
    """Compile the tile kernels in a worker, into a store of its own (two
    workers writing one store would race)."""
    tiled.voxelize_tiled(v, f, resolution=64, tile=32, method=method, overwrite=True,
                         store=os.path.join(tmp, f"warm-worker-{os.getpid()}.zarr"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (CI smoke run)")
    ap.add_argument("--sizes", type=int, nargs="+", default=None, help="tiled sizes (default 4096 8192)")
    ap.add_argument("--memory-size", type=int, default=None, help="in-memory size (default 2048)")
    ap.add_argument("--tile", type=int, default=256)
    ap.add_argument("--method", default="conservative", choices=["conservative", "paper", "single-axis"])
    ap.add_argument("--no-pyramids", action="store_true", help="store the words only")
    ap.add_argument("--workers", type=int, default=0, help="tiles on a LocalCluster of N workers")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--store-dir", default=None)
    ap.add_argument("--keep", action="store_true", help="keep the stores")
    ap.add_argument("--check", action="store_true", help="compare tiled and in-memory words")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    sizes = args.sizes or ([256, 512] if args.quick else [4096, 8192])
    mem = args.memory_size or (256 if args.quick else 2048)
    tile = 64 if args.quick and args.tile == 256 else args.tile

    v, f = hivox.scenes.tree()
    info = dict(machine=machine(), scene="tree", triangles=int(f.shape[0]), results=[])
    print(f"tree: {f.shape[0]} triangles; {info['machine']}")

    t0 = time.perf_counter()   # warm-up: compile every kernel once
    hivox.voxelize(v, f, resolution=64, method=args.method)
    tmp = tempfile.mkdtemp(prefix="hivox-bench-tiled-", dir=args.store_dir)
    tiled.voxelize_tiled(v, f, resolution=64, tile=32, store=os.path.join(tmp, "warm.zarr"),
                         method=args.method)
    info["compile_seconds"] = time.perf_counter() - t0

    client = cluster = None
    if args.workers:
        from hivox.scale.batch import local_cpu_cluster
        import distributed
        cluster = local_cpu_cluster(args.workers)
        client = distributed.Client(cluster)
        client.run(_warm_worker, v, f, tmp, args.method)
    try:
        times = []
        g = None
        for _ in range(args.repeat):
            del g
            t = time.perf_counter()
            g = hivox.voxelize(v, f, resolution=mem, method=args.method)
            times.append(time.perf_counter() - t)
        row = dict(kind="memory", resolution=mem, method=args.method,
                   seconds=statistics.median(times), runs=len(times), voxels=g.count(),
                   words_bytes=g.nbytes)
        info["results"].append(row)
        print(f"memory {mem}^3: {row['seconds']:.2f} s, {row['voxels']} voxels, {human(g.nbytes)} of words")

        store = os.path.join(tmp, f"tree-{mem}.zarr")
        tg, row = run_tiled(v, f, mem, tile, args.method, store, client, not args.no_pyramids,
                            args.repeat)
        if args.check:
            row["identical"] = bool(np.array_equal(tg.to_grid().words, g.words))
        del g
        info["results"].append(row)
        print(f"tiled  {mem}^3: {row['seconds']:.2f} s, {human(row['bytes_written'])} written, "
              f"{row['nonempty_fraction']:.1%} of {row['tiles']} tiles non-empty"
              + (f", identical={row['identical']}" if "identical" in row else ""))

        for res in sizes:
            store = os.path.join(tmp, f"tree-{res}.zarr")
            _, row = run_tiled(v, f, res, tile, args.method, store, client, not args.no_pyramids,
                               1 if res >= 4096 else args.repeat)
            info["results"].append(row)
            print(f"tiled  {res}^3: {row['seconds']:.1f} s, {row['voxels']} voxels, "
                  f"{human(row['bytes_written'])} written ({human(row['words_bytes'])} of words "
                  f"in memory), {row['nonempty_fraction']:.1%} of {row['tiles']} tiles non-empty")
            if not args.keep:
                shutil.rmtree(store, ignore_errors=True)
    finally:
        if client is not None:
            client.close()
            cluster.close()
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        write_json(args.json, info, indent=2)
    return info


if __name__ == "__main__":
    main()
