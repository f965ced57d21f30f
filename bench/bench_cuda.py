"""GPU benchmark of the CUDA backend, against cuda_voxelizer in the same run.

Sections (all GPU times from CUDA events after warm-up; medians of many runs):

table1     the paper's scenes (spheres, knot, tree) x 128^3 ... 2048^3 x every
           method.  ``kernels``: the voxelization of a GPU-resident mesh already
           in grid units (the clear and the pipeline: what the paper's Table 1
           times), latency of one call with the GPU idle before (so it holds the
           host's launch time) and pipelined (calls back to back);  ``api``:
           ``hivox.voxelize(gpu_v, gpu_f, out=g, device="cuda")`` end to end
           (the GPU input checks with their one host sync, the grid-unit
           conversion, the voxelization), host wall clock.  ``bytes``: what the
           voxelization must move at least (the mesh read once: vertices and
           faces; the words written once), over the kernel time, next to the
           device-to-device copy bandwidth of the same run.  The tree's leaves
           are alpha-tested with the sampling methods.
peer       cuda_voxelizer (``--peer-exe``) on the same scenes and sizes, same
           card, same run: its printed GPU time (its kernel, on its managed
           memory), and the ratio to hivox's conservative kernel latency.
hierarchy  ``Hierarchy.rebuild()`` (both pyramids) with the bytes it moves.
launch     an empty kernel: the launch floor (one launch, synced; back to
           back; host time per launch), through hivox's prepared launches
           and numba's own dispatch.
huge       the knot beside a ground quad of two huge triangles (the queue
           of big-triangle items shared by every block).
dynamic    bench_dynamic.py: the knot deformed on the GPU every frame,
           re-voxelized into the same words and its pyramids rebuilt.

    python bench/bench_cuda.py [--quick] [--json out.json] [--sections table1,peer,...]
                               [--peer-exe .peers/cuda_voxelizer] [--label NAME]

Compile-time tunables (``HIVOX_CUDA_VOX_BLOCK``, ``HIVOX_CUDA_SKIP_SET``, ...)
are set per process: ``bench/gpu_run.sh`` sweeps them with ``--label``.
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
from hivox._config import config, override  # noqa: E402
from hivox._inputs import METHODS, alpha_inputs  # noqa: E402

SECTIONS = ("launch", "copy", "table1", "peer", "hierarchy", "huge", "dynamic")
SCENES = ("spheres", "knot", "tree")
PAPER_MS = {"spheres": 1.5, "knot": 2.5, "tree": 17.5}        # 8800 GTX, 128^3, Table 1
TARGETS = {("tree", "conservative", 128): 0.08, ("tree", "paper", 128): 0.15,
           ("knot", "conservative", 128): 0.03, ("knot", "paper", 128): 0.03,
           ("knot", "single-axis", 128): 0.03, ("tree", "conservative", 1024): 2.5,
           ("tree", "conservative", 2048): 8.0}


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
    from hivox.backends.cuda import runtime as RT
    from hivox.backends.cuda import voxelize as V
    dev = RT.get_device(0)
    info = {"gpu": dev.name, "sms": dev.sms, "python": platform.python_version(),
            "numpy": np.__version__, "vox_block": V.block_size(), "big_units": V.big_units(),
            "skip_set_boxes": config.cuda_skip_set_boxes, "queue_items": config.cuda_queue_items,
            "spread": config.cuda_spread, "l2_bytes": dev.l2_bytes,
            "max_registers": config.cuda_max_registers}
    try:
        import numba
        info["numba"] = numba.__version__
        import numba_cuda
        info["numba_cuda"] = getattr(numba_cuda, "__version__", "?")
    except Exception:  # noqa: BLE001
        pass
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
            u, alpha = alpha_inputs(uv, tex, self.f, len(self.v), 0.5, "paper")
            self.duv = cuda.to_device(u)             # per-corner (F, 3, 2)
            self.dalpha = cuda.to_device(alpha)
        else:
            self.duv = self.dalpha = None

    def alpha(self, method):
        return self.duv is not None and method != "conservative"

    def mesh_bytes(self):
        """The mesh read once: vertices (float64) and faces (int64)."""
        return self.v.size * 8 + self.f.size * 8


# ----------------------------------------------------------------- sections

def bench_launch(repeat):
    """An empty kernel, through hivox's prepared-launch cache (what every
    hivox launch uses) and through numba's own dispatch."""
    from hivox.backends.cuda import runtime as RT
    out = {}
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


