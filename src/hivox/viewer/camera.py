"""The viewer's camera model, written once for Python and mirrored line for
line by ``cameraBasis`` / ``cameraUniforms`` in ``assets/viewer.js``.

A camera is a plain dict (it travels to the page as JSON)::

    {"target": [x, y, z],        # world point the camera orbits
     "distance": d,              # eye to target, world units
     "azimuth": deg, "elevation": deg,   # around / above the `up` axis
     "fov": deg,                 # vertical field of view
     "projection": "perspective" | "orthographic",
     "up": "x" | "y" | "z"}

Basis (:func:`hivox.rendering.camera.orbit_direction` and
:func:`~hivox.rendering.camera.ortho_basis`, the one camera model): ``to_cam`` points from the
target to the eye; ``view = -to_cam``; ``right = view x up`` (or the second
horizontal axis when looking straight along ``up``); ``screen_up = right x
view``.

Pixel rays.  A canvas of ``W x H`` pixels is addressed as WebGL's
``gl_FragCoord``: ``(fx, fy)`` with ``fy`` growing UPWARD and pixel centres
at ``+0.5``.  Every ray is ``o + t d``, ``t >= 0``, with

    o = O0 + fx * OX + fy * OY        d = D0 + fx * DX + fy * DY

- perspective: ``o`` is the eye (``OX = OY = 0``), ``d`` runs over the image
  plane at distance 1 whose half height is ``tan(fov / 2)``;
- orthographic: ``d = view`` (``DX = DY = 0``); the image is
  ``2 distance tan(fov / 2)`` high (so switching projections keeps the
  target's scale) and ``o`` lies on a plane ``back`` behind the target that
  no point of the grid box is behind: ``back = distance + |target - centre| +
  diagonal`` of the grid box.

The six vectors are converted to GRID UNITS of the grid the page shows
(``u = (world - origin) / pitch``, :mod:`hivox.grid`) before they become
uniforms; the shader only ever sees grid units.  WebGL rounds each uniform
to float32; :func:`pixel_rays` rounds them the same way, then forms the rays
in float64, so the CPU reference and the page start from identical numbers
and differ only by the shader's float32 arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hivox._typing import ArrayLike, Axis, NDArray, Projection, Shape, Vec3
from hivox.rendering.camera import AXES, orbit_direction, ortho_basis
PROJECTIONS = ("perspective", "orthographic")
DEFAULT_FOV = 35.0
DEFAULT_AZIMUTH = -60.0
DEFAULT_ELEVATION = 25.0
UNIFORMS = ("O0", "OX", "OY", "D0", "DX", "DY")


def check_camera(camera: Mapping[str, Any]) -> dict[str, Any]:
    """A validated copy of ``camera`` (see the module docstring), each
    problem reported with the key's name."""
    if not isinstance(camera, dict):
        raise TypeError(f"`camera` must be a dict, got {type(camera).__name__}")
    need = ("target", "distance", "azimuth", "elevation", "fov", "projection", "up")
    missing = [k for k in need if k not in camera]
    if missing:
        raise ValueError(f"`camera` lacks {', '.join(map(repr, missing))}")
    target = np.asarray(camera["target"], dtype=np.float64)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise ValueError(f"`camera['target']` must be 3 finite numbers, got {camera['target']!r}")
    out: dict[str, Any] = {"target": target.tolist()}
    for key in ("distance", "azimuth", "elevation", "fov"):
        v = float(camera[key])
        if not math.isfinite(v):
            raise ValueError(f"`camera[{key!r}]` must be finite, got {camera[key]!r}")
        out[key] = v
    if out["distance"] <= 0:
        raise ValueError(f"`camera['distance']` must be positive, got {camera['distance']!r}")
    if abs(out["elevation"]) > 90:
        raise ValueError(f"`camera['elevation']` must be in [-90, 90], got {camera['elevation']!r}")
    if not 0 < out["fov"] < 180:
        raise ValueError(f"`camera['fov']` must be in (0, 180) degrees, got {camera['fov']!r}")
    if camera["projection"] not in PROJECTIONS:
        raise ValueError(f"`camera['projection']` must be one of {', '.join(map(repr, PROJECTIONS))}, "
                         f"got {camera['projection']!r}")
    if camera["up"] not in AXES:
        raise ValueError(f"`camera['up']` must be 'x', 'y' or 'z', got {camera['up']!r}")
    out["projection"] = camera["projection"]
    out["up"] = camera["up"]
    return out


def basis(camera: Mapping[str, Any]) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """``(to_cam, view, right, screen_up)`` unit vectors (float64): the
    orbit of :mod:`hivox.rendering.camera`, the one camera model."""
    to_cam = orbit_direction(camera["azimuth"], camera["elevation"], camera["up"])
    view, right, screen_up = ortho_basis(camera["azimuth"], camera["elevation"], camera["up"])
    return to_cam, view, right, screen_up


def box_of(shape: ArrayLike, origin: ArrayLike, pitch: ArrayLike) -> tuple[Vec3, float]:
    """(centre, diagonal length) of a grid's world box."""
    lo = np.asarray(origin, np.float64)
    hi = lo + np.asarray(shape, np.float64) * np.asarray(pitch, np.float64)
    return 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))


