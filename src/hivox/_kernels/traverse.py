"""Per-ray traversal of the xy-mip pyramid with the paper's adaptive column
mask (section 3.1.1), shared by the CPU and CUDA drivers.

Rules of this module (as in :mod:`hivox._kernels.raster`): plain scalar
functions compiled with ``numba.njit`` and no signature, so the
``njit(parallel=True)`` drivers (``backends/cpu/trace.py``) and the
``numba.cuda.jit`` kernels (``backends/cuda/trace.py``) run the very same
bodies; no allocation, no NumPy calls, no recursion, no ``fastmath``.

Data
----
The pyramid is packed into one flat ``uint32`` array ``pyr``: level ``L``
(``hierarchy.levels[L]``, shape ``(X_L, Y_L, nz)``, words ``(X_L, Y_L, nw)``)
starts at ``meta[L, 0]``, and ``meta[L, 1:3] = (X_L, Y_L)``; word ``w`` of
column ``(I, J)`` is ``pyr[meta[L, 0] + (I * Y_L + J) * nw + w]``.  Column
``(I, J)`` of level ``L`` is the OR of the finest columns
``[I 2^L, (I+1) 2^L) x [J 2^L, (J+1) 2^L)`` with the full z resolution kept,
so one word tells which of 32 z cells of the whole block are occupied.

Everything is in GRID UNITS (``hivox.grid``): voxel ``(i, j, k)`` is the
closed box ``[i, i+1] x [j, j+1] x [k, k+1]``.  A ray is ``p(t) = o + t d``
for ``t`` in ``[0, t1]``; a segment is the ray with ``d = e - o`` and
``t1 = 1``.  The question answered is exact and closed: which set voxel's
closed box does the closed segment meet first (or at all)?

Algorithm
---------
1. Clip ``[0, t1]`` to the closed grid box ``[0, nx] x [0, ny] x [0, nz]``
   (slab test, ``clip``): ``[t_lo, t_hi]``; empty means no hit.  Before
   that, a ray of any magnitude is brought into a safe range without
   changing its answer (SCALE: a power-of-two factor on the direction), and
   a ray starting outside the box is walked from where it enters it (FAR
   ORIGINS); both are described where they are done, below ``trace``.
2. Walk the pyramid top-down without recursion.  The whole state is the
   current level ``L``, the current column ``(I, J)`` of that level, the
   parameter ``t_in`` (and height ``z_in``) where the ray entered it, and
   the parameters ``tx``, ``ty`` where it leaves it through its next x and
   y faces: a fixed handful of scalars, never a stack.  Each iteration:

   - ADAPTIVE COLUMN MASK: the ray is inside the column's closed prism for
     ``t`` in ``[t_in, t_out]``, ``t_out = min(tx, ty, t_hi)``; there its
     height runs over ``[z_lo, z_hi]`` (z is monotone along a ray), which
     meets the closed cells ``k0 = ceil(z_lo) - 1 .. k1 = floor(z_hi)``.
     Only those bits of the column's words are tested (paper Figure 10b),
     so a column is refined only if the ray's own z-range in it holds a set
     voxel.  At level 0 this test is exact: the closed segment meets the
     closed voxel box iff its z-range in the voxel's column meets
     ``[k, k+1]``.
   - occupied and ``L > 0``: DESCEND.  ``L -= 1`` and pick, of the 2x2
     children, the one whose closed box holds ``p(t_in)``; ``t_in`` stays.
   - occupied and ``L == 0``: HIT.  For ``first_hit`` the first set bit in
     ray order and its entry parameter give ``(t, voxel)``.
   - empty: STEP to the neighbouring column across the nearer of the x and
     y exit faces (``t_in = min(tx, ty)``: the same number the previous
     column used as its exit, so no gap can open between columns), then
     ASCEND while the step left the parent block (the new index is even
     after a +1 step, odd after a -1 step): the state is restarted one
     level up from the current point, which is what makes empty space
     cost one column test per coarse block.
   The ray's columns are visited in increasing ``t``, so the first occupied
   level-0 column holds the first hit.  Every iteration either descends
   (at most ``len(levels)`` times in a row) or moves the column index one
   step along the ray, so the walk terminates.
3. The "flat" baseline is the same walk started at ``top = 0``: a
   finest-level column DDA with the same column mask and no hierarchy.

Cost, counted on the renderer's shadow rays of the knot (rays from the
surface to an area light): 4.5-5.5 column tests per ray at 128^3 and 5.8
at 512^3 for the hierarchical walk, against 22.5 and 92.5 for the flat one.
At 1024^3 (nz = 1024, 32 words per column) the same rays make 8.9 column
tests and 16 word fetches per ray (counted by the pure-Python walk on the
knot's rays).  On CUDA the walk is one thread's straight-line code
(everything inlined, no local memory, about 95 registers of a renderer's
rays kernel) and is compiled without FMA contraction, so it rounds, and
answers, exactly as the CPU does.

Negative directions need no mirroring (the paper mirrors texture
coordinates): the step signs ``sx, sy`` and the exit faces are chosen per
sign.  Robustness tricks, each named where it is used:

- ``d == 0`` (+0 and -0 alike): compared with ``== 0.0``, never divided by,
  so no ``inf``/``nan`` is formed; the exit parameter is ``inf``.
- no ``t * 0`` with ``t = inf``: a coordinate whose direction is 0 is the
  origin's (``_at``).
- exact ends: ``p(t1)`` is the given end point, not ``o + 1 * d`` (which
  can be off by an ulp), so a segment ending exactly on a face touches the
  voxel behind it.
- exit parameters are true divisions ``(face - o) / d``, not products with
  a reciprocal: equal real quotients round to equal numbers, so a ray
  through a column corner is seen as a tie.
- closed start: when ``p(t_in)`` lies exactly on a face between two
  children, the child BEHIND it (the one the ray leaves) is taken; the walk
  tests it over the single point and steps on at once, so an origin on a
  face or edge touches the voxels behind it.
- corner probe: a tie ``tx == ty`` (the ray passes exactly through a
  vertical column edge) steps x first; the one column that the x-then-y
  step skips touches the ray only at that point, and its finest column is
  probed there directly.
- side runs: a ray with ``dx == 0`` lying exactly on a grid plane
  ``x = X`` touches the columns on both sides along its whole length; the
  walk is run once with the "-" side and once with the "+" side picked at
  every tie (likewise for y: at most 4 runs, only for such rays; one loop
  over a 4-bit set of runs, which keeps the state small).
- cells past the last column of an odd level hold nothing (never read).
- a ray parallel to z (``dx == dy == 0``) has no next column: the walk
  stops even when ``t_hi`` is infinite.
"""

