"""Host side of the CUDA backend: per-GPU state, cached buffers, launches,
and GPU inputs taken in place.  Imported by :mod:`hivox.backends.cuda` once
numba-cuda and a GPU (or the simulator) are known to be present.

The timed paths allocate nothing after their first call with given sizes
(buffers are cached per device and reused while the sizes stay the same)
and read nothing back to the host, except the one small copy that checks
GPU inputs before any kernel writes a grid.
"""

from __future__ import annotations

import collections
import threading
import warnings
import weakref

import numpy as np
from numba import cuda

from . import dlpack
from . import kernels as K
from ..._config import config
from ..._inputs import human_bytes
from .compile import SIMULATOR, blocks
from .words import DeviceWords, order_for_consumer  # noqa: F401

BLOCK = K.BLOCK

if not SIMULATOR:
    from numba.cuda.cudadrv import driver as _driver


def device_count():
    return len(cuda.gpus)


def check_index(index):
    n = device_count()
    if not 0 <= index < n:
        have = "no CUDA device" if n == 0 else (
            "only cuda:0" if n == 1 else f"only cuda:0 .. cuda:{n - 1}")
        raise ValueError(f"`device` is 'cuda:{index}', but there is {have}")


# ------------------------------------------------------------------ devices

class Device:
    """State of one GPU: cached scratch buffers, the voxelizer's queue (its
    two counter slots used alternately, see ``voxelize.py``), dummies for the
    alpha inputs."""

    def __init__(self, index):
        self.index = index
        self.gpu = cuda.gpus[index]
        self.lock = threading.RLock()
        self.buffers = {}
        self.slot = 0          # the voxelizer's queue counters used by the next call
        self.queue = None      # its queue (voxelize.py)
        with self.gpu:
            self.stream = cuda.default_stream()
            self.no_uv = cuda.to_device(np.zeros((1, 3, 2), np.float64))
            self.no_alpha = cuda.to_device(np.ones((1, 1), np.float32))
            self.flag = cuda.to_device(np.zeros(1, np.uint32))
            if SIMULATOR:
                self.sms = 1
                self.l2_bytes = 1 << 20
            else:
                d = cuda.get_current_device()
                self.sms = int(d.MULTIPROCESSOR_COUNT)
                self.l2_bytes = int(getattr(d, "L2_CACHE_SIZE", 0))
        self.grid_blocks = config.cuda_grid_blocks or (3 if SIMULATOR else 4 * self.sms)
        self.name = "numba-cuda simulator" if SIMULATOR else _device_name(self.gpu)

    def buffer(self, name, shape, dtype):
        """A device buffer cached under ``name``; reallocated only when the
        shape or dtype changes."""
        shape = tuple(int(s) for s in shape)
        dtype = np.dtype(dtype)
        buf = self.buffers.get(name)
        if buf is None or tuple(buf.shape) != shape or np.dtype(buf.dtype) != dtype:
            self.buffers.pop(name, None)
            buf = alloc(self, shape, dtype, what=f"a {name} buffer")
            self.buffers[name] = buf
        return buf

    def upload(self, name, host):
        host = np.ascontiguousarray(host)
        buf = self.buffer(name, host.shape, host.dtype)
        if host.size:
            buf.copy_to_device(host, stream=self.stream)
        return buf


def _device_name(gpu):
    name = gpu.name
    return name.decode() if isinstance(name, bytes) else str(name)


_DEVICES: dict[int, Device] = {}
_DEVICES_LOCK = threading.Lock()


def get_device(index):
    dev = _DEVICES.get(index)
    if dev is None:
        with _DEVICES_LOCK:
            dev = _DEVICES.get(index)
            if dev is None:
                check_index(index)
                dev = _DEVICES[index] = Device(index)
    return dev


def grid_index(grid):
    return int(grid.device.split(":")[1])


def words_index(words):
    if isinstance(words, DeviceWords):
        return words.index
    if SIMULATOR:
        return 0
    cai = getattr(words, "__cuda_array_interface__", None)
    if cai is not None:
        d = pointer_device(cai["data"][0])
        if d is not None:
            return d
    return cuda.get_current_device().id


def raw(words):
    """The numba device array behind grid words (DeviceWords, numba arrays,
    or any ``__cuda_array_interface__`` object, viewed in place)."""
    if isinstance(words, DeviceWords):
        return words.array
    if SIMULATOR or getattr(words, "__cuda_memory__", False):
        return words
    if hasattr(words, "__cuda_array_interface__"):
        return cuda.as_cuda_array(words, sync=False)
    raise TypeError(f"the words of a CUDA grid must be a GPU array, got {type(words).__name__}")


