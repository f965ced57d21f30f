"""Datasets: voxelize many mesh files, one output per input, on Dask distributed.

:func:`voxelize_many` runs one task per mesh (or per ``chunk`` of small
meshes).  The task, :func:`voxelize_jobs`, is a plain module-level function of
picklable :class:`Job` records, so any Dask cluster can run it: a
``LocalCluster`` (``workers=N``), an existing scheduler (``scheduler=ADDRESS``)
or a ``Client`` you made.  Without any of the three the batch runs in this
process, one mesh after the other, with the same outputs and manifest.

Guarantees
----------
- Each output is written by the worker, atomically (a temporary file in the
  output folder renamed into place, :mod:`hivox.io.atomic`): a killed worker
  or an interrupted batch never leaves a truncated file where an output
  belongs.  Temporary files of dead workers are removed when the batch ends.
- A failing input (unreadable file, NaN vertices, face indices out of range,
  out of memory...) is caught inside its task and recorded in the manifest;
  it never stops the batch.  A task lost with its worker is rescheduled by
  Dask on another worker (``distributed.scheduler.allowed-failures`` times);
  past that its inputs are recorded as failed too.
- ``skip_existing=True`` resumes an interrupted batch: inputs whose output
  exists are not voxelized again (their manifest row is carried over from the
  previous manifest when there is one), the others are, so the output folder
  ends exactly as after an uninterrupted run.  Outputs are deterministic (the
  same input and options always give the same bytes).

Output names mirror the inputs' paths below their common folder:
``meshes/a/chair.obj`` -> ``OUT/a/chair.npz`` for inputs under ``meshes/``
(ShapeNet-style trees whose files share a name stay apart); two inputs that
would write the same output are an error before anything runs.

The manifest (``manifest.parquet`` when pyarrow is installed, else
``manifest.csv``, in ``out_dir``) has one row per input, in input order:
``input, output, status ("ok" | "skipped" | "error"), error, triangles,
voxels, seconds, worker, gpu``.

GPU workers
-----------
One Dask worker per GPU, each pinned to its card: ``CUDA_VISIBLE_DEVICES``
set to that card in the worker's environment (so ``device="cuda"`` inside it
is its own card) and the Dask resource ``GPU=1``; a ``device="cuda"`` batch
asks every task for ``GPU=1``, so the scheduler runs at most one task per
card at a time and never puts one on a worker without a card.  On one host,
:func:`local_gpu_cluster` starts such workers.  By hand, or across hosts::

    dask scheduler --host 0.0.0.0 --port 8786
    CUDA_VISIBLE_DEVICES=0 dask worker tcp://HOST:8786 --nworkers 1 --nthreads 1 \\
        --resources GPU=1 --name gpu-0
    CUDA_VISIBLE_DEVICES=1 dask worker tcp://HOST:8786 --nworkers 1 --nthreads 1 \\
        --resources GPU=1 --name gpu-1
    # then: hivox voxelize meshes/*.obj --out-dir out --device cuda --scheduler tcp://HOST:8786
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import sys
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any, Literal

from ..io.atomic import input_overwritten, remove_stale_temporaries
from .._typing import ArrayLike, Device, Fill, LatticeLike, Method, PathLike, Resolution

if TYPE_CHECKING:
    from distributed import LocalCluster, SpecCluster

    from ..grid import BitGrid

MANIFEST_COLUMNS = ("input", "output", "status", "error", "triangles", "voxels", "seconds",
                    "worker", "gpu")


# ------------------------------------------------------------------ optional deps

def require_distributed(what: str = "running a batch on Dask") -> ModuleType:
    from .._optional import require
    return require("distributed", what)


def _tqdm():
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm


def _have_pyarrow():
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------------ the task

@dataclasses.dataclass(frozen=True)
class Job:
    """One input of a batch: what to read, where to write, how to voxelize.

    Plain data (strings, numbers, tuples), so it pickles to any worker.
    ``options`` are keyword arguments of :func:`hivox.voxelize` as sorted
    ``(name, value)`` pairs.
    """

    input: str
    output: str
    format: str
    options: tuple[tuple[str, Any], ...] = ()
    skip_existing: bool = False


def _worker_name():
    try:
        from distributed import get_worker
        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def save_grid(grid: BitGrid, path: PathLike, format: str) -> str | None:
    """Write ``grid`` to ``path`` atomically: through ``hivox.save`` (which
    picks the format from the extension) when this hivox has it, else the
    built-in ``.npz`` writer."""
    try:
        from ..io.formats import save
    except ImportError:
        if format != "npz":
            raise ValueError(f"format {format!r} needs hivox.save, which this hivox lacks; "
                             "use 'npz'") from None
        from ..io.npz import save_npz
        save_npz(grid, path)
        return None
    return save(grid, path)


def voxelize_file(job: Job) -> dict[str, Any]:
    """Voxelize one :class:`Job` and write its output; never raises for a bad
    input: the returned manifest row says what happened.

    Pure: the output depends only on the input file and ``job``.
    """
    from ..io.mesh import load_mesh_file
    from ..voxelize import voxelize

    t0 = time.perf_counter()
    row: dict[str, Any] = dict(input=job.input, output=job.output, status="ok", error="", triangles=None,
               voxels=None, seconds=None, worker=_worker_name(),
               gpu=os.environ.get("CUDA_VISIBLE_DEVICES", ""))
    if job.skip_existing and os.path.exists(job.output):
        row.update(status="skipped", seconds=0.0)
        return row
    try:
        vertices, faces = load_mesh_file(job.input)
        row["triangles"] = int(len(faces))      # never 0: load_mesh_file refuses that
        grid = voxelize(vertices, faces, **dict(job.options))
        row["voxels"] = int(grid.count())
        folder = os.path.dirname(job.output)
        if folder:
            os.makedirs(folder, exist_ok=True)
        save_grid(grid, job.output, job.format)
    except Exception as exc:  # noqa: BLE001 - one bad input never stops the batch
        row.update(status="error", error=_error_text(exc), voxels=None)
    row["seconds"] = time.perf_counter() - t0
    return row


def voxelize_jobs(jobs: Iterable[Job]) -> list[dict[str, Any]]:
    """The Dask task: :func:`voxelize_file` on each job of a chunk, in order."""
    limit_threads()
    return [voxelize_file(job) for job in jobs]


def limit_threads() -> None:
    """Use ``HIVOX_NUM_THREADS`` Numba threads in this thread (the share of the
    cores :func:`local_cpu_cluster` gives each worker).  An environment
    variable read when the task runs: a worker's environment is completed
    after Numba is imported, so NUMBA_NUM_THREADS itself cannot be used."""
    n = os.environ.get("HIVOX_NUM_THREADS")
    if n:
        import numba
        # numba.config's settings are made from the environment at import: no stubs know them
        cap = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
        numba.set_num_threads(max(1, min(int(n), cap)))


def _error_text(exc):
    text = f"{type(exc).__name__}: {exc}"
    return " ".join(text.split())   # one line, for the manifest and the terminal


# ----------------------------------------------------------------------- planning

def output_paths(inputs: Sequence[PathLike], out_dir: PathLike, format: str) -> list[str]:
    """Output path of each input: its path below the inputs' common folder,
    with the extension of ``format`` (a name such as "npz" or an extension
    such as ".npz"), under ``out_dir``."""
    absolute = [os.path.abspath(os.fspath(p)) for p in inputs]
    parents = [os.path.dirname(p) for p in absolute]
    root = os.path.commonpath(parents) if parents else ""
    ext = format if format.startswith(".") else "." + format
    outs = []
    for p in absolute:
        rel = os.path.relpath(os.path.splitext(p)[0], root)
        outs.append(os.path.join(os.fspath(out_dir), rel + ext))
    _check_distinct(inputs, outs)
    return outs


def _check_distinct(inputs, outs):
    seen = {}
    for src, out in zip(inputs, outs):
        key = os.path.normcase(out)
        if key in seen:
            raise ValueError(f"`inputs` {seen[key]!r} and {os.fspath(src)!r} would both write {out}; "
                             "rename one or voxelize them in separate batches")
        seen[key] = os.fspath(src)


def _as_inputs(inputs):
    if isinstance(inputs, (str, os.PathLike)):
        raise TypeError("`inputs` must be a list of mesh file paths, got a single path; "
                        "wrap it in a list (or expand a glob with glob.glob)")
    try:
        items = list(inputs)
    except TypeError:
        raise TypeError(f"`inputs` must be a list of mesh file paths, got {type(inputs).__name__}") from None
    for p in items:
        if not isinstance(p, (str, os.PathLike)):
            raise TypeError(f"`inputs` must hold file paths, got {p!r}")
    if not items:
        raise ValueError("`inputs` is empty: nothing to voxelize")
    return [os.fspath(p) for p in items]


def _as_format(format):
    """(name, extension) of an output format, checked against hivox.save's
    registry when this hivox has one."""
    if not isinstance(format, str) or not format.strip(".").strip():
        raise ValueError(f"`format` must be a file extension such as 'npz', got {format!r}")
    fmt = format.strip().lstrip(".").lower()
    try:
        from ..io.formats import format_for
    except ImportError:
        if fmt != "npz":
            raise ValueError(f"`format` {format!r} needs hivox.save (not in this hivox); use 'npz'") from None
        return fmt, ".npz"
    return fmt, format_for("x", fmt).extensions[0]


def _voxelize_options(resolution, pitch, bounds, method, device, fill=None, lattice=None):
    """Check the options once, before any task runs, and return them as the
    sorted pairs a Job carries."""
    import numpy as np

    from .. import _devices
    from .._inputs import check_method, place
    check_method(method)
    device = _devices.normalize(device)
    probe = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    place(probe, resolution=resolution, pitch=pitch, bounds=bounds,
          lattice=lattice)                                  # raises naming the argument
    opts = dict(method=method, device=device)
    if fill is not None:
        from ..apps.fill import check_fill
        check_fill(fill)
        opts["fill"] = fill
    if lattice is not None:
        opts["lattice"] = lattice if isinstance(lattice, str) else tuple(float(v) for v in lattice)
    if resolution is not None:
        opts["resolution"] = resolution if np.ndim(resolution) == 0 else tuple(int(r) for r in resolution)
    if pitch is not None:
        opts["pitch"] = float(pitch) if np.ndim(pitch) == 0 else tuple(float(p) for p in pitch)
    if bounds is not None:
        opts["bounds"] = tuple(tuple(float(v) for v in row) for row in np.asarray(bounds, float))
    return tuple(sorted(opts.items()))


def task_resources(device: Device, resources: Mapping[str, float] | None = None
                   ) -> dict[str, float] | None:
    """Dask resources each task asks for: ``resources`` when given, else
    ``{"GPU": 1}`` for a CUDA device (one task per pinned card), else none."""
    if resources is not None:
        if not isinstance(resources, dict) or not all(
                isinstance(k, str) and isinstance(v, (int, float)) and v > 0 for k, v in resources.items()):
            raise ValueError(f"`resources` must map resource names to positive amounts, got {resources!r}")
        return dict(resources) or None
    from .. import _devices
    return {"GPU": 1} if _devices.is_cuda(device) else None


def _check_resources(client, resources):
    """A task asking for a resource no worker has would wait forever: fail
    now, naming what the workers offer."""
    if not resources:
        return
    workers = client.scheduler_info().get("workers", {})
    for name, amount in resources.items():
        if not any(w.get("resources", {}).get(name, 0) >= amount for w in workers.values()):
            offered = sorted({k for w in workers.values() for k in w.get("resources", {})})
            raise ValueError(
                f"tasks need resource {name}={amount} but no worker of the cluster offers it "
                f"(offered: {offered or 'none'}); start GPU workers with hivox.batch.local_gpu_cluster() "
                f"or `dask worker ADDRESS --resources GPU=1` (see hivox.batch)")


# ----------------------------------------------------------------------- manifest

def _manifest_path(manifest, out_dir):
    if manifest is None or manifest is False:
        return None
    if manifest == "auto":
        manifest = "manifest.parquet" if _have_pyarrow() else "manifest.csv"
    manifest = os.fspath(manifest)
    return manifest if os.path.isabs(manifest) else os.path.join(os.fspath(out_dir), manifest)


def write_manifest(rows: Iterable[Mapping[str, Any]], path: str) -> str:
    """Write the manifest rows (dicts) to ``path`` atomically: Parquet for a
    ``.parquet`` path (needs pyarrow), CSV otherwise."""
    from ..io.atomic import atomic_open
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    if path.endswith(".parquet"):
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ImportError("a Parquet manifest needs pyarrow: pip install pyarrow "
                              "(or name a .csv manifest)") from None
        table = pa.table({c: [r.get(c) for r in rows] for c in MANIFEST_COLUMNS})
        with atomic_open(path, "wb") as fh:
            pq.write_table(table, fh)
        return path
    with atomic_open(path, "w") as fh:
        w = csv.DictWriter(fh, fieldnames=MANIFEST_COLUMNS, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in MANIFEST_COLUMNS})
    return path


def read_manifest(path: PathLike) -> list[dict[str, Any]]:
    """Manifest rows (dicts, numbers parsed) from a CSV or Parquet manifest."""
    path = os.fspath(path)
    if path.endswith(".parquet"):
        import pyarrow.parquet as pq
        return pq.read_table(path).to_pylist()
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for c, kind in (("triangles", int), ("voxels", int), ("seconds", float)):
            v = r.get(c, "")
            r[c] = kind(v) if v not in ("", None) else None
    return rows


def _previous_rows(path):
    if path is None or not os.path.exists(path):
        return {}
    try:
        return {r["output"]: r for r in read_manifest(path)}
    except Exception:  # noqa: BLE001 - a damaged old manifest only loses carried-over stats
        return {}


def _remove_stale_temporaries(outputs):
    """Temporary files that atomic_open left behind in a killed process (never
    one a live writer holds open: a concurrent batch on the same folder)."""
    return len(remove_stale_temporaries(outputs))


# --------------------------------------------------------------------- the batch

def voxelize_many(inputs: Iterable[PathLike], out_dir: PathLike, *, format: str = "npz",
                  client: Any = None, workers: int | None = None, scheduler: str | None = None,
                  skip_existing: bool = False, resolution: Resolution | None = None,
                  pitch: ArrayLike | None = None, bounds: ArrayLike | None = None,
                  method: Method = "conservative", device: Device = "cpu", chunk: int = 1,
                  manifest: PathLike | Literal[False] | None = "auto", progress: bool = True,
                  resources: Mapping[str, float] | None = None,
                  outputs: Iterable[PathLike] | None = None, fill: Fill | None = None,
                  lattice: LatticeLike | None = None) -> list[dict[str, Any]]:
    """Voxelize every mesh file of ``inputs`` into its own grid file in ``out_dir``.

    Parameters
    ----------
    inputs : list of paths
        Mesh files (anything trimesh reads).
    out_dir : path
        Outputs mirror the inputs' paths below their common folder (see the
        module docstring), with the extension of ``format``.
    format : str
        Output extension, written through ``hivox.save`` (``"npz"`` always
        works).
    client : dask.distributed.Client, optional
        Run on this cluster.
    workers : int, optional
        Start a local cluster of this many worker processes (one thread
        each; the voxelizer itself is multithreaded): with a CUDA
        ``device``, one worker per GPU (:func:`local_gpu_cluster`).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    skip_existing : bool
        Leave inputs whose output exists alone (resume an interrupted batch).
    resolution, pitch, bounds, method, device
        As in :func:`hivox.voxelize`, the same for every input.  With a CUDA
        device on a cluster each task asks for the resource ``GPU=1`` and
        runs on its worker's own card.
    chunk : int
        Inputs per task (group small meshes to amortize task overhead).
    manifest : "auto", path or None
        Where to write the manifest (relative paths are inside ``out_dir``);
        ``"auto"``: ``manifest.parquet`` with pyarrow, else ``manifest.csv``.
    progress : bool
        A progress bar over completed inputs (tqdm, when installed).
    resources : dict, optional
        Dask resources each task needs, overriding the ``GPU=1`` default of
        CUDA devices.
    outputs : list of paths, optional
        The output path of each input, instead of the mirrored names (the
        extension of each picks its format).
    fill, lattice
        As in :func:`hivox.voxelize` (``fill``: the solid, surface and
        interior), the same for every input.

    Returns
    -------
    list of dict
        The manifest rows, in input order.
    """
    paths = _as_inputs(inputs)
    fmt, ext = _as_format(format)
    options = _voxelize_options(resolution, pitch, bounds, method, device, fill, lattice)
    device = dict(options)["device"]
    if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
        raise ValueError(f"`chunk` must be a positive integer, got {chunk!r}")
    given = [n for n, v in (("client", client), ("workers", workers), ("scheduler", scheduler))
             if v is not None]
    if len(given) > 1:
        raise ValueError(f"give at most one of `client`, `workers` and `scheduler`, got {', '.join(given)}")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
        raise ValueError(f"`workers` must be a positive integer, got {workers!r}")
    if resources is not None and not given:
        raise ValueError("`resources` needs a Dask cluster (`client`, `workers` or `scheduler`)")
    res = task_resources(device, resources)
    given_outputs = outputs is not None
    if outputs is None:
        outputs = output_paths(paths, out_dir, ext)
    else:
        outputs = [os.fspath(o) for o in outputs]
        if len(outputs) != len(paths):
            raise ValueError(f"`outputs` must name one file per input: {len(outputs)} outputs for "
                             f"{len(paths)} inputs")
        _check_distinct(paths, outputs)
    hit = input_overwritten(outputs, paths)
    if hit is not None:
        raise ValueError(f"`{'outputs' if given_outputs else 'out_dir'}`: the output {hit[0]} is the "
                         f"input {hit[1]}; hivox never writes over its inputs")
    manifest_path = _manifest_path(manifest, out_dir)
    os.makedirs(os.fspath(out_dir), exist_ok=True)

    _remove_stale_temporaries(outputs)
    previous = _previous_rows(manifest_path) if skip_existing else {}
    rows: list[Any] = [None] * len(paths)     # every row is filled below
    jobs: list[tuple[int, Job]] = []
    for n, (src, out) in enumerate(zip(paths, outputs)):
        if skip_existing and os.path.exists(out):
            old = previous.get(out)
            if old is not None and old.get("status") in ("ok", "skipped") and old.get("input") == src:
                rows[n] = dict(old, status="skipped")
            else:
                rows[n] = dict(input=src, output=out, status="skipped", error="", triangles=None,
                               voxels=None, seconds=0.0, worker="", gpu="")
            continue
        jobs.append((n, Job(src, out, fmt, options, skip_existing)))

    bar = None
    tqdm = _tqdm() if progress else None
    if tqdm is not None:
        bar = tqdm(total=len(paths), initial=len(paths) - len(jobs), unit="mesh",
                   desc="voxelize", file=sys.stderr, dynamic_ncols=True)
    try:
        chunks = [jobs[i:i + chunk] for i in range(0, len(jobs), chunk)]
        if not chunks:
            pass
        elif client is None and workers is None and scheduler is None:
            for part in chunks:
                _record(rows, part, voxelize_jobs([job for _, job in part]), bar)
        else:
            with _client(client, workers, scheduler, device) as cl:
                _check_resources(cl, res)
                _run_on(cl, chunks, rows, bar, res)
    finally:
        if bar is not None:
            bar.close()
    _remove_stale_temporaries(outputs)
    if manifest_path is not None:
        write_manifest(rows, manifest_path)
    return rows


def _record(rows, part, results, bar):
    for (n, _), row in zip(part, results):
        rows[n] = row
    if bar is not None:
        bar.update(len(part))
        failed = sum(1 for r in rows if r is not None and r["status"] == "error")
        if failed:
            bar.set_postfix(failed=failed, refresh=False)


def _run_on(client, chunks, rows, bar, resources):
    from distributed import as_completed
    token = uuid.uuid4().hex[:8]
    futures = {}
    for c, part in enumerate(chunks):
        fut = client.submit(voxelize_jobs, [job for _, job in part], key=f"hivox-voxelize-{token}-{c}",
                            resources=resources, pure=False)
        futures[fut] = part
    for fut in as_completed(list(futures)):
        part = futures[fut]
        try:
            results = fut.result()
        except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the task died with its workers
            results = [dict(input=job.input, output=job.output, status="error",
                            error=_error_text(exc), triangles=None, voxels=None, seconds=None,
                            worker="", gpu="") for _, job in part]
        _record(rows, part, results, bar)


@contextlib.contextmanager
def _client(client, workers, scheduler, device):
    """The client to run on; a cluster started here is closed afterwards."""
    if client is not None:
        yield client
        return
    distributed = require_distributed()
    if scheduler is not None:
        with distributed.Client(scheduler) as cl:
            yield cl
        return
    from .. import _devices
    if _devices.is_cuda(device):
        cluster = local_gpu_cluster(workers)
    else:
        cluster = local_cpu_cluster(workers)
    with cluster, distributed.Client(cluster) as cl:
        yield cl


# ----------------------------------------------------------------------- clusters

def local_cpu_cluster(n_workers: int, *, memory_limit: str | float | None = "auto",
                      **kwargs: Any) -> LocalCluster:
    """A LocalCluster on loopback: ``n_workers`` processes of one thread each,
    the CPU cores shared among their Numba thread pools (HIVOX_NUM_THREADS,
    see ``limit_threads``)."""
    distributed = require_distributed()
    threads = max(1, (os.cpu_count() or 1) // n_workers)
    env = dict(kwargs.pop("env", {}) or {})
    env.setdefault("HIVOX_NUM_THREADS", str(threads))
    return distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                    host="127.0.0.1", dashboard_address=":0",
                                    memory_limit=memory_limit, env=env, **kwargs)


def visible_gpus() -> list[str]:
    """Ids of the GPUs this process may use, as strings: the entries of
    ``CUDA_VISIBLE_DEVICES`` when it is set, else the indices ``nvidia-smi -L``
    lists; empty when neither finds one.  Does not initialize CUDA here."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        return [g.strip() for g in env.split(",") if g.strip() and g.strip() != "-1"]
    import shutil
    import subprocess
    if shutil.which("nvidia-smi") is None:
        return []
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return [str(n) for n, line in enumerate(l for l in out.splitlines() if l.startswith("GPU "))]