import math

from .._jit import jit
from .raster import word_mask

INF = math.inf


@jit(inline="always")
def _at(o, d, e, t, t1):
    """Coordinate of p(t) along one axis."""
    if t == t1:
        return e          # exact ends: the given end point, not o + 1 * d
    if d == 0.0:
        return o          # no t * 0 with t = inf (handles d = +/-0)
    return o + t * d


@jit(inline="always")
def _exit(i, s, o, d):
    """Parameter where the ray leaves cell i (size s) along one axis."""
    if d > 0.0:
        return ((i + 1) * s - o) / d     # true division: equal quotients tie
    if d < 0.0:
        return (i * s - o) / d
    return INF                           # d = +/-0: never leaves


@jit(inline="always")
def _pick(c, inv_s, lo, hi, d, side):
    """Cell (size s = 1 / inv_s, index clamped to [lo, hi]) whose closed box
    holds coordinate c; on a face between two cells, the one BEHIND the ray
    (closed start), or the ``side`` one (0: lower, 1: upper) when d == 0."""
    q = c * inv_s                        # s is a power of two: exact, no division
    i = int(math.floor(q))
    if q == i:
        if d > 0.0 or (d == 0.0 and side == 0):
            i -= 1
    if i < lo:
        i = lo
    if i > hi:
        i = hi
    return i


@jit(inline="always")
def slab(o, d, lo, hi, t_lo, t_hi):
    """Clip [t_lo, t_hi] to the closed slab lo <= o + t d <= hi (an empty
    interval, t_lo > t_hi, when the ray misses it)."""
    if d == 0.0:                         # handles d = +/-0: parallel to the slab
        if o < lo or o > hi:
            return 1.0, 0.0
        return t_lo, t_hi
    ta = (lo - o) / d
    tb = (hi - o) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t_lo, ta), min(t_hi, tb)


