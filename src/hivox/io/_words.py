"""Word-level helpers the formats and pictures share (NumPy only, no JIT).

Everything here works on HOST words (see :mod:`hivox.grid` for the layout)
and never builds more than one chunk of dense voxels at a time, so a format
can stream a grid much larger than its dense array would be.
"""

import numpy as np

from .._inputs import WORD_BITS, words_shape

#: dense voxels per chunk when streaming (16 Mi bools = 16 MiB)
CHUNK_VOXELS = 1 << 24


def host_words(grid):
    """The grid's words as a C-contiguous NumPy array (copied from a GPU)."""
    return np.ascontiguousarray(grid.to("cpu").words)


def x_chunks(shape, max_voxels=CHUNK_VOXELS):
    """``(x0, x1)`` ranges of whole x slabs holding about ``max_voxels``."""
    nx, ny, nz = shape
    step = max(1, max_voxels // max(1, ny * nz))
    for x0 in range(0, nx, step):
        yield x0, min(nx, x0 + step)


def unpack(words, nz):
    """Dense bool ``(a, b, nz)`` array of a block of words ``(a, b, nw)``."""
    bits = np.unpackbits(np.ascontiguousarray(words).view(np.uint8), axis=-1, bitorder="little")
    return bits[..., :nz].astype(np.bool_)


def pack(dense):
    """Words ``(a, b, ceil(nz/32))`` of a dense ``(a, b, nz)`` array (nonzero
    = set); bits past nz are 0."""
    a, b, nz = dense.shape
    nw = -(-nz // WORD_BITS)
    padded = np.zeros((a, b, nw * WORD_BITS), np.bool_)
    padded[:, :, :nz] = dense != 0
    packed = np.packbits(padded, axis=-1, bitorder="little")
    return np.ascontiguousarray(packed).view("<u4").astype(np.uint32, copy=False).reshape(a, b, nw)


def dense_chunks(grid, max_voxels=CHUNK_VOXELS):
    """Yield ``(x0, x1, dense)`` with ``dense`` the bool voxels of slabs x0..x1-1."""
    words = host_words(grid)
    for x0, x1 in x_chunks(grid.shape, max_voxels):
        yield x0, x1, unpack(words[x0:x1], grid.shape[2])


def count(words):
    """Number of set bits."""
    words = np.asarray(words)
    if hasattr(np, "bitwise_count"):
        return int(np.bitwise_count(words).sum(dtype=np.int64))
    return int(np.unpackbits(words.view(np.uint8)).sum(dtype=np.int64))


def indices(words, shape, max_voxels=CHUNK_VOXELS):
    """(K, 3) int64 indices of the set voxels in C order."""
    out = []
    for x0, x1 in x_chunks(shape, max_voxels):
        idx = np.argwhere(unpack(words[x0:x1], shape[2]))
        idx[:, 0] += x0
        out.append(idx)
    return np.concatenate(out).astype(np.int64, copy=False) if out else np.empty((0, 3), np.int64)


def words_from_indices(shape, idx):
    """Words of a grid with the voxels ``idx`` (K, 3) set (indices must be in
    range: the caller validates them)."""
    words = np.zeros(words_shape(shape), np.uint32)
    or_indices(words, idx)
    return words


def or_indices(words, idx):
    """Set the voxels ``idx`` (K, 3) in ``words`` (indices must be in range:
    the caller validates them)."""
    if len(idx):
        idx = np.asarray(idx, np.int64)
        k = idx[:, 2]
        np.bitwise_or.at(words, (idx[:, 0], idx[:, 1], k >> 5),
                         np.left_shift(np.uint32(1), (k & 31).astype(np.uint32)))


def z_slice(words, k):
    """Bool ``(nx, ny)`` image of the z = k slice, read from the words."""
    return ((words[:, :, k >> 5] >> np.uint32(k & 31)) & np.uint32(1)).astype(np.bool_)


def exposed(words, nz, axis, sign):
    """Words of the voxels whose face on side ``sign`` (+1 / -1) of ``axis``
    is exposed: the voxel is set and its neighbour there is empty or outside
    the grid.  Computed with shifts and masks, never through a dense array."""
    w = words
    if axis == 2:
        # neighbour bit of voxel k is bit k+1 (sign +1) or k-1 (sign -1); the
        # bit that crosses a word boundary comes from the next/previous word.
        nxt = np.zeros_like(w)
        if sign > 0:
            nxt[:, :, :-1] = w[:, :, 1:] << np.uint32(31)
            neighbour = (w >> np.uint32(1)) | nxt
        else:
            nxt[:, :, 1:] = w[:, :, :-1] >> np.uint32(31)
            neighbour = (w << np.uint32(1)) | nxt
        # bits past nz are 0 in w, so a shifted-in neighbour never sets them
        return w & ~neighbour
    neighbour = np.zeros_like(w)
    src = [slice(None)] * 3
    dst = [slice(None)] * 3
    if sign > 0:
        dst[axis], src[axis] = slice(None, -1), slice(1, None)
    else:
        dst[axis], src[axis] = slice(1, None), slice(None, -1)
    neighbour[tuple(dst)] = w[tuple(src)]
    return w & ~neighbour


def occupied_bounds(words, shape):
    """``(lo, hi)`` int arrays: the index box (hi exclusive) of the set
    voxels, or None for an empty grid."""
    cols = np.any(words != 0, axis=2)
    if not cols.any():
        return None
    xs = np.flatnonzero(cols.any(axis=1))
    ys = np.flatnonzero(cols.any(axis=0))
    zor = np.bitwise_or.reduce(words.reshape(-1, words.shape[2]), axis=0)
    zs = np.flatnonzero(unpack(zor.reshape(1, 1, -1), shape[2])[0, 0])
    return (np.array([xs[0], ys[0], zs[0]]), np.array([xs[-1] + 1, ys[-1] + 1, zs[-1] + 1]))
