"""Benchmark of datasets on Dask: a batch of generated meshes
voxelized by :func:`hivox.batch.voxelize_many` in this process (on the CPU,
and on the GPU when GPU rows are asked for), then on local Dask clusters of
1..N CPU workers and, when GPUs are visible, of 1..G GPU workers (one per
card, ``device="cuda"``; the cluster rows are skipped, with an install hint,
where dask.distributed is missing).  Reports wall time, meshes per
second, the speed-up over one worker and each worker's share of the tasks and
of the task time (from the task stream).

Every cluster is warmed first (each worker compiles or loads the kernels on a
small batch) so the timed batch excludes the JIT compile; each timing is the
median of ``--repeat`` batches into a fresh output folder.

    python bench/bench_batch.py --quick
    python bench/bench_batch.py --meshes 400 -r 128 --workers 1 2 --json batch.json
    python bench/bench_batch.py --gpus 1 2 4 8 -r 256 --json batch_gpu.json   # GPU workers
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

from _common import write_json  # noqa: E402
import hivox  # noqa: E402
from hivox import batch  # noqa: E402


def write_meshes(folder, n, seed=0, size="medium"):
    """``n`` meshes of a few thousand triangles (torus knots, spheres, boxes,
    capsules) under random rotations and scales, as .obj / .stl / .ply."""
    import trimesh
    rng = np.random.default_rng(seed)
    paths = []
    scale = {"small": 0.5, "medium": 1.0, "large": 2.0}[size]
    for i in range(n):
        kind = i % 4
        if kind == 0:
            v, f = hivox.scenes.knot(segments=int(rng.integers(120, 300) * scale),
                                     sides=int(rng.integers(12, 32)),
                                     p=2, q=int(rng.choice([3, 5])))
            m = trimesh.Trimesh(v, f, process=False)
        elif kind == 1:
            m = trimesh.creation.icosphere(subdivisions=int(3 + (scale > 1)))
        elif kind == 2:
            m = trimesh.creation.box(extents=rng.uniform(0.2, 2.0, 3))
            m = m.subdivide().subdivide()
        else:
            m = trimesh.creation.capsule(height=float(rng.uniform(0.5, 2)), radius=0.3,
                                         count=[int(32 * scale), int(32 * scale)])
        m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
        m.apply_scale(float(rng.uniform(0.5, 2.0)))
        sub = os.path.join(folder, f"part{i % 8}")
        os.makedirs(sub, exist_ok=True)
        path = os.path.join(sub, f"mesh{i:05d}.{('obj', 'stl', 'ply')[i % 3]}")
        m.export(path)
        paths.append(path)
    return paths


def shares(task_stream, prefix="hivox-voxelize"):
    """Per worker: tasks run and seconds of compute, from a task stream."""
    per = {}
    for rec in task_stream:
        if not str(rec.get("key", "")).startswith(prefix):
            continue
        w = rec["worker"]
        sec = sum(s["stop"] - s["start"] for s in rec.get("startstops", ())
                  if s.get("action") == "compute")
        tasks, seconds = per.get(w, (0, 0.0))
        per[w] = (tasks + 1, seconds + sec)
    total = sum(s for _, s in per.values()) or 1.0
    return {w: dict(tasks=t, seconds=s, share=s / total) for w, (t, s) in sorted(per.items())}


def run_local(inputs, warm, out_root, opts, repeat):
    """The batch in this process (``voxelize_many`` without a client), warmed
    first: the median of ``repeat`` batches."""
    dev = opts.get("device", "cpu")
    batch.voxelize_many(warm, os.path.join(out_root, f"warm-local-{dev}"), progress=False,
                        manifest=None, **opts)
    times = []
    for r in range(repeat):
        out = os.path.join(out_root, f"local-{dev}-{r}")
        t0 = time.perf_counter()
        batch.voxelize_many(inputs, out, progress=False, manifest=None, **opts)
        times.append(time.perf_counter() - t0)
        shutil.rmtree(out, ignore_errors=True)
    return dict(kind="in-process", device=dev, workers=0, seconds=statistics.median(times),
                meshes_per_s=len(inputs) / statistics.median(times))


def run_cluster(cluster_factory, n, inputs, warm, out_root, opts, repeat, label):
    import distributed
    with cluster_factory(n) as cluster, distributed.Client(cluster) as client:
        client.wait_for_workers(n)
        names = {a: str(w["name"]) for a, w in client.scheduler_info()["workers"].items()}
        batch.voxelize_many(warm, os.path.join(out_root, "warm"), client=client, chunk=1,
                            progress=False, manifest=None, **opts)   # compile on every worker
        times, per = [], {}
        for r in range(repeat):
            out = os.path.join(out_root, f"{label}-{n}-{r}")
            with distributed.get_task_stream(client) as ts:
                t0 = time.perf_counter()
                rows = batch.voxelize_many(inputs, out, client=client, progress=False,
                                           manifest=None, **opts)
                times.append(time.perf_counter() - t0)
            per = shares(ts.data)
            shutil.rmtree(out, ignore_errors=True)
        failed = sum(r["status"] == "error" for r in rows)
        return dict(kind=label, workers=n, seconds=statistics.median(times), runs=len(times),
                    meshes_per_s=len(inputs) / statistics.median(times), failed=failed,
                    share={names.get(w, w): s for w, s in per.items()})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--meshes", type=int, default=200)
    ap.add_argument("-r", "--resolution", type=int, default=128)
    ap.add_argument("--method", default="conservative")
    ap.add_argument("--workers", type=int, nargs="*", default=None,
                    help="CPU cluster sizes (default 1 .. cores)")
    ap.add_argument("--gpus", type=int, nargs="*", default=None,
                    help="GPU cluster sizes (default 1 .. visible GPUs; none without GPUs)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep-meshes", default=None, help="folder to write (or reuse) the meshes in")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.meshes, args.resolution, args.repeat = min(args.meshes, 24), min(args.resolution, 32), 1
    cores = os.cpu_count() or 1
    workers = args.workers if args.workers is not None else (
        [1, 2] if args.quick else sorted({1, 2, max(1, cores // 2), cores}))
    gpus_visible = batch.visible_gpus()
    gpus = args.gpus if args.gpus is not None else list(range(1, len(gpus_visible) + 1))
    # speed-ups are over one worker: always time it first
    workers = [1] + [n for n in workers if n != 1]
    gpus = ([1] + [n for n in gpus if n != 1]) if gpus else []

    tmp = tempfile.mkdtemp(prefix="hivox-bench-batch-")
    mesh_dir = args.keep_meshes or os.path.join(tmp, "meshes")
    try:
        inputs = write_meshes(mesh_dir, args.meshes)
        warm = write_meshes(os.path.join(tmp, "warm-meshes"), 8, seed=1, size="small")
        import trimesh
        tris = sum(len(trimesh.load(p, process=False).faces) for p in inputs[:50])
        info = dict(meshes=len(inputs), mean_triangles=tris / min(50, len(inputs)),
                    resolution=args.resolution, method=args.method, cores=cores,
                    gpus=gpus_visible, results=[])
        print(f"{len(inputs)} meshes (~{info['mean_triangles']:.0f} triangles each), "
              f"{args.resolution}^3, {cores} cores, GPUs: {gpus_visible or 'none'}")
        opts = dict(resolution=args.resolution, method=args.method)

        for dev in ["cpu"] + (["cuda"] if gpus else []):
            row = run_local(inputs, warm, tmp, dict(opts, device=dev), args.repeat)
            info["results"].append(row)
            print(f"in process, {dev:4s}: {row['seconds']:.2f} s, {row['meshes_per_s']:.1f} meshes/s")
        try:
            import distributed  # noqa: F401
        except ImportError:
            print("no dask.distributed here (pip install 'hivox[dask]'): the cluster rows are skipped")
            workers, gpus = [], []

        def report(row, base):
            row["speedup"] = base / row["seconds"]
            row["efficiency"] = row["speedup"] / row["workers"]
            info["results"].append(row)
            share = ", ".join(f"{w}: {s['tasks']} tasks {s['share']:.0%}" for w, s in row["share"].items())
            print(f"{row['kind']:4s} x {row['workers']:2d} workers: {row['seconds']:.2f} s, "
                  f"{row['meshes_per_s']:.1f} meshes/s, speed-up {row['speedup']:.2f} "
                  f"({row['efficiency']:.0%} of linear); {share}")

        base = None
        for n in workers:
            row = run_cluster(batch.local_cpu_cluster, n, inputs, warm, tmp, opts, args.repeat, "cpu")
            base = base or row["seconds"]
            report(row, base)
        base = None
        for n in gpus:
            row = run_cluster(lambda k: batch.local_gpu_cluster(k), n, inputs, warm, tmp,
                              dict(opts, device="cuda"), args.repeat, "gpu")
            base = base or row["seconds"]
            report(row, base)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        write_json(args.json, info, indent=2)
    return info


if __name__ == "__main__":
    main()
