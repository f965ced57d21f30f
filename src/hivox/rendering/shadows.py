"""Ray-traced soft shadows through the voxel hierarchy (paper section 3.1).

A frame is three passes, all on ``device``:

1. voxelize the occluders (``hivox.voxelize``) and build the xy-mip pyramid
   (once, or after :meth:`VoxelScene.update_mesh`);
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

:class:`ShadowScene` keeps all of it resident for a sequence of frames (a
moving light, a moving camera, a re-voxelized mesh: see
:class:`VoxelScene`); :func:`render_shadows` renders one frame.

Self-shadowing
--------------
A shadow ray starts ON its surface, hence inside that surface's own voxels:
traced as is, every surface would shadow itself everywhere (shadow acne).
The start is therefore pushed along the surface normal (turned towards the
camera) by ``bias`` voxels, past the reach of a flat surface's own voxels:
a conservative voxel touches the surface, so it reaches ``sqrt(3)`` voxels
from the surface's plane (bias 2); a voxel of the paper's sampling method
holds a surface point on its centre line along one axis, so it reaches
``sqrt(1 + 1/4 + 1/4) = 1.22`` voxels (bias 1.25).  The price is LIGHT
LEAKING: an occluder closer than ``bias`` voxels to the receiving point (a
contact, a crease, the inside of a bend tighter than the bias) is skipped.
Smaller biases darken curved and grazing-lit surfaces with acne; larger
ones lose contact shadows.  Both effects shrink with the voxel size.

Accuracy (the defaults)
-----------------------
Against exact triangle rays of the same segments (Embree,
:func:`compare_with_embree`, ``bench/bench_shadows.py --tables accuracy``)
the misses of conservative voxels are false blockers: the voxel blocker is
up to a voxel diagonal fatter than the triangles, so rays grazing a
silhouette (penumbrae) are blocked where the exact ones pass.  The paper's
sampled voxels are thinner; with the bias their own voxels need (1.25
instead of 2) they also leak less.  At 128^3 (16 rays per pixel, 1024 x
768, 200,000 pixels: 3.1 M rays per scene) they agree with Embree on
97.37 % (spheres), 99.22 % (knot) and 98.23 % (tree) of the shadow rays,
with 0.01-0.30 % leaking, against 96.21 / 98.97 / 96.38 % for conservative
voxels with bias 2; for the ambient occlusion 99.12 / 99.34 / 97.78 %
(leaking at most 0.34 %) against 98.67 / 99.01 / 96.67 %.  So
``method="paper"`` with ``bias=1.25`` is the default of both renderers.

Scenes and defaults
-------------------
``mesh_or_scene`` is a paper scene name (``"spheres"``, ``"knot"``,
``"tree"``), a mesh file, a trimesh object, ``(vertices, faces)`` or
``(vertices, faces, uv, texture)``.  The tree's alpha-textured leaves are
alpha-tested for primary visibility and coloured by the texture; its voxels
are alpha-killed with a sampling ``method`` ("paper", the default, or
"single-axis"): the conservative method keeps whole leaf quads (more
occlusion).  With ``ground=True`` (default) a receiver quad under the object
catches its shadow (``ground=(vertices, faces)`` gives other receivers); it
is rasterized but not voxelized (every shadow segment runs from a point on
or above it to a light above it, so it can never occlude one).  The default
camera looks at the object from above and to the side, and the default
light is a square above the other side, sized to give clearly soft
penumbrae: see :meth:`Camera.auto` and :meth:`AreaLight.auto`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any, Literal, TypeAlias, cast, overload

import numpy as np

from .. import _devices
from .._typing import (ArrayLike, Axis, Device, Ground, Mesh, Method, NDArray, PathLike,
                       Resolution, Traversal, Vec3)
from .._inputs import (SAMPLING_METHODS, as_faces, as_points, levels_shapes, place,
                       words_shape)
from ..io.mesh import load_mesh
from .camera import Camera, orbit_direction, vec3 as _vec

if TYPE_CHECKING:
    from ..grid import BitGrid
    from ..hierarchy import Hierarchy

DEFAULT_IMAGE_SIZE = (1024, 768)

# what ``chunks=`` takes: wraps the list of pixel ranges (a progress bar)
_Chunks: TypeAlias = Callable[[list[tuple[int, int]]], Iterable[tuple[int, int]]]


# ------------------------------------------------------------------ camera

def camera_array(camera: Camera, width: int, height: int, verts: NDArray[np.float64]
                 ) -> NDArray[np.float64]:
    """The kernels' camera array (``_kernels.vbuffer``'s ``cam`` layout) of
    ``camera`` for a ``width`` x ``height`` image of the vertices ``verts``:
    the near plane and the depth quantization follow the mesh's farthest
    vertex."""
    c, r, u, f = camera.basis()
    if not 0 < float(camera.fov) < 179:
        raise ValueError(f"`camera.fov` must be in (0, 179) degrees, got {camera.fov!r}")
    tan_y = math.tan(math.radians(float(camera.fov)) / 2)
    tan_x = tan_y * width / height
    depth = (verts - c) @ f
    far = float(depth.max()) if depth.size else 1.0
    near = 1e-6 * max(far, 1e-300)
    scale = 2147483646.0 / max(far * 1.0001, 1e-300)
    return np.concatenate([c, r, u, f, [tan_x, tan_y, near, scale]])


# ------------------------------------------------------------------ light

@dataclasses.dataclass(frozen=True)
class AreaLight:
    """A rectangular area light ``corner + a edge1 + b edge2``, ``a, b`` in
    ``[0, 1]``, of RGB ``colour``."""

    corner: tuple[float, ...]
    edge1: tuple[float, ...]
    edge2: tuple[float, ...]
    colour: tuple[float, ...] = (1.0, 1.0, 1.0)

    @property
    def centre(self) -> Vec3:
        return (np.asarray(self.corner, float) + 0.5 * np.asarray(self.edge1, float)
                + 0.5 * np.asarray(self.edge2, float))

    @classmethod
    def facing(cls, centre: ArrayLike, target: ArrayLike, size: float,
               colour: Sequence[float] = (1.0, 1.0, 1.0)) -> AreaLight:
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
    def auto(cls, bounds: ArrayLike, *, azimuth: float = 35.0, elevation: float = 58.0,
             distance: float = 2.2, size: float = 0.45, up: Axis = "z") -> AreaLight:
        """A square of ``size`` x the bounding radius, ``distance`` radii from
        the centre of ``bounds``, at ``azimuth``/``elevation`` degrees around
        the ``up`` axis (:func:`hivox.rendering.camera.orbit_direction`)."""
        lo, hi = np.asarray(bounds, np.float64)
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
        direction = orbit_direction(azimuth, elevation, up)
        return cls.facing(centre + distance * radius * direction, centre, size * radius)


def strata(spp: int) -> tuple[int, int]:
    """(strata_x, strata_y) of the jittered light-sample grid: exact for
    powers of two (512 = 32 x 16), otherwise the first spp cells of a
    near-square grid."""
    if spp & (spp - 1) == 0:
        nx = 1 << ((spp.bit_length()) // 2)
    else:
        nx = int(math.ceil(math.sqrt(spp)))
    return nx, -(-spp // nx)


# ------------------------------------------------------------------ scene loading

def load_scene(mesh_or_scene: Mesh) -> tuple[Any, Any, Any, Any, str]:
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


# a flat surface's own voxels reach at most this far from its plane (voxels):
# a conservative voxel touches the plane, so its far corner is within the
# diagonal sqrt(3); a sampled ("paper", "single-axis") voxel holds a point of
# the plane on its centre line along one axis, so its corners are within
# sqrt(1 + 1/4 + 1/4) = sqrt(1.5) = 1.22
DEFAULT_BIAS = {"conservative": 2.0, "paper": 1.25, "single-axis": 1.25}
DEFAULT_METHOD: Method = "paper"


def default_bias(method: Method, bias: float | None = None) -> float:
    """The shadow-ray start offset in voxels: ``bias``, or the smallest round
    number above the reach of a flat surface's own voxels for ``method``
    (2 for conservative voxels, 1.25 for the sampling methods)."""
    if bias is None:
        if method not in DEFAULT_BIAS:
            raise ValueError(f"`method` must be one of {', '.join(map(repr, DEFAULT_BIAS))}, "
                             f"got {method!r}")
        return DEFAULT_BIAS[method]
    try:
        b = float(bias)
    except (TypeError, ValueError):
        raise ValueError(f"`bias` must be a finite number of voxels >= 0, got {bias!r}") from None
    if not (math.isfinite(b) and b >= 0):
        raise ValueError(f"`bias` must be a finite number of voxels >= 0, got {bias!r}")
    return b


def _ground_arrays(ground, bounds, up="z"):
    """The receiver triangles: the automatic quad (across the ``up`` axis),
    none, or given (V, F)."""
    if ground is True:
        return _ground_quad(bounds, up)
    if ground is False or ground is None:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    try:
        gv, gf = ground
    except (TypeError, ValueError):
        raise ValueError("`ground` must be True, False or (vertices, faces) of receiver "
                         f"triangles, got {type(ground).__name__}") from None
    gv = as_points(gv, "ground vertices")
    return gv, as_faces(gf, gv.shape[0])


# the layout of a scene's constants (one resident float64 array per scene):
# camera, light, light in grid units, shading parameters
CONSTS = {"cam": (0, 16), "light": (16, 28), "light_g": (28, 37), "params": (37, 49)}
N_CONSTS = 49


class VoxelScene:
    """What every frame of a voxel-traced renderer needs, kept resident on
    ``device`` for a sequence of frames: the occluders' xy-mip pyramid (its
    level 0 is ``grid``), the triangles (object then receivers), the camera,
    the shading constants, two visibility buffers and the output images.

    A frame (:meth:`draw`) is five launches on CUDA and no host round trip:
    the visibility raster (one thread per face; large faces queued as tiles
    for a second launch) into the visibility buffer the previous frame
    cleared, then the per-pixel setup (which also clears the other buffer
    for the next frame), the rays and the colours.  Between frames,
    :meth:`set_camera` and the subclasses' setters upload the changed
    constants into the resident arrays, and :meth:`update_mesh` re-voxelizes
    moved vertices into the same words and rebuilds the pyramid in place:
    nothing is allocated after the first frame.  Subclasses give the pass
    (``_pass``), its per-pixel state rows and its constants.
    """

    STATE: str | None = None   # the name of the pass's per-pixel state rows in _kernels.vbuffer
    # given by the subclasses: the pass's name (in ``seconds``) and its launch
    # ``_pass(samples, seed, chunks, launch) -> (image, visible)``
    PASS: str
    _pass: Callable[[int, int, _Chunks | None, dict[str, Any]], tuple[Any, Any]]

    def __init__(self, mesh_or_scene: Mesh, *, camera: Camera | None = None,
                 resolution: Resolution = 128, method: Method = DEFAULT_METHOD,
                 bias: float | None = None, device: Device = "cpu",
                 image_size: Sequence[int] = DEFAULT_IMAGE_SIZE, ground: Ground = True,
                 traversal: Traversal = "hierarchical", grid: BitGrid | Hierarchy | None = None,
                 colour: ArrayLike = (0.78, 0.78, 0.8),
                 ground_colour: ArrayLike = (0.92, 0.9, 0.85),
                 background: ArrayLike = (0.62, 0.7, 0.82), ambient: float = 0.12,
                 alpha_threshold: float = 0.5, up: Axis = "z") -> None:
        from .. import trace
        self.backend = _devices.backend(device).require("render", "voxel-traced renderer")
        self.device = self.backend.name
        self.width, self.height = _check_size(image_size)
        self.method = method
        bias = default_bias(method, bias)
        if camera is not None and not isinstance(camera, Camera):
            raise TypeError(f"`camera` must be a hivox.rendering.camera.Camera, got {type(camera).__name__}")
        if traversal not in trace.TRAVERSALS:
            raise ValueError(f"`traversal` must be one of "
                             f"{', '.join(map(repr, trace.TRAVERSALS))}, got {traversal!r}")
        self.traversal = traversal
        self.seconds: dict[str, float] = {}
        v, f, uv, tex, self.name = load_scene(mesh_or_scene)
        v = as_points(v, "vertices")
        f = as_faces(f, v.shape[0])
        if f.shape[0] == 0:
            raise ValueError("the scene has no triangles")
        self.object_faces = f
        self.n_object = f.shape[0]
        self.bounds = self._bounds(v)
        textured = tex is not None and uv is not None
        self._vox_kw = {}
        if textured and method in SAMPLING_METHODS:
            self._vox_kw = dict(uv=uv, texture=tex, alpha_threshold=alpha_threshold)
        self._pyramid(v, f, resolution, grid)
        voxel = float(np.max(self.grid.pitch))
        self.bias_world = bias * voxel
        # triangles: object then ground (receiver only)
        self.up = up
        self.ground = _ground_arrays(ground, self.bounds, up)
        gv, gf = self.ground
        self.verts = np.ascontiguousarray(np.concatenate([v, gv]))
        self.faces = np.ascontiguousarray(np.concatenate([f, gf + v.shape[0]]).astype(np.int64))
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
        self.camera = camera if camera is not None else Camera.auto(
            self.bounds, ground=ground is not False, up=up)
        self.colours = np.array([_vec(colour, "colour"), _vec(ground_colour, "ground_colour")])
        self.consts = np.zeros(N_CONSTS)
        self.cam = self.consts[slice(*CONSTS["cam"])]
        self.light_arr = self.consts[slice(*CONSTS["light"])]
        self.light_g = self.consts[slice(*CONSTS["light_g"])]
        self.params_arr = self.consts[slice(*CONSTS["params"])]
        self.params_arr[:] = [self.bias_world, float(ambient), float(self.n_object), 1, 1,
                              *_vec(background, "background"), 1.0 if textured else 0.0, 1.0,
                              1.0, 0.0]
        self.cam[:] = camera_array(self.camera, self.width, self.height, self.verts)
        self._samples = None
        # the resident device arrays
        from .._kernels import vbuffer
        tr = self.backend.trace
        self.buffers = tr.frame_buffers(self.device, self.width, self.height, nf,
                                        getattr(vbuffer, cast(str, self.STATE)), N_CONSTS)
        d = self.buffers.consts
        (self.d_cam, self.d_light, self.d_light_g, self.d_params) = (
            d[a:b] for a, b in CONSTS.values())
        (self.d_verts, self.d_faces, self.d_uv, self.d_alpha, self.d_texture,
         self.d_colours) = tr.to_device(self.device, self.verts, self.faces, self.uv, self.alpha,
                                        self.texture, self.colours)
        self._slot = 1              # the visibility buffer of the last raster
        self._clean = [True, True]  # which buffers hold no fragment
        self._queue_dirty = False   # a raster not followed by a pass
        self._marks = None
        self.keys: Any = None      # the last raster's visibility buffer

    # ------------------------------------------------------------ occluders
    @staticmethod
    def _bounds(v):
        used = v if v.shape[0] else np.zeros((1, 3))
        return np.stack([used.min(axis=0), used.max(axis=0)])

    def _pyramid(self, v, f, resolution, grid):
        """The resident pyramid: levels back to back in one word buffer
        (``self.levels`` are views of it, ``self.grid`` is level 0), filled
        from ``grid`` or by voxelizing the mesh into level 0 in place."""
        from .. import trace
        from ..grid import BitGrid
        if grid is not None:
            src = trace.as_hierarchy(grid, "grid").grid
            shape, origin, pitch = src.shape, src.origin, src.pitch
        else:
            shape, origin, pitch = place(v, resolution=resolution)
        shapes = levels_shapes(shape) if self.traversal == "hierarchical" else [tuple(shape)]
        flat, self.levels = self.backend.zeros_levels([words_shape(s) for s in shapes])
        self.grid = BitGrid(self.levels[0], shape, origin, pitch, device=self.device)
        t0 = time.perf_counter()
        if grid is not None:
            self.backend.trace.copy_words(self.levels[0], src.to(self.device).words)
        else:
            self._voxelize(v, f)
        self.seconds["voxelize"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.backend.trace.rebuild_levels(self.levels)
        meta = np.zeros((len(shapes), 3), np.int64)
        off = 0
        for k, s in enumerate(shapes):
            meta[k] = off, s[0], s[1]
            off += int(np.prod(words_shape(s)))
        pyr, meta, origin, pitch = self.backend.trace.level_arrays(
            flat, meta, self.grid.origin, self.grid.pitch, self.device)
        self.pyramid = trace.Pyramid(pyr, meta, len(shapes) - 1, shape, origin, pitch,
                                     self.device)
        self.seconds["pack"] = time.perf_counter() - t0

    def _voxelize(self, v, f):
        from ..voxelize import voxelize
        voxelize(v, f, method=self.method, device=self.device, out=self.grid, **self._vox_kw)

    def pyramid_placement(self) -> tuple[Vec3, Vec3]:
        """(origin, pitch) of the occluder grid, as host arrays."""
        return np.asarray(self.grid.origin, np.float64), np.asarray(self.grid.pitch, np.float64)

    def host_grid(self) -> BitGrid:
        """The occluder voxels on the host."""
        return self.grid.to("cpu")

    def unit_grid(self) -> BitGrid:
        """The occluder grid placed at origin 0 with pitch 1 (grid units), on
        the host: what ``shadow_rays``' segments are queried against."""
        from ..grid import BitGrid
        g = self.host_grid()
        return BitGrid(g.words, g.shape)

    # ------------------------------------------------------------ changes between frames
    def _upload_consts(self):
        self.backend.trace.upload(self.buffers.consts, self.consts)

    def set_camera(self, camera: Camera) -> None:
        """Move the camera (the next frame's view; a small upload)."""
        if not isinstance(camera, Camera):
            raise TypeError(f"`camera` must be a hivox.rendering.camera.Camera, got {type(camera).__name__}")
        old = self.camera
        self.camera = camera
        try:
            self.cam[:] = camera_array(self.camera, self.width, self.height, self.verts)
        except ValueError:
            self.camera = old
            raise
        self._upload_consts()

    def update_mesh(self, vertices: ArrayLike) -> None:
        """Move the object's vertices (same faces): re-voxelize them into the
        same words, rebuild the pyramid in place and upload them; the grid's
        placement, the receivers, the camera and the light stay."""
        v = as_points(vertices, "vertices")
        n_obj = self.verts.shape[0] - self.ground[0].shape[0]
        if v.shape[0] != n_obj:
            raise ValueError(f"`vertices` must have shape ({n_obj}, 3) (the scene's object), "
                             f"got {v.shape}")
        t0 = time.perf_counter()
        self._voxelize(v, self.object_faces)
        self.backend.trace.rebuild_levels(self.levels)
        self.seconds["voxelize"] = time.perf_counter() - t0
        self.verts[:n_obj] = v
        self.backend.trace.upload(self.d_verts, self.verts)
        self.bounds = self._bounds(v)
        # the depth quantization follows the mesh
        self.cam[:] = camera_array(self.camera, self.width, self.height, self.verts)
        self._upload_consts()

    def _set_samples(self, samples):
        """The sample grid of ``samples`` rays per pixel in the constants."""
        if self._samples != samples:
            p = self.params_arr
            p[3], p[4] = strata(samples)
            p[9], p[10] = 1.0 / p[3], 1.0 / p[4]
            self._samples = samples
            self._upload_consts()

    def params(self, samples: int) -> NDArray[np.float64]:
        """The shading parameters for ``samples`` rays per pixel (a copy)."""
        p = self.params_arr.copy()
        p[3], p[4] = strata(samples)
        p[9], p[10] = 1.0 / p[3], 1.0 / p[4]
        return p

    # ------------------------------------------------------------ passes
    def rasterize(self) -> Any:
        """The visibility buffer of the current camera and mesh (flat int64
        keys on the scene's device, resident: valid until the next frame's
        raster): raster into the free buffer (cleared by the last frame
        kernel, or here when there was none)."""
        tr = self.backend.trace
        b = 1 - self._slot
        if not self._clean[b]:
            tr.clear_keys(self.buffers, b)
        if self._queue_dirty:
            tr.reset_queue(self.buffers)
        self.keys = tr.raster(self.buffers, b, self.d_cam, self.d_verts, self.d_faces, self.d_uv,
                              self.d_alpha, self.alpha_threshold, self.n_alpha, self.width,
                              self.height)
        self._slot = b
        self._clean[b] = False
        self._queue_dirty = True
        return self.keys

    def shade(self, samples: int, seed: int = 0, chunks: _Chunks | None = None,
              **launch: Any) -> tuple[Any, Any]:
        """The scene's pass over the last raster's visibility buffer:
        (image (H*W, 3), visible (H*W,)), the resident outputs (NumPy on the
        CPU, device arrays on CUDA).  ``launch``: the CUDA schedule
        (``mapping=``, ``chunk=``, see ``backends/cuda/trace.schedule``)."""
        if self.keys is None:
            raise RuntimeError("shade() needs a visibility buffer: call rasterize() first")
        self._set_samples(samples)
        out = self._pass(samples, int(seed), chunks, launch)
        self._clean[1 - self._slot] = True
        self._queue_dirty = False
        return out

    def draw(self, samples: int, seed: int = 0, chunks: _Chunks | None = None,
             **launch: Any) -> tuple[Any, Any]:
        """One frame on the device, nothing waited for: the raster and the
        pass; returns the resident outputs (see :meth:`shade`), overwritten
        by the next frame."""
        self.rasterize()
        return self.shade(samples, seed, chunks, **launch)

    def _frame(self, samples, seed, progress):
        """(image (H, W, 3), visible (H, W)) on the host, the passes timed
        on the device (events on CUDA: no wait inside the frame)."""
        tr = self.backend.trace
        if self._marks is None:
            self._marks = tr.events(self.device, 3)
        m = self._marks
        tr.record(m[0])
        self.rasterize()
        tr.record(m[1])
        image, visible = self.shade(samples, seed, chunks=_progress(progress, self.name))
        tr.record(m[2])
        tr.synchronize(self.device)
        self.seconds["vbuffer"] = tr.elapsed(m[0], m[1])
        self.seconds[self.PASS] = tr.elapsed(m[1], m[2])
        image, visible = tr.host(image).copy(), tr.host(visible).copy()
        return image.reshape(self.height, self.width, 3), visible.reshape(self.height, self.width)

    def host_keys(self, keys: Any = None) -> NDArray[np.int64]:
        keys = self.keys if keys is None else keys
        return keys if isinstance(keys, np.ndarray) else keys.copy_to_host()

    def compose(self, keys: Any, visible: ArrayLike) -> NDArray[np.float32]:
        """(H, W, 3) image for a given (H*W,) visible fraction (CPU), shaded
        as the shadow renderer does."""
        light = self.light_arr
        img = _devices.backend("cpu").trace.compose(self.cam, light, self.verts, self.faces,
                                                    self.uv, self.texture, self.colours,
                                                    self.host_keys(keys), self.params(1),
                                                    self.width, self.height, visible)
        return img.reshape(self.height, self.width, 3)


