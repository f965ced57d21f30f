"""Ray-traced soft shadows through the voxel hierarchy (paper section 3.1).

A frame is three passes, all on ``device``:

1. voxelize the occluders (``hivox.voxelize``) and pack the xy-mip pyramid;
2. primary visibility: rasterize every triangle into a VISIBILITY BUFFER,
   one key per pixel holding the nearest triangle (and its depth), by a
   closed ray-triangle test at each pixel centre of the triangle's screen
   box and an atomic min (:mod:`hivox._kernels.vbuffer`);
3. for each covered pixel, ``spp`` shadow segments from the surface point to
   stratified samples on a rectangular area light, each answered by the
   hierarchical traversal (:mod:`hivox._kernels.traverse`, the query behind
   :func:`hivox.occluded`); the pixel is
   ``albedo x (ambient + (1 - ambient) x light colour x max(0, n . l) x V)``
   with ``l`` towards the light's centre and ``V`` the fraction of samples
   that are above the surface's horizon and not occluded.

Self-shadowing
--------------
A shadow ray starts ON its surface, hence inside that surface's own voxels:
traced as is, every surface would shadow itself everywhere (shadow acne).
The start is therefore pushed along the surface normal (turned towards the
camera) by ``bias`` voxels.  A conservative voxelization sets every voxel
the surface touches, and such a voxel reaches at most ``sqrt(3)`` voxels
from the surface's plane, so ``bias > sqrt(3)`` (default 2) clears a flat
surface's own voxels whatever the light direction.  The price is LIGHT
LEAKING: an occluder closer than ``bias`` voxels to the receiving point (a
contact, a crease, the inside of a bend tighter than the bias) is skipped.
Smaller biases darken curved and grazing-lit surfaces with acne; larger
ones lose contact shadows.  Both effects shrink with the voxel size, so the
agreement with exact triangle ray tracing rises with the resolution (see
:func:`compare_with_embree` and ``bench/bench_shadows.py``).

Scenes and defaults
-------------------
``mesh_or_scene`` is a paper scene name (``"spheres"``, ``"knot"``,
``"tree"``), a mesh file, a trimesh object, ``(vertices, faces)`` or
``(vertices, faces, uv, texture)``.  The tree's alpha-textured leaves are
alpha-tested for primary visibility and coloured by the texture; its voxels
are alpha-killed only with a sampling ``method`` ("paper", "single-axis"):
the conservative method keeps whole leaf quads (more occlusion).  With
``ground=True`` (default) a receiver quad under the object catches its
shadow; it is rasterized but not voxelized (every shadow segment runs from
a point on or above it to a light above it, so it can never occlude one).
The default camera looks at the object from above and to the side, and the
default light is a square above the other side, sized to give clearly soft
penumbrae: see :meth:`Camera.auto` and :meth:`AreaLight.auto`.
"""

import dataclasses
import math
import time

import numpy as np

from .. import _devices
from .._inputs import SAMPLING_METHODS, as_faces, as_points
from ..io.mesh import load_mesh
from .camera import Camera, orbit_direction, vec3 as _vec

DEFAULT_IMAGE_SIZE = (1024, 768)


# ------------------------------------------------------------------ light

@dataclasses.dataclass(frozen=True)
class AreaLight:
    """A rectangular area light ``corner + a edge1 + b edge2``, ``a, b`` in
    ``[0, 1]``, of RGB ``colour``."""

    corner: tuple
    edge1: tuple
    edge2: tuple
    colour: tuple = (1.0, 1.0, 1.0)

    @property
    def centre(self):
        return (np.asarray(self.corner, float) + 0.5 * np.asarray(self.edge1, float)
                + 0.5 * np.asarray(self.edge2, float))

    @classmethod
    def facing(cls, centre, target, size, colour=(1.0, 1.0, 1.0)):
        """A ``size`` x ``size`` square centred on ``centre``, facing ``target``."""
        c = _vec(centre, "centre")
        n = _vec(target, "target") - c
        n /= np.linalg.norm(n)
        helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(n, helper)
        e1 *= size / np.linalg.norm(e1)
        e2 = np.cross(e1, n)
        e2 *= size / np.linalg.norm(e2)
        return cls(tuple(c - 0.5 * e1 - 0.5 * e2), tuple(e1), tuple(e2), tuple(colour))

    @classmethod
    def auto(cls, bounds, *, azimuth=35.0, elevation=58.0, distance=2.2, size=0.45, up="z"):
        """A square of ``size`` x the bounding radius, ``distance`` radii from
        the centre of ``bounds``, at ``azimuth``/``elevation`` degrees around
        the ``up`` axis (:func:`hivox.rendering.camera.orbit_direction`)."""
        lo, hi = np.asarray(bounds, np.float64)
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
        direction = orbit_direction(azimuth, elevation, up)
        return cls.facing(centre + distance * radius * direction, centre, size * radius)


