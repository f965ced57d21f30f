"""Mesh loading through trimesh (an optional dependency).

:func:`load_mesh_file` is the one way hivox reads a mesh file (the API's
``hivox.voxelize(path)``, the CLI and :mod:`hivox.batch` all go through it).
A file that yields no triangles -- empty, only comments, vertices without
faces, a point cloud -- is an error (:class:`FormatError`), never an empty
mesh: an empty grid written for an unreadable input looks like a success.

Reading a hostile file: before trimesh parses anything sized by the file,

- a binary glTF (``.glb``) or glTF JSON is checked here: the container's
  chunk lengths against the file, and every accessor's count against the
  bytes of its buffer view (an accessor without a buffer view is zeros of
  its declared size, so it may not claim more than the file holds);
- a zip container (``.zip``, ``.3mf``) has its entries checked like an
  ``.npz`` (count, method, declared sizes against the compressed bytes and
  memory); a bzip2 stream (``.tar.bz2``, ``.bz2``) is inflated once,
  discarding, and refused if it inflates past memory or past what deflate
  could produce from its bytes (:data:`MAX_DEFLATE_RATIO`); so is a gzip
  stream (``.tar.gz``) too large for deflate's own bound to fit in memory;
- materials and textures are not loaded (``skip_materials``: voxelization
  needs only the triangles, and texture decoders are their own attack
  surface), and files a mesh refers to (a glTF buffer ``uri``) are read only
  when they are regular files in the mesh's own folder, of a size memory
  holds (never ``/dev/zero``, a FIFO, or ``../../elsewhere``).

Binary STL, OBJ, OFF and PLY are left to trimesh: binary STL's triangle
count is checked against the file's length there, and the text formats cost
memory in proportion to the file.  Meshes inside an archive are not checked
beyond the archive's own sizes.
"""

from __future__ import annotations

import bz2
import json
import os
import zipfile
import zlib
from types import ModuleType
from typing import Any

import numpy as np

from . import FormatError
from ._limits import (MAX_DEFLATE_RATIO, allocating, check_bytes, check_zip_member,
                      zip_directory)
from .._typing import ArrayLike, Mesh, NDArray, PathLike

#: at most this many entries in a zip container of meshes
MAX_ARCHIVE_ENTRIES = 4096


def require_trimesh(what: str = "loading mesh files") -> ModuleType:
    try:
        import trimesh
    except ImportError:
        raise ImportError(f"{what} needs trimesh: pip install 'hivox[mesh]' (or pip install trimesh)") from None
    return trimesh


def flatten_scene(scene: Any) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(vertices, faces) of every mesh of a trimesh.Scene in world placement."""
    meshes = [g for g in scene.dump() if hasattr(g, "faces")] if hasattr(scene, "dump") else []
    if not meshes:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    verts: list[NDArray[np.float64]] = []
    faces: list[NDArray[np.int64]] = []
    base = 0
    for m in meshes:
        verts.append(np.asarray(m.vertices, dtype=np.float64))
        faces.append(np.asarray(m.faces, dtype=np.int64) + base)
        base += len(m.vertices)
    return np.concatenate(verts), np.concatenate(faces)


def load_mesh_file(path: PathLike) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(vertices, faces) of a mesh file; scenes are flattened.

    Raises
    ------
    FileNotFoundError
        No such file.
    FormatError (a ValueError)
        The file cannot be read as a mesh, or holds no triangles (an empty
        file, only comments, vertices without faces); the message names the
        file.
    MemoryError
        The file declares more data than memory holds.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"mesh file not found: {path}")
    trimesh = require_trimesh()
    vertices, faces = read_triangles(path, trimesh)
    if len(faces) == 0:
        raise FormatError(f"{path}: the mesh file holds no triangles (it is empty, holds only "
                          f"comments, or has vertices but no faces)")
    return vertices, faces


def read_triangles(path: str, trimesh: ModuleType
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(vertices float64 (V, 3), faces int64 (F, 3)) of a mesh file, through
    :func:`load_trimesh`; no triangles gives empty arrays."""
    loaded = load_trimesh(path, trimesh)
    if isinstance(loaded, trimesh.Scene):
        return flatten_scene(loaded)
    if hasattr(loaded, "faces"):
        return (np.asarray(loaded.vertices, dtype=np.float64),
                np.asarray(loaded.faces, dtype=np.int64))
    return np.zeros((0, 3)), np.zeros((0, 3), np.int64)


