"""The ``hivox`` command line.

One subparser per command, each built by an ``_add_<command>(sub)`` function
listed in :data:`COMMANDS` and run by its ``_cmd_<command>(args)`` handler,
which returns the exit code.  Heavy modules are imported inside handlers, so
``hivox --help`` stays instant.  To add a command: write both functions
(put an example in ``EXAMPLES``) and append the adder to ``COMMANDS``.

Exit codes: 0 success, 1 when an input or the command failed, 2 for a usage
error.
"""

import argparse
import glob
import os
import sys
import time

SCENE_NAMES = ("spheres", "knot", "tree")
MESH_EXTENSIONS = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf", ".dae", ".3mf")
METHOD_NAMES = ("conservative", "paper", "single-axis")

EXAMPLES = {
    "voxelize": """examples:
  hivox voxelize --scene knot -r 128 -o knot.npz
  hivox voxelize chair.obj -r 64 -o chair.binvox
  hivox voxelize 'models/**/*.obj' --out-dir voxels --format binvox -r 128 --skip-existing
  hivox voxelize models/ --out-dir voxels --format vox --pitch 0.01""",
    "info": "example:\n  hivox info knot.npz",
    "convert": "examples:\n  hivox convert knot.npz knot.binvox\n  hivox convert chair.binvox chair.obj",
    "render": """examples:
  hivox render knot.npz -o knot.png
  hivox render knot.npz -o knot_level3.png --level 3 --azimuth 30 --elevation 40 --size 800 600
  hivox render knot.npz -o knot_ao.png --ao --ao-rays 32""",
    "repair": """examples:
  hivox repair broken.obj fixed.obj -r 128
  hivox repair scan.ply closed.stl -r 256 --close 2 --offset mid --surface marching_cubes""",
    "slices": "example:\n  hivox slices knot.npz -o knot_slices.png --count 16",
    "shadows": """examples:
  hivox shadows --scene tree --spp 16 -o tree.png
  hivox shadows chair.obj -r 256 --spp 64 --device cuda --size 1920 1080 -o chair.png""",
}


class UsageError(Exception):
    """A command line that cannot run as given (exit code 2)."""


def _sub(sub, name, help_):
    return sub.add_parser(name, help=help_, description=help_, epilog=EXAMPLES.get(name),
                          formatter_class=argparse.RawDescriptionHelpFormatter)


# ------------------------------------------------------------------ voxelize

