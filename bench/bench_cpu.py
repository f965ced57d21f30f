"""CPU benchmark: voxelization of the paper's three scenes per method
at 128^3, 256^3, 512^3, hierarchy construction, and trimesh's ``voxelized``
(methods "subdivide" and "ray") on the same scenes in the same run, and with
``--peer-exe`` cuda_voxelizer's OpenMP CPU mode (``-cpu``, built into the
git-ignored ``.peers/`` by ``../shared/tools/build-cuda-voxelizer.sh``).

Every timing: warm-up (JIT compile excluded, reported separately), then the
median of ``--repeat`` runs.  trimesh gets a fresh ``Trimesh`` per run (its ray
acceleration structure is part of voxelizing a new or moved mesh), fewer
repeats when slow, and a time budget per case (skipped beyond it, reported).

    python bench/bench_cpu.py [--quick] [--json out.json] [--peer-exe .peers/cuda_voxelizer]
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import machine, write_json  # noqa: E402
import hivox  # noqa: E402
from hivox.hierarchy import Hierarchy  # noqa: E402

METHODS = ("conservative", "paper", "single-axis")


def median_time(fn, repeat, warmup=1, budget=None):
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        if budget is not None and time.perf_counter() - start > budget:
            break
    return statistics.median(times), len(times)


def scene(name):
    if name == "tree":
        v, f, uv, tex = hivox.scenes.tree(return_texture=True)
        return v, f, uv, tex
    v, f = hivox.scenes.load(name)
    return v, f, None, None


def bench_hivox(name, v, f, uv, tex, res, repeat, results):
    for method in METHODS:
        kw = {}
        if tex is not None and method != "conservative":
            kw = dict(uv=uv, texture=tex)  # the paper's alpha-tested leaves
        t0 = time.perf_counter()
        g = hivox.voxelize(v, f, resolution=res, method=method, **kw)
        first = time.perf_counter() - t0
        med, n = median_time(lambda: hivox.voxelize(v, f, resolution=res, method=method, **kw),
                             repeat, warmup=1)
        results.append(dict(tool="hivox", scene=name, resolution=res, method=method,
                            alpha=bool(kw), ms=med * 1e3, runs=n, first_call_ms=first * 1e3,
                            voxels=g.count()))
        print(f"  hivox {method:>12s} {name:>7s} {res:4d}^3  {med * 1e3:9.2f} ms  "
              f"({g.count()} voxels{', alpha' if kw else ''})", flush=True)
    g = hivox.voxelize(v, f, resolution=res)
    med, n = median_time(lambda: Hierarchy.build(g), repeat)
    h = Hierarchy.build(g)
    med_re, _ = median_time(h.rebuild, repeat)
    results.append(dict(tool="hivox", scene=name, resolution=res, method="hierarchy-build",
                        ms=med * 1e3, runs=n))
    results.append(dict(tool="hivox", scene=name, resolution=res, method="hierarchy-rebuild",
                        ms=med_re * 1e3, runs=n))
    print(f"  hivox    hierarchy {name:>7s} {res:4d}^3  {med * 1e3:9.2f} ms build, "
          f"{med_re * 1e3:.2f} ms rebuild in place", flush=True)


def bench_fixed(res, repeat, results):
    """The call's cost that does not follow the triangles: one triangle into
    a res^3 grid (input checks, placement, the memory checks, the grid's
    allocation and clear, the parallel launches)."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2]])
    med, n = median_time(lambda: hivox.voxelize(v, f, resolution=res), repeat, warmup=3)
    results.append(dict(tool="hivox", scene="one-triangle", resolution=res,
                        method="conservative", ms=med * 1e3, runs=n))
    print(f"  hivox conservative  one triangle {res:4d}^3  {med * 1e3:9.3f} ms  (the fixed cost)",
          flush=True)


def bench_trimesh(name, v, f, res, repeat, budget, results, methods=("subdivide", "ray")):
    try:
        import trimesh
    except ImportError:
        print("  trimesh not installed: peer skipped")
        return
    pitch = float((v.max(axis=0) - v.min(axis=0)).max()) / res
    for method in methods:
        def run():
            m = trimesh.Trimesh(v, f, process=False)
            return m.voxelized(pitch, method=method)
        t0 = time.perf_counter()
        try:
            vg = run()
        except Exception as exc:  # noqa: BLE001 - report the peer's failure
            print(f"  trimesh {method:>10s} {name:>7s} {res:4d}^3  failed: {exc}")
            results.append(dict(tool="trimesh", scene=name, resolution=res, method=method,
                                error=str(exc)))
            continue
        once = time.perf_counter() - t0
        if once > budget:
            med, n = once, 1
        else:
            med, n = median_time(run, max(1, min(repeat, int(budget / max(once, 1e-3)))), warmup=0)
        results.append(dict(tool="trimesh", scene=name, resolution=res, method=method,
                            ms=med * 1e3, runs=n, voxels=int(vg.filled_count)))
        print(f"  trimesh {method:>10s} {name:>7s} {res:4d}^3  {med * 1e3:9.2f} ms  "
              f"({int(vg.filled_count)} voxels, {n} runs)", flush=True)


