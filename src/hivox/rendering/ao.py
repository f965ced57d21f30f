"""Ambient occlusion through the voxel hierarchy (paper section 3.2:
"visibility computations in our structure can be used to accelerate ...
ambient occlusion").

Per visible pixel (the shadow renderer's visibility buffer, :mod:`hivox.rendering.shadows`)
``rays`` cosine-weighted directions of the hemisphere around the surface
normal (stratified and jittered with ``seed``) become segments of length
``max_distance``, answered by :func:`hivox.occluded`; the ambient visibility
of the pixel is the fraction that escape (1: open sky, 0: fully occluded).
With cosine weighting this fraction is the Monte Carlo estimate of the
cosine-weighted visibility integral, so no further weights are needed.

Segments start ``bias`` voxels off the surface along the normal, for the
reason :mod:`hivox.rendering.shadows` gives ("Self-shadowing": a surface's own
conservative voxels reach sqrt(3) voxels from it); occluders closer than
that are missed, so contact darkening thinner than the bias is lost, and the
voxels' fatness adds occlusion.  :func:`compare_with_embree` measures both
against exact triangle ray tracing of the same segments (from the true
surface point), as the agreement fraction of the ray answers.

:func:`render_grid_ao` shades :func:`hivox.rendering.preview.render`'s picture of a grid by the
same estimate (``hivox render --ao``), the grid being both what is seen and
what occludes.
"""

import math
import time

import numpy as np

from .. import _devices
from .._inputs import as_points

DEFAULT_IMAGE_SIZE = (1024, 768)
DEFAULT_RADIUS = 0.5           # max_distance default: this fraction of the bounding radius


def _check_rays(rays):
    if isinstance(rays, bool) or not isinstance(rays, (int, np.integer)) or not 1 <= rays <= 4096:
        raise ValueError(f"`rays` must be an integer from 1 to 4096, got {rays!r}")
    return int(rays)


def _check_distance(value, name):
    try:
        d = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a number, got {value!r}") from None
    if not (d > 0 and math.isfinite(d)):
        raise ValueError(f"`{name}` must be positive and finite, got {value!r}")
    return d


def tangent_frames(normals):
    """Two unit tangents per unit normal, (t, b, n) right-handed
    (Duff et al. 2017, branchless and continuous except at n_z = -1 exactly)."""
    n = np.asarray(normals, np.float64)
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bt = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bt


def hemisphere_directions(normals, rays, seed=0):
    """(P * rays, 3) cosine-weighted unit directions around each normal,
    ``rays`` per normal (rows ``p * rays .. p * rays + rays - 1``), from a
    jittered stratified grid of the unit square (Malley's method)."""
    from .shadows import strata
    rays = _check_rays(rays)
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    P = n.shape[0]
    sx, sy = strata(rays)
    cell = np.arange(rays)
    cx, cy = cell % sx, cell // sx
    rng = np.random.default_rng(seed)
    jitter = rng.random((P, rays, 2))
    u1 = (cx[None, :] + jitter[..., 0]) / sx
    u2 = (cy[None, :] + jitter[..., 1]) / sy
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    lx, ly, lz = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - u1))
    t, b = tangent_frames(n)
    d = lx[..., None] * t[:, None, :] + ly[..., None] * b[:, None, :] + lz[..., None] * n[:, None, :]
    return d.reshape(-1, 3)


def ao_segments(points, normals, *, rays=16, max_distance=1.0, offset=0.0, seed=0):
    """(starts, ends) of the AO segments: from ``points + offset * normals``
    along :func:`hemisphere_directions`, ``max_distance`` long."""
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    d = hemisphere_directions(n, rays, seed)
    starts = np.repeat(p + offset * n, rays, axis=0)
    return starts, starts + max_distance * d


def occlusion(h, points, normals, *, rays=16, max_distance=1.0, bias=2.0, seed=0, device=None):
    """Ambient visibility (fraction of escaping rays, in [0, 1]) at surface
    points with unit normals (both (P, 3), world units), through the grid or
    hierarchy ``h``; segments start ``bias`` voxels off the surface."""
    from .. import trace
    hh = trace.as_hierarchy(h)
    p = as_points(points, "points")
    n = as_points(normals, "normals")
    if p.shape != n.shape:
        raise ValueError(f"`points` and `normals` must have the same shape, got {p.shape} and {n.shape}")
    rays = _check_rays(rays)
    md = _check_distance(max_distance, "max_distance")
    if not (float(bias) >= 0 and math.isfinite(float(bias))):
        raise ValueError(f"`bias` must be a finite number of voxels >= 0, got {bias!r}")
    if p.shape[0] == 0:
        return np.zeros(0)
    voxel = float(np.max(hh.grid.pitch))
    starts, ends = ao_segments(p, n, rays=rays, max_distance=md, offset=float(bias) * voxel,
                               seed=seed)
    occ = trace.occluded(hh, starts, ends, device=device)
    return 1.0 - occ.reshape(-1, rays).mean(axis=1)