def bench_table1(scene_objs, resolutions, repeat, methods, copy_rows):
    from hivox.backends.cuda import voxelize as V
    traffic = {r["resolution"]: r["traffic_GBps"] for r in copy_rows}
    rows = []
    log(f"{'scene':8s} {'method':12s} {'res':>6s} {'kernels ms':>11s} {'pipelined':>10s} "
        f"{'api wall ms':>12s} {'voxels':>11s} {'GB/s':>7s} {'copy GB/s':>9s}")
    for n in resolutions:
        words = hivox.BitGrid.empty((n, n, n), device="cuda").words
        for sc in scene_objs:
            shape, origin, pitch = hivox.place(sc.v, resolution=n)
            g = hivox.BitGrid(words, shape, origin, pitch, device="cuda:0")
            gu = cuda.to_device((sc.v - origin) / pitch)
            for method in methods:
                code = METHODS[method]
                uv = sc.duv if sc.alpha(method) else None
                alpha = sc.dalpha if sc.alpha(method) else None
                kern = timed(lambda: V.voxelize_grid_units(g, gu, sc.df, code, uv, alpha, 0.5),
                             repeat)
                voxels = g.count()
                kw = dict(uv=sc.duv, texture=sc.tex) if sc.alpha(method) else {}
                api = timed(lambda: hivox.voxelize(sc.dv, sc.df, out=g, device="cuda",
                                                   method=method, **kw),
                            max(3, repeat // 2), pipelined=False)
                assert g.count() == voxels, "api and kernels paths disagree"
                nbytes = sc.mesh_bytes() + g.words.nbytes
                gbs = nbytes / (max(kern["latency_ms"], 1e-6) * 1e-3) / 1e9
                row = {"scene": sc.name, "method": method, "resolution": n,
                       "triangles": len(sc.f), "alpha": bool(alpha is not None),
                       "voxels": voxels, "kernels": kern, "api": api, "bytes": nbytes,
                       "achieved_GBps": gbs, "copy_traffic_GBps": traffic.get(n)}
                target = TARGETS.get((sc.name, method, n))
                if target is not None:
                    row["target_ms"] = target
                    row["target_met"] = kern["latency_ms"] <= target
                rows.append(row)
                log(f"{sc.name:8s} {method:12s} {n:6d} {kern['latency_ms']:11.4f} "
                    f"{kern['pipelined_ms']:10.4f} {api['wall_ms']:12.4f} {voxels:11d} "
                    f"{gbs:7.1f} {traffic.get(n, float('nan')):9.1f}"
                    + (f"   target {target} ms: {'met' if row['target_met'] else 'MISSED'}"
                       if target else ""))
            gu = None
        words = None
        release()
    return rows


def bench_peer(exe, scene_objs, resolutions, repeat, table1):
    import peer_cuda_voxelizer as P
    meshes = {sc.name: (sc.v, sc.f) for sc in scene_objs}
    rows = P.time_peer(exe, meshes, resolutions, repeat=repeat, log=log)
    ours = {(r["scene"], r["resolution"], r["method"]): r["kernels"]["latency_ms"] for r in table1}
    for r in rows:
        for method in METHODS:
            mine = ours.get((r["scene"], r["resolution"], method))
            if mine:
                r[f"hivox_{method}_ms"] = mine
                r[f"speedup_{method}"] = r["ms"] / mine
        if "speedup_conservative" in r:
            log(f"  {r['scene']:8s} {r['resolution']:5d}^3: cuda_voxelizer {r['ms']:8.2f} ms, "
                f"hivox conservative {r['hivox_conservative_ms']:8.4f} ms -> "
                f"{r['speedup_conservative']:6.2f}x"
                + (f"; paper {r['hivox_paper_ms']:8.4f} ms -> {r['speedup_paper']:6.2f}x"
                   if "hivox_paper_ms" in r else ""))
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
    rows = []
    for n in resolutions:
        g = hivox.voxelize(knot.dv, knot.df, resolution=n, device="cuda")
        h = g.hierarchy()
        fused = timed(h.rebuild, repeat, warmup=3)
        read, written = hierarchy_bytes(h)
        nbytes = g.words.nbytes
        copy_ms, copy_gbs, traffic_gbs = copy_bandwidth(nbytes, repeat)
        read_once_ms = nbytes / (traffic_gbs * 1e9) * 1e3
        ms = max(fused["latency_ms"], 1e-6)
        row = {"resolution": n, "levels": len(h.levels), "octree": len(h.octree),
               "rebuild": fused, "bytes_read": read, "bytes_written": written,
               "achieved_GBps": (read + written) / (ms * 1e-3) / 1e9,
               "copy_traffic_GBps": traffic_gbs, "read_words_once_ms": read_once_ms,
               "ratio_to_one_read": ms / read_once_ms}
        rows.append(row)
        log(f"  hierarchy {n:5d}^3: rebuild {ms:8.4f} ms (pipelined {fused['pipelined_ms']:.4f}), "
            f"{row['achieved_GBps']:7.1f} GB/s; copy {traffic_gbs:.1f} GB/s r+w; ratio "
            f"{row['ratio_to_one_read']:.2f}")
        g = h = None
        release()
    return rows


def bench_huge(resolutions, repeat, knot):
    """The knot with and without a ground quad of two huge triangles."""
    from hivox.backends.cuda import voxelize as V
    v, f = knot.v, knot.f
    ground = np.array([[-1.6, -1.6, -0.6], [1.6, -1.6, -0.6], [1.6, 1.6, -0.5], [-1.6, 1.6, -0.5]])
    v2 = np.r_[v, ground]
    f2 = np.r_[f, [[len(v), len(v) + 1, len(v) + 2], [len(v), len(v) + 2, len(v) + 3]]]
    df2 = cuda.to_device(f2)
    rows = []
    for n in resolutions:
        shape, origin, pitch = hivox.place(v2, resolution=n)
        g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
        for label, vv, dff in (("knot", v, knot.df), ("knot+ground", v2, df2)):
            gu = cuda.to_device((vv - origin) / pitch)
            for method in ("conservative", "paper"):
                r = timed(lambda: V.voxelize_grid_units(g, gu, dff, METHODS[method]), repeat)
                rows.append({"scene": label, "method": method, "resolution": n, "kernels": r,
                             "voxels": g.count()})
                log(f"  huge {label:12s} {method:12s} {n:5d}^3: {r['latency_ms']:9.4f} ms")
        g = None
        release()
    return rows


def summarize_targets(out):
    rows = []
    for r in out.get("table1", []):
        if "target_ms" in r:
            rows.append({"what": f"{r['scene']} {r['method']} {r['resolution']}^3 kernel latency ms",
                         "measured": r["kernels"]["latency_ms"], "target": r["target_ms"],
                         "met": r["target_met"]})
    by = {(r["scene"], r["resolution"], r["method"]): r["kernels"]["latency_ms"]
          for r in out.get("table1", [])}
    for (scene, n, method), ms in sorted(by.items()):
        if method == "paper" and (scene, n, "conservative") in by:
            ratio = ms / max(by[(scene, n, "conservative")], 1e-9)
            rows.append({"what": f"{scene} {n}^3 paper / conservative", "measured": ratio,
                         "target": 2.0, "met": ratio <= 2.0})
    for r in out.get("peer", []):
        if "speedup_conservative" in r:
            rows.append({"what": f"{r['scene']} {r['resolution']}^3 cuda_voxelizer / hivox",
                         "measured": r["speedup_conservative"], "target": 2.0,
                         "met": r["speedup_conservative"] >= 2.0, "higher_is_better": True})
    return rows


# -------------------------------------------------------------------- main

def main(argv=None):
    ap = argparse.ArgumentParser(description="hivox CUDA benchmark")
    ap.add_argument("--quick", action="store_true", help="a short smoke run (128^3, 256^3)")
    ap.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # simulator smoke run
    ap.add_argument("--json", default=None, help="write all results as JSON to this path")
    ap.add_argument("--sections", default=",".join(s for s in SECTIONS if s != "peer"),
                    help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument("--repeat", type=int, default=None)
    ap.add_argument("--scenes", default="spheres,knot,tree")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--peer-exe", default=None, help="cuda_voxelizer, timed in the same run")
    ap.add_argument("--peer-repeat", type=int, default=3)
    ap.add_argument("--label", default="", help="a name for this configuration (sweeps)")
    args = ap.parse_args(argv)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    if args.peer_exe and "peer" not in sections:
        sections.append("peer")
    for s in sections:
        if s not in SECTIONS:
            ap.error(f"unknown section {s!r}; choose from {', '.join(SECTIONS)}")
    if args.tiny:
        res_t, res_h, res_b, res_d, repeat, frames = [8, 16], [8, 16], [16], [8], 1, 2
    elif args.quick:
        res_t, res_h, res_b, res_d, repeat, frames = [128, 256], [128, 256], [256], [128, 256], 5, 10
    else:
        res_t = [128, 256, 512, 1024, 2048]
        res_h, res_b, res_d, repeat, frames = res_t, [256, 1024], [128, 512, 1024], 20, 60
    res_t = args.sizes or res_t
    repeat = args.repeat or repeat
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]

    t_start = time.perf_counter()
    out = {"device": device_info(), "args": vars(args)}
    log(f"device: {out['device']}  label: {args.label or '-'}")
    t = time.perf_counter()
    chosen = [x.strip() for x in args.scenes.split(",") if x.strip()]
    scene_objs = [Scene(name, args.tiny) for name in SCENES if name in chosen or name == "knot"]
    knot = next(s for s in scene_objs if s.name == "knot")
    table_scenes = [s for s in scene_objs if s.name in chosen]
    log(f"scenes built and uploaded in {time.perf_counter() - t:.1f} s: " +
        ", ".join(f"{s.name} {len(s.f)} triangles" for s in scene_objs))
    t = time.perf_counter()     # compile every kernel variant once, outside the timings
    for sc in scene_objs:
        for method in methods:
            kw = dict(uv=sc.duv, texture=sc.tex) if sc.alpha(method) else {}
            hivox.voxelize(sc.dv, sc.df, resolution=16, device="cuda", method=method, **kw)
    cuda.synchronize()
    out["compile_s"] = time.perf_counter() - t
    log(f"kernels compiled in {out['compile_s']:.1f} s")

    if "launch" in sections:
        out["launch"] = bench_launch(max(10, 10 * repeat))
    copy_rows = []
    if "copy" in sections or "table1" in sections:
        log("device-to-device copy:")
        copy_rows = out["copy"] = bench_copy(sorted(set(res_t) | set(res_h)), repeat)
    if "table1" in sections:
        log("Table 1 (ms; kernels = GPU-resident mesh in grid units, latency median):")
        out["table1"] = bench_table1(table_scenes, res_t, repeat, methods, copy_rows)
    if "peer" in sections and args.peer_exe:
        log("cuda_voxelizer, same card, same run:")
        out["peer"] = bench_peer(args.peer_exe, table_scenes, res_t, args.peer_repeat,
                                 out.get("table1", []))
    if "hierarchy" in sections:
        log("hierarchy (both pyramids):")
        out["hierarchy"] = bench_hierarchy(res_h, repeat, knot)
    if "huge" in sections:
        log("huge triangles (knot beside a ground quad):")
        out["huge"] = bench_huge(res_b, repeat, knot)
    if "dynamic" in sections:
        import bench_dynamic
        log("dynamic knot:")
        out["dynamic"] = bench_dynamic.run(res_d, frames, log=log, tiny=args.tiny)
    out["targets"] = summarize_targets(out)
    for t in out["targets"]:
        good = t["met"]
        log(f"target {t['what']}: {t['measured']:.4f} vs {t['target']} -> "
            f"{'met' if good else 'MISSED'}")
    out["total_s"] = time.perf_counter() - t_start
    log(f"total {out['total_s']:.1f} s")
    if args.json:
        write_json(args.json, out, default=float)
        log(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