@jit(inline="always")
def _slab(o, d, n, t_lo, t_hi):
    """Clip [t_lo, t_hi] to the grid's closed slab 0 <= o + t d <= n."""
    return slab(o, d, 0.0, n, t_lo, t_hi)


@jit
def box_entry(q0, q1, q2, d0, d1, d2, tmax, l0, l1, l2, h0, h1, h2):
    """Entry parameter of the ray q + t d, 0 <= t <= tmax, into the closed box
    [l, h]; -1.0 when it misses (the tiled grid's search for the tiles a ray
    meets).  A zero direction component keeps the ray in its slab or out of
    the box (never 0 * inf)."""
    t0, t1 = slab(q0, d0, l0, h0, 0.0, tmax)
    t0, t1 = slab(q1, d1, l1, h1, t0, t1)
    t0, t1 = slab(q2, d2, l2, h2, t0, t1)
    return t0 if t0 <= t1 else -1.0


@jit(inline="always")
def _cells(zlo, zhi, nz):
    """Closed z cells k0..k1 (clamped to the grid) met by heights [zlo, zhi]."""
    k0 = int(math.ceil(zlo)) - 1
    k1 = int(math.floor(zhi))
    if k0 < 0:
        k0 = 0
    if k1 > nz - 1:
        k1 = nz - 1
    return k0, k1


@jit
def column_any(pyr, base, k0, k1):
    """Whether any bit k0..k1 of the column whose words start at pyr[base]
    is set: the adaptive column mask, one word fetch per 32 cells."""
    for w in range(k0 >> 5, (k1 >> 5) + 1):
        if (pyr[base + w] & word_mask(w, k0, k1)) != 0:
            return True
    return False


@jit
def first_set(pyr, base, k0, k1, up):
    """The first set cell of k0..k1 in ray order (lowest when ``up``, else
    highest), or -1."""
    if up:
        for w in range(k0 >> 5, (k1 >> 5) + 1):
            v = pyr[base + w] & word_mask(w, k0, k1)
            if v != 0:
                b = 0
                while (v >> b) & 1 == 0:
                    b += 1
                return 32 * w + b
    else:
        for w in range(k1 >> 5, (k0 >> 5) - 1, -1):
            v = pyr[base + w] & word_mask(w, k0, k1)
            if v != 0:
                b = 31
                while (v >> b) & 1 == 0:
                    b -= 1
                return 32 * w + b
    return -1


@jit(inline="always")
def _voxel_entry(t_in, k, oz, dz):
    """Parameter where the ray enters cell k of a column it entered at t_in."""
    if dz > 0.0:
        return max(t_in, (k - oz) / dz)
    if dz < 0.0:
        return max(t_in, (k + 1 - oz) / dz)
    return t_in


@jit(inline="always")
def _ascend(a, b, sa, lvl, top, s, inv_s):
    """ASCEND after a step of ``sa`` along column axis a (b the other one):
    up a level while the step left the parent block.  Returns
    ``(a, b, lvl, s, inv_s, up)``, ``up`` whether the level changed."""
    up = False
    while lvl < top and (a & 1) == (0 if sa > 0 else 1):
        a >>= 1
        b >>= 1
        lvl += 1
        s *= 2.0
        inv_s *= 0.5
        up = True
    return a, b, lvl, s, inv_s, up


@jit
def _probe(pyr, meta, nz, nw, px, py, z, dz, first):
    """Closed cells of finest column (px, py) at height z: the corner probe.
    Returns the hit cell or -1."""
    if px < 0 or py < 0 or px >= meta[0, 1] or py >= meta[0, 2]:
        return -1
    k0, k1 = _cells(z, z, nz)
    if k0 > k1:
        return -1
    base = meta[0, 0] + (px * meta[0, 2] + py) * nw
    if not first:
        return k0 if column_any(pyr, base, k0, k1) else -1
    return first_set(pyr, base, k0, k1, dz >= 0.0)


