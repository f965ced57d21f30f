"""Hierarchical collision maths shared by the CPU and CUDA drivers.

An octree (``h.octree`` of a :class:`hivox.Hierarchy`) is read through
two 1-D arrays: ``w0``, the grid's own words flattened (level 0), and
``buf``, the words of levels 1 and up back to back (``h.octree_flat``, the
levels' own storage, so nothing is packed per query), level ``l >= 1`` at
``buf[table[l, 0]:]`` (``table[0, 0]`` is 0).  ``table[l, 1:4]`` is level
l's shape (nx, ny, nz) and ``table[l, 4]`` its words per column.  Node
``(l, I, J, K)`` covers the voxels ``[I * 2^l, (I + 1) * 2^l)`` (and so on),
clipped to the grid.

Same placement
    A work item is one node of a start level; it descends the two octrees
    together, only into children set in BOTH, and at level 0 the voxel is a
    contact.
Rigid transform (``T`` maps b's world frame into a's)
    The pair tree of the two octrees is walked from the pair of roots: a
    pair of set nodes is kept when their world boxes (a's axis-aligned, b's
    turned by T) are not separated, and the larger of the two (or the one
    that is not a leaf) is split (:func:`rigid_step`).  The drivers expand
    it breadth first until the frontier holds enough pairs to share among
    threads, then each frontier pair is a work item walked depth first.  Internal pairs use the 6 face axes of the
    separating-axis test, leaf pairs all 15 (exact for two boxes); every
    comparison is widened by ``slack``, so rounding can add a contact between
    boxes closer than ``slack`` but never lose one.

Stacks are passed in (``stack[base + 8 * e + field]``), so no allocation
happens here; ``found[0]`` is set on the first contact and polled so that a
yes/no query stops early.
"""

from .._jit import jit
from .atomics import atomic_or

FIELDS = 8


@jit
def node_at(nx, ny, nz, nw, I, J, K):
    """Index of the word holding node (I, J, K) in a level of shape
    (nx, ny, nz) with nw words per column (offset of the level excluded);
    -1 outside the level."""
    if I < 0 or J < 0 or K < 0 or I >= nx or J >= ny or K >= nz:
        return -1
    return (I * ny + J) * nw + (K >> 5)


@jit
def child_at(nx, ny, nz, nw, I, J, K, c):
    """Child c (0..7) of node (I, J, K), in the level below of shape
    (nx, ny, nz): its (I, J, K) and :func:`node_at` index (-1 outside)."""
    ci = 2 * I + (c & 1)
    cj = 2 * J + ((c >> 1) & 1)
    ck = 2 * K + ((c >> 2) & 1)
    return ci, cj, ck, node_at(nx, ny, nz, nw, ci, cj, ck)


@jit
def bit_of(word, K):
    return (int(word) >> (int(K) & 31)) & 1 == 1


# A node's bit is read in its caller, ``w0[at]`` or ``buf[table[l, 0] + at]``
# by level, with node_at, child_at and bit_of taking scalars only: on the CPU a helper
# taking the arrays is not inlined by LLVM, or an array chosen by level is
# reference-counted, and either made the queries 4-6x slower (measured).

@jit
def node_set(w0, buf, table, l, I, J, K):
    """Bit of node (l, I, J, K) (for the drivers' one-off checks; the
    descents inline it, see above)."""
    at = node_at(table[l, 1], table[l, 2], table[l, 3], table[l, 4], I, J, K)
    if at < 0:
        return False
    return bit_of(w0[at] if l == 0 else buf[table[l, 0] + at], K)


@jit
def put_node(stack, e, l, I, J, K):
    """Store node (l, I, J, K) in the 4 fields at ``stack[e]``."""
    stack[e] = l
    stack[e + 1] = I
    stack[e + 2] = J
    stack[e + 3] = K


@jit
def put_pair(dst, e, la, Ia, Ja, Ka, lb, Ib, Jb, Kb):
    """Store the node pair (la, Ia, Ja, Ka), (lb, Ib, Jb, Kb) in the 8 fields
    at ``dst[e]``."""
    put_node(dst, e, la, Ia, Ja, Ka)
    put_node(dst, e + 4, lb, Ib, Jb, Kb)


