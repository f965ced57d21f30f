"""CUDA drivers of the applications (backends/cuda_apps.py) against the CPU:
tests/apps_cuda_check.py run in a separate process, under the numba-cuda
simulator here (tiny inputs, blocks of 4 threads so they span many blocks),
and on a real GPU when there is one (``pytest -m cuda``)."""

import os
import subprocess
import sys

import pytest

from conftest import cuda_available

HERE = os.path.dirname(__file__)
SCRIPT = os.path.join(HERE, "apps_cuda_check.py")


def run_check(extra_env):
    env = dict(os.environ)
    env.update(extra_env)
    env["PYTHONPATH"] = os.pathsep.join([os.path.join(HERE, "..", "src"), HERE,
                                         env.get("PYTHONPATH", "")])
    proc = subprocess.run([sys.executable, SCRIPT], env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-6000:]
    assert "all ok" in proc.stdout
    return proc.stdout


def test_cuda_drivers_in_the_simulator():
    out = run_check({"NUMBA_ENABLE_CUDASIM": "1", "NUMBA_DISABLE_JIT": "1",
                     "HIVOX_CUDA_BLOCK": "4", "HIVOX_JIT_CACHE": "0"})
    assert out.count("ok   ") == 5


@pytest.mark.cuda
@pytest.mark.skipif(not cuda_available(), reason="needs a CUDA GPU")
def test_cuda_drivers_on_the_gpu():
    env = {k: "0" for k in ("NUMBA_ENABLE_CUDASIM", "NUMBA_DISABLE_JIT")}
    out = run_check(env)
    assert out.count("ok   ") == 5
