"""GPU benchmark of the CUDA backend (issue 3).

Sections (all timed with CUDA events after warm-up; medians of many runs):

table1     the paper's scenes (spheres, knot, tree) per method at 128^3, and
           256^3 ... 2048^3.  ``kernels``: the voxelization of a GPU-resident
           mesh already in grid units (clear + the two kernels: what the
           paper's Table 1 times); ``api``: ``hivox.voxelize(gpu_v, gpu_f,
           out=g, device="cuda")`` end to end (GPU input checks with their one
           host sync, grid-unit conversion, voxelization), host wall clock.
           The tree's leaves are alpha-tested with the sampling methods.
           Tree throughput in triangles/s.
hierarchy  ``Hierarchy.rebuild()`` (both pyramids) at 128^3 ... 2048^3, with
           the bytes it must move, the achieved GB/s, a device-to-device copy
           of the words in the same run, and the target ratio: rebuild time
           over the time to read the words once at the copy's bandwidth.
launch     an empty kernel: latency (one launch, synced), back-to-back
           throughput, and host time per launch.
balance    knot + a ground quad of two huge triangles: per-triangle threads
           against the balanced work items.
dynamic    bench_dynamic.py: the knot deformed on the GPU every frame,
           re-voxelized into the same words and its pyramids rebuilt.

Latency = one call timed alone (GPU idle before; includes any wait for the
host to issue the launches); pipelined = N calls back to back / N (the GPU
kept busy; equals the host's issue time when that is the bottleneck).

    python bench/bench_cuda.py [--quick] [--json out.json] [--sections table1,hierarchy,...]
"""

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))
# 1-block launches are deliberate here (launch overhead, small levels)
os.environ.setdefault("NUMBA_CUDA_LOW_OCCUPANCY_WARNINGS", "0")
sys.path.insert(0, os.path.dirname(__file__))

from numba import cuda  # noqa: E402

from _common import write_json  # noqa: E402
import hivox  # noqa: E402
from hivox import scenes  # noqa: E402
from hivox.voxelize import METHODS, _alpha_inputs  # noqa: E402

SECTIONS = ("launch", "copy", "table1", "hierarchy", "balance", "dynamic", "tuning")
DEFAULT_SECTIONS = SECTIONS[:-1]      # "tuning" compiles many variants: on request
SCENES = ("spheres", "knot", "tree")
PAPER_MS = {"spheres": 1.5, "knot": 2.5, "tree": 17.5}        # 8800 GTX, 128^3, Table 1
TARGETS = {("tree", "conservative", 128): 0.15, ("tree", "paper", 128): 0.1,
           ("knot", "conservative", 128): 0.03, ("knot", "paper", 128): 0.03,
           ("knot", "single-axis", 128): 0.03, ("tree", "conservative", 1024): 2.0}


def log(*a):
    print(*a, flush=True)


# ------------------------------------------------------------------ timing

def timed(fn, repeat, warmup=2, pipelined=True):
    """Latency (events around one call, GPU idle before; median/min, ms),
    host wall time of one call incl. its completion (median, ms) and, with
    ``pipelined``, the mean of ``repeat`` calls issued back to back."""
    for _ in range(warmup):
        fn()
    cuda.synchronize()
    lat, wall = [], []
    e0, e1 = cuda.event(), cuda.event()
    for _ in range(repeat):
        t0 = time.perf_counter()
        e0.record()
        fn()
        e1.record()
        e1.synchronize()
        wall.append(1e3 * (time.perf_counter() - t0))
        lat.append(e0.elapsed_time(e1))
    out = {"latency_ms": statistics.median(lat), "latency_ms_min": min(lat),
           "wall_ms": statistics.median(wall), "runs": repeat}
    if pipelined:
        e0.record()
        for _ in range(repeat):
            fn()
        e1.record()
        e1.synchronize()
        out["pipelined_ms"] = e0.elapsed_time(e1) / repeat
    return out


def release():
    try:
        cuda.current_context().deallocations.clear()
    except Exception:  # noqa: BLE001 - the simulator has no allocator
        pass


