"""Per-fragment, per-pixel and per-ray maths of the soft-shadow and ambient
occlusion renderers, shared by the CPU and CUDA drivers (same rules as
:mod:`hivox._kernels.traverse`: njit, no signature, no allocation, no NumPy
calls).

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
    1/strata_x 1/strata_y max_distance``: ``bias`` is the world distance the
    ray origin is pushed along the normal; triangles ``>= n_object`` are
    receivers only (the ground); ``max_distance`` is the length of the
    ambient-occlusion rays (world units; unused by the shadows).
``light_g`` (9,)
    the light's corner and edges in the occluder grid's units: the shadow
    rays are generated and traced in grid units (``ray_frame``).

Visibility buffer: one int64 key per pixel, ``(q << 32) | face`` with ``q``
the depth quantized to 31 bits, so an atomic min keeps the nearest fragment
(ties: the lowest face index, whatever the thread order).  Coverage is the
closed ray-triangle test at the pixel centre (Moller-Trumbore), and the
shading recomputes the exact float64 hit from the face index.  The pixels
tested for a face are those of its screen box whose centres lie within
``SPAN_PAD`` of its projected triangle (``face_screen``, ``row_span``), the
same set on every target, so the keys are independent of the raster's
schedule.  A face's pixels whose key is at or below its ``depth_floor``
already are skipped (no fragment of it could win them; the tree's leaves
stack some 25 fragments on a pixel).  The raster takes two passes: one
work item per face, which tests the pixels of a small box itself
(``raster_face``; ``raster_tile`` has no floor) and queues a large
one as tiles of ``TILE_W x TILE_H`` pixels (``queue_value``,
``write_entry``), then one work item per queued tile pixel
(``raster_tile``), so a face covering the screen (the ground) is spread
over many threads.

Renderers: a pixel's constant part (surface point, ray frame in grid units,
jitter rotation, lighting terms) is computed once per pixel and work group
(``pixel_setup`` / ``ao_setup``, into one column of a ``state`` array), its
rays counted (``pixel_count`` / ``ao_count``, any split of the samples over
threads), its colour written from the total (``pixel_finish`` /
``ao_finish``).  Every body does the same float64 operations in the same
order on every target, so CPU and CUDA images agree bit for bit.
"""

import math

from .._jit import jit
from .atomics import atomic_min_i64
from .raster import texel_alpha
from .traverse import INF, segment_occluded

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


@jit(inline="always")
def face_ray(cam, verts, faces, f):
    """Face f's constants for rays from the eye C (Moller-Trumbore's
    per-origin terms, the very numbers ``ray_triangle`` forms): the edges
    e1, e2, s = C - a, q = s x e1 and e2 . q, as one tuple."""
    a, e1x, e1y, e1z, e2x, e2y, e2z = face_edges(verts, faces, f)
    sx = cam[0] - verts[a, 0]
    sy = cam[1] - verts[a, 1]
    sz = cam[2] - verts[a, 2]
    qx = sy * e1z - sz * e1y
    qy = sz * e1x - sx * e1z
    qz = sx * e1y - sy * e1x
    return (e1x, e1y, e1z, e2x, e2y, e2z, sx, sy, sz, qx, qy, qz, e2x * qx + e2y * qy + e2z * qz)


@jit(inline="always")
def camera_hit(dx, dy, dz, c):
    """``ray_triangle`` from the eye along d, with the face's constants c
    (``face_ray``): the same operations in the same order, so the same
    ``(hit, t, u, v)``."""
    px = dy * c[5] - dz * c[4]
    py = dz * c[3] - dx * c[5]
    pz = dx * c[4] - dy * c[3]
    det = c[0] * px + c[1] * py + c[2] * pz
    if det == 0.0:
        return False, 0.0, 0.0, 0.0
    inv = 1.0 / det
    u = (c[6] * px + c[7] * py + c[8] * pz) * inv
    if u < 0.0 or u > 1.0:
        return False, 0.0, 0.0, 0.0
    v = (dx * c[9] + dy * c[10] + dz * c[11]) * inv
    if v < 0.0 or u + v > 1.0:
        return False, 0.0, 0.0, 0.0
    return True, c[12] * inv, u, v