def load_mesh(mesh: Mesh, faces: ArrayLike | None = None) -> tuple[Any, Any]:
    """(vertices, faces) from arrays, a trimesh object (scenes flattened), an
    object with ``vertices``/``faces``, or a mesh file path."""
    if isinstance(mesh, (str, os.PathLike)):
        if faces is not None:
            raise ValueError("`faces` must be omitted when a mesh file path is given")
        return load_mesh_file(mesh)
    if hasattr(mesh, "dump") and hasattr(mesh, "geometry"):  # trimesh.Scene
        if faces is not None:
            raise ValueError("`faces` must be omitted when a trimesh.Scene is given")
        return flatten_scene(mesh)
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        if faces is not None:
            raise ValueError("`faces` must be omitted when a mesh object is given")
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if faces is None:
        raise TypeError("`faces` is required when `mesh_or_vertices` is a vertex array")
    return mesh, faces


def load_trimesh(path: str, trimesh: ModuleType) -> Any:
    """``trimesh.load`` of ``path`` after the checks of the module docstring;
    any loader failure becomes a :class:`FormatError` naming the file."""
    check_mesh_file(path)
    try:
        with allocating(path, "the mesh"):
            return trimesh.load(path, process=False, skip_materials=True,
                                resolver=_folder_resolver(trimesh, path))
    except (FormatError, MemoryError):
        raise
    except RecursionError:
        raise FormatError(f"{path}: could not read the mesh (nested too deeply)") from None
    except Exception as exc:  # noqa: BLE001 - translate any loader failure
        raise FormatError(f"{path}: could not read the mesh ({type(exc).__name__}: "
                          f"{exc})") from None