def device_info():
    from hivox.backends import cuda_runtime as RT
    dev = RT.get_device(0)
    info = {"gpu": dev.name, "sms": dev.sms, "python": platform.python_version(),
            "numpy": np.__version__}
    try:
        import numba
        info["numba"] = numba.__version__
        import numba_cuda
        info["numba_cuda"] = getattr(numba_cuda, "__version__", "?")
    except Exception:  # noqa: BLE001
        pass
    try:
        from cuda.bindings import driver as cu
        info["driver"] = int(cu.cuDriverGetVersion()[1])
    except Exception:  # noqa: BLE001
        pass
    from hivox.backends import cuda_kernels as K
    info["block"] = K.BLOCK
    info["grid_blocks"] = dev.grid_blocks
    return info


# ------------------------------------------------------------------ scenes

def load_scene(name, tiny):
    if name == "tree":
        v, f, uv, tex = scenes.tree(return_texture=True)
        if tiny:
            keep = np.r_[0:30, len(f) - 60:len(f)]
            used, inv = np.unique(f[keep], return_inverse=True)
            v, f, uv = v[used], inv.reshape(-1, 3), uv[used]
        return v, f, uv, tex
    if tiny:
        v, f = scenes.knot(segments=24, sides=8) if name == "knot" else \
            scenes.spheres(n=3, slices=5, stacks=4)
    else:
        v, f = scenes.load(name)
    return v, f, None, None


class Scene:
    """A scene on the GPU: vertices (world), faces, per-corner uv, alpha."""

    def __init__(self, name, tiny):
        self.name = name
        self.v, self.f, uv, tex = load_scene(name, tiny)
        self.dv = cuda.to_device(self.v)
        self.df = cuda.to_device(self.f)
        self.tex = tex
        if uv is not None:
            u, alpha = _alpha_inputs(uv, tex, self.f, len(self.v), 0.5, "paper")
            self.duv = cuda.to_device(u)             # per-corner (F, 3, 2)
            self.dalpha = cuda.to_device(alpha)
        else:
            self.duv = self.dalpha = None

    def alpha(self, method):
        return self.duv is not None and method != "conservative"


# ----------------------------------------------------------------- sections

def bench_launch(repeat):
    """An empty kernel, through hivox's prepared-launch cache (what every
    hivox launch uses) and through numba's own dispatch."""
    from hivox.backends import cuda_runtime as RT
    out = {"fast_launch_enabled": RT.FAST_LAUNCH}
    for label, fast in (("hivox", True), ("numba", False)):
        r = timed(lambda: RT.empty_launch(0, fast), repeat, warmup=5)
        n = 10 * repeat
        t0 = time.perf_counter()
        for _ in range(n):
            RT.empty_launch(0, fast)
        host_us = 1e6 * (time.perf_counter() - t0) / n
        cuda.synchronize()
        out[label] = {"latency_us": 1e3 * r["latency_ms"], "pipelined_us": 1e3 * r["pipelined_ms"],
                      "host_us_per_launch": host_us}
        log(f"empty launch ({label} dispatch): latency {1e3 * r['latency_ms']:.1f} us, back to "
            f"back {1e3 * r['pipelined_ms']:.1f} us, host {host_us:.1f} us per launch")
    return out