def _scene(mesh_or_scene, scene, **kw):
    from .shadows import ShadowScene
    if scene is not None:
        return scene
    kw["ambient"] = 1.0        # compose() then gives the albedo, shaded by AO below
    return ShadowScene(mesh_or_scene, **kw)


def _visible_surface(scene, seed, max_pixels=None):
    """Covered pixels of the visibility buffer, their surface points and
    (camera-facing) normals, reusing the shadow renderer's own pass."""
    from .._kernels.vbuffer import EMPTY_KEY
    keys = scene.host_keys(scene.rasterize())
    pixels = np.flatnonzero(keys != EMPTY_KEY)
    if max_pixels is not None and pixels.size > max_pixels:
        pixels = pixels[np.linspace(0, pixels.size - 1, int(max_pixels)).astype(np.int64)]
    rows = scene.shadow_rays(keys, 1, seed, pixels)   # (pixels, points, normals, ...), world
    return keys, rows[0], rows[1], rows[2]


def _max_distance(scene, max_distance):
    if max_distance is None:
        radius = 0.5 * float(np.linalg.norm(scene.bounds[1] - scene.bounds[0])) or 1.0
        return DEFAULT_RADIUS * radius
    return _check_distance(max_distance, "max_distance")


def ambient_occlusion(mesh_or_scene, *, rays=16, max_distance=None, resolution=128,
                      method="conservative", bias=2.0, device="cpu",
                      image_size=DEFAULT_IMAGE_SIZE, seed=0, ground=True, camera=None, grid=None,
                      output=None, return_info=False, up="z", **shading):
    """Render the ambient occlusion of a mesh through its voxel hierarchy.

    Parameters
    ----------
    mesh_or_scene : str, path, mesh, (V, F) or (V, F, uv, texture)
        As in :func:`hivox.render_shadows` (a paper scene name, a file, ...).
    rays : int
        Hemisphere rays per pixel, 1 to 4096.
    max_distance : float, optional
        Length of the rays (world units); default half the object's
        bounding radius.
    resolution, method, bias, device, image_size, seed, ground, camera, grid, up
        As in :func:`hivox.render_shadows` (``bias`` in voxels).
    output : path, optional
        Also write the image as an 8-bit sRGB PNG (atomically).
    return_info : bool
        Also return a dict: ``ao`` (H, W) ambient visibility (-1 off the
        surfaces), ``rays`` traced, ``seconds`` per pass, ``scene``.
    **shading
        ``colour``, ``ground_colour``, ``background`` (as the shadow renderer).

    Returns
    -------
    image : (H, W, 3) float32 ndarray
        Linear RGB: albedo x ambient visibility; the background elsewhere.
    """
    from .. import trace
    from .shadows import write_png
    rays = _check_rays(rays)
    device = _devices.normalize(device)
    t0 = time.perf_counter()
    scene = _scene(mesh_or_scene, None, resolution=resolution, method=method, bias=bias,
                   device=device, image_size=image_size, ground=ground, camera=camera, grid=grid,
                   up=up, **shading)
    md = _max_distance(scene, max_distance)
    seconds = dict(scene.seconds)
    t1 = time.perf_counter()
    keys, pixels, points, normals = _visible_surface(scene, seed)
    seconds["vbuffer"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    starts, ends = ao_segments(points, normals, rays=rays, max_distance=md,
                               offset=scene.bias_world, seed=seed)
    occ = trace.occluded(scene.grid, starts, ends, device=device) if len(starts) else np.zeros(0, bool)
    ao = 1.0 - occ.reshape(-1, rays).mean(axis=1) if len(pixels) else np.zeros(0)
    seconds["ao"] = time.perf_counter() - t1
    albedo = scene.compose(keys, np.ones(keys.shape[0], np.float32)).reshape(-1, 3)
    factor = np.ones(keys.shape[0], np.float32)
    factor[pixels] = ao
    image = (albedo * factor[:, None]).reshape(scene.height, scene.width, 3).astype(np.float32)
    seconds["total"] = time.perf_counter() - t0
    if output is not None:
        write_png(output, image)
    if not return_info:
        return image
    ao_map = np.full(keys.shape[0], -1.0, np.float32)
    ao_map[pixels] = ao
    return image, dict(ao=ao_map.reshape(scene.height, scene.width), rays=int(len(starts)),
                       pixels=int(len(pixels)), max_distance=md, seconds=seconds, scene=scene)


def compare_with_embree(mesh_or_scene, *, rays=16, max_distance=None, resolution=128,
                        method="conservative", bias=2.0, device="cpu",
                        image_size=DEFAULT_IMAGE_SIZE, seed=0, max_pixels=None, eps=1e-5,
                        scene=None, **kw):
    """Accuracy of the voxel AO against exact triangle ray tracing (Embree)
    of the SAME rays: same directions and end points, started at the true
    surface point pushed off by ``eps`` x the scene radius instead of the
    ``bias`` voxels.

    Returns a dict: ``agreement`` (fraction of rays whose occluded / free
    answers agree), ``voxel_only`` (occluded by voxels only: fatness),
    ``exact_only`` (occluded by triangles only: closer than the bias, or
    thin parts), ``ao_mae`` (mean absolute difference of the per-pixel
    ambient visibility), ``rays``, ``pixels``, ``max_distance``.
    """
    from .. import trace
    from .shadows import embree_occluded
    rays = _check_rays(rays)
    scene = _scene(mesh_or_scene, scene, resolution=resolution, method=method, bias=bias,
                   device=_devices.normalize(device), image_size=image_size, **kw)
    md = _max_distance(scene, max_distance)
    keys, pixels, points, normals = _visible_surface(scene, seed, max_pixels)
    starts, ends = ao_segments(points, normals, rays=rays, max_distance=md,
                               offset=scene.bias_world, seed=seed)
    if len(starts) == 0:
        return dict(agreement=1.0, voxel_only=0.0, exact_only=0.0, ao_mae=0.0, rays=0, pixels=0,
                    max_distance=md)
    vox = trace.occluded(scene.grid, starts, ends, device=scene.device)
    radius = 0.5 * float(np.linalg.norm(scene.bounds[1] - scene.bounds[0]))
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    exact_starts = np.repeat(points + eps * radius * n, rays, axis=0)
    n_obj = scene.n_object
    textured = scene.n_alpha > 0
    ex = embree_occluded(scene.verts, scene.faces[:n_obj], exact_starts, ends,
                         uv=scene.uv[:n_obj] if textured else None,
                         alpha=scene.alpha if textured else None, threshold=scene.alpha_threshold)
    ao_v = 1.0 - vox.reshape(-1, rays).mean(axis=1)
    ao_e = 1.0 - ex.reshape(-1, rays).mean(axis=1)
    return dict(agreement=float(np.mean(vox == ex)), voxel_only=float(np.mean(vox & ~ex)),
                exact_only=float(np.mean(ex & ~vox)), ao_mae=float(np.mean(np.abs(ao_v - ao_e))),
                rays=int(len(starts)), pixels=int(len(pixels)), max_distance=md,
                ao_voxels=ao_v, ao_exact=ao_e, pixel_index=pixels, scene=scene)


def render_grid_ao(grid, *, rays=16, max_distance=None, bias=1e-3, strength=0.85, seed=0,
                   azimuth=None, elevation=None, size=512, up="z", level=None, pyramid="octree",
                   color=None, background=None, margin=0.05):
    """:func:`hivox.rendering.preview.render`'s traced picture of ``grid``, darkened by ambient
    occlusion: each visible voxel face's point casts ``rays`` hemisphere
    segments (``max_distance`` default: 8 voxels) through the grid itself;
    the pixel is scaled by ``1 - strength * (1 - visibility)``.  The
    surface is the voxel faces, so a tiny ``bias`` (voxels) suffices.

    Returns a (height, width, 3) uint8 image.
    """
    from . import preview
    rays = _check_rays(rays)
    if not 0.0 <= float(strength) <= 1.0:
        raise ValueError(f"`strength` must be in [0, 1], got {strength!r}")
    fr = preview.frame(grid, azimuth=azimuth, elevation=elevation, size=size, up=up,
                       level=level, pyramid=pyramid, method="trace",
                       color=preview.DEFAULT_COLOR if color is None else color,
                       background=preview.BACKGROUND if background is None else background,
                       margin=margin)
    g, img, face, depth, w, h = fr.grid, fr.image, fr.face, fr.depth, fr.width, fr.height
    origins, view = fr.origins, fr.view
    md = 8.0 * float(np.max(g.pitch)) if max_distance is None else _check_distance(
        max_distance, "max_distance")
    hit = np.flatnonzero(face >= 0)
    if hit.size:
        normals = np.zeros((hit.size, 3))
        axis = face[hit].astype(np.int64) // 2
        normals[np.arange(hit.size), axis] = np.where(face[hit] % 2 == 1, 1.0, -1.0)
        points = origins[hit] + depth[hit, None] * view
        vis = occlusion(g, points, normals, rays=rays, max_distance=md, bias=bias, seed=seed)
        k = 1.0 - float(strength) * (1.0 - vis)
        flat = img.reshape(-1, 3).astype(np.float64)
        flat[hit] *= k[:, None]
        img = np.clip(flat + 0.5, 0, 255).astype(np.uint8).reshape(h, w, 3)
    return img


__all__ = ["ambient_occlusion", "occlusion", "compare_with_embree", "render_grid_ao",
           "hemisphere_directions", "ao_segments"]
