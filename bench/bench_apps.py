"""Benchmark of the applications, CPU and CUDA.

collision  the knot (52,992 triangles) against a moving copy of itself:
           ``transform``: b = the same grid moved by a rigid T(t) (a yes/no
           query, and a query collecting every contact, with the extra
           contacts of the conservative slack counted against the exact
           float64 box test, slack = 0); ``same``: the moved copy
           re-voxelized into b's words every frame (voxelize + pyramid time
           reported apart), then ``collide(a, b)`` against the dense word AND
           of the same grids.  Queries per second = 1 / median query time.
distance   ``distance_field`` of the knot's solid at 256^3 and 1024^3
           (unsigned and signed), and scipy's ``distance_transform_edt`` on
           the dense grid at 256^3 on the CPU (same numbers, the baseline).
fill       ``voxelize(knot, fill=...)`` at 256^3 per fill mode (winding at
           32^3), beside the surface alone.
winding    ``interior(mesh, fill="winding")`` at 128^3 (``--winding-sizes``):
           the fast path on the closed knot (52,992 triangles), a closed UV
           sphere of 69,696 triangles, the knot with every 37th face removed
           (1,433 holes), its first half (an open tube) and the knot as a soup
           of loose triangles (every triangle shrunk 1% about its centroid:
           no shared edge, so the caps are the whole mesh); the exact
           O(voxels x triangles) sum (the path before) at 32^3 on the knot,
           and at 128^3 on 1/256 of the columns, scaled up.  Wall time and
           process CPU time (all threads; on a shared machine the CPU time /
           threads is the closer measure of an idle machine's wall time), the
           voxels left to the exact sum, and agreement with the exact sum on
           the 32^3 grid.

Every timing: one warm-up call (JIT compile, reported as ``first_ms``), then
the median of ``--repeat`` runs (CUDA: synchronized).  ``--quick``: small
sizes, few repeats (a smoke run).

    python bench/bench_apps.py [--quick] [--json out.json] [--devices cpu,cuda]
                               [--sections collision,distance,fill] [--distance-sizes 256,1024]
"""

import argparse
import os
import statistics
import sys
import time

import numba
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import machine, write_json  # noqa: E402
import hivox  # noqa: E402
from hivox.apps.collide import collide  # noqa: E402
from hivox.apps.distance import distance_field  # noqa: E402
from hivox._kernels import fill as KF  # noqa: E402

SECTIONS = ("collision", "distance", "fill", "winding")


def log(*a):
    print(*a, flush=True)


def sync(device):
    if device.startswith("cuda"):
        from numba import cuda
        cuda.synchronize()


def timed(fn, device, repeat):
    t = time.perf_counter()
    out = fn()
    sync(device)
    first = time.perf_counter() - t
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t)
    return out, first * 1e3, statistics.median(times) * 1e3


def rigid(t):
    """The moving copy's pose at time t: a turn about a tilted axis and a
    sweep through the knot along x (half the poses collide)."""
    axis = np.array([0.3, 0.5, 0.81])
    axis /= np.linalg.norm(axis)
    a = 0.7 * t
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [2.4 * np.cos(0.5 * t), 0.3 * np.sin(t), 0.1]
    return T


