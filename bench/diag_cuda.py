"""GPU diagnostics (a development tool, not a benchmark): where the CUDA
voxelizer's result differs from the CPU's, which shared function computes a
different double, and what the triangle kernels cost in registers.

    python bench/diag_cuda.py [--sections mismatch,kernels,profile]

For a mismatch it isolates the faces whose voxels differ and evaluates, on
both targets, every intermediate of the three projections' fragment rule at
each differing voxel (printed as float.hex where they differ).
"""

import argparse
import os
import sys
import time

import numpy as np
from numba import cuda

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import hivox  # noqa: E402
from hivox._kernels import raster as R  # noqa: E402

NOUT = 12


def _probe_body(t, proj, p, q, nb, nc, out):
    """Intermediates of projection ``proj`` (0: -z, 1: -y, 2: -x) at pixel
    (p, q): t is (3, 3) grid-unit vertices."""
    if proj == 0:
        ia, ib, ic = 0, 1, 2
    elif proj == 1:
        ia, ib, ic = 0, 2, 1
    else:
        ia, ib, ic = 1, 2, 0
    aa, ab, ac = t[0, ia], t[0, ib], t[0, ic]
    ba, bb, bc = t[1, ia], t[1, ib], t[1, ic]
    ca, cb, cc = t[2, ia], t[2, ib], t[2, ic]
    pc = p + 0.5
    qc = q + 0.5
    area = R.projected_area(aa, ab, ba, bb, ca, cb)
    terms = R.projection_terms(aa, ab, ba, bb, ca, cb, 0.0, 0.0)
    bmin = min(ab, min(bb, cb))
    bmax = max(ab, max(bb, cb))
    lo, hi = R.apply_terms(terms, pc, bmin, bmax)
    qa, qb = R.centre_span(lo, hi, nb)
    s0, d0, s1, d1 = R.line_span(aa, ab, ac, ba, bb, bc, ca, cb, cc, pc)
    d = R.span_depth(s0, d0, s1, d1, qc)
    out[0] = area
    out[1] = lo
    out[2] = hi
    out[3] = qa
    out[4] = qb
    out[5] = s0
    out[6] = d0
    out[7] = s1
    out[8] = d1
    out[9] = d
    out[10] = R.depth_index(d, nc)
    e0, e1, e2 = R.edge_functions(aa, ab, ba, bb, ca, cb, pc, qc)
    out[11] = 1.0 if R.inside_closed(e0, e1, e2) else 0.0


NAMES = ["area", "lo", "hi", "qa", "qb", "s0", "d0", "s1", "d1", "depth", "index", "inside"]


def probes(tri, shape, voxels):
    """(cpu, gpu) arrays (len(voxels), 3, NOUT) of the intermediates."""
    import numba
    from hivox.backends import cuda_kernels as K
    cpu_fn = numba.njit(_probe_body)
    dev_fn = cuda.jit(device=True)(_probe_body)

    @K.kernel_jit
    def kernel(t, vox, nx, ny, nz, out):
        n = cuda.grid(1)
        if n < vox.shape[0]:
            i, j, k = vox[n, 0], vox[n, 1], vox[n, 2]
            dev_fn(t, 0, i, j, ny, nz, out[n, 0])
            dev_fn(t, 1, i, k, nz, ny, out[n, 1])
            dev_fn(t, 2, j, k, nz, nx, out[n, 2])

    nx, ny, nz = shape
    vox = np.asarray(voxels, np.int64).reshape(-1, 3)
    cpu = np.zeros((len(vox), 3, NOUT))
    for n, (i, j, k) in enumerate(vox):
        cpu_fn(tri, 0, i, j, ny, nz, cpu[n, 0])
        cpu_fn(tri, 1, i, k, nz, ny, cpu[n, 1])
        cpu_fn(tri, 2, j, k, nz, nx, cpu[n, 2])
    gpu = cuda.device_array((len(vox), 3, NOUT))
    with K.strict_fp():
        kernel[1, max(32, len(vox))](cuda.to_device(tri), cuda.to_device(vox), nx, ny, nz, gpu)
    try:
        fma = "fma.rn.f64" in list(kernel.inspect_asm().values())[0]
    except AttributeError:      # the simulator compiles nothing
        fma = None
    return cpu, gpu.copy_to_host(), fma


