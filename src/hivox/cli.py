"""The ``hivox`` command line.

One subparser per command, each built by an ``_add_<command>(sub)`` function
listed in :data:`COMMANDS` and run by its ``_cmd_<command>(args)`` handler,
which returns the exit code.  Heavy modules are imported inside handlers, so
``hivox --help`` stays instant.  To add a command: write both functions
(put an example in ``EXAMPLES``) and append the adder to ``COMMANDS``.

Exit codes: 0 success; 1 when an input or the command failed (one line on
stderr per failure); 2 for a usage error (the command's usage line, then the
error, before any input is read); 130 when interrupted (Ctrl-C), 143 when
terminated (SIGTERM).

Outputs
-------
- No command writes over one of its inputs: an output that is the same file
  as an input (``os.path.samefile`` for files that exist, the normalized real
  path for outputs still to be written) is a usage error, before anything
  runs.
- Every file is written atomically (:mod:`hivox.io.atomic`: a temporary
  ``.NAME.<8 random characters>.tmp`` beside it, renamed into place).  A process killed
  outright (``kill -9``, a crash) leaves its temporary behind; the next
  command that writes NAME removes it
  (:func:`hivox.io.atomic.remove_stale_temporaries`: only temporaries of NAME
  that no process holds open, or, where that cannot be told, that were last
  written :data:`hivox.io.atomic.STALE_SECONDS` ago or more).  An
  interrupted command (Ctrl-C, SIGTERM) removes its own on the way out.

Which way is up
---------------
The picture commands (``render``, ``render --ao``, ``slices``, ``shadows``)
take ``--up {x,y,z}``, the world axis drawn upward.  The default depends on
the source (:func:`default_up`): the built-in scenes are z-up, and so are
grid files (``.npz`` and every other format ``hivox render`` reads: a grid
keeps its world axes); mesh files are y-up (glTF by its specification; OBJ,
PLY, STL, OFF by the common convention), except 3MF (z-up by its
specification) and COLLADA, whose ``<up_axis>`` is read (Y_UP when absent).
CAD and 3D-printing STL files are often z-up: pass ``--up z``.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import os
import re
import signal
import sys
import threading
import time
import warnings
from collections.abc import Sequence

SCENE_NAMES = ("spheres", "knot", "tree")
MESH_EXTENSIONS = (".obj", ".off", ".ply", ".stl", ".glb", ".gltf", ".dae", ".3mf")
METHOD_NAMES = ("conservative", "paper", "single-axis")
FILL_NAMES = ("parity", "vote", "winding", "flood")
LATTICE_NAMES = ("hivox", "open3d", "trimesh")   # hivox._inputs.LATTICES (a test keeps them equal)
AXIS_NAMES = ("x", "y", "z")


EXAMPLES = {
    "voxelize": """examples:
  hivox voxelize --scene knot -r 128 -o knot.npz
  hivox voxelize chair.obj -r 64 -o chair.binvox
  hivox voxelize chair.obj -r 64 --fill flood -o chair_solid.npz
  hivox voxelize chair.obj --pitch 0.02 --lattice open3d -o chair.npz
  hivox voxelize 'models/**/*.obj' --out-dir voxels --format binvox -r 128 --skip-existing
  hivox voxelize models/ --out-dir voxels --format vox --pitch 0.01""",
    "info": "example:\n  hivox info knot.npz",
    "convert": "examples:\n  hivox convert knot.npz knot.binvox\n  hivox convert chair.binvox chair.obj",
    "render": """examples:
  hivox render knot.npz -o knot.png
  hivox render knot.npz -o knot_level3.png --level 3 --azimuth 30 --elevation 40 --size 800 600
  hivox render knot.npz -o knot_ao.png --ao --ao-rays 32
  hivox render chair.npz -o chair.png --up y       a grid voxelized from a y-up mesh""",
    "repair": """examples:
  hivox repair broken.obj fixed.obj -r 128
  hivox repair scan.ply closed.stl -r 256 --close 2 --offset mid --surface marching_cubes""",
    "slices": "example:\n  hivox slices knot.npz -o knot_slices.png --count 16",
    "shadows": """examples:
  hivox shadows --scene tree --spp 16 -o tree.png
  hivox shadows chair.obj -r 256 --spp 64 --device cuda --size 1920 1080 -o chair.png
  hivox shadows part.stl --up z -o part.png        a z-up STL (CAD, 3D printing)""",
    "warmup": """examples:
  hivox warmup                  compile the CPU kernels (once per install; cached on disk)
  hivox warmup --device all     the CPU, CUDA and OpenGL kernels that this machine can run""",
}


class UsageError(Exception):
    """A command line that cannot run as given (exit code 2)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that every cleanup runs as for
    Ctrl-C (exit code 143)."""


def _sub(sub, name, help_):
    p = sub.add_parser(name, help=help_, description=help_, epilog=EXAMPLES.get(name),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(_parser=p)
    return p


# ------------------------------------------------------------ shared checks

def _positive(flag, value, low=1, high=None):
    """``value`` (or each of a list) is a number >= low (and <= high)."""
    for v in (value if isinstance(value, (list, tuple)) else [value]):
        if v is None:
            continue
        if not (v >= low and (high is None or v <= high)):     # NaN fails too
            if high is not None:
                raise UsageError(f"`{flag}` must be from {low} to {high}, got {v!r}")
            word = "positive" if low == 1 else f"at least {low}"
            raise UsageError(f"`{flag}` must be {word}, got {v!r}")
    return value


def _format_of(path, flag, format=None):
    """The :class:`hivox.io.formats.Format` of an output (a usage error when
    its extension or ``format`` names none)."""
    from hivox.io.formats import format_for
    try:
        return format_for(path, format)
    except ValueError as exc:
        raise UsageError(f"`{flag}`: {exc}") from None


def refuse_overwriting_inputs(outputs, inputs, flag):
    """A usage error when an output is the same file as an input
    (:func:`hivox.io.atomic.input_overwritten`)."""
    from hivox.io.atomic import input_overwritten
    hit = input_overwritten(outputs, inputs)
    if hit is not None:
        out, src = hit
        raise UsageError(f"`{flag}` {out} is the input {src}: hivox never writes over its "
                         f"inputs; choose another output name or folder")


def remove_stale_temporaries(paths):
    """:func:`hivox.io.atomic.remove_stale_temporaries`, imported when called
    (``hivox --help`` imports nothing heavy)."""
    from hivox.io.atomic import remove_stale_temporaries as remove
    return remove(paths)


def _prepare_output(path):
    """Before writing ``path``: its folder exists, no stale temporary of it."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    remove_stale_temporaries([path])


