"""Compile the CUDA kernels to sm_90 PTX without a GPU and check the code:
no fused multiply-add in float64 and every add/sub/mul rounded (``.rn``, which
ptxas never fuses: the CPU's IEEE rounding is kept), the
atomics are ``atom.global.or.b32``, no local-memory stack (but in the
collision kernels, whose depth-first stacks are local arrays).

Needs numba-cuda with NVVM and NVRTC (``pip install 'hivox[cuda]'``), no
GPU.  Run as a script (``tests/test_cuda.py`` does, in its own process,
because it fakes the current device's compute capability):

    python tests/cuda_ptx_check.py [--all] [--dump DIR]
    python tests/cuda_ptx_check.py --regs DIR     # registers/spills of dumped PTX (nvJitLink)

Prints one line per kernel and exits non-zero on a failed check.
"""

import os
import re
import sys

if "--regs" in sys.argv:
    # a separate process from the compiles (nvJitLink after NVVM in one
    # process has crashed): link each dumped PTX for sm_90, print ptxas info
    from cuda.bindings import nvjitlink as nj
    folder = sys.argv[sys.argv.index("--regs") + 1]
    for name in sorted(os.listdir(folder)):
        data = open(os.path.join(folder, name), "rb").read()
        h = nj.create(2, ["-arch=sm_90", "-verbose"])
        nj.add_data(h, nj.InputType.PTX, data, len(data), name)
        nj.complete(h)
        log = bytearray(nj.get_info_log_size(h))
        nj.get_info_log(h, log)
        nj.destroy(h)
        text = log.decode(errors="replace")
        regs = re.findall(r"Used (\d+) registers", text)
        spill = re.findall(r"(\d+) bytes spill stores", text)
        print(f"{name:40s} registers {','.join(regs)}  spill stores {','.join(spill) or '0'} B")
    sys.exit(0)

import numba.cuda.dispatcher as _dispatcher
from numba import cuda
from numba import types as T


class _FakeDevice:
    compute_capability = (9, 0)


# device functions are compiled for the current device's compute capability
_dispatcher.get_current_device = lambda: _FakeDevice()

from hivox.backends import cuda_kernels as K  # noqa: E402


def signatures(everything):
    f64_2, i64_2, i32_2, u32_3 = T.float64[:, ::1], T.int64[:, ::1], T.int32[:, ::1], T.uint32[:, :, ::1]
    tri_args = (f64_2, i64_2, u32_3, T.int64, T.float64[:, :, ::1], T.float32[:, ::1], T.float32,
                T.uint64[::1], T.int64, T.int32[::1], T.int64[::1])
    # 3, 4: the paper's -y and -x projections alone (its big-job schedule)
    variants = [(0, False), (1, True), (2, False), (3, True), (4, True)] if not everything else \
        [(0, False), (1, False), (1, True), (2, False), (2, True), (3, True), (4, True)]
    out = []
    for method, alpha in variants:
        tri, items = K.triangle_kernels(method, alpha, True, *K.item_sizes(1 << 20))
        out.append((f"triangles[method={method}, alpha={alpha}]", tri, tri_args, True))
        out.append((f"items[method={method}, alpha={alpha}]", items, tri_args, True))
    out += [
        ("prepare", K.prepare, (T.float32[:, ::1], i32_2) + (T.float64,) * 6 +
         (T.boolean, f64_2, f64_2), False),
        ("to_grid_units", K.to_grid_units, (T.float32[:, ::1],) + (T.float64,) * 6 + (f64_2,), False),
        ("gather_uv", K.gather_uv, (f64_2, i32_2, T.float64[:, :, ::1]), False),
        ("points", K.points, (f64_2, u32_3, T.int64, T.int64, T.int64), True),
        ("mip_xy", K.mip_xy, (u32_3, u32_3, T.int64, T.int64), False),
        ("mip_xyz", K.mip_xyz, (u32_3, u32_3, T.int64, T.int64), False),
        ("first_levels", K.first_levels, (u32_3, u32_3, u32_3, T.int64, T.int64), False),
        ("next_levels", K.next_levels, (u32_3,) * 4 + (T.int64, T.int64), False),
        ("popcount_partials", K.popcount_partials, (T.uint32[::1], T.int64[::1]), False),
        ("first_nonfinite", K.first_nonfinite, (T.float32[::1], T.float64[::1]), False),
    ]
    return out + collision_signatures()


def collision_signatures():
    """The collision kernels of backends/cuda_apps.py (their depth-first
    stacks are local arrays: "local" marks them)."""
    import hivox.backends.cuda as HC
    HC._state["runtime"] = HC._state["runtime"] or "compile only"   # no GPU needed to compile
    from hivox.backends import cuda_apps as A
    u1, i2, i1, f1 = T.uint32[::1], T.int64[:, ::1], T.int64[::1], T.float64[::1]
    u3, i32 = T.uint32[:, :, ::1], T.int32[::1]
    octree = (u1, u1, i2, f1, f1)              # level 0, levels 1+, table, origin, pitch
    rigid = octree + octree + (T.float64[:, ::1], f1, T.float64)
    return [
        ("collide_same", A._collide_same,
         (u1, u1, u1, u1, i2, T.int64, T.int64, i1, i1, T.boolean, u3), "local"),
        ("rigid_frontier", A._rigid_frontier,
         rigid + (T.int64, T.int64, i32, i32, T.int64, i1, i1, i1, T.boolean, u3, u3), "local"),
        ("collide_rigid", A._collide_rigid,
         rigid + (i32, i32, i1, i1, i1, T.boolean, u3, u3), "local"),
    ]


def main(argv):
    failed = 0
    dump = argv[argv.index("--dump") + 1] if "--dump" in argv else None
    if dump:
        os.makedirs(dump, exist_ok=True)
    for name, kernel, sig, atomics in signatures("--all" in argv):
        ptx, _ = cuda.compile_ptx(kernel.py_func, sig, cc=(9, 0))
        if dump:
            fname = re.sub(r"[^A-Za-z0-9_=]+", "_", name).strip("_") + ".ptx"
            with open(os.path.join(dump, fname), "w") as fh:
                fh.write(ptx)
        fma = ptx.count("fma.rn.f64")
        # unrounded add/sub/mul may still be fused by ptxas (PTX ISA)
        loose = len(re.findall(r"\b(?:add|sub|mul)(?:\.ftz)?(?:\.sat)?\.f(?:32|64)\b", ptx))
        ors = ptx.count("atom.global.or.b32")
        problems = []
        if fma:
            problems.append(f"{fma} fma.rn.f64 (FMA contraction is on)")
        if loose:
            problems.append(f"{loose} add/sub/mul without .rn (ptxas may fuse them)")
        if atomics and not ors:
            problems.append("no atom.global.or.b32")
        if ".local" in ptx and atomics != "local":
            problems.append("uses local memory")
        print(f"{name:34s} {len(ptx):7d} chars  fma.f64={fma}  atom.or={ors}  "
              f"{'FAIL: ' + '; '.join(problems) if problems else 'ok'}", flush=True)
        failed += bool(problems)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
