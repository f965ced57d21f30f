"""Mesh loading through trimesh (an optional dependency)."""

import os

import numpy as np


def require_trimesh(what="loading mesh files"):
    try:
        import trimesh
    except ImportError:
        raise ImportError(f"{what} needs trimesh: pip install 'hivox[mesh]' (or pip install trimesh)") from None
    return trimesh


def flatten_scene(scene):
    """(vertices, faces) of every mesh of a trimesh.Scene in world placement."""
    meshes = [g for g in scene.dump() if hasattr(g, "faces")] if hasattr(scene, "dump") else []
    if not meshes:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    verts, faces, base = [], [], 0
    for m in meshes:
        verts.append(np.asarray(m.vertices, dtype=np.float64))
        faces.append(np.asarray(m.faces, dtype=np.int64) + base)
        base += len(m.vertices)
    return np.concatenate(verts), np.concatenate(faces)


def load_mesh_file(path):
    """(vertices, faces) of a mesh file; scenes are flattened."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"mesh file not found: {path}")
    trimesh = require_trimesh()
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # noqa: BLE001 - translate into user terms
        raise ValueError(f"could not read mesh file {path}: {exc}") from exc
    if isinstance(loaded, trimesh.Scene):
        return flatten_scene(loaded)
    if not hasattr(loaded, "faces"):
        raise ValueError(f"{path} holds no triangles (got {type(loaded).__name__})")
    return np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64)


def load_mesh(mesh, faces=None):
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