# ------------------------------------------------------------ timings, warnings

def _duration(seconds):
    return f"{seconds * 1e3:.1f} ms" if seconds < 1.0 else f"{seconds:.2f} s"


class _Clock:
    """Wall time of a step, less the seconds Numba spent compiling hivox's
    kernels or loading them from the on-disk cache meanwhile (reported
    apart: the first call of a kernel in a process does one or the other)."""

    def __init__(self):
        from hivox import _jit
        self._jit = _jit
        self.compile = self.load = 0.0

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.c0, self.j0 = self._jit.compile_seconds(), self._jit.jit_seconds()
        return self

    def __exit__(self, *exc):
        compiled = self._jit.compile_seconds() - self.c0
        jit = max(compiled, self._jit.jit_seconds() - self.j0)
        if compiled > 0:
            self.compile += jit      # with the cache writes and loads on the way
        else:
            self.load += jit
        self.seconds = time.perf_counter() - self.t0 - jit
        return False

    def note(self):
        if self.compile >= 0.05:
            return f" (+ {self.compile + self.load:.1f} s compiling kernels)"
        if self.load >= 0.05:
            return f" (+ {self.load:.1f} s loading compiled kernels)"
        return ""


@contextlib.contextmanager
def _hivox_warnings(report):
    """Collect hivox's warnings (NotWatertightWarning, RepairWarning, ...)
    raised in the block and hand each message once to ``report``; other
    warnings go on as usual."""
    caught = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
    finally:
        messages = []
        for w in caught:
            if (getattr(w.category, "__module__", "") or "").startswith("hivox"):
                if str(w.message) not in messages:
                    messages.append(str(w.message))
            else:
                warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        for text in messages:
            report(text)


def _warn_line(command, text):
    print(f"hivox {command}: warning: {text}", file=sys.stderr, flush=True)