@jit
def walk(pyr, meta, top, nz, nw, ox, oy, oz, dx, dy, dz, ex, ey, ez, t1, t_lo, t_hi,
         side_x, side_y, first):
    """One top-down walk of the pyramid from level ``top`` over
    ``[t_lo, t_hi]`` (already clipped to the grid).  Returns
    ``(hit, t, i, j, k)``; with ``first=False`` it stops at any hit and ``t``
    is only a bound."""
    sx = 1 if dx > 0.0 else (-1 if dx < 0.0 else 0)
    sy = 1 if dy > 0.0 else (-1 if dy < 0.0 else 0)
    lvl = top
    s = 1.0                              # cell size of the level, a power of two
    inv_s = 1.0
    for _ in range(top):
        s *= 2.0
        inv_s *= 0.5
    # the current level's layout, reloaded only when the level changes
    off = meta[lvl, 0]
    X = meta[lvl, 1]
    Y = meta[lvl, 2]
    t_in = t_lo
    z_in = _at(oz, dz, ez, t_in, t1)
    I = _pick(_at(ox, dx, ex, t_in, t1), inv_s, 0, X - 1, dx, side_x)
    J = _pick(_at(oy, dy, ey, t_in, t1), inv_s, 0, Y - 1, dy, side_y)
    tx = _exit(I, s, ox, dx)
    ty = _exit(J, s, oy, dy)
    while True:
        t_next = min(tx, ty)
        t_out = min(t_next, t_hi)
        z_out = _at(oz, dz, ez, t_out, t1)
        # cells past the last column of an odd level hold nothing
        if I < X and J < Y:
            k0, k1 = _cells(min(z_in, z_out), max(z_in, z_out), nz)
            if k0 <= k1:
                base = off + (I * Y + J) * nw
                if column_any(pyr, base, k0, k1):
                    if lvl == 0:
                        if not first:
                            return True, t_in, I, J, k0
                        k = first_set(pyr, base, k0, k1, dz >= 0.0)
                        return True, _voxel_entry(t_in, k, oz, dz), I, J, k
                    # DESCEND into the child holding p(t_in) (closed start)
                    lvl -= 1
                    s *= 0.5
                    inv_s *= 2.0
                    off = meta[lvl, 0]
                    X = meta[lvl, 1]
                    Y = meta[lvl, 2]
                    I = _pick(_at(ox, dx, ex, t_in, t1), inv_s, 2 * I, 2 * I + 1, dx, side_x)
                    J = _pick(_at(oy, dy, ey, t_in, t1), inv_s, 2 * J, 2 * J + 1, dy, side_y)
                    tx = _exit(I, s, ox, dx)
                    ty = _exit(J, s, oy, dy)
                    continue
        # a ray parallel to z has no next column, even when t_hi is infinite
        if t_next > t_hi or t_next == INF:
            return False, INF, -1, -1, -1
        if tx <= ty:
            if tx == ty:
                # corner probe: the ray passes exactly through a column edge;
                # the side column the x-then-y step skips is touched there only
                px = int((I + 1) * s) - 1 if sx > 0 else int(I * s)
                py = int((J + 1) * s) if sy > 0 else int(J * s) - 1
                k = _probe(pyr, meta, nz, nw, px, py, z_out, dz, first)
                if k >= 0:
                    return True, tx, px, py, k
            I += sx
            t_in = tx
            z_in = z_out
            if I < 0 or I >= X:
                return False, INF, -1, -1, -1
            # ASCEND while the step left the parent block
            I, J, lvl, s, inv_s, up = _ascend(I, J, sx, lvl, top, s, inv_s)
            tx = _exit(I, s, ox, dx)
            if up:
                ty = _exit(J, s, oy, dy)
        else:
            J += sy
            t_in = ty
            z_in = z_out
            if J < 0 or J >= Y:
                return False, INF, -1, -1, -1
            J, I, lvl, s, inv_s, up = _ascend(J, I, sy, lvl, top, s, inv_s)
            ty = _exit(J, s, oy, dy)
            if up:
                tx = _exit(I, s, ox, dx)
        if up:
            off = meta[lvl, 0]
            X = meta[lvl, 1]
            Y = meta[lvl, 2]


