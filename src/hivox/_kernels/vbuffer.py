"""Per-fragment and per-pixel maths of the soft-shadow renderer, shared by the
CPU and CUDA drivers (same rules as :mod:`hivox._kernels.traverse`: njit, no
signature, no allocation, no NumPy calls).

Arrays passed in (float64 unless said):

``cam`` (16,)
    ``C(3) R(3) U(3) F(3) tan_x tan_y near depth_scale``: eye, right, up and
    forward unit vectors; the ray through pixel centre ``(px, py)`` (row 0 at
    the top) is ``C + t (F + a R + b U)`` with
    ``a = (2 (px + .5) / W - 1) tan_x`` and ``b = (1 - 2 (py + .5) / H) tan_y``,
    so ``t`` is the camera-space depth.
``light`` (12,)
    ``corner(3) edge1(3) edge2(3) colour(3)``: the rectangle
    ``corner + a edge1 + b edge2``, ``a, b`` in ``[0, 1]``.
``params`` (12,)
    ``bias ambient n_object strata_x strata_y bg_r bg_g bg_b textured
    1/strata_x 1/strata_y 0``: ``bias`` is the world distance the shadow-ray
    origin is pushed along the normal; triangles ``>= n_object`` are
    receivers only (the ground).
``light_g`` (9,)
    the light's corner and edges in the occluder grid's units: the shadow
    rays are generated and traced in grid units (``ray_frame``).

Visibility buffer: one int64 key per pixel, ``(q << 32) | face`` with ``q``
the depth quantized to 31 bits, so an atomic min keeps the nearest fragment
(ties: the lowest face index, whatever the thread order).  Coverage is the
closed ray-triangle test at the pixel centre (Moller-Trumbore), and the
shading pass recomputes the exact float64 hit from the face index.
"""

import math

from .._jit import jit
from .atomics import atomic_min_i64
from .raster import texel_alpha
from .traverse import segment_occluded

EMPTY_KEY = (1 << 63) - 1
FACE_MASK = 0xFFFFFFFF
M32 = 0xFFFFFFFF


@jit(inline="always")
def pixel_dir(cam, px, py, width, height):
    a = (2.0 * (px + 0.5) / width - 1.0) * cam[12]
    b = (1.0 - 2.0 * (py + 0.5) / height) * cam[13]
    return (cam[9] + a * cam[3] + b * cam[6], cam[10] + a * cam[4] + b * cam[7],
            cam[11] + a * cam[5] + b * cam[8])


@jit(inline="always")
def face_edges(verts, faces, f):
    """First vertex a of face f and its two edges from it:
    ``(a, e1x, e1y, e1z, e2x, e2y, e2z)``, e1 = b - a, e2 = c - a."""
    a = faces[f, 0]
    b = faces[f, 1]
    c = faces[f, 2]
    return (a, verts[b, 0] - verts[a, 0], verts[b, 1] - verts[a, 1], verts[b, 2] - verts[a, 2],
            verts[c, 0] - verts[a, 0], verts[c, 1] - verts[a, 1], verts[c, 2] - verts[a, 2])


@jit
def ray_triangle(ox, oy, oz, dx, dy, dz, verts, faces, f):
    """Closed Moller-Trumbore test: ``(hit, t, u, v)``, barycentric weights
    ``(1 - u - v, u, v)`` of the face's vertices."""
    a, e1x, e1y, e1z, e2x, e2y, e2z = face_edges(verts, faces, f)
    px = dy * e2z - dz * e2y
    py = dz * e2x - dx * e2z
    pz = dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    if det == 0.0:
        return False, 0.0, 0.0, 0.0
    inv = 1.0 / det
    sx = ox - verts[a, 0]
    sy = oy - verts[a, 1]
    sz = oz - verts[a, 2]
    u = (sx * px + sy * py + sz * pz) * inv
    if u < 0.0 or u > 1.0:
        return False, 0.0, 0.0, 0.0
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    if v < 0.0 or u + v > 1.0:
        return False, 0.0, 0.0, 0.0
    return True, (e2x * qx + e2y * qy + e2z * qz) * inv, u, v


@jit(inline="always")
def _uv(uv, f, u, v):
    w = 1.0 - u - v
    return (w * uv[f, 0, 0] + u * uv[f, 1, 0] + v * uv[f, 2, 0],
            w * uv[f, 0, 1] + u * uv[f, 1, 1] + v * uv[f, 2, 1])