def _count(grid):
    """Set voxels (NumPy on host grids: no kernel to compile for a count)."""
    if grid.on_host:
        from hivox.io._words import count
        return count(grid.words)
    return grid.count()


# ----------------------------------------------------------------- up axis

def _dae_up(path):
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16).decode("utf-8", "replace")
    except OSError:
        return "y"
    m = re.search(r"<up_axis>\s*([XYZ])_UP\s*</up_axis>", head)
    return m.group(1).lower() if m else "y"


def default_up(source):
    """The world axis a picture of ``source`` draws upward by default:
    ``"z"`` for a built-in scene name or a grid file, else the mesh file's
    convention (see the module docstring)."""
    if source is None or source in SCENE_NAMES:
        return "z"
    ext = os.path.splitext(os.fspath(source))[1].lower()
    if ext not in MESH_EXTENSIONS:
        return "z"                  # a grid file keeps its world axes
    if ext == ".3mf":
        return "z"
    if ext == ".dae":
        return _dae_up(source)
    return "y"


def _add_up(p, default_text):
    p.add_argument("--up", default=None, choices=AXIS_NAMES,
                   help=f"world axis drawn upward (default: {default_text})")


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
    v.add_argument("--fill", default=None, choices=FILL_NAMES,
                   help="also set the voxels inside the mesh (a solid; see hivox.apps.fill): "
                        "parity (closed meshes), vote (small cracks), winding (broken meshes, "
                        "slow), flood (what the surface encloses)")
    v.add_argument("--lattice", default=None, choices=LATTICE_NAMES,
                   help="the voxel lattice of another tool, with --pitch: open3d (Open3D's "
                        "VoxelGrid.create_from_triangle_mesh, voxel_size = pitch) or trimesh "
                        "(voxel centres on multiples of the pitch); default hivox (the grid "
                        "starts at the mesh's bounds)")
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
    if len(values) not in (1, 3):
        raise UsageError(f"`--resolution` takes 1 or 3 integers, got {len(values)}")
    _positive("--resolution", values)
    return values[0] if len(values) == 1 else tuple(values)


def _pitch(values):
    if values is None:
        return None
    if len(values) not in (1, 3):
        raise UsageError(f"`--pitch` takes 1 or 3 numbers, got {len(values)}")
    for h in values:
        if not (h > 0 and h != float("inf")):
            raise UsageError(f"`--pitch` must be positive and finite, got {h!r}")
    return values[0] if len(values) == 1 else tuple(values)


def _bounds(values):
    if values is None:
        return None
    import numpy as np
    b = np.asarray(values, np.float64).reshape(2, 3)
    if not np.all(np.isfinite(b)) or np.any(b[1] < b[0]):
        raise UsageError(f"`--bounds` must be XMIN YMIN ZMIN XMAX YMAX ZMAX, finite, each max >= "
                         f"its min, got {values}")
    return b


def _device(flag, device, feature=None, what=None):
    """The backend of ``device``, resolved once before any input is read: an
    unknown name or a feature the device lacks is a usage error; a missing
    driver or library an error (exit 1)."""
    from hivox import _devices
    try:
        _devices.parse(device)
    except (TypeError, ValueError):
        raise UsageError(f"`{flag}` must be cpu, cuda, cuda:N or gl, got {device!r}") from None
    backend = _devices.backend(device)
    if feature is not None and feature not in backend.features:
        raise UsageError(f"`{flag}` {device} has no {what}; use cpu or cuda")
    return backend


