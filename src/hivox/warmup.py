"""Compile hivox's kernels ahead of their first use (``hivox warmup``).

Numba compiles a kernel on its first call in a process and hivox caches the
machine code on disk (:mod:`hivox._jit`), so only the first process after an
install (or an edit of hivox's sources) pays for it.  :func:`warmup` pays it
up front, for example while building a container image or at the start of a
CI job: it runs every kernel family once on tiny inputs, with the argument
types the public functions pass, which compiles (or loads from the cache)
exactly the specializations real calls need.

Each family is a function of a device string in :data:`FAMILIES`; a family
a device's backend does not offer (``features``) is skipped.  On CUDA the
kernels are compiled for the GPU in use; on ``"gl"`` the GLSL programs are
built for the current context (not cached across processes).

Compile times (CPU seconds of the compiling thread, uncached, one family
after the other in one process so shared helpers count once; a 2-core
machine, Numba 0.68; wall time was two to three times longer while other
jobs loaded the machine).  The first four rows were measured again after
the prange indices became int64 (which cut them by 7-11 %) and the fast
winding fill joined the fills; the others are the earlier measurement::

    voxelizer  19.5 s   (input checks and the memory estimate, three methods, points, lines)
    grid        5.1 s   (count, indices, contains, both pyramids)
    fill       20.3 s   (parity, vote, winding with its tree, flood)
    rays       12.5 s   (occluded, first_hit; hierarchical and flat)
    operators   1.4 s
    distance    3.5 s
    collision  10.1 s
    renderers  11.9 s   (soft shadows, AO, the traced preview)

The ``hivox voxelize`` of a fresh install compiles the input checks and the
voxelizer, about 20 s of CPU time.  Loading the same kernels from the cache takes about
a second per process.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from ._typing import Device

DEVICES = ("cpu", "cuda", "gl")


def _mesh():
    """A closed octahedron around (0.5, 0.5, 0.5): every kernel has work."""
    v = np.array([[1, 0.5, 0.5], [0, 0.5, 0.5], [0.5, 1, 0.5], [0.5, 0, 0.5],
                  [0.5, 0.5, 1], [0.5, 0.5, 0]], np.float64) * 0.8 + 0.1
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]], np.int64)
    return v, f


def _voxelizer(device):
    import hivox
    v, f = _mesh()
    for method in ("conservative", "paper", "single-axis"):
        g = hivox.voxelize(v, f, resolution=8, method=method, device=device)
    hivox.voxelize_points(v, resolution=8, device=device)
    hivox.voxelize_lines(v[f[:, :2]], resolution=8, device=device)
    return g


def _grid(device):
    import hivox
    v, f = _mesh()
    g = hivox.voxelize(v, f, resolution=8, device=device)
    g.count()
    g.indices()
    g.contains(v)
    g.hierarchy()


def _fills(device):
    import hivox
    v, f = _mesh()
    for fill in ("parity", "vote", "winding", "flood"):
        g = hivox.voxelize(v, f, resolution=8, fill=fill, device=device)
    hivox.fill_enclosed(g)


def _operators(device):
    import hivox
    v, f = _mesh()
    a = hivox.voxelize(v, f, resolution=8, device=device)
    b = hivox.voxelize(v * 0.9, f, bounds=a.bounds, resolution=8, device=device)
    _ = (a | b, a & b, a - b, a ^ b, ~a)
    hivox.resample(a, hivox.BitGrid.empty((5, 6, 7), a.origin, a.pitch * 1.5, device=device))
    hivox.resample(a, hivox.BitGrid.empty((5, 6, 7), a.origin, a.pitch * 1.5, device=device),
                   rule="overlap")


def _distance(device):
    import hivox
    v, f = _mesh()
    g = hivox.voxelize(v, f, resolution=8, fill="flood", device=device)
    hivox.distance_field(g)
    hivox.distance_field(g, signed=True, max_distance=0.5)
    hivox.distance_field(g, max_distance=0.5, dtype="uint8")


def _collision(device):
    import hivox
    v, f = _mesh()
    a = hivox.voxelize(v, f, resolution=8, device=device)
    b = hivox.voxelize(v, f, bounds=a.bounds, resolution=8, device=device)
    hivox.collide(a, b)
    hivox.collide(a, b, contacts=True)
    t = np.eye(4)
    t[:3, 3] = 0.05
    hivox.collide(a, b, transform=t)
    hivox.collide(a, b, transform=t, contacts=True)


def _ray_queries(device):
    import hivox
    v, f = _mesh()
    g = hivox.voxelize(v, f, resolution=8, device=device)
    o = np.array([[-1.0, 0.5, 0.5], [0.5, -1.0, 0.4]])
    d = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.05]])
    for traversal in ("hierarchical", "flat"):
        hivox.occluded(g, o, o + 3 * d, device=device, traversal=traversal)
        hivox.first_hit(g, o, d, device=device, traversal=traversal)


def _renderers(device):
    import hivox
    from .rendering.ao import render_grid_ao
    from .rendering.preview import render
    v, f = _mesh()
    hivox.render_shadows((v, f), spp=2, resolution=8, image_size=(8, 6), device=device)
    hivox.ambient_occlusion((v, f), rays=2, resolution=8, image_size=(8, 6), device=device)
    g = hivox.voxelize(v, f, resolution=8, device=device)
    render(g.to("cpu"), size=8)
    render_grid_ao(g.to("cpu"), rays=2, size=8)


#: name -> (what it compiles, the backend feature it needs or None, function of the device)
#: name -> (what it compiles, the backend feature it needs or None, the run)
FAMILIES: dict[str, tuple[str, str | None, Callable[[str], object]]] = {
    "voxelizer": ("triangles, points, lines", None, _voxelizer),
    "grid": ("grid queries and pyramids", None, _grid),
    "fill": ("solid fill, four modes", "apps", _fills),
    "operators": ("CSG and resampling", "apps", _operators),
    "distance": ("distance fields", "apps", _distance),
    "collision": ("collision queries", "apps", _collision),
    "rays": ("occluded and first_hit", "trace", _ray_queries),
    "renderers": ("shadows, AO, previews", "render", _renderers),
}


def warmup(device: Device = "cpu", *, families: Iterable[str] | None = None,
           report: Callable[[str, float | None, float | None, Any], object] | None = None
           ) -> list[dict[str, Any]]:
    """Compile (or load from the on-disk cache) every kernel family on
    ``device`` by running it once on tiny inputs.

    Parameters
    ----------
    device : {"cpu", "cuda", "cuda:N", "gl"}
    families : list of str, optional
        Names from :data:`FAMILIES` (default all).
    report : callable, optional
        Called with ``(name, seconds, compile_seconds, compiled)`` after each
        family (``compiled``: functions compiled rather than loaded from the
        cache), or ``(name, None, None, reason)`` for a family skipped.

    Returns
    -------
    list of dict
        One per family: ``family``, ``device``, ``seconds`` (wall),
        ``compile_seconds``, ``compiled`` and ``skipped`` (a reason or None).
    """
    from . import _devices, _jit
    names = list(FAMILIES) if families is None else list(families)
    for name in names:
        if name not in FAMILIES:
            raise ValueError(f"`families` holds {name!r}; known: {', '.join(FAMILIES)}")
    if not names:
        return []
    backend = _devices.backend(device)
    rows: list[dict[str, Any]] = []
    for name in names:
        _, feature, run = FAMILIES[name]
        if feature is not None and feature not in backend.features:
            row = dict(family=name, device=backend.name, seconds=None, compile_seconds=None,
                       compiled=0, skipped=f"{backend.name} has no {feature}")
            rows.append(row)
            if report:
                report(name, None, None, row["skipped"])
            continue
        c0, n0, t0 = _jit.compile_seconds(), _jit.compile_count(), time.perf_counter()
        run(backend.name)
        seconds = time.perf_counter() - t0
        row = dict(family=name, device=backend.name, seconds=seconds,
                   compile_seconds=_jit.compile_seconds() - c0,
                   compiled=_jit.compile_count() - n0, skipped=None)
        rows.append(row)
        if report:
            report(name, seconds, row["compile_seconds"], row["compiled"])
    return rows


__all__ = ["warmup", "FAMILIES", "DEVICES"]
