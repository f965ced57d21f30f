"""Dense volumes for scientific tools: ``.npy``, ``.tif`` (tifffile), ``.nrrd``
(pynrrd).

=======  ==========================  =============================================
format   array                       placement
=======  ==========================  =============================================
.npy     bool (nx, ny, nz), C order  none (load with origin=/pitch=)
.tif     uint8 0/255 pages, (z, y, x) ``hivox_origin``/``hivox_pitch`` in tifffile's
         (ImageJ/Fiji's z-stack)     JSON description; read back when present
.nrrd    uint8 0/1 (x, y, z), gzip   ``space directions`` = diag(pitch), ``space
                                     origin`` = centre of voxel 0 (NRRD's rule)
=======  ==========================  =============================================

Readers accept any integer, float or bool data (nonzero = set) and validate
the header's shape against memory and the file's size before reading the
body.  The .npy writer streams one chunk of x slabs at a time; the .tif and
.nrrd writers hold the dense uint8 volume (their libraries take whole arrays).
"""

import io
import os

import numpy as np

from ..grid import BitGrid, check_shape, words_shape
from . import FormatError
from ._words import dense_chunks, host_words, pack, x_chunks, z_slice
from .atomic import atomic_open


def _check(shape, path):
    try:
        return check_shape(shape)
    except MemoryError as exc:
        raise MemoryError(f"{path}: header claims a {tuple(shape)} grid: {exc}") from None


def _check_dtype(dtype, path):
    if not (dtype == np.bool_ or np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)):
        raise FormatError(f"{path}: voxel data of dtype {dtype} is not bool, integer or float")


def _pack_array(a, shape):
    """Words of a dense (nx, ny, nz) array-like (memory-mapped is fine),
    packed one chunk of x slabs at a time."""
    words = np.zeros(words_shape(shape), np.uint32)
    for x0, x1 in x_chunks(shape):
        words[x0:x1] = pack(np.asarray(a[x0:x1]) != 0)
    return words


# ---------------------------------------------------------------------- .npy

def write_npy(grid, path):
    """Write the dense bool (nx, ny, nz) array (NumPy .npy, C order)."""
    with atomic_open(path) as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.bool_)),
                 "fortran_order": False, "shape": tuple(grid.shape)})
        for _, _, dense in dense_chunks(grid):
            fh.write(np.ascontiguousarray(dense).tobytes())


def read_npy(path):
    """Read a 3D .npy array (nonzero = set) as a grid with origin 0, pitch 1."""
    path = os.fspath(path)
    with open(path, "rb") as fh:
        try:
            version = np.lib.format.read_magic(fh)
            shape, fortran, dtype = (np.lib.format.read_array_header_1_0(fh) if version == (1, 0)
                                     else np.lib.format.read_array_header_2_0(fh))
        except Exception as exc:  # noqa: BLE001 - NumPy raises several types here
            raise FormatError(f"{path}: not a valid .npy file ({exc})") from None
        offset = fh.tell()
    if len(shape) != 3 or min(shape, default=0) < 1:
        raise FormatError(f"{path}: .npy array must be 3D and non-empty, got shape {shape}")
    _check_dtype(dtype, path)
    shape = _check(shape, path)
    need = offset + dtype.itemsize * shape[0] * shape[1] * shape[2]
    have = os.path.getsize(path)
    if have < need:
        raise FormatError(f"{path}: .npy body is truncated ({have} bytes, the header needs {need})")
    a = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape,
                  order="F" if fortran else "C")
    try:
        words = _pack_array(a, shape)
    finally:
        del a
    return BitGrid(words, shape)


# ---------------------------------------------------------------------- .tif

def _require(module, package, what):
    try:
        return __import__(module)
    except ImportError:
        raise ImportError(f"{what} needs {package}: pip install 'hivox[formats]' "
                          f"(or pip install {package})") from None


def write_tif(grid, path, *, compression="zlib"):
    """Write a z-stack of uint8 pages (0 empty, 255 set), page k the slice
    z = k as a (ny, nx) image (ImageJ/Fiji axis order ZYX)."""
    tifffile = _require("tifffile", "tifffile", ".tif volumes")
    words = host_words(grid)
    nx, ny, nz = grid.shape
    stack = np.empty((nz, ny, nx), np.uint8)
    for k in range(nz):
        stack[k] = z_slice(words, k).T.astype(np.uint8) * np.uint8(255)
    meta = {"axes": "ZYX", "hivox_origin": [float(v) for v in grid.origin],
            "hivox_pitch": [float(v) for v in grid.pitch]}
    # tifffile wants a named file or a seekable buffer: compress into memory
    # (binary stacks compress well), then write atomically
    buf = io.BytesIO()
    tifffile.imwrite(buf, stack, photometric="minisblack", compression=compression, metadata=meta)
    with atomic_open(path) as fh:
        fh.write(buf.getvalue())


