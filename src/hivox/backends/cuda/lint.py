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
  stack (the collision descents);
- the ray walks' kernels (``expect="walk"``): every loop of their machine
  code (ptxas for sm_90, read back by nvdisasm) has ONE back edge.  A walk
  loop with several lets the lanes of a warp that took different steps
  part for good (each branches back to the loop on its own): the shadow
  pass ran 2-8x as long (``trace._rays_kernel``).  Checked where ptxas and
  nvdisasm are found (PATH, ``$CUDA_HOME/bin``, the ``nvidia`` wheels),
  reported as skipped elsewhere.

    python -m hivox.backends.cuda.lint [--all] [--dump DIR]

prints one line per kernel and exits non-zero on a failed check
(``tests/test_ptx.py`` runs it; ``--all`` adds every method variant).
Registers and spills of dumped PTX: link it with nvJitLink ``-verbose``.
"""

import importlib
import importlib.util
import os
import re
import sys

MODULES = ("kernels", "voxelize", "apps", "trace")


class _FakeDevice:
    compute_capability = (9, 0)


def entries(everything=False):
    """(name, kernel, argument types, expect) of every registered kernel;
    ``expect`` is "atomics", "local" (a local stack allowed), "walk" (a ray
    walk: its machine code checked too, ``check_machine_code``) or None."""
    out = []
    for name in MODULES:
        mod = importlib.import_module(f"{__package__}.{name}")
        out += mod.ptx_signatures(everything)
    return out


def _tool(name):
    """The path of a CUDA binary (ptxas, nvdisasm), or None."""
    import glob
    import shutil
    found = shutil.which(name)
    if found:
        return found
    roots = [os.environ.get("CUDA_HOME", ""), "/usr/local/cuda"]
    wheels = importlib.util.find_spec("nvidia")     # the nvidia-* wheels' namespace
    if wheels is not None:
        roots += [os.path.join(p, "*") for p in wheels.submodule_search_locations or ()]
    for root in filter(None, roots):
        for path in sorted(glob.glob(os.path.join(root, "bin", name))):
            if os.access(path, os.X_OK):
                return path
    return None


def back_edges(sass):
    """{loop header: its back edges} of nvdisasm output: a branch to a label
    at or above it is a back edge of the loop that label heads."""
    labels, branches = {}, []
    for line in sass.splitlines():
        m = re.match(r"^\s*(\.L_x_\d+):", line)
        if m:
            labels[m.group(1)] = len(branches)
            continue
        m = re.match(r"^\s+/\*[0-9a-f]{4,}\*/\s+(.*?);", line)
        if m:
            b = re.search(r"\bBRA\b[^`]*`?\(?(\.L_x_\d+)\)?", m.group(1))
            branches.append(b.group(1) if b else None)
    edges = {}
    for i, target in enumerate(branches):
        if target is not None and target in labels and labels[target] <= i:
            edges[target] = edges.get(target, 0) + 1
    return edges


def sass(ptx, max_registers=0):
    """The sm_90 machine code of a kernel's PTX (ptxas, then nvdisasm; the
    kernel's register cap, which numba passes at link time, as ptxas's), or
    None where the tools are missing."""
    import subprocess
    import tempfile
    ptxas, nvdisasm = _tool("ptxas"), _tool("nvdisasm")
    if not (ptxas and nvdisasm):
        return None
    with tempfile.TemporaryDirectory() as tmp:
        src, obj = os.path.join(tmp, "k.ptx"), os.path.join(tmp, "k.cubin")
        for text in (ptx, re.sub(r"^\.version \d+\.\d+", ".version 8.0", ptx, flags=re.M)):
            with open(src, "w") as fh:   # then as PTX 8.0: a newer NVVM than this ptxas
                fh.write(text)
            cap = [f"-maxrregcount={max_registers}"] if max_registers else []
            done = subprocess.run([ptxas, "-arch=sm_90", "-O3", *cap, src, "-o", obj],
                                  capture_output=True, text=True)
            if done.returncode == 0:
                break
        else:
            raise RuntimeError(done.stderr.strip().splitlines()[-1] if done.stderr else "ptxas")
        return subprocess.run([nvdisasm, "-c", obj], check=True, capture_output=True,
                              text=True).stdout


def check_walk(code):
    """The walk rule on machine code: a list of problems."""
    many = {k: n for k, n in back_edges(code).items() if n > 1}
    return [f"loops with several back edges {many} (the warps' lanes part)"] if many else []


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


def check_machine_code(ptx, max_registers=0):
    """The walk rule on a kernel's PTX assembled here: (problems, note),
    the note saying why nothing was checked (no ptxas or nvdisasm, or a
    ptxas older than the PTX: a toolchain's limit, not the kernel's)."""
    try:
        code = sass(ptx, max_registers)
    except Exception as exc:  # noqa: BLE001 - a ptxas that cannot read this PTX
        return [], f"machine code not checked: {str(exc)[:100]}"
    if code is None:
        return [], "machine code not checked: no ptxas/nvdisasm"
    return check_walk(code), f"{len(back_edges(code))} loops in its machine code"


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
        note = ""
        if expect == "walk":
            cap = getattr(kernel, "targetoptions", {}).get("max_registers") or 0
            more, note = check_machine_code(ptx, cap)
            problems += more
            note = f"  ({note})"
        print(f"{name:40s} {len(ptx):7d} chars  "
              f"{'FAIL: ' + '; '.join(problems) if problems else 'ok'}{note}", flush=True)
        failed += bool(problems)
    print(f"{failed} kernel(s) failed" if failed else "all kernels ok")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