# ---- the depth floor: most fragments cannot win their pixel
#
# The tree's leaves stack about 25 fragments on each pixel of a 1024x768 frame, and by the time a
# face is rastered most of its pixels hold a nearer key already.  A face's ``depth_floor`` is a
# key no fragment of it can go below; a pixel whose key is at or below the floor is skipped before
# the camera ray is formed (``raster_pixel``): the same keys, since such a fragment could not
# have lowered the key.  The floor bounds the float64 ``t`` that ``camera_hit`` computes, not the
# exact depth: with n = e1 x e2 and d a pixel ray of the face's box, the exact determinant is
# -n.d, which is affine in the pixel and so at least its smallest magnitude at the box's four
# corners (no sign change); the rounding of Moller-Trumbore's four triple products is at most
# 8u times their terms' magnitudes (products of 1-norms), which bounds how far an accepted hit's
# exact barycentric weights may lie outside the triangle and how far the computed t may fall below
# the exact one.  The exact hit's depth is at least the face's smallest (the triangle grown by
# that margin), and t is that depth over d.F.  Where any error term exceeds FLOOR_COND (a face
# seen edge-on, a box crossing the face's plane) there is no floor (-1).
UNIT = 2.0 ** -53
FLOOR_COND = 1e-6


@jit(inline="always")
def _l1(x, y, z):
    return abs(x) + abs(y) + abs(z)


@jit
def floor_t(cam, c, x0, x1, y0, y1, width, height):
    """A lower bound of the ``t`` that ``camera_hit`` computes for every hit
    of the face of constants ``c`` (``face_ray``) on the pixels of the box
    x0..x1, y0..y1, or -1.0 where no bound is certified (see above)."""
    nx = c[1] * c[5] - c[2] * c[4]
    ny = c[2] * c[3] - c[0] * c[5]
    nz = c[0] * c[4] - c[1] * c[3]
    dmin = INF
    dl1 = 0.0
    sign = 0.0
    for k in range(4):
        dx, dy, dz = pixel_dir(cam, x0 if (k & 1) == 0 else x1, y0 if k < 2 else y1, width,
                               height)
        dn = nx * dx + ny * dy + nz * dz
        if not (dn > 0.0 or dn < 0.0) or (sign != 0.0 and (dn > 0.0) != (sign > 0.0)):
            return -1.0
        sign = dn
        dmin = min(dmin, abs(dn))
        dl1 = max(dl1, _l1(dx, dy, dz))
    dl1 *= 1.0 + 1e-12
    e1 = _l1(c[0], c[1], c[2])
    e2 = _l1(c[3], c[4], c[5])
    ms = _l1(c[6], c[7], c[8])
    md = e1 * e2 * dl1
    dlo = dmin - 64.0 * UNIT * md
    if not dlo > 0.0:
        return -1.0
    r_d = 8.0 * UNIT * md / dlo
    eps = ms * dl1 * max(e1, e2) / dlo * (20.0 * UNIT + 3.0 * r_d) + 2.0 * UNIT
    za = -(c[6] * cam[9] + c[7] * cam[10] + c[8] * cam[11])
    z1 = c[0] * cam[9] + c[1] * cam[10] + c[2] * cam[11]
    z2 = c[3] * cam[9] + c[4] * cam[10] + c[5] * cam[11]
    zlo = (za + min(0.0, z1, z2) - 6.0 * eps * (abs(z1) + abs(z2))
           - 8.0 * UNIT * (ms + e1 + e2 + abs(za) + abs(z1) + abs(z2)))
    rf = (abs(cam[3] * cam[9] + cam[4] * cam[10] + cam[5] * cam[11])
          + abs(cam[6] * cam[9] + cam[7] * cam[10] + cam[8] * cam[11]))
    t_lo = zlo / (1.0 + dl1 * rf + 8.0 * UNIT * dl1 * (1.0 + rf))
    if not t_lo > 0.0:
        return -1.0
    rho = 8.0 * UNIT * e1 * e2 * ms / (dlo * t_lo) + r_d + 4.0 * UNIT
    if not max(r_d, eps, rho) <= FLOOR_COND:
        return -1.0
    return t_lo * (1.0 - 2.0 * rho) * (1.0 - 1e-12)