def copy_bandwidth(nbytes, repeat):
    """Device-to-device copy of ``nbytes``: (ms, GB/s copied, GB/s of traffic)."""
    n = max(1, nbytes // 4)
    a = cuda.device_array(n, np.uint32)
    b = cuda.device_array(n, np.uint32)
    stream = cuda.default_stream()
    r = timed(lambda: b.copy_to_device(a, stream=stream), repeat, warmup=3, pipelined=False)
    ms = max(r["latency_ms"], 1e-6)
    a = b = None
    release()
    return ms, nbytes / (ms * 1e-3) / 1e9, 2 * nbytes / (ms * 1e-3) / 1e9


def bench_copy(resolutions, repeat):
    rows = []
    for n in resolutions:
        nbytes = n * n * (-(-n // 32)) * 4
        ms, gbs, traffic = copy_bandwidth(nbytes, repeat)
        rows.append({"resolution": n, "bytes": nbytes, "ms": ms, "copy_GBps": gbs,
                     "traffic_GBps": traffic})
        log(f"  d2d copy of {n}^3 words ({nbytes / 2**20:8.1f} MiB): {ms:8.4f} ms  "
            f"{gbs:7.1f} GB/s copied ({traffic:7.1f} GB/s read+write)")
    return rows


def bench_table1(scene_objs, resolutions, repeat):
    from hivox.backends import cuda_runtime as RT
    rows = []
    log(f"{'scene':8s} {'method':12s} {'res':>6s} {'kernels ms':>11s} {'pipelined':>10s} "
        f"{'api wall ms':>12s} {'voxels':>11s} {'Mtri/s':>9s} {'paper ms':>9s}")
    for n in resolutions:
        words = hivox.BitGrid.empty((n, n, n), device="cuda").words
        for sc in scene_objs:
            shape, origin, pitch = hivox.place(sc.v, resolution=n)
            g = hivox.BitGrid(words, shape, origin, pitch, device="cuda:0")
            gu = cuda.to_device((sc.v - origin) / pitch)
            for method in METHODS:
                code = METHODS[method]
                uv = sc.duv if sc.alpha(method) else None
                alpha = sc.dalpha if sc.alpha(method) else None
                kern = timed(lambda: RT.voxelize_grid_units(g, gu, sc.df, code, uv, alpha, 0.5),
                             repeat)
                voxels = g.count()
                kw = dict(uv=sc.duv, texture=sc.tex) if sc.alpha(method) else {}
                api = timed(lambda: hivox.voxelize(sc.dv, sc.df, out=g, device="cuda",
                                                   method=method, **kw),
                            max(3, repeat // 2), pipelined=False)
                assert g.count() == voxels, "api and kernels paths disagree"
                tri_s = len(sc.f) / (max(kern["latency_ms"], 1e-6) * 1e-3)
                row = {"scene": sc.name, "method": method, "resolution": n,
                       "triangles": len(sc.f), "alpha": bool(alpha is not None),
                       "voxels": voxels, "kernels": kern, "api": api,
                       "triangles_per_s": tri_s}
                if n == 128 and method == "conservative":
                    # the same with numba's own launch dispatch (launch overhead)
                    RT.FAST_LAUNCH, saved = False, RT.FAST_LAUNCH
                    try:
                        row_plain = timed(lambda: RT.voxelize_grid_units(g, gu, sc.df, code, uv,
                                                                         alpha, 0.5), repeat)
                    finally:
                        RT.FAST_LAUNCH = saved
                else:
                    row_plain = None
                if row_plain is not None:
                    row["kernels_numba_dispatch"] = row_plain
                target = TARGETS.get((sc.name, method, n))
                if target is not None:
                    row["target_ms"] = target
                    row["target_met"] = kern["latency_ms"] <= target
                rows.append(row)
                paper = PAPER_MS[sc.name] if n == 128 else None
                log(f"{sc.name:8s} {method:12s} {n:6d} {kern['latency_ms']:11.4f} "
                    f"{kern['pipelined_ms']:10.4f} {api['wall_ms']:12.4f} {voxels:11d} "
                    f"{tri_s / 1e6:9.1f} {paper if paper else '':>9}"
                    + (f"   target {target} ms: {'met' if row['target_met'] else 'MISSED'}"
                       if target else ""))
            gu = None
        words = None
        release()
    return rows


def hierarchy_bytes(h):
    """(read, written) bytes of the fused rebuild: level 1 reads the grid
    once for both pyramids; every other level is read once as a source."""
    lv = [x.words.nbytes for x in h.levels]
    oc = [x.words.nbytes for x in h.octree]
    read = oc[0] + sum(lv[1:-1]) + sum(oc[1:-1])
    written = sum(lv[1:]) + sum(oc[1:])
    return read, written


def bench_hierarchy(resolutions, repeat, knot):
    from hivox.backends import cuda as hc
    rows = []
    for n in resolutions:
        g = hivox.voxelize(knot.dv, knot.df, resolution=n, device="cuda")
        h = g.hierarchy()
        fused = timed(h.rebuild, repeat, warmup=3)

        def per_level():
            for k in range(1, len(h.levels)):
                hc.mip_xy(h.levels[k - 1].words, h.levels[k].words)
            for k in range(1, len(h.octree)):
                hc.mip_xyz(h.octree[k - 1].words, h.octree[k].words)

        separate = timed(per_level, repeat, warmup=3)
        read, written = hierarchy_bytes(h)
        nbytes = g.words.nbytes
        copy_ms, copy_gbs, traffic_gbs = copy_bandwidth(nbytes, repeat)
        read_once_ms = nbytes / (traffic_gbs * 1e9) * 1e3
        ms = max(fused["latency_ms"], 1e-6)
        row = {"resolution": n, "levels": len(h.levels), "octree": len(h.octree),
               "launches": len(h.octree) - 1, "rebuild": fused, "per_level_kernels": separate,
               "bytes_read": read, "bytes_written": written,
               "achieved_GBps": (read + written) / (ms * 1e-3) / 1e9,
               "copy_ms": copy_ms, "copy_GBps": copy_gbs, "copy_traffic_GBps": traffic_gbs,
               "read_words_once_ms": read_once_ms, "ratio_to_one_read": ms / read_once_ms}
        if n == 1024:
            row["target_ratio"] = 2.0
            row["target_met"] = row["ratio_to_one_read"] <= 2.0
        rows.append(row)
        log(f"  hierarchy {n:5d}^3: rebuild {ms:8.4f} ms (pipelined {fused['pipelined_ms']:.4f}; "
            f"per-level kernels {separate['latency_ms']:.4f}), {row['achieved_GBps']:7.1f} GB/s; "
            f"copy {copy_gbs:7.1f} GB/s ({traffic_gbs:.1f} r+w); read once {read_once_ms:.4f} ms; "
            f"ratio {row['ratio_to_one_read']:.2f}"
            + (f"  target 2x: {'met' if row['target_met'] else 'MISSED'}" if n == 1024 else ""))
        g = h = None
        release()
    return rows


def bench_balance(resolutions, repeat, knot):
    from hivox.backends import cuda_runtime as RT
    v, f = knot.v, knot.f
    ground = np.array([[-1.6, -1.6, -0.6], [1.6, -1.6, -0.6], [1.6, 1.6, -0.5], [-1.6, 1.6, -0.5]])
    v2 = np.r_[v, ground]
    f2 = np.r_[f, [[len(v), len(v) + 1, len(v) + 2], [len(v), len(v) + 2, len(v) + 3]]]
    df2 = cuda.to_device(f2)
    rows = []
    for n in resolutions:
        for label, (vv, ff, dff) in (("knot", (v, f, knot.df)), ("knot+ground", (v2, f2, df2))):
            shape, origin, pitch = hivox.place(v2, resolution=n)
            g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
            gu = cuda.to_device((vv - origin) / pitch)
            for method in ("conservative", "paper"):
                code = METHODS[method]
                bal = timed(lambda: RT.voxelize_grid_units(g, gu, dff, code), repeat)
                c1 = g.count()
                tri = timed(lambda: RT.voxelize_grid_units(g, gu, dff, code, balanced=False),
                            repeat)
                assert g.count() == c1, "schedules disagree"
                row = {"scene": label, "method": method, "resolution": n,
                       "balanced": bal, "per_triangle": tri,
                       "speedup": tri["latency_ms"] / max(bal["latency_ms"], 1e-6)}
                rows.append(row)
                log(f"  balance {label:12s} {method:12s} {n:5d}^3: per-triangle "
                    f"{tri['latency_ms']:9.4f} ms, balanced {bal['latency_ms']:9.4f} ms, "
                    f"speedup {row['speedup']:6.2f}x")
            g = gu = None
            release()
    return rows


def bench_item_sweep(scene_objs, n, repeat, knot):
    """Work-item size (ITEM_COST: target rows x columns per item) for the
    tree (every method) and the knot beside a ground quad, at n^3."""
    from hivox.backends import cuda_kernels as K
    from hivox.backends import cuda_runtime as RT
    tree = scene_objs[2]
    ground = np.array([[-1.6, -1.6, -0.6], [1.6, -1.6, -0.6], [1.6, 1.6, -0.5], [-1.6, 1.6, -0.5]])
    v2 = np.r_[knot.v, ground]
    nv = len(knot.v)
    f2 = np.r_[knot.f, [[nv, nv + 1, nv + 2], [nv, nv + 2, nv + 3]]]
    cases = [("tree", tree.v, tree.df, tree), ("knot+ground", v2, cuda.to_device(f2), None)]
    rows = []
    for label, vv, dff, sc in cases:
        shape, origin, pitch = hivox.place(vv, resolution=n)
        g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
        gu = cuda.to_device((vv - origin) / pitch)
        for method in (("conservative", "paper") if sc is not None else ("conservative",)):
            code = METHODS[method]
            use_alpha = sc is not None and sc.alpha(method)
            uv = sc.duv if use_alpha else None
            alpha = sc.dalpha if use_alpha else None
            line = []
            for cost in (16, 64, 256, 1024):
                r = timed(lambda: RT.voxelize_grid_units(g, gu, dff, code, uv, alpha, 0.5,
                                                         item_cost=cost), repeat)
                rows.append({"scene": label, "method": method, "resolution": n,
                             "item_cost": cost, "item_rows": K.item_sizes(len(sc.f) if sc else 0)[1],
                             "kernels": r})
                line.append(f"{cost}: {r['latency_ms']:.4f}")
            log(f"  items {label:12s} {method:12s} {n}^3 (ITEM_COST: ms)  " + ", ".join(line))
        g = gu = None
        release()
    return rows


def bench_register_cap(scene_objs, cases, repeat):
    """Register cap of the triangle kernels (``HIVOX_CUDA_MAXREG``): occupancy
    against spills, for (scene, method, resolution) cases."""
    from hivox.backends import cuda_kernels as K
    from hivox.backends import cuda_runtime as RT
    by_name = {s.name: s for s in scene_objs}
    rows = []
    saved = K.MAX_REGISTERS
    try:
        for name, method, n in cases:
            sc = by_name[name]
            shape, origin, pitch = hivox.place(sc.v, resolution=n)
            g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
            gu = cuda.to_device((sc.v - origin) / pitch)
            code = METHODS[method]
            uv = sc.duv if sc.alpha(method) else None
            alpha = sc.dalpha if sc.alpha(method) else None
            line = []
            for cap in (0, 128, 96):
                K.MAX_REGISTERS = cap
                r = timed(lambda: RT.voxelize_grid_units(g, gu, sc.df, code, uv, alpha, 0.5),
                          repeat, warmup=2)
                rows.append({"scene": name, "method": method, "resolution": n,
                             "max_registers": cap, "kernels": r})
                line.append(f"{cap or 'none'}: {r['latency_ms']:.4f}")
            log(f"  registers {name:8s} {method:12s} {n:5d}^3 (cap: ms)  " + ", ".join(line))
            g = gu = None
            release()
    finally:
        K.MAX_REGISTERS = saved
    return rows


def summarize_targets(out):
    """The issue's H100 targets against this run's measurements."""
    rows = []
    for r in out.get("table1", []):
        if "target_ms" in r:
            rows.append({"what": f"{r['scene']} {r['method']} {r['resolution']}^3 voxelization ms "
                                 f"(kernels latency)", "measured": r["kernels"]["latency_ms"],
                         "pipelined": r["kernels"].get("pipelined_ms"),
                         "target": r["target_ms"], "met": r["target_met"]})
    for r in out.get("hierarchy", []):
        if "target_ratio" in r:
            rows.append({"what": f"hierarchy {r['resolution']}^3 / one read of the words at copy "
                                 f"bandwidth", "measured": r["ratio_to_one_read"],
                         "target": r["target_ratio"], "met": r["target_met"]})
    return rows


# -------------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description="hivox CUDA benchmark (issue 3)")
    ap.add_argument("--quick", action="store_true", help="a short smoke run (128^3, 256^3)")
    ap.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # simulator smoke run
    ap.add_argument("--json", default=None, help="write all results as JSON to this path")
    ap.add_argument("--sections", default=",".join(DEFAULT_SECTIONS),
                    help=f"comma-separated subset of {','.join(SECTIONS)} (default: all but "
                         f"tuning, which sweeps work-item sizes and register caps)")
    ap.add_argument("--repeat", type=int, default=None)
    ap.add_argument("--scenes", default="spheres,knot,tree",
                    help="comma-separated scenes of the Table 1 section")
    args = ap.parse_args(argv)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    for s in sections:
        if s not in SECTIONS:
            ap.error(f"unknown section {s!r}; choose from {', '.join(SECTIONS)}")
    if args.tiny:
        res_t, res_h, res_b, res_d, repeat, frames = [8, 16], [8, 16], [16], [8], 1, 2
    elif args.quick:
        res_t, res_h, res_b, res_d, repeat, frames = [128, 256], [128, 256, 512], [256], \
            [128, 256], 5, 10
    else:
        res_t = [128, 256, 512, 1024, 2048]
        res_h, res_b, res_d, repeat, frames = res_t, [256, 512, 1024], [128, 256, 512, 1024], \
            30, 100
    repeat = args.repeat or repeat

    t_start = time.perf_counter()
    out = {"device": device_info(), "args": vars(args)}
    log(f"device: {out['device']}")
    t = time.perf_counter()
    scene_objs = [Scene(name, args.tiny) for name in SCENES]
    knot = scene_objs[1]
    log(f"scenes built and uploaded in {time.perf_counter() - t:.1f} s: " +
        ", ".join(f"{s.name} {len(s.f)} triangles" for s in scene_objs))
    # compile every kernel variant once, outside the timings
    t = time.perf_counter()
    for sc in scene_objs:
        for method in METHODS:
            kw = dict(uv=sc.duv, texture=sc.tex) if sc.alpha(method) else {}
            g = hivox.voxelize(sc.dv, sc.df, resolution=16, device="cuda", method=method, **kw)
            g.hierarchy()
    cuda.synchronize()
    out["compile_s"] = time.perf_counter() - t
    log(f"kernels compiled in {out['compile_s']:.1f} s")

    if "launch" in sections:
        out["launch"] = bench_launch(max(10, 10 * repeat))
    if "copy" in sections:
        log("device-to-device copy:")
        out["copy"] = bench_copy(res_h, repeat)
    if "table1" in sections:
        log("Table 1 (ms; kernels = GPU-resident mesh in grid units, latency median):")
        chosen = [x.strip() for x in args.scenes.split(",") if x.strip()]
        out["table1"] = bench_table1([sc for sc in scene_objs if sc.name in chosen], res_t, repeat)
    if "hierarchy" in sections:
        log("hierarchy (both pyramids):")
        out["hierarchy"] = bench_hierarchy(res_h, repeat, knot)
    if "balance" in sections:
        log("work balance (knot beside a ground quad of two huge triangles):")
        out["balance"] = bench_balance(res_b, repeat, knot)
    if "tuning" in sections:
        top = res_b[-1]
        low = res_t[0]
        log("work-item size sweep:")
        out["item_sweep"] = bench_item_sweep(scene_objs, top, repeat, knot)
        log("register cap of the triangle kernels:")
        out["register_cap"] = bench_register_cap(
            scene_objs, [("knot", "conservative", low), ("tree", "conservative", low),
                         ("tree", "paper", low), ("tree", "conservative", top)], repeat)
    if "dynamic" in sections:
        import bench_dynamic
        log("dynamic knot:")
        out["dynamic"] = bench_dynamic.run(res_d, frames, log=log, tiny=args.tiny)
    out["targets"] = summarize_targets(out)
    for t in out["targets"]:
        log(f"target {t['what']}: {t['measured']:.4f} vs {t['target']} -> "
            f"{'met' if t['met'] else 'MISSED by %.2fx' % (t['measured'] / t['target'])}")
    out["total_s"] = time.perf_counter() - t_start
    log(f"total {out['total_s']:.1f} s")
    if args.json:
        write_json(args.json, out, default=float)
        log(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
