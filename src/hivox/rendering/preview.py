"""Pictures of grids: :func:`render` (a shaded view of the voxels) and
:func:`slices` (a montage of slices).  Both return a uint8 RGB image; write it
with :func:`hivox.io.png.write_png` (or ``hivox render`` / ``hivox slices``).

How :func:`render` sees the voxels
----------------------------------
An orthographic camera looks at the set voxels' bounding box from
``azimuth`` / ``elevation`` degrees around the ``up`` axis, framed to fill the
image.  Per pixel it needs the first set voxel along the view ray and the
face the ray entered it by; two methods give exactly that:

``"trace"``
    rays cast through the grid with :func:`hivox.first_hit` (the hierarchical
    traversal), one per pixel; the entry face is the face of the hit voxel
    nearest the hit point.
``"project"``
    no ray queries: every exposed voxel face that looks toward the camera
    (found with word shifts, :func:`hivox.io._words.exposed`) is splatted as
    a grid of samples (at least two per pixel along each edge) into a depth
    buffer; the nearest sample wins.  Same picture, up to sample placement
    at face edges.

``"auto"`` (default) is ``"trace"``.

Shading: Lambert from a light above-left of the camera plus ambient, a mild
depth cue, and dark voxel edges where a voxel spans at least 5 pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..io._words import exposed, host_words, indices, occupied_bounds, unpack, z_slice
from .camera import AXES as _AXES
from .camera import ortho_basis, up_axis
from .._typing import Axis, NDArray, Pyramid, RenderMethod, Vec3

if TYPE_CHECKING:
    from ..grid import BitGrid

DEFAULT_COLOR = (0.45, 0.66, 0.95)
BACKGROUND = (255, 255, 255)
EDGE_PX = 5.0          # voxels at least this many pixels wide get dark edges
PYRAMIDS = ("octree", "xy")                     # level=k of the octree or of the xy-mip levels
RENDER_METHODS = ("auto", "trace", "project")   # render(method=...): the module docstring


def _level_grid(grid: BitGrid, level: int | None, pyramid: Pyramid) -> BitGrid:
    if level is None:
        return grid
    if pyramid not in PYRAMIDS:
        raise ValueError(f"`pyramid` must be 'octree' or 'xy', got {pyramid!r}")
    h = grid.hierarchy()
    pyr = h.octree if pyramid == "octree" else h.levels
    if not isinstance(level, (int, np.integer)) or not 0 <= level < len(pyr):
        raise ValueError(f"`level` must be an integer in 0..{len(pyr) - 1} for this grid's "
                         f"{pyramid} pyramid, got {level!r}")
    return pyr[level]


def _size(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)):
        w = h = int(size)
    else:
        try:
            w, h = (int(v) for v in size)
        except (TypeError, ValueError):
            raise ValueError(f"`size` must be an integer or (width, height), got {size!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ValueError(f"`size` must be 1..16384 pixels per side, got {size!r}")
    return w, h


def auto_view(grid: BitGrid, up: Axis = "z") -> tuple[float, float]:
    """(azimuth, elevation) of the automatic viewpoint: a three-quarter view
    from 25 degrees up, turned so the longer horizontal extent of the set
    voxels runs across the picture."""
    a = up_axis(up)
    h1, h2 = (a + 1) % 3, (a + 2) % 3
    b = occupied_bounds(host_words(grid), grid.shape)
    ext = (b[1] - b[0]) * grid.pitch if b is not None else np.asarray(grid.shape) * grid.pitch
    return (-60.0 if ext[h1] >= ext[h2] else -30.0), 25.0


def _frame(grid, view, right, screen_up, w, h, margin):
    """(centre, pixel size, diameter) fitting the picture to the set voxels:
    the extremes of their projection lie on surface voxels, so only those
    (exposed on some side) are projected, each as its centre plus the
    projected half extent of a voxel box."""
    words = host_words(grid)
    surface = np.zeros_like(words)
    for axis in range(3):
        for sign in (1, -1):
            surface |= exposed(words, grid.shape[2], axis, sign)
    idx = indices(surface, grid.shape)
    if not len(idx):
        idx = np.array([[0, 0, 0], np.asarray(grid.shape) - 1])
    centres = grid.origin + (idx + 0.5) * grid.pitch
    lo_w, hi_w = centres.min(axis=0) - 0.5 * grid.pitch, centres.max(axis=0) + 0.5 * grid.pitch
    half_r = 0.5 * float(np.abs(right) @ grid.pitch)
    half_s = 0.5 * float(np.abs(screen_up) @ grid.pitch)
    pr, ps = centres @ right, centres @ screen_up
    r0, r1 = pr.min() - half_r, pr.max() + half_r
    s0, s1 = ps.min() - half_s, ps.max() + half_s
    usable = 1.0 - 2.0 * margin
    px = max((r1 - r0) / (w * usable), (s1 - s0) / (h * usable), 1e-300)
    # a world point projecting to the middle of the picture, on the box's mid-depth plane
    mid = 0.5 * (lo_w + hi_w)
    centre = mid + (0.5 * (r0 + r1) - mid @ right) * right + (0.5 * (s0 + s1) - mid @ screen_up) * screen_up
    return centre, px, float(np.linalg.norm(hi_w - lo_w))


def _pixel_rays(grid, view, right, screen_up, centre, px, w, h, diag):
    """(P, 3) world origins of the pixel-centre rays (direction ``view``),
    on a plane in front of every voxel."""
    xs = (np.arange(w) + 0.5 - 0.5 * w) * px
    ys = (0.5 * h - np.arange(h) - 0.5) * px
    gx, gy = np.meshgrid(xs, ys)
    start = centre - view * (diag + 4.0 * float(np.max(grid.pitch)))
    return start + gx.reshape(-1, 1) * right + gy.reshape(-1, 1) * screen_up


def _project(grid, view, right, screen_up, centre, px, w, h):
    """Per pixel: the voxel (-1 where none) and face id ``2*axis + (sign > 0)``
    seen there, by splatting every exposed face that looks toward the camera
    as an m x m grid of samples (m >= 2 per pixel of face edge) into a depth
    buffer."""
    words = host_words(grid)
    nz = grid.shape[2]
    depth = np.full(w * h, np.inf)
    face = np.full(w * h, -1, np.int8)
    voxel = np.full((w * h, 3), -1, np.int64)
    c_r, c_s = centre @ right, centre @ screen_up
    for axis in range(3):
        if abs(view[axis]) < 1e-12:
            continue                        # faces seen edge-on cover no pixel
        sign = 1 if view[axis] < 0 else -1
        vox = indices(exposed(words, nz, axis, sign), grid.shape)
        if not len(vox):
            continue
        corner = vox.astype(np.float64)
        if sign > 0:
            corner[:, axis] += 1.0
        b, c = (axis + 1) % 3, (axis + 2) % 3
        face_px = max(grid.pitch[b], grid.pitch[c]) / px
        m = int(min(256, max(1, math.ceil(2.0 * face_px))))
        t = (np.arange(m) + 0.5) / m
        uu, vv = [g.ravel() for g in np.meshgrid(t, t, indexing="ij")]
        corner = grid.origin + corner * grid.pitch          # (K, 3) a corner of each face
        step = max(1, (1 << 22) // (m * m))
        for f0 in range(0, len(corner), step):
            base = corner[f0:f0 + step]
            p = np.repeat(base, m * m, axis=0)
            p[:, b] += np.tile(uu, len(base)) * grid.pitch[b]
            p[:, c] += np.tile(vv, len(base)) * grid.pitch[c]
            owner = np.repeat(np.arange(f0, f0 + len(base)), m * m)
            x = np.floor((p @ right - c_r) / px + 0.5 * w).astype(np.int64)
            y = np.floor(0.5 * h - (p @ screen_up - c_s) / px).astype(np.int64)
            d = p @ view
            keep = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            pix, d, owner = y[keep] * w + x[keep], d[keep], owner[keep]
            order = np.lexsort((d, pix))        # per pixel, nearest sample first
            pix, d, owner = pix[order], d[order], owner[order]
            first = np.concatenate([[True], pix[1:] != pix[:-1]]) if len(pix) else np.zeros(0, bool)
            pix, d, owner = pix[first], d[first], owner[first]
            closer = d < depth[pix]
            pix, d, owner = pix[closer], d[closer], owner[closer]
            depth[pix] = d
            face[pix] = 2 * axis + (sign > 0)
            voxel[pix] = vox[owner]
    return voxel, face


def _bit(words, idx):
    return ((words[idx[:, 0], idx[:, 1], idx[:, 2] >> 5] >> (idx[:, 2] & 31).astype(np.uint32))
            & np.uint32(1)).astype(np.bool_)


def _snap(grid, origins, view, voxel, face):
    """Splatting picks, at a pixel straddling two coplanar faces, whichever
    sample was nearer; move each pixel to the voxel of that plane its centre
    ray actually meets, when that voxel shows the same face."""
    hit = np.flatnonzero(face >= 0)
    if not len(hit):
        return voxel
    words = host_words(grid)
    rows = np.arange(len(hit))
    axis = face[hit].astype(np.int64) // 2
    sign = np.where(face[hit] % 2 == 1, 1, -1)
    o = (origins[hit] - grid.origin) / grid.pitch
    vg = view / grid.pitch
    plane = voxel[hit, axis] + (sign > 0)
    t = (plane - o[rows, axis]) / vg[axis]
    cand = np.floor(o + t[:, None] * vg).astype(np.int64)
    cand[rows, axis] = voxel[hit, axis]
    shape = np.asarray(grid.shape)
    ok = np.all((cand >= 0) & (cand < shape), axis=1)
    nb = cand.copy()
    nb[rows, axis] += sign
    inside_nb = np.all((nb >= 0) & (nb < shape), axis=1)
    ok[ok] = _bit(words, cand[ok])
    blocked = np.zeros(len(hit), np.bool_)
    sel = ok & inside_nb
    blocked[sel] = _bit(words, nb[sel])
    ok &= ~blocked
    out = voxel.copy()
    out[hit[ok]] = cand[ok]
    return out


def _trace(grid, origins, view, first_hit):
    """The same per-pixel voxel and face from one :func:`hivox.first_hit` ray
    per pixel; the entry face is the face of the hit voxel nearest the hit
    point, among those that look toward the camera."""
    dirs = np.broadcast_to(view, origins.shape).copy()
    t, voxel = first_hit(grid, origins, dirs)
    t, voxel = np.asarray(t, np.float64), np.array(voxel, np.int64).reshape(-1, 3)
    hit = voxel[:, 0] >= 0
    face = np.full(len(origins), -1, np.int8)
    if hit.any():
        p = origins[hit] + t[hit, None] * view
        local = (p - grid.origin) / grid.pitch - voxel[hit]
        dist = np.abs(local - np.where(view > 0, 0.0, 1.0))
        dist[:, np.abs(view) < 1e-12] = np.inf
        axis = np.argmin(dist, axis=1)
        face[hit] = 2 * axis + (view[axis] < 0)
    voxel[~hit] = -1
    return voxel, face


def _surface(grid, origins, view, voxel, face, px):
    """Depth and edge flag per pixel: where the pixel's ray meets the plane of
    its face (the same rule for both methods), and whether that point lies
    within 0.6 pixel of the face's border (only for voxels of EDGE_PX pixels
    or more)."""
    depth = np.full(len(face), np.inf)
    edge = np.zeros(len(face), np.bool_)
    hit = np.flatnonzero(face >= 0)
    if not len(hit):
        return depth, edge
    rows = np.arange(len(hit))
    axis = face[hit].astype(np.int64) // 2
    plane = voxel[hit, axis] + (face[hit] % 2)
    o = (origins[hit] - grid.origin) / grid.pitch
    vg = view / grid.pitch
    t = (plane - o[rows, axis]) / vg[axis]
    depth[hit] = t
    face_px = float(np.max(grid.pitch)) / px
    if face_px >= EDGE_PX:
        local = np.clip(o + t[:, None] * vg - voxel[hit], 0.0, 1.0)
        local[rows, axis] = 0.5
        edge[hit] = np.min(np.minimum(local, 1.0 - local), axis=1) < 0.6 / face_px
    return depth, edge


def _shade(face, depth, edge, view, right, screen_up, w, h, color, background):
    img = np.empty((w * h, 3), np.float64)
    img[:] = np.asarray(background, np.float64) / 255.0
    hit = face >= 0
    if hit.any():
        light = -view + 0.6 * screen_up - 0.45 * right
        light /= np.linalg.norm(light)
        normals = np.zeros((6, 3))
        for a in range(3):
            normals[2 * a, a], normals[2 * a + 1, a] = -1.0, 1.0
        f = face[hit].astype(np.int64)
        lam = np.maximum(0.0, normals[f] @ light)
        d = depth[hit]
        span = max(float(d.max() - d.min()), 1e-300)
        cue = 1.0 - 0.25 * (d - d.min()) / span
        k = (0.38 + 0.72 * lam) * cue
        k[edge[hit]] *= 0.72
        img[hit] = np.clip(np.asarray(color, np.float64)[None, :] * k[:, None], 0.0, 1.0)
    return (img.reshape(h, w, 3) * 255.0 + 0.5).astype(np.uint8)


class Frame:
    """One traced (or projected) picture of a grid, before and after shading:
    ``image`` (H, W, 3) uint8, and per pixel the ray ``origins`` (P, 3, world,
    direction ``view``), the ``voxel`` seen (-1 where none), its ``face``
    (``2 * axis + (sign > 0)``, -1 where none) and the ray ``depth`` to it;
    ``grid`` the (host) grid drawn, ``view`` / ``right`` / ``screen_up`` the
    camera's unit vectors, ``width`` / ``height``."""

    __slots__ = ("image", "origins", "voxel", "face", "depth", "grid", "view", "right",
                 "screen_up", "width", "height")

    image: NDArray[np.uint8]
    origins: NDArray[np.float64]
    voxel: NDArray[np.int64]
    face: NDArray[np.int8]
    depth: NDArray[np.float64]
    grid: BitGrid
    view: Vec3
    right: Vec3
    screen_up: Vec3
    width: int
    height: int


