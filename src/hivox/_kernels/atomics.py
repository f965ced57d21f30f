"""``atomic_or``: the one operation whose code differs per target.

Called from the shared kernels as ``atomic_or(words, i, j, w, mask)``: an
atomic ``words[i, j, w] |= mask`` on a uint32 array, so two threads that set
bits of the same word never lose each other's bits.
- CPU (njit): an LLVM ``atomicrmw or`` (overload below).
- CUDA: ``cuda.atomic.or_`` (overload registered by ``backends/cuda.py``).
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


@intrinsic
def _atomic_or_cpu(typingctx, arr, i, j, w, mask):
    sig = types.uint32(arr, i, j, w, mask)

    def codegen(context, builder, signature, args):
        arrty = signature.args[0]
        ary = context.make_array(arrty)(context, builder, args[0])
        idx = [context.cast(builder, args[k], signature.args[k], types.intp) for k in (1, 2, 3)]
        ptr = cgutils.get_item_pointer(context, builder, arrty, ary, idx, wraparound=False)
        val = context.cast(builder, args[4], signature.args[4], types.uint32)
        return builder.atomic_rmw("or", ptr, val, "monotonic")

    return sig, codegen


@overload(atomic_or, target="cpu")
def _atomic_or_cpu_overload(words, i, j, w, mask):
    def impl(words, i, j, w, mask):
        return _atomic_or_cpu(words, i, j, w, mask)
    return impl
