"""DLPack without a GPU library: export a device buffer as a ``dltensor``
capsule, and read one (for GPU inputs that speak DLPack but not the CUDA
array interface).  Pure ``ctypes``; no CUDA call is made here, so the same
code is tested on host memory (``np.from_dlpack``) where there is no GPU.

Only the unversioned ABI (DLPack 0.x ``DLManagedTensor``, capsule name
``"dltensor"``) is produced and read: every consumer accepts it (the array
API standard lets a producer answer ``max_version`` with it), and asking a
producer for it is what ``__dlpack__()`` with no ``max_version`` does.

Lifetime: an exported tensor keeps its owner (the Python object holding the
memory) alive in ``_ALIVE`` until the consumer calls the deleter, or until
the capsule is destroyed unconsumed (its destructor then calls the deleter,
as the protocol asks).
"""

from __future__ import annotations

import ctypes
import threading
from typing import Any

import numpy as np

KDL_CPU = 1
KDL_CUDA = 2
KDL_CUDA_HOST = 3
KDL_CUDA_MANAGED = 13

_INT, _UINT, _FLOAT, _BOOL = 0, 1, 2, 6


class DLDevice(ctypes.Structure):
    _fields_ = [("device_type", ctypes.c_int32), ("device_id", ctypes.c_int32)]


class DLDataType(ctypes.Structure):
    _fields_ = [("code", ctypes.c_uint8), ("bits", ctypes.c_uint8), ("lanes", ctypes.c_uint16)]


class DLTensor(ctypes.Structure):
    _fields_ = [("data", ctypes.c_void_p), ("device", DLDevice), ("ndim", ctypes.c_int32),
                ("dtype", DLDataType), ("shape", ctypes.POINTER(ctypes.c_int64)),
                ("strides", ctypes.POINTER(ctypes.c_int64)), ("byte_offset", ctypes.c_uint64)]


class DLManagedTensor(ctypes.Structure):
    pass


_DELETER = ctypes.CFUNCTYPE(None, ctypes.POINTER(DLManagedTensor))
DLManagedTensor._fields_ = [("dl_tensor", DLTensor), ("manager_ctx", ctypes.c_void_p),
                            ("deleter", _DELETER)]

# private prototypes (the shared ctypes.pythonapi entries are left alone)
_api = ctypes.pythonapi
_capsule_new = ctypes.PYFUNCTYPE(ctypes.py_object, ctypes.c_void_p, ctypes.c_char_p,
                                 ctypes.c_void_p)(("PyCapsule_New", _api))
_capsule_is_valid = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.py_object, ctypes.c_char_p)(
    ("PyCapsule_IsValid", _api))
_capsule_get = ctypes.PYFUNCTYPE(ctypes.c_void_p, ctypes.py_object, ctypes.c_char_p)(
    ("PyCapsule_GetPointer", _api))
_capsule_set_name = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.py_object, ctypes.c_char_p)(
    ("PyCapsule_SetName", _api))
# raw-pointer versions for the destructor, which must not make new references
# to the capsule it is destroying
_raw_is_valid = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_char_p)(
    ("PyCapsule_IsValid", _api))
_raw_get = ctypes.PYFUNCTYPE(ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p)(
    ("PyCapsule_GetPointer", _api))

# every live export: address of its DLManagedTensor -> what it keeps alive
_ALIVE: dict[int, tuple[Any, ...]] = {}
_LOCK = threading.Lock()


@_DELETER
def _deleter(managed):
    with _LOCK:
        _ALIVE.pop(ctypes.addressof(managed.contents), None)


_CAPSULE_DESTRUCTOR = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


@_CAPSULE_DESTRUCTOR
def _capsule_destructor(capsule_ptr):
    # an unconsumed capsule still has the name "dltensor": free it ourselves
    if _raw_is_valid(capsule_ptr, b"dltensor"):
        ptr = _raw_get(capsule_ptr, b"dltensor")
        _deleter(ctypes.cast(ptr, ctypes.POINTER(DLManagedTensor)))


