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
voxels reach sqrt(1.5) voxels from it with the paper's sampled voxels, the
default, sqrt(3) with conservative ones); occluders closer than that are
missed, so contact darkening thinner than the bias is lost, and the voxels'
fatness adds occlusion.  :func:`compare_with_embree` measures both against
exact triangle ray tracing of the same segments (from the true surface
point), as the agreement fraction of the ray answers.

:class:`AOScene` keeps everything resident for a sequence of frames (the
same pipeline as the shadows: a raster, a setup, the rays, the colours); the
directions are generated in the kernel from the pixel's jitter
(:func:`hemisphere_directions` gives the same ones for given normals).

:func:`render_grid_ao` shades :func:`hivox.rendering.preview.render`'s picture of a grid by the
same estimate (``hivox render --ao``), the grid being both what is seen and
what occludes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal, overload

import numpy as np

from .. import _devices
from .._inputs import as_points
from .._typing import (ArrayLike, Axis, Device, Ground, Mesh, Method, NDArray, PathLike,
                       Pyramid, Resolution)
from .camera import Camera
from .shadows import DEFAULT_METHOD, VoxelScene

if TYPE_CHECKING:
    from ..grid import BitGrid
    from ..hierarchy import Hierarchy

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


def _sample_params(rays):
    """The shading parameters' sample grid for ``rays`` per point (the rest
    unused by the sampling)."""
    from .shadows import strata
    p = np.zeros(12)
    p[3], p[4] = strata(rays)
    p[9], p[10] = 1.0 / p[3], 1.0 / p[4]
    return p


def hemisphere_directions(normals: ArrayLike, rays: int, seed: int = 0) -> NDArray[np.float64]:
    """(P * rays, 3) cosine-weighted unit directions around each normal,
    ``rays`` per normal (rows ``p * rays .. p * rays + rays - 1``): the AO
    renderer's own sampling (:mod:`hivox._kernels.vbuffer`), point p
    jittered as pixel p: a stratified grid of the unit square, each point
    jittered by the R2 sequence rotated per point (``seed``), mapped by
    Malley's method into the tangent frame of Duff et al. (2017)."""
    rays = _check_rays(rays)
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    return _devices.backend("cpu").trace.hemisphere(_sample_params(rays), int(seed), n, rays)


def ao_segments(points: ArrayLike, normals: ArrayLike, *, rays: int = 16,
                max_distance: float = 1.0, offset: float = 0.0, seed: int = 0
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(starts, ends) of the AO segments: from ``points + offset * normals``
    along :func:`hemisphere_directions`, ``max_distance`` long."""
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    d = hemisphere_directions(n, rays, seed)
    starts = np.repeat(p + offset * n, rays, axis=0)
    return starts, starts + max_distance * d


def occlusion(h: BitGrid | Hierarchy, points: ArrayLike, normals: ArrayLike, *, rays: int = 16,
              max_distance: float = 1.0, bias: float = 2.0, seed: int = 0,
              device: Device | None = None) -> NDArray[np.float64]:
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


def _max_distance(bounds, max_distance):
    if max_distance is None:
        radius = 0.5 * float(np.linalg.norm(bounds[1] - bounds[0])) or 1.0
        return DEFAULT_RADIUS * radius
    return _check_distance(max_distance, "max_distance")


class AOScene(VoxelScene):
    """Ambient occlusion, resident for a sequence of frames (see
    :class:`hivox.rendering.shadows.VoxelScene`: ``set_camera``,
    ``update_mesh``, ``draw``): per covered pixel, ``rays`` cosine-weighted
    hemisphere segments of ``max_distance`` from the surface point pushed
    ``bias`` voxels along the camera-facing normal; the pixel is albedo x
    the fraction that escape.  :func:`ambient_occlusion` is
    ``AOScene(...).render(rays)``."""

    STATE = "AO_STATE"
    PASS = "ao"

    def __init__(self, mesh_or_scene: Mesh, *, max_distance: float | None = None,
                 **kw: Any) -> None:
        super().__init__(mesh_or_scene, **kw)
        self.max_distance = _max_distance(self.bounds, max_distance)
        self.params_arr[11] = self.max_distance
        self._upload_consts()

    def _pass(self, rays, seed, chunks, launch):
        return self.backend.trace.ao_frame(
            self.buffers, self._slot, self.pyramid, self.d_cam, self.d_verts, self.d_faces,
            self.d_uv, self.d_texture, self.d_colours, self.d_params, self.width, self.height,
            rays, seed, chunks=chunks, **launch)

    def ao_rays(self, keys: Any, rays: int, seed: int = 0,
                pixels: ArrayLike | None = None) -> tuple[NDArray[Any], ...]:
        """The renderer's own AO segments for covered ``pixels`` (flat
        indices; default all covered): ``(pixels, points, normals, starts,
        ends)``, ``rays`` rows per pixel; points and normals in world units,
        starts (biased) and ends in the occluder grid's units, bit for bit
        what the renderer traces (query them with ``self.unit_grid()``)."""
        from .._kernels.vbuffer import EMPTY_KEY
        keys = self.host_keys(keys)
        if pixels is None:
            pixels = np.flatnonzero(keys != EMPTY_KEY)
        pixels = np.ascontiguousarray(pixels, np.int64)
        o, h = self.pyramid_placement()
        out = _devices.backend("cpu").trace.ao_rays(
            self.cam, self.verts, self.faces, self.uv, self.texture, self.colours, keys,
            self.params(rays), o, h, self.width, self.height, _check_rays(rays), int(seed),
            pixels)
        return (pixels,) + out

    def render(self, rays: int = 16, seed: int = 0,
               progress: bool = False) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(image (H, W, 3) float32, ambient visibility (H, W) float32, -1 off
        the surfaces) on the host."""
        return self._frame(_check_rays(rays), seed, progress)


