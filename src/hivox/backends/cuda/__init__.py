"""The CUDA backend (numba-cuda): ``device="cuda"`` / ``"cuda:N"``.

The whole pipeline runs on the GPU, on the maths of :mod:`hivox._kernels`
(the CPU backend's bodies, compiled for the GPU), so both backends give the
same words bit for bit.

Files
-----
``words.py``    :class:`DeviceWords`, the words of a CUDA grid (DLPack and
                ``__cuda_array_interface__``; no numba-cuda import)
``dlpack.py``   DLPack export / import through ctypes
``compile.py``  how every kernel is compiled (LTO off, no FMA contraction,
                the atomics), the simulator switch, block counts
``runtime.py``  per-GPU state, cached buffers, prepared launches, word
                operations, GPU inputs taken in place, the hierarchy
``kernels.py``  the kernels of the words and inputs (pyramid levels,
                popcounts, input checks, points)
``voxelize.py`` the triangle voxelizer: its kernels and their schedule
``apps.py``     the applications' drivers
``trace.py``    ray queries and the shadow / AO renderers

Nothing here imports numba-cuda until a CUDA backend object is made (the
first call with a CUDA device): a missing package or GPU fails at that call,
with what to install.

GPU arrays in
-------------
Vertices and faces given as any object with ``__cuda_array_interface__``
(CuPy, PyTorch, JAX, numba) or DLPack are read in place: they are checked
on the GPU (finite vertices, face indices in range: one small reduction and
one small copy back) before anything else runs, and converted to grid units
there.
"""

import importlib
import threading

from .. import Backend
from ..._config import config
from ..._inputs import level_views, levels_size
from ..._optional import install_hint
from .words import DeviceWords

_state = {"runtime": None, "error": None}
_lock = threading.Lock()


def load_runtime():
    """The host-side module (``runtime.py``), loaded once numba-cuda and a
    GPU (or the simulator) are known to be there; a clear error otherwise."""
    rt = _state["runtime"]
    if rt is not None:
        return rt
    if _state["error"] is not None:
        raise _state["error"]
    with _lock:
        if _state["runtime"] is not None:
            return _state["runtime"]
        try:
            from numba import cuda
        except ImportError as exc:  # numba without the CUDA target package, or its bindings
            raise ImportError(f"device='cuda' needs numba-cuda and its CUDA libraries, which "
                              f"are not installed ({exc}): {install_hint('numba.cuda')}") from exc
        if not config.cuda_simulator:
            try:
                ok = cuda.is_available()
            except Exception:  # noqa: BLE001 - any driver failure means no usable GPU
                ok = False
            if not ok:
                err = RuntimeError(
                    "device='cuda' needs an NVIDIA GPU with a working driver, but numba-cuda "
                    "finds none (numba.cuda.is_available() is False); use device='cpu', or "
                    f"install the CUDA libraries with {install_hint('numba.cuda')}")
                _state["error"] = err
                raise err
        from . import runtime as rt
        _state["runtime"] = rt
        return rt


def available():
    """Whether ``device="cuda"`` can run here (numba-cuda and a GPU)."""
    try:
        load_runtime()
        return True
    except (ImportError, RuntimeError):
        return False


def device_count():
    return load_runtime().device_count()


class CUDABackend(Backend):
    """One GPU's backend (see :mod:`hivox.backends` for the protocol)."""

    kind = "cuda"
    host_words = False
    features = frozenset({"apps", "trace", "render", "tiles"})

    def __init__(self, index):
        self.index = int(index)
        self.name = self.grid_device = f"cuda:{self.index}"
        self._rt = load_runtime()
        self._rt.check_index(self.index)

    # ------------------------------------------------------------ words
    def zeros(self, shape):
        return self._rt.zeros(self.index, shape)

    def zeros_levels(self, shapes):
        """One zeroed buffer for words of several shapes: (flat, views)."""
        flat = self.zeros((levels_size(shapes),))
        return flat, [DeviceWords(v, self.index) for v in level_views(flat.array, shapes)]

    def copy(self, words):
        return self._rt.copy(self.index, words)

    def count(self, words):
        return self._rt.count(self.index, words)

    def clear(self, words):
        self._rt.clear(self.index, words)

    def to_host(self, words):
        return self._rt.to_host(words)

    def from_host(self, host_words):
        return self._rt.from_host(self.index, host_words)

    def adopt(self, gpu_array):
        """The words of a grid viewing another library's GPU array in place."""
        return self._rt.adopt(self.index, gpu_array)

    # ------------------------------------------------------------ voxelization
    def to_grid_units(self, points, origin, pitch):
        from ..cpu.voxelize import to_grid_units     # host arrays: converted on the host
        return to_grid_units(points, origin, pitch)

    def voxelize_triangles_into(self, grid, verts, faces, method, uv, alpha, threshold):
        """Host arrays (``verts`` in grid units); ``grid.words`` cleared."""
        self._voxelizer.voxelize_host_triangles(grid, verts, faces, method, uv, alpha, threshold)

    def voxelize_window(self, verts, faces, words, shape, start, method, uv, alpha, threshold):
        """Host triangles into the host ``words`` of a window (a tile),
        voxelized on this GPU."""
        self._voxelizer.voxelize_window(self.index, verts, faces, words, shape, start, method,
                                        uv, alpha, threshold)

    def voxelize_points_into(self, grid, points):
        self._voxelizer.voxelize_host_points(grid, points)

    def device_mesh(self, vertices, faces, **kw):
        """GPU vertex / face arrays (used in place) checked on this GPU."""
        return self._voxelizer.device_mesh(self.index, vertices, faces, **kw)

    def voxelize_device_mesh(self, grid, mesh):
        self._voxelizer.voxelize_device_mesh(grid, mesh)

    @property
    def _voxelizer(self):
        return importlib.import_module(".voxelize", __name__)

    # ------------------------------------------------------------ hierarchy
    def rebuild_hierarchy(self, levels, octree):
        """Both pyramids in one pass per level: ``len(octree) - 1`` launches."""
        self._rt.rebuild_hierarchy(levels, octree)

    # ------------------------------------------------------------ layers above
    @property
    def apps(self):
        return importlib.import_module(".apps", __name__)

    @property
    def trace(self):
        return importlib.import_module(".trace", __name__)


def backend(index):
    """The backend of ``cuda:index`` (the registry's factory)."""
    return CUDABackend(0 if index is None else index)


__all__ = ["CUDABackend", "DeviceWords", "backend", "available", "device_count", "load_runtime"]