@jit
def fragment_key(cam, verts, faces, uv, alpha, threshold, n_alpha, f, px, py, width, height):
    """Visibility-buffer key of face f at pixel (px, py), or EMPTY_KEY."""
    dx, dy, dz = pixel_dir(cam, px, py, width, height)
    hit, t, u, v = ray_triangle(cam[0], cam[1], cam[2], dx, dy, dz, verts, faces, f)
    if not hit or t <= cam[14]:
        return EMPTY_KEY
    if f < n_alpha:
        tu, tv = _uv(uv, f, u, v)
        if texel_alpha(alpha, tu, tv) < threshold:
            return EMPTY_KEY
    q = int(t * cam[15])
    if q > 0x7FFFFFFE:
        q = 0x7FFFFFFE
    return (q << 32) | f


@jit
def raster_item(cam, verts, faces, uv, alpha, threshold, n_alpha, item_face, item_row,
                x_lo, x_hi, keys, width, height, it):
    """Work item ``it`` of the visibility raster: one pixel row of one
    triangle's screen box; each covered pixel's key is min-ed into ``keys``
    (the nearest fragment wins, ties the lowest face, whatever the order)."""
    f = item_face[it]
    py = item_row[it]
    for px in range(x_lo[it], x_hi[it] + 1):
        key = fragment_key(cam, verts, faces, uv, alpha, threshold, n_alpha, f, px, py,
                           width, height)
        if key != EMPTY_KEY and key < keys[py * width + px]:
            atomic_min_i64(keys, py * width + px, key)


@jit(inline="always")
def _mix(x):
    """A 32-bit integer hash (xorshift-multiply; multipliers below 2^31 so
    every product fits a signed 64-bit integer on every target)."""
    x = x & M32
    x ^= x >> 16
    x = (x * 0x21F0AAAD) & M32
    x ^= x >> 15
    x = (x * 0x735A2D97) & M32
    x ^= x >> 15
    return x


R2_A1 = 0.7548776662466927   # the R2 sequence (additive recurrence of the plastic number)
R2_A2 = 0.5698402909980532


@jit(inline="always")
def pixel_rotation(seed, q):
    """Per-pixel random offsets (r1, r2) in [0, 1), fixed by ``seed``: the
    Cranley-Patterson rotation of the pixel's jitter sequence."""
    s = _mix(seed * 2 + 1)
    h1 = _mix(s ^ (q & M32))
    h2 = _mix(h1 ^ 0x5BD1E995)
    return (h1 >> 8) * (1.0 / 16777216.0), (h2 >> 8) * (1.0 / 16777216.0)


@jit(inline="always")
def light_sample(light, params, r1, r2, k):
    """Sample k of a pixel on the light: stratum k (row major) of the
    ``params[3] x params[4]`` grid, jittered inside it by point k of the R2
    sequence rotated by the pixel's (r1, r2).  Cheap on purpose (no integer
    division): it runs once per shadow ray."""
    nsx = params[3]
    inv_x = params[9]
    ib = math.floor((k + 0.5) * inv_x)          # k // nsx, exact for k < 2^40
    ia = k - ib * nsx
    j1 = r1 + (k + 1) * R2_A1
    j1 -= math.floor(j1)
    j2 = r2 + (k + 1) * R2_A2
    j2 -= math.floor(j2)
    a = (ia + j1) * inv_x
    b = (ib + j2) * params[10]
    return (light[0] + a * light[3] + b * light[6], light[1] + a * light[4] + b * light[7],
            light[2] + a * light[5] + b * light[8])


