"""CUDA backend (numba-cuda): the whole pipeline on the GPU.

``device="cuda"`` / ``"cuda:N"`` for :func:`hivox.voxelize`,
:func:`hivox.voxelize_points`, :func:`hivox.voxelize_lines`, ``out=``
re-voxelization and ``grid.hierarchy()``.  The kernels run the maths of
``hivox._kernels`` (the CPU backend's bodies, compiled for the GPU), so both
backends give the same words bit for bit; the scheduling is in
:mod:`hivox.backends.cuda_kernels`, the host side in
:mod:`hivox.backends.cuda_runtime`.

Words on the GPU
----------------
``grid.words`` of a CUDA grid is a :class:`DeviceWords`: a thin wrapper
around a numba device array (``.array``) that speaks both GPU array
protocols, so other libraries use the words in place, without a copy::

    torch.from_dlpack(g.words)     # DLPack (uint32 tensor)
    cupy.asarray(g.words)          # __cuda_array_interface__
    numba.cuda.as_cuda_array(g.words), or g.words.array

All work is issued on numba's default stream (the legacy default stream,
which orders itself with every blocking stream, e.g. PyTorch's and CuPy's
default streams); ``__dlpack__(stream=s)`` makes a consumer's explicit
stream ``s`` wait for it.

GPU arrays in
-------------
Vertices and faces given as any object with ``__cuda_array_interface__``
(CuPy, PyTorch, JAX, numba) or DLPack are read in place: they are checked
on the GPU (finite vertices, face indices in range: one small reduction and
one small copy back) before anything else runs, and converted to grid units
there.

Nothing here imports numba-cuda until a CUDA call is made: a missing package
or GPU fails at that call, with what to install.
"""

import os

import numpy as np

from . import cuda_dlpack

INSTALL_HINT = "pip install 'hivox[cuda]'"

_state = {"runtime": None, "error": None}


def _simulator():
    return os.environ.get("NUMBA_ENABLE_CUDASIM", "0") not in ("", "0")


def _runtime():
    """The loaded host-side module, or a clear error saying what is missing."""
    rt = _state["runtime"]
    if rt is not None:
        return rt
    if _state["error"] is not None:
        raise _state["error"]
    try:
        from numba import cuda
    except ImportError as exc:  # numba without the CUDA target package, or its bindings
        raise ImportError(f"device='cuda' needs numba-cuda and its CUDA libraries, which are "
                          f"not installed ({exc}): {INSTALL_HINT}") from exc
    if not _simulator():
        try:
            ok = cuda.is_available()
        except Exception:  # noqa: BLE001 - any driver failure means no usable GPU
            ok = False
        if not ok:
            err = RuntimeError(
                "device='cuda' needs an NVIDIA GPU with a working driver, but numba-cuda finds "
                f"none (numba.cuda.is_available() is False); use device='cpu', or install the "
                f"CUDA libraries with {INSTALL_HINT}")
            _state["error"] = err
            raise err
    from . import cuda_runtime
    _state["runtime"] = cuda_runtime
    return cuda_runtime


def available():
    """Whether ``device="cuda"`` can run here (numba-cuda and a GPU)."""
    try:
        _runtime()
        return True
    except (ImportError, RuntimeError):
        return False


def device_count():
    return _runtime().device_count()


# ------------------------------------------------------------------ words