def _add_voxelize(sub):
    v = _sub(sub, "voxelize", "voxelize mesh files (or a built-in paper scene) into grid files")
    v.add_argument("inputs", nargs="*", metavar="INPUT",
                   help="mesh files, glob patterns (quoted) or folders (searched recursively for "
                        + ", ".join(MESH_EXTENSIONS) + ")")
    v.add_argument("--scene", action="append", default=[], choices=SCENE_NAMES,
                   help="a built-in paper scene (repeatable)")
    v.add_argument("-o", "--output", help="output file for ONE input; the extension picks the format")
    v.add_argument("--out-dir", help="output folder, one file per input (named after it)")
    v.add_argument("--format", default=None,
                   help="output format with --out-dir: npz (default), binvox, vox, ply, obj, glb, "
                        "stl, npy, tif, nrrd")
    v.add_argument("-r", "--resolution", type=int, nargs="+", default=None, metavar="N",
                   help="N for N^3 cubic voxels, or NX NY NZ (default 128)")
    v.add_argument("--pitch", type=float, nargs="+", default=None, metavar="H",
                   help="voxel size (1 or 3 values) instead of a resolution")
    v.add_argument("--bounds", type=float, nargs=6, default=None,
                   metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="world box to place every grid on (default: each mesh's bounding box)")
    v.add_argument("-m", "--method", default="conservative", choices=METHOD_NAMES)
    v.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or gl (default cpu)")
    v.add_argument("--skip-existing", action="store_true",
                   help="leave inputs whose output file exists (resume a batch)")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    # Dask (hivox/batch.py): either flag runs the inputs as tasks on a cluster
    v.add_argument("--workers", type=int, default=None, metavar="N",
                   help="run on a local Dask cluster of N worker processes (with --device cuda: "
                        "one worker per GPU, N GPUs)")
    v.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler (tcp://host:8786)")
    v.set_defaults(func=_cmd_voxelize)


def _resolution(values):
    if values is None:
        return None
    if len(values) == 1:
        return values[0]
    if len(values) == 3:
        return tuple(values)
    raise UsageError("--resolution takes 1 or 3 integers")


def _pitch(values):
    if values is None:
        return None
    if len(values) in (1, 3):
        return values[0] if len(values) == 1 else tuple(values)
    raise UsageError("--pitch takes 1 or 3 numbers")


def _expand(inputs):
    """(label, path, relative output stem or None, error) per input file."""
    out = []
    for item in inputs:
        if os.path.isdir(item):
            found = []
            for root, dirs, files in os.walk(item):
                dirs.sort()
                for f in sorted(files):
                    if os.path.splitext(f)[1].lower() in MESH_EXTENSIONS:
                        p = os.path.join(root, f)
                        found.append((p, os.path.splitext(os.path.relpath(p, item))[0]))
            if not found:
                out.append((item, None, None, "folder holds no mesh file"))
            out.extend((p, p, rel, None) for p, rel in found)
        elif any(ch in item for ch in "*?[") and not os.path.exists(item):
            matches = sorted(p for p in glob.glob(item, recursive=True) if os.path.isfile(p))
            if not matches:
                out.append((item, None, None, "no file matches this pattern"))
            out.extend((p, p, None, None) for p in matches)
        else:
            out.append((item, item, None, None if os.path.isfile(item) else "no such file"))
    return out


def _jobs(args):
    """(label, source, output path, error) per input; source is a path or
    ("scene", name)."""
    from hivox.io.formats import format_for
    entries = [(f"scene {s}" if args.inputs else s, ("scene", s), s, None) for s in args.scene]
    entries += _expand(args.inputs)
    if not entries:
        raise UsageError("give at least one INPUT or --scene NAME")
    if args.output and args.out_dir:
        raise UsageError("give -o OUT (one input) or --out-dir DIR (many), not both")
    if args.output:
        if len(entries) != 1:
            raise UsageError(f"-o names one output file but there are {len(entries)} inputs; "
                             f"use --out-dir DIR --format FMT")
        if args.format:
            format_for(args.output, args.format)
        else:
            format_for(args.output)
        label, src, _, err = entries[0]
        return [(label, src, args.output, err)]
    if not args.out_dir:
        raise UsageError("give -o OUT for one input or --out-dir DIR for many")
    fmt = format_for("x", args.format or "npz")
    ext = fmt.extensions[0]
    jobs = []
    for label, src, rel, err in entries:
        if isinstance(src, tuple):
            stem = src[1]
        elif rel is not None:
            stem = rel
        else:
            stem = os.path.splitext(os.path.basename(src or label))[0]
        jobs.append((label, src, os.path.join(args.out_dir, stem + ext), err))
    return jobs


class _Progress:
    """tqdm over the inputs when it is installed and wanted, else plain lines."""

    def __init__(self, total, enabled):
        self.total, self.done, self.bar = total, 0, None
        if enabled and total > 1:
            try:
                from tqdm import tqdm
                self.bar = tqdm(total=total, unit="input", file=sys.stderr, dynamic_ncols=True)
            except ImportError:
                pass

    def line(self, text, err=False):
        stream = sys.stderr if err else sys.stdout
        prefix = "" if self.total == 1 or self.bar else f"[{self.done + 1}/{self.total}] "
        if self.bar is not None:
            self.bar.write(text, file=stream)
        else:
            print(prefix + text, file=stream, flush=True)

    def step(self):
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _cmd_voxelize(args):
    import hivox
    if getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None:
        return _cmd_voxelize_dask(args)
    res, pitch = _resolution(args.resolution), _pitch(args.pitch)
    jobs = _jobs(args)
    progress = _Progress(len(jobs), not args.no_progress)
    failures, written, skipped, voxels = [], 0, 0, 0
    seen = {}
    t_all = time.perf_counter()
    first = True
    try:
        for label, src, out, err in jobs:
            try:
                if err:
                    raise ValueError(err)
                if out in seen:
                    raise ValueError(f"output {out} is also the output of {seen[out]}; rename one")
                seen[out] = label
                if args.skip_existing and os.path.exists(out):
                    skipped += 1
                    progress.line(f"{label}: skipped, {out} exists")
                    continue
                if isinstance(src, tuple):
                    mesh, faces = hivox.scenes.load(src[1])
                else:
                    mesh, faces = src, None
                t0 = time.perf_counter()
                grid = hivox.voxelize(mesh, faces, resolution=res, pitch=pitch,
                                      bounds=None if args.bounds is None else
                                      [args.bounds[:3], args.bounds[3:]],
                                      method=args.method, device=args.device)
                seconds = time.perf_counter() - t0
                folder = os.path.dirname(out)
                if folder:
                    os.makedirs(folder, exist_ok=True)
                hivox.save(grid, out)
                n = grid.count()
                voxels += n
                written += 1
                nx, ny, nz = grid.shape
                note = " (JIT compile included on a first run)" if first else ""
                first = False
                progress.line(f"{label}: {nx}x{ny}x{nz} {args.method} grid, {n} voxels set, "
                              f"{seconds * 1e3:.1f} ms{note} -> {out}")
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:  # noqa: BLE001 - report the input, go on with the batch
                failures.append((label, f"{type(exc).__name__}: {exc}" if not isinstance(
                    exc, (ValueError, OSError)) else str(exc)))
                progress.line(f"{label}: FAILED: {failures[-1][1]}", err=True)
            finally:
                progress.step()
    finally:
        progress.close()
    if len(jobs) > 1 or failures:
        print(f"{len(jobs)} inputs: {written} written, {skipped} skipped, {len(failures)} failed; "
              f"{voxels} voxels set; {time.perf_counter() - t_all:.1f} s")
        for label, msg in failures:
            print(f"  failed: {label}: {msg}", file=sys.stderr)
    return 1 if failures else 0


def _cmd_voxelize_dask(args):
    """``hivox voxelize`` with --workers/--scheduler: the same outputs, written
    by Dask workers (:func:`hivox.batch.voxelize_many`), plus a manifest in
    --out-dir."""
    from hivox import batch
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("give --workers N or --scheduler ADDRESS, not both")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.scene:
        raise UsageError("--workers/--scheduler voxelize mesh files; --scene runs without them")
    jobs = _jobs(args)
    failures = [(label, err) for label, src, _, err in jobs if src is None]
    todo = [(src, out) for _, src, out, _ in jobs if src is not None]
    rows = []
    if todo:
        rows = batch.voxelize_many(
            [src for src, _ in todo], args.out_dir or os.path.dirname(os.path.abspath(args.output)),
            outputs=[out for _, out in todo], format=args.format or "npz", workers=args.workers,
            scheduler=args.scheduler, skip_existing=args.skip_existing,
            resolution=_resolution(args.resolution), pitch=_pitch(args.pitch),
            bounds=None if args.bounds is None else [args.bounds[:3], args.bounds[3:]],
            method=args.method, device=args.device, progress=not args.no_progress,
            manifest="auto" if args.out_dir else None)
    failures += [(r["input"], r["error"]) for r in rows if r["status"] == "error"]
    print(batch.summary(rows) + (f"; {len(jobs) - len(todo)} inputs not found" if len(todo) < len(jobs) else ""))
    for label, msg in failures:
        print(f"  failed: {label}: {msg}", file=sys.stderr)
    return 1 if failures else 0


# ---------------------------------------------------------------------- info

def _add_info(sub):
    i = _sub(sub, "info", "describe saved grids (any format hivox reads)")
    i.add_argument("files", nargs="+", metavar="FILE")
    i.set_defaults(func=_cmd_info)


def _human(n):
    from hivox._inputs import human_bytes
    return human_bytes(n)


def _cmd_info(args):
    import hivox
    from hivox._inputs import levels_shapes, octree_shapes
    from hivox.io._words import count
    from hivox.io.formats import format_for
    status = 0
    for path in args.files:
        try:
            g = hivox.load(path)
        except (ValueError, OSError, MemoryError, ImportError) as exc:
            print(f"hivox: error: {exc}", file=sys.stderr)
            status = 1
            continue
        nx, ny, nz = g.shape
        n = count(g.words) if g.on_host else g.count()
        lo, hi = g.bounds
        print(f"{path} ({format_for(path).name})\n"
              f"  shape   {nx} x {ny} x {nz}\n"
              f"  origin  {g.origin.tolist()}\n"
              f"  pitch   {g.pitch.tolist()}\n"
              f"  bounds  {lo.tolist()} .. {hi.tolist()}\n"
              f"  voxels  {n} set of {nx * ny * nz} ({100.0 * n / (nx * ny * nz):.3g} %)\n"
              f"  memory  {_human(g.nbytes)} of words\n"
              f"  levels  {len(levels_shapes(g.shape))} xy-mip, "
              f"{len(octree_shapes(g.shape))} octree")
    return status


# ------------------------------------------------------------------- convert

def _add_convert(sub):
    c = _sub(sub, "convert", "convert a grid file to another format (by the extensions)")
    c.add_argument("input", metavar="IN")
    c.add_argument("output", metavar="OUT")
    c.add_argument("--origin", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                   help="set the placement's origin (for formats without one: .vox, .npy)")
    c.add_argument("--pitch", type=float, nargs="+", default=None, metavar="H",
                   help="set the voxel size (1 or 3 values)")
    c.set_defaults(func=_cmd_convert)


def _cmd_convert(args):
    import hivox
    from hivox.io.formats import format_for
    format_for(args.output)              # fail on the output's extension before reading
    g = hivox.load(args.input, origin=args.origin, pitch=_pitch(args.pitch))
    hivox.save(g, args.output)
    nx, ny, nz = g.shape
    print(f"{args.input} -> {args.output} ({nx}x{ny}x{nz})")
    return 0


# --------------------------------------------------------- render and slices

def _add_picture_options(p):
    p.add_argument("file", metavar="FILE", help="a grid file (any format hivox reads)")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--level", type=int, default=None,
                   help="draw level K of the grid's hierarchy instead of the grid")
    p.add_argument("--pyramid", default="octree", choices=["octree", "xy"],
                   help="which pyramid --level reads (default octree)")