def check_mesh_file(path: str) -> None:
    """The checks of the module docstring that come before trimesh."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        magic = fh.read(4)
        fh.seek(0)
        if magic == b"glTF":
            _check_glb(fh, size, path)
        elif magic[:2] == b"PK":
            _check_zip(fh, size, path)
        elif magic[:2] == b"\x1f\x8b":
            _check_stream(fh, size, path, "gzip", zlib.decompressobj(zlib.MAX_WBITS | 16))
        elif magic[:3] == b"BZh":
            _check_stream(fh, size, path, "bzip2", bz2.BZ2Decompressor())
        elif path.lower().endswith(".gltf"):
            check_bytes(size, path, "the glTF JSON")
            _check_gltf(_json(fh.read(), path), size, None, path)


# ---------------------------------------------------------------------- glTF

_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _json(data, path):
    try:
        return json.loads(data)
    except RecursionError:
        raise FormatError(f"{path}: glTF JSON is nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: glTF JSON is not valid ({exc})") from None


def _check_glb(fh, size, path):
    """A binary glTF: 12-byte header (magic, version 2, total length), then
    (length, type) chunks inside that length, the first one JSON."""
    head = fh.read(12)
    if len(head) < 12:
        raise FormatError(f"{path}: binary glTF header is truncated")
    version, length = int.from_bytes(head[4:8], "little"), int.from_bytes(head[8:12], "little")
    if version != 2:
        raise FormatError(f"{path}: binary glTF version {version} is not read (2 is)")
    if length > size:
        raise FormatError(f"{path}: binary glTF header claims {length} bytes, the file holds "
                          f"{size}")
    pos, chunks = 12, []
    while pos + 8 <= length:
        fh.seek(pos)
        n, kind = int.from_bytes(fh.read(4), "little"), fh.read(4)
        if pos + 8 + n > length:
            raise FormatError(f"{path}: binary glTF chunk {kind!r} at byte {pos} claims {n} "
                              f"bytes, past the file's declared length {length}")
        chunks.append((kind, pos + 8, n))
        pos += 8 + n
    if not chunks or chunks[0][0] != b"JSON":
        raise FormatError(f"{path}: binary glTF has no leading JSON chunk")
    fh.seek(chunks[0][1])
    gltf = _json(fh.read(chunks[0][2]), path)
    binary = chunks[1][2] if len(chunks) > 1 and chunks[1][0] == b"BIN\0" else None
    _check_gltf(gltf, size, binary, path)


def _int(value, what, path):
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise FormatError(f"{path}: glTF {what} must be a non-negative integer, got {value!r}")
    return value


def _check_gltf(gltf, size, binary, path):
    """Every accessor within its buffer view, every view within its buffer,
    every buffer within the bytes it comes from (the BIN chunk, a data URI,
    or a file beside the mesh, checked when it is read)."""
    if not isinstance(gltf, dict):
        raise FormatError(f"{path}: glTF JSON is not an object")
    buffers, views, accessors = (gltf.get(k, []) for k in ("buffers", "bufferViews", "accessors"))
    if not all(isinstance(x, list) for x in (buffers, views, accessors)):
        raise FormatError(f"{path}: glTF 'buffers', 'bufferViews' and 'accessors' must be lists")
    buffer_bytes = []
    for i, b in enumerate(buffers):
        if not isinstance(b, dict):
            raise FormatError(f"{path}: glTF buffer {i} is not an object")
        n = _int(b.get("byteLength"), f"buffer {i} 'byteLength'", path)
        uri = b.get("uri")
        if uri is None and not (i == 0 and binary is not None and n <= binary):
            raise FormatError(f"{path}: glTF buffer {i} claims {n} bytes, the binary chunk "
                              f"holds {binary or 0}")
        if isinstance(uri, str) and uri.startswith("data:") and n > size:
            raise FormatError(f"{path}: glTF buffer {i} claims {n} bytes from a data URI in a "
                              f"{size}-byte file")
        buffer_bytes.append(n)
    view_bytes = []
    for i, v in enumerate(views):
        if not isinstance(v, dict):
            raise FormatError(f"{path}: glTF buffer view {i} is not an object")
        b = _int(v.get("buffer"), f"buffer view {i} 'buffer'", path)
        start = _int(v.get("byteOffset", 0), f"buffer view {i} 'byteOffset'", path)
        n = _int(v.get("byteLength"), f"buffer view {i} 'byteLength'", path)
        if b >= len(buffer_bytes) or start + n > buffer_bytes[b]:
            raise FormatError(f"{path}: glTF buffer view {i} ({n} bytes at {start} of buffer {b}) "
                              f"lies outside its buffer")
        view_bytes.append(n)
    total = 0
    for i, a in enumerate(accessors):
        if not isinstance(a, dict):
            raise FormatError(f"{path}: glTF accessor {i} is not an object")
        count = _int(a.get("count"), f"accessor {i} 'count'", path)
        item = _COMPONENT_BYTES.get(a.get("componentType"))
        comps = _TYPE_COMPONENTS.get(a.get("type"))
        if item is None or comps is None:
            raise FormatError(f"{path}: glTF accessor {i} has an unknown componentType "
                              f"{a.get('componentType')!r} or type {a.get('type')!r}")
        nbytes = count * comps * item
        if "bufferView" in a:
            v = _int(a["bufferView"], f"accessor {i} 'bufferView'", path)
            if v >= len(view_bytes):
                raise FormatError(f"{path}: glTF accessor {i} refers to missing buffer view {v}")
            start = _int(a.get("byteOffset", 0), f"accessor {i} 'byteOffset'", path)
            stride = views[v].get("byteStride") or comps * item
            stride = _int(stride, f"buffer view {v} 'byteStride'", path)
            need = start + (count - 1) * stride + comps * item if count else 0
            if need > view_bytes[v]:
                raise FormatError(f"{path}: glTF accessor {i} claims {count} items ({need} bytes) "
                                  f"from buffer view {v} of {view_bytes[v]} bytes")
        elif nbytes > size:
            raise FormatError(f"{path}: glTF accessor {i} has no buffer view and claims {count} "
                              f"items ({nbytes} bytes of zeros), more than the {size}-byte file")
        sparse = a.get("sparse")
        if isinstance(sparse, dict) and _int(sparse.get("count"), f"accessor {i} sparse 'count'",
                                             path) > count:
            raise FormatError(f"{path}: glTF accessor {i} has more sparse values than items")
        total += nbytes
    check_bytes(total, path, "the glTF accessors")


# ---------------------------------------------------------------- containers

def _check_zip(fh, size, path):
    zip_directory(fh, path, "the mesh archive", MAX_ARCHIVE_ENTRIES, 1 << 22)
    try:
        with zipfile.ZipFile(fh) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, NotImplementedError, OSError, ValueError, EOFError) as exc:
        raise FormatError(f"{path}: not a readable zip archive ({exc})") from None
    for info in infos:
        check_zip_member(info, path, size, None)
    check_bytes(sum(i.file_size for i in infos), path, "the archive's members")


def _check_stream(fh, size, path, what, decoder):
    """Inflate the whole stream once, discarding it, up to the bound (for
    gzip only when deflate's own bound does not already fit in memory)."""
    from .._inputs import available_memory
    limit = MAX_DEFLATE_RATIO * size + (1 << 20)
    memory = available_memory()
    if what == "gzip" and (memory is None or limit <= memory):
        return
    if memory is not None:
        limit = min(limit, memory)
    total = 0
    # small reads, large outputs: a compressed byte can be worth a kilobyte
    step_in, step_out = 1 << 16, 1 << 24
    try:
        while not decoder.eof:
            if isinstance(decoder, bz2.BZ2Decompressor):
                data = fh.read(step_in) if decoder.needs_input else b""
                if decoder.needs_input and not data:
                    break
            else:
                data = decoder.unconsumed_tail or fh.read(step_in)
                if not data:
                    break
            total += len(decoder.decompress(data, step_out))
            if total > limit:
                raise FormatError(f"{path}: the {what} stream inflates to more than {limit} bytes "
                                  f"(more than {MAX_DEFLATE_RATIO} times its {size} bytes, or "
                                  f"than memory holds)")
    except (OSError, EOFError, ValueError, zlib.error) as exc:
        if isinstance(exc, FormatError):
            raise
        raise FormatError(f"{path}: corrupt {what} stream ({exc})") from None


# ------------------------------------------------------------------ resolver

def _folder_resolver(trimesh, path):
    """A trimesh resolver that reads only regular files inside the mesh's
    folder (after following links), of a size memory holds, and writes none."""
    parent = os.path.realpath(os.path.dirname(os.path.abspath(path)))

    class FolderResolver(trimesh.resolvers.Resolver):
        def __init__(self):
            self.parent = parent

        def get(self, name):
            name = str(name).strip()
            target = os.path.realpath(os.path.join(parent, name))
            if os.path.commonpath([target, parent]) != parent or not os.path.isfile(target):
                raise FormatError(f"{path}: refers to {name!r}, which is not a file in the "
                                  f"mesh's folder")
            check_bytes(os.path.getsize(target), path, f"the file {name!r} it refers to")
            with open(target, "rb") as fh:
                return fh.read()

        def write(self, name, data):
            raise FormatError(f"{path}: loading a mesh never writes files")

        def namespaced(self, namespace):
            return self

        def keys(self):
            return iter(())

    return FolderResolver()