def mismatch(methods, trials):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    from adversarial import BOX as box, adversarial_meshes
    reported = 0
    for trial, v, f, res in adversarial_meshes(trials):
        for method in methods:
            a = hivox.voxelize(v, f, bounds=box, resolution=res, method=method)
            b = hivox.voxelize(v, f, bounds=box, resolution=res, method=method, device="cuda")
            bw = b.to("cpu").words
            if np.array_equal(bw, a.words):
                continue
            da, db = a.to_dense(), b.to("cpu").to_dense()
            print(f"trial {trial} {method} {res}: cpu {da.sum()} gpu {db.sum()} voxels, "
                  f"{(da & ~db).sum()} cpu-only, {(db & ~da).sum()} gpu-only")
            for fi in range(len(f)):
                fa = hivox.voxelize(v, f[fi:fi + 1], bounds=box, resolution=res, method=method)
                fb = hivox.voxelize(v, f[fi:fi + 1], bounds=box, resolution=res, method=method,
                                    device="cuda").to("cpu")
                if fa == fb:
                    continue
                A, B = fa.to_dense(), fb.to_dense()
                only_cpu = np.argwhere(A & ~B)
                only_gpu = np.argwhere(B & ~A)
                tri = ((v[f[fi]] - a.origin) / a.pitch).astype(np.float64)
                print(f"  face {fi} {f[fi].tolist()}: cpu-only {only_cpu[:4].tolist()} "
                      f"gpu-only {only_gpu[:4].tolist()}")
                for r in tri:
                    print("    vertex", [float.hex(float(x)) for x in r], r.tolist())
                vox = np.r_[only_cpu[:3], only_gpu[:3]]
                c, g, fma = probes(tri, res, vox)
                print(f"    probe kernel PTX has fma.rn.f64: {fma}")
                for n, ijk in enumerate(vox):
                    for proj in range(3):
                        diff = [NAMES[m] for m in range(NOUT)
                                if not (c[n, proj, m] == g[n, proj, m]
                                        or (np.isnan(c[n, proj, m]) and np.isnan(g[n, proj, m])))]
                        line = ", ".join(f"{NAMES[m]}={c[n, proj, m]!r}" for m in range(NOUT))
                        print(f"    voxel {ijk.tolist()} proj {'zyx'[proj]}: {line}")
                        for m in range(NOUT):
                            if NAMES[m] in diff:
                                print(f"      DIFF {NAMES[m]}: cpu {float.hex(c[n, proj, m])} "
                                      f"gpu {float.hex(g[n, proj, m])}")
                reported += 1
                if reported >= 6:
                    return
    print("mismatch section done,", reported, "faces reported")


def _ops(ptx):
    import re
    from collections import Counter
    return dict(Counter(re.findall(r"\b(?:mul|add|sub|fma|mad)(?:\.[a-z0-9]+)*\.f64", ptx)))


def _resources(kern):
    out = []
    for name in ("get_regs_per_thread", "get_local_mem_per_thread"):
        try:
            out.append(list(getattr(kern, name)().values()))
        except Exception as e:  # noqa: BLE001
            out.append(repr(e))
    try:
        sass = "\n".join(kern.inspect_sass().values())
        out.append({"DFMA": sass.count("DFMA"), "DMUL": sass.count("DMUL"),
                    "DADD": sass.count("DADD")})
    except Exception as e:  # noqa: BLE001
        out.append(repr(e)[:120])
    return out


def kernels():
    from hivox.backends import cuda_kernels as K
    try:
        from numba.cuda.cudadrv import nvvm
        print("NVVM version", nvvm.NVVM().get_version(), "IR version", nvvm.NVVM().get_ir_version())
    except Exception as e:  # noqa: BLE001
        print("NVVM version ?", e)
    for key, pair in K._TRIANGLE_KERNELS.items():
        for kern in pair:
            ptx = "\n".join(kern.inspect_asm().values())
            regs, local, sass = _resources(kern)
            print(f"kernel {kern.py_func.__name__} key={key}: regs {regs}, local bytes {local}, "
                  f"SASS {sass}, PTX f64 ops {_ops(ptx)}", flush=True)


def ptx_evidence():
    """Whether the GPU contracts: the probe of the first mismatching face
    (trial 3) built as hivox builds its kernels (``kernel_jit``: LTO off) and
    with numba-cuda's default (LTO on wherever nvJitLink is installed)."""
    from hivox.backends import cuda_kernels as K
    K.install_strict_fp()
    tri = np.array([[17.0, 15.25, 0.75], [17.0, 5.5, 12.0], [4.5, 6.25, 15.75]])
    vox = np.array([[14, 11, 5]])
    for label, jit in (("kernel_jit (LTO off)", K.kernel_jit), ("cuda.jit (default LTO)", cuda.jit)):
        dev_fn = cuda.jit(device=True)(_probe_body)

        @jit
        def kernel(t, vox, nx, ny, nz, out):
            n = cuda.grid(1)
            if n < vox.shape[0]:
                dev_fn(t, 0, vox[n, 0], vox[n, 1], ny, nz, out[n, 0])

        out = cuda.device_array((1, 1, NOUT))
        kernel[1, 32](cuda.to_device(tri), cuda.to_device(vox), 16, 16, 16, out)
        o = out.copy_to_host()[0, 0]
        ptx = "\n".join(kernel.inspect_asm().values())
        print(f"probe {label}: s1 {float.hex(o[7])} d1 {float.hex(o[8])} (CPU "
              f"0x1.ae66666666666p+3 0x1.e000000000000p+1), PTX f64 ops {_ops(ptx)}, "
              f"resources {_resources(kernel)}", flush=True)