def _voxelize_options(args):
    """The keyword arguments of :func:`hivox.voxelize` for every input,
    checked once, before any mesh is read: a bad value is reported once,
    not once per input."""
    import numpy as np
    res, pitch, bounds = _resolution(args.resolution), _pitch(args.pitch), _bounds(args.bounds)
    if res is not None and pitch is not None:
        raise UsageError("give `--resolution` or `--pitch`, not both")
    lattice = None if args.lattice in (None, "hivox") else args.lattice
    if lattice is not None and pitch is None:
        raise UsageError(f"`--lattice {lattice}` needs `--pitch` (the voxel size"
                         + (", Open3D's voxel_size)" if lattice == "open3d" else ")"))
    _device("--device", args.device, "apps" if args.fill else None, "solid fill (--fill)")
    if pitch is None or bounds is not None:
        # the grid's shape is known without the mesh: check its memory now
        from hivox import place
        try:
            place(np.zeros((0, 3)), resolution=res, pitch=pitch, lattice=lattice,
                  bounds=bounds if bounds is not None else [[0, 0, 0], [1, 1, 1]])
        except (TypeError, ValueError) as exc:
            raise UsageError(str(exc)) from None
    return dict(resolution=res, pitch=pitch, bounds=bounds, method=args.method,
                device=args.device, fill=args.fill, lattice=lattice)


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
        _format_of(args.output, "--output", args.format)
        label, src, _, err = entries[0]
        return [(label, src, args.output, err)]
    if not args.out_dir:
        raise UsageError("give -o OUT for one input or --out-dir DIR for many")
    ext = _format_of("x", "--format", args.format or "npz").extensions[0]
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


def _mesh_inputs(jobs):
    return [src for _, src, _, _ in jobs if isinstance(src, str)]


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


def _load_triangles(src):
    """(vertices, faces) of a job's source: a built-in scene or a mesh file
    (a file without a single triangle, empty or unreadable, is an error)."""
    import hivox
    if isinstance(src, tuple):
        return hivox.scenes.load(src[1])
    from hivox.io.mesh import load_mesh
    return load_mesh(src)          # load_mesh_file refuses a file without triangles


def _cmd_voxelize(args):
    import hivox
    if args.workers is not None or args.scheduler is not None:
        return _cmd_voxelize_dask(args)
    options = _voxelize_options(args)
    jobs = _jobs(args)
    refuse_overwriting_inputs([out for _, _, out, _ in jobs], _mesh_inputs(jobs),
                              "--output" if args.output else "--out-dir")
    remove_stale_temporaries([out for _, src, out, _ in jobs if src is not None])
    progress = _Progress(len(jobs), not args.no_progress)
    single = len(jobs) == 1
    failures, written, skipped, voxels = 0, 0, 0, 0
    seen = {}
    t_all = time.perf_counter()
    totals = dict(load=0.0, voxelize=0.0, write=0.0, compile=0.0)
    kind = args.method + (f", {args.fill} fill" if args.fill else "")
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
                steps = dict(load=_Clock(), voxelize=_Clock(), write=_Clock())
                with steps["load"]:
                    vertices, faces = _load_triangles(src)
                with steps["voxelize"], _hivox_warnings(
                        lambda text, label=label: progress.line(f"{label}: warning: {text}",
                                                                err=True)):
                    grid = hivox.voxelize(vertices, faces, **options)
                with steps["write"]:
                    _prepare_output(out)
                    hivox.save(grid, out)
                n = _count(grid)
                voxels += n
                written += 1
                for name, clock in steps.items():
                    totals[name] += clock.seconds
                    totals["compile"] += clock.compile + clock.load
                nx, ny, nz = grid.shape
                work = steps["voxelize"]
                progress.line(f"{label}: {nx}x{ny}x{nz} {kind} grid, {n} voxels set; load "
                              f"{_duration(steps['load'].seconds)}, voxelize "
                              f"{_duration(work.seconds)}{work.note()}, write "
                              f"{_duration(steps['write'].seconds)} -> {out}")
            except KeyboardInterrupt:
                remove_stale_temporaries([out])
                raise
            except Exception as exc:  # noqa: BLE001 - report the input, go on with the batch
                failures += 1
                msg = str(exc) if isinstance(exc, (ValueError, OSError)) else \
                    f"{type(exc).__name__}: {exc}"
                about = "" if str(label) in msg else f"{label}: "   # named once
                if single:
                    print(f"hivox voxelize: error: {about}{msg}", file=sys.stderr, flush=True)
                else:
                    progress.line(f"{label}: FAILED: {msg}", err=True)
            finally:
                progress.step()
    finally:
        progress.close()
    if not single:
        compiled = totals["compile"]
        print(f"{len(jobs)} inputs: {written} written, {skipped} skipped, {failures} failed; "
              f"{voxels} voxels set; {time.perf_counter() - t_all:.1f} s (load "
              f"{totals['load']:.1f} s, voxelize {totals['voxelize']:.1f} s, write "
              f"{totals['write']:.1f} s"
              + (f", compiling or loading kernels {compiled:.1f} s)" if compiled >= 0.05 else ")"))
    return 1 if failures else 0