@jit
def mark(contacts, I, J, K):
    k = int(K)
    atomic_or(contacts, I, J, k >> 5, 1 << (k & 31))


@jit
def descend_same(a0, abuf, b0, bbuf, table, l0, I0, J0, K0, stack, base, found, want_contacts,
                 contacts):
    """Work item of the same-placement query rooted at node (l0, I0, J0, K0);
    returns the number of contact voxels found (stops at one without
    ``want_contacts``)."""
    at = node_at(table[l0, 1], table[l0, 2], table[l0, 3], table[l0, 4], I0, J0, K0)
    if at < 0:
        return 0
    if l0 == 0:
        if not (bit_of(a0[at], K0) and bit_of(b0[at], K0)):
            return 0
    elif not (bit_of(abuf[table[l0, 0] + at], K0) and bit_of(bbuf[table[l0, 0] + at], K0)):
        return 0
    n = 0
    top = 0
    put_node(stack, base, l0, I0, J0, K0)
    top = 1
    while top > 0:
        if not want_contacts and found[0] != 0:
            return n
        top -= 1
        e = base + FIELDS * top
        l = stack[e]
        I = stack[e + 1]
        J = stack[e + 2]
        K = stack[e + 3]
        if l == 0:
            n += 1
            found[0] = 1
            if want_contacts:
                mark(contacts, I, J, K)
                continue
            return n
        lc = l - 1
        nx, ny, nz, nw, off = table[lc, 1], table[lc, 2], table[lc, 3], table[lc, 4], table[lc, 0]
        for c in range(8):
            ci, cj, ck, at = child_at(nx, ny, nz, nw, I, J, K, c)
            if at < 0:
                continue
            if lc == 0:
                both = bit_of(a0[at], ck) and bit_of(b0[at], ck)
            else:
                both = bit_of(abuf[off + at], ck) and bit_of(bbuf[off + at], ck)
            if both:
                put_node(stack, base + FIELDS * top, lc, ci, cj, ck)
                top += 1
    return n


@jit
def node_box(table, origin, pitch, l, I, J, K):
    """World box of node (l, I, J, K) clipped to the grid: centre and half
    extents (6 floats)."""
    s = 1 << l
    x0 = I * s
    y0 = J * s
    z0 = K * s
    x1 = min(x0 + s, table[0, 1])
    y1 = min(y0 + s, table[0, 2])
    z1 = min(z0 + s, table[0, 3])
    hx = 0.5 * (x1 - x0) * pitch[0]
    hy = 0.5 * (y1 - y0) * pitch[1]
    hz = 0.5 * (z1 - z0) * pitch[2]
    return (origin[0] + x0 * pitch[0] + hx, origin[1] + y0 * pitch[1] + hy,
            origin[2] + z0 * pitch[2] + hz, hx, hy, hz)


@jit
def face_a_separated(R, i, di, ahi, bh0, bh1, bh2, slack):
    """Whether face axis e_i of box A separates the boxes (``di`` = d[i],
    ``ahi`` = ah[i]; see :func:`boxes_overlap`)."""
    return abs(di) > ahi + abs(R[i, 0]) * bh0 + abs(R[i, 1]) * bh1 + abs(R[i, 2]) * bh2 + slack


@jit
def face_b_separated(R, j, d0, d1, d2, ah0, ah1, ah2, bhj, slack):
    """Whether face axis R e_j of box B separates the boxes (``bhj`` = bh[j])."""
    return (abs(R[0, j] * d0 + R[1, j] * d1 + R[2, j] * d2)
            > abs(R[0, j]) * ah0 + abs(R[1, j]) * ah1 + abs(R[2, j]) * ah2 + bhj + slack)