def _add_render(sub):
    r = _sub(sub, "render", "a shaded picture of a grid's voxels (PNG)")
    _add_picture_options(r)
    r.add_argument("--azimuth", type=float, default=None, help="degrees around the up axis "
                   "(default: automatic three-quarter view)")
    r.add_argument("--elevation", type=float, default=None, help="degrees above the horizon "
                   "(default 25)")
    r.add_argument("--size", type=int, nargs="+", default=[512], metavar="PX",
                   help="image size: N, or WIDTH HEIGHT (default 512)")
    r.add_argument("--up", default="z", choices=["x", "y", "z"], help="world axis drawn up")
    r.add_argument("--method", default="auto", choices=["auto", "trace", "project"],
                   help="trace: rays through hivox.first_hit; project: face splatting; "
                        "auto: trace when available")
    r.add_argument("--color", type=float, nargs=3, default=None, metavar=("R", "G", "B"),
                   help="voxel colour, 0..1 each")
    r.add_argument("--ao", action="store_true",  # hivox/ao.py
                   help="darken by ambient occlusion (hemisphere rays through hivox.occluded)")
    r.add_argument("--ao-rays", type=int, default=16, help="AO rays per pixel (default 16)")
    r.add_argument("--ao-distance", type=float, default=None,
                   help="AO ray length, world units (default 8 voxels)")
    r.set_defaults(func=_cmd_render)


