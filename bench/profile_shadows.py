"""Draw one scene's soft shadows on the GPU a few times, for a profiler to
attach to (``ncu --launch-skip`` past the warm-up frames), and print the
ray kernels' registers, local and shared memory per thread / block.

    ncu -k regex:rays --launch-skip 3 --launch-count 1 \\
        python bench/profile_shadows.py knot 128 flat 1
    ncu -k regex:occluded --launch-skip 2 --launch-count 1 \\
        python bench/profile_shadows.py knot 128 flat 1 5 conservative queries

Written against the renderer's surface (``ShadowScene(...).draw``, or an
older tree's ``rasterize`` and ``shade``), so a copy of it also profiles an
older tree (``.old_src/bench/``).
"""
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

try:
    from hivox.rendering import shadows  # noqa: E402
except ImportError:  # an older tree
    from hivox import shadows  # noqa: E402


def kernel_resources():
    """{kernel name: (registers/thread, local bytes/thread, shared bytes/block)}
    of every compiled ray or frame kernel."""
    try:
        from hivox.backends.cuda import trace
        table = trace.kernels()
    except ImportError:
        from hivox.backends import trace_cuda as trace
        table = trace.kernels()
    out = {}
    for name, k in table.items():
        for ov in getattr(k, "overloads", {}).values():     # the compiled variants
            try:
                out[name] = (ov.regs_per_thread, ov.local_mem_per_thread,
                             ov.shared_mem_per_block)
            except Exception as exc:  # noqa: BLE001 - report what can be read
                out[name] = repr(exc)
    return out


def queries(sc, spp, traversal, calls):
    """The renderer's own lit shadow segments through ``hivox.occluded``
    (the query kernel), ``calls`` times; the host time of each is printed."""
    import time

    import numpy as np

    import hivox
    keys = sc.rasterize()
    _, _, _, starts, ends, _, lit = sc.shadow_rays(keys, spp, 0)
    g = sc.unit_grid()
    s, e = np.ascontiguousarray(starts[lit]), np.ascontiguousarray(ends[lit])
    for _ in range(calls):
        t0 = time.perf_counter()
        hit = hivox.occluded(g, s, e, device="cuda:0", traversal=traversal)
        print(f"occluded: {s.shape[0]} segments, {int(hit.sum())} blocked, "
              f"{(time.perf_counter() - t0) * 1e3:.2f} ms (host, with the copies)")


def main(scene="knot", n="128", traversal="flat", spp="1", frames="5",
         method="conservative", mode="frames"):
    """``mode="frames"``: draw ``frames`` frames; ``"queries"``: one frame,
    then the frame's own segments ``frames`` times through the query kernel."""
    from numba import cuda
    sc = shadows.ShadowScene(scene, resolution=int(n), method=method, device="cuda",
                             image_size=(1024, 768), traversal=traversal)
    if mode == "queries":
        queries(sc, int(spp), traversal, int(frames))
        return
    if hasattr(sc, "draw"):
        for _ in range(int(frames)):
            sc.draw(int(spp), 0)
    else:  # an older tree: rasterize, then shade the same keys
        keys = sc.rasterize()
        for _ in range(int(frames)):
            sc.shade(keys, int(spp), 0)
    cuda.synchronize()
    for name, res in sorted(kernel_resources().items()):
        print(f"{name:22s} registers/local bytes/shared bytes: {res}")


if __name__ == "__main__":
    main(*sys.argv[1:])