@jit
def depth_floor(cam, c, x0, x1, y0, y1, width, height):
    """A key at or below every key ``fragment_key`` can give the face of
    constants ``c`` on the pixels of the box x0..x1, y0..y1: ``q << 32``
    (face bits 0) with q the quantized ``floor_t``, or -1 where there is no
    bound (rounding t * depth_scale and the int conversion are monotone, so
    q never exceeds a fragment's)."""
    t = floor_t(cam, c, x0, x1, y0, y1, width, height)
    if t < 0.0:
        return -1
    q = t * cam[15]
    if not q >= 1.0:
        return 0
    if q > 0x7FFFFFFE:
        return 0x7FFFFFFE << 32
    return int(q) << 32


@jit
def fragment_key(cam, uv, alpha, threshold, n_alpha, f, c, px, py, width, height, below):
    """Visibility-buffer key of face f (constants c) at pixel (px, py), or
    EMPTY_KEY; EMPTY_KEY too when the key is not below ``below`` (the
    pixel's key so far: such a fragment cannot win, so its alpha texel is
    never read; keys only decrease, so any earlier value of the pixel's key
    gives the same buffer)."""
    dx, dy, dz = pixel_dir(cam, px, py, width, height)
    hit, t, u, v = camera_hit(dx, dy, dz, c)
    if not hit or t <= cam[14]:
        return EMPTY_KEY
    q = int(t * cam[15])
    if q > 0x7FFFFFFE:
        q = 0x7FFFFFFE
    key = (q << 32) | f
    if key >= below:
        return EMPTY_KEY
    if f < n_alpha:
        tu, tv = _uv(uv, f, u, v)
        if texel_alpha(alpha, tu, tv) < threshold:
            return EMPTY_KEY
    return key


# A face's pixels are those of its screen box (its vertices' screen bounds)
# whose centres lie within SPAN_PAD pixels of the projected triangle, row
# by row (``row_span``); the exact test decides among them.  The projected
# triangle and the exact test's acceptance region differ by rounding (some
# 1e-10 pixel), far inside the pad, so only the exact test decides a pixel
# of a face with any area on screen (tests/test_shadows.py: edges through
# pixel centres).  An edge-on face has none: the exact test's hits there
# are rounding (det ~ 0), and it is tested only along its projected segment
# (a box padded by a whole pixel also took some pixels past the segment's
# ends).  Faces whose box holds more than BIG_BOX pixels are
# queued as tiles of TILE_W x TILE_H pixels, one thread each.
SPAN_PAD = 1.0 / 1024.0
BIG_BOX = 512
TILE_W, TILE_H = 16, 8
TILE_PIXELS = TILE_W * TILE_H
# the raster queue's counter: (queued faces << QUEUE_SHIFT) | queued tiles,
# reserved by one atomic add per face (or per block of faces), so the faces'
# first tiles increase with their entry
QUEUE_SHIFT = 39
QUEUE_TILES = (1 << QUEUE_SHIFT) - 1
QUEUE_MAX_FACES = 1 << 23        # more faces than this are never queued (raster in place)
ENTRY = 7                        # a queue entry: face, first tile, x0, y0, x1, y1, tiles_x