def _dl_dtype(dtype):
    dtype = np.dtype(dtype)
    code = {"i": _INT, "u": _UINT, "f": _FLOAT, "b": _BOOL}.get(dtype.kind)
    if code is None:
        raise TypeError(f"DLPack export of dtype {dtype} is not supported")
    return DLDataType(code, dtype.itemsize * 8, 1)


def export_capsule(ptr, shape, strides_bytes, dtype, device_type, device_id, owner):
    """A ``dltensor`` PyCapsule for the array at device address ``ptr``.

    ``strides_bytes`` may be None (C order).  ``owner`` is kept alive until
    the consumer releases the tensor.
    """
    dtype = np.dtype(dtype)
    ndim = len(shape)
    shape_arr = (ctypes.c_int64 * max(ndim, 1))(*shape)
    if strides_bytes is None:
        strides = []
        step = 1
        for s in reversed(shape):
            strides.append(step)
            step *= int(s)
        strides = strides[::-1]
    else:
        for s in strides_bytes:
            if s % dtype.itemsize:
                raise ValueError("DLPack strides must be whole elements")
        strides = [s // dtype.itemsize for s in strides_bytes]
    strides_arr = (ctypes.c_int64 * max(ndim, 1))(*strides)
    managed = DLManagedTensor()
    managed.dl_tensor.data = ptr
    managed.dl_tensor.device = DLDevice(device_type, device_id)
    managed.dl_tensor.ndim = ndim
    managed.dl_tensor.dtype = _dl_dtype(dtype)
    managed.dl_tensor.shape = ctypes.cast(shape_arr, ctypes.POINTER(ctypes.c_int64))
    managed.dl_tensor.strides = ctypes.cast(strides_arr, ctypes.POINTER(ctypes.c_int64))
    managed.dl_tensor.byte_offset = 0
    managed.manager_ctx = None
    managed.deleter = _deleter
    address = ctypes.addressof(managed)
    with _LOCK:
        _ALIVE[address] = (managed, shape_arr, strides_arr, owner)
    return _capsule_new(address, b"dltensor", ctypes.cast(_capsule_destructor, ctypes.c_void_p))


class Imported:
    """A tensor read from a DLPack capsule: ``ptr``, ``shape``,
    ``strides_bytes`` (None for C order), ``dtype``, ``device`` (type, id).
    Holds the producer's tensor until :meth:`release` (or garbage collection),
    which calls the producer's deleter."""

    def __init__(self, capsule):
        if not _capsule_is_valid(capsule, b"dltensor"):
            raise TypeError("expected an unversioned DLPack capsule named 'dltensor'")
        address = _capsule_get(capsule, b"dltensor")
        managed = ctypes.cast(address, ctypes.POINTER(DLManagedTensor))
        t = managed.contents.dl_tensor
        # a consumed capsule is renamed, so its destructor will not free it
        _capsule_set_name(capsule, b"used_dltensor")
        self._managed = managed
        self._capsule = capsule
        dt = t.dtype
        if dt.lanes != 1:
            raise TypeError("DLPack tensors with vector lanes are not supported")
        kind = {_INT: "i", _UINT: "u", _FLOAT: "f", _BOOL: "b"}.get(dt.code)
        if kind is None:
            raise TypeError(f"DLPack dtype code {dt.code} is not supported")
        self.dtype = np.dtype("?") if kind == "b" else np.dtype(f"{kind}{dt.bits // 8}")
        ndim = t.ndim
        self.shape = tuple(int(t.shape[i]) for i in range(ndim))
        self.ptr = (t.data or 0) + int(t.byte_offset)
        if t.strides:
            self.strides_bytes = tuple(int(t.strides[i]) * self.dtype.itemsize for i in range(ndim))
        else:
            self.strides_bytes = None
        self.device = (int(t.device.device_type), int(t.device.device_id))

    def cuda_array_interface(self):
        return {"shape": self.shape, "strides": self.strides_bytes, "data": (self.ptr, False),
                "typestr": self.dtype.str, "version": 3, "stream": None}

    def release(self):
        managed, self._managed = self._managed, None
        if managed is not None and managed.contents.deleter:
            managed.contents.deleter(managed)

    def __del__(self):
        try:
            self.release()
        except Exception:  # noqa: BLE001 - never raise from a finalizer
            pass
