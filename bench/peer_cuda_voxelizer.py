"""Time cuda_voxelizer (Forceflow/cuda_voxelizer), the most used GPU voxelizer,
on hivox's scenes, so a benchmark can report both in the same call.

cuda_voxelizer is built by ``../shared/tools/build-cuda-voxelizer.sh`` into the
git-ignored ``.peers/`` (it links GPL code and is never committed).  It reads a
mesh file, voxelizes it into an N^3 bit grid (the mesh's bounding cube) and
prints ``[Perf] Voxelization GPU time: X ms`` (CUDA events around its one
triangle kernel, 0.1 ms resolution; its grid and triangles live in managed
memory, so the time includes their migration to the GPU: that is the tool as
users run it).  With ``-cpu`` it runs its OpenMP CPU voxelizer and prints
``[Perf] CPU voxelization time``.  Each run is one process; the process is
stopped as soon as the time is printed (the output file it would write next is
not part of the measurement and at 2048^3 takes longer than everything else).

    python bench/peer_cuda_voxelizer.py --exe .peers/cuda_voxelizer [--sizes 128 256] [--cpu]
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

_TIME = re.compile(r"\[Perf\] (?:Voxelization GPU|CPU voxelization) time: ([0-9.]+) ms")


def write_ply(path, vertices, faces):
    """A binary little-endian PLY (float32 vertices, int32 faces)."""
    v = np.ascontiguousarray(vertices, dtype="<f4")
    f = np.ascontiguousarray(faces, dtype="<i4")
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", 3)])
    rec["n"] = 3
    rec["i"] = f
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(rec.tobytes())


def run_once(exe, mesh_path, n, cpu=False, timeout=300):
    """One cuda_voxelizer process at ``n``^3: its printed time in ms."""
    env = dict(os.environ)
    lib = os.path.join(os.path.dirname(os.path.abspath(exe)), "lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    exe = os.path.abspath(exe)
    cmd = [exe, "-f", mesh_path, "-s", str(n)] + (["-cpu"] if cpu else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                            text=True, cwd=os.path.dirname(mesh_path))
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            m = _TIME.search(line)
            if m:
                return float(m.group(1))
    finally:
        proc.kill()
        proc.wait(timeout)
    raise RuntimeError(f"cuda_voxelizer printed no time for {mesh_path} at {n}:\n" + "".join(lines[-20:]))


def time_peer(exe, meshes, sizes, repeat=3, cpu=False, log=print):
    """``meshes``: {name: (vertices, faces)}.  Returns rows of median ms."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for name, (v, f) in meshes.items():
            paths[name] = os.path.join(tmp, f"{name}.ply")
            write_ply(paths[name], v, f)
        for n in sizes:
            for name, path in paths.items():
                ts = [run_once(exe, path, n, cpu=cpu) for _ in range(repeat)]
                row = {"scene": name, "resolution": n, "mode": "cpu" if cpu else "gpu",
                       "ms": statistics.median(ts), "runs_ms": ts}
                rows.append(row)
                log(f"  cuda_voxelizer{' -cpu' if cpu else ''} {name:8s} {n:5d}^3: "
                    f"{row['ms']:8.1f} ms (runs {', '.join(f'{t:.1f}' for t in ts)})")
    return rows


def main(argv=None):
    from hivox import scenes
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--exe", required=True)
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 512, 1024, 2048])
    ap.add_argument("--scenes", nargs="+", default=["spheres", "knot", "tree"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cpu", action="store_true")
    args = ap.parse_args(argv)
    meshes = {s: scenes.load(s) for s in args.scenes}
    return time_peer(args.exe, meshes, args.sizes, args.repeat, args.cpu)


if __name__ == "__main__":
    main()
