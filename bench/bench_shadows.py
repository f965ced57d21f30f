"""Ray-traced soft shadows (paper section 3.1.2): Tables 2 and 3, the frame's
fixed cost, the large grid, the CUDA schedules, and the accuracy against
exact triangle ray tracing.

Table 2    spp = 1, 4, 8, 16, 32, 128, 512 at 128^3, 1024 x 768.
Table 3    1 spp, voxel resolution 8^3 ... 512^3 (the paper's) and 1024^3.
fixed      the frame's fixed cost at 1 spp, split per pass (raster, the
           pass) and against the launch floor (an empty kernel).
big        1024^3 at 16 spp, hierarchical against the flat column DDA.
schedule   CUDA: the rays kernel's schedules (one ray per thread, a loop
           per lane with chunks of samples) at 1, 16 and 128 spp.
accuracy   per scene at 128^3: agreement of the shadow rays (and of the AO
           rays) with Embree, for the old default (conservative voxels,
           bias 2) and the new one (the paper's voxels, bias 1.25).

For each setting and scene, a resident ShadowScene per device and traversal
(the occluders voxelized on the main device, the other scenes copy its
voxels) renders frames with ``draw`` (nothing allocated, no host round
trip); on CUDA each frame is timed with CUDA events around the raster and
around the pass (warm-up, median of --repeats), on the CPU with the host
clock.  "frame" = raster + pass, "pass" = setup + rays + colours (the
shadow pass).  Shadow rays =
covered pixels x spp (the paper's count: rays per fragment x fragments);
the fraction of them above their surface's horizon (the ones actually
traced) is printed too.  Embree (embreex, CPU) runs the very same shadow
segments (timed on at most --embree-rays of them, the rate extrapolated).
Paper = the 8800 GTX seconds.  Voxelization is not in the frame time.

    python bench/bench_shadows.py                       # everything, CUDA if present
    python bench/bench_shadows.py --quick               # a smoke run (small sizes)
    python bench/bench_shadows.py --tables 2 fixed big --scenes knot --json out.json
"""

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import pass_times, write_json  # noqa: E402
from hivox.rendering import ao, shadows  # noqa: E402

SCENES = ("knot", "tree", "spheres")
TABLE2_SPP = (1, 4, 8, 16, 32, 128, 512)
TABLE3_RES = (8, 16, 32, 64, 128, 256, 512, 1024)
# the paper's Table 2 (128^3, 1024 x 768) and Table 3 (1 spp), seconds, 8800 GTX
PAPER_T2 = {"knot": (0.029, 0.104, 0.201, 0.390, 0.771, 3.053, 12.104),
            "tree": (0.046, 0.127, 0.230, 0.437, 0.844, 3.313, 13.096),
            "spheres": (0.017, 0.054, 0.118, 0.236, 0.513, 1.963, 7.662)}
PAPER_T3 = {"knot": (0.008, 0.012, 0.016, 0.022, 0.029, 0.056, 0.067),
            "tree": (0.024, 0.029, 0.034, 0.039, 0.046, 0.085, 0.103),
            "spheres": (0.004, 0.006, 0.009, 0.013, 0.017, 0.030, 0.041)}
# the accuracy table's settings: (label, method, bias)
ACCURACY = (("old default", "conservative", 2.0), ("new default", shadows.DEFAULT_METHOD, None))


def log(*a):
    print(*a, flush=True)


def cuda_ok():
    try:
        from hivox.backends import cuda
        return cuda.available()
    except Exception:  # noqa: BLE001 - no GPU: CPU-only run
        return False


def device_name(device):
    if device == "cpu":
        return f"{platform.processor() or platform.machine()} ({os.cpu_count()} threads)"
    from numba import cuda
    name = getattr(cuda.get_current_device(), "name", "CUDA simulator")
    return name.decode() if isinstance(name, bytes) else str(name)


class Frame:
    """One scene at one resolution: a resident ShadowScene per device and
    traversal, the occluders voxelized once on the first device."""

    def __init__(self, name, resolution, method, size, devices, traversals):
        t0 = time.perf_counter()
        main = shadows.ShadowScene(name, resolution=resolution, method=method, device=devices[0],
                                   image_size=size, traversal=traversals[0])
        self.voxelize_s = time.perf_counter() - t0
        self.scenes = {(devices[0], traversals[0]): main}
        for dev in devices:
            for tv in traversals:
                if (dev, tv) not in self.scenes:
                    self.scenes[dev, tv] = shadows.ShadowScene(
                        name, grid=main.grid, method=method, device=dev, image_size=size,
                        traversal=tv)
        self.host_keys = main.host_keys(main.rasterize())
        self.covered = int(np.count_nonzero(self.host_keys != shadows_empty()))