@jit(inline="always")
def _sides(o, d, n):
    """Side runs for one axis as a 2-bit set (bit 0: the "-" side, bit 1:
    the "+" side).  Both only for a ray with d == 0 lying exactly on an inner
    grid plane; one side otherwise (the inner one on the grid's own faces)."""
    if d == 0.0 and o == math.floor(o):
        if o <= 0.0:
            return 2
        if o >= n:
            return 1
        return 3
    return 1


@jit
def trace(pyr, meta, top, nz, nw, ox, oy, oz, dx, dy, dz, ex, ey, ez, t1, t_lo, t_hi, first):
    """The first (``first=True``) or any set voxel met by the closed ray
    ``o + t d``, ``t`` in ``[t_lo, t_hi]`` (its clip to the grid, ``clip``),
    whose point at ``t1`` is ``e`` (grid units).  Returns
    ``(hit, t, i, j, k)``; ``t = inf`` and ``-1`` when none.  ``top`` is the
    level the walk starts at (``len(levels) - 1`` for the hierarchical
    traversal, 0 for the flat baseline)."""
    # the side runs as one 4-bit set (bit 2 * side_y + side_x): a single
    # small loop counter instead of two nested loops keeps registers low
    runs_x = _sides(ox, dx, meta[0, 1])
    runs_y = _sides(oy, dy, meta[0, 2])
    runs = 0
    for r in range(4):
        if (runs_x >> (r & 1)) & 1 and (runs_y >> (r >> 1)) & 1:
            runs |= 1 << r
    best_t = INF
    bi = -1
    bj = -1
    bk = -1
    found = False
    for r in range(4):
        if (runs >> r) & 1 == 0:
            continue
        hit, t, i, j, k = walk(pyr, meta, top, nz, nw, ox, oy, oz, dx, dy, dz, ex, ey, ez,
                               t1, t_lo, t_hi, r & 1, r >> 1, first)
        if hit:
            if not first:
                return True, t, i, j, k
            if not found or t < best_t:
                found = True
                best_t = t
                bi = i
                bj = j
                bk = k
    return found, best_t, bi, bj, bk


# ------------------------------------------------------- scale and far origins
#
# The walk above needs parameters and positions that neither overflow nor
# underflow: a direction of 1e308 voxels per unit makes every exit parameter
# subnormal (ties and the order of faces are lost), one of 1e-300 makes
# them overflow, and an origin 2^1000 voxels away makes ``o + t d`` cancel
# to nothing inside the grid.  So every ray is first brought into a safe
# range by operations that change no answer:
#
# - SCALE: the direction is multiplied by a power of two, 2^-q (exact), so
#   that its largest component lies in [1, 4); the walk's parameter is then
#   s = t 2^q, and t_max and the answer convert exactly (``_ldexp``; only a
#   subnormal result rounds).  A direction already within [2^-64, 2^64],
#   from an origin within 2^900 voxels, is used as given (q = 0: the common
#   case costs a few compares, and gives the bits scaling would).  Only
#   components below 2^-1022 of the largest lose bits (to rounding, or to 0:
#   they move the ray by less than 2^-1000 voxel across the grid).
#   A segment is scaled only to be cut to the grid's box when longer than
#   2^64 voxels (``_cut``); what is left is walked as given, ``t`` in [0, 1].
# - FAR ORIGINS: a ray starting outside the grid's box by more than the
#   box's largest extent N (``_far``) is walked from the point where it
#   enters the box (``box_point``): on the axis it enters through, that
#   coordinate IS the box face (no cancellation, however far the origin); on
#   the others it is ``o + t_lo d``, rounded once, so an entry point is
#   accurate to a few ulps of the distance travelled across the other axes
#   to reach the grid.  A ray's parameters are then counted from the entry
#   and ``t_lo`` added back once; a segment becomes the one from its entry
#   point to its end.  A nearer origin is walked from as given: its
#   positions ``o + t d`` carry a few ulps of 3 N, as inside the grid.
#
# The renderer's shadow segments start at surface points of the grid's
# scene and are walked as given (``segment_occluded``: no extra registers
# in its ray kernel); the query kernels take any ray
# (``any_segment_occluded``, ``first_hit_row``).

DBL_MAX = 1.7976931348623157e308
SAFE_LO = 2.0 ** -64                     # directions walked as given: largest component
SAFE_HI = 2.0 ** 64                      # in [SAFE_LO, SAFE_HI] ...
SAFE_ORIGIN = 2.0 ** 900                 # ... from origins within SAFE_ORIGIN voxels