def world_uniforms(camera: Mapping[str, Any], width: float, height: float, shape: ArrayLike,
                   origin: ArrayLike, pitch: ArrayLike) -> dict[str, Vec3]:
    """The six ray vectors of the module docstring in WORLD units (float64)."""
    cam = check_camera(camera)
    w, h = float(width), float(height)
    to_cam, view, right, sup = basis(cam)
    target = np.asarray(cam["target"])
    th = math.tan(math.radians(cam["fov"]) * 0.5)
    zero = np.zeros(3)
    if cam["projection"] == "perspective":
        eye = target + to_cam * cam["distance"]
        return {"O0": eye, "OX": zero, "OY": zero,
                "D0": view - th * (w / h) * right - th * sup,
                "DX": (2.0 * th / h) * right, "DY": (2.0 * th / h) * sup}
    centre, diag = box_of(shape, origin, pitch)
    back = cam["distance"] + float(np.linalg.norm(target - centre)) + diag
    half = cam["distance"] * th
    plane = target + to_cam * back
    return {"O0": plane - half * (w / h) * right - half * sup,
            "OX": (2.0 * half / h) * right, "OY": (2.0 * half / h) * sup,
            "D0": view, "DX": zero, "DY": zero}


def grid_uniforms(camera: Mapping[str, Any], width: float, height: float, shape: ArrayLike,
                  origin: ArrayLike, pitch: ArrayLike) -> dict[str, Vec3]:
    """:func:`world_uniforms` in the grid units of the grid (float64): what
    the page uploads (before WebGL rounds to float32)."""
    wu = world_uniforms(camera, width, height, shape, origin, pitch)
    origin = np.asarray(origin, np.float64)
    pitch = np.asarray(pitch, np.float64)
    return {k: ((v - origin) / pitch if k == "O0" else v / pitch) for k, v in wu.items()}


def pixel_rays(uniforms: Mapping[str, ArrayLike], width: int, height: int
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(H*W, 3) origins and directions of every pixel's ray, IMAGE order
    (row 0 at the top, as a PNG), from grid-unit ``uniforms`` rounded to
    float32 as WebGL rounds them; arithmetic in float64."""
    u = {k: np.asarray(uniforms[k], np.float32).astype(np.float64) for k in UNIFORMS}
    fx = np.arange(width) + 0.5
    fy = (height - 1 - np.arange(height)) + 0.5        # image row r is gl_FragCoord.y = H - 1 - r
    gx, gy = np.meshgrid(fx, fy)
    gx, gy = gx.reshape(-1, 1), gy.reshape(-1, 1)
    o = u["O0"] + gx * u["OX"] + gy * u["OY"]
    d = u["D0"] + gx * u["DX"] + gy * u["DY"]
    return o, d


def occupied_box(words: ArrayLike, shape: Shape) -> NDArray[np.int64] | None:
    """(2, 3) index box ``[lo, hi)`` of the set voxels, or None when none
    are set (NumPy only: columns from the words, z from their OR)."""
    words = np.asarray(words)
    cols = np.any(words != 0, axis=2)
    if not cols.any():
        return None
    xs = np.flatnonzero(cols.any(axis=1))
    ys = np.flatnonzero(cols.any(axis=0))
    zor = np.bitwise_or.reduce(words.reshape(-1, words.shape[2]), axis=0)
    bits = np.unpackbits(zor.astype("<u4").view(np.uint8), bitorder="little")[: shape[2]]
    zs = np.flatnonzero(bits)
    return np.array([[xs[0], ys[0], zs[0]], [xs[-1] + 1, ys[-1] + 1, zs[-1] + 1]], np.int64)


def default_camera(shape: Shape, origin: ArrayLike, pitch: ArrayLike, words: ArrayLike | None = None,
                   *, up: Axis = "z", projection: Projection = "perspective",
                   fov: float = DEFAULT_FOV, azimuth: float = DEFAULT_AZIMUTH,
                   elevation: float = DEFAULT_ELEVATION, aspect: float = 1.0) -> dict[str, Any]:
    """A three-quarter view of the set voxels' box (the whole grid box when
    none are set or ``words`` is None), framed by :func:`fit_distance` for a
    picture ``aspect`` = width / height."""
    if up not in AXES:
        raise ValueError(f"`up` must be 'x', 'y' or 'z', got {up!r}")
    origin = np.asarray(origin, np.float64)
    pitch = np.asarray(pitch, np.float64)
    box = occupied_box(words, shape) if words is not None else None
    if box is None:
        box = np.array([[0, 0, 0], list(shape)], np.float64)
    lo, hi = origin + box[0] * pitch, origin + box[1] * pitch
    cam = {"target": (0.5 * (lo + hi)).tolist(), "distance": 1.0, "azimuth": float(azimuth),
           "elevation": float(elevation), "fov": float(fov), "projection": projection, "up": up}
    cam = check_camera(cam)
    cam["distance"] = fit_distance(cam, lo, hi, aspect)
    return cam


def fit_distance(camera: Mapping[str, Any], lo: ArrayLike, hi: ArrayLike,
                 aspect: float = 1.0) -> float:
    """The nearest eye distance from which every corner of the world box
    ``[lo, hi]`` lies in the picture: ``|x| <= (distance + depth) tan(fov/2)
    aspect`` and ``|y| <= (distance + depth) tan(fov/2)`` per corner (x right,
    y up, depth away from the eye, from the target), plus 8 %; never inside
    the box.  viewer.js's ``fitDistance`` is the same function."""
    _, view, right, sup = basis(camera)
    th = math.tan(math.radians(camera["fov"]) * 0.5)
    target = np.asarray(camera["target"], np.float64)
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)]) - target
    reach = np.maximum(np.abs(corners @ right) / (th * float(aspect)),
                       np.abs(corners @ sup) / th) - corners @ view
    return max(1.08 * float(reach.max()), 0.6 * float(np.linalg.norm(hi - lo)), 1e-12)