def _cmd_render(args):
    import hivox
    from hivox.io.png import write_png
    from hivox.rendering.preview import DEFAULT_COLOR
    if len(args.size) not in (1, 2):
        raise UsageError("--size takes 1 or 2 integers")
    g = hivox.load(args.file)
    t0 = time.perf_counter()
    if getattr(args, "ao", False):  # hivox/ao.py: the traced picture, darkened by AO
        from hivox.rendering.ao import render_grid_ao

        def draw(g, method, **kw):
            return render_grid_ao(g, rays=args.ao_rays, max_distance=args.ao_distance, **kw)
    else:
        from hivox.rendering.preview import render as draw
    img = draw(g, azimuth=args.azimuth, elevation=args.elevation,
               size=args.size[0] if len(args.size) == 1 else tuple(args.size), up=args.up,
               level=args.level, pyramid=args.pyramid, method=args.method,
               color=tuple(args.color) if args.color else DEFAULT_COLOR)
    write_png(args.output, img)
    print(f"{args.file} -> {args.output} ({img.shape[1]}x{img.shape[0]}, "
          f"{time.perf_counter() - t0:.2f} s)")
    return 0


def _add_slices(sub):
    s = _sub(sub, "slices", "a montage of evenly spaced slices of a grid (PNG)")
    _add_picture_options(s)
    s.add_argument("--count", type=int, default=16, help="number of slices (default 16)")
    s.add_argument("--axis", default="z", choices=["x", "y", "z"], help="slice across this axis")
    s.add_argument("--columns", type=int, default=None, help="tiles per row (default: square)")
    s.add_argument("--width", type=int, default=1024, help="maximum montage width in pixels")
    s.add_argument("--all", action="store_true",
                   help="spread the slices over the whole grid, not just the occupied slices")
    s.set_defaults(func=_cmd_slices)


