"""Device strings ("cpu", "cuda", "cuda:N", "gl") and the array operations a
grid needs on each device.  Backends are imported lazily: a missing optional
dependency fails at the call that needs it, with an install hint."""

import numpy as np

VOXELIZE_DEVICES = ("cpu", "cuda", "cuda:N", "gl")


def normalize(device):
    """Canonical device string; raises ValueError for an unknown one."""
    if not isinstance(device, str):
        raise TypeError(f"`device` must be a string such as 'cpu' or 'cuda:0', got {device!r}")
    d = device.strip().lower()
    if d in ("cpu", "gl"):
        return d
    if d == "cuda":
        return "cuda:0"
    if d.startswith("cuda:") and d[5:].isdigit():
        return f"cuda:{int(d[5:])}"
    raise ValueError(f"`device` must be one of {', '.join(VOXELIZE_DEVICES)}, got {device!r}")


class _Host:
    """Word arrays on the host are NumPy arrays."""

    @staticmethod
    def zeros(shape):
        return np.zeros(shape, np.uint32)

    @staticmethod
    def zeros_levels(shapes):
        flat = np.zeros(levels_size(shapes), np.uint32)
        return flat, level_views(flat, shapes)

    @staticmethod
    def copy(words):
        return words.copy()

    @staticmethod
    def count(words):
        from .backends import cpu
        return cpu.count(words)

    @staticmethod
    def clear(words):
        words.fill(0)


def levels_size(shapes):
    """Words of arrays of ``shapes`` stored back to back (see level_views)."""
    return sum(int(np.prod(s)) for s in shapes)


def level_views(flat, shapes):
    """Views of the 1-D word array ``flat`` as arrays of ``shapes``, back to
    back from its start (the storage of a hierarchy's levels)."""
    views, lo = [], 0
    for s in shapes:
        n = int(np.prod(s))
        views.append(flat[lo:lo + n].reshape(tuple(int(x) for x in s)))
        lo += n
    return views


def get(device):
    """Array operations for a (normalized or not) device string."""
    d = normalize(device)
    if d in ("cpu", "gl"):
        return _Host
    from .backends import cuda
    return cuda.DeviceOps(int(d.split(":")[1]))