@jit(inline="always")
def _largest(x, y, z):
    return max(abs(x), abs(y), abs(z))


@jit(inline="always")
def _exponent(x):
    """e with x = f 2^e, 0.5 <= |f| < 1 (frexp's; 0 for x = 0)."""
    return math.frexp(x)[1]


@jit(inline="always")
def _ldexp(x, k):
    """x 2^k: exact unless the result is subnormal; +-inf where it
    overflows (``math.ldexp`` raises there in pure Python, the simulator)."""
    if x != 0.0 and _exponent(x) + k > 1024:
        return INF if x > 0.0 else -INF
    return math.ldexp(x, k)


@jit(inline="always")
def _as_given(m):
    """Whether a ray direction whose largest component is m is walked
    unscaled (q = 0): from an origin within SAFE_ORIGIN voxels no parameter
    of the walk can then overflow, and none underflows but for crossings
    within 2^-1000 voxel of the origin."""
    return m == 0.0 or SAFE_LO <= m <= SAFE_HI


@jit(inline="always")
def _scale(dx, dy, dz, m):
    """``(dx', dy', dz', q)``: d = d' 2^q with the largest component m of d
    put into [1, 2) (SCALE)."""
    q = _exponent(m) - 1
    return _ldexp(dx, -q), _ldexp(dy, -q), _ldexp(dz, -q), q


@jit(inline="always")
def _axis_exponent(dw, p):
    """The exponent of dw / p without forming it (-2^30 for dw = 0)."""
    if dw == 0.0:
        return -(1 << 30)
    return _exponent(dw) - _exponent(p)


@jit(inline="always")
def _axis_scaled(dw, p, q):
    """(dw / p) 2^-q from the mantissas, where dw / p itself may overflow
    or be subnormal: one rounding, that of the quotient of the mantissas
    (bit for bit dw / p 2^-q whenever both are normal numbers)."""
    if dw == 0.0:
        return dw
    return _ldexp(math.frexp(dw)[0] / math.frexp(p)[0], _axis_exponent(dw, p) - q)


@jit
def _grid_direction_scaled(dwx, dwy, dwz, px, py, pz):
    """``grid_direction``'s scaled case (its own function: the common case
    compiles without it)."""
    q = max(_axis_exponent(dwx, px), _axis_exponent(dwy, py), _axis_exponent(dwz, pz)) - 1
    if q < -(1 << 29):                   # a zero direction
        return dwx / px, dwy / py, dwz / pz, 0
    return _axis_scaled(dwx, px, q), _axis_scaled(dwy, py, q), _axis_scaled(dwz, pz, q), q


@jit
def grid_direction(dwx, dwy, dwz, px, py, pz, ox, oy, oz):
    """``(dx', dy', dz', q)``: the world direction d in grid units,
    d / pitch = d' 2^q: d / pitch itself (q = 0) when ``_as_given`` from an
    origin o within SAFE_ORIGIN voxels, else formed from the mantissas with
    its largest component in [1, 4) (SCALE: no overflow, and only components
    below 2^-1022 of the largest round)."""
    dx = dwx / px
    dy = dwy / py
    dz = dwz / pz
    if (_as_given(_largest(dx, dy, dz)) and _largest(ox, oy, oz) <= SAFE_ORIGIN
            and (dx != 0.0 or dwx == 0.0) and (dy != 0.0 or dwy == 0.0)
            and (dz != 0.0 or dwz == 0.0)):
        return dx, dy, dz, 0             # the common case: d / pitch, no component lost
    return _grid_direction_scaled(dwx, dwy, dwz, px, py, pz)


@jit
def clip(meta, nz, ox, oy, oz, dx, dy, dz, t1):
    """``[0, t1]`` clipped to the grid's closed box (the slab test): empty
    (``t_lo > t_hi``) when the ray misses it."""
    t_lo, t_hi = _slab(ox, dx, meta[0, 1], 0.0, t1)
    t_lo, t_hi = _slab(oy, dy, meta[0, 2], t_lo, t_hi)
    return _slab(oz, dz, nz, t_lo, t_hi)


