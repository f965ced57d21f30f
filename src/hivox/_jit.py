"""The one place Numba compilation options are set.

Compiled functions are cached on disk so that only the first process after an
install pays the JIT compile.  Numba's own cache only notices edits to the file
of the function it compiled, not to the helpers it inlined from other files,
so hivox keys its cache folder on a hash of the whole package's sources: any
edit anywhere in hivox means a fresh folder and a fresh compile, never stale
machine code.  ``HIVOX_JIT_CACHE=0`` turns the cache off; ``HIVOX_CACHE_DIR``
moves it (default ``~/.cache/hivox``).  No ``fastmath``: zero ray directions
produce infinities that must stay infinite.

The compile notice
------------------
A first, uncached compile takes seconds (``hivox warmup`` lists them per
kernel family), so before the first one of a process hivox prints ONE line on
stderr saying what it compiles, unless ``HIVOX_COMPILE_NOTICE=0``
(``config.compile_notice``).  It hooks Numba's ``numba:compile`` event, which
Numba raises only when it really compiles a function: a dispatcher loaded
from the on-disk cache (a hit on its index file in the folder above) raises
none, so a cached process prints nothing.  The same watch adds up the
seconds spent compiling (:func:`compile_seconds`), so the command line can
report a kernel's time apart from its compile.
"""

import hashlib
import os
import sys
import threading
import time

import numba
from numba import njit
from numba.core import event

from ._config import config

CACHE = config.jit_cache


def _source_hash():
    root = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha1(numba.__version__.encode())
    for folder, dirs, files in sorted(os.walk(root)):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                h.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as fh:
                    h.update(fh.read())
    return h.hexdigest()[:16]


def _cache_dir():
    base = config.cache_dir or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "hivox")
    return os.path.join(base, "jit-" + _source_hash())


_CACHE_DIR = _cache_dir() if CACHE else None


def cache_dir():
    """The folder of this install's compiled kernels (None with the cache off)."""
    return _CACHE_DIR


def _compile(fn, **kw):
    if not CACHE:
        return njit(cache=False, **kw)(fn)
    # Numba picks a function's cache folder when the dispatcher is created:
    # point it at hivox's source-keyed folder for this one decoration only.
    old = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = _CACHE_DIR
    try:
        return njit(cache=True, **kw)(fn)
    finally:
        numba.config.CACHE_DIR = old


def jit(fn=None, **kw):
    """``numba.njit`` with hivox's options (usable bare or with keywords)."""
    if fn is None:
        return lambda f: _compile(f, **kw)
    return _compile(fn, **kw)


def pjit(fn):
    """A parallel (``prange``) CPU driver, safe to call from several Python
    threads at once (:class:`ParallelDriver`).

    A ``prange`` index is unsigned; drivers cast it to int64 on the loop's
    first line (``for i_ in prange(n): i = np.int64(i_)``), so each helper
    they call compiles once, for int64 indices, rather than again for uint64
    (measured: 7-11 % less compile time for the voxelizer, fills and rays)."""
    return ParallelDriver(_compile(fn, parallel=True))


class _Serial:
    """Whether Numba's threading layer needs hivox's parallel drivers run one
    at a time: None until the first parallel region has run (the layer is
    chosen then), then True for ``workqueue``, False for ``omp``/``tbb``."""

    lock = threading.RLock()
    needed = None


class ParallelDriver:
    """A parallel driver's dispatcher, called through a guard.

    Guarantee: hivox's CPU functions may be called from any number of Python
    threads at once, whatever threading layer Numba picked.  Numba's
    ``workqueue`` layer (where neither OpenMP nor TBB is installed, e.g. a
    plain macOS install) aborts the whole process when two threads enter
    parallel regions at once; under it the drivers run one at a time (each
    still uses every core).  Under ``omp`` and ``tbb`` they run concurrently
    and the guard costs one attribute read per call.  Only Python calls the
    drivers (never jitted code), so the wrapper is never typed by Numba.
    """

    __slots__ = ("dispatcher",)

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher

    def __call__(self, *args, **kwargs):
        if _Serial.needed is False:
            return self.dispatcher(*args, **kwargs)
        with _Serial.lock:
            out = self.dispatcher(*args, **kwargs)
            if _Serial.needed is None:
                try:
                    _Serial.needed = numba.threading_layer() == "workqueue"
                except ValueError:          # no parallel region ran yet
                    pass
            return out

    def __getattr__(self, name):            # py_func, signatures, ...
        return getattr(self.dispatcher, name)


# ------------------------------------------------------------------ compile watch

