"""The words of a CUDA grid: :class:`DeviceWords`, a thin wrapper of a numba
device array that speaks both GPU array protocols.

Other libraries use the words in place, without a copy::

    torch.from_dlpack(g.words)     # DLPack (uint32 tensor)
    cupy.asarray(g.words)          # __cuda_array_interface__
    numba.cuda.as_cuda_array(g.words), or g.words.array

All work is issued on numba's default stream (the legacy default stream,
which orders itself with every blocking stream, e.g. PyTorch's and CuPy's
default streams); ``__dlpack__(stream=s)`` makes a consumer's explicit
stream ``s`` wait for it.  This module imports no numba-cuda.
"""

import numpy as np

from . import dlpack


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
        from numba import cuda
        with cuda.gpus[self.index]:
            return np.ascontiguousarray(self.array.copy_to_host(), dtype=np.uint32)

    def __array__(self, dtype=None, copy=None):
        raise TypeError("the words are in GPU memory; copy them with words.copy_to_host() or "
                        "grid.to('cpu') (no implicit copy)")

    # GPU array protocols
    @property
    def __cuda_array_interface__(self):
        return self.array.__cuda_array_interface__

    def __dlpack_device__(self):
        return (dlpack.KDL_CUDA, self.index)

    def __dlpack__(self, *, stream=None, max_version=None, dl_device=None, copy=None):
        if dl_device is not None and tuple(dl_device) != self.__dlpack_device__():
            raise BufferError(f"the words live on cuda:{self.index}; DLPack export to device "
                              f"{tuple(dl_device)} would need a copy")
        if copy:
            raise BufferError("DLPack export of the words never copies (copy=True refused)")
        order_for_consumer(self.index, stream)
        cai = self.array.__cuda_array_interface__
        return dlpack.export_capsule(cai["data"][0], cai["shape"], cai.get("strides"),
                                          np.dtype(cai["typestr"]), dlpack.KDL_CUDA,
                                          self.index, self)

    def __repr__(self):
        return f"DeviceWords(shape={self.shape}, dtype=uint32, device='cuda:{self.index}')"


def order_for_consumer(index, stream):
    """Make a consumer's stream wait for the work issued on ours (DLPack
    ``stream`` argument: None, 1 and 2 are the default streams, which our
    legacy-default-stream work already orders with; -1: no sync asked)."""
    from ..._config import config
    if stream is None or config.cuda_simulator:
        return
    if not isinstance(stream, (int, np.integer)):
        raise TypeError(f"`stream` must be an integer CUDA stream handle, got {stream!r}")
    if int(stream) in (-1, 0, 1, 2):
        return
    from numba import cuda
    with cuda.gpus[index]:
        ev = cuda.event(timing=False)
        ev.record(cuda.default_stream())
        ev.wait(cuda.external_stream(int(stream)))


__all__ = ["DeviceWords", "order_for_consumer"]