def shadows_empty():
    from hivox._kernels.vbuffer import EMPTY_KEY
    return EMPTY_KEY


def time_frames(scene, spp, repeats, warmup=2, **launch):
    """(median frame s, median raster s, median pass s, visible) of
    ``scene.draw`` (CUDA events on the stream / the host clock)."""
    tr = scene.backend.trace
    for _ in range(warmup):                       # compile + warm-up
        scene.draw(spp, 0, **launch)
    tr.synchronize(scene.device)
    raster, pas = pass_times(tr, scene.device,
                             [scene.rasterize, lambda: scene.shade(spp, 0, **launch)], repeats)
    frame = [a + b for a, b in zip(raster, pas)]
    return (float(np.median(frame)), float(np.median(raster)), float(np.median(pas)),
            tr.host(scene.buffers.visible).copy())


def embree_rate(frame, spp, max_rays, scene):
    """(rays/s, lit fraction) of Embree occlusion queries on the renderer's
    own shadow segments (at most max_rays of them)."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        return None, None
    pixels = np.flatnonzero(frame.host_keys != shadows_empty())
    take = max(1, min(pixels.size, max_rays // spp))
    pixels = pixels[np.linspace(0, pixels.size - 1, take).astype(np.int64)]
    _, points, normals, _, _, ends, lit = scene.shadow_rays(frame.host_keys, spp, 0, pixels)
    es = rtcore_scene.EmbreeScene()
    TriangleMesh(es, np.ascontiguousarray(scene.verts[scene.faces[:scene.n_object]], np.float32))
    radius = 0.5 * float(np.linalg.norm(scene.bounds[1] - scene.bounds[0]))
    o = np.ascontiguousarray(points[lit] + 1e-5 * radius * normals[lit], np.float32)
    d = np.ascontiguousarray(ends[lit] - o, np.float32)
    if o.shape[0] == 0:
        return None, float(lit.mean())
    es.run(o[:1000], d[:1000], dists=np.ones(min(1000, len(o)), np.float32), query="OCCLUDED")
    t0 = time.perf_counter()
    es.run(o, d, dists=np.ones(len(o), np.float32), query="OCCLUDED")
    dt = time.perf_counter() - t0
    return o.shape[0] / dt, float(lit.mean())


def measure(frame, name, spp, args, devices, cpu_here, paper_s, embree=True):
    row = dict(scene=name, spp=spp, rays=frame.covered * spp, covered_pixels=frame.covered,
               paper_s=paper_s)
    rays = row["rays"]
    ref_vis = None
    for dev in devices:
        for tv in args.traversals:
            sc = frame.scenes[dev, tv]
            if dev == "cpu":
                if not cpu_here:
                    continue
                s, r, p, vis = time_frames(sc, spp, max(1, args.repeats // 5), warmup=1)
            else:
                s, r, p, vis = time_frames(sc, spp, args.repeats, **args.launch)
            key = f"{'cuda' if dev != 'cpu' else 'cpu'}_{tv}"
            row[key + "_s"] = s
            row[key + "_raster_s"] = r
            row[key + "_pass_s"] = p
            row[key + "_rays_per_s"] = rays / s if s > 0 else None
            row[key + "_pass_rays_per_s"] = rays / p if p > 0 else None
            if ref_vis is None:
                ref_vis = vis.reshape(-1)
            else:   # fraction of pixels whose visibility differs from the first run's
                row[key + "_pixels_differ"] = float(np.mean(vis.reshape(-1) != ref_vis))
    if embree and not args.no_embree:
        sc = next(iter(frame.scenes.values()))
        rate, lit = embree_rate(frame, spp, args.embree_rays, sc)
        row["lit_fraction"] = lit
        if rate:
            row["embree_rays_per_s"] = rate
            row["embree_s_extrapolated"] = rays / rate
    return row


def rate(r):
    return f"{r / 1e9:6.2f} G/s" if r >= 1e8 else f"{r / 1e6:6.1f} M/s"


def fmt(row, by):
    head = {"spp": f"spp {row['spp']:3d}", "res": f"{row['res']:5d}^3"}.get(
        by, f"{row['res']:5d}^3 spp {row['spp']:3d}")
    parts = [f"{row['scene']:8s}", head, f"rays {row['rays'] / 1e6:8.2f} M"]
    for key, label in (("cuda_hierarchical", "cuda"), ("cuda_flat", "cuda flat"),
                       ("cpu_hierarchical", "cpu"), ("cpu_flat", "cpu flat")):
        if key + "_s" in row:
            parts.append(f"{label} {row[key + '_s'] * 1e3:9.3f} ms "
                         f"({rate(row[key + '_rays_per_s'])}; raster "
                         f"{row[key + '_raster_s'] * 1e3:.3f} + pass "
                         f"{row[key + '_pass_s'] * 1e3:.3f} ms)")
    if "cuda_hierarchical_s" in row and "cuda_flat_s" in row:
        parts.append(f"flat/hier x{row['cuda_flat_s'] / row['cuda_hierarchical_s']:.2f}")
    if "embree_rays_per_s" in row:
        parts.append(f"embree {row['embree_s_extrapolated'] * 1e3:9.1f} ms "
                     f"({rate(row['embree_rays_per_s'])})")
    if row.get("paper_s") is not None:
        parts.append(f"paper {row['paper_s'] * 1e3:8.1f} ms")
    if row.get("lit_fraction") is not None:
        parts.append(f"traced {row['lit_fraction']:.3f}")
    return " | ".join(parts)


def table2(args, devices, out):
    log(f"\n== Table 2: spp at {args.t2_res}^3, {args.size[0]}x{args.size[1]} ==")
    rows = []
    for name in args.scenes:
        frame = Frame(name, args.t2_res, args.method, args.size, devices, args.traversals)
        for spp in args.spp:
            cpu_here = "cpu" in devices and spp <= args.cpu_max_spp
            paper = PAPER_T2[name][TABLE2_SPP.index(spp)] if spp in TABLE2_SPP else None
            row = measure(frame, name, spp, args, devices, cpu_here, paper)
            row["res"] = args.t2_res
            rows.append(row)
            log(fmt(row, "spp"))
    out["table2"] = rows


def table3(args, devices, out):
    log(f"\n== Table 3: 1 spp, {args.size[0]}x{args.size[1]}, resolution ==")
    rows = []
    for name in args.scenes:
        for res in args.res:
            cpu_here = "cpu" in devices and res <= args.cpu_max_res
            devs = [d for d in devices if d != "cpu" or cpu_here]
            if not devs:        # a CPU-only run past --cpu-max-res: nothing to time
                continue
            frame = Frame(name, res, args.method, args.size, devs, args.traversals)
            paper = PAPER_T3[name][TABLE3_RES.index(res)] if res in TABLE3_RES[:7] else None
            row = measure(frame, name, 1, args, devs, cpu_here, paper)
            row["res"] = res
            row["voxelize_s"] = frame.voxelize_s
            rows.append(row)
            log(fmt(row, "res"))
    out["table3"] = rows


def big(args, devices, out):
    """The large grid: --big-res at --big-spp, hierarchical and flat (the
    target: >= 2 G rays/s and >= 10x the flat DDA at 1024^3, 16 spp)."""
    log(f"\n== Large grid: {args.big_res}^3 at {args.big_spp} spp, {args.size[0]}x{args.size[1]} ==")
    rows = []
    devs = [d for d in devices if d != "cpu" or args.big_res <= args.cpu_max_res]
    for name in args.scenes:
        frame = Frame(name, args.big_res, args.method, args.size, devs, ["hierarchical", "flat"])
        saved = args.traversals
        args.traversals = ["hierarchical", "flat"]
        row = measure(frame, name, args.big_spp, args, devs, "cpu" in devs, None, embree=False)
        args.traversals = saved
        row["res"] = args.big_res
        row["voxelize_s"] = frame.voxelize_s
        rows.append(row)
        log(fmt(row, "both"))
        del frame
    out["big"] = rows


def fixed(args, devices, out):
    """The frame's fixed cost at 1 spp: the raster and the pass per
    scene, and the launch floor (an empty kernel through hivox's prepared
    launches, back to back)."""
    dev = devices[0]
    log(f"\n== Fixed cost per frame: 1 spp, {args.t2_res}^3, {args.size[0]}x{args.size[1]} on "
        f"{dev} ==")
    res = {}
    if dev != "cpu":
        from numba import cuda
        from hivox.backends.cuda import runtime as RT
        for _ in range(20):
            RT.empty_launch(0)
        cuda.synchronize()
        a, b = cuda.event(), cuda.event()
        a.record()
        for _ in range(200):
            RT.empty_launch(0)
        b.record()
        b.synchronize()
        res["empty_launch_s"] = a.elapsed_time(b) / 1e3 / 200
        log(f"empty launch (back to back): {res['empty_launch_s'] * 1e6:.2f} us; a frame is "
            f"5 launches (raster faces, raster tiles, setup, rays, colours)")
    rows = []
    for name in args.scenes:
        frame = Frame(name, args.t2_res, args.method, args.size, [dev], ["hierarchical"])
        sc = frame.scenes[dev, "hierarchical"]
        launch = args.launch if dev != "cpu" else {}
        s, r, p, _ = time_frames(sc, 1, args.repeats, **launch)
        row = dict(scene=name, rays=frame.covered, frame_s=s, raster_s=r, pass_s=p,
                   rays_per_s=frame.covered / s)
        rows.append(row)
        log(f"{name:8s} | frame {s * 1e3:.3f} ms = raster {r * 1e3:.3f} + pass "
            f"{p * 1e3:.3f} | {frame.covered / 1e6:.2f} M rays: {rate(row['rays_per_s'])}")
    res["rows"] = rows
    out["fixed"] = res


def schedule(args, devices, out):
    """The rays kernel's schedules on CUDA (same images, checked)."""
    dev = devices[0]
    if dev == "cpu":
        return
    from hivox._config import config
    log(f"\n== CUDA schedules at {args.t2_res}^3 ==")
    rows = []
    configs = [("ray", None, t) for t in args.sched_threads] + [
        ("pixel", c, t) for t in args.sched_threads for c in args.sched_chunks]
    for name in args.scenes:
        frame = Frame(name, args.t2_res, args.method, args.size, [dev], ["hierarchical"])
        sc = frame.scenes[dev, "hierarchical"]
        for spp in args.sched_spp:
            ref = None
            for mapping, chunk, threads in configs:
                old = config.trace_threads
                config.trace_threads = threads
                try:
                    s, r, p, vis = time_frames(sc, spp, args.repeats, mapping=mapping,
                                               chunk=chunk)
                finally:
                    config.trace_threads = old
                same = None if ref is None else bool(np.array_equal(vis, ref))
                ref = vis if ref is None else ref
                row = dict(scene=name, spp=spp, mapping=mapping, chunk=chunk, threads=threads,
                           frame_s=s, pass_s=p, rays_per_s=frame.covered * spp / s,
                           same_image=same)
                rows.append(row)
                log(f"{name:8s} spp {spp:3d} | {mapping:5s} chunk {str(chunk):5s} threads "
                    f"{threads:3d} | pass {p * 1e3:8.3f} ms | frame {rate(row['rays_per_s'])}"
                    f"{'' if same is not False else ' | IMAGE DIFFERS'}")
    out["schedule"] = rows


