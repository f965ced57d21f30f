"""Test configuration: JIT cache off (Numba's cache misses edits to helpers in
other files), a fixed hypothesis profile, and the devices tests run on.

Devices
-------
A test written once takes the ``device`` fixture and runs on ``"cpu"`` and on
``"cuda"``; the ``"cuda"`` run carries the ``cuda`` mark.  ``CUDA_MODE`` says
what ``"cuda"`` is in this process:

``"gpu"``   a real GPU (``pytest -m cuda`` on the GPU machine runs every
            CUDA test, including the ``gpu``-marked ones: full-size inputs,
            PyTorch / CuPy interop, compiled-code checks)
``"sim"``   numba-cuda's simulator (``NUMBA_ENABLE_CUDASIM=1``: the second
            pytest invocation of ``.ci/run``, ``-m "cuda and not gpu"``, tiny
            inputs and tiny thread blocks)
``None``    neither: ``cuda`` tests skip cleanly, saying why
"""

import os

os.environ.setdefault("HIVOX_JIT_CACHE", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("hivox", deadline=None, derandomize=True, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.load_profile("hivox")


def cuda_available():
    """Whether a real CUDA GPU is usable here (never under the simulator)."""
    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
        return False
    try:
        from numba import cuda
        return cuda.is_available()
    except Exception:  # noqa: BLE001 - any failure means no usable GPU
        return False


def _cuda_mode():
    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
        try:
            import numba.cuda  # noqa: F401
        except Exception:  # noqa: BLE001
            return None
        return "sim"
    return "gpu" if cuda_available() else None


CUDA_MODE = _cuda_mode()
SIM = CUDA_MODE == "sim"


def _fast_simulator():
    """Make numba-cuda's simulator fast and its shared arrays safe.

    The simulator runs a block's threads as Python threads while its block
    manager polls them in a loop on the main thread; at the default 5 ms GIL
    switch interval every ``syncthreads`` costs milliseconds of that polling.
    A 10 us interval hands the GIL over at once (the simulated voxelizer runs
    20-30x faster: the knot at 16^3 in 2.1 s instead of 44 s).  Threads then
    interleave finely, which exposes a check-then-set race in the
    simulator's ``cuda.shared.array``: two threads of a block can each make
    their own copy of one shared array, so a block reduction reads another
    thread's garbage.  That allocation is done here under a lock (same key,
    the calling line, as the simulator's); where this numba-cuda has no such
    method to replace, the interval stays at its default."""
    import sys
    import threading
    try:
        from numba.cuda.simulator import kernelapi
        from numba.np import numpy_support
        from numba.core import types
    except ImportError:
        return
    shared = getattr(kernelapi, "FakeCUDAShared", None)
    if shared is None or not callable(getattr(shared, "array", None)):
        return
    original = shared.array
    lock = threading.Lock()

    def array(self, shape, dtype, alignment=None):
        allocations = getattr(self, "_allocations", None)
        if alignment is not None or shape == 0 or not isinstance(allocations, dict):
            return original(self, shape, dtype, alignment)
        caller = sys._getframe(1)
        key = (caller.f_code.co_filename, caller.f_lineno)
        if isinstance(dtype, types.Type):
            dtype = numpy_support.as_dtype(dtype)
        with lock:
            res = allocations.get(key)
            if res is None:
                res = allocations[key] = np.empty(shape, dtype)
        return res

    shared.array = array
    sys.setswitchinterval(1e-5)


if SIM:
    _fast_simulator()


def pytest_configure(config):
    if SIM:   # pure-Python uint32 arithmetic of the shared bodies overflows harmlessly
        config.addinivalue_line("filterwarnings", "ignore:overflow encountered:RuntimeWarning")


def pytest_collection_modifyitems(config, items):
    no_gpu = pytest.mark.skip(reason="needs a CUDA GPU")
    no_cuda = pytest.mark.skip(reason="needs a CUDA GPU or the numba-cuda simulator "
                                      "(NUMBA_ENABLE_CUDASIM=1, see .ci/run)")
    for item in items:
        if "gpu" in item.keywords and CUDA_MODE != "gpu":
            item.add_marker(no_gpu)
        elif "cuda" in item.keywords and CUDA_MODE is None:
            item.add_marker(no_cuda)


@pytest.fixture(params=["cpu", pytest.param("cuda", marks=pytest.mark.cuda)])
def device(request):
    """Run the test on the CPU and on CUDA (a GPU or the simulator)."""
    return request.param


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
