"""GL benchmark: the paper's rasterizer pipeline (device="gl") on its
three scenes, per method and resolution, timed on the GPU with GL timer
queries (``ctx.query(time=True)`` around the clear and the draw of one
voxelization; the geometry stays in GPU buffers, as in a renderer).

Variants, for the paper's Table 1 and the writer comparison:
  exact / raster     sampling rule: the CPU's exact rule in the fragment shader
                     (default) or the rasterizer's own coverage and a float depth
  +empty-fs          the same draw with an empty fragment shader (Table 1,
                     "fragment processing disabled")
  +discard           rasterizer discard: vertex and geometry shaders only
  +logic-op          the paper's writer (logic-op OR into RGBA32UI targets and
                     a union pass) instead of imageAtomicOr into the words
  dilate / nv        conservative method: geometry-shader dilation, or
                     NV_conservative_raster (where the driver has it)
Also: the GPU OR pyramids (compute passes) and ``hivox.voxelize(...,
device="gl")`` end to end on the host clock (upload, draw, read back).

Every timing: warm-up runs, then the median (and min) of ``--repeat`` runs.

    python bench/bench_gl.py [--quick] [--json out.json] [--sizes 128 256 ...]
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

import hivox  # noqa: E402
from hivox import gl  # noqa: E402

METHODS = ("conservative", "paper", "single-axis")


def device():
    info = gl.info()
    return {"renderer": info["renderer"], "vendor": info["vendor"], "version": info["version"],
            "nv_conservative_raster": info["nv_conservative_raster"],
            "max_3d_texture": info["max_3d_texture"], "max_viewport": list(info["max_viewport"]),
            "python": platform.python_version(), "numpy": np.__version__}


MAIN_VARIANTS = ("nv", "dilate", "exact", "raster", "exact+empty-fs", "raster+empty-fs")


def variants(method, nv, only=None):
    """(label, voxelize_to_texture keywords) of the variants of a method
    (``only``: the labels to keep)."""
    out = _variants(method, nv)
    return [x for x in out if only is None or x[0] in only]


def _variants(method, nv):
    if method == "conservative":
        out = [("dilate", dict(conservative_raster="dilate")),
               ("dilate+empty-fs", dict(conservative_raster="dilate", empty_fragment=True))]
        if nv:
            out = [("nv", dict(conservative_raster="nv")),
                   ("nv+empty-fs", dict(conservative_raster="nv", empty_fragment=True))] + out
        return out + [("discard", dict(rasterizer_discard=True)),
                      ("logic-op", dict(writer="logic-op"))]
    return [("exact", dict(sampling="exact")),
            ("exact+empty-fs", dict(sampling="exact", empty_fragment=True)),
            ("exact+logic-op", dict(sampling="exact", writer="logic-op")),
            ("raster", dict(sampling="raster")),
            ("raster+empty-fs", dict(sampling="raster", empty_fragment=True)),
            ("raster+logic-op", dict(sampling="raster", writer="logic-op")),
            ("discard", dict(sampling="exact", rasterizer_discard=True))]


def gpu_times(fn, repeat, warmup, cap_s=None):
    """Median and min of the GPU times (ms; None where the driver gave no
    valid timer query, as Mesa's llvmpipe often does) and median of the
    host wall times (ms, glFinish before and after) of fn() -> (ns, s).
    With ``cap_s``, a first warm-up run longer than that is the only run."""
    for w in range(warmup):
        ns, s = fn()
        if w == 0 and cap_s is not None and s > cap_s:
            ms = ns / 1e6 if ns is not None else None
            return ms, ms, s * 1e3
    gpu, wall = [], []
    for _ in range(repeat):
        ns, s = fn()
        wall.append(s * 1e3)
        if ns is not None:
            gpu.append(ns / 1e6)
    ok = len(gpu) == repeat
    return (statistics.median(gpu) if ok else None, min(gpu) if ok else None,
            statistics.median(wall))


def fmt(ms):
    return f"{ms:9.3f}" if ms is not None else "      n/a"


def host_time(fn, repeat, warmup=1):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def load_scene(name):
    if name == "tree":
        return hivox.scenes.tree(return_texture=True)
    v, f = hivox.scenes.load(name)
    return v, f, None, None


def bench_scene(name, sizes, repeat, warmup, e2e_repeat, results, log, only=None, cap_s=None,
                save=None):
    v, f, uv, tex = load_scene(name)
    plain = gl.GLMesh(v, f)
    alpha = gl.GLMesh(v, f, uv=uv, texture=tex) if tex is not None else None
    nv = gl.info()["nv_conservative_raster"]
    ctx = gl.get_context()
    try:
        for res in sizes:
            grid = None
            for method in METHODS:
                mesh = alpha if (alpha is not None and method != "conservative") else plain
                for label, kw in variants(method, nv, only):
                    def run():
                        ctx.finish()
                        t = time.perf_counter()
                        gl.voxelize_to_texture(mesh, out=grid, method=method, timed=True, **kw)
                        ctx.finish()
                        return grid.gpu_time_ns, time.perf_counter() - t
                    if grid is None:
                        grid = gl.voxelize_to_texture(mesh, resolution=res, method=method, **kw)
                    med, best, wall = gpu_times(run, repeat, warmup, cap_s)
                    runs = 1 if cap_s is not None and wall > 1e3 * cap_s else repeat
                    count = grid.to_bitgrid().count()
                    row = dict(scene=name, triangles=int(len(f)), resolution=res, method=method,
                               variant=label, alpha=mesh is alpha, gpu_ms=med, gpu_min_ms=best,
                               wall_ms=wall, runs=runs, voxels=int(count))
                    results.append(row)
                    log(f"{name:8s} {res:5d}^3 {method:12s} {label:17s} gpu {fmt(med)} ms "
                        f"(min {fmt(best)})  wall {wall:9.3f} ms  {count:>11,d} voxels"
                        + (" (one run: over the cap)" if runs == 1 else ""))
                if not e2e_repeat:
                    continue
                # end to end on the host: hivox.voxelize(..., device="gl") (upload, draw, read back)
                kw_host = dict(uv=uv, texture=tex) if (tex is not None and method != "conservative") else {}
                ms = host_time(lambda: hivox.voxelize(v, f, resolution=res, method=method, device="gl",
                                                      **kw_host), e2e_repeat)
                results.append(dict(scene=name, triangles=int(len(f)), resolution=res, method=method,
                                    variant="end-to-end (host clock)", alpha=bool(kw_host),
                                    host_ms=ms, runs=e2e_repeat))
                log(f"{name:8s} {res:5d}^3 {method:12s} {'end-to-end host':17s} "
                    f"{'':26s}wall {ms:9.3f} ms")
            # the OR pyramids on the GPU, from the last grid
            h = grid.hierarchy()

            def rebuild():
                ctx.finish()
                t0 = time.perf_counter()
                t = []
                h.rebuild(timer=t)
                ctx.finish()
                return t[0], time.perf_counter() - t0
            med, best, wall = gpu_times(rebuild, repeat, warmup)
            results.append(dict(scene=name, resolution=res, method="hierarchy", variant=
                                f"{len(h.levels)} xy levels + {len(h.octree)} octree levels",
                                gpu_ms=med, gpu_min_ms=best, wall_ms=wall, runs=repeat))
            log(f"{name:8s} {res:5d}^3 {'hierarchy':12s} {'compute passes':17s} gpu {fmt(med)} ms "
                f"(min {fmt(best)})  wall {wall:9.3f} ms")
            grid.release()
            if save is not None:
                save()      # after every size: a run cut short keeps what it measured
    finally:
        plain.release()
        if alpha is not None:
            alpha.release()


def table1(results):
    """The paper's Table 1: the paper method at the smallest size, fragment
    shader on and off."""
    lines = []
    sizes = sorted({r["resolution"] for r in results})
    if not sizes:
        return lines
    res = sizes[0]
    def ms(r):   # GPU timer when valid, else the host wall clock
        return r.get("gpu_ms") if r.get("gpu_ms") is not None else r.get("wall_ms")
    get = {(r["scene"], r["method"], r["variant"]): ms(r) for r in results if r["resolution"] == res}
    lines.append(f"Table 1 check (method paper, {res}^3, ms; GPU timer queries where valid): "
                 f"fragment shader on / empty")
    for scene in ("knot", "tree", "spheres"):
        for samp in ("exact", "raster"):
            on, off = get.get((scene, "paper", samp)), get.get((scene, "paper", samp + "+empty-fs"))
            geo = get.get((scene, "paper", "discard"))
            if on is not None and off is not None:
                lines.append(f"  {scene:8s} {samp:6s}  enabled {on:8.3f}  disabled {off:8.3f}  "
                             f"(ratio {on / off:5.2f}; geometry only {fmt(geo)})")
    lines.append("  paper (G80, 128^3): knot 2.5 / 2.5, tree 17.5 / 17.3, spheres 1.5 / 1.4")
    return lines


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="128^3 and 256^3, fewer repeats")
    p.add_argument("--sizes", type=int, nargs="+", default=None)
    p.add_argument("--scenes", nargs="+", default=["spheres", "knot", "tree"])
    p.add_argument("--repeat", type=int, default=None)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--json", default=None, help="write the results to this JSON file")
    p.add_argument("--variants", default="all",
                   help=f"'all', 'main' ({', '.join(MAIN_VARIANTS)}) or a comma list of labels")
    p.add_argument("--cap", type=float, default=None,
                   help="seconds: a variant whose first run takes longer is timed once")
    p.add_argument("--e2e-repeat", type=int, default=None,
                   help="runs of the end-to-end host timing (0: skip it)")
    args = p.parse_args()
    sizes = args.sizes or ([128, 256] if args.quick else [128, 256, 512, 1024])
    repeat = args.repeat or (5 if args.quick else 15)
    e2e = args.e2e_repeat if args.e2e_repeat is not None else (2 if args.quick else 5)
    only = (None if args.variants == "all" else MAIN_VARIANTS if args.variants == "main"
            else tuple(x.strip() for x in args.variants.split(",")))

    reason = gl.unavailable_reason()
    if reason is not None:
        sys.exit(f"bench_gl: no GL context: {reason}")
    dev = device()
    print(f"GL_RENDERER: {dev['renderer']}")
    print(f"GL_VERSION: {dev['version']}; NV_conservative_raster: {dev['nv_conservative_raster']}; "
          f"max 3D texture {dev['max_3d_texture']}, max viewport {dev['max_viewport']}")
    print(f"sizes {sizes}, warm-up {args.warmup}, median of {repeat} (GPU timer queries)")
    results = []
    t0 = time.perf_counter()
    def save():
        if args.json:
            from hivox.io.atomic import atomic_open
            with atomic_open(args.json, "w") as fh:
                json.dump(dict(device=dev, sizes=sizes, repeat=repeat, warmup=args.warmup,
                               variants=args.variants, cap_s=args.cap, results=results,
                               table1=table1(results)), fh, indent=1)

    for name in args.scenes:
        bench_scene(name, sizes, repeat, args.warmup, e2e, results, lambda s: print(s, flush=True),
                    only, args.cap, save)
    save()
    print()
    for line in table1(results):
        print(line)
    print(f"\ntotal {time.perf_counter() - t0:.1f} s")
    if args.json:
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
