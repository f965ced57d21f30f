"""Reading and writing: mesh files, grid formats.

``hivox.save(grid, path)`` / ``hivox.load(path)`` pick the format from the
extension through one registry (:mod:`hivox.io.formats`); each format lives in
its own module (``npz``, ``binvox``, ``vox``, ``ply``, ``meshes``, ``dense``).
Writers write atomically (:mod:`hivox.io.atomic`).

Readers treat every file as hostile: nothing is allocated, inflated or looped
over from a number read in a file until that number has been checked against
the bytes actually present and against the memory available (the helpers and
the bounds are in :mod:`hivox.io._limits`; each reader's docstring lists its
checks).  A bad file raises :class:`FormatError` naming the file and the
field, a file claiming more than memory raises ``MemoryError`` naming the
file, and no reader ever returns a partial grid.  Mesh files
(``hivox.io.mesh.load_mesh_file``) that hold no triangles are a
:class:`FormatError` too.
"""


class FormatError(ValueError):
    """A file is not a valid instance of its format (wrong magic, truncated
    body, inconsistent header...).  The message names the file."""
