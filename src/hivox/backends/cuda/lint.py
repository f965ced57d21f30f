"""The PTX lint of every hivox CUDA kernel: compile each one for sm_90 (no GPU
needed, only numba-cuda's NVVM and NVRTC) and check the code.

The kernels and their argument types come from the ``ptx_signatures()`` of
each CUDA module listed in :data:`MODULES` (the registry: a new kernel is
linted once its module lists it).  The rules, each a way the GPU could stop
answering exactly as the CPU does or stop being fast:

- no ``fma.rn.f64``: FMA contraction would round ``a*b + c`` once instead of
  twice, and voxels on boundaries would flip (``compile.install_strict_fp``);
- every float add/sub/mul rounded (``.rn``): ptxas may fuse unrounded ones;
- kernels that set bits use ``atom.global.or.b32``;
- no local memory (``.local``) but in the kernels that declare a local
  stack (the collision descents).

    python -m hivox.backends.cuda.lint [--all] [--dump DIR]

prints one line per kernel and exits non-zero on a failed check
(``tests/test_ptx.py`` runs it; ``--all`` adds every method variant).
Registers and spills of dumped PTX: link it with nvJitLink ``-verbose``.
"""

import importlib
import os
import re
import sys

MODULES = ("kernels", "voxelize", "apps", "trace")


class _FakeDevice:
    compute_capability = (9, 0)


def entries(everything=False):
    """(name, kernel, argument types, expect) of every registered kernel;
    ``expect`` is "atomics", "local" (a local stack allowed), or None."""
    out = []
    for name in MODULES:
        mod = importlib.import_module(f"{__package__}.{name}")
        out += mod.ptx_signatures(everything)
    return out


def check(ptx, expect):
    """The rules above: a list of problems (empty: the kernel passes)."""
    problems = []
    fma = ptx.count("fma.rn.f64")
    loose = len(re.findall(r"\b(?:add|sub|mul)(?:\.ftz)?(?:\.sat)?\.f(?:32|64)\b", ptx))
    if fma:
        problems.append(f"{fma} fma.rn.f64 (FMA contraction is on)")
    if loose:
        problems.append(f"{loose} add/sub/mul without .rn (ptxas may fuse them)")
    if expect == "atomics" and "atom.global.or.b32" not in ptx:
        problems.append("no atom.global.or.b32")
    if ".local" in ptx and expect != "local":
        problems.append("uses local memory")
    return problems


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    import numba.cuda.dispatcher as dispatcher
    from numba import cuda
    # device functions are compiled for the current device's compute
    # capability; there may be no GPU here
    dispatcher.get_current_device = lambda: _FakeDevice()
    try:
        cuda.compile_ptx(lambda a: None, "(float64[:],)", cc=(9, 0))
    except Exception as exc:  # noqa: BLE001 - tell a missing toolchain from a real failure
        print(f"NO NVVM: numba-cuda cannot compile PTX here ({exc})")
        return 3
    dump = argv[argv.index("--dump") + 1] if "--dump" in argv else None
    if dump:
        os.makedirs(dump, exist_ok=True)
    failed = 0
    for name, kernel, sig, expect in entries("--all" in argv):
        fn = getattr(kernel, "py_func", kernel)
        ptx, _ = cuda.compile_ptx(fn, sig, cc=(9, 0))
        if dump:
            fname = re.sub(r"[^A-Za-z0-9_=]+", "_", name).strip("_") + ".ptx"
            with open(os.path.join(dump, fname), "w") as fh:
                fh.write(ptx)
        problems = check(ptx, expect)
        print(f"{name:40s} {len(ptx):7d} chars  "
              f"{'FAIL: ' + '; '.join(problems) if problems else 'ok'}", flush=True)
        failed += bool(problems)
    print(f"{failed} kernel(s) failed" if failed else "all kernels ok")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