def frame(grid: BitGrid, *, azimuth: float | None = None, elevation: float | None = None,
          size: int | Sequence[int] = 512, up: Axis = "z", level: int | None = None,
          pyramid: Pyramid = "octree", method: RenderMethod = "auto",
          color: Sequence[float] = DEFAULT_COLOR, background: Sequence[int] = BACKGROUND,
          margin: float = 0.05) -> Frame:
    """The :class:`Frame` behind :func:`render` (same arguments): the
    picture and what each pixel sees, for renderers that shade further
    (ambient occlusion, :func:`hivox.rendering.ao.render_grid_ao`)."""
    from ..grid import BitGrid
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    if method not in RENDER_METHODS:
        raise ValueError(f"`method` must be 'auto', 'trace' or 'project', got {method!r}")
    if not 0.0 <= float(margin) < 0.5:
        raise ValueError(f"`margin` must be in [0, 0.5), got {margin!r}")
    w, h = _size(size)
    g = _level_grid(grid, level, pyramid).to("cpu")
    if azimuth is None or elevation is None:
        az, el = auto_view(g, up)
        azimuth = az if azimuth is None else azimuth
        elevation = el if elevation is None else elevation
    view, right, screen_up = ortho_basis(azimuth, elevation, up)
    centre, px, diag = _frame(g, view, right, screen_up, w, h, float(margin))
    origins = _pixel_rays(g, view, right, screen_up, centre, px, w, h, diag)
    if method in ("auto", "trace"):
        from ..trace import first_hit
        voxel, face = _trace(g, origins, view, first_hit)
    else:
        voxel, face = _project(g, view, right, screen_up, centre, px, w, h)
        voxel = _snap(g, origins, view, voxel, face)
    depth, edge = _surface(g, origins, view, voxel, face, px)
    out = Frame()
    out.image = _shade(face, depth, edge, view, right, screen_up, w, h, color, background)
    out.origins, out.voxel, out.face, out.depth = origins, voxel, face, depth
    out.grid, out.view, out.right, out.screen_up, out.width, out.height = \
        g, view, right, screen_up, w, h
    return out