@jit(inline="always")
def _screen(cam, verts, v, width, height):
    """Camera depth and screen position (pixel units, centres at integers)
    of vertex v."""
    rx = verts[v, 0] - cam[0]
    ry = verts[v, 1] - cam[1]
    rz = verts[v, 2] - cam[2]
    z = rx * cam[9] + ry * cam[10] + rz * cam[11]
    x = rx * cam[3] + ry * cam[4] + rz * cam[5]
    y = rx * cam[6] + ry * cam[7] + rz * cam[8]
    return (z, (x / z / cam[12] + 1.0) * (width / 2.0) - 0.5,
            (1.0 - y / z / cam[13]) * (height / 2.0) - 0.5)


@jit(inline="always")
def _pixel_lo(v, n):
    """ceil(v - SPAN_PAD) clamped to [0, n - 1] (compared as floats first:
    no out-of-range float is ever turned into an int)."""
    v = v - SPAN_PAD
    if not v > 0.0:
        return 0
    if v > n - 1:
        return n - 1
    return int(math.ceil(v))


@jit(inline="always")
def _pixel_hi(v, n):
    """floor(v + SPAN_PAD) clamped to [-1, n - 1]."""
    v = v + SPAN_PAD
    if not v < n - 1:
        return n - 1
    if v < -1.0:
        return -1
    return int(math.floor(v))


@jit
def face_screen(cam, verts, faces, f, width, height):
    """Face f on screen: ``(s, x0, x1, y0, y1)``, ``s`` its vertices' screen
    positions ``(x0, y0, x1, y1, x2, y2)``, then its pixel box clipped to the
    image; the box is empty (``x1 < x0``) when the face is off screen or
    crosses the camera's near plane (such faces are not drawn)."""
    z0, sx0, sy0 = _screen(cam, verts, faces[f, 0], width, height)
    z1, sx1, sy1 = _screen(cam, verts, faces[f, 1], width, height)
    z2, sx2, sy2 = _screen(cam, verts, faces[f, 2], width, height)
    s = (sx0, sy0, sx1, sy1, sx2, sy2)
    near = cam[14]
    if not (z0 > near and z1 > near and z2 > near):
        return s, 0, -1, 0, -1
    xa = _pixel_lo(min(sx0, sx1, sx2), width)
    xb = _pixel_hi(max(sx0, sx1, sx2), width)
    ya = _pixel_lo(min(sy0, sy1, sy2), height)
    yb = _pixel_hi(max(sy0, sy1, sy2), height)
    if xb < xa or yb < ya:
        return s, 0, -1, 0, -1
    return s, xa, xb, ya, yb


@jit(inline="always")
def _edge_span(xa, ya, xb, yb, lo, hi, x_lo, x_hi):
    """[x_lo, x_hi] grown by the x-range of edge a-b within lo <= y <= hi."""
    y0 = min(ya, yb)
    y1 = max(ya, yb)
    a = max(y0, lo)
    b = min(y1, hi)
    if a > b:
        return x_lo, x_hi
    xm = min(xa, xb)
    xM = max(xa, xb)
    if y1 == y0:
        return min(x_lo, xm), max(x_hi, xM)
    k = (xb - xa) / (yb - ya)
    xa_ = min(max(xa + (a - ya) * k, xm), xM)
    xb_ = min(max(xa + (b - ya) * k, xm), xM)
    return min(x_lo, xa_, xb_), max(x_hi, xa_, xb_)


@jit
def row_span(s, py, x0, x1):
    """Pixels ``(xa, xb)`` of row py (within [x0, x1]) whose centres lie
    within SPAN_PAD of the projected triangle ``s`` (empty: xb < xa).  The
    triangle meets the band |y - py| <= SPAN_PAD in a convex set whose x
    extent is that of its edges' parts in the band."""
    lo = py - SPAN_PAD
    hi = py + SPAN_PAD
    x_lo = INF
    x_hi = -INF
    x_lo, x_hi = _edge_span(s[0], s[1], s[2], s[3], lo, hi, x_lo, x_hi)
    x_lo, x_hi = _edge_span(s[2], s[3], s[4], s[5], lo, hi, x_lo, x_hi)
    x_lo, x_hi = _edge_span(s[4], s[5], s[0], s[1], lo, hi, x_lo, x_hi)
    if x_lo > x_hi:
        return 0, -1
    return max(_pixel_lo(x_lo, x1 + 1), x0), _pixel_hi(x_hi, x1 + 1)


