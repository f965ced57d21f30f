"""The renderer's visibility raster alone on CUDA (``ShadowScene.rasterize``:
the key clear, the face kernel and the tile kernel), per scene, timed with
CUDA events: warm-up frames, then the median of ``--repeat``.

    python bench/bench_raster.py --scenes knot tree spheres --max-registers 0 64 80 96
    python bench/bench_raster.py --baseline old_raster.py    # an older face kernel beside

Each variant (a register cap of the face kernel, 0: the compiler's choice,
or ``--baseline``: a file defining another ``_raster_faces_k`` against
``backends/cuda/trace.py``'s names) is timed in the same process on the same
scene, with blocks of ``config.trace_threads``, and its keys are checked
equal to the first variant's (the keys do not depend on the schedule).
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import machine, pass_times, write_json  # noqa: E402


def variants(args):
    """[(name, kernel)] of the face kernels to time."""
    from hivox.backends.cuda import trace
    from hivox.backends.cuda.compile import kernel_jit
    out = []
    for cap in args.max_registers:
        jit = kernel_jit(max_registers=cap) if cap else kernel_jit
        out.append((f"maxreg {cap}", jit(trace._raster_faces_k)))
    if args.baseline:
        ns = dict(vars(trace))
        with open(args.baseline) as fh:
            exec(compile(fh.read(), args.baseline, "exec"), ns)    # noqa: S102 - a bench input
        out.append((f"baseline {os.path.basename(args.baseline)}",
                    kernel_jit(ns["_raster_faces_k"])))
    return out


def time_raster(sc, repeat, warmup=3):
    """Median seconds of ``sc.rasterize()`` after ``warmup`` calls."""
    tr = sc.backend.trace
    for _ in range(warmup):
        sc.rasterize()
    tr.synchronize(sc.device)
    return float(np.median(pass_times(tr, sc.device, [sc.rasterize], repeat)[0]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["knot", "tree", "spheres"])
    p.add_argument("--size", type=int, nargs=2, default=(1024, 768))
    p.add_argument("--repeat", type=int, default=20)
    p.add_argument("--max-registers", type=int, nargs="+", default=[0])
    p.add_argument("--baseline", default=None)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    from hivox.backends.cuda import trace
    from hivox.rendering import shadows
    info = machine(gpu=True)
    print(f"device: {info.get('gpu', 'the numba-cuda simulator')}, image {args.size[0]} x "
          f"{args.size[1]}, median of {args.repeat}")
    ks = variants(args)
    table = trace.kernels()
    original = table["raster_faces"]
    rows = []
    for name in args.scenes:
        sc = shadows.ShadowScene(name, resolution=32, device="cuda", image_size=tuple(args.size))
        first = None
        for label, kernel in ks:
            table["raster_faces"] = kernel
            try:
                s = time_raster(sc, args.repeat)
                keys = sc.host_keys(sc.rasterize())
            finally:
                table["raster_faces"] = original
            if first is None:
                first = keys
            same = bool(np.array_equal(keys, first))
            print(f"{name:8s} | {label:24s} | raster {s * 1e3:7.3f} ms | keys "
                  f"{'equal' if same else 'DIFFER'}", flush=True)
            rows.append(dict(scene=name, variant=label, raster_s=s, keys_equal=same))
    if args.json:
        write_json(args.json, dict(machine=info, size=list(args.size), repeat=args.repeat,
                                   results=rows))


if __name__ == "__main__":
    main()
