"""Read hostile files in a child process under a memory limit and a timeout.

The child (``python hostile_worker.py``) imports hivox, then sets
``RLIMIT_AS`` to :data:`MEMORY_LIMIT` (1 GiB of address space, or what the
imports already hold plus 512 MiB where that is more), and answers one JSON
request per line on stdin with one JSON line on stdout.  A request names a
reader and a file; the answer says what the reader did:

- ``{"outcome": "grid", ...}`` with the grid's shape, origin, pitch, a digest
  of its words and its self-consistency (words dtype and shape, no bit set
  past nz, ``count()`` equal to the popcount of the words, finite origin,
  positive pitch);
- ``{"outcome": "error", "type": ..., "message": ...}`` for an exception;
- with ``"reference": true``, the same for the trusted reference decoder of
  :mod:`ref_decode` under ``"reference"``;
- with ``"trace": true``, ``"peak"``: the most memory the call held at once.

The parent side is :class:`Worker`: one child serves many requests (start-up
costs about a second), so a fuzz run batches thousands of cases into one
process; a child that dies (a signal: a crash) or does not answer within the
timeout (a hang) is reported as such, and a fresh child serves the next case.
"""

import json
import os
import select
import subprocess
import sys
import tempfile
import time

MEMORY_LIMIT = 1 << 30
HERE = os.path.dirname(os.path.abspath(__file__))

READERS = {
    "npz": "hivox.io.npz:load_npz",
    "binvox": "hivox.io.binvox:read_binvox",
    "vox": "hivox.io.vox:read_vox",
    "ply": "hivox.io.ply:read_ply",
    "npy": "hivox.io.dense:read_npy",
    "nrrd": "hivox.io.dense:read_nrrd",
    "tif": "hivox.io.dense:read_tif",
    "mesh": "hivox.io.mesh:load_mesh_file",
    "voxel_mesh": "hivox.io.meshes:read_voxel_mesh",
    "load": "hivox.io.formats:load",
}


# ---------------------------------------------------------------- the child

def _vm_bytes():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")


def _describe_grid(g, np):
    from hivox.grid import BitGrid, words_shape
    import hashlib
    if isinstance(g, tuple):                          # load_mesh_file: (vertices, faces)
        v, f = g
        return {"outcome": "mesh", "vertices": list(v.shape), "faces": list(f.shape)}
    if not isinstance(g, BitGrid):
        return {"outcome": "other", "type": type(g).__name__}
    w = np.asarray(g.words)
    problems = []
    if w.dtype != np.uint32 or tuple(w.shape) != words_shape(g.shape):
        problems.append(f"words {w.dtype} {w.shape} for shape {g.shape}")
    else:
        nz = g.shape[2]
        if nz % 32 and np.any(w[:, :, -1] >> np.uint32(nz % 32)):
            problems.append(f"bits set past nz={nz}")
        flat = np.ascontiguousarray(w).reshape(-1).view(np.uint8)
        pop = sum(int(np.unpackbits(flat[i:i + (1 << 20)]).sum(dtype=np.int64))
                  for i in range(0, flat.size, 1 << 20))
        if g.count() != pop:
            problems.append(f"count() {g.count()} != popcount {pop}")
    if not (np.all(np.isfinite(g.origin)) and np.all(np.isfinite(g.pitch)) and np.all(g.pitch > 0)):
        problems.append(f"origin {g.origin.tolist()} pitch {g.pitch.tolist()}")
    digest = hashlib.sha256(np.ascontiguousarray(w).tobytes()).hexdigest()
    return {"outcome": "grid", "shape": list(g.shape), "origin": g.origin.tolist(),
            "pitch": g.pitch.tolist(), "count": int(g.count()), "digest": digest,
            "problems": problems}


def _run(func, args, kwargs, np, trace=False):
    import tracemalloc
    t0 = time.perf_counter()
    if trace:
        tracemalloc.start()
    try:
        result = func(*args, **kwargs)
        peak = tracemalloc.get_traced_memory()[1] if trace else None
        out = _describe_grid(result, np)
        del result
    except BaseException as exc:  # noqa: BLE001 - report every outcome to the parent
        peak = tracemalloc.get_traced_memory()[1] if trace else None
        out = {"outcome": "error", "type": type(exc).__name__, "message": str(exc),
               "mro": [c.__name__ for c in type(exc).__mro__]}
    if trace:
        tracemalloc.stop()
        out["peak"] = peak
    out["seconds"] = time.perf_counter() - t0
    return out