@jit
def edge_axis_separated(R, i, p, q, j, r, u, dp, dq, ahp, ahq, bhr, bhu, slack):
    """Whether edge-edge axis e_i x (R e_j) separates the boxes; p < q are
    the two axes other than i, r < u the two other than j, ``dp`` = d[p]
    and so on.  (|d[q] R[p, j] - d[p] R[q, j]| is the same number as the
    cyclic |d[i2] R[i1, j] - d[i1] R[i2, j]|: a - b is exactly -(b - a).)"""
    return (abs(dq * R[p, j] - dp * R[q, j])
            > ahp * abs(R[q, j]) + ahq * abs(R[p, j]) + bhr * abs(R[i, u])
            + bhu * abs(R[i, r]) + slack)


@jit
def edge_axes_separated(R, i, p, q, dp, dq, ahp, ahq, bh0, bh1, bh2, slack):
    """Whether one of the 3 edge-edge axes e_i x (R e_j), j = 0, 1, 2,
    separates the boxes (p < q the two axes other than i)."""
    return (edge_axis_separated(R, i, p, q, 0, 1, 2, dp, dq, ahp, ahq, bh1, bh2, slack)
            or edge_axis_separated(R, i, p, q, 1, 0, 2, dp, dq, ahp, ahq, bh0, bh2, slack)
            or edge_axis_separated(R, i, p, q, 2, 0, 1, dp, dq, ahp, ahq, bh0, bh1, slack))


@jit
def boxes_overlap(ac0, ac1, ac2, ah0, ah1, ah2, bc0, bc1, bc2, bh0, bh1, bh2, R, t, slack,
                  edges):
    """Closed box A (axis aligned, centre ac, half extents ah) against closed
    box B (centre bc, half extents bh, in b's frame) mapped by x -> R x + t:
    False only when a separating axis is found (faces of A, faces of B, and
    with ``edges`` the 9 edge-edge axes), each test widened by ``slack``."""
    # B's centre in A's frame, relative to A's centre
    d0 = R[0, 0] * bc0 + R[0, 1] * bc1 + R[0, 2] * bc2 + t[0] - ac0
    d1 = R[1, 0] * bc0 + R[1, 1] * bc1 + R[1, 2] * bc2 + t[1] - ac1
    d2 = R[2, 0] * bc0 + R[2, 1] * bc1 + R[2, 2] * bc2 + t[2] - ac2
    # faces of A
    if face_a_separated(R, 0, d0, ah0, bh0, bh1, bh2, slack):
        return False
    if face_a_separated(R, 1, d1, ah1, bh0, bh1, bh2, slack):
        return False
    if face_a_separated(R, 2, d2, ah2, bh0, bh1, bh2, slack):
        return False
    # faces of B (its axes are the columns of R)
    if face_b_separated(R, 0, d0, d1, d2, ah0, ah1, ah2, bh0, slack):
        return False
    if face_b_separated(R, 1, d0, d1, d2, ah0, ah1, ah2, bh1, slack):
        return False
    if face_b_separated(R, 2, d0, d1, d2, ah0, ah1, ah2, bh2, slack):
        return False
    if not edges:
        return True
    # edge-edge axes e_i x (R e_j) (Gottschalk, Lin and Manocha 1996); for
    # parallel edges the axis is ~0 and the slack keeps the test from
    # separating on rounding noise
    if edge_axes_separated(R, 0, 1, 2, d1, d2, ah1, ah2, bh0, bh1, bh2, slack):
        return False
    if edge_axes_separated(R, 1, 0, 2, d0, d2, ah0, ah2, bh0, bh1, bh2, slack):
        return False
    if edge_axes_separated(R, 2, 0, 1, d0, d1, ah0, ah1, bh0, bh1, bh2, slack):
        return False
    return True


@jit
def pair_overlap(atable, aorigin, apitch, btable, borigin, bpitch, la, Ia, Ja, Ka,
                 lb, Ib, Jb, Kb, R, t, slack):
    ac0, ac1, ac2, ah0, ah1, ah2 = node_box(atable, aorigin, apitch, la, Ia, Ja, Ka)
    bc0, bc1, bc2, bh0, bh1, bh2 = node_box(btable, borigin, bpitch, lb, Ib, Jb, Kb)
    return boxes_overlap(ac0, ac1, ac2, ah0, ah1, ah2, bc0, bc1, bc2, bh0, bh1, bh2, R, t,
                         slack, la == 0 and lb == 0)


