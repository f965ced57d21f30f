"""Adversarial random meshes for the GPU-CPU parity checks (tests/test_cuda.py,
bench/diag_cuda.py): vertices snapped to voxel faces and half-voxels,
repeated indices (degenerate triangles, segments, points), slivers, huge
triangles -- where any difference in rounding would flip voxels."""

import numpy as np

BOX = [[-1.0] * 3, [1.0] * 3]


def adversarial_meshes(trials=40, seed=2024):
    """Yield ``(trial, vertices, faces, resolution)``, all placed on ``BOX``."""
    rng = np.random.default_rng(seed)
    for trial in range(trials):
        n = int(rng.integers(3, 40))
        v = rng.uniform(-1.2, 1.2, (n, 3))
        if trial % 3 == 0:
            v = np.round(v * 32) / 32
        elif trial % 3 == 1:
            v = np.round(v * 64) / 64
        if trial % 5 == 0:   # slivers: nearly collinear vertices
            v[1::3] = v[0::3][: len(v[1::3])] + 1e-9 * rng.standard_normal((len(v[1::3]), 3))
        f = rng.integers(0, n, (int(rng.integers(1, 80)), 3))
        yield trial, v, f, [(16, 16, 16), (32, 24, 70), (64, 64, 64)][trial % 3]