def bench_collision(devices, res, frames, repeat, out):
    v, f = hivox.scenes.knot()
    for device in devices:
        a = hivox.voxelize(v, f, resolution=res, device=device)
        a.hierarchy()
        b = a.copy()
        b.hierarchy()
        # --- transform: b is a's grid moved by T(t)
        poses = [rigid(2 * np.pi * k / frames) for k in range(frames)]
        hits = [bool(collide(a, b, transform=T)) for T in poses]          # warm-up
        t0 = time.perf_counter()
        for T in poses:
            collide(a, b, transform=T)
        sync(device)
        per = (time.perf_counter() - t0) / frames
        extra, pairs, t_contacts = 0, 0, []
        warm = poses[hits.index(True)] if any(hits) else poses[0]
        collide(a, b, transform=warm, contacts=True)                      # warm-up (JIT)
        for T in poses[::4]:
            t = time.perf_counter()
            r = collide(a, b, transform=T, contacts=True)
            sync(device)
            t_contacts.append(time.perf_counter() - t)
            exact = collide(a, b, transform=T, contacts=True, slack=0.0)
            extra += r.pairs - exact.pairs
            pairs += exact.pairs
        row = dict(section="collision", mode="transform", device=device, resolution=res,
                   frames=frames, collide_fraction=float(np.mean(hits)),
                   query_ms=per * 1e3, queries_per_s=1.0 / per,
                   contacts_query_ms=statistics.median(t_contacts) * 1e3,
                   exact_pairs=pairs, extra_pairs=extra)
        out.append(row)
        log(f"collision transform {device} {res}^3: {row['query_ms']:.3f} ms/query "
            f"({row['queries_per_s']:.0f}/s), contacts {row['contacts_query_ms']:.2f} ms, "
            f"{extra} extra of {pairs} exact pairs, {row['collide_fraction']:.0%} collide")
        # --- same placement: re-voxelize the moved copy every frame
        box = np.array([[-3.4, -1.6, -1.0], [3.4, 1.6, 1.0]])
        a = hivox.voxelize(v, f, bounds=box, resolution=(2 * res, res, res // 2), device=device)
        a.hierarchy()
        b = a.copy()
        t_vox, t_col, t_and, hits = [], [], [], []
        for k in range(frames + 1):
            off = np.array([2.4 * np.cos(2 * np.pi * k / frames), 0.2, 0.0])
            t = time.perf_counter()
            hivox.voxelize(v + off, f, out=b, device=device)
            b.hierarchy()
            sync(device)
            t1 = time.perf_counter()
            hit = bool(collide(a, b))
            sync(device)
            t2 = time.perf_counter()
            dense = bool((a & b).count())
            sync(device)
            t3 = time.perf_counter()
            assert hit == dense
            if k:                         # frame 0 is the warm-up
                t_vox.append(t1 - t)
                t_col.append(t2 - t1)
                t_and.append(t3 - t2)
                hits.append(hit)
        row = dict(section="collision", mode="same", device=device, shape=list(a.shape),
                   frames=frames, voxelize_ms=statistics.median(t_vox) * 1e3,
                   query_ms=statistics.median(t_col) * 1e3,
                   queries_per_s=1.0 / statistics.median(t_col),
                   dense_and_ms=statistics.median(t_and) * 1e3,
                   collide_fraction=float(np.mean(hits)))
        out.append(row)
        log(f"collision same {device} {a.shape}: voxelize+pyramids {row['voxelize_ms']:.2f} ms, "
            f"collide {row['query_ms']:.3f} ms ({row['queries_per_s']:.0f}/s), dense AND "
            f"{row['dense_and_ms']:.3f} ms, {row['collide_fraction']:.0%} collide")


def bench_distance(devices, sizes, repeat, out):
    v, f = hivox.scenes.knot()
    for n in sizes:
        solid_cpu = None
        for device in devices:
            try:
                solid = hivox.voxelize(v, f, resolution=n, fill="parity", device=device)
            except MemoryError as exc:
                log(f"distance {device} {n}^3: skipped ({exc})")
                continue
            surface = hivox.voxelize(v, f, resolution=n, device=device)
            reps = repeat if n <= 512 else 1
            for signed, g in ((False, surface), (True, solid)):
                try:
                    _, first, med = timed(lambda: distance_field(g, signed=signed), device, reps)
                except MemoryError as exc:
                    log(f"distance {device} {n}^3 signed={signed}: skipped ({exc})")
                    continue
                row = dict(section="distance", device=device, resolution=n, signed=signed,
                           first_ms=first, ms=med, voxels_per_s=n ** 3 / (med / 1e3))
                out.append(row)
                log(f"distance {device} {n}^3 signed={signed}: {med:.1f} ms "
                    f"({row['voxels_per_s'] / 1e6:.1f} M voxels/s; first {first:.0f} ms)")
            if device == "cpu":
                solid_cpu = surface
        if solid_cpu is not None and n <= 256:
            try:
                from scipy.ndimage import distance_transform_edt
            except ImportError:
                log("distance scipy: skipped (scipy is not installed)")
                continue
            dense = ~solid_cpu.to_dense()
            t = time.perf_counter()
            ref = distance_transform_edt(dense, sampling=solid_cpu.pitch)
            ms = (time.perf_counter() - t) * 1e3
            err = float(np.abs(distance_field(solid_cpu) - ref).max())
            out.append(dict(section="distance", device="cpu", resolution=n, tool="scipy",
                            ms=ms, max_abs_difference=err))
            log(f"distance scipy {n}^3: {ms:.1f} ms (max |hivox - scipy| = {err:.2e})")


def bench_fill(devices, res, winding_res, repeat, out):
    import warnings
    v, f = hivox.scenes.knot()
    for device in devices:
        for fill in ("parity", "vote", "flood", "winding"):
            n = res if fill != "winding" else winding_res
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                g, first, med = timed(lambda: hivox.voxelize(v, f, resolution=n, fill=fill,
                                                             device=device), device,
                                      repeat if fill != "winding" else 1)
            _, _, surf = timed(lambda: hivox.voxelize(v, f, resolution=n, device=device),
                               device, repeat)
            row = dict(section="fill", device=device, fill=fill, resolution=n, first_ms=first,
                       ms=med, surface_only_ms=surf, voxels=g.count())
            out.append(row)
            log(f"fill {fill} {device} {n}^3: {med:.1f} ms (surface alone {surf:.1f} ms), "
                f"{row['voxels']} voxels")


def winding_meshes():
    v, f = hivox.scenes.knot()
    sv, sf = hivox.scenes.uv_sphere(1.0, 264, 133)
    tri = v[f]
    c = tri.mean(axis=1, keepdims=True)
    soup = (c + 0.99 * (tri - c)).reshape(-1, 3)
    return [("knot (closed)", v, f), (f"sphere {len(sf)} (closed)", sv, sf),
            ("knot, 1/37 faces removed", v, f[np.arange(len(f)) % 37 != 0]),
            ("knot, first half (open)", v, f[: len(f) // 2]),
            ("knot as a loose soup", soup, np.arange(len(soup)).reshape(-1, 3))]


def bench_winding(devices, sizes, out):
    from hivox import _devices
    from hivox.apps.fill import interior
    from hivox.grid import BitGrid
    meshes = winding_meshes()
    kv, kf = meshes[0][1], meshes[0][2]
    for device in devices:
        apps = _devices.apps(device)
        # compile: the walk, and the exact sum of the voxels on a box's faces
        interior(kv, kf[::97], fill="winding", resolution=8, device=device)
        box = np.array([[x, y, z] for x in (1.5, 4.5) for y in (1.5, 4.5) for z in (1.5, 4.5)])
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
                 (1, 5, 7, 3)]
        bf = np.array([q[:3] for q in quads] + [(q[0], q[2], q[3]) for q in quads])
        interior(box, bf, fill="winding", like=BitGrid.empty((6, 6, 6), 0.0, 1.0, device=device))
        for n in sizes:
            for name, v, f in meshes:
                t, c = time.perf_counter(), time.process_time()
                g = interior(v, f, fill="winding", resolution=n, device=device)
                sync(device)
                wall, cpu = time.perf_counter() - t, time.process_time() - c
                left = {}

                def progress(done, total, exact=None):
                    if exact is not None:
                        left["exact"] = exact

                apps.winding((v - g.origin) / g.pitch, f, g.shape, device, progress=progress)
                row = dict(section="winding", device=device, mesh=name, triangles=len(f),
                           resolution=n, path="fast", ms=wall * 1e3, cpu_ms=cpu * 1e3,
                           voxels=g.count(), exact_voxels=left.get("exact"))
                out.append(row)
                log(f"winding {device} {name} {n}^3: {wall:.2f} s wall, {cpu:.2f} s CPU, "
                    f"{row['voxels']} voxels inside, {row['exact_voxels']} summed exactly")
    # the path before: the exact sum at every centre (CPU), 32^3 whole and, for each
    # size, 1/256 of the columns scaled up
    from hivox.backends.cpu import apps as cpu_apps
    shape, origin, pitch = hivox.place(kv, resolution=32)
    gu = (kv - origin) / pitch
    cpu_apps.winding_exact(gu, kf[:4], (4, 4, 4))                             # compile
    t, c = time.perf_counter(), time.process_time()
    exact = BitGrid(cpu_apps.winding_exact(gu, kf, shape), shape).to_dense()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    same = bool(np.array_equal(exact, interior(kv, kf, fill="winding", resolution=32).to_dense()))
    out.append(dict(section="winding", device="cpu", mesh=meshes[0][0], triangles=len(kf),
                    resolution=32, path="exact", ms=wall * 1e3, cpu_ms=cpu * 1e3,
                    fast_equals_exact=same))
    log(f"winding exact cpu {meshes[0][0]} 32^3: {wall:.2f} s wall, {cpu:.2f} s CPU "
        f"(the fast path's voxels equal: {same})")
    for n in sizes:
        shape, origin, pitch = hivox.place(kv, resolution=n)
        gu = (kv - origin) / pitch
        sample = 256
        cols = np.arange(0, n * n, sample)
        t, c = time.perf_counter(), time.process_time()
        _exact_columns(gu, kf, cols, n)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        out.append(dict(section="winding", device="cpu", mesh=meshes[0][0], triangles=len(kf),
                        resolution=n, path=f"exact, 1/{sample} of the columns scaled",
                        ms=wall * sample * 1e3, cpu_ms=cpu * sample * 1e3))
        log(f"winding exact cpu {meshes[0][0]} {n}^3: about {wall * sample:.0f} s wall, "
            f"{cpu * sample:.0f} s CPU (1/{sample} of the columns, scaled)")


@numba.njit(parallel=True)
def _exact_column_words(verts, faces, cols, n, words):
    for c in numba.prange(cols.shape[0]):
        i, j = cols[c] // n, cols[c] % n
        for w in range(words.shape[1]):
            bits = 0
            for b in range(min(32, n - 32 * w)):
                if abs(KF.winding_number(verts, faces, i + 0.5, j + 0.5, 32 * w + b + 0.5)) >= 0.5:
                    bits |= 1 << b
            words[c, w] = bits


def _exact_columns(gu, f, cols, n):
    """The exact kernel on the columns ``cols`` of an n^3 grid."""
    words = np.zeros((len(cols), -(-n // 32)), np.uint32)
    _exact_column_words(gu, f[:4], cols[:2], n, words[:2])                # compile
    _exact_column_words(gu, f, cols, n, words)
    return words


def main(argv=None):
    ap = argparse.ArgumentParser(description="hivox applications benchmark")
    ap.add_argument("--quick", action="store_true", help="small sizes, few repeats")
    ap.add_argument("--json", default=None, help="write the results as JSON to this path")
    ap.add_argument("--devices", default=None, help="comma list (default: cpu, and cuda if there)")
    ap.add_argument("--sections", default=",".join(SECTIONS))
    ap.add_argument("--repeat", type=int, default=None)
    ap.add_argument("--winding-sizes", default=None,
                    help="comma list of N for the N^3 winding fills (default 128)")
    ap.add_argument("--distance-sizes", default=None,
                    help="comma list of N for the N^3 distance fields (default 256,1024)")
    a = ap.parse_args(argv)
    if a.devices is None:
        devices = ["cpu"]
        try:
            from numba import cuda
            if cuda.is_available():
                devices.append("cuda")
        except Exception:  # noqa: BLE001
            pass
    else:
        devices = [d.strip() for d in a.devices.split(",") if d.strip()]
    repeat = a.repeat or (2 if a.quick else 5)
    sections = a.sections.split(",")
    out = []
    info = machine(gpu=True)
    log(f"machine: {info}")
    if "collision" in sections:
        bench_collision(devices, 64 if a.quick else 128, 8 if a.quick else 64, repeat, out)
    if "distance" in sections:
        sizes = ([int(x) for x in a.distance_sizes.split(",")] if a.distance_sizes
                 else [64, 128] if a.quick else [256, 1024])
        bench_distance(devices, sizes, repeat, out)
    if "fill" in sections:
        bench_fill(devices, 64 if a.quick else 256, 16 if a.quick else 32, repeat, out)
    if "winding" in sections:
        sizes = ([int(x) for x in a.winding_sizes.split(",")] if a.winding_sizes
                 else [48] if a.quick else [128])
        bench_winding(devices, sizes, out)
    if a.json:
        write_json(a.json, dict(machine=info, results=out))
        log(f"-> {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
