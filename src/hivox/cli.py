"""The ``hivox`` command line.  Heavy modules are imported inside commands."""

import argparse
import sys
import time

EXAMPLES = {
    "voxelize": "example: hivox voxelize --scene knot -r 128 -o knot.npz",
    "info": "example: hivox info knot.npz",
}


def _parser():
    p = argparse.ArgumentParser(prog="hivox", description="Hierarchical binary voxelization.")
    sub = p.add_subparsers(dest="command", required=True)

    v = sub.add_parser("voxelize", help="voxelize a mesh file or a built-in scene",
                       epilog=EXAMPLES["voxelize"])
    src = v.add_mutually_exclusive_group(required=True)
    src.add_argument("input", nargs="?", help="mesh file (anything trimesh reads)")
    src.add_argument("--scene", choices=["spheres", "knot", "tree"], help="a built-in paper scene")
    v.add_argument("-r", "--resolution", type=int, nargs="+", default=None,
                   help="N for N^3, or NX NY NZ (default 128)")
    v.add_argument("--pitch", type=float, default=None, help="voxel size instead of resolution")
    v.add_argument("-m", "--method", default="conservative",
                   choices=["conservative", "paper", "single-axis"])
    v.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or gl")
    v.add_argument("-o", "--output", required=True, help="output grid (.npz)")
    v.set_defaults(func=_cmd_voxelize)

    i = sub.add_parser("info", help="describe a saved grid", epilog=EXAMPLES["info"])
    i.add_argument("file")
    i.set_defaults(func=_cmd_info)
    return p


def _resolution(values):
    if values is None:
        return None
    if len(values) == 1:
        return values[0]
    if len(values) == 3:
        return tuple(values)
    raise SystemExit("hivox: --resolution takes 1 or 3 integers")


def _cmd_voxelize(args):
    import hivox
    from hivox.io.npz import save_npz
    if args.scene:
        mesh, faces = hivox.scenes.load(args.scene), None
        mesh, faces = mesh
        name = args.scene
    else:
        mesh, faces, name = args.input, None, args.input
    t0 = time.perf_counter()
    grid = hivox.voxelize(mesh, faces, resolution=_resolution(args.resolution), pitch=args.pitch,
                          method=args.method, device=args.device)
    seconds = time.perf_counter() - t0
    save_npz(grid, args.output)
    nx, ny, nz = grid.shape
    print(f"{name}: {nx}x{ny}x{nz} {args.method} grid, {grid.count()} voxels set, "
          f"{seconds * 1e3:.1f} ms (JIT compile included on a first run) -> {args.output}")
    return 0


def _cmd_info(args):
    from hivox.io.npz import load_npz
    g = load_npz(args.file)
    h = g.hierarchy()
    nx, ny, nz = g.shape
    print(f"{args.file}\n  shape   {nx} x {ny} x {nz}\n  origin  {g.origin.tolist()}\n"
          f"  pitch   {g.pitch.tolist()}\n  voxels  {g.count()} set of {nx * ny * nz}\n"
          f"  memory  {g.nbytes} bytes of words\n  levels  {len(h.levels)} xy-mip, {len(h.octree)} octree")
    return 0


def main(argv=None):
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, FileNotFoundError, MemoryError, ImportError) as exc:
        print(f"hivox: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
