"""The one place Numba compilation options are set.

Compiled functions are cached on disk so that only the first process after an
install pays the JIT compile.  Numba's own cache only notices edits to the file
of the function it compiled, not to the helpers it inlined from other files,
so hivox keys its cache folder on a hash of the whole package's sources: any
edit anywhere in hivox means a fresh folder and a fresh compile, never stale
machine code.  ``HIVOX_JIT_CACHE=0`` turns the cache off; ``HIVOX_CACHE_DIR``
moves it (default ``~/.cache/hivox``).  No ``fastmath``: zero ray directions
produce infinities that must stay infinite.
"""

import hashlib
import os

import numba
from numba import njit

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
    """A parallel (``prange``) CPU driver."""
    return _compile(fn, parallel=True)