def bench_cuda_voxelizer(exe, name, v, f, res, repeat, results):
    """cuda_voxelizer -cpu: its own printed voxelization time (file reading and
    writing excluded), median of ``repeat`` processes."""
    import peer_cuda_voxelizer as cv
    row = cv.time_peer(exe, {name: (v, f)}, [res], repeat, cpu=True, log=lambda *a: None)[0]
    results.append(dict(tool="cuda_voxelizer", scene=name, resolution=res, method="cpu",
                        ms=row["ms"], runs=len(row["runs_ms"]), runs_ms=row["runs_ms"]))
    print(f"  cuda_voxelizer   -cpu {name:>7s} {res:4d}^3  {row['ms']:9.2f} ms  "
          f"(runs {', '.join(f'{t:.1f}' for t in row['runs_ms'])})", flush=True)


def ratios(results):
    rows = []
    for r in results:
        if r["tool"] == "hivox" or "ms" not in r:
            continue
        for h in results:
            if (h["tool"] == "hivox" and h["scene"] == r["scene"] and h["resolution"] == r["resolution"]
                    and h["method"] == "conservative"):
                rows.append(dict(scene=r["scene"], resolution=r["resolution"], peer=f"{r['tool']}-{r['method']}",
                                 speedup=r["ms"] / h["ms"]))
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes, few repeats (smoke run)")
    p.add_argument("--repeat", type=int, default=15)
    p.add_argument("--resolutions", type=int, nargs="+", default=[128, 256, 512])
    p.add_argument("--scenes", nargs="*", default=["spheres", "knot", "tree"],
                   help="scenes to time (none: only --fixed)")
    p.add_argument("--no-peers", action="store_true")
    p.add_argument("--peer-budget", type=float, default=60.0, help="seconds per trimesh case")
    p.add_argument("--peer-resolutions", type=int, nargs="+", default=None,
                   help="resolutions at which trimesh runs (default: all)")
    p.add_argument("--peer-methods", nargs="+", default=["subdivide", "ray"],
                   choices=["subdivide", "ray"], help="trimesh voxelized() methods to time")
    p.add_argument("--peer-exe", default=None,
                   help="a cuda_voxelizer executable: time its -cpu mode in the same run")
    p.add_argument("--peer-repeat", type=int, default=3, help="cuda_voxelizer processes per case")
    p.add_argument("--fixed", action="store_true",
                   help="also time one triangle per resolution (the per-call fixed cost)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    if args.quick:
        args.resolutions, args.repeat, args.peer_budget = [64], 3, 10.0
    info = machine()
    print(f"hivox {hivox.__version__} CPU benchmark on {info['cpu']} ({info['threads']} threads)")
    t0 = time.perf_counter()
    v, f = hivox.scenes.knot()
    hivox.voxelize(v, f, resolution=32)
    print(f"JIT warm-up (first call in this process): {time.perf_counter() - t0:.2f} s")
    results = []
    if args.fixed:
        for res in args.resolutions:
            bench_fixed(res, max(args.repeat, 30), results)
    for name in args.scenes:
        v, f, uv, tex = scene(name)
        print(f"{name}: {len(f)} triangles")
        for res in args.resolutions:
            bench_hivox(name, v, f, uv, tex, res, args.repeat, results)
            if not args.no_peers and (args.peer_resolutions is None or res in args.peer_resolutions):
                bench_trimesh(name, v, f, res, 3, args.peer_budget, results, args.peer_methods)
            if args.peer_exe:
                bench_cuda_voxelizer(args.peer_exe, name, v, f, res, args.peer_repeat, results)
    rr = ratios(results)
    if rr:
        print("\nspeed-up of hivox conservative over the peers (same run):")
        for r in rr:
            print(f"  {r['scene']:>7s} {r['resolution']:4d}^3  {r['peer']:>18s}  {r['speedup']:8.1f}x")
    if args.json:
        write_json(args.json, dict(machine=info, results=results, ratios=rr))
    return 0


if __name__ == "__main__":
    sys.exit(main())