@jit(inline="always")
def raster_pixel(cam, uv, alpha, threshold, n_alpha, f, c, floor, px, py, keys, width, height):
    """Min the key of face f (constants c, ``depth_floor`` floor) at pixel
    (px, py) into ``keys`` (the nearest fragment wins, ties the lowest
    face, whatever the order); a pixel whose key is at or below the floor
    already is left as it is."""
    q = py * width + px
    below = keys[q]
    if floor >= below:
        return
    key = fragment_key(cam, uv, alpha, threshold, n_alpha, f, c, px, py, width, height, below)
    if key != EMPTY_KEY:
        atomic_min_i64(keys, q, key)


@jit
def raster_face(cam, verts, faces, uv, alpha, threshold, n_alpha, f, s, x0, x1, y0, y1, keys,
                width, height):
    """Every pixel of face f (screen positions s, box x0..x1, y0..y1), by
    one thread: row by row over the triangle's span."""
    c = face_ray(cam, verts, faces, f)
    floor = depth_floor(cam, c, x0, x1, y0, y1, width, height)
    for py in range(y0, y1 + 1):
        xa, xb = row_span(s, py, x0, x1)
        for px in range(xa, xb + 1):
            raster_pixel(cam, uv, alpha, threshold, n_alpha, f, c, floor, px, py, keys, width,
                         height)