def gpu_worker_specs(gpu_ids: Iterable[str | int], *, threads_per_worker: int = 1,
                     memory_limit: str | float | None = "auto", env: Mapping[str, str] | None = None,
                     **options: Any) -> dict[str, dict[str, Any]]:
    """SpecCluster worker specs: one Nanny per GPU id, named ``gpu-<id>``, with
    ``CUDA_VISIBLE_DEVICES=<id>`` in its environment and resources ``GPU=1``."""
    from distributed import Nanny
    specs: dict[str, dict[str, Any]] = {}
    for g in gpu_ids:
        worker_env = dict(env or {})
        worker_env["CUDA_VISIBLE_DEVICES"] = str(g)
        specs[f"gpu-{g}"] = {"cls": Nanny, "options": dict(
            nthreads=threads_per_worker, resources={"GPU": 1}, env=worker_env, name=f"gpu-{g}",
            memory_limit=memory_limit, host="127.0.0.1", **options)}
    return specs


def local_gpu_cluster(n_gpus: int | None = None, *, gpu_ids: Iterable[str | int] | None = None,
                      threads_per_worker: int = 1, memory_limit: str | float | None = "auto",
                      env: Mapping[str, str] | None = None, **options: Any) -> SpecCluster:
    """A Dask SpecCluster on this host with one worker process per GPU.

    Worker ``gpu-<id>`` sees only its card (``CUDA_VISIBLE_DEVICES=<id>``, set
    before the process starts, so ``device="cuda"`` there is that card) and
    offers the resource ``GPU=1``.  Use it as a context manager with
    ``dask.distributed.Client(cluster)``.

    Parameters
    ----------
    n_gpus : int, optional
        How many GPUs (the first ones of :func:`visible_gpus`); default all.
    gpu_ids : list of str or int, optional
        Exactly these ids (indices or UUIDs) instead, one worker each.
    threads_per_worker : int
        Threads of each worker (1: one task per card at a time anyway).
    memory_limit, env, **options
        Passed to each worker's Nanny (``env`` is added to the pinning).
    """
    distributed = require_distributed("starting GPU workers")
    if gpu_ids is None:
        found = visible_gpus()
        if n_gpus is None:
            if not found:
                raise ValueError("no GPU found (CUDA_VISIBLE_DEVICES and nvidia-smi list none); "
                                 "pass `n_gpus` or `gpu_ids`")
            gpu_ids = found
        else:
            if not isinstance(n_gpus, int) or isinstance(n_gpus, bool) or n_gpus < 1:
                raise ValueError(f"`n_gpus` must be a positive integer, got {n_gpus!r}")
            if found and n_gpus > len(found):
                raise ValueError(f"`n_gpus` is {n_gpus} but only {len(found)} GPUs are visible ({found})")
            gpu_ids = found[:n_gpus] if found else [str(n) for n in range(n_gpus)]
    gpu_ids = [str(g) for g in gpu_ids]
    if not gpu_ids or len(set(gpu_ids)) != len(gpu_ids):
        raise ValueError(f"`gpu_ids` must be distinct ids, got {gpu_ids!r}")
    env = dict(env or {})
    # the host-side work of the tasks (loading, counting, pyramids) shares the cores
    env.setdefault("HIVOX_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // len(gpu_ids))))
    scheduler = {"cls": distributed.Scheduler,
                 "options": {"host": "127.0.0.1", "dashboard": False, "dashboard_address": ":0"}}
    workers = gpu_worker_specs(gpu_ids, threads_per_worker=threads_per_worker,
                               memory_limit=memory_limit, env=env, **options)
    return distributed.SpecCluster(workers=workers, scheduler=scheduler, name="hivox-gpus")


def summary(rows: Sequence[Mapping[str, Any]]) -> str:
    """One line about a finished batch: inputs, failures, voxels, seconds."""
    ok = sum(r["status"] == "ok" for r in rows)
    skipped = sum(r["status"] == "skipped" for r in rows)
    failed = sum(r["status"] == "error" for r in rows)
    voxels = sum(r["voxels"] or 0 for r in rows if r["status"] == "ok")
    seconds = sum(r["seconds"] or 0.0 for r in rows)
    return (f"{len(rows)} inputs: {ok} voxelized, {skipped} skipped, {failed} failed; "
            f"{voxels} voxels set, {seconds:.1f} s of task time")


__all__ = ["voxelize_many", "voxelize_file", "voxelize_jobs", "Job", "local_gpu_cluster",
           "local_cpu_cluster", "gpu_worker_specs", "visible_gpus", "task_resources",
           "output_paths", "write_manifest", "read_manifest", "save_grid", "summary"]
