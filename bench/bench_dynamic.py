"""Dynamic scene on the GPU: the paper's knot deformed by a CUDA kernel every
frame, re-voxelized into the same words (``out=``) and its two pyramids
rebuilt in place (``Hierarchy.rebuild``), at 128^3 ... 1024^3.

Two ways to drive a frame, both measured:

``api``       ``hivox.voxelize(gpu_vertices, gpu_faces, out=g, device="cuda")``
              then ``h.rebuild()``: the public API; it checks the GPU input
              each frame (one small reduction and one small copy back,
              hence one host sync per frame).
``resident``  the deformation kernel writes grid units directly and
              ``backends.cuda.voxelize.voxelize_grid_units`` voxelizes them (inputs
              trusted, nothing read back): frames are queued back to back.

Frames per second = frames / wall time (host clock, the GPU synchronized at
the end); GPU ms per frame from CUDA events around the same frames.

    python bench/bench_dynamic.py [--quick] [--json out.json]
"""

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))
# 1-block launches are deliberate here (launch overhead, small levels)
os.environ.setdefault("NUMBA_CUDA_LOW_OCCUPANCY_WARNINGS", "0")

from numba import cuda  # noqa: E402  (a module global: the simulator swaps it in kernels)

from _common import write_json  # noqa: E402
import hivox  # noqa: E402
from hivox import scenes  # noqa: E402

_KERNELS = {}


def deform_kernel():
    """A twist about z and a travelling wave, computed per vertex; with
    ``to_grid`` the result is written in grid units ``(p - o) / h``."""
    if "deform" in _KERNELS:
        return _KERNELS["deform"]

    @cuda.jit
    def deform(src, dst, t, ox, oy, oz, hx, hy, hz):
        i = cuda.grid(1)
        if i < src.shape[0]:
            x = src[i, 0]
            y = src[i, 1]
            z = src[i, 2]
            a = 0.6 * math.sin(t) * z
            c = math.cos(a)
            s = math.sin(a)
            xr = c * x - s * y
            yr = s * x + c * y
            zr = z + 0.08 * math.sin(4.0 * x + 2.0 * t)
            dst[i, 0] = (xr - ox) / hx
            dst[i, 1] = (yr - oy) / hy
            dst[i, 2] = (zr - oz) / hz

    _KERNELS["deform"] = deform
    return deform


def run(resolutions, frames, method="conservative", log=print, tiny=False):
    from hivox.backends.cuda import voxelize as RT

    v, f = scenes.knot(segments=24, sides=8) if tiny else scenes.knot()
    deform = deform_kernel()
    base = cuda.to_device(v)
    moved = cuda.device_array_like(base)
    dfaces = cuda.to_device(f)
    blocks = (len(v) + 127) // 128
    results = []
    for n in resolutions:
        # a fixed box that holds every frame of the animation
        g = hivox.BitGrid.empty((n, n, n), origin=(-1.25, -1.25, -1.25), pitch=2.5 / n,
                                device="cuda")
        h = g.hierarchy()
        o, p = [float(x) for x in g.origin], [float(x) for x in g.pitch]
        row = {"resolution": n, "method": method, "frames": frames}
        code = _method_code(method)

        def api_frame(t):
            deform[blocks, 128](base, moved, t, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
            hivox.voxelize(moved, dfaces, out=g, device="cuda", method=method)
            h.rebuild()

        def resident_frame(t):
            deform[blocks, 128](base, moved, t, o[0], o[1], o[2], p[0], p[1], p[2])
            RT.voxelize_grid_units(g, moved, dfaces, code)
            h.rebuild()

        for name, frame in (("api", api_frame), ("resident", resident_frame)):
            for k in range(3):                       # warm-up (compiles)
                frame(0.1 * k)
            cuda.synchronize()
            e0, e1 = cuda.event(), cuda.event()
            t0 = time.perf_counter()
            e0.record()
            for k in range(frames):
                frame(0.05 * k)
            e1.record()
            e1.synchronize()
            wall = time.perf_counter() - t0
            gpu_ms = e0.elapsed_time(e1) / frames
            row[name] = {"fps": frames / wall, "ms_per_frame_wall": 1e3 * wall / frames,
                         "ms_per_frame_gpu_events": gpu_ms}
        row["voxels_last_frame"] = g.count()
        results.append(row)
        log(f"  dynamic knot {n:5d}^3 {method:12s} api {row['api']['fps']:9.1f} fps "
            f"({row['api']['ms_per_frame_wall']:.3f} ms)   resident {row['resident']['fps']:9.1f} fps "
            f"({row['resident']['ms_per_frame_wall']:.3f} ms, GPU "
            f"{row['resident']['ms_per_frame_gpu_events']:.3f} ms)")
        g = h = None
        _release()
    return results


def _method_code(method):
    from hivox._inputs import METHODS
    return METHODS[method]


def _release():
    try:
        cuda.current_context().deallocations.clear()
    except Exception:  # noqa: BLE001 - the simulator has no allocator to flush
        pass


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="128^3 and 256^3, few frames")
    ap.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # simulator smoke run
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--json", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    if args.tiny:
        res, frames = [8], args.frames or 2
    elif args.quick:
        res, frames = [128, 256], args.frames or 20
    else:
        res, frames = [128, 256, 512, 1024], args.frames or 100
    from hivox.backends.cuda import runtime as RT
    log = print
    log(f"device: {RT.get_device(0).name}")
    out = {"device": RT.get_device(0).name, "dynamic": run(res, frames, log=log, tiny=args.tiny)}
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