@jit(inline="always")
def box_tiles(x0, x1, y0, y1):
    """(tiles_x, tiles) of a box cut into TILE_W x TILE_H tiles."""
    tx = (x1 - x0) // TILE_W + 1
    return tx, tx * ((y1 - y0) // TILE_H + 1)


@jit(inline="always")
def queue_value(x0, x1, y0, y1):
    """What a face with this box adds to the queue's counter."""
    tx, nt = box_tiles(x0, x1, y0, y1)
    return (1 << QUEUE_SHIFT) + nt


@jit(inline="always")
def write_entry(entries, old, f, x0, x1, y0, y1):
    """Queue face f (box x0..x1, y0..y1) where the counter stood at ``old``
    (its entry and first tile)."""
    e = old >> QUEUE_SHIFT
    tx, nt = box_tiles(x0, x1, y0, y1)
    entries[e, 0] = f
    entries[e, 1] = old & QUEUE_TILES
    entries[e, 2] = x0
    entries[e, 3] = y0
    entries[e, 4] = x1
    entries[e, 5] = y1
    entries[e, 6] = tx


@jit
def find_entry(entries, n_entries, tile):
    """The queue entry holding tile number ``tile``: the last one whose
    first tile is <= it (first tiles increase with the entry index)."""
    lo = 0
    hi = n_entries - 1
    while lo < hi:
        mid = (lo + hi + 1) >> 1
        if entries[mid, 1] <= tile:
            lo = mid
        else:
            hi = mid - 1
    return lo


@jit
def raster_tile(cam, verts, faces, uv, alpha, threshold, n_alpha, entries, n_entries, tile, lane,
                keys, width, height):
    """Pixel ``lane`` (0 .. TILE_PIXELS - 1, row major) of queued tile number
    ``tile`` (the same pixels and tests as ``raster_face``)."""
    e = find_entry(entries, n_entries, tile)
    t = tile - entries[e, 1]
    tx = entries[e, 6]
    ty = t // tx
    px = entries[e, 2] + (t - ty * tx) * TILE_W + (lane % TILE_W)
    py = entries[e, 3] + ty * TILE_H + lane // TILE_W
    if px <= entries[e, 4] and py <= entries[e, 5]:
        f = entries[e, 0]
        s, x0, x1, y0, y1 = face_screen(cam, verts, faces, f, width, height)
        xa, xb = row_span(s, py, x0, x1)
        if xa <= px <= xb:
            raster_pixel(cam, uv, alpha, threshold, n_alpha, f, face_ray(cam, verts, faces, f),
                         -1, px, py, keys, width, height)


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
def stratum_point(params, r1, r2, k):
    """Sample k of a pixel in the unit square: stratum k (row major) of the
    ``params[3] x params[4]`` grid, jittered inside it by point k of the R2
    sequence rotated by the pixel's (r1, r2).  Cheap on purpose (no integer
    division): it runs once per ray."""
    nsx = params[3]
    inv_x = params[9]
    ib = math.floor((k + 0.5) * inv_x)          # k // nsx, exact for k < 2^40
    ia = k - ib * nsx
    j1 = r1 + (k + 1) * R2_A1
    j1 -= math.floor(j1)
    j2 = r2 + (k + 1) * R2_A2
    j2 -= math.floor(j2)
    return (ia + j1) * inv_x, (ib + j2) * params[10]


@jit(inline="always")
def light_sample(light, params, r1, r2, k):
    """Sample k of a pixel on the light: ``stratum_point`` on its rectangle."""
    a, b = stratum_point(params, r1, r2, k)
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


# per covered pixel, one column of a (PIXEL_STATE, n) array (structure of
# arrays: the pixels of a warp read neighbouring addresses):
# ray_frame (7, grid units), A (3), B (3), r1, r2
PIXEL_STATE = 15


@jit
def pixel_setup(cam, light, verts, faces, uv, texture, colours, keys, params, origin, pitch,
                width, height, seed, q, state, c):
    """Pixel q's constant part into column c of ``state``: its shadow-ray
    frame in grid units (``ray_frame``), its jitter rotation and the
    lighting terms ``A``, ``B`` (pixel = A + B x visible fraction, see
    ``_terms``).  False where no triangle covers the pixel."""
    ok, px, py, pz, nx, ny, nz, f, u, v = surface(cam, verts, faces, keys, width, height, q)
    if not ok:
        return False
    r, g, b = _albedo(uv, texture, colours, params, f, u, v)
    ar, ag, ab, br, bg, bb = _terms(light, params, r, g, b, px, py, pz, nx, ny, nz)
    gx, gy, gz, ngx, ngy, ngz, cg = ray_frame(params, origin, pitch, px, py, pz, nx, ny, nz)
    r1, r2 = pixel_rotation(seed, q)
    state[0, c] = gx
    state[1, c] = gy
    state[2, c] = gz
    state[3, c] = ngx
    state[4, c] = ngy
    state[5, c] = ngz
    state[6, c] = cg
    state[7, c] = ar
    state[8, c] = ag
    state[9, c] = ab
    state[10, c] = br
    state[11, c] = bg
    state[12, c] = bb
    state[13, c] = r1
    state[14, c] = r2
    return True


@jit
def pixel_count(pyr, meta, top, nz, nw, light_g, params, state, c, k0, k1, step):
    """How many of the samples k0, k0 + step, .. < k1 of the pixel in column
    c of ``state`` are seen (``sample_visible``)."""
    n = 0
    for k in range(k0, k1, step):
        if sample_visible(pyr, meta, top, nz, nw, light_g, params, state, c, k):
            n += 1
    return n


@jit
def pixel_finish(q, ok, count, spp, state, c, params, image, visible):
    """Pixel q's colour from ``count`` of spp samples seen (the background
    and visible = -1 where ``not ok``)."""
    if not ok:
        _background(image, q, params)
        visible[q] = -1.0
        return
    vis = count / spp
    image[q, 0] = state[7, c] + state[10, c] * vis
    image[q, 1] = state[8, c] + state[11, c] * vis
    image[q, 2] = state[9, c] + state[12, c] * vis
    visible[q] = vis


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


# ------------------------------------------------------------ ambient occlusion

# sin and cos by their Taylor polynomials on [0, pi/2] (the first omitted
# terms are below 3e-16): libm's sin and cos are not the same function on
# the CPU and on the GPU, plain + and * (rounded alike, no FMA) are.
# Coefficients: (-1)^n / (2n + 1)! and (-1)^n / (2n)!.
HALF_PI = 0.5 * math.pi


@jit(inline="always")
def _cos_sin_quarter(x):
    """(cos x, sin x) for x in [0, pi/2]."""
    x2 = x * x
    s = -8.22063524662433e-18
    s = s * x2 + 2.8114572543455206e-15
    s = s * x2 - 7.647163731819816e-13
    s = s * x2 + 1.6059043836821613e-10
    s = s * x2 - 2.505210838544172e-08
    s = s * x2 + 2.7557319223985893e-06
    s = s * x2 - 0.0001984126984126984
    s = s * x2 + 0.008333333333333333
    s = s * x2 - 0.16666666666666666
    s = s * x2 + 1.0
    c = 4.110317623312165e-19
    c = c * x2 - 1.5619206968586225e-16
    c = c * x2 + 4.779477332387385e-14
    c = c * x2 - 1.1470745597729725e-11
    c = c * x2 + 2.08767569878681e-09
    c = c * x2 - 2.755731922398589e-07
    c = c * x2 + 2.48015873015873e-05
    c = c * x2 - 0.001388888888888889
    c = c * x2 + 0.041666666666666664
    c = c * x2 - 0.5
    c = c * x2 + 1.0
    s = s * x
    return c, s


@jit
def cos_sin_turn(b):
    """(cos, sin) of the angle 2 pi b, b in [0, 1): the quadrant picked
    exactly, the rest by ``_cos_sin_quarter``."""
    t = 4.0 * b
    qd = int(math.floor(t))
    c, s = _cos_sin_quarter((t - qd) * HALF_PI)
    if qd == 0:
        return c, s
    if qd == 1:
        return -s, c
    if qd == 2:
        return -c, -s
    return s, -c


@jit
def tangent_frame(nx, ny, nz):
    """Two unit tangents (t, b) of unit normal n, (t, b, n) right-handed
    (Duff et al. 2017, branchless but for the sign)."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny)


@jit(inline="always")
def hemisphere_local(params, r1, r2, k):
    """Direction k of a pixel in its tangent frame, cosine weighted:
    ``stratum_point`` (a, b) by Malley's method (the point (sqrt(a), 2 pi b)
    of the unit disk lifted to the hemisphere)."""
    a, b = stratum_point(params, r1, r2, k)
    r = math.sqrt(a)
    c, s = cos_sin_turn(b)
    return r * c, r * s, math.sqrt(max(0.0, 1.0 - a))


@jit
def hemisphere_row(params, seed, normals, p, rays, out):
    """The ``rays`` unit directions of point p (rows p * rays ..): the AO
    renderer's directions for a given normal and jitter seed."""
    nx = normals[p, 0]
    ny = normals[p, 1]
    nz = normals[p, 2]
    tx, ty, tz, bx, by, bz = tangent_frame(nx, ny, nz)
    r1, r2 = pixel_rotation(seed, p)
    for k in range(rays):
        lx, ly, lz = hemisphere_local(params, r1, r2, k)
        r = p * rays + k
        out[r, 0] = lx * tx + ly * bx + lz * nx
        out[r, 1] = lx * ty + ly * by + lz * ny
        out[r, 2] = lx * tz + ly * bz + lz * nz