def render(grid: BitGrid, *, azimuth: float | None = None, elevation: float | None = None,
           size: int | Sequence[int] = 512, up: Axis = "z", level: int | None = None,
           pyramid: Pyramid = "octree", method: RenderMethod = "auto",
           color: Sequence[float] = DEFAULT_COLOR, background: Sequence[int] = BACKGROUND,
           margin: float = 0.05) -> NDArray[np.uint8]:
    """A shaded picture of the set voxels of ``grid``.

    Parameters
    ----------
    grid : BitGrid
    azimuth, elevation : float, optional
        Degrees around / above the ``up`` axis; default :func:`auto_view`.
    size : int or (width, height)
    up : {"z", "y", "x"}
        World axis drawn upward (the paper scenes are z-up, most mesh files
        y-up).
    level : int, optional
        Render level ``level`` of the grid's hierarchy instead of the grid:
        ``pyramid="octree"`` (2^k cubes) or ``"xy"`` (the xy-mip levels).
    method : {"auto", "trace", "project"}
        See the module docstring.
    color : 3 floats in [0, 1]; background : 3 ints in 0..255

    Returns
    -------
    (height, width, 3) uint8 array
    """
    return frame(grid, azimuth=azimuth, elevation=elevation, size=size, up=up, level=level,
                 pyramid=pyramid, method=method, color=color, background=background,
                 margin=margin).image