def _cmd_slices(args):
    import hivox
    from hivox.io.png import write_png
    from hivox.rendering.preview import slices
    g = hivox.load(args.file)
    img = slices(g, count=args.count, axis=args.axis, columns=args.columns,
                 max_width=args.width, level=args.level, pyramid=args.pyramid,
                 occupied=not args.all)
    write_png(args.output, img)
    print(f"{args.file} -> {args.output} ({img.shape[1]}x{img.shape[0]})")
    return 0


# ------------------------------------------------------------------- shadows

def _add_shadows(sub):
    s = _sub(sub, "shadows", "ray-traced soft shadows of a mesh through its voxel hierarchy (PNG)")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("input", nargs="?", metavar="INPUT", help="a mesh file (anything trimesh reads)")
    src.add_argument("--scene", choices=SCENE_NAMES, help="a built-in paper scene")
    s.add_argument("-o", "--output", required=True, help="PNG file to write")
    s.add_argument("--spp", type=int, default=16, help="shadow rays per pixel (default 16)")
    s.add_argument("-r", "--resolution", type=int, default=128, metavar="N",
                   help="voxel grid N^3 (default 128)")
    s.add_argument("-m", "--method", default="conservative", choices=METHOD_NAMES)
    s.add_argument("--bias", type=float, default=2.0,
                   help="shadow-ray start offset along the normal, in voxels (default 2)")
    s.add_argument("--size", type=int, nargs=2, default=[1024, 768], metavar=("W", "H"))
    s.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--traversal", default="hierarchical", choices=["hierarchical", "flat"])
    s.add_argument("--no-ground", action="store_true", help="no receiver quad under the object")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_shadows)


