"""Run one scene's GPU voxelization a few times, for a profiler to attach to
(``ncu --launch-skip`` past the warm-up calls).

    ncu -k regex:triangles --launch-skip 3 --launch-count 1 python bench/profile_voxelize.py tree 1024 conservative
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

import hivox  # noqa: E402
from hivox import scenes  # noqa: E402


def main(scene="tree", n="1024", method="conservative", calls="5"):
    from numba import cuda
    v, f = scenes.load(scene)
    dv, df = cuda.to_device(v), cuda.to_device(np.ascontiguousarray(f))
    g = hivox.voxelize(dv, df, resolution=int(n), device="cuda", method=method)
    for _ in range(int(calls)):
        hivox.voxelize(dv, df, out=g, device="cuda", method=method)
    cuda.synchronize()
    print(scene, n, method, "voxels", g.count())


if __name__ == "__main__":
    main(*sys.argv[1:])