# per covered pixel: start (3, grid units), the tangent frame scaled to the
# rays' length in grid units (T, B, N: 9), albedo (3), r1, r2
AO_STATE = 17


@jit
def ao_setup(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width, height,
             seed, q, state, c):
    """Pixel q's constant part into column c of ``state``: the start of its
    rays (the surface point pushed ``bias`` along the camera-facing normal,
    grid units), its tangent frame scaled by ``max_distance`` in grid units
    (a ray's end is start + lx T + ly B + lz N), its albedo and its jitter
    rotation.  False where no triangle covers the pixel."""
    ok, px, py, pz, nx, ny, nz, f, u, v = surface(cam, verts, faces, keys, width, height, q)
    if not ok:
        return False
    r, g, b = _albedo(uv, texture, colours, params, f, u, v)
    bias = params[0]
    md = params[11]
    tx, ty, tz, bx, by, bz = tangent_frame(nx, ny, nz)
    state[0, c] = (px + bias * nx - origin[0]) / pitch[0]
    state[1, c] = (py + bias * ny - origin[1]) / pitch[1]
    state[2, c] = (pz + bias * nz - origin[2]) / pitch[2]
    state[3, c] = md * tx / pitch[0]
    state[4, c] = md * ty / pitch[1]
    state[5, c] = md * tz / pitch[2]
    state[6, c] = md * bx / pitch[0]
    state[7, c] = md * by / pitch[1]
    state[8, c] = md * bz / pitch[2]
    state[9, c] = md * nx / pitch[0]
    state[10, c] = md * ny / pitch[1]
    state[11, c] = md * nz / pitch[2]
    state[12, c] = r
    state[13, c] = g
    state[14, c] = b
    r1, r2 = pixel_rotation(seed, q)
    state[15, c] = r1
    state[16, c] = r2
    return True


