"""Ray-traced soft shadows (paper section 3.1.2): Tables 2 and 3, and the
accuracy against exact triangle ray tracing.

Table 2  spp = 1, 4, 8, 16, 32, 128, 512 at 128^3, 1024 x 768.
Table 3  1 spp, voxel resolution 8^3 ... 512^3 (the paper's) and 1024^3.
Accuracy per scene: fraction of shadow rays whose answers agree with Embree
         and the image RMSE, for both voxelization methods, at 128^3 .. 512^3.

For each setting and scene: the shadow pass of hivox.render_shadows (the
kernel that generates the spp light samples of every covered pixel and
traces them through the hierarchy) on CUDA, timed with CUDA events (warm-up,
median of --repeats); the same pass with the flat finest-level column DDA
(the baseline); the CPU shadow pass for the small settings; Embree
(embreex, CPU) on the very same shadow segments (timed on at most
--embree-rays of them, the rate extrapolated to the full count); and the
paper's seconds (GeForce 8800 GTX).  Shadow rays = covered pixels x spp
(the paper's count: rays per fragment x fragments); the fraction of them
above their surface's horizon (the ones actually traced) is printed too.
The visibility buffer and the voxelization are not in the shadow time.

    python bench/bench_shadows.py                 # everything, CUDA if present
    python bench/bench_shadows.py --quick         # a smoke run (small sizes)
    python bench/bench_shadows.py --tables 2 --scenes knot --json out.json
"""

import argparse
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import write_json  # noqa: E402
import hivox  # noqa: E402
from hivox.rendering import shadows  # noqa: E402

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
    """One scene at one resolution: voxels (on the CPU, copied to each
    device), a ShadowScene per device and traversal, the visibility buffer."""

    def __init__(self, name, resolution, method, size, devices, traversals):
        t0 = time.perf_counter()
        v, f, uv, tex, _ = shadows.load_scene(name)
        kw = {}
        if method != "conservative" and tex is not None:
            kw = dict(uv=uv, texture=tex)
        self.grid = hivox.voxelize(v, f, resolution=resolution, method=method, **kw)
        self.voxelize_s = time.perf_counter() - t0
        self.scenes = {}
        for dev in devices:
            for tv in traversals:
                self.scenes[dev, tv] = shadows.ShadowScene(name, grid=self.grid, device=dev,
                                                           image_size=size, traversal=tv,
                                                           method=method)
        any_scene = next(iter(self.scenes.values()))
        self.keys = {dev: self.scenes[dev, traversals[0]].rasterize() for dev in devices}
        self.host_keys = any_scene.host_keys(self.keys[devices[0]])
        self.covered = int(np.count_nonzero(self.host_keys != shadows_empty()))


def shadows_empty():
    from hivox._kernels.vbuffer import EMPTY_KEY
    return EMPTY_KEY


def time_cuda(scene, keys, spp, repeats, warmup=2):
    from numba import cuda
    with cuda.gpus[int(scene.device.split(":")[1])]:
        image, visible = scene.shade(keys, spp, 0)          # compile + warm-up
        for _ in range(warmup - 1):
            scene.shade(keys, spp, 0, image=image, visible=visible)
        cuda.synchronize()
        ms = []
        for _ in range(repeats):
            a, b = cuda.event(), cuda.event()
            a.record()
            scene.shade(keys, spp, 0, image=image, visible=visible)
            b.record()
            b.synchronize()
            ms.append(a.elapsed_time(b))
        return float(np.median(ms)) / 1e3, visible.copy_to_host()


def time_cpu(scene, keys, spp, repeats):
    scene.shade(keys, spp, 0)                                # compile + warm-up
    s = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, visible = scene.shade(keys, spp, 0)
        s.append(time.perf_counter() - t0)
    return float(np.median(s)), visible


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


