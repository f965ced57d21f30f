"""Atomic writes: a temporary file in the target folder, renamed into place,
so an interrupted save never leaves a truncated file where a good one was.

A process killed outright (``kill -9``, a crash) leaves its temporary
``.NAME.<8 random characters>.tmp`` behind; :func:`remove_stale_temporaries` removes those
of given outputs, never one that a live writer holds open."""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any

from .._typing import PathLike

#: a temporary file of an atomic write that no process can be seen holding
#: open is removed at once; where that cannot be told (no /proc, or a file
#: of another user), only once it has not been written for this long
STALE_SECONDS = 3600


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success it replaces ``path``
    (``os.replace``, atomic on POSIX and Windows); on error it is removed."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        # mkstemp makes the file 0600; give it the mode a plain open() would
        # (the replaced file's mode, else 0666 less the umask)
        os.chmod(tmp, _file_mode(path))
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _file_mode(path):
    try:
        return os.stat(path).st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp$")   # atomic_open's mkstemp names


def _open_files(uid):
    """(dev, inode) of every file held open by a process this one can
    inspect, and whether some process of user ``uid`` could not be
    inspected; None without /proc (not Linux)."""
    if not os.path.isdir("/proc/self/fd"):
        return None
    held, hidden = set(), False
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        fd_dir = os.path.join("/proc", pid, "fd")
        try:
            fds = os.listdir(fd_dir)
        except FileNotFoundError:          # it exited meanwhile
            continue
        except OSError:
            try:
                hidden |= os.stat(os.path.join("/proc", pid)).st_uid == uid
            except OSError:
                pass
            continue
        for fd in fds:
            try:
                st = os.stat(os.path.join(fd_dir, fd))
            except OSError:
                continue
            held.add((st.st_dev, st.st_ino))
    return held, hidden


def remove_stale_temporaries(paths: Iterable[PathLike | None], *,
                             max_age: float = STALE_SECONDS) -> list[str]:
    """Remove the temporary files that interrupted atomic writes of
    ``paths`` left beside them (``.NAME.<8 random characters>.tmp``, the pattern of
    :func:`atomic_open`), and only those: a temporary that a
    live process holds open (a concurrent writer) is never removed; on
    Linux every other one is; where the writer cannot be told (no /proc, or
    a process of the file's owner that this one may not inspect), only a
    temporary last written ``max_age`` seconds ago or more.  Each folder is
    listed once.  Returns the paths removed."""
    by_folder: dict[str, set[str]] = {}
    for path in paths:
        if path is None:
            continue
        folder, name = os.path.split(os.path.abspath(os.fspath(path)))
        by_folder.setdefault(folder, set()).add(name)
    candidates: list[tuple[str, os.stat_result]] = []
    for folder, names in by_folder.items():
        try:
            entries = os.listdir(folder)
        except OSError:
            continue
        for entry in entries:
            m = _TEMPORARY.match(entry)
            if m and m.group("name") in names:
                tmp = os.path.join(folder, entry)
                try:
                    st = os.lstat(tmp)
                except OSError:
                    continue
                if stat.S_ISREG(st.st_mode):
                    candidates.append((tmp, st))
    removed: list[str] = []
    views: dict[int, Any] = {}
    for tmp, st in candidates:
        if st.st_uid not in views:
            views[st.st_uid] = _open_files(st.st_uid)
        view = views[st.st_uid]
        if view is not None and (st.st_dev, st.st_ino) in view[0]:
            continue                                   # a live writer's
        if (view is None or view[1]) and time.time() - st.st_mtime < max_age:
            continue                                   # cannot tell: maybe live
        try:
            os.unlink(tmp)
            removed.append(tmp)
        except OSError:
            pass
    return removed


def _path_key(path):
    return os.path.normcase(os.path.realpath(os.fspath(path)))


def input_overwritten(outputs: Iterable[PathLike | None],
                      inputs: Iterable[PathLike | None]) -> tuple[str, str] | None:
    """``(output, input)`` of the first output that is the same file as an
    input, else None: the same inode for files that exist, the same
    normalized real path otherwise (the planned outputs of a batch, not yet
    written).  ``None`` entries are skipped.  The writers that take inputs
    (the ``hivox`` command, :func:`hivox.batch.voxelize_many`) refuse such an
    output before anything runs."""
    known: dict[object, PathLike] = {}
    for src in inputs:
        if src is None:
            continue
        known.setdefault(_path_key(src), src)
        try:
            st = os.stat(src)
        except OSError:
            continue
        known.setdefault((st.st_dev, st.st_ino), src)
    if not known:
        return None
    for out in outputs:
        if out is None:
            continue
        hit = known.get(_path_key(out))
        if hit is None:
            try:
                st = os.stat(out)
                hit = known.get((st.st_dev, st.st_ino))
            except OSError:
                pass
        if hit is not None:
            return os.fspath(out), os.fspath(hit)
    return None


def check_target(path: PathLike, name: str = "path") -> str:
    """Raise before any work when ``path`` cannot be written: its folder is
    missing (``FileNotFoundError``) or it is a folder (``IsADirectoryError``),
    naming the argument ``name``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"`{name}` {path!r}: no such folder {folder!r}")
    if os.path.isdir(path):
        raise IsADirectoryError(f"`{name}` {path!r} is a folder, not a file")
    return path