def slices(grid: BitGrid, *, count: int = 16, axis: Axis = "z", up: Axis | None = None,
           columns: int | None = None, max_width: int = 1024, level: int | None = None,
           pyramid: Pyramid = "octree", labels: bool = True,
           occupied: bool = True) -> NDArray[np.uint8]:
    """A montage of ``count`` evenly spaced slices across ``axis`` (across the
    slices that hold set voxels when ``occupied``, else the whole grid).

    Each tile shows one slice, set voxels dark on white, scaled by a whole
    factor so the montage is at most ``max_width`` pixels wide.  Without
    ``up`` (or with ``up == axis``) the other two axes are drawn in
    right-handed order (for z: x to the right, y up; for x: y right, z up;
    for y: z right, x up); with ``up`` another axis, that axis points up and
    the remaining one right (a side view: for ``up="z"``, slices across y
    show x right, z up).  ``labels`` writes "z=k" above each tile when Pillow
    is installed.

    Returns
    -------
    (height, width, 3) uint8 array
    """
    from ..grid import BitGrid
    if not isinstance(grid, BitGrid):
        raise TypeError(f"`grid` must be a hivox.BitGrid, got {type(grid).__name__}")
    if axis not in _AXES:
        raise ValueError(f"`axis` must be 'x', 'y' or 'z', got {axis!r}")
    if not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"`count` must be a positive integer, got {count!r}")
    a = _AXES[axis]
    h_axis, v_axis = (a + 1) % 3, (a + 2) % 3       # right-handed: right, up
    if up is not None and up_axis(up) != a:
        v_axis = up_axis(up)
        h_axis = 3 - a - v_axis
    g = _level_grid(grid, level, pyramid).to("cpu")
    words = host_words(g)
    lo, hi = 0, g.shape[a]
    box = occupied_bounds(words, g.shape) if occupied else None
    if box is not None:
        lo, hi = int(box[0][a]), int(box[1][a])
    ks = np.unique(np.round(np.linspace(lo, hi - 1, min(int(count), hi - lo))).astype(np.int64))
    tiles = []
    for k in ks:
        if a == 2:
            sl = z_slice(words, int(k))                                  # (nx, ny)
        elif a == 0:
            sl = unpack(words[int(k)][None], g.shape[2])[0]              # (ny, nz)
        else:
            sl = unpack(words[:, int(k)][:, None], g.shape[2])[:, 0]     # (nx, nz)
        if h_axis > v_axis:
            sl = sl.T                                                    # (right, up)
        tiles.append(sl.T[::-1])
    th, tw = tiles[0].shape
    cols = int(columns) if columns else int(math.ceil(math.sqrt(len(tiles))))
    if cols < 1:
        raise ValueError(f"`columns` must be positive, got {columns!r}")
    rows = -(-len(tiles) // cols)
    gap = 4
    try:
        from PIL import Image, ImageDraw
    except ImportError:
        labels = False
    band = 12 if labels else 0
    scale = max(1, min(16, (int(max_width) - (cols + 1) * gap) // max(1, cols * tw)))
    tw_s, th_s = tw * scale, th * scale
    width, height = cols * tw_s + (cols + 1) * gap, rows * (th_s + band) + (rows + 1) * gap
    img = np.full((height, width, 3), 200, np.uint8)
    for t, (k, tile) in enumerate(zip(ks, tiles)):
        r, c = divmod(t, cols)
        y0, x0 = gap + r * (th_s + band + gap) + band, gap + c * (tw_s + gap)
        big = np.repeat(np.repeat(tile, scale, axis=0), scale, axis=1)
        view = img[y0:y0 + th_s, x0:x0 + tw_s]
        view[:] = 255
        view[big] = (38, 58, 110)
    if labels:
        pil = Image.fromarray(img)
        draw = ImageDraw.Draw(pil)
        for t, k in enumerate(ks):
            r, c = divmod(t, cols)
            draw.text((gap + c * (tw_s + gap), gap + r * (th_s + band + gap) - 1), f"{axis}={k}",
                      fill=(0, 0, 0))
        img = np.asarray(pil)
    return img