def measure(frame, name, spp, args, devices, cpu_here, paper_s):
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
                s, vis = time_cpu(sc, frame.keys[dev], spp, max(1, args.repeats // 5))
            else:
                s, vis = time_cuda(sc, frame.keys[dev], spp, args.repeats)
            key = f"{'cuda' if dev != 'cpu' else 'cpu'}_{tv}"
            row[key + "_s"] = s
            row[key + "_rays_per_s"] = rays / s if s > 0 else None
            if ref_vis is None:
                ref_vis = vis.reshape(-1)
            else:   # fraction of pixels whose visibility differs from the first run's
                row[key + "_pixels_differ"] = float(np.mean(vis.reshape(-1) != ref_vis))
    if not args.no_embree:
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
    parts = [f"{row['scene']:8s}", f"spp {row['spp']:3d}" if by == "spp" else f"{row['res']:5d}^3",
             f"rays {row['rays'] / 1e6:8.2f} M"]
    for key, label in (("cuda_hierarchical", "cuda"), ("cuda_flat", "cuda flat"),
                       ("cpu_hierarchical", "cpu"), ("cpu_flat", "cpu flat")):
        if key + "_s" in row:
            parts.append(f"{label} {row[key + '_s'] * 1e3:9.3f} ms "
                         f"({rate(row[key + '_rays_per_s'])})")
    if "cuda_hierarchical_s" in row and "cuda_flat_s" in row:
        parts.append(f"hier/flat x{row['cuda_flat_s'] / row['cuda_hierarchical_s']:.2f}")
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
            row["voxelize_cpu_s"] = frame.voxelize_s
            rows.append(row)
            log(fmt(row, "res"))
    out["table3"] = rows


def accuracy(args, devices, out):
    log(f"\n== Accuracy vs Embree: {args.acc_spp} spp, {args.size[0]}x{args.size[1]} ==")
    rows = []
    dev = devices[0]
    for name in args.scenes:
        for method in ("conservative", "paper"):
            for res in args.acc_res:
                r = shadows.compare_with_embree(name, spp=args.acc_spp, resolution=res,
                                                method=method, device=dev, image_size=args.size,
                                                max_pixels=args.acc_pixels)
                row = dict(scene=name, method=method, res=res, spp=args.acc_spp,
                           **{k: r[k] for k in ("agreement", "voxel_only", "exact_only", "rmse",
                                                "rays", "pixels")})
                rows.append(row)
                log(f"{name:8s} {method:12s} {res:5d}^3 | agree {row['agreement'] * 100:6.2f} % "
                    f"| voxel-only {row['voxel_only'] * 100:5.2f} % | exact-only "
                    f"{row['exact_only'] * 100:5.2f} % | rmse {row['rmse']:.4f} | "
                    f"{row['rays']} rays")
    out["accuracy"] = rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run: small image and settings")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--tables", nargs="+", default=["2", "3", "accuracy"],
                   choices=["2", "3", "accuracy"])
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
                   help="CUDA shadow rays: a thread per ray (default) or per pixel")
    p.add_argument("--method", default="conservative")
    p.add_argument("--size", type=int, nargs=2, default=list(shadows.DEFAULT_IMAGE_SIZE))
    p.add_argument("--spp", type=int, nargs="+", default=list(TABLE2_SPP))
    p.add_argument("--res", type=int, nargs="+", default=list(TABLE3_RES))
    p.add_argument("--t2-res", type=int, default=128)
    p.add_argument("--cpu-max-spp", type=int, default=4)
    p.add_argument("--cpu-max-res", type=int, default=256)
    p.add_argument("--embree-rays", type=int, default=4_000_000)
    p.add_argument("--acc-res", type=int, nargs="+", default=[128, 256, 512])
    p.add_argument("--acc-spp", type=int, default=16)
    p.add_argument("--acc-pixels", type=int, default=None,
                   help="compare on at most this many pixels (evenly spread)")
    args = p.parse_args(argv)
    if args.quick:
        args.size = [160, 120]
        args.spp = [1, 4, 16]
        args.res = [16, 64, 128]
        args.acc_res = [64]
        args.acc_spp = 4
        args.repeats = 3
        args.embree_rays = 200_000
    gpu = cuda_ok()
    if gpu:
        from hivox._config import config
        config.trace_mapping = args.mapping          # a benchmark process: set once
        config.trace_max_registers = args.max_registers or 0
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
               cuda_mapping=args.mapping, cuda_threads=args.threads or 128,
               cuda_max_registers=args.max_registers,
               note="times are the shadow pass only (light sampling + traversal), median; "
                    "rays = covered pixels x spp; paper = GeForce 8800 GTX")
    log(f"devices: {out['devices']}")
    if "2" in args.tables:
        table2(args, devices, out)
    if "3" in args.tables:
        table3(args, devices, out)
    if "accuracy" in args.tables and not args.no_embree:
        accuracy(args, devices, out)
    if args.json:
        write_json(args.json, out)
        log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
