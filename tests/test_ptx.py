"""The PTX lint of every CUDA kernel (``hivox.backends.cuda.lint``): each
registered kernel compiles for sm_90 with its float64 maths unfused (the
CPU's rounding), its bits set with ``atom.global.or.b32`` and no local
memory but where a kernel declares a stack.  Needs numba-cuda's NVVM and
NVRTC (``pip install 'hivox[cuda]'``), no GPU; skipped without them.  A
separate process: the lint fakes the current device's compute capability."""

import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def test_every_registered_kernel_passes_the_ptx_lint():
    pytest.importorskip("numba.cuda")
    env = dict(os.environ, HIVOX_JIT_CACHE="0")
    env.pop("NUMBA_ENABLE_CUDASIM", None)
    env.pop("NUMBA_DISABLE_JIT", None)
    src = os.path.join(os.path.dirname(HERE), "src")
    if os.path.isdir(os.path.join(src, "hivox")):
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-m", "hivox.backends.cuda.lint"], env=env,
                          capture_output=True, text=True, timeout=900)
    if proc.returncode == 3 and "NO NVVM" in proc.stdout:
        pytest.skip("numba-cuda's NVVM/NVRTC are not installed (pip install 'hivox[cuda]')")
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-4000:]
    assert "all kernels ok" in proc.stdout
    assert proc.stdout.count(" ok\n") >= 20      # every module's kernels were linted


def test_the_lint_rules_catch_what_they_guard_against():
    """The checks themselves, on PTX snippets: a fused multiply-add, an
    unrounded add, missing atomics, local memory."""
    from hivox.backends.cuda.lint import check
    good = "add.rn.f64 %fd1, %fd2, %fd3;\natom.global.or.b32 %r1, [%rd1], %r2;\n"
    assert check(good, "atomics") == []
    assert any("fma" in p for p in check(good + "fma.rn.f64 %fd4, %fd1, %fd2, %fd3;", None))
    assert any(".rn" in p for p in check("add.f64 %fd1, %fd2, %fd3;", None))
    assert any("atom" in p for p in check("add.rn.f64 %fd1, %fd2, %fd3;", "atomics"))
    assert any("local" in p for p in check(".local .align 8 .b8 __local_depot0[64];", None))
    assert check(".local .align 8 .b8 __local_depot0[64];", "local") == []


def test_the_walk_rule_counts_back_edges():
    """The walk rule on nvdisasm-shaped snippets: a loop whose two steps
    branch back on their own fails, one meeting at a single back edge
    passes; branches forward are no back edges."""
    from hivox.backends.cuda.lint import back_edges, check_walk
    one = """
.L_x_3:
        /*0100*/                   ISETP.GE.AND P0, PT, R2, R3, PT ;
        /*0110*/              @P0 BRA `(.L_x_4) ;
        /*0120*/                   IADD3 R2, R2, 0x1, RZ ;
.L_x_4:
        /*0130*/                   BSYNC B0 ;
        /*0140*/              @!P1 BRA `(.L_x_3) ;
        /*0150*/                   EXIT ;
"""
    two = one.replace("@P0 BRA `(.L_x_4)", "@P0 BRA `(.L_x_3)")
    assert back_edges(one) == {".L_x_3": 1}
    assert check_walk(one) == []
    assert back_edges(two) == {".L_x_3": 2}
    assert check_walk(two) and "several back edges" in check_walk(two)[0]