def projections(repeat):
    """The three projections of the sampling methods timed alone (one thread
    per triangle, no alpha, tree at 128^3 and 512^3), with their registers."""
    from hivox.backends import cuda_kernels as K
    sys.path.insert(0, os.path.dirname(__file__))
    import bench_cuda as B

    def make(proj):
        @K.kernel_jit
        def k(verts, faces, words, nz, uv, alpha, thr):
            f = cuda.grid(1)
            if f >= faces.shape[0]:
                return
            nx = words.shape[0]
            ny = words.shape[1]
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            ax, ay, az = verts[a, 0], verts[a, 1], verts[a, 2]
            bx, by, bz = verts[b, 0], verts[b, 1], verts[b, 2]
            cx, cy, cz = verts[c, 0], verts[c, 1], verts[c, 2]
            r0, r1 = R.triangle_row_span(ax, bx, cx, nx)
            jw1, kw1 = R.window_last(words, ny, nz, 0, 0)
            if proj == 0:
                R.column_rows(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, ny, nz, 0, jw1,
                              0, kw1, 0, 0, 0, False, uv, alpha, thr, False, f)
            elif proj == 1:
                R.column_rows(ax, az, ay, bx, bz, by, cx, cz, cy, r0, r1, words, nz, ny, 0, kw1,
                              0, jw1, 0, 0, 0, True, uv, alpha, thr, False, f)
            elif proj == 2:
                R.xproj_rows(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words, nx, ny, nz,
                             0, 0, 0, jw1, kw1, uv, alpha, thr, False, f)
            else:
                R.conservative_triangle(ax, ay, az, bx, by, bz, cx, cy, cz, r0, r1, words,
                                        ny, nz, 0, 0, 0)
        return k

    sc = B.Scene("tree", False)
    kernels_ = [make(p) for p in range(4)]
    for n in (128, 512):
        shape, origin, pitch = hivox.place(sc.v, resolution=n)
        g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
        gu = cuda.to_device((sc.v - origin) / pitch)
        from hivox.backends import cuda_runtime as RT
        dev = RT.get_device(0)
        w = RT.raw(g.words)
        uv = cuda.to_device(np.zeros((1, 3, 2)))
        al = cuda.to_device(np.zeros((1, 1), np.float32))
        nb = -(-len(sc.f) // 128)
        for p, kern in enumerate(kernels_):
            def run():
                RT._memset0(dev, w)
                kern[nb, 128](gu, sc.df, w, n, uv, al, np.float32(0.5))
            with K.strict_fp():
                r = B.timed(run, repeat)
            print(f"projection {['-z', '-y', '-x', 'conservative'][p]:12s} tree {n}^3: "
                  f"{r['latency_ms']:8.4f} ms (with the clear), "
                  f"resources {_resources(kern)[:2]}", flush=True)


def sweep(repeat, combos=None, cases=None):
    """Work-item sizes (ITEM_COST, ITEM_ROWS) against one thread per triangle."""
    sys.path.insert(0, os.path.dirname(__file__))
    import bench_cuda as B
    from hivox.backends import cuda_runtime as RT
    from hivox.voxelize import METHODS
    tree = B.Scene("tree", False)
    knot = B.Scene("knot", False)
    ground = np.array([[-1.6, -1.6, -0.6], [1.6, -1.6, -0.6], [1.6, 1.6, -0.5], [-1.6, 1.6, -0.5]])
    nv = len(knot.v)
    v2 = np.r_[knot.v, ground]
    f2 = cuda.to_device(np.r_[knot.f, [[nv, nv + 1, nv + 2], [nv, nv + 2, nv + 3]]])
    combos = combos or [None, (64, 8), (1024, 64), (16384, 1024)]
    every = {"tree128": ("tree", tree, tree.v, tree.df, 128),
             "tree1024": ("tree", tree, tree.v, tree.df, 1024),
             "knot128": ("knot", knot, knot.v, knot.df, 128),
             "ground1024": ("knot+ground", None, v2, f2, 1024)}
    from hivox.backends import cuda_kernels as K
    print(f"HIVOX_CUDA_MAXREG={K.MAX_REGISTERS}")
    for key in (cases or list(every)):
        label, sc, vv, dff, n = every[key]
        shape, origin, pitch = hivox.place(vv, resolution=n)
        g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
        gu = cuda.to_device((vv - origin) / pitch)
        for method in ("conservative", "paper", "single-axis"):
            use_alpha = sc is not None and sc.alpha(method)
            uv = sc.duv if use_alpha else None
            al = sc.dalpha if use_alpha else None
            line = []
            for combo in combos:
                kw = dict(balanced=False) if combo is None else \
                    dict(item_cost=combo[0], item_rows=combo[1])
                r = B.timed(lambda: RT.voxelize_grid_units(g, gu, dff, METHODS[method], uv, al,
                                                           0.5, **kw), repeat)
                line.append(f"{'per-triangle' if combo is None else combo}: "
                            f"{r['latency_ms']:.4f}")
            print(f"sweep {label:11s} {n:5d}^3 {method:12s} " + ", ".join(line), flush=True)
        g = gu = None
        B.release()


def profile(resolutions, repeat):
    sys.path.insert(0, os.path.dirname(__file__))
    import bench_cuda as B
    from hivox.backends import cuda_runtime as RT
    from hivox.voxelize import METHODS
    for name in ("tree", "knot"):
        sc = B.Scene(name, False)
        for n in resolutions:
            words = hivox.BitGrid.empty((n, n, n), device="cuda").words
            shape, origin, pitch = hivox.place(sc.v, resolution=n)
            g = hivox.BitGrid(words, shape, origin, pitch, device="cuda:0")
            gu = cuda.to_device((sc.v - origin) / pitch)
            for method in ("conservative", "paper", "single-axis"):
                for use_alpha in ((False, True) if sc.duv is not None and method != "conservative"
                                  else (False,)):
                    for balanced in (True, False):
                        uv = sc.duv if use_alpha else None
                        al = sc.dalpha if use_alpha else None
                        r = B.timed(lambda: RT.voxelize_grid_units(
                            g, gu, sc.df, METHODS[method], uv, al, 0.5, balanced=balanced), repeat)
                        print(f"profile {name} {n}^3 {method:12s} alpha={use_alpha!s:5s} "
                              f"balanced={balanced!s:5s}: {r['latency_ms']:9.4f} ms, "
                              f"{g.count()} voxels", flush=True)
            gu = None
            words = g = None
            B.release()


def defaults(repeat):
    """The default schedule on a few cases (a quick check after a change)."""
    sys.path.insert(0, os.path.dirname(__file__))
    import bench_cuda as B
    from hivox.backends import cuda_runtime as RT
    from hivox.voxelize import METHODS
    for name, method, n in (("spheres", "conservative", 2048), ("spheres", "paper", 512),
                            ("knot", "conservative", 128), ("knot", "paper", 512),
                            ("tree", "conservative", 1024)):
        sc = B.Scene(name, False)
        shape, origin, pitch = hivox.place(sc.v, resolution=n)
        g = hivox.BitGrid.empty(shape, origin, pitch, device="cuda")
        gu = cuda.to_device((sc.v - origin) / pitch)
        r = B.timed(lambda: RT.voxelize_grid_units(g, gu, sc.df, METHODS[method]), repeat)
        print(f"defaults {name} {method} {n}^3: latency {r['latency_ms']:.4f} ms, pipelined "
              f"{r['pipelined_ms']:.4f} ms, {g.count()} voxels", flush=True)
        g = gu = None
        B.release()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sections", default="mismatch,kernels,profile")
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[128, 512])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--combos", default=None, help="e.g. none,64x8,1024x64 (sweep)")
    ap.add_argument("--cases", default=None, help="e.g. tree128,ground1024 (sweep)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    for s in a.sections.split(","):
        print(f"--- {s}", flush=True)
        if s == "mismatch":
            mismatch(["single-axis", "paper"], a.trials)
        elif s == "kernels":
            kernels()
        elif s == "defaults":
            defaults(a.repeat)
        elif s == "ptx":
            ptx_evidence()
        elif s == "projections":
            projections(a.repeat)
        elif s == "sweep":
            combos = None if a.combos is None else [
                None if c == "none" else tuple(int(x) for x in c.split("x"))
                for c in a.combos.split(",")]
            sweep(a.repeat, combos, None if a.cases is None else a.cases.split(","))
        elif s == "profile":
            profile(a.resolutions, a.repeat)
            kernels()
    print(f"total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
