"""Device strings and the backend registry: the only place that parses a
device string.

``"cpu"`` (the default), ``"cuda"`` (= ``"cuda:0"``), ``"cuda:N"`` and
``"gl"`` name the backends of :mod:`hivox.backends`.  :func:`backend`
returns the object that runs a device's work (see ``hivox.backends``
for its protocol); backends are imported on first use, so a missing
optional dependency (numba-cuda, moderngl) fails at the call that needs it,
with an install hint, and ``import hivox`` never pulls them in.
"""

from __future__ import annotations

import importlib
import threading
from typing import Any

VOXELIZE_DEVICES = ("cpu", "cuda", "cuda:N", "gl")

# kind -> "module:factory"; the factory takes the device index (None but for CUDA)
REGISTRY = {
    "cpu": "hivox.backends.cpu:backend",
    "cuda": "hivox.backends.cuda:backend",
    "gl": "hivox.backends.gl:backend",
}

# (kind, index) -> its backend object (a hivox.backends.Backend: the protocol is
# informal, hence Any for the callers)
_cache: dict[tuple[str, int | None], Any] = {}
_lock = threading.Lock()


def parse(device: str) -> tuple[str, int | None]:
    """``(kind, index)`` of a device string; raises for an unknown one."""
    if not isinstance(device, str):
        raise TypeError(f"`device` must be a string such as 'cpu' or 'cuda:0', got {device!r}")
    d = device.strip().lower()
    if d in ("cpu", "gl"):
        return d, None
    if d == "cuda":
        return "cuda", 0
    if d.startswith("cuda:") and d[5:].isdigit():
        return "cuda", int(d[5:])
    raise ValueError(f"`device` must be one of {', '.join(VOXELIZE_DEVICES)}, got {device!r}")


def normalize(device: str) -> str:
    """Canonical device string (``"cuda"`` -> ``"cuda:0"``)."""
    kind, index = parse(device)
    return kind if index is None else f"{kind}:{index}"


def backend(device: str) -> Any:
    """The backend object of ``device`` (cached; imported on first use)."""
    key = parse(device)
    b = _cache.get(key)
    if b is None:
        with _lock:
            b = _cache.get(key)
            if b is None:
                module, factory = REGISTRY[key[0]].split(":")
                b = getattr(importlib.import_module(module), factory)(key[1])
                _cache[key] = b
    return b


def apps(device: str) -> Any:
    """The applications' drivers (fill, operators, collision, distance) of
    ``device``'s backend."""
    return backend(device).require("apps", "solid fill or grid operators").apps


def kind(device: str) -> str:
    """``"cpu"``, ``"cuda"`` or ``"gl"`` (no backend is imported)."""
    return parse(device)[0]


def index(device: str) -> int | None:
    """The GPU index of a CUDA device string, else None."""
    return parse(device)[1]


def is_cuda(device: str) -> bool:
    """Whether ``device`` is a CUDA device (a task on it pins one GPU)."""
    return parse(device)[0] == "cuda"


__all__ = ["backend", "apps", "normalize", "parse", "kind", "index", "is_cuda", "REGISTRY",
           "VOXELIZE_DEVICES"]