@jit(inline="always")
def ao_end(params, state, c, k):
    """End of ray k of the pixel in column c (grid units)."""
    lx, ly, lz = hemisphere_local(params, state[15, c], state[16, c], k)
    return (state[0, c] + lx * state[3, c] + ly * state[6, c] + lz * state[9, c],
            state[1, c] + lx * state[4, c] + ly * state[7, c] + lz * state[10, c],
            state[2, c] + lx * state[5, c] + ly * state[8, c] + lz * state[11, c])


@jit
def ao_free(pyr, meta, top, nz, nw, params, state, c, k):
    """Whether ray k of the pixel in column c of ``state`` escapes (meets no
    set voxel): the one per-ray body of the AO renderer."""
    ex, ey, ez = ao_end(params, state, c, k)
    return not segment_occluded(pyr, meta, top, nz, nw, state[0, c], state[1, c], state[2, c],
                                ex, ey, ez)


@jit
def ao_count(pyr, meta, top, nz, nw, params, state, c, k0, k1, step):
    """How many of the rays k0, k0 + step, .. < k1 of the pixel in column c
    escape."""
    n = 0
    for k in range(k0, k1, step):
        if ao_free(pyr, meta, top, nz, nw, params, state, c, k):
            n += 1
    return n


@jit
def ao_finish(q, ok, count, rays, state, c, params, image, visible):
    """Pixel q's colour: albedo x the fraction of escaping rays (stored in
    ``visible``); the background and -1 where ``not ok``."""
    if not ok:
        _background(image, q, params)
        visible[q] = -1.0
        return
    vis = count / rays
    image[q, 0] = state[12, c] * vis
    image[q, 1] = state[13, c] * vis
    image[q, 2] = state[14, c] * vis
    visible[q] = vis


@jit
def ao_pixel_rays(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width,
                  height, seed, q, rays, state, c, points, normals, starts, ends, row):
    """Write the ``rays`` AO segments of covered pixel q from row ``row`` on:
    the surface point and normal (world), and the start and end in grid
    units, bit for bit what the renderer traces."""
    ok, px, py, pz, nx, ny, nz, f, u, v = surface(cam, verts, faces, keys, width, height, q)
    ao_setup(cam, verts, faces, uv, texture, colours, keys, params, origin, pitch, width, height,
             seed, q, state, c)
    for k in range(rays):
        ex, ey, ez = ao_end(params, state, c, k)
        r = row + k
        points[r, 0] = px
        points[r, 1] = py
        points[r, 2] = pz
        normals[r, 0] = nx
        normals[r, 1] = ny
        normals[r, 2] = nz
        starts[r, 0] = state[0, c]
        starts[r, 1] = state[1, c]
        starts[r, 2] = state[2, c]
        ends[r, 0] = ex
        ends[r, 1] = ey
        ends[r, 2] = ez
