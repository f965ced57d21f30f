"""``atomic_or`` and ``atomic_xor``: the operations whose code differs per target.

Called from the shared kernels as ``atomic_or(words, i, j, w, mask)`` (or
``atomic_xor``): an atomic ``words[i, j, w] |= mask`` (``^= mask``) on a
uint32 array that returns the old word, so two threads that change bits of
the same word never lose each other's changes.  OR sets voxels (every
voxelizer); XOR flips them (parity fill: a lost flip would turn a whole
column inside out).
- CPU (njit): an LLVM ``atomicrmw`` (overloads below).
- CUDA: ``cuda.atomic.or_`` / ``cuda.atomic.xor`` (:func:`register_cuda`,
  called by ``backends/cuda_kernels.py``).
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
