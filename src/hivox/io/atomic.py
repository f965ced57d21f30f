"""Atomic writes: a temporary file in the target folder, renamed into place,
so an interrupted save never leaves a truncated file where a good one was."""

import contextlib
import os
import tempfile


@contextlib.contextmanager
def atomic_open(path, mode="wb"):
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


def check_target(path, name="path"):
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