@jit
def rigid_step(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t,
               slack, src, s, dst, d):
    """One step of the transformed query on the pair of set nodes stored at
    ``src[s : s + 8]`` (la, Ia, Ja, Ka, lb, Ib, Jb, Kb): -1 when their boxes
    are separated, -2 when they are two voxels in contact, else the number
    of child pairs written at ``dst[d + 8 * c]`` (the larger node, or the
    one that is not a leaf, split into its set children; never 0, since a
    set node has a set child)."""
    la = src[s]
    Ia = src[s + 1]
    Ja = src[s + 2]
    Ka = src[s + 3]
    lb = src[s + 4]
    Ib = src[s + 5]
    Jb = src[s + 6]
    Kb = src[s + 7]
    if not pair_overlap(atable, aorigin, apitch, btable, borigin, bpitch, la, Ia, Ja, Ka,
                        lb, Ib, Jb, Kb, R, t, slack):
        return -1
    if la == 0 and lb == 0:
        return -2
    split_a = lb == 0
    if la > 0 and lb > 0:
        sa = (1 << la) * max(apitch[0], max(apitch[1], apitch[2]))
        sb = (1 << lb) * max(bpitch[0], max(bpitch[1], bpitch[2]))
        split_a = sa >= sb
    # split node (l, I, J, K) of the chosen side into its set children
    if split_a:
        l, I, J, K = la - 1, Ia, Ja, Ka
        nx, ny, nz, nw, off = atable[l, 1], atable[l, 2], atable[l, 3], atable[l, 4], atable[l, 0]
    else:
        l, I, J, K = lb - 1, Ib, Jb, Kb
        nx, ny, nz, nw, off = btable[l, 1], btable[l, 2], btable[l, 3], btable[l, 4], btable[l, 0]
    n = 0
    for c in range(8):
        ci, cj, ck, at = child_at(nx, ny, nz, nw, I, J, K, c)
        if at < 0:
            continue
        if split_a:
            if not bit_of(a0[at] if l == 0 else abuf[off + at], ck):
                continue
            put_pair(dst, d + FIELDS * n, l, ci, cj, ck, lb, Ib, Jb, Kb)
        else:
            if not bit_of(b0[at] if l == 0 else bbuf[off + at], ck):
                continue
            put_pair(dst, d + FIELDS * n, la, Ia, Ja, Ka, l, ci, cj, ck)
        n += 1
    return n


@jit
def descend_rigid(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R, t,
                  slack, pairs, item, stack, base, found, want_contacts, acontacts, bcontacts):
    """Work item of the transformed query: depth-first below the pair
    ``pairs[8 * item : 8 * item + 8]`` (a frontier pair of set nodes).
    Returns the number of contact voxel pairs found (stops at one without
    ``want_contacts``)."""
    n = 0
    for f in range(FIELDS):
        stack[base + f] = pairs[FIELDS * item + f]
    top = 1
    while top > 0:
        if not want_contacts and found[0] != 0:
            return n
        top -= 1
        e = base + FIELDS * top
        r = rigid_step(a0, abuf, atable, aorigin, apitch, b0, bbuf, btable, borigin, bpitch, R,
                       t, slack, stack, e, stack, e)
        if r == -2:
            n += 1
            found[0] = 1
            if not want_contacts:
                return n
            mark(acontacts, stack[e + 1], stack[e + 2], stack[e + 3])
            mark(bcontacts, stack[e + 5], stack[e + 6], stack[e + 7])
        elif r > 0:
            top += r
    return n


@jit
def start_node(item, table, l):
    """(I, J, K) of work item ``item``: the nodes of level l in C order."""
    ny = table[l, 2]
    nz = table[l, 3]
    K = item % nz
    J = (item // nz) % ny
    I = item // (nz * ny)
    return I, J, K
