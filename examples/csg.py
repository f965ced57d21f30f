"""Constructive solid geometry on voxel solids (the paper's abstract: "CSG").

The knot and a sphere are voxelized as SOLIDS on one placement (the same
``bounds`` and ``resolution``), combined with the grid operators
(``a | b``, ``a & b``, ``a - b``, ``b - a``), and each result is drawn with
``hivox.render``; the four pictures go side by side into one PNG, and the
difference is rebuilt as a watertight mesh with ``hivox.repair``'s surface
extraction when ``--mesh`` is given.  Headless.

    python examples/csg.py --resolution 128 --out csg.png --mesh knot_minus_sphere.obj
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

import hivox  # noqa: E402


def sphere(radius, centre, slices=48, stacks=32):
    return hivox.scenes.uv_sphere(radius, slices, stacks, centre)


def run(resolution=96, out="csg.png", mesh=None, size=256, device="cpu", quiet=False):
    from hivox.io.png import write_png
    from hivox.rendering.preview import render
    kv, kf = hivox.scenes.knot()
    sv, sf = sphere(0.55, (0.45, 0.0, 0.0))
    bounds = np.array([[-1.0, -1.0, -0.6], [1.0, 1.0, 0.6]])
    knot = hivox.voxelize(kv, kf, bounds=bounds, resolution=resolution, fill="parity",
                          device=device)
    ball = hivox.voxelize(sv, sf, bounds=bounds, resolution=resolution, fill="parity",
                          device=device)
    results = {"knot | sphere": knot | ball, "knot & sphere": knot & ball,
               "knot - sphere": knot - ball, "sphere - knot": ball - knot}
    pictures = []
    for name, g in results.items():
        pictures.append(render(g.to("cpu"), size=size, azimuth=-60, elevation=35))
        if not quiet:
            print(f"{name:14s} {g.count():8d} voxels")
    write_png(out, np.concatenate(pictures, axis=1))
    if mesh:
        from hivox.apps.repair import well_composed
        from hivox.io.meshes import write_voxel_mesh
        g = results["knot - sphere"].to("cpu")
        solid, _ = well_composed(np.pad(g.to_dense(), 1))
        write_voxel_mesh(hivox.BitGrid.from_dense(solid, g.origin - g.pitch, g.pitch), mesh)
    if not quiet:
        print(f"-> {out}" + (f", {mesh}" if mesh else ""))
    return results


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--size", type=int, default=256, help="pixels per picture")
    p.add_argument("--out", default="csg.png")
    p.add_argument("--mesh", default=None, help="also write knot - sphere as a closed mesh (.obj, .stl, .glb)")
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    run(a.resolution, a.out, a.mesh, a.size, a.device)
    return 0


if __name__ == "__main__":
    sys.exit(main())