class DeviceWords:
    """The words of a CUDA grid: ``(nx, ny, nw)`` uint32 in GPU memory.

    Exposes ``__cuda_array_interface__`` and ``__dlpack__`` (zero-copy views
    for CuPy, PyTorch, JAX, numba); ``.array`` is the numba device array;
    ``copy_to_host()`` copies to a NumPy array (nothing else does:
    ``np.asarray`` refuses, so that no copy happens by accident).
    """

    __slots__ = ("array", "index", "__weakref__")

    def __init__(self, array, index):
        self.array = array
        self.index = int(index)

    # array-like attributes
    @property
    def shape(self):
        return tuple(self.array.shape)

    @property
    def dtype(self):
        return np.dtype(self.array.dtype)

    @property
    def ndim(self):
        return len(self.array.shape)

    @property
    def size(self):
        return int(self.array.size)

    @property
    def nbytes(self):
        return int(self.array.size) * self.dtype.itemsize

    @property
    def strides(self):
        return tuple(self.array.strides)

    @property
    def device(self):
        return f"cuda:{self.index}"

    def __len__(self):
        return self.shape[0]

    def __getitem__(self, index):
        return self.array[index]

    def view(self, dtype):
        """A numba device array of the same memory viewed as ``dtype``."""
        return self.array.view(dtype)

    def copy_to_host(self):
        return _runtime().to_host(self)

    def __array__(self, dtype=None, copy=None):
        raise TypeError("the words are in GPU memory; copy them with words.copy_to_host() or "
                        "grid.to('cpu') (no implicit copy)")

    # GPU array protocols
    @property
    def __cuda_array_interface__(self):
        return self.array.__cuda_array_interface__

    def __dlpack_device__(self):
        return (cuda_dlpack.KDL_CUDA, self.index)

    def __dlpack__(self, *, stream=None, max_version=None, dl_device=None, copy=None):
        if dl_device is not None and tuple(dl_device) != self.__dlpack_device__():
            raise BufferError(f"the words live on cuda:{self.index}; DLPack export to device "
                              f"{tuple(dl_device)} would need a copy")
        if copy:
            raise BufferError("DLPack export of the words never copies (copy=True refused)")
        _runtime().order_for_consumer(self.index, stream)
        cai = self.array.__cuda_array_interface__
        return cuda_dlpack.export_capsule(cai["data"][0], cai["shape"], cai.get("strides"),
                                          np.dtype(cai["typestr"]), cuda_dlpack.KDL_CUDA,
                                          self.index, self)

    def __repr__(self):
        return f"DeviceWords(shape={self.shape}, dtype=uint32, device='cuda:{self.index}')"


# --------------------------------------------------------- device operations

class DeviceOps:
    """Array operations on the words of ``cuda:index`` (see ``hivox._devices``)."""

    def __init__(self, index):
        self.index = int(index)
        self._rt = _runtime()
        self._rt.check_index(self.index)

    def zeros(self, shape):
        return self._rt.zeros(self.index, shape)

    def zeros_levels(self, shapes):
        """One zeroed buffer for words of several shapes: (flat, views)."""
        from .._devices import level_views, levels_size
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


# ------------------------------------------------------ backend interface

def voxelize_triangles_into(grid, verts, faces, method, uv, alpha, threshold):
    """Backend entry point for host arrays: ``verts`` (V, 3) float64 in grid
    units, ``faces`` (F, 3) int64, ``grid.words`` cleared."""
    _runtime().voxelize_host_triangles(grid, verts, faces, method, uv, alpha, threshold)


def voxelize_points_into(grid, points):
    """Backend entry point: host ``points`` (P, 3) float64 in grid units."""
    _runtime().voxelize_host_points(grid, points)


def voxelize_device_arrays(vertices, faces, *, resolution=None, pitch=None, bounds=None,
                           method="conservative", uv=None, texture=None, alpha_threshold=0.5,
                           out=None, device=None):
    """:func:`hivox.voxelize` for GPU vertex/face arrays (used in place);
    ``device`` defaults to ``out``'s device, else the GPU holding the arrays."""
    return _runtime().voxelize_device_arrays(
        vertices, faces, resolution=resolution, pitch=pitch, bounds=bounds, method=method,
        uv=uv, texture=texture, alpha_threshold=alpha_threshold, out=out, device=device)


def mip_xy(src, dst):
    """levels[k] from levels[k-1] (words of CUDA grids)."""
    _runtime().mip_xy(src, dst)


def mip_xyz(src, dst):
    """octree[k] from octree[k-1] (words of CUDA grids)."""
    _runtime().mip_xyz(src, dst)


def rebuild_hierarchy(levels, octree):
    """Both pyramids in one pass per level (``levels``/``octree``: lists of
    words, entry 0 the grid's): ``len(octree) - 1`` launches in all."""
    _runtime().rebuild_hierarchy(levels, octree)