def _cmd_shadows(args):
    import hivox
    source = args.scene or args.input
    try:
        img, info = hivox.render_shadows(source, spp=args.spp, resolution=args.resolution,
                                         method=args.method, bias=args.bias, device=args.device,
                                         image_size=tuple(args.size), seed=args.seed,
                                         ground=not args.no_ground, traversal=args.traversal,
                                         output=args.output, return_info=True,
                                         progress=not args.no_progress)
    except RuntimeError as exc:          # no usable GPU
        print(f"hivox shadows: error: {exc}", file=sys.stderr)
        return 1
    sec = info["seconds"]
    rate = info["rays"] / sec["shadows"] / 1e6 if sec["shadows"] > 0 else float("inf")
    print(f"{source}: {img.shape[1]}x{img.shape[0]}, {args.spp} spp, {args.resolution}^3 "
          f"{args.method}: {info['rays']} shadow rays in {sec['shadows']:.2f} s "
          f"({rate:.1f} M rays/s, JIT compile included on a first run) -> {args.output}")
    return 0


# ---------------------------------------------------------------------- main

# -------------------------------------------------------------------- repair

def _add_view(sub):  # hivox/viewer/cli.py: the interactive WebGL2 viewer
    from hivox.viewer.cli import add_parser
    add_parser(sub)


def _add_repair(sub):  # hivox/repair.py
    r = _sub(sub, "repair", "rebuild a watertight, manifold mesh from a broken one, through voxels")
    r.add_argument("input", metavar="IN", help="mesh file (anything trimesh reads)")
    r.add_argument("output", metavar="OUT", help="mesh file to write (.obj, .ply, .stl, .glb, ...)")
    r.add_argument("-r", "--resolution", type=int, default=128, metavar="N",
                   help="voxels along the longest side (default 128)")
    r.add_argument("--fill", default="flood", choices=["flood", "parity", "vote", "winding"])
    r.add_argument("--close", type=int, default=0, metavar="K",
                   help="also close holes up to about 2K voxels wide (default 0)")
    r.add_argument("--offset", default="outer", choices=["outer", "mid"],
                   help="outer: contain the input; mid: surface through the voxel shell's middle")
    r.add_argument("--surface", default="faces", choices=["faces", "marching_cubes"])
    r.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    r.set_defaults(func=_cmd_repair)


def _cmd_repair(args):
    import os
    import hivox
    from hivox.io.atomic import atomic_open
    from hivox.io.mesh import require_trimesh
    trimesh = require_trimesh("hivox repair")
    ext = os.path.splitext(args.output)[1].lower().lstrip(".")
    if not ext:
        raise UsageError("OUT needs an extension naming the mesh format (.obj, .ply, .stl, ...)")
    t0 = time.perf_counter()
    v, f = hivox.repair(args.input, resolution=args.resolution, fill=args.fill, close=args.close,
                        offset=args.offset, surface=args.surface, device=args.device)
    mesh = trimesh.Trimesh(v, f, process=False)
    data = mesh.export(file_type=ext)
    with atomic_open(args.output, "wb") as fh:
        fh.write(data if isinstance(data, bytes) else data.encode("utf-8"))
    print(f"{args.input} -> {args.output}: {len(f)} triangles, watertight={mesh.is_watertight}, "
          f"volume {mesh.volume:.6g} ({time.perf_counter() - t0:.2f} s)")
    return 0


COMMANDS = [_add_voxelize, _add_info, _add_convert, _add_render, _add_slices, _add_shadows,
            _add_repair, _add_view]


def _parser():
    p = argparse.ArgumentParser(prog="hivox", description="Hierarchical binary voxelization.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return p


def main(argv=None):
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        parser.print_usage(sys.stderr)
        print(f"hivox {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hivox: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, OSError, MemoryError, ImportError) as exc:
        print(f"hivox {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
