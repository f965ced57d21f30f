"""Host side of the CUDA backend: per-GPU state, cached buffers, launches,
and GPU inputs taken in place.  Imported by :mod:`hivox.backends.cuda` once
numba-cuda and a GPU (or the simulator) are known to be present.

The timed paths allocate nothing after their first call with given sizes
(buffers are cached per device and reused while the sizes stay the same)
and read nothing back to the host, except the one small copy that checks
GPU inputs before any kernel writes a grid.
"""

import collections
import math
import os
import threading
import warnings
import weakref

import numpy as np
from numba import cuda

from . import cuda_dlpack
from . import cuda_kernels as K
from .._kernels import raster as R
from .cuda import DeviceWords

SIMULATOR = K.SIMULATOR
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


def _human(n):
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024.0


# ------------------------------------------------------------------ devices

class Device:
    """State of one GPU: cached scratch buffers, the work-item counters (two,
    used alternately, see ``cuda_kernels``), dummies for the alpha inputs."""

    def __init__(self, index):
        self.index = index
        self.gpu = cuda.gpus[index]
        self.lock = threading.RLock()
        self.buffers = {}
        self.slot = 0
        self.counter_dirty = False
        with self.gpu:
            self.stream = cuda.default_stream()
            self.counter = cuda.to_device(np.zeros(2, np.uint64))
            self.no_uv = cuda.to_device(np.zeros((1, 3, 2), np.float64))
            self.no_alpha = cuda.to_device(np.ones((1, 1), np.float32))
            self.flag = cuda.to_device(np.zeros(1, np.uint32))
            if SIMULATOR:
                self.sms = 1
            else:
                self.sms = int(cuda.get_current_device().MULTIPROCESSOR_COUNT)
        self.grid_blocks = K.GRID_BLOCKS or (3 if SIMULATOR else 4 * self.sms)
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


_DEVICES = {}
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


def _grid_index(grid):
    return int(grid.device.split(":")[1])


def _words_index(words):
    if isinstance(words, DeviceWords):
        return words.index
    if SIMULATOR:
        return 0
    cai = getattr(words, "__cuda_array_interface__", None)
    if cai is not None:
        d = _pointer_device(cai["data"][0])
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
        free = _free_memory()
        raise MemoryError(
            f"{what} of {_human(nbytes)} does not fit on cuda:{dev.index} "
            f"({_human(free) if free is not None else 'unknown'} free); lower the resolution "
            f"or use hivox.voxelize_tiled") from exc


def _free_memory():
    if SIMULATOR:
        return None
    try:
        return int(cuda.current_context().get_memory_info()[0])
    except Exception:  # noqa: BLE001
        return None


def _memset0(dev, arr):
    if arr.size == 0:
        return
    if SIMULATOR:
        arr.copy_to_device(np.zeros(arr.shape, arr.dtype))
        return
    _driver.device_memset(arr, 0, arr.size * np.dtype(arr.dtype).itemsize, stream=dev.stream)


# ---------------------------------------------------------------- launches

FAST_LAUNCH = os.environ.get("HIVOX_CUDA_FAST_LAUNCH", "1") != "0" and not SIMULATOR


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
        self.broken = not FAST_LAUNCH

    def _plain(self, griddim, blockdim, args):
        # small grids are deliberate here (the pyramid's top levels, the
        # input check): no "low occupancy" performance warning for them
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*under-utilization")
            self.kernel[griddim, blockdim](*args)

    def __call__(self, index, griddim, blockdim, args):
        if self.broken or not FAST_LAUNCH:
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


_LAUNCHERS = {}


def launch(dev, kernel, griddim, blockdim, *args):
    """``kernel[griddim, blockdim](*args)`` on ``dev`` (current context),
    through the prepared-launch cache."""
    launcher = _LAUNCHERS.get(id(kernel))
    if launcher is None:
        launcher = _LAUNCHERS[id(kernel)] = _Launcher(kernel)
    launcher(dev.index, griddim, blockdim, args)