def _cmd_voxelize_dask(args):
    """``hivox voxelize`` with --workers/--scheduler: the same outputs, written
    by Dask workers (:func:`hivox.batch.voxelize_many`), plus a manifest in
    --out-dir."""
    from hivox import batch
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("give --workers N or --scheduler ADDRESS, not both")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"`--workers` must be at least 1, got {args.workers}")
    if args.scene:
        raise UsageError("--workers/--scheduler voxelize mesh files; --scene runs without them")
    options = _voxelize_options(args)
    jobs = _jobs(args)
    refuse_overwriting_inputs([out for _, _, out, _ in jobs], _mesh_inputs(jobs),
                              "--output" if args.output else "--out-dir")
    failures = [(label, err) for label, src, _, err in jobs if src is None]
    todo = [(src, out) for _, src, out, _ in jobs if src is not None]
    remove_stale_temporaries([out for _, out in todo])
    rows = []
    if todo:
        rows = batch.voxelize_many(
            [src for src, _ in todo], args.out_dir or os.path.dirname(os.path.abspath(args.output)),
            outputs=[out for _, out in todo], format=args.format or "npz", workers=args.workers,
            scheduler=args.scheduler, skip_existing=args.skip_existing,
            resolution=options["resolution"], pitch=options["pitch"], bounds=options["bounds"],
            method=args.method, device=args.device, fill=args.fill, lattice=options["lattice"],
            progress=not args.no_progress, manifest="auto" if args.out_dir else None)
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
            print(f"hivox info: error: {exc}", file=sys.stderr)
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
    _format_of(args.output, "OUT")          # the output's extension, before reading
    pitch = _pitch(args.pitch)
    refuse_overwriting_inputs([args.output], [args.input], "OUT")
    g = hivox.load(args.input, origin=args.origin, pitch=pitch)
    _prepare_output(args.output)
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


def _png_output(args):
    if os.path.splitext(args.output)[1].lower() != ".png":
        raise UsageError(f"`--output` must name a .png file, got {args.output}")
    refuse_overwriting_inputs([args.output], [args.file], "--output")


def _add_render(sub):
    r = _sub(sub, "render", "a shaded picture of a grid's voxels (PNG)")
    _add_picture_options(r)
    r.add_argument("--azimuth", type=float, default=None, help="degrees around the up axis "
                   "(default: automatic three-quarter view)")
    r.add_argument("--elevation", type=float, default=None, help="degrees above the horizon "
                   "(default 25)")
    r.add_argument("--size", type=int, nargs="+", default=[512], metavar="PX",
                   help="image size: N, or WIDTH HEIGHT (default 512)")
    _add_up(r, "z: a grid keeps its world axes; pass y for a grid of a y-up mesh")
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
        raise UsageError(f"`--size` takes 1 or 2 integers, got {len(args.size)}")
    _positive("--size", args.size, 1, 16384)
    _positive("--ao-rays", args.ao_rays, 1, 4096)
    if args.ao_distance is not None and not args.ao_distance > 0:
        raise UsageError(f"`--ao-distance` must be positive, got {args.ao_distance!r}")
    if args.level is not None:
        _positive("--level", args.level, 0)
    _png_output(args)
    up = args.up or default_up(args.file)
    with _Clock() as load:
        g = hivox.load(args.file)
    size = args.size[0] if len(args.size) == 1 else tuple(args.size)
    color = tuple(args.color) if args.color else DEFAULT_COLOR
    with _Clock() as draw:
        if args.ao:    # the traced picture, darkened by ambient occlusion
            from hivox.rendering.ao import render_grid_ao
            img = render_grid_ao(g, rays=args.ao_rays, max_distance=args.ao_distance,
                                 azimuth=args.azimuth, elevation=args.elevation, size=size, up=up,
                                 level=args.level, pyramid=args.pyramid, color=color)
        else:
            img = hivox.render(g, azimuth=args.azimuth, elevation=args.elevation, size=size,
                               up=up, level=args.level, pyramid=args.pyramid, method=args.method,
                               color=color)
    _prepare_output(args.output)
    write_png(args.output, img)
    print(f"{args.file} -> {args.output} ({img.shape[1]}x{img.shape[0]}, {up} up; load "
          f"{_duration(load.seconds)}, render {_duration(draw.seconds)}{draw.note()})")
    return 0