def accuracy(args, devices, out):
    log(f"\n== Accuracy vs Embree at {args.acc_res}^3: {args.acc_spp} shadow rays / AO rays per "
        f"pixel, {args.size[0]}x{args.size[1]}, at most {args.acc_pixels} pixels ==")
    rows = []
    dev = devices[0]
    for name in args.scenes:
        for label, method, bias in ACCURACY:
            for kind, compare, samples in (("shadows", shadows.compare_with_embree, "spp"),
                                           ("ao", ao.compare_with_embree, "rays")):
                r = compare(name, resolution=args.acc_res, method=method, bias=bias, device=dev,
                            image_size=args.size, max_pixels=args.acc_pixels,
                            **{samples: args.acc_spp})
                row = dict(scene=name, renderer=kind, setting=label, method=method,
                           bias=shadows.default_bias(method, bias), res=args.acc_res,
                           samples=args.acc_spp,
                           **{k: r[k] for k in ("agreement", "voxel_only", "exact_only", "rays",
                                                "pixels")})
                rows.append(row)
                log(f"{name:8s} {kind:7s} {label:11s} ({method}, bias {row['bias']:g}) | agree "
                    f"{row['agreement'] * 100:6.2f} % | voxel-only {row['voxel_only'] * 100:5.2f}"
                    f" % | exact-only {row['exact_only'] * 100:5.2f} % | {row['rays']} rays")
    out["accuracy"] = rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run: small image and settings")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--tables", nargs="+", default=["2", "3", "fixed", "big", "accuracy"],
                   choices=["2", "3", "fixed", "big", "schedule", "accuracy"])
    p.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    p.add_argument("--device", default=None, help="cuda (default when present) or cpu")
    p.add_argument("--no-cpu", action="store_true", help="skip the CPU timings")
    p.add_argument("--no-flat", action="store_true", help="skip the flat baseline")
    p.add_argument("--no-embree", action="store_true")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--threads", type=int, default=None, help="CUDA threads per block (default 128)")
    p.add_argument("--max-registers", type=int, default=None,
                   help="cuda.jit(max_registers=N) for the ray kernels")
    p.add_argument("--mapping", default="ray", choices=["ray", "pixel"],
                   help="CUDA rays kernel: one ray per thread (default) or a loop per lane")
    p.add_argument("--chunk", type=int, default=None,
                   help="samples per block with --mapping pixel (default: all of a pixel's)")
    p.add_argument("--method", default=shadows.DEFAULT_METHOD)
    p.add_argument("--size", type=int, nargs=2, default=list(shadows.DEFAULT_IMAGE_SIZE))
    p.add_argument("--spp", type=int, nargs="+", default=list(TABLE2_SPP))
    p.add_argument("--res", type=int, nargs="+", default=list(TABLE3_RES))
    p.add_argument("--t2-res", type=int, default=128)
    p.add_argument("--big-res", type=int, default=1024)
    p.add_argument("--big-spp", type=int, default=16)
    p.add_argument("--sched-spp", type=int, nargs="+", default=[1, 16, 128])
    p.add_argument("--sched-threads", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--sched-chunks", type=int, nargs="+", default=[8, 32, 128])
    p.add_argument("--cpu-max-spp", type=int, default=4)
    p.add_argument("--cpu-max-res", type=int, default=256)
    p.add_argument("--embree-rays", type=int, default=4_000_000)
    p.add_argument("--acc-res", type=int, default=128)
    p.add_argument("--acc-spp", type=int, default=16)
    p.add_argument("--acc-pixels", type=int, default=200_000,
                   help="compare on at most this many pixels (evenly spread)")
    args = p.parse_args(argv)
    if args.quick:
        args.size = [160, 120]
        args.spp = [1, 4, 16]
        args.res = [16, 64, 128]
        args.big_res = 128
        args.big_spp = 4
        args.acc_res = 64
        args.acc_spp = 4
        args.acc_pixels = 5000
        args.repeats = 3
        args.embree_rays = 200_000
        args.sched_spp = [1, 16]
        args.sched_threads = [128]
        args.sched_chunks = [8]
    gpu = cuda_ok()
    args.launch = dict(mapping=args.mapping, chunk=args.chunk)
    if gpu:
        from hivox._config import config
        if args.max_registers is not None:    # a benchmark process: set once, every pass size
            config.trace_max_registers = config.trace_max_registers_many = args.max_registers
        if args.threads:
            config.trace_threads = args.threads
    main_dev = args.device or ("cuda:0" if gpu else "cpu")
    if main_dev.startswith("cuda") and not gpu:
        raise SystemExit("bench_shadows: --device cuda but no usable CUDA GPU here")
    devices = [main_dev] + ([] if main_dev == "cpu" or args.no_cpu else ["cpu"])
    args.traversals = ["hierarchical"] + ([] if args.no_flat else ["flat"])
    out = dict(script="bench/bench_shadows.py", devices={d: device_name(d) for d in devices},
               date=time.strftime("%Y-%m-%d %H:%M:%S"), argv=sys.argv[1:],
               image_size=args.size, method=args.method, repeats=args.repeats,
               cuda_mapping=args.mapping, cuda_chunk=args.chunk,
               cuda_threads=args.threads or 128, cuda_max_registers=args.max_registers,
               note="frame = raster + pass, pass = setup, rays and colours (three kernels); "
                    "median; rays = covered pixels x spp; paper = GeForce 8800 GTX")
    log(f"devices: {out['devices']}")
    for table, fn in (("fixed", fixed), ("2", table2), ("big", big), ("3", table3),
                      ("schedule", schedule), ("accuracy", accuracy)):
        if table in args.tables and not (table == "accuracy" and args.no_embree):
            fn(args, devices, out)
            if args.json:               # after every table: a run cut short keeps its results
                write_json(args.json, out)
    if args.json:
        log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
