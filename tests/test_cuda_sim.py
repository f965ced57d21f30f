"""Run every CUDA kernel under the numba-cuda simulator, in a separate
process (the simulator replaces numba.cuda for the whole process, and
``NUMBA_DISABLE_JIT`` turns the CPU kernels into plain Python too): see
``tests/cuda_sim_cases.py``.  Tiny blocks (4 threads) and grid-stride grids
of 3 blocks, so tiny inputs span several blocks."""

import importlib.util
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.mark.skipif(importlib.util.find_spec("numba_cuda") is None and
                    importlib.util.find_spec("numba.cuda") is None,
                    reason="numba-cuda is not installed")
def test_cuda_kernels_in_simulator():
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1", NUMBA_DISABLE_JIT="1",
               HIVOX_CUDA_BLOCK="4", HIVOX_CUDA_GRID="3", HIVOX_JIT_CACHE="0",
               # small work items, so that the tiny meshes take the item path
               HIVOX_CUDA_ITEM_ROWS="8", HIVOX_CUDA_ITEM_COST="64", HIVOX_CUDA_BIG_COST="64")
    src = os.path.join(os.path.dirname(HERE), "src")
    if os.path.isdir(os.path.join(src, "hivox")):
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         os.path.join(HERE, "cuda_sim_cases.py")],
        cwd=HERE, env=env, capture_output=True, text=True, timeout=900)
    tail = (proc.stdout + proc.stderr)[-6000:]
    assert proc.returncode == 0, "simulator run failed:\n" + tail
    assert " passed" in proc.stdout and "skipped" not in proc.stdout.splitlines()[-1], tail