def child():
    import importlib
    import resource

    import numpy as np

    import hivox  # noqa: F401 - imported before the limit, as a long-lived process would
    import ref_decode
    funcs = {}
    for name, target in READERS.items():
        module, attr = target.split(":")
        try:
            funcs[name] = getattr(importlib.import_module(module), attr)
        except ImportError:
            pass
    for module in ("tifffile", "nrrd", "trimesh", "zipfile", "zlib", "bz2", "gzip"):
        try:
            importlib.import_module(module)
        except ImportError:
            pass
    # compile count() now: JIT compilation under the limit would fail for the
    # compiler's memory, not the reader's
    hivox.BitGrid.empty((1, 1, 1)).count()
    limit = max(MEMORY_LIMIT, _vm_bytes() + (512 << 20))
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    print(json.dumps({"ready": True, "limit": limit}), flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        if req["reader"] not in funcs:
            print(json.dumps({"outcome": "missing"}), flush=True)
            continue
        out = _run(funcs[req["reader"]], [req["path"]] + req["args"], req["kwargs"], np,
                   req.get("trace", False))
        print(json.dumps(out), flush=True)
        if req.get("reference"):
            # a second line: the parent tells a hang of the reference from one of the reader
            ref = getattr(ref_decode, req["reader"], None)
            print(json.dumps(_run(ref, [req["path"]], {}, np) if ref is not None
                             else {"outcome": "missing"}), flush=True)


# --------------------------------------------------------------- the parent

class Worker:
    """A child process reading files under the memory limit (see the module
    docstring); :meth:`read` returns its answer, or an ``{"outcome": "crash"}``
    / ``{"outcome": "hang"}`` answer of its own."""

    def __init__(self, timeout=30.0):
        self.timeout = timeout
        self.proc = None

    def _start(self):
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1",
                   PYTHONPATH=os.pathsep.join([HERE] + [p for p in sys.path if p]))
        # stderr to a file: warnings must never fill a pipe nobody reads
        self.stderr = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([sys.executable, os.path.join(HERE, "hostile_worker.py")],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.stderr, env=env, bufsize=0)
        self.buffer = b""
        ready = self._answer(120.0)
        if not ready or not ready.get("ready"):
            raise RuntimeError(f"the reader child did not start: {ready} {self._stderr()}")
        self.limit = ready["limit"]

    def _answer(self, timeout):
        """The child's next JSON line; None after ``timeout`` seconds without
        one, {} at end of file.  Read with os.read into our own buffer: a
        buffered readline could hold a second line where select cannot see it."""
        deadline = time.perf_counter() + timeout
        fd = self.proc.stdout.fileno()
        while b"\n" not in self.buffer:
            left = deadline - time.perf_counter()
            r, _, _ = select.select([fd], [], [], max(0.0, left))
            if not r:
                return None
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                return {}
            self.buffer += chunk
        line, _, self.buffer = self.buffer.partition(b"\n")
        return json.loads(line)

    def read(self, reader, path, *, reference=False, trace=False, args=(), kwargs=None,
             timeout=None):
        """The child's answer for ``reader(path, *args, **kwargs)``; ``trace``
        adds ``"peak"``, the most memory the call held at once (tracemalloc:
        NumPy arrays and Python objects, zlib's output included)."""
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        req = {"reader": reader, "path": os.fspath(path), "reference": reference,
               "trace": trace, "args": list(args), "kwargs": kwargs or {}}
        self.proc.stdin.write((json.dumps(req) + "\n").encode())
        self.proc.stdin.flush()
        out = self._next(timeout)
        if reference and out["outcome"] not in ("hang", "crash"):
            # the reference libraries are not under test: their hang or crash is no verdict
            out["reference"] = self._next(timeout)
        return out

    def _next(self, timeout):
        t0 = time.perf_counter()
        out = self._answer(self.timeout if timeout is None else timeout)
        if out is None:
            self.close()
            return {"outcome": "hang", "seconds": time.perf_counter() - t0}
        if out == {}:
            code = self.proc.wait()
            err = self._stderr()
            self.proc = None
            return {"outcome": "crash", "returncode": code, "stderr": err}
        return out

    def _stderr(self):
        self.stderr.seek(0)
        return self.stderr.read()[-2000:]

    def close(self):
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            self.proc = None


# ------------------------------------------------------------------ verdicts

#: formats whose reference decoder also gives the placement
PLACED = {"npz", "binvox", "ply", "nrrd"}


def judge(answer, path, reader):
    """None when ``answer`` is an acceptable outcome for a hostile file, else
    a sentence saying what went wrong.  Acceptable: a ``ValueError``
    (``FormatError`` included) or ``MemoryError`` whose message names the
    file; or a self-consistent grid equal to the reference decoder's (when
    one was asked for and it decoded the file)."""
    path = os.fspath(path)
    outcome = answer.get("outcome")
    if outcome in ("crash", "hang"):
        return f"the reader {outcome}ed: {answer}"
    if outcome == "error":
        if not {"ValueError", "MemoryError"} & set(answer["mro"]):
            return f"the reader raised {answer['type']}: {answer['message']}"
        if path not in answer["message"]:
            return f"the {answer['type']} does not name the file: {answer['message']!r}"
        return None
    if outcome != "grid":
        return f"unexpected outcome {answer}"
    if answer["problems"]:
        return f"the grid is not self-consistent: {answer['problems']}"
    ref = answer.get("reference")
    if ref is None or ref.get("outcome") in ("missing", "hang", "crash"):
        return None
    if ref.get("outcome") == "error":
        if ref["type"] == "Unchecked":
            return None
        return (f"the reader returned a {answer['shape']} grid, but the reference decoder "
                f"refused the file ({ref['type']}: {ref['message']})")
    if ref.get("outcome") != "grid":
        return f"the reference decoder {ref}"
    if ref["shape"] != answer["shape"] or ref["digest"] != answer["digest"]:
        return (f"the reader's {answer['shape']} grid ({answer['count']} set) differs from the "
                f"reference's {ref['shape']} grid ({ref['count']} set)")
    if reader in PLACED:
        import math
        for key in ("origin", "pitch"):
            if not all(math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-300)
                       for a, b in zip(answer[key], ref[key])):
                return f"the reader's {key} {answer[key]} differs from the reference's {ref[key]}"
    return None


if __name__ == "__main__":
    child()