def _add_slices(sub):
    s = _sub(sub, "slices", "a montage of evenly spaced slices of a grid (PNG)")
    _add_picture_options(s)
    s.add_argument("--count", type=int, default=16, help="number of slices (default 16)")
    s.add_argument("--axis", default="z", choices=AXIS_NAMES, help="slice across this axis")
    _add_up(s, "z, as grid files; slices across another axis show the up axis upward")
    s.add_argument("--columns", type=int, default=None, help="tiles per row (default: square)")
    s.add_argument("--width", type=int, default=1024, help="maximum montage width in pixels")
    s.add_argument("--all", action="store_true",
                   help="spread the slices over the whole grid, not just the occupied slices")
    s.set_defaults(func=_cmd_slices)


def _cmd_slices(args):
    import hivox
    from hivox.io.png import write_png
    _positive("--count", args.count)
    _positive("--columns", args.columns)
    _positive("--width", args.width)
    if args.level is not None:
        _positive("--level", args.level, 0)
    _png_output(args)
    up = args.up or default_up(args.file)
    g = hivox.load(args.file)
    img = hivox.slices(g, count=args.count, axis=args.axis, up=up, columns=args.columns,
                       max_width=args.width, level=args.level, pyramid=args.pyramid,
                       occupied=not args.all)
    _prepare_output(args.output)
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
    _add_up(s, "z for the scenes, y for mesh files (z for .3mf; a .dae file's own up_axis)")
    s.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--traversal", default="hierarchical", choices=["hierarchical", "flat"])
    s.add_argument("--no-ground", action="store_true", help="no receiver quad under the object")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_shadows)


def _cmd_shadows(args):
    import hivox
    _positive("--spp", args.spp, 1, 4096)
    _positive("--resolution", args.resolution)
    _positive("--size", args.size)
    if not (args.bias >= 0 and args.bias != float("inf")):
        raise UsageError(f"`--bias` must be a finite number of voxels >= 0, got {args.bias!r}")
    if os.path.splitext(args.output)[1].lower() != ".png":
        raise UsageError(f"`--output` must name a .png file, got {args.output}")
    refuse_overwriting_inputs([args.output], [args.input], "--output")
    _device("--device", args.device, "render", "soft-shadow renderer")
    source = args.scene or args.input
    up = args.up or default_up(source)
    if args.input is not None:
        with _Clock() as load:
            mesh = _load_triangles(args.input)
    else:
        load, mesh = None, source
    _prepare_output(args.output)
    with _Clock() as clock:
        img, info = hivox.render_shadows(mesh, spp=args.spp, resolution=args.resolution,
                                         method=args.method, bias=args.bias, device=args.device,
                                         image_size=tuple(args.size), seed=args.seed,
                                         ground=not args.no_ground, traversal=args.traversal,
                                         up=up, output=args.output, return_info=True,
                                         progress=not args.no_progress)
    sec = info["seconds"]
    rate = info["rays"] / sec["shadows"] / 1e6 if sec["shadows"] > 0 else float("inf")
    steps = (f"load {_duration(load.seconds)}, " if load is not None else "") + \
        f"voxelize {_duration(sec.get('voxelize', 0.0))}"
    print(f"{source}: {img.shape[1]}x{img.shape[0]}, {args.spp} spp, {args.resolution}^3 "
          f"{args.method}, {up} up: {info['rays']} shadow rays in {sec['shadows']:.2f} s "
          f"({rate:.1f} M rays/s); {steps}; {clock.seconds:.2f} s in all{clock.note()} "
          f"-> {args.output}")
    return 0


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
    import hivox
    from hivox.io.atomic import atomic_open
    from hivox.io.mesh import require_trimesh
    trimesh = require_trimesh("hivox repair")
    ext = os.path.splitext(args.output)[1].lower().lstrip(".")
    if not ext:
        raise UsageError("OUT needs an extension naming the mesh format (.obj, .ply, .stl, ...)")
    _positive("--resolution", args.resolution)
    _positive("--close", args.close, 0)
    if args.close and args.fill != "flood":
        raise UsageError("`--close` works with --fill flood only")
    refuse_overwriting_inputs([args.output], [args.input], "OUT")
    _device("--device", args.device, "apps", "solid fill")
    with _Clock() as load:
        v, f = _load_triangles(args.input)
    with _Clock() as work, _hivox_warnings(lambda text: _warn_line("repair", text)):
        v, f = hivox.repair(v, f, resolution=args.resolution, fill=args.fill, close=args.close,
                            offset=args.offset, surface=args.surface, device=args.device)
    mesh = trimesh.Trimesh(v, f, process=False)
    data = mesh.export(file_type=ext)
    _prepare_output(args.output)
    with atomic_open(args.output, "wb") as fh:
        fh.write(data if isinstance(data, bytes) else data.encode("utf-8"))
    print(f"{args.input} -> {args.output}: {len(f)} triangles, watertight={mesh.is_watertight}, "
          f"volume {mesh.volume:.6g} (load {_duration(load.seconds)}, repair "
          f"{_duration(work.seconds)}{work.note()})")
    return 0