@jit
def surface(cam, verts, faces, keys, width, height, q):
    """Surface point, unit normal facing the camera, face and barycentrics
    of covered pixel q: ``(ok, px, py, pz, nx, ny, nz, f, u, v)``."""
    key = keys[q]
    if key == EMPTY_KEY:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1, 0.0, 0.0
    f = key & FACE_MASK
    dx, dy, dz = pixel_dir(cam, q % width, q // width, width, height)
    hit, t, u, v = ray_triangle(cam[0], cam[1], cam[2], dx, dy, dz, verts, faces, f)
    _, e1x, e1y, e1z, e2x, e2y, e2z = face_edges(verts, faces, f)
    nx = e1y * e2z - e1z * e2y
    ny = e1z * e2x - e1x * e2z
    nz = e1x * e2y - e1y * e2x
    n = math.sqrt(nx * nx + ny * ny + nz * nz)
    if n == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1, 0.0, 0.0
    if nx * dx + ny * dy + nz * dz > 0.0:    # two-sided: face the camera
        n = -n
    return (True, cam[0] + t * dx, cam[1] + t * dy, cam[2] + t * dz, nx / n, ny / n, nz / n,
            f, u, v)


@jit(inline="always")
def ray_frame(params, origin, pitch, px, py, pz, nx, ny, nz):
    """A surface point's shadow-ray frame in GRID UNITS: the start pushed by
    ``bias`` along the normal, the normal scaled to grid units (n x pitch)
    and the constant of the surface's plane there (n . (p - origin)), so the
    ray loop never converts a light sample (the light is given in grid
    units too)."""
    bias = params[0]
    return ((px + bias * nx - origin[0]) / pitch[0], (py + bias * ny - origin[1]) / pitch[1],
            (pz + bias * nz - origin[2]) / pitch[2], nx * pitch[0], ny * pitch[1],
            nz * pitch[2],
            (px - origin[0]) * nx + (py - origin[1]) * ny + (pz - origin[2]) * nz)


@jit(inline="always")
def above_horizon(lx, ly, lz, nx, ny, nz, c):
    """Whether light point l is strictly above the surface's plane
    ``n . x = c``: only those samples are traced."""
    return lx * nx + ly * ny + lz * nz > c


@jit
def pixel_rays(cam, light, light_g, verts, faces, keys, params, origin, pitch, width, height, spp,
               seed, q, points, normals, starts, ends, ends_world, lit, row):
    """Write the spp shadow segments of pixel q from row ``row`` on: the
    surface point and normal (world), the start and end (grid units, exactly
    what the renderer traces), the end in world coordinates, and whether the
    sample is above the horizon (traced at all)."""
    ok, px, py, pz, nx, ny, nz, f, u, v = surface(cam, verts, faces, keys, width, height, q)
    gx, gy, gz, ngx, ngy, ngz, cg = ray_frame(params, origin, pitch, px, py, pz, nx, ny, nz)
    r1, r2 = pixel_rotation(seed, q)
    for k in range(spp):
        lx, ly, lz = light_sample(light_g, params, r1, r2, k)
        wx, wy, wz = light_sample(light, params, r1, r2, k)
        r = row + k
        points[r, 0] = px
        points[r, 1] = py
        points[r, 2] = pz
        normals[r, 0] = nx
        normals[r, 1] = ny
        normals[r, 2] = nz
        starts[r, 0] = gx
        starts[r, 1] = gy
        starts[r, 2] = gz
        ends[r, 0] = lx
        ends[r, 1] = ly
        ends[r, 2] = lz
        ends_world[r, 0] = wx
        ends_world[r, 1] = wy
        ends_world[r, 2] = wz
        lit[r] = ok and above_horizon(lx, ly, lz, ngx, ngy, ngz, cg)


@jit
def sample_visible(pyr, meta, top, nz, nw, light_g, params, state, q, k):
    """Whether light sample k of covered pixel q is seen from its surface
    point (everything in grid units, see ``ray_frame``): above the surface's
    horizon, and the shadow segment from the biased start to it meets no set
    voxel.  The one per-ray body of the renderer."""
    lx, ly, lz = light_sample(light_g, params, state[13, q], state[14, q], k)
    if not above_horizon(lx, ly, lz, state[3, q], state[4, q], state[5, q], state[6, q]):
        return False
    return not segment_occluded(pyr, meta, top, nz, nw, state[0, q], state[1, q], state[2, q],
                                lx, ly, lz)


@jit
def _albedo(uv, texture, colours, params, f, u, v):
    """Object colour (the texture's RGB when ``params[8]``) or ground colour."""
    if f >= int(params[2]):
        return colours[1, 0], colours[1, 1], colours[1, 2]
    if params[8] == 0.0:
        return colours[0, 0], colours[0, 1], colours[0, 2]
    tu, tv = _uv(uv, f, u, v)
    h = texture.shape[0]
    w = texture.shape[1]
    tx = int(math.floor(tu * w)) % w
    ty = int(math.floor((1.0 - tv) * h)) % h
    return texture[ty, tx, 0] / 255.0, texture[ty, tx, 1] / 255.0, texture[ty, tx, 2] / 255.0


@jit
def _terms(light, params, r, g, b, px, py, pz, nx, ny, nz):
    """(A, B) per channel with pixel = A + B x visible fraction:
    A = albedo x ambient, B = albedo x (1 - ambient) x colour x max(0, n . l)
    with l towards the light's centre."""
    cx = light[0] + 0.5 * (light[3] + light[6]) - px
    cy = light[1] + 0.5 * (light[4] + light[7]) - py
    cz = light[2] + 0.5 * (light[5] + light[8]) - pz
    cl = math.sqrt(cx * cx + cy * cy + cz * cz)
    diffuse = 0.0
    if cl > 0.0:
        diffuse = max(0.0, (cx * nx + cy * ny + cz * nz) / cl)
    ambient = params[1]
    k = (1.0 - ambient) * diffuse
    return (r * ambient, g * ambient, b * ambient,
            r * k * light[9], g * k * light[10], b * k * light[11])


@jit
def _background(image, q, params):
    image[q, 0] = params[5]
    image[q, 1] = params[6]
    image[q, 2] = params[7]


# per covered pixel, stored as rows of a (PIXEL_STATE, H*W) array (structure of
# arrays: the 32 pixels of a warp read neighbouring addresses):
# ray_frame (7, grid units), A (3), B (3), r1, r2
PIXEL_STATE = 15


@jit
def shade_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                width, height, seed, q, state, image, visible):
    """First pass over pixel q: its surface point, its shadow-ray frame in
    grid units (``ray_frame``), its jitter rotation and the lighting terms
    ``A``, ``B`` (pixel = A + B x visible fraction, see ``_terms``), into
    column q of ``state``; the background where no triangle covers it (visible = -1).
    Split from the rays so that the ray kernel keeps few registers."""
    ok, px, py, pz, nx, ny, nz, f, u, v = surface(cam, verts, faces, keys, width, height, q)
    if not ok:
        _background(image, q, params)
        visible[q] = -1.0
        return
    r, g, b = _albedo(uv, texture, colours, params, f, u, v)
    ar, ag, ab, br, bg, bb = _terms(light, params, r, g, b, px, py, pz, nx, ny, nz)
    gx, gy, gz, ngx, ngy, ngz, cg = ray_frame(params, origin, pitch, px, py, pz, nx, ny, nz)
    r1, r2 = pixel_rotation(seed, q)
    state[0, q] = gx
    state[1, q] = gy
    state[2, q] = gz
    state[3, q] = ngx
    state[4, q] = ngy
    state[5, q] = ngz
    state[6, q] = cg
    state[7, q] = ar
    state[8, q] = ag
    state[9, q] = ab
    state[10, q] = br
    state[11, q] = bg
    state[12, q] = bb
    state[13, q] = r1
    state[14, q] = r2
    visible[q] = 0.0