@overload
def ambient_occlusion(mesh_or_scene: Mesh, *, rays: int = ..., max_distance: float | None = ...,
                      resolution: Resolution = ..., method: Method = ...,
                      bias: float | None = ..., device: Device = ...,
                      image_size: Sequence[int] = ..., seed: int = ...,
                      ground: Ground = ..., camera: Camera | None = ...,
                      grid: BitGrid | Hierarchy | None = ..., output: PathLike | None = ...,
                      return_info: Literal[False] = ..., up: Axis = ..., **shading: Any
                      ) -> NDArray[np.float32]: ...
@overload
def ambient_occlusion(mesh_or_scene: Mesh, *, rays: int = ..., max_distance: float | None = ...,
                      resolution: Resolution = ..., method: Method = ...,
                      bias: float | None = ..., device: Device = ...,
                      image_size: Sequence[int] = ..., seed: int = ...,
                      ground: Ground = ..., camera: Camera | None = ...,
                      grid: BitGrid | Hierarchy | None = ..., output: PathLike | None = ...,
                      return_info: Literal[True], up: Axis = ..., **shading: Any
                      ) -> tuple[NDArray[np.float32], dict[str, Any]]: ...
@overload
def ambient_occlusion(mesh_or_scene: Mesh, *, rays: int = ..., max_distance: float | None = ...,
                      resolution: Resolution = ..., method: Method = ...,
                      bias: float | None = ..., device: Device = ...,
                      image_size: Sequence[int] = ..., seed: int = ...,
                      ground: Ground = ..., camera: Camera | None = ...,
                      grid: BitGrid | Hierarchy | None = ..., output: PathLike | None = ...,
                      return_info: bool = ..., up: Axis = ..., **shading: Any
                      ) -> (NDArray[np.float32]
                          | tuple[NDArray[np.float32], dict[str, Any]]): ...