def strata(spp):
    """(strata_x, strata_y) of the jittered light-sample grid: exact for
    powers of two (512 = 32 x 16), otherwise the first spp cells of a
    near-square grid."""
    if spp & (spp - 1) == 0:
        nx = 1 << ((spp.bit_length()) // 2)
    else:
        nx = int(math.ceil(math.sqrt(spp)))
    return nx, -(-spp // nx)


# ------------------------------------------------------------------ scene loading

def load_scene(mesh_or_scene):
    """(vertices, faces, uv or None, texture or None, name)."""
    from .. import scenes
    if isinstance(mesh_or_scene, str) and mesh_or_scene in scenes.SCENES:
        if mesh_or_scene == "tree":
            v, f, uv, tex = scenes.tree(return_texture=True)
            return v, f, uv, tex, "tree"
        v, f = scenes.load(mesh_or_scene)
        return v, f, None, None, mesh_or_scene
    if isinstance(mesh_or_scene, tuple) and len(mesh_or_scene) in (2, 4):
        v, f = mesh_or_scene[:2]
        uv, tex = (mesh_or_scene[2], mesh_or_scene[3]) if len(mesh_or_scene) == 4 else (None, None)
        return v, f, uv, tex, "mesh"
    v, f = load_mesh(mesh_or_scene)
    return v, f, None, None, str(mesh_or_scene) if isinstance(mesh_or_scene, str) else "mesh"


def _ground_quad(bounds, up="z"):
    """Two triangles under the object, across the ``up`` axis, facing up."""
    from .camera import up_axis
    lo, hi = bounds
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
    s = 2.6 * radius
    a = up_axis(up)
    h1, h2 = (a + 1) % 3, (a + 2) % 3            # (h1, h2, up) is right-handed
    v = np.empty((4, 3))
    v[:, a] = lo[a] - 0.02 * radius
    v[:, h1] = centre[h1] + s * np.array([-1, 1, 1, -1])
    v[:, h2] = centre[h2] + s * np.array([-1, -1, 1, 1])
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def _check_spp(spp):
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or not 1 <= spp <= 4096:
        raise ValueError(f"`spp` must be an integer from 1 to 4096, got {spp!r}")
    return int(spp)


def _check_size(image_size):
    try:
        w, h = (int(x) for x in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"`image_size` must be (width, height), got {image_size!r}") from None
    if w < 1 or h < 1 or w * h > 1 << 26:
        raise ValueError(f"`image_size` must be positive and at most 2^26 pixels, "
                         f"got {image_size!r}")
    return w, h


class ShadowScene:
    """Everything a frame needs, prepared once: occluder voxels and packed
    pyramid, triangles (object then ground), camera, light and shading
    constants, on ``device``.  :func:`render_shadows` is
    ``ShadowScene(...).render(spp)``; the benchmark times the passes."""

    def __init__(self, mesh_or_scene, *, camera=None, light=None, resolution=128,
                 method="conservative", bias=2.0, device="cpu", image_size=DEFAULT_IMAGE_SIZE,
                 ground=True, traversal="hierarchical", grid=None, colour=(0.78, 0.78, 0.8),
                 ground_colour=(0.92, 0.9, 0.85), background=(0.62, 0.7, 0.82), ambient=0.12,
                 alpha_threshold=0.5, up="z"):
        from .. import trace
        from ..voxelize import voxelize
        self.backend = _devices.backend(device).require("render", "soft-shadow renderer")
        self.device = self.backend.name
        self.width, self.height = _check_size(image_size)
        bias = float(bias)
        if not (math.isfinite(bias) and bias >= 0):
            raise ValueError(f"`bias` must be a finite number of voxels >= 0, got {bias!r}")
        if camera is not None and not isinstance(camera, Camera):
            raise TypeError(f"`camera` must be a hivox.rendering.camera.Camera, got {type(camera).__name__}")
        if light is not None and not isinstance(light, AreaLight):
            raise TypeError(f"`light` must be a hivox.rendering.shadows.AreaLight, "
                            f"got {type(light).__name__}")
        if traversal not in trace.TRAVERSALS:
            raise ValueError(f"`traversal` must be one of "
                             f"{', '.join(map(repr, trace.TRAVERSALS))}, got {traversal!r}")
        self.seconds = {}
        self._device_params = {}
        self._state = None
        v, f, uv, tex, self.name = load_scene(mesh_or_scene)
        v = as_points(v, "vertices")
        f = as_faces(f, v.shape[0])
        if f.shape[0] == 0:
            raise ValueError("the scene has no triangles")
        self.n_object = f.shape[0]
        self.bounds = np.stack([v[np.unique(f)].min(axis=0), v[np.unique(f)].max(axis=0)])
        textured = tex is not None and uv is not None
        t0 = time.perf_counter()
        if grid is None:
            kw = {}
            if textured and method in SAMPLING_METHODS:
                kw = dict(uv=uv, texture=tex, alpha_threshold=alpha_threshold)
            grid = voxelize(v, f, resolution=resolution, method=method, device=self.device, **kw)
        self.grid = grid
        self.seconds["voxelize"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.pyramid = trace.pack(grid, traversal, self.device)
        self.seconds["pack"] = time.perf_counter() - t0
        voxel = float(np.max(np.asarray(trace.as_hierarchy(grid).grid.pitch)))
        self.bias_world = bias * voxel
        # triangles: object then ground (receiver only)
        if ground:
            gv, gf = _ground_quad(self.bounds, up)
            self.verts = np.ascontiguousarray(np.concatenate([v, gv]))
            self.faces = np.ascontiguousarray(np.concatenate([f, gf + v.shape[0]]))
        else:
            self.verts, self.faces = v, f
        nf = self.faces.shape[0]
        self.uv = np.zeros((nf, 3, 2))
        if textured:
            u = np.asarray(uv, np.float64)
            self.uv[: self.n_object] = u[f] if u.ndim == 2 else u
            t = np.asarray(tex)
            rgba = t if t.ndim == 3 else np.repeat(t[:, :, None], 4, axis=2)
            self.texture = np.ascontiguousarray(rgba, np.uint8)
            self.alpha = np.ascontiguousarray(self.texture[:, :, 3].astype(np.float32) / 255.0)
            self.n_alpha = self.n_object
        else:
            self.texture = np.full((1, 1, 4), 255, np.uint8)
            self.alpha = np.ones((1, 1), np.float32)
            self.n_alpha = 0
        self.alpha_threshold = float(alpha_threshold)
        self.camera = camera if camera is not None else Camera.auto(self.bounds, ground=ground,
                                                                    up=up)
        self.light = light if light is not None else AreaLight.auto(self.bounds, up=up)
        self.cam = self._camera_array()
        self.light_arr = np.concatenate([_vec(self.light.corner, "light.corner"),
                                         _vec(self.light.edge1, "light.edge1"),
                                         _vec(self.light.edge2, "light.edge2"),
                                         _vec(self.light.colour, "light.colour")])
        # the light in the grid units of the occluders: the ray loop's frame
        o, h = self.pyramid_placement()
        self.light_g = np.concatenate([(self.light_arr[0:3] - o) / h, self.light_arr[3:6] / h,
                                       self.light_arr[6:9] / h])
        self.colours = np.array([_vec(colour, "colour"), _vec(ground_colour, "ground_colour")])
        self.params_base = np.array([self.bias_world, float(ambient), float(self.n_object), 1, 1,
                                     *_vec(background, "background"), 1.0 if textured else 0.0,
                                     1.0, 1.0, 0.0])
        t0 = time.perf_counter()
        self.items = self._raster_items()
        self.seconds["setup"] = time.perf_counter() - t0
        (self.d_cam, self.d_light, self.d_light_g, self.d_verts, self.d_faces, self.d_uv,
         self.d_alpha, self.d_texture, self.d_colours) = self.backend.trace.to_device(
            self.device, self.cam, self.light_arr, self.light_g, self.verts, self.faces,
            self.uv, self.alpha, self.texture, self.colours)

    # ------------------------------------------------------------ setup
    def pyramid_placement(self):
        """(origin, pitch) of the occluder grid, as host arrays."""
        g = self.host_grid()
        return np.asarray(g.origin, np.float64), np.asarray(g.pitch, np.float64)

    def host_grid(self):
        from ..trace import as_hierarchy
        return as_hierarchy(self.grid).grid

    def _camera_array(self):
        c, r, u, f = self.camera.basis()
        if not 0 < float(self.camera.fov) < 179:
            raise ValueError(f"`camera.fov` must be in (0, 179) degrees, got {self.camera.fov!r}")
        tan_y = math.tan(math.radians(float(self.camera.fov)) / 2)
        tan_x = tan_y * self.width / self.height
        rel = self.verts - c
        depth = rel @ f
        far = float(depth.max()) if depth.size else 1.0
        near = 1e-6 * max(far, 1e-300)
        scale = 2147483646.0 / max(far * 1.0001, 1e-300)
        return np.concatenate([c, r, u, f, [tan_x, tan_y, near, scale]])

    def _raster_items(self):
        """(face, row, x_lo, x_hi) work items: one per pixel row of each
        triangle's screen box (padded by a pixel; coverage is decided by the
        exact test), so a big triangle is shared among threads.  Triangles
        crossing the camera's near plane are not drawn."""
        c, r, u, f = self.cam[0:3], self.cam[3:6], self.cam[6:9], self.cam[9:12]
        tan_x, tan_y, near = self.cam[12], self.cam[13], self.cam[14]
        w, h = self.width, self.height
        rel = self.verts - c
        z = rel @ f
        with np.errstate(divide="ignore", invalid="ignore"):
            px = ((rel @ r) / z / tan_x + 1.0) * (w / 2.0) - 0.5
            py = (1.0 - (rel @ u) / z / tan_y) * (h / 2.0) - 0.5
        ok = np.all(z[self.faces] > near, axis=1)
        fx, fy = px[self.faces], py[self.faces]
        x0 = np.clip(np.ceil(fx.min(axis=1) - 1.0), 0, w - 1)
        x1 = np.clip(np.floor(fx.max(axis=1) + 1.0), -1, w - 1)
        y0 = np.clip(np.ceil(fy.min(axis=1) - 1.0), 0, h - 1)
        y1 = np.clip(np.floor(fy.max(axis=1) + 1.0), -1, h - 1)
        ok &= (x1 >= x0) & (y1 >= y0) & np.isfinite(x0) & np.isfinite(y0)
        faces = np.flatnonzero(ok)
        rows = (y1[faces] - y0[faces] + 1).astype(np.int64)
        item_face = np.repeat(faces, rows).astype(np.int64)
        starts = np.repeat(np.cumsum(rows) - rows, rows)
        item_row = (np.repeat(y0[faces].astype(np.int64), rows)
                    + np.arange(item_face.shape[0], dtype=np.int64) - starts)
        return (item_face, item_row, np.repeat(x0[faces].astype(np.int64), rows),
                np.repeat(x1[faces].astype(np.int64), rows))

    def params(self, spp):
        p = self.params_base.copy()
        p[3], p[4] = strata(spp)
        p[9], p[10] = 1.0 / p[3], 1.0 / p[4]
        return p

    # ------------------------------------------------------------ passes
    def rasterize(self):
        """The visibility buffer (flat int64 keys, on the scene's device)."""
        return self.backend.trace.rasterize(
            self.device, self.d_cam, self.d_verts, self.d_faces, self.d_uv, self.d_alpha,
            self.alpha_threshold, self.n_alpha, self.items, self.width, self.height)

    def shade(self, keys, spp, seed=0, chunks=None, **kw):
        """(image (H*W, 3), visible (H*W,)) on the scene's device: NumPy arrays
        for the CPU, device arrays for CUDA (``image=``, ``visible=`` reuse
        buffers there, ``mapping=`` picks the thread mapping; the scratch
        state is kept between frames)."""
        spp = _check_spp(spp)
        params = self._device_params.get(spp)
        if params is None:
            (params,) = self.backend.trace.to_device(self.device, self.params(spp))
            self._device_params[spp] = params
        kw.setdefault("scratch", self._state)
        image, visible, self._state = self.backend.trace.shade(
            self.pyramid, self.d_cam, self.d_light, self.d_light_g, self.d_verts, self.d_faces,
            self.d_uv, self.d_texture, self.d_colours, keys, params, self.width, self.height, spp,
            int(seed), chunks=chunks, **kw)
        return image, visible

    def host_keys(self, keys):
        return keys if isinstance(keys, np.ndarray) else keys.copy_to_host()

    def shadow_rays(self, keys, spp, seed=0, pixels=None):
        """The renderer's own shadow segments for covered ``pixels`` (flat
        indices; default all covered): ``(pixels, points, normals, starts,
        ends, ends_world, lit)``, ``spp`` rows per pixel.  ``starts`` (biased)
        and ``ends`` are in the occluder grid's units, bit for bit what the
        renderer traces (query them with ``self.unit_grid()``)."""
        from .._kernels.vbuffer import EMPTY_KEY
        keys = self.host_keys(keys)
        if pixels is None:
            pixels = np.flatnonzero(keys != EMPTY_KEY)
        pixels = np.ascontiguousarray(pixels, np.int64)
        o, h = self.pyramid_placement()
        out = _devices.backend("cpu").trace.shadow_rays(self.cam, self.light_arr, self.light_g, self.verts, self.faces,
                                    keys, self.params(spp), o, h, self.width, self.height,
                                    _check_spp(spp), int(seed), pixels)
        return (pixels,) + out

    def unit_grid(self):
        """The occluder grid placed at origin 0 with pitch 1 (grid units), on
        the host: what ``shadow_rays``' segments are queried against."""
        from ..grid import BitGrid
        g = self.host_grid().to("cpu")
        return BitGrid(g.words, g.shape)

    def compose(self, keys, visible):
        """(H, W, 3) image for a given (H*W,) visible fraction (CPU)."""
        img = _devices.backend("cpu").trace.compose(self.cam, self.light_arr, self.verts, self.faces, self.uv,
                                self.texture, self.colours, self.host_keys(keys),
                                self.params(1), self.width, self.height, visible)
        return img.reshape(self.height, self.width, 3)

    def render(self, spp=16, seed=0, progress=False):
        """(image (H, W, 3) float32, visible (H, W) float32) on the host."""
        t0 = time.perf_counter()
        keys = self.rasterize()
        self._sync()
        self.seconds["vbuffer"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        image, visible = self.shade(keys, spp, seed, chunks=_progress(progress, self.name))
        self._sync()
        if not isinstance(image, np.ndarray):
            image, visible = image.copy_to_host(), visible.copy_to_host()
        self.seconds["shadows"] = time.perf_counter() - t0
        self.keys = keys
        return image.reshape(self.height, self.width, 3), visible.reshape(self.height, self.width)

    def _sync(self):
        self.backend.trace.synchronize(self.device)


def _progress(progress, name):
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None

    def wrap(ranges):
        return tqdm(ranges, desc=f"shadows {name}", unit="chunk", leave=False)
    return wrap


def render_shadows(mesh_or_scene, *, camera=None, light=None, spp=16, resolution=128,
                   method="conservative", bias=2.0, device="cpu", image_size=DEFAULT_IMAGE_SIZE,
                   seed=0, ground=True, traversal="hierarchical", grid=None, output=None,
                   progress=False, return_info=False, up="z", **shading):
    """Render ray-traced soft shadows of a mesh through its voxel hierarchy.

    Parameters
    ----------
    mesh_or_scene : str, path, mesh, (V, F) or (V, F, uv, texture)
        A paper scene name ("spheres", "knot", "tree"), a mesh file, a
        trimesh object or arrays (see the module docstring).
    camera : Camera, optional
        Default :meth:`Camera.auto` of the object's bounds.
    light : AreaLight, optional
        Default :meth:`AreaLight.auto`.
    spp : int
        Light samples (shadow rays) per pixel, 1 to 4096 (the paper: 1 to
        512), stratified on the light and jittered with ``seed``.
    resolution : int
        Voxel grid resolution N (N^3 cubic voxels over the object's
        bounding cube); ignored when ``grid`` is given.
    method : {"conservative", "paper", "single-axis"}
        Voxelization method (see :func:`hivox.voxelize`).
    bias : float
        Shadow-ray start offset along the normal, in voxels (default 2:
        clears a flat surface's own voxels; see "Self-shadowing").
    device : {"cpu", "cuda", "cuda:N"}
        Every pass runs there.
    image_size : (width, height)
        Default (1024, 768), the paper's.
    seed : int
        Fixes the jitter of the light samples: same seed, same image.
    ground : bool
        Add a receiver quad under the object.
    traversal : {"hierarchical", "flat"}
        As in :func:`hivox.occluded` (same image; "flat" is the baseline).
    grid : BitGrid or Hierarchy, optional
        Occluder voxels to use instead of voxelizing the mesh.
    output : path, optional
        Also write the image as an 8-bit sRGB PNG (atomically).
    up : {"z", "y", "x"}
        World axis pointing up: the default camera and light orbit it, the
        ground lies across it (the paper scenes are z-up, most mesh files
        y-up; ``hivox shadows`` picks by the file, see ``hivox.cli``).
    progress : bool
        Show a tqdm progress bar on the CPU (when tqdm is installed).
    return_info : bool
        Also return a dict: ``visible`` (H, W) fraction (-1 off the
        surfaces), ``rays`` (covered pixels x spp), ``seconds`` per pass,
        ``grid``, ``camera``, ``light``.
    **shading
        ``colour``, ``ground_colour``, ``background``, ``ambient``,
        ``alpha_threshold``.

    Returns
    -------
    image : (H, W, 3) float32 ndarray
        Linear RGB in [0, 1].
    """
    spp = _check_spp(spp)
    scene = ShadowScene(mesh_or_scene, camera=camera, light=light, resolution=resolution,
                        method=method, bias=bias, device=device, image_size=image_size,
                        ground=ground, traversal=traversal, grid=grid, up=up, **shading)
    image, visible = scene.render(spp, seed, progress=progress)
    if output is not None:
        write_png(output, image)
    if not return_info:
        return image
    covered = int(np.count_nonzero(visible >= 0))
    return image, dict(visible=visible, rays=covered * spp, covered_pixels=covered,
                       seconds=dict(scene.seconds), grid=scene.grid, camera=scene.camera,
                       light=scene.light, scene=scene)


# ------------------------------------------------------------------ exact reference

def embree_occluded(vertices, faces, starts, ends, uv=None, alpha=None, threshold=0.5):
    """Exact answers for shadow segments by triangle ray tracing with Embree
    (``embreex``, optional): whether each segment ``starts -> ends`` meets a
    triangle; with per-corner ``uv`` (F, 3, 2) and an ``alpha`` image, hits
    on texels below ``threshold`` are passed through (alpha-tested leaves)."""
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        raise ImportError("comparing with exact ray tracing needs embreex: pip install embreex "
                          "(or pip install 'hivox[bench]')") from None
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(vertices[faces], np.float32))
    o = np.ascontiguousarray(starts, np.float32)
    d = np.ascontiguousarray(np.asarray(ends, np.float64) - starts, np.float32)
    n = o.shape[0]
    if n == 0:
        return np.zeros(0, np.bool_)
    if alpha is None:
        return scene.run(o, d, dists=np.ones(n, np.float32), query="OCCLUDED") != -1
    occ = np.zeros(n, np.bool_)
    active = np.arange(n)
    t_start = np.zeros(n)
    h, w = alpha.shape
    for _ in range(512):
        if active.size == 0:
            break
        oo = (starts[active] + t_start[active, None] * (ends[active] - starts[active]))
        out = scene.run(np.ascontiguousarray(oo, np.float32), d[active],
                        dists=np.ascontiguousarray(1.0 - t_start[active], np.float32), output=1)
        prim = out["primID"]
        hit = prim >= 0
        a_idx = active[hit]
        f = prim[hit]
        bu, bv = out["u"][hit].astype(np.float64), out["v"][hit].astype(np.float64)
        bw = 1.0 - bu - bv
        tu = bw * uv[f, 0, 0] + bu * uv[f, 1, 0] + bv * uv[f, 2, 0]
        tv = bw * uv[f, 0, 1] + bu * uv[f, 1, 1] + bv * uv[f, 2, 1]
        x = np.floor(tu * w).astype(np.int64) % w
        y = np.floor((1.0 - tv) * h).astype(np.int64) % h
        opaque = alpha[y, x] >= threshold
        occ[a_idx[opaque]] = True
        through = a_idx[~opaque]
        # continue just past the transparent hit: tfar is measured from the
        # moved origin in units of the whole segment, so it adds to t_start
        t_start[through] += out["tfar"][hit][~opaque].astype(np.float64) + 1e-6
        active = through[t_start[through] < 1.0]
    return occ


def compare_with_embree(mesh_or_scene, *, spp=16, resolution=128, method="conservative",
                        bias=2.0, device="cpu", image_size=DEFAULT_IMAGE_SIZE, seed=0,
                        max_pixels=None, eps=1e-5, scene=None, **kw):
    """Accuracy of the voxel shadows against exact triangle ray tracing of
    the SAME shadow rays (Embree, from the true surface point pushed off by
    ``eps`` x the scene radius to the same light samples).

    Returns a dict: ``agreement`` (fraction of traced shadow rays whose
    occluded/visible answers agree), ``voxel_only`` (occluded by voxels
    only: voxel fatness, acne), ``exact_only`` (occluded by triangles only:
    light leaking through the bias or thin parts missed), ``rmse`` (image
    RMSE over covered pixels, both images shaded alike), ``rays``,
    ``pixels``, and the two images.
    """
    from .. import trace
    if scene is None:
        scene = ShadowScene(mesh_or_scene, resolution=resolution, method=method, bias=bias,
                            device=device, image_size=image_size, **kw)
    spp = _check_spp(spp)
    keys = scene.host_keys(scene.rasterize())
    from .._kernels.vbuffer import EMPTY_KEY
    pixels = np.flatnonzero(keys != EMPTY_KEY)
    if max_pixels is not None and pixels.size > max_pixels:
        pixels = pixels[np.linspace(0, pixels.size - 1, int(max_pixels)).astype(np.int64)]
    pixels, points, normals, starts, ends, ends_w, lit = scene.shadow_rays(keys, spp, seed, pixels)
    vox = np.zeros(lit.shape[0], np.bool_)
    vox[lit] = trace.occluded(scene.unit_grid(), starts[lit], ends[lit],
                              device=scene.pyramid.device,
                              traversal="hierarchical" if scene.pyramid.top else "flat")
    radius = 0.5 * float(np.linalg.norm(scene.bounds[1] - scene.bounds[0]))
    n_obj = scene.n_object
    ex = np.zeros(lit.shape[0], np.bool_)
    textured = scene.n_alpha > 0
    ex[lit] = embree_occluded(scene.verts, scene.faces[:n_obj],
                              points[lit] + eps * radius * normals[lit], ends_w[lit],
                              uv=scene.uv[:n_obj] if textured else None,
                              alpha=scene.alpha if textured else None,
                              threshold=scene.alpha_threshold)
    traced = lit
    agree = float(np.mean(vox[traced] == ex[traced])) if traced.any() else 1.0
    vis_v = np.full(keys.shape[0], -1.0, np.float32)
    vis_e = np.full(keys.shape[0], -1.0, np.float32)
    per = lambda b: (lit & ~b).reshape(-1, spp).sum(axis=1) / spp  # noqa: E731
    vis_v[pixels] = per(vox)
    vis_e[pixels] = per(ex)
    img_v = scene.compose(keys, vis_v)
    img_e = scene.compose(keys, vis_e)
    sel = np.zeros(keys.shape[0], np.bool_)
    sel[pixels] = True
    sel = sel.reshape(scene.height, scene.width)
    rmse = float(np.sqrt(np.mean((img_v[sel] - img_e[sel]) ** 2))) if sel.any() else 0.0
    return dict(agreement=agree, voxel_only=float(np.mean(vox[traced] & ~ex[traced])),
                exact_only=float(np.mean(ex[traced] & ~vox[traced])), rmse=rmse,
                rays=int(traced.sum()), pixels=int(pixels.size), image=img_v, exact_image=img_e,
                scene=scene)


# ------------------------------------------------------------------ PNG

def to_srgb8(image):
    """(H, W, 3) linear floats -> uint8 sRGB (gamma 1/2.2, clipped)."""
    a = np.clip(np.nan_to_num(np.asarray(image, np.float64)), 0.0, 1.0)
    return (np.power(a, 1.0 / 2.2) * 255.0 + 0.5).astype(np.uint8)


def write_png(path, image):
    """Write an (H, W, 3) linear float image as an 8-bit sRGB PNG (the shared
    writer of :mod:`hivox.io.png`: atomic, Pillow optional)."""
    from ..io.png import write_png as _write
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"`image` must have shape (H, W, 3), got {a.shape}")
    _write(path, a if a.dtype == np.uint8 else to_srgb8(a))
    return path


__all__ = ["render_shadows", "Camera", "AreaLight", "ShadowScene", "compare_with_embree",
           "embree_occluded", "write_png", "strata"]