def _blocks(n):
    """Blocks for n threads of a grid-stride kernel (at least 1)."""
    return max(1, min(-(-int(n) // BLOCK), 1 << 20))


def _launch3(dev, kernel, xy, nwords, *args):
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
        free = _free_memory()
        if free is not None and nbytes > free:
            cuda.current_context().deallocations.clear()
            free = _free_memory()
            if free is not None and nbytes > free:
                raise MemoryError(
                    f"the words ({_human(nbytes)}) do not fit on cuda:{index}: only "
                    f"{_human(free)} of GPU memory is free; lower the resolution or use "
                    f"hivox.voxelize_tiled")
        arr = alloc(dev, shape, np.uint32, what="the words")
        _memset0(dev, arr)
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
        nb = min(dev.grid_blocks, _blocks(flat.size))
        partials = dev.buffer("count", (nb,), np.int64)
        launch(dev, K.popcount_partials, nb, BLOCK, flat, partials)
        return int(partials.copy_to_host().sum())


def clear(index, words):
    dev = get_device(index)
    with dev.gpu:
        _memset0(dev, raw(words))


def to_host(words):
    src = raw(words)
    index = _words_index(words)
    with get_device(index).gpu:
        return np.ascontiguousarray(src.copy_to_host(), dtype=np.uint32)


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


def order_for_consumer(index, stream):
    """Make a consumer's stream wait for the work issued on ours (DLPack
    ``stream`` argument: None, 1 and 2 are the default streams, which our
    legacy-default-stream work already orders with; -1: no sync asked)."""
    if stream is None or SIMULATOR:
        return
    if not isinstance(stream, (int, np.integer)):
        raise TypeError(f"`stream` must be an integer CUDA stream handle, got {stream!r}")
    if int(stream) in (-1, 0, 1, 2):
        return
    dev = get_device(index)
    with dev.gpu:
        ev = cuda.event(timing=False)
        ev.record(dev.stream)
        ev.wait(cuda.external_stream(int(stream)))


# -------------------------------------------------------------- triangles

def run_triangles(dev, words, nz, verts, faces, method, uv, alpha, threshold, balanced=True,
                  item_cost=None, item_rows=None):
    """OR triangles (device arrays, vertices in grid units) into ``words``
    (a numba device array, already cleared).  Two launches per pass (three
    passes for the paper's method on big jobs), no host sync.
    ``item_cost`` / ``item_rows``: work-item size (default: by the mesh's
    size, ``cuda_kernels.item_sizes``)."""
    nf = faces.shape[0]
    if nf == 0:
        return
    if nf >= K.MAX_FACES:
        raise ValueError(f"`faces` has {nf} triangles; the CUDA backend takes fewer than "
                         f"{K.MAX_FACES} per call: split the mesh")
    use_alpha = alpha is not None
    if not use_alpha:
        uv, alpha = dev.no_uv, dev.no_alpha
    thr = np.float32(threshold)
    cost, rows, big = K.item_sizes(nf)
    cost = cost if item_cost is None else item_cost
    rows = rows if item_rows is None else item_rows
    big_face = dev.buffer("big_face", (nf,), np.int32)
    big_start = dev.buffer("big_start", (nf,), np.int64)
    if dev.counter_dirty:   # a previous call stopped between its two launches
        _memset0(dev, dev.counter)
        dev.slot = 0
    # The paper's method as its three projections, one kernel pair each (the
    # same voxels: their union).  One kernel doing all three needs 240
    # registers (8 warps per SM): on the tree, the three alone took 1.0 ms at
    # 128^3 and 5.9 ms at 512^3 against 3.2 and 21.5 (H200).  Small jobs keep
    # the one kernel: there four more launches (~13 us each) would dominate.
    split = method == 1 and nf * max(words.shape[0], words.shape[1], nz) >= K.PAPER_SPLIT_WORK
    codes = (2, R.PROJECTION_Y, R.PROJECTION_X) if split else (method,)
    for code in codes:
        tri_kernel, item_kernel = K.triangle_kernels(code, use_alpha, balanced, cost, rows, big)
        slot = dev.slot
        args = (verts, faces, words, int(nz), uv, alpha, thr, dev.counter, slot, big_face,
                big_start)
        dev.counter_dirty = True
        launch(dev, tri_kernel, -(-nf // BLOCK), BLOCK, *args)
        if balanced:
            launch(dev, item_kernel, dev.grid_blocks, BLOCK, *args)
            dev.slot = 1 - slot
        dev.counter_dirty = False


def voxelize_host_triangles(grid, verts, faces, method, uv, alpha, threshold, balanced=True):
    """Host arrays (validated by hivox.voxelize; vertices in grid units)."""
    if faces.shape[0] == 0:
        return
    dev = get_device(_grid_index(grid))
    with dev.gpu, dev.lock:
        v = dev.upload("host_vertices", np.asarray(verts, np.float64))
        f = dev.upload("host_faces", faces)
        u = a = None
        if alpha is not None:
            u = dev.upload("host_uv", np.asarray(uv, np.float64))
            a = dev.upload("host_alpha", np.asarray(alpha, np.float32))
        run_triangles(dev, raw(grid.words), grid.shape[2], v, f, method, u, a, threshold, balanced)


def voxelize_grid_units(grid, verts, faces, method=0, uv=None, alpha=None, threshold=0.5, *,
                        balanced=True, clear=True, item_cost=None, item_rows=None):
    """Low-level entry (benchmarks, dynamic scenes): ``verts`` (V, 3) float64
    device array ALREADY in grid units, ``faces`` (F, 3) device int array,
    both trusted (not checked); ``uv`` per-corner (F, 3, 2) float64 and
    ``alpha`` (H, W) float32 device arrays or None.  Clears the words first
    unless ``clear=False``.  Asynchronous: nothing is read back."""
    dev = get_device(_grid_index(grid))
    with dev.gpu, dev.lock:
        words = raw(grid.words)
        if clear:
            _memset0(dev, words)
        grid.invalidate()
        run_triangles(dev, words, grid.shape[2], verts, faces, method, uv, alpha, threshold,
                      balanced, item_cost, item_rows)
    return grid


# ----------------------------------------------------------------- points

def voxelize_host_points(grid, pts):
    if pts.shape[0] == 0:
        return
    dev = get_device(_grid_index(grid))
    with dev.gpu, dev.lock:
        p = dev.upload("host_points", np.asarray(pts, np.float64))
        nx, ny, nz = grid.shape
        launch(dev, K.points, _blocks(p.shape[0]), BLOCK, p, raw(grid.words), nx, ny, nz)


# -------------------------------------------------------------- hierarchy

def mip_xy(src, dst):
    s, d = raw(src), raw(dst)
    dev = get_device(_words_index(dst))
    with dev.gpu:
        _launch3(dev, K.mip_xy, d.shape[:2], d.shape[2], s, d)


def mip_xyz(src, dst):
    s, d = raw(src), raw(dst)
    dev = get_device(_words_index(dst))
    with dev.gpu:
        _launch3(dev, K.mip_xyz, d.shape[:2], d.shape[2], s, d)


def rebuild_hierarchy(levels, octree):
    """levels[k] and octree[k] together, one launch per k (level 1 reads the
    grid's words once for both pyramids)."""
    if len(octree) < 2:
        return
    dev = get_device(_words_index(octree[0]))
    with dev.gpu:
        lv = [raw(w) for w in levels]
        oc = [raw(w) for w in octree]
        if len(lv) > 1:
            _launch3(dev, K.first_levels, oc[1].shape[:2], oc[1].shape[2], lv[0], lv[1], oc[1])
        else:
            _launch3(dev, K.mip_xyz, oc[1].shape[:2], oc[1].shape[2], oc[0], oc[1])
        for k in range(2, len(oc)):
            if k < len(lv):
                _launch3(dev, K.next_levels, oc[k].shape[:2], lv[k].shape[2] + oc[k].shape[2],
                         lv[k - 1], lv[k], oc[k - 1], oc[k])
            else:
                _launch3(dev, K.mip_xyz, oc[k].shape[:2], oc[k].shape[2], oc[k - 1], oc[k])


# ------------------------------------------------------------ GPU inputs

def _pointer_device(ptr):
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


def _wait_for_producer(stream, dev):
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
        return GpuInput(arr, obj, _pointer_device(cai["data"][0]), cai.get("stream"))
    if hasattr(obj, "__dlpack__") and hasattr(obj, "__dlpack_device__"):
        dev_type, dev_id = obj.__dlpack_device__()
        if int(dev_type) not in (cuda_dlpack.KDL_CUDA, cuda_dlpack.KDL_CUDA_MANAGED):
            return None
        try:
            capsule = obj.__dlpack__(stream=1)   # ready for the legacy default stream
        except TypeError:
            capsule = obj.__dlpack__()
        imp = cuda_dlpack.Imported(capsule)
        arr = cuda.from_cuda_array_interface(imp.cuda_array_interface(), owner=imp, sync=False)
        return GpuInput(arr, imp, int(dev_id), None)
    return None


def _host_copy(obj):
    """A host NumPy copy of a small input that may be on the GPU."""
    g = import_gpu_array(obj)
    if g is None:
        return obj
    with get_device(g.ordinal or 0).gpu:
        return g.array.copy_to_host()


def _check_gpu_shape(arr, name, kinds, what):
    dtype = np.dtype(arr.dtype)
    if dtype.kind not in kinds:
        raise TypeError(f"`{name}` must hold {what}, got dtype {dtype}")
    if len(arr.shape) != 2 or arr.shape[1] != 3:
        raise ValueError(f"`{name}` must have shape ({'F' if name == 'faces' else 'N'}, 3), "
                         f"got {tuple(arr.shape)}")


def _alpha_inputs(dev, uv, texture, nv, nf, alpha_threshold, method):
    """Check the alpha inputs before any kernel runs (hivox.voxelize's own
    checks for the texture, method and threshold; the uv shape here, its
    finiteness on the GPU for GPU uv).  Returns (uv, alpha): uv a device
    array, per-vertex (V, 2) or per-corner (F, 3, 2), used in place when
    given on the GPU; alpha an (H, W) float32 host array; or (None, None)."""
    from ..voxelize import _alpha_inputs as check
    if uv is None and texture is None:
        return None, None
    g = import_gpu_array(uv)
    shape = tuple(g.array.shape) if g is not None else np.shape(uv) if uv is not None else None
    if shape is not None and shape not in ((nv, 2), (nf, 3, 2)):
        raise ValueError(f"`uv` must be per-vertex ({nv}, 2) or per-corner ({nf}, 3, 2), "
                         f"got shape {shape}")
    t = _host_copy(texture) if texture is not None else None
    # texture, method, threshold (and "both or neither"): with a stand-in uv
    stand_in = None if uv is None else np.zeros((1, 3, 2))
    _, alpha = check(stand_in, t, np.zeros((1, 3), np.int64), nv, alpha_threshold, method)
    if g is None:
        u = np.asarray(uv, dtype=np.float64)
        if not np.all(np.isfinite(u)):
            raise ValueError("`uv` must be finite")
        return dev.upload("uv_given", u), alpha
    if np.dtype(g.array.dtype).kind != "f":
        raise TypeError(f"`uv` must hold floating-point texture coordinates, got dtype "
                        f"{np.dtype(g.array.dtype)}")
    _wait_for_producer(g.stream, dev)
    if not _contiguous(g.array):
        raise ValueError("`uv` on the GPU must be C-contiguous (e.g. tensor.contiguous(), "
                         "cupy.ascontiguousarray(uv))")
    if g.array.size:
        flat = g.array.ravel()
        nb = min(dev.grid_blocks, _blocks(flat.size))
        partials = dev.buffer("finite", (nb,), np.float64)
        launch(dev, K.first_nonfinite, nb, BLOCK, flat, partials)
        if math.isfinite(partials.copy_to_host().min()):
            raise ValueError("`uv` must be finite")
    return g.array, alpha


def _contiguous(arr):
    if SIMULATOR:
        return True
    return arr.__cuda_array_interface__.get("strides") is None


def voxelize_device_arrays(vertices, faces, *, resolution=None, pitch=None, bounds=None,
                           method="conservative", uv=None, texture=None, alpha_threshold=0.5,
                           out=None, device=None):
    from .. import _devices
    from ..grid import BitGrid
    from ..voxelize import METHODS, as_faces, as_points, place
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    # `out` and placement arguments: checked before any kernel runs
    if out is not None:
        if not isinstance(out, BitGrid):
            raise TypeError(f"`out` must be a hivox.BitGrid, got {type(out).__name__}")
        if resolution is not None or pitch is not None or bounds is not None:
            raise ValueError("`out` fixes the placement: leave `resolution`, `pitch` and `bounds` unset")
        if not out.device.startswith("cuda"):
            raise ValueError(f"`out` lives on {out.device!r}, but the mesh is given as GPU arrays; "
                             "pass an `out` grid on the GPU (grid.to('cuda'))")
    gv = import_gpu_array(vertices)
    gf = import_gpu_array(faces)
    # the device: out's, else the one asked, else the arrays'
    ordinals = {g.ordinal for g in (gv, gf) if g is not None and g.ordinal is not None}
    if out is not None:
        index = _grid_index(out)
    elif device is not None and _devices.normalize(device).startswith("cuda"):
        index = int(_devices.normalize(device).split(":")[1])
    elif ordinals:
        index = min(ordinals)
    else:
        index = cuda.get_current_device().id if not SIMULATOR else 0
    for name, g in (("vertices", gv), ("faces", gf)):
        if g is not None and g.ordinal is not None and g.ordinal != index:
            raise ValueError(f"`{name}` live on cuda:{g.ordinal}, but the grid is on cuda:{index}")
    dev = get_device(index)
    with dev.gpu, dev.lock:
        for g in (gv, gf):
            if g is not None:
                _wait_for_producer(g.stream, dev)
        if gv is not None:
            verts = gv.array
            _check_gpu_shape(verts, "vertices", "fiu", "real numbers")
        else:
            verts = dev.upload("host_vertices", as_points(vertices, "vertices"))
        nv = verts.shape[0]
        if gf is not None:
            tri = gf.array
            _check_gpu_shape(tri, "faces", "iu", "integer vertex indices")
        else:
            tri = dev.upload("host_faces", as_faces(faces, nv))
        nf = tri.shape[0]
        if nf >= K.MAX_FACES:
            raise ValueError(f"`faces` has {nf} triangles; the CUDA backend takes fewer than "
                             f"{K.MAX_FACES} per call: split the mesh")
        uv_in, alpha_h = _alpha_inputs(dev, uv, texture, nv, nf, alpha_threshold, method)
        # placement known before the data is read?  then convert in the same pass
        if out is not None:
            shape, origin, p = out.shape, out.origin, out.pitch
        elif bounds is not None:
            shape, origin, p = place(np.empty((0, 3)), resolution=resolution, pitch=pitch,
                                     bounds=bounds)
        else:
            shape = origin = p = None
        gu = dev.buffer("grid_units", (nv, 3), np.float64)
        lo, hi = _check_on_gpu(dev, verts, tri, origin, p, gu)
        if shape is None:
            shape, origin, p = place(np.empty((0, 3)), resolution=resolution, pitch=pitch,
                                     bounds=None if nv == 0 else np.stack([lo, hi]))
            if nv:
                launch(dev, K.to_grid_units, min(dev.grid_blocks, _blocks(nv)), BLOCK,
                       verts, *map(float, origin), *map(float, p), gu)
        uv_d = alpha_d = None
        if alpha_h is not None:
            if len(uv_in.shape) == 2:   # per-vertex: gathered to per-corner on the GPU
                uv_d = dev.buffer("uv_corner", (nf, 3, 2), np.float64)
                if nf:
                    launch(dev, K.gather_uv, min(dev.grid_blocks, _blocks(nf)), BLOCK, uv_in, tri,
                           uv_d)
            else:
                uv_d = uv_in
            alpha_d = dev.upload("alpha", alpha_h)
        if out is not None:
            grid = out
            _memset0(dev, raw(grid.words))
            grid.invalidate()
        else:
            grid = BitGrid.empty(shape, origin, p, device=f"cuda:{index}")
        run_triangles(dev, raw(grid.words), grid.shape[2], gu, tri, METHODS[method], uv_d,
                      alpha_d, float(alpha_threshold))
    return grid


def _check_on_gpu(dev, verts, faces, origin, pitch, gu):
    """Run ``prepare`` (with the grid-unit conversion when the placement is
    known) and raise on non-finite vertices or out-of-range face indices.
    Returns the vertices' (lo, hi) box (None, None when there are none)."""
    nv, nf = verts.shape[0], faces.shape[0]
    if nv == 0 and nf == 0:
        return None, None
    nb = min(dev.grid_blocks, _blocks(max(nv, nf)))
    partials = dev.buffer("prepare", (nb, K.NPART), np.float64)
    convert = origin is not None
    o = [float(x) for x in origin] if convert else [0.0] * 3
    p = [float(x) for x in pitch] if convert else [1.0] * 3
    launch(dev, K.prepare, nb, BLOCK, verts, faces, o[0], o[1], o[2], p[0], p[1], p[2], convert,
           gu, partials)
    part = partials.copy_to_host()
    lo = part[:, 0:3].min(axis=0)
    hi = part[:, 3:6].max(axis=0)
    bad = part[:, 6].min()
    if math.isfinite(bad):
        row = int(bad)
        values = verts[row:row + 1].copy_to_host()[0].tolist()
        raise ValueError(f"`vertices` must be finite, but row {row} is {values}")
    if nf:
        fmin, fmax = part[:, 7].min(), part[:, 8].max()
        if fmin < 0:
            raise ValueError(f"`faces` holds a negative vertex index ({int(fmin)})")
        if fmax >= nv:
            raise ValueError(f"`faces` holds vertex index {int(fmax)}, but there are only "
                             f"{nv} vertices")
    if nv == 0:
        return None, None
    return lo, hi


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
