"""Dynamic obstacles for a grid fluid (paper section 3.2: "our real-time
hierarchical voxelization is particularly well-suited to represent dynamic
obstacles in fluid-solid interaction").

Every frame, a moving, spinning knot is voxelized as a SOLID
(``hivox.voxelize(..., fill="parity", out=grid)``: no reallocation) into a
thin slab of voxels around the plane z = 0; the slab's OR along z is the
obstacle mask of a 2D incompressible fluid (Stam's stable fluids in NumPy:
semi-Lagrangian advection, Jacobi pressure projection with solid walls,
obstacle cells moving with the knot's rigid velocity).  Dye is injected on
the left; the frames go to a GIF (Pillow) or a folder of PNGs.  Headless.

    python examples/fluid_obstacles.py --frames 120 --size 192 --out fluid.gif
    python examples/fluid_obstacles.py --frames 8 --size 32 --out frames/   # PNG sequence
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

import hivox  # noqa: E402

BOX = 2.0                    # the fluid covers [-BOX, BOX]^2


def knot_pose(t):
    """Rotation about z and centre of the knot at time t (seconds), and their
    rates, for the obstacle velocity."""
    angle = 1.2 * t
    centre = np.array([-0.6 + 0.5 * np.sin(0.7 * t), 0.45 * np.sin(1.1 * t), 0.0])
    rate = np.array([0.35 * np.cos(0.7 * t), 0.495 * np.cos(1.1 * t), 0.0])
    return angle, 1.2, centre, rate


def moved_knot(v, t):
    angle, _, centre, _ = knot_pose(t)
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return v @ R.T + centre


def obstacle_mask(grid):
    """(n, n) bool: a column of the slab holds a solid voxel."""
    return grid.to("cpu").to_dense().any(axis=2)


def advect(q, u, v, dt, h):
    """Semi-Lagrangian advection of q (cell centred) by (u, v), bilinear."""
    n = q.shape[0]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x = np.clip(i - dt * u / h, 0, n - 1.001)
    y = np.clip(j - dt * v / h, 0, n - 1.001)
    i0, j0 = x.astype(int), y.astype(int)
    fx, fy = x - i0, y - j0
    return ((1 - fx) * (1 - fy) * q[i0, j0] + fx * (1 - fy) * q[i0 + 1, j0]
            + (1 - fx) * fy * q[i0, j0 + 1] + fx * fy * q[i0 + 1, j0 + 1])


def project(u, v, solid, h, iterations):
    """Make (u, v) divergence free in the fluid cells; solid cells are walls
    (zero normal pressure gradient: a solid neighbour's pressure is the
    cell's own)."""
    div = np.zeros_like(u)
    div[1:-1, 1:-1] = (u[2:, 1:-1] - u[:-2, 1:-1] + v[1:-1, 2:] - v[1:-1, :-2]) / (2 * h)
    div[solid] = 0.0
    p = np.zeros_like(u)
    fluid = ~solid
    for _ in range(iterations):
        pc = p[1:-1, 1:-1]
        nb = []
        for di, dj in ((2, 1), (0, 1), (1, 2), (1, 0)):
            q = p[di:di + p.shape[0] - 2, dj:dj + p.shape[1] - 2]
            s = solid[di:di + p.shape[0] - 2, dj:dj + p.shape[1] - 2]
            nb.append(np.where(s, pc, q))
        p[1:-1, 1:-1] = np.where(fluid[1:-1, 1:-1],
                                 (sum(nb) - h * h * div[1:-1, 1:-1]) / 4.0, 0.0)
    u[1:-1, 1:-1] -= np.where(fluid[1:-1, 1:-1], (p[2:, 1:-1] - p[:-2, 1:-1]) / (2 * h), 0.0)
    v[1:-1, 1:-1] -= np.where(fluid[1:-1, 1:-1], (p[1:-1, 2:] - p[1:-1, :-2]) / (2 * h), 0.0)


def colour(dye, solid):
    rgb = np.empty(dye.shape + (3,))
    d = np.clip(dye, 0.0, 1.0)[..., None]
    rgb[:] = (1 - d) * np.array([0.08, 0.1, 0.16]) + d * np.array([0.35, 0.75, 1.0])
    rgb[solid] = (0.95, 0.55, 0.2)
    # image rows are y (top = +y), columns x
    return (np.transpose(rgb, (1, 0, 2))[::-1] * 255 + 0.5).astype(np.uint8)


def run(frames=60, size=128, out="fluid.gif", device="cpu", iterations=40, quiet=False):
    n = int(size)
    v0, f0 = hivox.scenes.knot(segments=192, sides=24)
    v0 = v0 * 0.9
    nz = max(4, n // 16)
    h = 2 * BOX / n
    bounds = np.array([[-BOX, -BOX, -0.5 * nz * h], [BOX, BOX, 0.5 * nz * h]])
    grid = hivox.voxelize(v0, f0, bounds=bounds, resolution=(n, n, nz), fill="parity",
                          device=device)
    u = np.zeros((n, n))
    v = np.zeros((n, n))
    dye = np.zeros((n, n))
    centres = (np.arange(n) + 0.5) * h - BOX
    X, Y = np.meshgrid(centres, centres, indexing="ij")
    dt = 0.04
    images, seconds = [], 0.0
    for frame in range(frames):
        t = frame * dt
        t0 = time.perf_counter()
        hivox.voxelize(moved_knot(v0, t), f0, out=grid, fill="parity", device=device)
        solid = obstacle_mask(grid)
        seconds += time.perf_counter() - t0
        _, omega, centre, rate = knot_pose(t)
        # inflow on the left, dye in a band
        u[:3, :] = 1.0
        band = np.abs(centres) < 0.35 * BOX
        dye[:3, band] = 1.0
        u, v, dye = advect(u, u, v, dt, h), advect(v, u, v, dt, h), advect(dye, u, v, dt, h)
        # obstacle cells move with the knot: v = rate + omega x (p - centre)
        u[solid] = rate[0] - omega * (Y[solid] - centre[1])
        v[solid] = rate[1] + omega * (X[solid] - centre[0])
        project(u, v, solid, h, iterations)
        u[solid] = rate[0] - omega * (Y[solid] - centre[1])
        v[solid] = rate[1] + omega * (X[solid] - centre[0])
        dye[solid] = 0.0
        images.append(colour(dye, solid))
    write(images, out)
    if not quiet:
        print(f"{frames} frames of {n}x{n} (obstacle voxelized as a {n}x{n}x{nz} solid on "
              f"{device}: {1e3 * seconds / max(frames, 1):.1f} ms/frame, first frame's JIT "
              f"included) -> {out}")
    return images


def write(images, out):
    from hivox.io.atomic import atomic_open
    from hivox.io.png import write_png
    if out.lower().endswith(".gif"):
        try:
            from PIL import Image
        except ImportError:
            raise SystemExit("writing a GIF needs Pillow (pip install pillow); give a folder "
                             "for a PNG sequence instead") from None
        frames = [Image.fromarray(a) for a in images]
        with atomic_open(out, "wb") as fh:
            frames[0].save(fh, format="GIF", save_all=True, append_images=frames[1:],
                           duration=40, loop=0)
        return
    os.makedirs(out, exist_ok=True)
    for k, a in enumerate(images):
        write_png(os.path.join(out, f"frame_{k:04d}.png"), a)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--size", type=int, default=128, help="fluid cells per side")
    p.add_argument("--out", default="fluid.gif", help="a .gif file, or a folder for PNG frames")
    p.add_argument("--device", default="cpu", help="where the obstacle is voxelized")
    p.add_argument("--iterations", type=int, default=40, help="Jacobi pressure iterations")
    a = p.parse_args(argv)
    if a.frames < 1 or a.size < 8:
        p.error("--frames must be >= 1 and --size >= 8")
    run(a.frames, a.size, a.out, a.device, a.iterations)
    return 0


if __name__ == "__main__":
    sys.exit(main())