def ambient_occlusion(mesh_or_scene: Mesh, *, rays: int = 16, max_distance: float | None = None,
                      resolution: Resolution = 128, method: Method = DEFAULT_METHOD,
                      bias: float | None = None, device: Device = "cpu",
                      image_size: Sequence[int] = DEFAULT_IMAGE_SIZE, seed: int = 0,
                      ground: Ground = True, camera: Camera | None = None,
                      grid: BitGrid | Hierarchy | None = None, output: PathLike | None = None,
                      return_info: bool = False, up: Axis = "z", **shading: Any
                      ) -> (NDArray[np.float32]
                          | tuple[NDArray[np.float32], dict[str, Any]]):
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
        As in :func:`hivox.render_shadows` (``bias`` in voxels; the same
        defaults: the paper's voxels, 1.25 voxels).
    output : path, optional
        Also write the image as an 8-bit sRGB PNG (atomically).
    return_info : bool
        Also return a dict: ``ao`` (H, W) ambient visibility (-1 off the
        surfaces), ``rays`` traced, ``seconds`` per pass, ``grid``, ``scene``.
    **shading
        ``colour``, ``ground_colour``, ``background`` (as the shadow renderer).

    Returns
    -------
    image : (H, W, 3) float32 ndarray
        Linear RGB: albedo x ambient visibility; the background elsewhere.
    """
    from .shadows import write_png
    rays = _check_rays(rays)
    t0 = time.perf_counter()
    scene = AOScene(mesh_or_scene, max_distance=max_distance, resolution=resolution,
                    method=method, bias=bias, device=device, image_size=image_size,
                    ground=ground, camera=camera, grid=grid, up=up, **shading)
    image, ao = scene.render(rays, seed)
    seconds = dict(scene.seconds)
    seconds["total"] = time.perf_counter() - t0
    if output is not None:
        write_png(output, image)
    if not return_info:
        return image
    covered = int(np.count_nonzero(ao >= 0))
    return image, dict(ao=ao, rays=covered * rays, pixels=covered,
                       max_distance=scene.max_distance, seconds=seconds, grid=scene.grid,
                       scene=scene)


def compare_with_embree(mesh_or_scene: Mesh, *, rays: int = 16, max_distance: float | None = None,
                        resolution: Resolution = 128, method: Method = DEFAULT_METHOD,
                        bias: float | None = None, device: Device = "cpu",
                        image_size: Sequence[int] = DEFAULT_IMAGE_SIZE, seed: int = 0,
                        max_pixels: int | None = None, eps: float = 1e-5,
                        scene: AOScene | None = None, **kw: Any) -> dict[str, Any]:
    """Accuracy of the voxel AO against exact triangle ray tracing (Embree)
    of the SAME rays: the renderer's own segments (``AOScene.ao_rays``),
    started at the true surface point pushed off by ``eps`` x the scene
    radius instead of the ``bias`` voxels, to the same end points.

    Returns a dict: ``agreement`` (fraction of rays whose occluded / free
    answers agree), ``voxel_only`` (occluded by voxels only: fatness),
    ``exact_only`` (occluded by triangles only: closer than the bias, or
    thin parts), ``ao_mae`` (mean absolute difference of the per-pixel
    ambient visibility), ``rays``, ``pixels``, ``max_distance``.
    """
    from .. import trace
    from .._kernels.vbuffer import EMPTY_KEY
    from .shadows import embree_occluded
    rays = _check_rays(rays)
    if scene is None:
        scene = AOScene(mesh_or_scene, max_distance=max_distance, resolution=resolution,
                        method=method, bias=bias, device=device, image_size=image_size, **kw)
    keys = scene.host_keys(scene.rasterize())
    pixels = np.flatnonzero(keys != EMPTY_KEY)
    if max_pixels is not None and pixels.size > max_pixels:
        pixels = pixels[np.linspace(0, pixels.size - 1, int(max_pixels)).astype(np.int64)]
    md = scene.max_distance
    if pixels.size == 0:
        return dict(agreement=1.0, voxel_only=0.0, exact_only=0.0, ao_mae=0.0, rays=0, pixels=0,
                    max_distance=md)
    pixels, points, normals, starts, ends = scene.ao_rays(keys, rays, seed, pixels)
    vox = trace.occluded(scene.unit_grid(), starts, ends, device=scene.device,
                         traversal=scene.traversal)
    o, h = scene.pyramid_placement()
    radius = 0.5 * float(np.linalg.norm(scene.bounds[1] - scene.bounds[0]))
    n_obj = scene.n_object
    textured = scene.n_alpha > 0
    ex = embree_occluded(scene.verts, scene.faces[:n_obj], points + eps * radius * normals,
                         o + ends * h, uv=scene.uv[:n_obj] if textured else None,
                         alpha=scene.alpha if textured else None, threshold=scene.alpha_threshold)
    ao_v = 1.0 - vox.reshape(-1, rays).mean(axis=1)
    ao_e = 1.0 - ex.reshape(-1, rays).mean(axis=1)
    return dict(agreement=float(np.mean(vox == ex)), voxel_only=float(np.mean(vox & ~ex)),
                exact_only=float(np.mean(ex & ~vox)), ao_mae=float(np.mean(np.abs(ao_v - ao_e))),
                rays=int(len(starts)), pixels=int(len(pixels)), max_distance=md,
                ao_voxels=ao_v, ao_exact=ao_e, pixel_index=pixels, scene=scene)


def render_grid_ao(grid: BitGrid, *, rays: int = 16, max_distance: float | None = None,
                   bias: float = 1e-3, strength: float = 0.85, seed: int = 0,
                   azimuth: float | None = None, elevation: float | None = None,
                   size: int | Sequence[int] = 512, up: Axis = "z", level: int | None = None,
                   pyramid: Pyramid = "octree", color: Sequence[float] | None = None,
                   background: Sequence[int] | None = None, margin: float = 0.05
                   ) -> NDArray[np.uint8]:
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


__all__ = ["ambient_occlusion", "AOScene", "occlusion", "compare_with_embree", "render_grid_ao",
           "hemisphere_directions", "ao_segments"]
