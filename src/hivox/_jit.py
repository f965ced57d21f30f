"""The one place Numba compilation options are set.

Compiled functions are cached on disk (``cache=True``) so that only the first
process after an install pays the JIT compile; set ``HIVOX_JIT_CACHE=0`` to
turn the cache off (the test suite does: Numba's cache does not notice edits
to helper functions in other files).  No ``fastmath``: zero ray directions
produce infinities that must stay infinite.
"""

import os

from numba import njit

CACHE = os.environ.get("HIVOX_JIT_CACHE", "1") != "0"


def jit(fn=None, **kw):
    """``numba.njit`` with hivox's options (usable bare or with keywords)."""
    kw.setdefault("cache", CACHE)
    if fn is None:
        return lambda f: njit(**kw)(f)
    return njit(**kw)(fn)


def pjit(fn):
    """A parallel (``prange``) CPU driver."""
    return njit(parallel=True, cache=CACHE)(fn)