#: what the notice names, by the module of the outermost hivox function on
#: the stack when the first compile starts (the public call being made), and
#: the compile time it announces: CPU seconds measured per kernel family with
#: ``hivox warmup`` on a 2-core machine, rounded up (the table in hivox/warmup.py)
ENTRIES = {
    "hivox.voxelize": ("the voxelizer", 20),
    "hivox.grid": ("the grid queries", 5),
    "hivox.hierarchy": ("the pyramids", 5),
    "hivox.trace": ("the ray queries", 15),
    "hivox.apps.fill": ("the solid fill", 25),
    "hivox.apps.ops": ("the grid operators", 5),
    "hivox.apps.distance": ("the distance fields", 5),
    "hivox.apps.collide": ("the collision queries", 10),
    "hivox.apps.repair": ("repair", 25),
    "hivox.rendering.preview": ("the preview renderer", 20),
    "hivox.rendering.ao": ("ambient occlusion", 35),
    "hivox.rendering.shadows": ("the soft-shadow renderer", 35),
    "hivox.scale.tiled": ("the tiled voxelizer", 20),
}
_GENERIC = (None, 15)


def _is_hivox(dispatcher):
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module == "hivox" or module.startswith("hivox.")


def _entry():
    """(what, seconds) of the public hivox call now compiling: that of the
    outermost frame on the stack in a module of :data:`ENTRIES`."""
    found = None
    frame = sys._getframe(1)
    while frame is not None:
        module = frame.f_globals.get("__name__", "")
        if module in ENTRIES:
            found = ENTRIES[module]
        frame = frame.f_back
    return found or _GENERIC


class _CompileWatch(event.Listener):
    """Adds up the seconds of hivox's real compiles (``numba:compile``, the
    outermost ones) and counts the functions compiled; the notice goes out
    before the first."""

    def __init__(self):
        self.lock = threading.Lock()
        self.depth = 0
        self.started = 0.0
        self.seconds = 0.0
        self.compiles = 0

    def on_start(self, ev):
        if not _is_hivox(ev.data.get("dispatcher")):
            return
        with self.lock:
            self.compiles += 1
            first = self.depth == 0
            if first:
                self.started = time.perf_counter()
            self.depth += 1
        if first:
            notice(*_entry())

    def on_end(self, ev):
        if not _is_hivox(ev.data.get("dispatcher")):
            return
        with self.lock:
            self.depth -= 1
            if self.depth == 0:
                self.seconds += time.perf_counter() - self.started


class _LockWatch(event.Listener):
    """Seconds spent holding Numba's compiler lock (outermost holds, per
    thread): compiles plus loading compiled code from the on-disk cache."""

    def __init__(self):
        self.local = threading.local()
        self.lock = threading.Lock()
        self.seconds = 0.0

    def on_start(self, ev):
        depth = getattr(self.local, "depth", 0)
        if depth == 0:
            self.local.started = time.perf_counter()
        self.local.depth = depth + 1

    def on_end(self, ev):
        self.local.depth -= 1
        if self.local.depth == 0:
            with self.lock:
                self.seconds += time.perf_counter() - self.local.started


def notice(what=None, seconds=15, target="CPU", cached=None):
    """Print the compile notice (once per process, unless
    ``config.compile_notice`` is off): hivox is about to compile the
    ``target`` kernels of ``what`` (about ``seconds``).  The CPU watch below
    calls it; a backend whose compiles Numba does not announce (CUDA
    kernels) may call it before its first uncached build.  Returns whether
    it printed."""
    with _NOTICE_LOCK:
        if _NOTICE["printed"] or not config.compile_notice:
            return False
        _NOTICE["printed"] = True
    cached = CACHE if cached is None else cached
    when = ("once; cached afterwards" if cached else
            "in every process: the on-disk cache is off, HIVOX_JIT_CACHE=0")
    of = f" of {what}" if what else ""
    print(f"hivox: compiling the {target} kernels{of} (about {seconds} s, {when}; `hivox warmup` "
          f"compiles them all ahead)", file=sys.stderr, flush=True)
    return True


_NOTICE = {"printed": False}
_NOTICE_LOCK = threading.Lock()
_WATCH = _CompileWatch()
_LOCK = _LockWatch()
event.register("numba:compile", _WATCH)
event.register("numba:compiler_lock", _LOCK)


def compile_seconds():
    """Seconds this process has spent compiling hivox's kernels so far."""
    with _WATCH.lock:
        extra = time.perf_counter() - _WATCH.started if _WATCH.depth else 0.0
        return _WATCH.seconds + extra


def jit_seconds():
    """Seconds this process has spent in Numba's compiler so far: compiles
    and loads of cached machine code (the first call of each kernel in a
    process loads it)."""
    with _LOCK.lock:
        return _LOCK.seconds


def compile_count():
    """hivox functions compiled (not loaded from the cache) in this process
    so far, nested helpers included."""
    return _WATCH.compiles