def alloc(dev, shape, dtype, what="an array"):
    """``cuda.device_array`` whose out-of-memory failure is a MemoryError
    saying how much was asked and how much is free."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    try:
        return cuda.device_array(shape, dtype)
    except Exception as exc:  # noqa: BLE001 - translated below when it is OOM
        if "OUT_OF_MEMORY" not in str(exc) and not isinstance(exc, MemoryError):
            raise
        free = free_memory()
        raise MemoryError(
            f"{what} of {human_bytes(nbytes)} does not fit on cuda:{dev.index} "
            f"({human_bytes(free) if free is not None else 'unknown'} free); lower the resolution "
            f"or use hivox.voxelize_tiled") from exc


def free_memory():
    if SIMULATOR:
        return None
    try:
        return int(cuda.current_context().get_memory_info()[0])
    except Exception:  # noqa: BLE001
        return None


def memset0(dev, arr):
    if arr.size == 0:
        return
    if SIMULATOR:
        arr.copy_to_device(np.zeros(arr.shape, arr.dtype))
        return
    _driver.device_memset(arr, 0, arr.size * np.dtype(arr.dtype).itemsize, stream=dev.stream)


# ---------------------------------------------------------------- launches

class _Prepared:
    __slots__ = ("refs", "launch", "stream", "config", "function", "args")


class _Launcher:
    """Launches of one kernel, re-issued without numba's per-call argument
    marshalling when the arguments are the same objects as in an earlier
    launch (the steady state of ``out=`` re-voxelization and of
    ``Hierarchy.rebuild``: the same buffers every call).

    Launches go through numba (compiling the kernel if needed) until the
    same arguments come a second time; then their marshalled argument list,
    built by numba's own ``_prepare_args``, is kept and handed straight to
    ``cuda.core.launch`` from then on: the same call numba makes.  (Arrays
    made afresh for every call, e.g. views of PyTorch tensors, are never
    prepared: they never come twice.)  Array arguments are held by weak
    reference (a cached launch never keeps memory alive, and a dead or
    replaced array is a miss); scalars are compared by type and value.  Any
    surprise from numba-cuda's internals turns the cache off for that kernel
    (``HIVOX_CUDA_FAST_LAUNCH=0`` turns it off everywhere)."""

    MAX_ENTRIES = 64

    def __init__(self, kernel):
        self.kernel = kernel
        self.entries = collections.OrderedDict()
        self.seen = collections.OrderedDict()     # key -> weak refs, seen once
        self.broken = False
        # the simulator runs plain Python launches: nothing to prepare
        self.preparable = not SIMULATOR

    def _plain(self, griddim, blockdim, args):
        # small grids are deliberate here (the pyramid's top levels, the
        # input check): no "low occupancy" performance warning for them
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*under-utilization")
            self.kernel[griddim, blockdim](*args)

    def __call__(self, index, griddim, blockdim, args):
        if self.broken or not self.preparable or not config.cuda_fast_launch:
            self._plain(griddim, blockdim, args)
            return
        key = [index, griddim, blockdim]
        for a in args:
            if isinstance(a, (bool, int, float, np.number)):
                key.append((type(a), a))
            else:
                key.append(id(a))
        key = tuple(key)
        entry = self.entries.get(key)
        if entry is not None:
            if _same(entry.refs, args):
                entry.launch(entry.stream, entry.config, entry.function, *entry.args)
                return
            del self.entries[key]
        self._plain(griddim, blockdim, args)
        refs = self.seen.pop(key, None)
        if refs is None or not _same(refs, args):
            self.seen[key] = _refs(args)
            if len(self.seen) > self.MAX_ENTRIES:
                self.seen.popitem(last=False)
            return
        try:
            entry = self._prepare(griddim, blockdim, args)
        except Exception:  # noqa: BLE001 - unexpected numba-cuda internals: plain launches
            self.broken = True
            return
        self.entries[key] = entry
        if len(self.entries) > self.MAX_ENTRIES:
            self.entries.popitem(last=False)

    def _prepare(self, griddim, blockdim, args):
        from numba.cuda import dispatcher as D
        from numba.cuda.errors import normalize_kernel_dimensions
        griddim, blockdim = normalize_kernel_dimensions(griddim, blockdim)
        argtypes = tuple(self.kernel.typeof_pyval(a) for a in args)
        kernel = self.kernel.overloads[argtypes]
        if kernel.cooperative or kernel.debug or getattr(kernel, "extensions", None):
            raise RuntimeError("not a plain kernel")
        stream = _driver._to_core_stream(0)
        retr, kernelargs = [], []
        for t, v in zip(kernel.argument_types, args):
            kernel._prepare_args(t, v, stream, retr, kernelargs)
        if retr:
            raise RuntimeError("host arguments")
        if getattr(D, "CUDA_CORE_GE_1_0", True):
            config = D.LaunchConfig(grid=griddim, block=blockdim, shmem_size=0,
                                    is_cooperative=False)
        else:
            config = D.LaunchConfig(grid=griddim, block=blockdim, shmem_size=0,
                                    cooperative_launch=False)
        e = _Prepared()
        e.refs = _refs(args)
        e.launch = D.launch
        e.stream = stream
        e.config = config
        e.function = kernel._codelibrary.get_cufunc().kernel
        e.args = kernelargs
        return e


def _refs(args):
    return tuple(None if isinstance(a, (bool, int, float, np.number)) else weakref.ref(a)
                 for a in args)


def _same(refs, args):
    return all(r() is a for r, a in zip(refs, args) if r is not None)


_LAUNCHERS: dict[int, _Launcher] = {}   # id(kernel) -> its prepared launches


def launch(dev, kernel, griddim, blockdim, *args):
    """``kernel[griddim, blockdim](*args)`` on ``dev`` (current context),
    through the prepared-launch cache."""
    launcher = _LAUNCHERS.get(id(kernel))
    if launcher is None:
        launcher = _LAUNCHERS[id(kernel)] = _Launcher(kernel)
    launcher(dev.index, griddim, blockdim, args)


def launch3(dev, kernel, xy, nwords, *args):
    """Launch a one-thread-per-word kernel over xy = (X, Y) columns of
    ``nwords`` words: blocks of (bx words) x (by columns), rows on grid z;
    several launches (offsets i0, j0) only past the 65535 grid limits."""
    X, Y = int(xy[0]), int(xy[1])
    if X == 0 or Y == 0 or nwords == 0:
        return
    bx = 1
    while bx < nwords and bx < 32 and bx < BLOCK:
        bx *= 2
    by = max(1, BLOCK // bx)
    gx = -(-nwords // bx)
    rows_y = 65535 * by
    for i0 in range(0, X, 65535):
        for j0 in range(0, Y, rows_y):
            grid = (gx, -(-min(Y - j0, rows_y) // by), min(X - i0, 65535))
            launch(dev, kernel, grid, (bx, by, 1), *args, i0, j0)


# ------------------------------------------------------------- device ops

def zeros(index, shape):
    dev = get_device(index)
    shape = tuple(int(s) for s in shape)
    nbytes = 4 * int(np.prod(shape, dtype=np.int64))
    with dev.gpu:
        free = free_memory()
        if free is not None and nbytes > free:
            cuda.current_context().deallocations.clear()
            free = free_memory()
            if free is not None and nbytes > free:
                raise MemoryError(
                    f"the words ({human_bytes(nbytes)}) do not fit on cuda:{index}: only "
                    f"{human_bytes(free)} of GPU memory is free; lower the resolution or use "
                    f"hivox.voxelize_tiled")
        arr = alloc(dev, shape, np.uint32, what="the words")
        memset0(dev, arr)
    return DeviceWords(arr, index)


def copy(index, words):
    dev = get_device(index)
    src = raw(words)
    with dev.gpu:
        dst = alloc(dev, src.shape, np.uint32, what="a copy of the words")
        if src.size:
            dst.copy_to_device(src, stream=dev.stream)
    return DeviceWords(dst, index)


def count(index, words):
    dev = get_device(index)
    src = raw(words)
    if src.size == 0:
        return 0
    with dev.gpu, dev.lock:
        flat = src.ravel()
        nb = min(dev.grid_blocks, blocks(flat.size))
        partials = dev.buffer("count", (nb,), np.int64)
        launch(dev, K.popcount_partials, nb, BLOCK, flat, partials)
        return int(partials.copy_to_host().sum())


def clear(index, words):
    dev = get_device(index)
    with dev.gpu:
        memset0(dev, raw(words))


def to_host(words):
    src = raw(words)
    index = words_index(words)
    with get_device(index).gpu:
        return np.ascontiguousarray(src.copy_to_host(), dtype=np.uint32)


def adopt(index, gpu_array):
    """DeviceWords viewing a uint32 (or int32) GPU array of another library in
    place (its owner kept alive)."""
    arr = cuda.as_cuda_array(gpu_array)
    if np.dtype(arr.dtype) != np.uint32:
        arr = arr.view(np.uint32)
    return DeviceWords(arr, index)


def from_host(index, host_words):
    dev = get_device(index)
    host = np.ascontiguousarray(host_words, dtype=np.uint32)
    with dev.gpu:
        arr = alloc(dev, host.shape, np.uint32, what="the words")
        if host.size:
            arr.copy_to_device(host, stream=dev.stream)
    return DeviceWords(arr, index)


def synchronize(index=0):
    with get_device(index).gpu:
        cuda.synchronize()


# -------------------------------------------------------------- hierarchy

def mip_xy(src, dst):
    s, d = raw(src), raw(dst)
    dev = get_device(words_index(dst))
    with dev.gpu:
        launch3(dev, K.mip_xy, d.shape[:2], d.shape[2], s, d)


def mip_xyz(src, dst):
    s, d = raw(src), raw(dst)
    dev = get_device(words_index(dst))
    with dev.gpu:
        launch3(dev, K.mip_xyz, d.shape[:2], d.shape[2], s, d)


def rebuild_hierarchy(levels, octree):
    """levels[k] and octree[k] together, one launch per k (level 1 reads the
    grid's words once for both pyramids)."""
    if len(octree) < 2:
        return
    dev = get_device(words_index(octree[0]))
    with dev.gpu:
        lv = [raw(w) for w in levels]
        oc = [raw(w) for w in octree]
        if len(lv) > 1:
            launch3(dev, K.first_levels, oc[1].shape[:2], oc[1].shape[2], lv[0], lv[1], oc[1])
        else:
            launch3(dev, K.mip_xyz, oc[1].shape[:2], oc[1].shape[2], oc[0], oc[1])
        for k in range(2, len(oc)):
            if k < len(lv):
                launch3(dev, K.next_levels, oc[k].shape[:2], lv[k].shape[2] + oc[k].shape[2],
                         lv[k - 1], lv[k], oc[k - 1], oc[k])
            else:
                launch3(dev, K.mip_xyz, oc[k].shape[:2], oc[k].shape[2], oc[k - 1], oc[k])


# ------------------------------------------------------------ GPU inputs

def pointer_device(ptr):
    """Ordinal of the GPU holding device address ``ptr`` (None if unknown)."""
    if SIMULATOR or not ptr:
        return None
    try:
        from cuda.bindings import driver as cu
        err, value = cu.cuPointerGetAttribute(
            cu.CUpointer_attribute.CU_POINTER_ATTRIBUTE_DEVICE_ORDINAL, int(ptr))
        if err == cu.CUresult.CUDA_SUCCESS:
            return int(value)
    except Exception:  # noqa: BLE001 - an older binding: fall back to the caller's choice
        pass
    return None


def wait_for_producer(stream, dev):
    """A CUDA-array-interface producer's stream: make ours wait for it (no
    host sync).  None / 1 / 2 are the default streams, ordered already."""
    if stream is None or SIMULATOR or int(stream) in (0, 1, 2):
        return
    ev = cuda.event(timing=False)
    ev.record(cuda.external_stream(int(stream)))
    ev.wait(dev.stream)


class GpuInput:
    """A GPU array given by the user, viewed as a numba device array."""

    def __init__(self, array, keep, ordinal, stream):
        self.array = array
        self.keep = keep            # keeps the producer's memory alive
        self.ordinal = ordinal
        self.stream = stream


def import_gpu_array(obj):
    """A :class:`GpuInput` for a GPU array (DeviceWords, numba, CUDA array
    interface, DLPack on a CUDA device), or None for a host array."""
    if obj is None:
        return None
    if isinstance(obj, DeviceWords):
        return GpuInput(obj.array, obj, obj.index, None)
    if SIMULATOR:
        if type(obj).__name__ == "FakeCUDAArray":
            return GpuInput(obj, obj, 0, None)
        return None
    cai = getattr(obj, "__cuda_array_interface__", None)
    if cai is not None:
        arr = obj if getattr(obj, "__cuda_memory__", False) else \
            cuda.from_cuda_array_interface(cai, owner=obj, sync=False)
        return GpuInput(arr, obj, pointer_device(cai["data"][0]), cai.get("stream"))
    if hasattr(obj, "__dlpack__") and hasattr(obj, "__dlpack_device__"):
        dev_type, dev_id = obj.__dlpack_device__()
        if int(dev_type) not in (dlpack.KDL_CUDA, dlpack.KDL_CUDA_MANAGED):
            return None
        try:
            capsule = obj.__dlpack__(stream=1)   # ready for the legacy default stream
        except TypeError:
            capsule = obj.__dlpack__()
        imp = dlpack.Imported(capsule)
        arr = cuda.from_cuda_array_interface(imp.cuda_array_interface(), owner=imp, sync=False)
        return GpuInput(arr, imp, int(dev_id), None)
    return None


def host_copy(obj):
    """A host NumPy copy of a small input that may be on the GPU."""
    g = import_gpu_array(obj)
    if g is None:
        return obj
    with get_device(g.ordinal or 0).gpu:
        return g.array.copy_to_host()


# -------------------------------------------------------------- benchmarks

def empty_launch(index=0, fast=True):
    """One launch of a kernel that does nothing (launch overhead), through
    the prepared-launch cache or (``fast=False``) numba's own dispatch."""
    dev = get_device(index)
    with dev.gpu:
        if fast:
            launch(dev, K.empty_kernel, 1, 1, dev.flag)
        else:
            K.empty_kernel[1, 1](dev.flag)
