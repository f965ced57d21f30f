"""Reading and writing: mesh files, grid formats.

``hivox.save(grid, path)`` / ``hivox.load(path)`` pick the format from the
extension through one registry (:mod:`hivox.io.formats`); each format lives in
its own module (``npz``, ``binvox``, ``vox``, ``ply``, ``meshes``, ``dense``).
Writers write atomically (:mod:`hivox.io.atomic`); readers validate a file
before they allocate a grid, and raise :class:`FormatError` naming the file
and the problem (or ``MemoryError`` when a header claims a grid larger than
memory).  No reader ever returns a partial grid.
"""


class FormatError(ValueError):
    """A file is not a valid instance of its format (wrong magic, truncated
    body, inconsistent header...).  The message names the file."""