@jit
def shade_finish(q, count, spp, state, image, visible):
    """Last pass over pixel q: its colour from ``count`` of spp samples seen."""
    if visible[q] < 0.0:
        return
    vis = count / spp
    image[q, 0] = state[7, q] + state[10, q] * vis
    image[q, 1] = state[8, q] + state[11, q] * vis
    image[q, 2] = state[9, q] + state[12, q] * vis
    visible[q] = vis


@jit
def shade_rays(pyr, meta, top, nz, nw, light_g, params, spp, q, state, image, visible):
    """The spp shadow rays of pixel q in one loop, then its colour (the CPU's
    schedule, and the CUDA "pixel" mapping)."""
    if visible[q] < 0.0:
        return
    count = 0
    for k in range(spp):
        if sample_visible(pyr, meta, top, nz, nw, light_g, params, state, q, k):
            count += 1
    shade_finish(q, count, spp, state, image, visible)


@jit
def compose_pixel(cam, light, verts, faces, uv, texture, colours, keys, params, width, height,
                  vis, q, image):
    """``shade_pixel`` with the visible fraction given (``vis[q]``)."""
    ok, px, py, pz, nx, ny, nz, f, u, v = surface(cam, verts, faces, keys, width, height, q)
    if not ok:
        _background(image, q, params)
        return
    r, g, b = _albedo(uv, texture, colours, params, f, u, v)
    ar, ag, ab, br, bg, bb = _terms(light, params, r, g, b, px, py, pz, nx, ny, nz)
    image[q, 0] = ar + br * vis[q]
    image[q, 1] = ag + bg * vis[q]
    image[q, 2] = ab + bb * vis[q]