class ShadowScene(VoxelScene):
    """Soft shadows of an area light, resident for a sequence of frames (see
    :class:`VoxelScene`; :meth:`set_light` moves the light).
    :func:`render_shadows` is ``ShadowScene(...).render(spp)``; the benchmark
    times :meth:`draw` and its passes."""

    STATE = "PIXEL_STATE"
    PASS = "shadows"

    def __init__(self, mesh_or_scene: Mesh, *, light: AreaLight | None = None,
                 **kw: Any) -> None:
        if light is not None and not isinstance(light, AreaLight):
            raise TypeError(f"`light` must be a hivox.rendering.shadows.AreaLight, "
                            f"got {type(light).__name__}")
        super().__init__(mesh_or_scene, **kw)
        self.light = None
        self._light_arrays(light if light is not None else AreaLight.auto(self.bounds, up=self.up))
        self._upload_consts()

    def _light_arrays(self, light):
        arr = np.concatenate([_vec(light.corner, "light.corner"),
                              _vec(light.edge1, "light.edge1"),
                              _vec(light.edge2, "light.edge2"),
                              _vec(light.colour, "light.colour")])
        self.light = light
        self.light_arr[:] = arr
        # the light in the grid units of the occluders: the ray loop's frame
        o, h = self.pyramid_placement()
        self.light_g[:] = np.concatenate([(arr[0:3] - o) / h, arr[3:6] / h, arr[6:9] / h])

    def set_light(self, light: AreaLight) -> None:
        """Move the light (the next frame's; a small upload)."""
        if not isinstance(light, AreaLight):
            raise TypeError(f"`light` must be a hivox.rendering.shadows.AreaLight, "
                            f"got {type(light).__name__}")
        self._light_arrays(light)
        self._upload_consts()

    def _pass(self, spp, seed, chunks, launch):
        return self.backend.trace.shadow_frame(
            self.buffers, self._slot, self.pyramid, self.d_cam, self.d_light, self.d_light_g,
            self.d_verts, self.d_faces, self.d_uv, self.d_texture, self.d_colours, self.d_params,
            self.width, self.height, spp, seed, chunks=chunks, **launch)

    def shadow_rays(self, keys: Any, spp: int, seed: int = 0,
                    pixels: ArrayLike | None = None) -> tuple[NDArray[Any], ...]:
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
        out = _devices.backend("cpu").trace.shadow_rays(
            self.cam, self.light_arr, self.light_g, self.verts, self.faces, keys,
            self.params(spp), o, h, self.width, self.height, _check_spp(spp), int(seed), pixels)
        return (pixels,) + out

    def render(self, spp: int = 16, seed: int = 0,
               progress: bool = False) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(image (H, W, 3) float32, visible (H, W) float32) on the host."""
        return self._frame(_check_spp(spp), seed, progress)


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


@overload
def render_shadows(mesh_or_scene: Mesh, *, camera: Camera | None = ...,
                   light: AreaLight | None = ..., spp: int = ..., resolution: Resolution = ...,
                   method: Method = ..., bias: float | None = ...,
                   device: Device = ..., image_size: Sequence[int] = ...,
                   seed: int = ..., ground: Ground = ..., traversal: Traversal = ...,
                   grid: BitGrid | Hierarchy | None = ..., output: PathLike | None = ...,
                   progress: bool = ..., return_info: Literal[False] = ..., up: Axis = ...,
                   **shading: Any
                   ) -> NDArray[np.float32]: ...
@overload
def render_shadows(mesh_or_scene: Mesh, *, camera: Camera | None = ...,
                   light: AreaLight | None = ..., spp: int = ..., resolution: Resolution = ...,
                   method: Method = ..., bias: float | None = ...,
                   device: Device = ..., image_size: Sequence[int] = ...,
                   seed: int = ..., ground: Ground = ..., traversal: Traversal = ...,
                   grid: BitGrid | Hierarchy | None = ..., output: PathLike | None = ...,
                   progress: bool = ..., return_info: Literal[True], up: Axis = ...,
                   **shading: Any
                   ) -> tuple[NDArray[np.float32], dict[str, Any]]: ...
@overload
def render_shadows(mesh_or_scene: Mesh, *, camera: Camera | None = ...,
                   light: AreaLight | None = ..., spp: int = ..., resolution: Resolution = ...,
                   method: Method = ..., bias: float | None = ...,
                   device: Device = ..., image_size: Sequence[int] = ...,
                   seed: int = ..., ground: Ground = ..., traversal: Traversal = ...,
                   grid: BitGrid | Hierarchy | None = ..., output: PathLike | None = ...,
                   progress: bool = ..., return_info: bool = ..., up: Axis = ...,
                   **shading: Any
                   ) -> (NDArray[np.float32]
                       | tuple[NDArray[np.float32], dict[str, Any]]): ...
def render_shadows(mesh_or_scene: Mesh, *, camera: Camera | None = None,
                   light: AreaLight | None = None, spp: int = 16, resolution: Resolution = 128,
                   method: Method = DEFAULT_METHOD, bias: float | None = None,
                   device: Device = "cpu", image_size: Sequence[int] = DEFAULT_IMAGE_SIZE,
                   seed: int = 0, ground: Ground = True, traversal: Traversal = "hierarchical",
                   grid: BitGrid | Hierarchy | None = None, output: PathLike | None = None,
                   progress: bool = False, return_info: bool = False, up: Axis = "z",
                   **shading: Any
                   ) -> (NDArray[np.float32]
                       | tuple[NDArray[np.float32], dict[str, Any]]):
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
    method : {"paper", "conservative", "single-axis"}
        Voxelization method of the occluders (see :func:`hivox.voxelize`);
        default the paper's sampled voxels (see "Accuracy").
    bias : float, optional
        Shadow-ray start offset along the normal, in voxels; default 1.25
        for the sampling methods, 2 for conservative voxels (see
        "Self-shadowing").
    device : {"cpu", "cuda", "cuda:N"}
        Every pass runs there.
    image_size : (width, height)
        Default (1024, 768), the paper's.
    seed : int
        Fixes the jitter of the light samples: same seed, same image.
    ground : bool or (vertices, faces)
        Add a receiver quad under the object (or these receiver triangles).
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

def embree_occluded(vertices: NDArray[Any], faces: NDArray[Any], starts: NDArray[Any],
                    ends: NDArray[Any], uv: NDArray[Any] | None = None,
                    alpha: NDArray[Any] | None = None, threshold: float = 0.5
                    ) -> NDArray[np.bool_]:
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
    uv = cast("NDArray[Any]", uv)      # alpha-tested hits need the uv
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


def compare_with_embree(mesh_or_scene: Mesh, *, spp: int = 16, resolution: Resolution = 128,
                        method: Method = DEFAULT_METHOD, bias: float | None = None,
                        device: Device = "cpu", image_size: Sequence[int] = DEFAULT_IMAGE_SIZE,
                        seed: int = 0, max_pixels: int | None = None, eps: float = 1e-5,
                        scene: ShadowScene | None = None, **kw: Any) -> dict[str, Any]:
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
                              device=scene.device, traversal=scene.traversal)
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

def to_srgb8(image: ArrayLike) -> NDArray[np.uint8]:
    """(H, W, 3) linear floats -> uint8 sRGB (gamma 1/2.2, clipped)."""
    a = np.clip(np.nan_to_num(np.asarray(image, np.float64)), 0.0, 1.0)
    return (np.power(a, 1.0 / 2.2) * 255.0 + 0.5).astype(np.uint8)


def write_png(path: PathLike, image: ArrayLike) -> PathLike:
    """Write an (H, W, 3) linear float image as an 8-bit sRGB PNG (the shared
    writer of :mod:`hivox.io.png`: atomic, Pillow optional)."""
    from ..io.png import write_png as _write
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"`image` must have shape (H, W, 3), got {a.shape}")
    _write(path, a if a.dtype == np.uint8 else to_srgb8(a))
    return path


__all__ = ["render_shadows", "Camera", "AreaLight", "ShadowScene", "VoxelScene",
           "compare_with_embree", "embree_occluded", "write_png", "strata", "default_bias"]