@jit(inline="always")
def _box_axis(o, d, n, t, leaving):
    """One coordinate of the ray's point at ``t``, where it enters
    (``leaving=False``) or leaves its clip to the box: the face itself when
    it crosses this axis' face at ``t`` (the slab's own quotient, compared
    bit for bit), else ``o + t d``."""
    if d == 0.0:
        return o                         # d = +/-0: never 0 * t
    face = n * 1.0 if (d > 0.0) == leaving else 0.0
    if (face - o) / d == t:
        return face
    return o + t * d


@jit
def box_point(meta, nz, ox, oy, oz, dx, dy, dz, t, leaving):
    """The point where the ray enters (``leaving=False``, at ``t = t_lo``) or
    leaves (at ``t = t_hi``) the grid's box (FAR ORIGINS above)."""
    return (_box_axis(ox, dx, meta[0, 1], t, leaving), _box_axis(oy, dy, meta[0, 2], t, leaving),
            _box_axis(oz, dz, nz, t, leaving))


@jit
def _cut(meta, nz, ox, oy, oz, ex, ey, ez):
    """A segment longer than SAFE_HI voxels cut to the grid's box:
    ``(meets, o', e')``, the ends moved to where it enters and leaves the
    box, clipped along its direction scaled (SCALE; from ``e / 2 - o / 2``,
    exact halves, where ``e - o`` overflows).  What is left is at most the
    box's diagonal long: the walk then takes it as given."""
    dx = ex - ox
    dy = ey - oy
    dz = ez - oz
    m = _largest(dx, dy, dz)
    half = 0
    if m > DBL_MAX:                      # e - o overflowed
        dx = 0.5 * ex - 0.5 * ox
        dy = 0.5 * ey - 0.5 * oy
        dz = 0.5 * ez - 0.5 * oz
        m = _largest(dx, dy, dz)
        half = 1
    dx, dy, dz, q = _scale(dx, dy, dz, m)
    t1 = _ldexp(1.0, q + half)
    t_lo, t_hi = clip(meta, nz, ox, oy, oz, dx, dy, dz, t1)
    if not t_lo <= t_hi:
        return False, ox, oy, oz, ex, ey, ez
    if t_hi < t1:
        ex, ey, ez = box_point(meta, nz, ox, oy, oz, dx, dy, dz, t_hi, True)
    if t_lo > 0.0:
        ox, oy, oz = box_point(meta, nz, ox, oy, oz, dx, dy, dz, t_lo, False)
    return True, ox, oy, oz, ex, ey, ez


@jit
def segment_occluded(pyr, meta, top, nz, nw, ox, oy, oz, ex, ey, ez):
    """Whether the closed segment o-e (grid units) meets a set voxel's
    closed box, the segment walked as given: the ray ``o + t (e - o)``,
    ``t`` in ``[0, 1]``.  Exact for a segment no longer than SAFE_HI voxels
    from an origin whose distance to the grid is not much larger than the
    grid (the renderer's shadow segments, from surface points of the
    grid's scene); ``any_segment_occluded`` takes any."""
    dx = ex - ox
    dy = ey - oy
    dz = ez - oz
    t_lo, t_hi = clip(meta, nz, ox, oy, oz, dx, dy, dz, 1.0)
    if not t_lo <= t_hi:
        return False
    hit, t, i, j, k = trace(pyr, meta, top, nz, nw, ox, oy, oz, dx, dy, dz, ex, ey, ez, 1.0,
                            t_lo, t_hi, False)
    return hit


@jit(inline="always")
def _far(meta, nz, ox, oy, oz):
    """Whether the point lies farther outside the grid's box than the box's
    largest extent N, along some axis (FAR ORIGINS)."""
    n = max(meta[0, 1], meta[0, 2], nz)
    return (ox < -n or oy < -n or oz < -n or ox > meta[0, 1] + n or oy > meta[0, 2] + n
            or oz > nz + n)


