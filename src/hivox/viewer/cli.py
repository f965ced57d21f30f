"""``hivox view``: the interactive viewer from the command line.

Wired into ``hivox/cli.py`` by ``add_parser(subparsers)`` (it sets
``func=run``); also runs alone as ``python -m hivox.viewer.cli ...``.

``FILE`` is read as a grid when its extension is a grid format of
:mod:`hivox.io.formats` that is not also a mesh format (``.npz``,
``.binvox``, ``.vox``, ``.npy``, ``.tif``, ``.nrrd``), or with ``--grid``;
any other file is a triangle mesh, voxelized at ``-r N`` (default 128) with
``--method``, and its triangles travel with the page for the "mesh" toggle.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

SCENE_NAMES = ("spheres", "knot", "tree")
METHOD_NAMES = ("conservative", "paper", "single-axis")
GRID_EXTENSIONS = (".npz", ".binvox", ".vox", ".npy", ".tif", ".tiff", ".nrrd")
DEFAULT_RESOLUTION = 128

HELP = "look at a grid (or a mesh's voxelization) in the browser: an interactive WebGL2 viewer"
EXAMPLES = """examples:
  hivox view knot.npz                      serve on 127.0.0.1 and open the browser
  hivox view --scene knot -r 256           a built-in paper scene, voxelized first
  hivox view chair.obj -r 256 --up y       a mesh's voxelization; the triangles on a toggle
  hivox view big.npz --level 2 --no-browser
  hivox view knot.npz -o knot.html         one self-contained HTML file (works offline)"""


def _arguments(p):
    p.add_argument("file", nargs="?", metavar="FILE",
                   help="a grid file (.npz, .binvox, .vox, .npy, .tif, .nrrd) or a mesh file "
                        "(anything trimesh reads: voxelized at -r N)")
    p.add_argument("--scene", choices=SCENE_NAMES, help="a built-in paper scene instead of FILE")
    p.add_argument("--level", type=int, default=None, metavar="K",
                   help="hierarchy level shown first (an octree level; with --pyramid xy an "
                        "xy-mip level); default the finest that fits the texture budget")
    p.add_argument("--pyramid", choices=("octree", "xy"), default="octree",
                   help="the pyramid the level slider starts on (default octree)")
    p.add_argument("-m", "--method", default=None, choices=METHOD_NAMES,
                   help="voxelization method for meshes and scenes (default conservative)")
    p.add_argument("-r", "--resolution", type=int, default=None, metavar="N",
                   help=f"voxelize meshes and scenes at N^3 (default {DEFAULT_RESOLUTION})")
    p.add_argument("--device", default="cpu", help="voxelization device: cpu, cuda, cuda:N or gl")
    p.add_argument("--up", choices=("x", "y", "z"), default="z",
                   help="world axis drawn upward (default z, as the paper scenes; many mesh "
                        "files are y-up)")
    p.add_argument("--grid", action="store_true",
                   help="read FILE as a grid even when its extension also names a mesh "
                        "(.obj, .ply, .stl, .glb written by hivox)")
    p.add_argument("--no-mesh", action="store_true", help="do not embed a mesh's triangles")
    p.add_argument("--no-shadows", action="store_true", help="start with the hard shadow off")
    p.add_argument("--title", default=None, help="title shown in the corner")
    p.add_argument("--max-bytes", type=float, default=64.0, metavar="MIB",
                   help="texture budget in MiB (default 64): larger grids are shown through "
                        "a coarser octree level, named on screen")
    p.add_argument("--no-browser", action="store_true", help="print the URL instead of opening a browser")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
    p.add_argument("-o", "--output", default=None, metavar="PAGE.html",
                   help="write one self-contained HTML file instead of serving")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``view`` on an ``argparse`` subparsers object (as
    ``hivox/cli.py`` does for its commands); returns the subparser."""
    p = subparsers.add_parser("view", help=HELP, description=HELP, epilog=EXAMPLES,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    _arguments(p)
    p.set_defaults(func=run, _view_parser=p)
    return p


def _usage(args, message):
    parser = getattr(args, "_view_parser", None)
    if parser is None:
        raise ValueError(message)
    parser.error(message)                 # exits with status 2, as argparse does


def _check(args):
    """Every usage error, before any work."""
    if (args.file is None) == (args.scene is None):
        _usage(args, "give FILE or --scene NAME (one of them)")
    if args.resolution is not None and args.resolution < 1:
        _usage(args, f"-r/--resolution must be positive, got {args.resolution}")
    if args.level is not None and args.level < 0:
        _usage(args, f"--level must be >= 0, got {args.level}")
    if not args.max_bytes > 0:
        _usage(args, f"--max-bytes must be positive, got {args.max_bytes}")
    if not 0 <= args.port <= 65535:
        _usage(args, f"--port must be in 0..65535, got {args.port}")
    is_grid = args.file is not None and (args.grid or os.path.splitext(args.file)[1].lower()
                                         in GRID_EXTENSIONS)
    if is_grid and (args.resolution is not None or args.method is not None):
        _usage(args, f"-r/--resolution and --method voxelize meshes; {args.file} is read as a grid")
    if args.output is not None:
        if os.path.splitext(args.output)[1].lower() not in (".html", ".htm"):
            _usage(args, f"-o/--output must name an .html file, got {args.output}")
        if args.file is not None and os.path.exists(args.output) and os.path.exists(args.file) \
                and os.path.samefile(args.output, args.file):
            _usage(args, f"-o/--output {args.output} is the input FILE; choose another name")
    if args.file is not None and not os.path.isfile(args.file):
        raise FileNotFoundError(f"no such file: {args.file}")
    return is_grid


def load_source(args, is_grid):
    """``(grid, mesh or None, label)`` for the parsed arguments, through the
    public API (``hivox.load``, ``hivox.voxelize``, ``hivox.scenes``)."""
    import hivox
    if is_grid:
        return hivox.load(args.file), None, os.path.basename(args.file)
    res = args.resolution or DEFAULT_RESOLUTION
    method = args.method or "conservative"
    if args.scene is not None:
        v, f = hivox.scenes.load(args.scene)
        label = args.scene
    else:
        from hivox.io.mesh import load_mesh
        try:
            v, f = load_mesh(args.file)
        except ValueError as exc:
            raise ValueError(f"{exc} (for a grid file that hivox wrote, pass --grid)") from exc
        label = os.path.basename(args.file)
    grid = hivox.voxelize(v, f, resolution=res, method=method, device=args.device)
    return grid, (None if args.no_mesh else (v, f)), f"{label} ({res}³, {method})"


def run(args: argparse.Namespace) -> int:
    """Run ``hivox view`` for parsed arguments; returns the exit code."""
    is_grid = _check(args)
    t0 = time.perf_counter()
    grid, mesh, label = load_source(args, is_grid)
    options = dict(level=args.level, pyramid=args.pyramid, title=args.title or label,
                   max_bytes=int(args.max_bytes * 2 ** 20), mesh=mesh, up=args.up,
                   shadows=not args.no_shadows)
    nx, ny, nz = grid.shape
    what = f"{label}: {nx}x{ny}x{nz} grid, {grid.count()} voxels set"
    if args.output is not None:
        from .page import write_page
        path = write_page(grid, args.output, **options)
        size = os.path.getsize(path)
        print(f"{what} -> {path} ({size / 2 ** 20:.1f} MiB, self-contained; "
              f"{time.perf_counter() - t0:.1f} s)")
        return 0
    from .server import serve
    print(what)
    serve(grid, open_browser=not args.no_browser, port=args.port, **options)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hivox.viewer.cli``: the ``view`` command alone."""
    parser = argparse.ArgumentParser(prog="hivox view", description=HELP, epilog=EXAMPLES,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _arguments(parser)
    parser.set_defaults(_view_parser=parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        print("hivox view: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, MemoryError, ImportError) as exc:
        print(f"hivox view: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