def read_tif(path):
    """Read a (z, y, x) stack (or one (y, x) page) as a grid; the placement
    comes from a hivox-written description, else origin 0, pitch 1."""
    tifffile = _require("tifffile", "tifffile", ".tif volumes")
    path = os.fspath(path)
    try:
        tif = tifffile.TiffFile(path)
    except Exception as exc:  # noqa: BLE001 - tifffile raises several types
        raise FormatError(f"{path}: not a readable TIFF file ({exc})") from None
    with tif:
        if not tif.series:
            raise FormatError(f"{path}: TIFF file holds no image")
        series = tif.series[0]
        shp = tuple(int(s) for s in series.shape)
        if len(shp) == 2:
            shp = (1,) + shp
        if len(shp) != 3:
            raise FormatError(f"{path}: TIFF volume must be (z, y, x), got shape {series.shape}")
        _check_dtype(np.dtype(series.dtype), path)
        nz, ny, nx = shp
        shape = _check((nx, ny, nz), path)
        try:
            data = series.asarray().reshape(nz, ny, nx)
        except Exception as exc:  # noqa: BLE001 - truncated strips, bad compression, ...
            raise FormatError(f"{path}: could not read the TIFF pages ({type(exc).__name__}: "
                              f"{exc})") from None
        meta = (tif.shaped_metadata or [{}])[0] if hasattr(tif, "shaped_metadata") else {}
    origin, pitch = _meta_vec(meta, "hivox_origin", 0.0), _meta_vec(meta, "hivox_pitch", 1.0)
    if np.any(pitch <= 0):
        raise FormatError(f"{path}: hivox_pitch must be positive, got {pitch.tolist()}")
    words = _pack_array(data.transpose(2, 1, 0), shape)
    return BitGrid(words, shape, origin, pitch)


def _meta_vec(meta, key, default):
    try:
        v = np.asarray(meta.get(key, [default] * 3), np.float64) if isinstance(meta, dict) \
            else np.full(3, default)
    except (TypeError, ValueError):
        v = np.full(3, default)
    return v if v.shape == (3,) and np.all(np.isfinite(v)) else np.full(3, default)


# --------------------------------------------------------------------- .nrrd

def write_nrrd(grid, path, *, encoding="gzip"):
    """Write a uint8 (x, y, z) NRRD volume with its placement."""
    nrrd = _require("nrrd", "pynrrd", ".nrrd volumes")
    header = {"type": "uint8", "dimension": 3, "space dimension": 3,
              "space directions": np.diag(grid.pitch),
              "space origin": grid.origin + 0.5 * grid.pitch,
              "kinds": ["domain", "domain", "domain"], "encoding": encoding}
    with atomic_open(path) as fh:
        nrrd.write(fh, grid.to_dense().astype(np.uint8), header)


def read_nrrd(path):
    """Read a 3D NRRD volume (nonzero = set) with its placement."""
    nrrd = _require("nrrd", "pynrrd", ".nrrd volumes")
    path = os.fspath(path)
    with open(path, "rb") as fh:
        try:
            header = nrrd.read_header(fh)
        except Exception as exc:  # noqa: BLE001 - pynrrd raises several types
            raise FormatError(f"{path}: not a valid NRRD header ({exc})") from None
        sizes = [int(s) for s in np.atleast_1d(header.get("sizes", []))]
        if int(header.get("dimension", 0)) != 3 or len(sizes) != 3 or min(sizes) < 1:
            raise FormatError(f"{path}: NRRD volume must have 3 axes, got sizes {sizes}")
        shape = _check(sizes, path)
        try:
            pitch, origin = _nrrd_placement(header, path)
        except (TypeError, ValueError) as exc:
            if isinstance(exc, FormatError):
                raise
            raise FormatError(f"{path}: invalid NRRD placement fields ({exc})") from None
        try:
            data = nrrd.read_data(header, fh, path)
        except Exception as exc:  # noqa: BLE001 - truncated gzip, bad type, ...
            raise FormatError(f"{path}: could not read the NRRD data ({type(exc).__name__}: "
                              f"{exc})") from None
    if tuple(data.shape) != shape:
        raise FormatError(f"{path}: NRRD data has shape {data.shape}, the header says {shape}")
    _check_dtype(data.dtype, path)
    return BitGrid(_pack_array(data, shape), shape, origin, pitch)


def _nrrd_placement(header, path):
    """(pitch, origin) from 'space directions' (or 'spacings') and 'space
    origin' (the centre of the first voxel, NRRD's rule)."""
    pitch, centre0 = np.ones(3), None
    if "space directions" in header:
        d = np.asarray(header["space directions"], np.float64)
        if d.shape != (3, 3) or not np.all(np.isfinite(d)) or np.any(d - np.diag(np.diag(d))) \
                or np.any(np.diag(d) <= 0):
            raise FormatError(f"{path}: NRRD 'space directions' must be a positive diagonal "
                              f"(axis-aligned voxels), got {d.tolist()}")
        pitch = np.diag(d).copy()
    elif "spacings" in header:
        pitch = np.asarray(header["spacings"], np.float64).ravel()
    if "space origin" in header:
        centre0 = np.asarray(header["space origin"], np.float64).ravel()
    if pitch.shape != (3,) or not np.all(np.isfinite(pitch)) or np.any(pitch <= 0) or (
            centre0 is not None and (centre0.shape != (3,) or not np.all(np.isfinite(centre0)))):
        raise FormatError(f"{path}: invalid NRRD placement (pitch {pitch.tolist()}, space origin "
                          f"{None if centre0 is None else centre0.tolist()})")
    origin = np.zeros(3) if centre0 is None else centre0 - 0.5 * pitch
    return pitch, origin