@jit
def any_segment_occluded(pyr, meta, top, nz, nw, ox, oy, oz, ex, ey, ez):
    """``segment_occluded`` of any closed segment o-e with finite grid
    coordinates: one longer than SAFE_HI voxels is first cut to the grid's
    box (SCALE), one starting far outside the box is walked from its entry
    point to ``e`` (FAR ORIGINS)."""
    if _largest(ex - ox, ey - oy, ez - oz) > SAFE_HI:   # one shorter than SAFE_LO needs
        meets, ox, oy, oz, ex, ey, ez = _cut(meta, nz, ox, oy, oz, ex, ey, ez)  # nothing
        if not meets:
            return False
    if _far(meta, nz, ox, oy, oz):
        dx = ex - ox
        dy = ey - oy
        dz = ez - oz
        t_lo, t_hi = clip(meta, nz, ox, oy, oz, dx, dy, dz, 1.0)
        if not t_lo <= t_hi:
            return False
        ox, oy, oz = box_point(meta, nz, ox, oy, oz, dx, dy, dz, t_lo, False)
    return segment_occluded(pyr, meta, top, nz, nw, ox, oy, oz, ex, ey, ez)


@jit
def occluded_row(pyr, meta, top, nz, nw, origin, pitch, starts, ends, r):
    """``any_segment_occluded`` for world segment r of (R, 3) arrays (whose
    grid coordinates are finite: the front end checks)."""
    ox = (starts[r, 0] - origin[0]) / pitch[0]
    oy = (starts[r, 1] - origin[1]) / pitch[1]
    oz = (starts[r, 2] - origin[2]) / pitch[2]
    ex = (ends[r, 0] - origin[0]) / pitch[0]
    ey = (ends[r, 1] - origin[1]) / pitch[1]
    ez = (ends[r, 2] - origin[2]) / pitch[2]
    return any_segment_occluded(pyr, meta, top, nz, nw, ox, oy, oz, ex, ey, ez)


@jit
def first_hit_row(pyr, meta, top, nz, nw, origin, pitch, origins, directions, t_max, r):
    """``trace(first=True)`` for world ray r of (R, 3) arrays (whose origin's
    grid coordinates are finite: the front end checks).  The direction is
    scaled (SCALE) and a far ray walked from its entry point (FAR ORIGINS);
    ``t`` is the parameter along the direction as given (grid units change
    nothing), the largest float for a hit whose parameter is beyond the
    float range (it is a hit: inf means none).  One function down to
    ``trace``, the scaled case in its own (``_grid_direction_scaled``): the
    common case compiles as tightly as a plain walk."""
    ox = (origins[r, 0] - origin[0]) / pitch[0]
    oy = (origins[r, 1] - origin[1]) / pitch[1]
    oz = (origins[r, 2] - origin[2]) / pitch[2]
    dx, dy, dz, q = grid_direction(directions[r, 0], directions[r, 1], directions[r, 2],
                                   pitch[0], pitch[1], pitch[2], ox, oy, oz)
    t1 = t_max[r]
    if q != 0:
        t1 = _ldexp(t1, q)               # the walk's parameter s = t 2^q
    t_lo, t_hi = clip(meta, nz, ox, oy, oz, dx, dy, dz, t1)
    if not t_lo <= t_hi:
        return False, INF, -1, -1, -1
    s0 = 0.0
    if t_lo > 0.0 and _far(meta, nz, ox, oy, oz):
        # walk from the entry point, parameters counted from there
        s0 = t_lo
        ox, oy, oz = box_point(meta, nz, ox, oy, oz, dx, dy, dz, t_lo, False)
        t1 = t1 - s0                     # inf stays inf
        t_lo, t_hi = clip(meta, nz, ox, oy, oz, dx, dy, dz, t1)
        if not t_lo <= t_hi:
            return False, INF, -1, -1, -1
    if t1 == INF:
        ex, ey, ez = ox, oy, oz          # never used as an end: only d == 0 reaches t = inf
    else:
        ex = ox + t1 * dx if dx != 0.0 else ox
        ey = oy + t1 * dy if dy != 0.0 else oy
        ez = oz + t1 * dz if dz != 0.0 else oz
    hit, s, i, j, k = trace(pyr, meta, top, nz, nw, ox, oy, oz, dx, dy, dz, ex, ey, ez, t1,
                            t_lo, t_hi, True)
    if not hit:
        return False, INF, -1, -1, -1
    s = s0 + s
    if q != 0:
        s = _ldexp(s, -q)
    return True, min(s, DBL_MAX), i, j, k
