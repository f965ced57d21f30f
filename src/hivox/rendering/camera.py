"""The one camera model of hivox's pictures.

Every picture looks at its subject from ``azimuth`` degrees around the
``up`` axis and ``elevation`` degrees above the plane of the other two
(:func:`orbit_direction`): the shaded previews (:mod:`hivox.rendering.preview`)
through an orthographic camera (:func:`ortho_basis`), the soft-shadow and
ambient-occlusion renderers through a pinhole :class:`Camera`.  Azimuth 0 looks
from the first horizontal axis after ``up`` (x for z-up, z for y-up, y for
x-up), and grows towards the second.

``up`` is a world axis name, ``"x"``, ``"y"`` or ``"z"``: the paper's scenes
are z-up, most mesh files (OBJ, glTF) y-up.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._typing import ArrayLike, Axis, Vec3

AXES = {"x": 0, "y": 1, "z": 2}


def vec3(value: ArrayLike, name: str) -> Vec3:
    """``value`` as 3 finite float64 numbers (ValueError naming ``name``)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"`{name}` must be 3 finite numbers, got {value!r}")
    return a


def up_axis(up: Axis) -> int:
    """The index of the ``up`` axis name."""
    if up not in AXES:
        raise ValueError(f"`up` must be 'x', 'y' or 'z', got {up!r}")
    return AXES[up]


def up_vector(up: Axis) -> Vec3:
    v = np.zeros(3)
    v[up_axis(up)] = 1.0
    return v


def orbit_direction(azimuth: float, elevation: float, up: Axis = "z") -> Vec3:
    """Unit vector from the subject towards the eye."""
    a = up_axis(up)
    h1, h2 = (a + 1) % 3, (a + 2) % 3
    az, el = math.radians(float(azimuth)), math.radians(float(elevation))
    if not (math.isfinite(az) and math.isfinite(el)) or abs(float(elevation)) > 90:
        raise ValueError(f"`elevation` must be in [-90, 90] and `azimuth` finite, got "
                         f"{azimuth!r}, {elevation!r}")
    d = np.zeros(3)
    d[h1] = math.cos(el) * math.cos(az)
    d[h2] = math.cos(el) * math.sin(az)
    d[a] = math.sin(el)
    return d


def ortho_basis(azimuth: float, elevation: float, up: Axis = "z") -> tuple[Vec3, Vec3, Vec3]:
    """Unit vectors (view direction, screen right, screen up) of the
    orthographic camera at ``azimuth`` / ``elevation``."""
    view = -orbit_direction(azimuth, elevation, up)
    a = up_axis(up)
    right = np.cross(view, up_vector(up))
    if np.linalg.norm(right) < 1e-9:        # looking straight along the up axis
        right = np.zeros(3)
        right[(a + 2) % 3] = 1.0
    right /= np.linalg.norm(right)
    return view, right, np.cross(right, view)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``position`` looking at ``look_at``, ``up`` roughly
    up, ``fov`` the VERTICAL field of view in degrees (the horizontal one
    follows from the image's aspect ratio)."""

    position: tuple[float, ...]
    look_at: tuple[float, ...]
    up: tuple[float, ...] = (0.0, 0.0, 1.0)
    fov: float = 40.0

    def basis(self) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        """(eye, right, up, forward) unit vectors (eye: the position)."""
        c = vec3(self.position, "camera.position")
        f = vec3(self.look_at, "camera.look_at") - c
        if not np.linalg.norm(f) > 0:
            raise ValueError("`camera.look_at` must differ from `camera.position`")
        f /= np.linalg.norm(f)
        r = np.cross(f, vec3(self.up, "camera.up"))
        if not np.linalg.norm(r) > 1e-12:
            raise ValueError("`camera.up` must not be parallel to the viewing direction")
        r /= np.linalg.norm(r)
        return c, r, np.cross(r, f), f

    @classmethod
    def auto(cls, bounds: ArrayLike, *, azimuth: float = -50.0, elevation: float = 32.0,
             fov: float = 40.0, ground: bool = True, up: Axis = "z") -> Camera:
        """Look at the centre of ``bounds`` (2, 3) from ``azimuth`` /
        ``elevation`` degrees around the ``up`` axis, far enough to frame the
        bounding sphere (and some ground)."""
        lo, hi = np.asarray(bounds, np.float64)
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
        direction = orbit_direction(azimuth, elevation, up)
        dist = radius / math.sin(math.radians(fov) / 2) * (1.15 if ground else 1.05)
        target = centre - up_vector(up) * (0.12 * radius if ground else 0.0)
        return cls(tuple(target + dist * direction), tuple(target), tuple(up_vector(up)),
                   float(fov))


__all__ = ["Camera", "AXES", "orbit_direction", "ortho_basis", "up_axis", "up_vector", "vec3"]
