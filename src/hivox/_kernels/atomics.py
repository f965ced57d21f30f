"""The atomics: the only operations of the shared kernels whose code differs
per target.

``atomic_or(words, i, j, w, mask)`` / ``atomic_xor(...)``: an atomic
``words[i, j, w] |= mask`` (``^= mask``) on a uint32 array that returns the
old word, so two threads that change bits of the same word never lose each
other's changes.  OR sets voxels (every voxelizer); XOR flips them (parity
fill: a lost flip would turn a whole column inside out).
``atomic_min_i64(keys, i, key)``: ``keys[i] = min(keys[i], key)`` on an int64
array, returning the old value (the visibility buffer's depth test).

- CPU (njit): an LLVM ``atomicrmw`` (overloads below).
- CUDA: ``cuda.atomic.or_`` / ``xor`` / ``min`` (:func:`register_cuda`,
  called once by ``backends/cuda/compile.py``).
- Pure Python (``NUMBA_DISABLE_JIT=1``, the CUDA simulator): under a lock.
"""

import threading

from numba.core import cgutils, types
from numba.extending import intrinsic, overload

_lock = threading.Lock()


def atomic_or(words, i, j, w, mask):
    with _lock:
        old = words[i, j, w]
        words[i, j, w] = old | mask
    return old


def atomic_xor(words, i, j, w, mask):
    with _lock:
        old = words[i, j, w]
        words[i, j, w] = old ^ mask
    return old


def atomic_min_i64(keys, i, key):
    with _lock:
        old = keys[i]
        if key < old:
            keys[i] = key
    return old


def _cpu_atomic(op):
    """An intrinsic doing LLVM ``atomicrmw <op>`` on words[i, j, w]."""
    @intrinsic
    def rmw(typingctx, arr, i, j, w, mask):
        sig = types.uint32(arr, i, j, w, mask)

        def codegen(context, builder, signature, args):
            arrty = signature.args[0]
            ary = context.make_array(arrty)(context, builder, args[0])
            idx = [context.cast(builder, args[k], signature.args[k], types.intp) for k in (1, 2, 3)]
            ptr = cgutils.get_item_pointer(context, builder, arrty, ary, idx, wraparound=False)
            val = context.cast(builder, args[4], signature.args[4], types.uint32)
            return builder.atomic_rmw(op, ptr, val, "monotonic")

        return sig, codegen
    return rmw


def _register(python_fn, target, make_impl):
    @overload(python_fn, target=target)
    def _overload(words, i, j, w, mask):
        return make_impl()


def _cpu_impl(op):
    rmw = _cpu_atomic(op)

    def make_impl():
        def impl(words, i, j, w, mask):
            return rmw(words, i, j, w, mask)
        return impl
    return make_impl


_register(atomic_or, "cpu", _cpu_impl("or"))
_register(atomic_xor, "cpu", _cpu_impl("xor"))


@intrinsic
def _cpu_min_i64(typingctx, arr, i, val):
    sig = types.int64(arr, i, val)

    def codegen(context, builder, signature, args):
        arrty = signature.args[0]
        ary = context.make_array(arrty)(context, builder, args[0])
        idx = context.cast(builder, args[1], signature.args[1], types.intp)
        ptr = cgutils.get_item_pointer(context, builder, arrty, ary, [idx], wraparound=False)
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        return builder.atomic_rmw("min", ptr, v, "monotonic")

    return sig, codegen


@overload(atomic_min_i64, target="cpu")
def _atomic_min_cpu(keys, i, key):
    def impl(keys, i, key):
        return _cpu_min_i64(keys, i, key)
    return impl


def register_cuda():
    """Register the CUDA overloads (needs numba-cuda; not under the simulator,
    which runs the Python bodies above)."""
    from numba import cuda
    from numba.types import uint32

    def or_impl():
        def impl(words, i, j, w, mask):
            return cuda.atomic.or_(words, (i, j, w), uint32(mask))
        return impl

    def xor_impl():
        def impl(words, i, j, w, mask):
            return cuda.atomic.xor(words, (i, j, w), uint32(mask))
        return impl

    _register(atomic_or, "cuda", or_impl)
    _register(atomic_xor, "cuda", xor_impl)

    @overload(atomic_min_i64, target="cuda")
    def _atomic_min_cuda(keys, i, key):
        def impl(keys, i, key):
            return cuda.atomic.min(keys, i, key)
        return impl
