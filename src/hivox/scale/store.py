"""Tiled stores that cannot be torn: one writer at a time, every voxelization
in its own generation published in one step, chunks with checksums, and
metadata cross-checked against the arrays before a store is read.

The rules (what :func:`hivox.voxelize_tiled` and :func:`hivox.open` promise)
-----------------------------------------------------------------------------
One writer at a time
    A store on a local file system is written under an exclusive lock: the
    file ``<store>.lock`` beside the store folder, held with ``flock`` for
    the whole voxelization and naming its holder (pid, host, the process's
    start time, when it began).  The kernel drops a ``flock`` when its holder
    dies, even by ``kill -9``, so a dead writer's lock is broken by the next
    writer without any guessing.  Where ``flock`` is not available the lock
    file is created exclusively instead, and a lock whose holder is a
    process of this host that no longer runs (or whose pid now belongs to a
    process started later) is broken.  A second writer gets
    :class:`StoreBusyError` naming the holder, or waits up to ``wait``
    seconds for it.  Stores that are not local folders (a ``MemoryStore``,
    object stores) are locked within the process only; the generations
    below still keep every reader consistent there.
Generations
    A voxelization writes its arrays into a new group ``g-<32 hex digits>``
    of the store.  Nothing a reader looks at changes until the last tile is
    written: then ONE write of the root group's attributes (``zarr.json``,
    which Zarr's local store replaces by an atomic rename) names the new
    generation, and only after that are the older generations deleted.  So
    a store is always either the old complete grid or the new complete
    grid, never a mixture, and a writer killed at any point leaves the old
    grid readable (or, on a first write, a store that ``open`` refuses as
    incomplete, saying whether its writer still runs).
Readers keep their generation
    A :class:`hivox.TiledGrid` reads the arrays of the generation it
    opened.  Once an overwrite has published a new generation and deleted
    the old one, a read of a tile that is no longer there raises
    :class:`StoreChangedError` ("changed since it was opened"); a reader
    never silently mixes in the new grid.
Checksums and counts
    Every chunk carries a CRC-32C (Zarr v3's ``crc32c`` codec): a damaged
    chunk is a :class:`hivox.io.FormatError`, never garbage.  The per-tile
    voxel counts say which tiles hold voxels: ``open`` checks that exactly
    those tiles have chunks, and every tile read checks the popcount of its
    words against its count, so a missing chunk is an error, never zeros.
Metadata checked before it is used
    ``open`` checks every field of ``attrs["hivox"]`` for type and range,
    then checks them against the arrays (shape against the words array,
    the tile grid against its chunk grid, the per-tile counts against the
    total and the chunks present, the stored top pyramid against the
    counts); any disagreement is a ``FormatError`` naming the field.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import socket
import threading
import time
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..io import FormatError

GENERATION = re.compile(r"^g-[0-9a-f]{32}$")


class StoreBusyError(RuntimeError):
    """Another process is writing the tiled store (the message names it)."""


class StoreChangedError(RuntimeError):
    """The tiled store was overwritten since this reader opened it."""


def new_generation() -> str:
    return "g-" + uuid.uuid4().hex


# ================================================================ the holder

def _process_start(pid):
    """The start time of process ``pid`` in clock ticks since boot (Linux),
    or None: with the pid it names one process, even after pid reuse."""
    try:
        with open(f"/proc/{int(pid)}/stat", "rb") as fh:
            stat = fh.read()
    except OSError:
        return None
    try:   # the command name (field 2) may hold spaces and parentheses
        return int(stat[stat.rindex(b")") + 2:].split()[19])
    except (ValueError, IndexError):
        return None


def holder(generation: str = "") -> dict[str, Any]:
    """Who writes: this process (pid, host, start time) and since when."""
    now = time.time()
    return dict(pid=os.getpid(), host=socket.gethostname(), pid_start=_process_start(os.getpid()),
                since=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(now)), time=now,
                generation=generation)


def describe(h: dict[str, Any] | None) -> str:
    """``pid N on host H since T`` for a holder dict (whatever it holds)."""
    if not isinstance(h, dict):
        return "an unknown process"
    return (f"pid {h.get('pid', '?')} on host {h.get('host', '?')} since "
            f"{h.get('since', 'an unknown time')}")


def alive(h: dict[str, Any] | None) -> bool | None:
    """Whether holder ``h`` still runs: True, False, or None when that
    cannot be told from here (another host)."""
    if not isinstance(h, dict):
        return None
    pid = h.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0:
        return None
    if h.get("host") != socket.gethostname():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass                    # someone else's process: it exists
    except OSError:
        return None
    started = h.get("pid_start")
    now = _process_start(pid)
    if isinstance(started, int) and now is not None and now != started:
        return False            # the pid was reused by a later process
    return True


# ================================================================ the lock

def lock_path(store: Any) -> str | None:
    """The lock file of ``store`` (a path, a ``LocalStore`` or a group on
    one): ``<store folder>.lock``; None for stores that are not local
    folders."""
    folder = None
    if isinstance(store, (str, os.PathLike)):
        folder = os.fspath(store)
        if "://" in folder:
            return None
    else:
        import zarr
        local = zarr.storage.LocalStore
        if isinstance(store, zarr.Group):
            if isinstance(store.store, local):
                folder = os.path.join(str(store.store.root), *store.store_path.path.split("/"))
        elif isinstance(store, local):
            folder = str(store.root)
    if folder is None:
        return None
    folder = os.path.abspath(folder).rstrip(os.sep) or os.sep
    return folder + ".lock"


def read_holder(path: str) -> dict[str, Any] | None:
    """The holder recorded in lock file ``path`` (None: no lock file, or not
    yet written)."""
    if path is None:
        return None
    try:
        with open(path, "rb") as fh:
            text = fh.read(65536)
    except OSError:
        return None
    try:
        h = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    return h if isinstance(h, dict) else None


_LOCAL: dict[tuple[int, str], threading.Lock] = {}  # in-process locks of stores that are not folders
_LOCAL_GUARD = threading.Lock()


class WriterLock:
    """The exclusive writer lock of a store, held from :meth:`acquire` to
    :meth:`release` (a context manager).  ``wait``: seconds to wait for a
    live holder before :class:`StoreBusyError` (0: fail at once)."""

    def __init__(self, store: Any, where: str, *, wait: float = 0.0, generation: str = "") -> None:
        path = lock_path(store)
        # the lock file; "" for stores that are not local folders (they take
        # the in-process lock below instead)
        self.path: str = path or ""
        self.where = where
        self.wait = float(wait)
        self.holder = holder(generation)
        self._fd = None
        self._exclusive = False
        self._local = None
        if path is None:
            with _LOCAL_GUARD:
                self._local = _LOCAL.setdefault(_local_key(store), threading.Lock())

    # ------------------------------------------------------------ acquire
    def acquire(self) -> WriterLock:
        deadline = time.monotonic() + max(0.0, self.wait)
        if self._local is not None:
            got = (self._local.acquire(timeout=self.wait) if self.wait > 0
                   else self._local.acquire(blocking=False))
            if not got:
                raise StoreBusyError(f"`store` {self.where} is being written by another thread of "
                                     f"this process; wait for it to finish")
            return self
        folder = os.path.dirname(self.path)
        if not os.path.isdir(folder):
            raise FileNotFoundError(f"`store` {self.where}: the folder {folder} does not exist")
        pause = 0.02
        while True:
            got = self._try_flock()
            if got is None:                 # no flock here: an exclusively created file
                got = self._try_exclusive()
            if got:
                return self
            if time.monotonic() >= deadline:
                h = read_holder(self.path)
                raise StoreBusyError(
                    f"`store` {self.where} is being written by {describe(h)} (lock file "
                    f"{self.path}); wait for it to finish, or pass `wait` (seconds) to wait for it")
            time.sleep(pause)
            pause = min(0.25, pause * 2)

    def _try_flock(self):
        """True (held), False (busy) or None (flock unsupported here)."""
        try:
            import fcntl
        except ImportError:
            return None
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL):
                return None
            raise
        # a releasing holder unlinks the file before it unlocks: the file
        # locked must still be the one at the path, else try again
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            os.close(fd)
            return False
        mine = os.fstat(fd)
        if (st.st_ino, st.st_dev) != (mine.st_ino, mine.st_dev):
            os.close(fd)
            return False
        data = json.dumps(self.holder).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        os.fsync(fd)
        self._fd = fd
        return True

    def _try_exclusive(self, broke=False):
        data = json.dumps(self.holder).encode()
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            h = read_holder(self.path)
            if h is not None and alive(h) is False and not broke:
                self._break(h)
                return self._try_exclusive(broke=True)
            return False
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        self._exclusive = True
        return True

    def _break(self, stale):
        """Remove a dead holder's lock file, unless another writer took it
        over in the meantime (then it is put back)."""
        tomb = f"{self.path}.stale-{uuid.uuid4().hex}"
        try:
            os.rename(self.path, tomb)
        except OSError:
            return
        if read_holder(tomb) == stale:
            with contextlib.suppress(OSError):
                os.unlink(tomb)
            return
        with contextlib.suppress(OSError):      # a live writer's file: give it back
            os.link(tomb, self.path)
        with contextlib.suppress(OSError):
            os.unlink(tomb)

    # ------------------------------------------------------------ release
    def release(self) -> None:
        if self._local is not None:
            self._local.release()
            return
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.path)         # before unlocking: see _try_flock
            os.close(self._fd)
            self._fd = None
        elif self._exclusive:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            self._exclusive = False

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def writer_state(store: Any) -> tuple[dict[str, Any] | None, str]:
    """``(holder, state)`` of the writer lock of ``store`` as a reader sees
    it: state ``"writing"`` (a live process holds it), ``"gone"`` (nobody
    holds it, or its holder no longer runs) or ``"unknown"`` (held from
    another host)."""
    path = lock_path(store)
    if path is None:
        lock = _LOCAL.get(_local_key(store))
        return None, ("writing" if lock is not None and lock.locked() else "gone")
    h = read_holder(path)
    if h is None:
        # created but not yet written: a writer is just starting
        return None, ("writing" if os.path.exists(path) and _fresh(path) else "gone")
    state = alive(h)
    return h, {True: "writing", False: "gone", None: "unknown"}[state]


def _fresh(path, seconds=10.0):
    try:
        return time.time() - os.stat(path).st_mtime < seconds
    except OSError:
        return False


def _local_key(store):
    """The in-process lock key of a store that is not a local folder: the
    Zarr store object under it (a group and its store share one lock)."""
    import zarr
    if isinstance(store, zarr.Group):
        return (id(store.store), store.store_path.path)
    return (id(store), "")


# ====================================================== metadata, checked

def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v):
    return (isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, (bool, np.bool_)) and np.isfinite(v))


def _field(meta, name, where):
    if name not in meta:
        raise FormatError(f"{where}: the store's attributes have no `{name}` field")
    return meta[name]


def _ints(meta, name, where, n=3, low=1):
    v = _field(meta, name, where)
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(_is_int(x) and x >= low for x in v):
        raise FormatError(f"{where}: `{name}` in the store's attributes must be {n} integers "
                          f">= {low}, got {v!r}")
    return tuple(int(x) for x in v)


def _reals(meta, name, where, positive=False):
    v = _field(meta, name, where)
    if (not isinstance(v, (list, tuple)) or len(v) != 3 or not all(_is_real(x) for x in v)
            or (positive and not all(x > 0 for x in v))):
        kind = "positive finite numbers" if positive else "finite numbers"
        raise FormatError(f"{where}: `{name}` in the store's attributes must be 3 {kind}, "
                          f"got {v!r}")
    return np.asarray(v, np.float64)


def _count(meta, name, where):
    v = _field(meta, name, where)
    if not _is_int(v) or v < 0:
        raise FormatError(f"{where}: `{name}` in the store's attributes must be an integer "
                          f">= 0, got {v!r}")
    return int(v)


def check_meta(meta: Any, where: str, *, format_name: str, version: int,
               methods: Sequence[str]) -> dict[str, Any]:
    """The typed fields of a complete store's ``attrs["hivox"]``; a
    FormatError naming the field for any that is missing, mistyped or out of
    range, or inconsistent with another."""
    from .._inputs import WORD_BITS
    v = _field(meta, "version", where)
    if not _is_int(v) or not 1 <= v <= version:
        if _is_int(v) and v > version:
            raise FormatError(f"{where}: tiled grid format version {v} is newer than this "
                              f"hivox reads ({version}); upgrade hivox")
        raise FormatError(f"{where}: `version` in the store's attributes must be an integer "
                          f"from 1 to {version}, got {v!r}")
    out: dict[str, Any] = dict(version=int(v))
    shape = out["shape"] = _ints(meta, "shape", where)
    out["origin"] = _reals(meta, "origin", where)
    out["pitch"] = _reals(meta, "pitch", where, positive=True)
    with np.errstate(over="ignore", invalid="ignore"):
        far = out["origin"] + np.asarray(shape, np.float64) * out["pitch"]
    if not np.all(np.isfinite(far)):
        raise FormatError(f"{where}: `origin` + `shape` * `pitch` overflows: the grid's max "
                          f"corner is {far.tolist()}")
    tile = out["tile"] = _ints(meta, "tile", where)
    if any(t > n for t, n in zip(tile, shape)):
        raise FormatError(f"{where}: `tile` {list(tile)} is larger than `shape` {list(shape)}")
    if tile[2] < shape[2] and tile[2] % WORD_BITS:
        raise FormatError(f"{where}: `tile` z size {tile[2]} must be a multiple of 32 or "
                          f"cover nz={shape[2]}")
    tiles = out["tiles"] = _ints(meta, "tiles", where)
    want = tuple(-(-n // t) for n, t in zip(shape, tile))
    if tiles != want:
        raise FormatError(f"{where}: `shape` {list(shape)} and `tile` {list(tile)} give "
                          f"{list(want)} tiles, but `tiles` in the store's attributes is "
                          f"{list(tiles)}")
    method = _field(meta, "method", where)
    if not isinstance(method, str) or method not in methods:
        raise FormatError(f"{where}: `method` in the store's attributes must be one of "
                          f"{', '.join(map(repr, methods))}, got {method!r}")
    out["method"] = method
    pyr = _field(meta, "pyramids", where)
    if not isinstance(pyr, bool):
        raise FormatError(f"{where}: `pyramids` in the store's attributes must be true or "
                          f"false, got {pyr!r}")
    out["pyramids"] = pyr
    out["voxels"] = _count(meta, "voxels", where)
    out["nonempty_tiles"] = _count(meta, "nonempty_tiles", where)
    if out["nonempty_tiles"] > int(np.prod(tiles, dtype=object)):
        raise FormatError(f"{where}: `nonempty_tiles` is {out['nonempty_tiles']}, more than "
                          f"the {int(np.prod(tiles, dtype=object))} tiles")
    if out["voxels"] > int(np.prod(shape, dtype=object)):
        raise FormatError(f"{where}: `voxels` is {out['voxels']}, more than the grid's "
                          f"{int(np.prod(shape, dtype=object))} voxels")
    if out["version"] >= 2:
        gen = _field(meta, "generation", where)
        if not isinstance(gen, str) or not GENERATION.match(gen):
            raise FormatError(f"{where}: `generation` in the store's attributes must name a "
                              f"generation group (g-<32 hex digits>), got {gen!r}")
        out["generation"] = gen
    else:
        out["generation"] = ""
    return out


def check_array(group: Any, name: str, where: str, field: str, *, shape: Sequence[int],
                dtype: Any, chunks: Sequence[int] | None = None,
                chunks_field: str | None = None) -> Any:
    """Array ``name`` of ``group``, checked for shape, dtype and chunks: a
    FormatError naming the metadata field it must agree with (``field`` for
    the shape, ``chunks_field`` for the chunks)."""
    import zarr
    try:
        a = group[name]
    except KeyError:
        raise FormatError(f"{where}: the store has no `{name}` array") from None
    if not isinstance(a, zarr.Array):
        raise FormatError(f"{where}: `{name}` in the store is not an array")
    if tuple(a.shape) != tuple(shape):
        raise FormatError(f"{where}: `{field}` in the store's attributes says the `{name}` "
                          f"array has shape {tuple(shape)}, but it has {tuple(a.shape)}")
    if np.dtype(a.dtype) != np.dtype(dtype):
        raise FormatError(f"{where}: the `{name}` array must be {np.dtype(dtype)}, got {a.dtype}")
    if chunks is not None and tuple(a.chunks) != tuple(chunks):
        raise FormatError(f"{where}: `{chunks_field or field}` in the store's attributes says "
                          f"the `{name}` array has chunks {tuple(chunks)}, but it has "
                          f"{tuple(a.chunks)}")
    return a


def present_chunks(array: Any) -> set[tuple[int, ...]]:
    """The chunk indices of ``array`` that are stored (a set of tuples):
    one listing of its prefix."""
    from zarr.core.sync import sync

    async def keys(store, prefix):
        return [k async for k in store.list_prefix(prefix)]

    prefix = array.store_path.path
    prefix = prefix + "/" if prefix else ""
    encoding = array.metadata.chunk_key_encoding
    sep = getattr(encoding, "separator", "/")
    default = getattr(encoding, "name", "default") == "default"
    out = set()
    for key in sync(keys(array.store_path.store, prefix)):
        rel = key[len(prefix):]
        if default:                          # "c/1/2/3" ("c" alone for 0-d arrays)
            if not rel.startswith("c" + sep):
                continue
            rel = rel[2:]
        try:
            coords = tuple(int(c) for c in rel.split(sep))
        except ValueError:
            continue                         # zarr.json, or a stray file: not a chunk
        if len(coords) == array.ndim:
            out.add(coords)
    return out


__all__ = ["StoreBusyError", "StoreChangedError", "WriterLock", "writer_state", "holder",
           "describe", "alive", "lock_path", "check_meta", "check_array", "present_chunks",
           "new_generation", "GENERATION"]