# -------------------------------------------------------------------- warmup

def _add_warmup(sub):
    w = _sub(sub, "warmup", "compile every kernel family ahead of its first use (for images "
                            "and CI); prints what it compiled and how long each family took")
    w.add_argument("--device", default="cpu", choices=["cpu", "cuda", "gl", "all"],
                   help="whose kernels: cpu (default), cuda, gl, or all that this machine has")
    w.add_argument("--family", action="append", default=None, metavar="NAME",
                   help="only this kernel family (repeatable; the names are those a plain "
                        "`hivox warmup` prints)")
    w.set_defaults(func=_cmd_warmup)


def _cmd_warmup(args):
    from hivox import _jit, warmup
    from hivox._config import override
    devices = list(warmup.DEVICES) if args.device == "all" else [args.device]
    for name in args.family or ():
        if name not in warmup.FAMILIES:
            raise UsageError(f"`--family` must be one of {', '.join(map(repr, warmup.FAMILIES))}, "
                             f"got {name!r}")
    where = f"cached in {_jit.cache_dir()}" if _jit.CACHE else "not cached: HIVOX_JIT_CACHE=0"
    print(f"hivox warmup: CPU kernels {where}")
    t_all = time.perf_counter()
    for device in devices:
        def report(name, seconds, compiled_s, compiled, device=device):
            what = f"{device:4s} {name:10s} {warmup.FAMILIES[name][0]:28s}"
            if seconds is None:
                print(f"{what} skipped ({compiled})")
            elif compiled:     # (Numba's CPU functions; GPU code is in the wall time)
                print(f"{what} {seconds:6.2f} s ({compiled} CPU functions compiled in "
                      f"{compiled_s:.2f} s)", flush=True)
            else:
                print(f"{what} {seconds:6.2f} s (CPU functions loaded from the cache)",
                      flush=True)

        try:
            _device("--device", device)
            with override(compile_notice=False):
                warmup.warmup(device, families=args.family, report=report)
        except (ImportError, RuntimeError, OSError, ValueError) as exc:
            if args.device != "all":
                raise
            print(f"{device:4s} skipped: {exc}", flush=True)
    print(f"hivox warmup: done in {time.perf_counter() - t_all:.1f} s")
    return 0


COMMANDS = [_add_voxelize, _add_info, _add_convert, _add_render, _add_slices, _add_shadows,
            _add_repair, _add_view, _add_warmup]


def _parser():
    from hivox._version import __version__
    p = argparse.ArgumentParser(prog="hivox", description="Hierarchical binary voxelization.")
    p.add_argument("--version", action="version", version=f"hivox {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return p


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main else None
    try:
        return args.func(args)
    except UsageError as exc:
        getattr(args, "_parser", parser).print_usage(sys.stderr)
        print(f"hivox {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        print(f"hivox {args.command}: {'terminated' if terminated else 'interrupted'}",
              file=sys.stderr)
        return 143 if terminated else 130
    except (ValueError, TypeError, OSError, MemoryError, ImportError, RuntimeError) as exc:
        print(f"hivox {args.command}: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
