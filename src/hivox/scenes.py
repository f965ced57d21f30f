"""Procedural test scenes of Forest, Barthe & Paulin, *Real-Time Hierarchical
Binary-Scene Voxelization* (Figure 5).

The paper evaluates its voxelizer on three scenes:

(a) **Spheres** -- "a cubic form composed of 9x9 spheres" (6,848 polygons),
(b) **Knot** -- a knot (52,992 polygons),
(c) **Tree** -- a tree (607,608 polygons), whose leaves are alpha-textured quads.

The original meshes are not available, so this module rebuilds look-alikes with
the same triangle budgets:

=========  =============  ======================================  ===========================
scene      triangles      layout                                  bounding box (approx.)
=========  =============  ======================================  ===========================
spheres    6,804 (-0.6%)  81 UV spheres (7 slices x 7 stacks)     [-0.885,0.885]^2 x
                          on a 9x9 grid, saddle-shaped heights    [-0.835,0.835]
knot       52,992         (2,3) torus-knot (trefoil) tube,        [-0.907,0.907] x [-0.95,0.95]
           (exact)        552 segments x 48 sides                 x [-0.412,0.412]
tree       607,608        trunk + 5 levels of tapered branch      [-0.627,0.627] x [-0.528,0.528]
           (exact)        tubes + 282,332 alpha-textured leaves   x [-0.95,0.95] (seed 0)
=========  =============  ======================================  ===========================

Conventions shared by every generator:

* ``vertices`` is a C-contiguous ``(V, 3)`` ``float64`` array, ``faces`` a
  C-contiguous ``(F, 3)`` ``int64`` array of vertex indices.
* Triangles are wound counter-clockwise when seen from outside (right-hand
  normal ``cross(v1 - v0, v2 - v0)`` points outward); closed parts (every
  sphere, the knot tube) are watertight 2-manifolds: vertices are shared, there
  are no duplicated seam or pole vertices, and every edge is used by exactly
  two faces with opposite orientations.
* No NaNs, no zero-area triangles.
* Everything is deterministic: the same arguments always give bit-identical
  arrays (the tree draws its randomness from ``np.random.default_rng(seed)``).
  Nothing is cached; every call returns fresh arrays the caller may mutate.
* The module only needs NumPy.

The tree texture follows the OBJ / trimesh UV convention: ``u`` grows to the
right, ``v`` grows *up*; a texture coordinate ``(u, v)`` falls in texel
``texture[row, col]`` with ``col = floor(u * W)`` and
``row = floor((1 - v) * H)`` (row 0 is the *top* of the image), both clamped to
the valid range.  See :func:`tree` for the texture layout.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal, overload

import numpy as np

from ._typing import ArrayLike

__all__ = [
    "spheres",
    "uv_sphere",
    "knot",
    "tree",
    "load",
    "SCENES",
    "TREE_TEXTURE_SIZE",
    "LEAF_UV_BOX",
    "BARK_UV_BOX",
]

# --------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------


def _normalize(v: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _tube_faces(n_rings: int, sides: int, *, closed: bool) -> np.ndarray:
    """Triangles of a ring-major tube grid.

    Vertex ``k * sides + j`` is vertex ``j`` of ring ``k``.  Around each ring
    the grid always wraps (``j = sides - 1`` connects to ``j = 0``); along the
    tube it wraps from the last ring back to ring 0 when ``closed``.  With the
    rings laid out counter-clockwise around the (forward) tube axis, the
    triangles face outward.
    """
    n_quads_rings = n_rings if closed else n_rings - 1
    k = np.arange(n_quads_rings, dtype=np.int64)[:, None]
    j = np.arange(sides, dtype=np.int64)[None, :]
    k1 = (k + 1) % n_rings
    j1 = (j + 1) % sides
    a = k * sides + j
    b = k * sides + j1
    c = k1 * sides + j1
    d = k1 * sides + j
    tri = np.stack(
        [np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2
    )  # (rings, sides, 2, 3)
    return tri.reshape(-1, 3)


def _fit(vertices: np.ndarray, half_extent: float) -> np.ndarray:
    """Centre the bounding box on the origin and scale its largest half-extent."""
    lo = vertices.min(axis=0)
    hi = vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    scale = half_extent / (0.5 * (hi - lo)).max()
    return (vertices - centre) * scale


# --------------------------------------------------------------------------
# (a) spheres
# --------------------------------------------------------------------------


def _uv_sphere(slices: int, stacks: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed unit UV sphere: one vertex per pole, ``stacks - 1`` rings."""
    theta = np.pi * np.arange(1, stacks) / stacks  # polar angle of the rings
    phi = 2.0 * np.pi * np.arange(slices) / slices
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack(
        [
            st * np.cos(phi)[None, :],
            st * np.sin(phi)[None, :],
            np.broadcast_to(ct, (stacks - 1, slices)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    north = 0
    south = 1 + (stacks - 1) * slices
    verts = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])

    j = np.arange(slices, dtype=np.int64)
    j1 = (j + 1) % slices
    faces = []
    # north cap: (N, ring1[j], ring1[j+1])  -- e_theta x e_phi is outward
    faces.append(np.stack([np.full(slices, north), 1 + j, 1 + j1], -1))
    # bands between ring k (upper) and k+1 (lower)
    for k in range(stacks - 2):
        up = 1 + k * slices
        lo = 1 + (k + 1) * slices
        faces.append(np.stack([up + j, lo + j, lo + j1], -1))
        faces.append(np.stack([up + j, lo + j1, up + j1], -1))
    # south cap: (ring_last[j], S, ring_last[j+1])
    last = 1 + (stacks - 2) * slices
    faces.append(np.stack([last + j, np.full(slices, south), last + j1], -1))
    return verts, np.concatenate(faces).astype(np.int64)


def uv_sphere(radius: float = 1.0, slices: int = 24, stacks: int = 16,
              centre: ArrayLike = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented UV sphere mesh ``(vertices, faces)``: one
    vertex per pole, ``stacks - 1`` rings of ``slices`` vertices (the
    building block of :func:`spheres`; also handy for solids and CSG)."""
    if slices < 3 or stacks < 2:
        raise ValueError(f"`slices` must be >= 3 and `stacks` >= 2, got {slices}, {stacks}")
    v, f = _uv_sphere(int(slices), int(stacks))
    return v * float(radius) + np.asarray(centre, np.float64), f


def spheres(
    *,
    n: int = 9,
    slices: int = 7,
    stacks: int = 7,
    radius: float = 0.085,
    spacing: float = 0.2,
    amplitude: float = 0.75,
) -> tuple[np.ndarray, np.ndarray]:
    """The *Spheres* scene: a cubic form composed of ``n x n`` spheres.

    ``n * n`` closed UV spheres (poles on the z axis) are centred on a square
    ``n x n`` grid in the xy plane, ``spacing`` apart and centred on the
    origin.  The height of sphere ``(i, j)`` follows a saddle,
    ``z = amplitude * s_i * s_j`` with ``s_i = sin(pi/2 * x_i / x_max)``, so
    the corner spheres reach ``z = +-amplitude`` and the arrangement fills a
    roughly cubic volume.  Because ``2 * radius < spacing``, the spheres never
    touch, whatever their heights.

    With the defaults (paper: 6,848 polygons) each sphere has
    ``2 * slices * (stacks - 1) = 84`` triangles and 44 vertices, i.e. 6,804
    triangles in total (0.64% below the paper's count, the closest a uniform
    grid of 81 UV spheres can get); the bounding box is about
    ``[-0.885, 0.885]^2 x [-0.835, 0.835]``.

    Parameters
    ----------
    n : int, optional
        Spheres per side of the grid (default 9).
    slices : int, optional
        Vertices around each ring (longitude steps, >= 3).
    stacks : int, optional
        Latitude bands from pole to pole (>= 2); there are ``stacks - 1``
        vertex rings plus the two pole vertices.
    radius : float, optional
        Sphere radius (must be below ``spacing / 2``).
    spacing : float, optional
        Distance between neighbouring grid centres.
    amplitude : float, optional
        Height of the saddle at the corners.

    Returns
    -------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray
        Sphere ``s`` (row-major over the grid, ``s = i * n + j``) owns the
        contiguous vertex block ``s * Vs : (s + 1) * Vs`` and the contiguous
        face block ``s * Fs : (s + 1) * Fs``.  Each sphere is a watertight,
        outward-oriented closed manifold.  The result is deterministic.
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    if slices < 3 or stacks < 2:
        raise ValueError("need slices >= 3 and stacks >= 2")
    if not 0.0 < radius < 0.5 * spacing:
        raise ValueError("radius must be in (0, spacing / 2) so spheres do not intersect")

    unit_v, unit_f = _uv_sphere(slices, stacks)
    coords = (np.arange(n) - 0.5 * (n - 1)) * spacing
    x_max = coords.max()
    s = np.sin(0.5 * np.pi * coords / x_max) if x_max > 0 else np.zeros(n)
    cx, cy = np.meshgrid(coords, coords, indexing="ij")
    cz = amplitude * np.outer(s, s)
    centres = np.stack([cx, cy, cz], -1).reshape(-1, 3)  # row-major (i, j)

    vertices = (centres[:, None, :] + radius * unit_v[None, :, :]).reshape(-1, 3)
    offsets = (np.arange(n * n, dtype=np.int64) * len(unit_v))[:, None, None]
    faces = (unit_f[None, :, :] + offsets).reshape(-1, 3)
    return np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces)


# --------------------------------------------------------------------------
# (b) knot
# --------------------------------------------------------------------------


def _torus_knot(t, p, q, major, minor):
    """Torus-knot point and first derivative at parameters ``t``."""
    r = major + minor * np.cos(q * t)
    dr = -minor * q * np.sin(q * t)
    cp, sp = np.cos(p * t), np.sin(p * t)
    pos = np.stack([r * cp, r * sp, minor * np.sin(q * t)], -1)
    der = np.stack(
        [dr * cp - r * p * sp, dr * sp + r * p * cp, minor * q * np.cos(q * t)], -1
    )
    return pos, der


def _rotation_minimizing_frame(pos: np.ndarray, tan: np.ndarray, n0: np.ndarray):
    """Closed-curve rotation-minimising frame (double reflection, Wang et al. 2008).

    ``pos``/``tan`` hold the ``N`` samples of a closed curve.  The frame is
    propagated once around the loop; the angle by which the propagated normal
    misses the initial one (the holonomy) is spread linearly over the samples,
    so the returned frame is exactly periodic and the tube seam is clean.
    """
    n_pts = len(pos)
    normals = np.empty_like(pos)
    r = n0
    for i in range(n_pts):  # a loop per curve sample (a few hundred), not per triangle
        normals[i] = r
        i1 = (i + 1) % n_pts
        v1 = pos[i1] - pos[i]
        c1 = v1 @ v1
        r_l = r - (2.0 / c1) * (v1 @ r) * v1
        t_l = tan[i] - (2.0 / c1) * (v1 @ tan[i]) * v1
        v2 = tan[i1] - t_l
        c2 = v2 @ v2
        r = r_l - (2.0 / c2) * (v2 @ r_l) * v2 if c2 > 1e-30 else r_l
    # r is now the normal transported back to sample 0: measure the twist
    r = r - (r @ tan[0]) * tan[0]
    r /= np.linalg.norm(r)
    b0 = np.cross(tan[0], n0)
    alpha = np.arctan2(r @ b0, r @ n0)  # transported = rotate(n0, alpha)
    # undo it progressively: rotate sample i by -alpha * i / N about its tangent
    ang = -alpha * np.arange(n_pts) / n_pts
    binormals = np.cross(tan, normals)
    ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
    nn = ca * normals + sa * binormals
    nn = _normalize(nn - np.sum(nn * tan, -1, keepdims=True) * tan)
    bb = np.cross(tan, nn)
    return nn, bb


def knot(
    *,
    p: int = 2,
    q: int = 3,
    segments: int = 552,
    sides: int = 48,
    major: float = 2.0,
    minor: float = 1.0,
    tube_radius: float = 0.4,
) -> tuple[np.ndarray, np.ndarray]:
    """The *Knot* scene: a closed tube swept along a ``(p, q)`` torus knot.

    The centreline is ``((major + minor cos qt) cos pt, (major + minor cos qt)
    sin pt, minor sin qt)``, ``t`` in ``[0, 2 pi)``; the default ``(2, 3)`` is a
    trefoil.  It is resampled at ``segments`` points equally spaced in arc
    length, and a circle of ``sides`` vertices of radius ``tube_radius`` is
    placed in the normal plane of each sample using a rotation-minimising
    (parallel-transport) frame whose closing twist is distributed evenly
    along the curve, so the tube is smooth and has no seam.

    With the defaults (``segments=552``, ``sides=48``, near-square quads) the
    mesh has exactly ``2 * segments * sides = 52,992`` triangles (the paper's
    count) and 26,496 vertices.  For the default trefoil the centreline
    strands stay at least 1.66 apart and the radius of curvature is at least
    1.43 (in the unscaled units of ``major``/``minor``), so a tube of radius
    0.4 neither self-intersects nor folds.  The mesh is then centred and scaled
    uniformly so that its largest half-extent is 0.95: its bounding box is about
    ``[-0.907, 0.907] x [-0.95, 0.95] x [-0.412, 0.412]``.

    Parameters
    ----------
    p, q : int, optional
        Torus-knot winding numbers (coprime for a knot; default trefoil 2, 3).
    segments : int, optional
        Rings along the curve (>= 3).
    sides : int, optional
        Vertices around each ring (>= 3).
    major, minor : float, optional
        Radii of the torus the knot winds on (``major > minor > 0``).
    tube_radius : float, optional
        Tube radius, in the same (unscaled) units as ``major``/``minor``.
        Must be below the minimum radius of curvature; keeping it below half
        the strand clearance (0.83 for the defaults) is the caller's job.

    Returns
    -------
    vertices : (V, 3) float64 ndarray
        Ring-major: vertex ``k * sides + j`` is vertex ``j`` of ring ``k``.
    faces : (F, 3) int64 ndarray
        A watertight, outward-oriented closed manifold (genus 1).  The result
        is deterministic.
    """
    if segments < 3 or sides < 3:
        raise ValueError("need segments >= 3 and sides >= 3")
    if not major > minor > 0:
        raise ValueError("need major > minor > 0")
    if tube_radius <= 0:
        raise ValueError("tube_radius must be positive")

    # arc-length reparameterisation from a dense polyline
    dense = max(64 * segments, 4096)
    td = np.linspace(0.0, 2.0 * np.pi, dense + 1)
    pd, _ = _torus_knot(td, p, q, major, minor)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pd, axis=0), axis=1))])
    s_target = cum[-1] * np.arange(segments) / segments
    t = np.interp(s_target, cum, td)
    pos, der = _torus_knot(t, p, q, major, minor)
    tan = _normalize(der)

    # curvature check (tube must not fold on the inside of bends)
    kappa = np.linalg.norm(np.diff(np.concatenate([tan, tan[:1]]), axis=0), axis=1) / (
        np.linalg.norm(np.diff(np.concatenate([pos, pos[:1]]), axis=0), axis=1)
    )
    if tube_radius * kappa.max() >= 1.0:
        raise ValueError("tube_radius exceeds the minimum radius of curvature")

    # initial normal: any unit vector orthogonal to the first tangent
    helper = np.array([0.0, 0.0, 1.0]) if abs(tan[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n0 = _normalize(helper - (helper @ tan[0]) * tan[0])
    nrm, bin_ = _rotation_minimizing_frame(pos, tan, n0)

    phi = 2.0 * np.pi * np.arange(sides) / sides
    cphi, sphi = np.cos(phi)[None, :, None], np.sin(phi)[None, :, None]
    ring = pos[:, None, :] + tube_radius * (cphi * nrm[:, None, :] + sphi * bin_[:, None, :])
    vertices = _fit(ring.reshape(-1, 3), 0.95)
    faces = _tube_faces(segments, sides, closed=True)
    return np.ascontiguousarray(vertices, dtype=np.float64), faces


# --------------------------------------------------------------------------
# (c) tree
# --------------------------------------------------------------------------

#: ``(H, W)`` of the RGBA texture returned by ``tree(return_texture=True)``.
TREE_TEXTURE_SIZE = (64, 64)
#: ``(u0, v0, u1, v1)`` UV rectangle holding the leaf silhouette (texel rows
#: 12..63).  Leaf quads map exactly onto it.  Alpha is 255 inside the leaf
#: shape and 0 outside.
LEAF_UV_BOX = (0.0, 0.0, 1.0, 52.0 / 64.0)
#: ``(u0, v0, u1, v1)`` UV rectangle of the fully opaque bark strip (texel
#: rows 0..7, all columns).  Branch-tube vertices get ``v`` strictly inside
#: ``[v0, v1]`` and any ``u`` in ``[0, 1)``.
BARK_UV_BOX = (0.0, 56.0 / 64.0, 1.0, 1.0)

# per-level branch parameters: children per branch (of the previous level),
# tube sides, tube segments, child/parent length ratio, child/parent radius
# ratio, branching angle range (degrees)
_TREE_LEVELS = (
    # children, sides, segments, length_ratio, radius_ratio, angle_lo, angle_hi
    (1, 16, 12, 1.0, 1.0, 0.0, 0.0),  # trunk
    (5, 12, 8, 0.62, 0.65, 35.0, 60.0),
    (4, 8, 6, 0.62, 0.70, 30.0, 55.0),
    (4, 8, 4, 0.62, 0.70, 30.0, 55.0),
    (4, 6, 3, 0.60, 0.70, 25.0, 50.0),
    (3, 6, 2, 0.60, 0.70, 25.0, 50.0),  # twigs: leaves grow here
)
_TREE_TRIANGLES = 607_608


def _tree_texture() -> np.ndarray:
    """64x64 RGBA texture: opaque bark strip on top, leaf silhouette below."""
    h, w = TREE_TEXTURE_SIZE
    tex = np.zeros((h, w, 4), dtype=np.uint8)
    rows = np.arange(h)[:, None]
    cols = np.arange(w)[None, :]
    # texel-centre uv
    u = (cols + 0.5) / w
    v = 1.0 - (rows + 0.5) / h
    # leaf-local coordinates: x across in [-1, 1], y from base (0) to tip (1)
    u0, v0, u1, v1 = LEAF_UV_BOX
    x = 2.0 * (u - u0) / (u1 - u0) - 1.0
    y = (v - v0) / (v1 - v0)
    in_box = (y >= 0.0) & (y <= 1.0)
    yc = np.clip(y, 0.0, 1.0)
    # pointed, slightly serrated leaf blade on a short stalk
    blade_y = np.clip((yc - 0.12) / 0.88, 0.0, 1.0)
    half_width = 0.92 * np.sin(np.pi * blade_y) ** 0.8 * (1.0 - 0.25 * blade_y)
    half_width = half_width * (1.0 - 0.06 * (np.cos(14.0 * np.pi * blade_y) > 0.3))
    blade = (np.abs(x) < half_width) & (yc > 0.12)
    stalk = (np.abs(x) < 0.07) & (yc <= 0.14)
    leaf = in_box & (blade | stalk)
    # colours: green leaf with a lighter midrib, brown bark; RGB is also set
    # where alpha is 0 (dark green) so bilinear filtering does not bleed black
    shade = 0.75 + 0.25 * (1.0 - np.abs(x))
    green = np.stack(
        [40 * shade, 120 * shade + 30, 30 * shade], -1
    ) * np.ones(leaf.shape + (1,))
    midrib = leaf & (np.abs(x) < 0.05)
    green[midrib] = (120.0, 190.0, 80.0)
    tex[..., :3] = np.clip(green, 0, 255).astype(np.uint8)
    tex[..., 3] = np.where(leaf, 255, 0).astype(np.uint8)
    bark_rows = v >= BARK_UV_BOX[1]
    bark = np.broadcast_to(bark_rows, (h, w))
    stripe = ((cols * 7 + rows * 3) % 11 < 4) * np.ones_like(rows)
    bark_rgb = np.stack(
        [95 - 15 * stripe, 62 - 10 * stripe, 35 - 6 * stripe], -1
    ).astype(np.uint8)
    tex[bark, :3] = bark_rgb[bark]
    tex[bark, 3] = 255
    return tex


def _random_perpendicular(d: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random unit vectors orthogonal to the unit vectors ``d`` (n, 3)."""
    a = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = _normalize(np.cross(d, a))
    e2 = np.cross(d, e1)
    ang = rng.uniform(0.0, 2.0 * np.pi, len(d))[:, None]
    return np.cos(ang) * e1 + np.sin(ang) * e2


@overload
def tree(*, seed: int = ..., target_triangles: int = ...,
         return_texture: Literal[False] = ...) -> tuple[np.ndarray, np.ndarray]: ...
@overload
def tree(*, seed: int = ..., target_triangles: int = ...,
         return_texture: Literal[True]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
@overload
def tree(*, seed: int = ..., target_triangles: int = ...,
         return_texture: bool = ...) -> tuple[np.ndarray, ...]: ...
def tree(
    *,
    seed: int = 0,
    target_triangles: int = _TREE_TRIANGLES,
    return_texture: bool = False,
) -> tuple[np.ndarray, ...]:
    """The *Tree* scene: a procedural tree with alpha-textured leaf quads.

    A tapered trunk branches recursively over five levels (5, 4, 4, 4 and 3
    children per branch: 1 + 5 + 20 + 80 + 320 + 960 = 1,386 branches); the
    first child of a branch continues it from its tip, the others sprout from
    its upper part at 25-60 degrees, with a golden-angle phyllotaxis, slight
    random bending and an upward tropism.  Every branch is an *open* tapered
    tube (16 to 6 sides, 12 to 2 segments depending on its level; 42,944
    triangles in all).  All remaining triangles are leaves: quads (two
    triangles, four unshared vertices each) scattered around the 960 twigs,
    facing away from the trunk.  Their count is chosen so the whole mesh has
    exactly ``target_triangles`` triangles -- by default the paper's 607,608,
    i.e. 282,332 leaves.

    The mesh is centred and scaled uniformly so that its largest half-extent
    is 0.95, i.e. it lies in ``[-0.95, 0.95]^3`` (z is up; the trunk foot is
    the bottom of the box; the tree is taller than wide, so z spans
    ``[-0.95, 0.95]``; for seed 0 the box is about
    ``[-0.627, 0.627] x [-0.528, 0.528] x [-0.95, 0.95]``).  Branch faces come first in ``faces``, then the
    leaf faces (two per leaf, consecutive).  The result is deterministic for a
    given ``seed`` (all randomness comes from ``np.random.default_rng(seed)``)
    and builds in a few tenths of a second.

    Texture (``return_texture=True``): a ``64 x 64`` RGBA ``uint8`` image
    (:data:`TREE_TEXTURE_SIZE`).  Row 0 is the *top* of the image; a point
    with texture coordinates ``(u, v)`` (``u`` right, ``v`` up) samples
    ``texture[floor((1 - v) * H), floor(u * W)]`` (indices clamped).  Layout:

    * rows 0-7 (``v`` in ``[0.875, 1]``, :data:`BARK_UV_BOX`): opaque brown
      bark over the full width.  Branch vertices have ``u = j / sides``
      around the tube and ``v`` in ``[0.89, 0.985]`` along it, so every point
      of a branch (even across the ``u`` wrap-around seam) samples alpha 255;
    * rows 8-11: fully transparent gap (keeps bilinear filtering from mixing
      bark into leaves);
    * rows 12-63 (``v`` in ``[0, 0.8125]``, :data:`LEAF_UV_BOX`): the leaf
      silhouette, a pointed blade on a short stalk, alpha 255 inside and 0
      outside (52% of the leaf rectangle is transparent).  Each leaf
      quad maps exactly onto this rectangle: base corners ``(0, 0)``,
      ``(1, 0)``, tip corners ``(1, 0.8125)``, ``(0, 0.8125)``.

    Parameters
    ----------
    seed : int, optional
        Seed of the random generator (default 0).
    target_triangles : int, optional
        Total triangle count; must be at least the branch triangle count
        (42,944).  Branch counts are even, so any even target is met exactly
        (an odd one is met to within one triangle, rounded down).
    return_texture : bool, optional
        Also return the per-vertex UVs and the RGBA texture.

    Returns
    -------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray
        Counter-clockwise seen from outside: branch tubes face outward, leaf
        quads face away from the trunk axis.
    uv : (V, 2) float64 ndarray
        Only with ``return_texture=True``.
    texture : (64, 64, 4) uint8 ndarray
        Only with ``return_texture=True``.
    """
    rng = np.random.default_rng(seed)
    golden = np.pi * (3.0 - np.sqrt(5.0))

    verts_parts: list[np.ndarray] = []
    uv_parts: list[np.ndarray] = []
    face_parts: list[np.ndarray] = []
    n_verts = 0

    bv0 = BARK_UV_BOX[1] + 0.015
    bv1 = BARK_UV_BOX[3] - 0.015

    # level-0 state (trunk)
    start = np.array([[0.0, 0.0, 0.0]])
    direction = np.array([[0.0, 0.0, 1.0]])
    length = np.array([1.0])
    radius = np.array([0.07])
    bend = np.zeros((1, 3))

    def curve(st, di, le, be, s):
        """Points (n, m, 3) and unit tangents at parameters s (m,)."""
        s = s[None, :, None]
        pts = st[:, None, :] + le[:, None, None] * (di[:, None, :] * s + be[:, None, :] * s**2)
        tng = _normalize(di[:, None, :] + 2.0 * be[:, None, :] * s)
        return pts, tng

    twigs: tuple[np.ndarray, ...] | None = None   # the last level's branches
    for level, (children, sides, segs, lratio, rratio, alo, ahi) in enumerate(_TREE_LEVELS):
        if level > 0:
            # ---- spawn `children` children on each parent (vectorised)
            n_par = len(start)
            par = np.repeat(np.arange(n_par), children)
            which = np.tile(np.arange(children), n_par)
            apical = which == 0
            s_at = np.where(
                apical,
                1.0,
                rng.uniform(0.35, 0.95, len(par)) if level > 1 else rng.uniform(0.45, 0.95, len(par)),
            )
            # position / tangent at s_at for each child (per-child s)
            ss = s_at[:, None]
            pos = start[par] + length[par][:, None] * (direction[par] * ss + bend[par] * ss**2)
            tan = _normalize(direction[par] + 2.0 * bend[par] * ss)
            # lateral directions: golden-angle azimuth around the parent tangent
            a = np.where(np.abs(tan[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
            e1 = _normalize(np.cross(tan, a))
            e2 = np.cross(tan, e1)
            az = golden * (which + 3 * par) + rng.uniform(-0.3, 0.3, len(par))
            side = np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2
            angle = np.where(
                apical,
                np.radians(rng.uniform(5.0, 20.0, len(par))),
                np.radians(rng.uniform(alo, ahi, len(par))),
            )[:, None]
            d = np.cos(angle) * tan + np.sin(angle) * side
            d = _normalize(d + np.array([0.0, 0.0, 0.18 if level < 4 else 0.08]))
            lat_scale = np.where(apical, 0.85, 1.0 - 0.35 * s_at)
            new_len = length[par] * lratio * lat_scale * rng.uniform(0.85, 1.15, len(par))
            # radius of the parent at s_at, times a ratio
            par_r = radius[par] * (1.0 - 0.4 * s_at)
            new_rad = np.where(apical, par_r, par_r * rratio)
            start, direction, length, radius = pos, d, new_len, new_rad
            bend = 0.12 * _random_perpendicular(direction, rng) * rng.uniform(0.3, 1.0, len(par))[:, None]

        # ---- tube geometry of this level (vectorised over branches)
        n_br = len(start)
        s = np.linspace(0.0, 1.0, segs + 1)
        pts, tng = curve(start, direction, length, bend, s)  # (n, m, 3)
        ref = _random_perpendicular(direction, rng)  # (n, 3) perpendicular to axis
        nrm = ref[:, None, :] - np.sum(ref[:, None, :] * tng, -1, keepdims=True) * tng
        nrm = _normalize(nrm)
        bin_ = np.cross(tng, nrm)
        rr = radius[:, None] * (1.0 - 0.4 * s[None, :])  # taper to 60 %
        phi = 2.0 * np.pi * np.arange(sides) / sides
        cp, sp = np.cos(phi), np.sin(phi)
        ring = pts[:, :, None, :] + rr[:, :, None, None] * (
            cp[None, None, :, None] * nrm[:, :, None, :] + sp[None, None, :, None] * bin_[:, :, None, :]
        )  # (n, m, sides, 3)
        per_branch = (segs + 1) * sides
        verts_parts.append(ring.reshape(-1, 3))
        uu = np.broadcast_to((np.arange(sides) / sides)[None, :], (segs + 1, sides))
        vv = np.broadcast_to((bv0 + (bv1 - bv0) * s)[:, None], (segs + 1, sides))
        uv_one = np.stack([uu, vv], -1).reshape(-1, 2)
        uv_parts.append(np.tile(uv_one, (n_br, 1)))
        tf = _tube_faces(segs + 1, sides, closed=False)
        offs = n_verts + per_branch * np.arange(n_br, dtype=np.int64)
        face_parts.append((tf[None, :, :] + offs[:, None, None]).reshape(-1, 3))
        n_verts += per_branch * n_br
        twigs = (start, direction, length, bend, radius)

    branch_tris = sum(len(f) for f in face_parts)
    if target_triangles < branch_tris:
        raise ValueError(f"target_triangles must be >= {branch_tris} (branch triangles)")
    n_leaves = (target_triangles - branch_tris) // 2

    # ---- leaves around the twigs (fully vectorised)
    assert twigs is not None   # _TREE_LEVELS is not empty
    t_start, t_dir, t_len, t_bend, _ = twigs
    n_twig = len(t_start)
    counts = np.full(n_twig, n_leaves // n_twig)
    counts[: n_leaves % n_twig] += 1
    owner = np.repeat(np.arange(n_twig), counts)
    sl = rng.uniform(0.0, 1.0, n_leaves)[:, None]
    anchor = t_start[owner] + t_len[owner][:, None] * (t_dir[owner] * sl + t_bend[owner] * sl**2)
    # scatter in a small cloud around the twig (leaves on tiny petioles)
    scatter = rng.normal(0.0, 1.0, (n_leaves, 3))
    anchor = anchor + scatter * (0.35 * t_len[owner])[:, None]
    # leaf axis: away from the twig, drooping a little
    ldir = _normalize(t_dir[owner] + 0.9 * rng.normal(0.0, 1.0, (n_leaves, 3)) + [0.0, 0.0, -0.35])
    # leaf normal: away from the trunk axis (z), randomised, orthogonal to ldir
    radial = anchor * np.array([1.0, 1.0, 0.0])
    radial = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    nrm = radial + [0.0, 0.0, 0.5] + 0.6 * rng.normal(0.0, 1.0, (n_leaves, 3))
    nrm = nrm - np.sum(nrm * ldir, -1, keepdims=True) * ldir
    bad = np.linalg.norm(nrm, axis=1) < 1e-6
    if bad.any():  # practically never; pick any perpendicular
        nrm[bad] = np.cross(ldir[bad], [0.3, 0.5, 0.8])
    nrm = _normalize(nrm)
    side = np.cross(ldir, nrm)  # side x ldir == nrm, so (base-left, base-right, tip) is CCW
    leaf_len = rng.uniform(0.045, 0.07, n_leaves)[:, None]
    leaf_w = leaf_len * rng.uniform(0.55, 0.75, n_leaves)[:, None]
    hw = 0.5 * leaf_w * side
    tip = anchor + leaf_len * ldir
    quad = np.stack([anchor - hw, anchor + hw, tip + hw, tip - hw], 1)  # (L, 4, 3)
    verts_parts.append(quad.reshape(-1, 3))
    u0, v0, u1, v1 = LEAF_UV_BOX
    leaf_uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
    uv_parts.append(np.tile(leaf_uv, (n_leaves, 1)))
    base = n_verts + 4 * np.arange(n_leaves, dtype=np.int64)[:, None, None]
    local = np.array([[[0, 1, 2], [0, 2, 3]]], dtype=np.int64)
    face_parts.append((base + local).reshape(-1, 3))

    vertices = _fit(np.concatenate(verts_parts), 0.95)
    faces = np.ascontiguousarray(np.concatenate(face_parts))
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if not return_texture:
        return vertices, faces
    uv = np.ascontiguousarray(np.concatenate(uv_parts), dtype=np.float64)
    return vertices, faces, uv, _tree_texture()


# --------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------

#: The scene generators by name: what :func:`load` builds.
SCENES: dict[str, Callable[[], tuple[np.ndarray, ...]]] = {"spheres": spheres, "knot": knot,
                                                          "tree": tree}


def load(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Build a scene by name with its default parameters.

    Parameters
    ----------
    name : str
        One of ``"spheres"``, ``"knot"``, ``"tree"`` (keys of :data:`SCENES`).

    Returns
    -------
    vertices : (V, 3) float64 ndarray
    faces : (F, 3) int64 ndarray

    Raises
    ------
    ValueError
        If ``name`` is not a known scene; the message lists the valid names.
    """
    try:
        fn = SCENES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown scene {name!r}; valid names are: {', '.join(sorted(SCENES))}"
        ) from None
    out = fn()
    return out[0], out[1]
