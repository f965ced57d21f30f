"""Concurrent use: hivox's CPU functions called from several Python threads
at once give the single-threaded answers, under every threading layer Numba
can pick.  Numba's ``workqueue`` layer (no OpenMP, no TBB) aborts the whole
process when two threads enter parallel regions at once; hivox's parallel
drivers serialize themselves under it (``hivox._jit.ParallelDriver``).

Each case runs in a fresh interpreter (the layer is chosen once per process);
without the guard the workqueue case dies with "Concurrent access has been
detected" and a non-zero exit code.
"""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import threading
    import numpy as np
    import numba
    import hivox

    v, f = hivox.scenes.load("knot")
    rng = np.random.default_rng(3)
    o = rng.uniform(-1, 1, (2000, 3)); e = rng.uniform(-1, 1, (2000, 3))
    ref = hivox.voxelize(v, f, resolution=48)
    ref_hit = hivox.occluded(ref, o, e)
    ref_count = ref.count()
    errors = []

    def work():
        try:
            for _ in range(12):
                g = hivox.voxelize(v, f, resolution=48)
                assert g == ref
                assert g.count() == ref_count
                assert (hivox.occluded(g, o, e) == ref_hit).all()
        except BaseException as exc:          # reported by the main thread
            errors.append(repr(exc))

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    print("layer", numba.threading_layer())
""")


@pytest.mark.parametrize("layer", ["default", "workqueue"])
def test_threads_share_the_cpu_kernels(layer):
    env = dict(os.environ)
    if layer != "default":
        env["NUMBA_THREADING_LAYER"] = layer
    r = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    if layer != "default":
        assert f"layer {layer}" in r.stdout
