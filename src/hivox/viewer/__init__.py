"""An interactive 3D viewer for bit-packed grids, in the browser and in
notebooks: the paper's hierarchical traversal, run by WebGL2 on the words
themselves.  No per-voxel geometry is ever built; NumPy only on this side.

Entry points
------------
- :func:`page_html` / :func:`write_page`: one self-contained HTML page (all
  script, shaders and data inline, no network access), viewable offline.
- :func:`serve`: that page from 127.0.0.1 on a free port (``hivox view``).
- :func:`show` / :func:`repr_html`: the page in a notebook cell, inside an
  ``<iframe srcdoc>``, size-capped through the pyramid.
- ``hivox.viewer.cli``: the ``hivox view`` command.

Design note
-----------
Textures.  The page receives the grid's words exactly as :mod:`hivox.grid`
defines them (``(nx, ny, nw)`` uint32, bit b of ``words[i, j, w]`` is voxel
``(i, j, 32w + b)``), deflated and base64-encoded.  The browser uploads them
as one ``R32UI`` 3D texture of width ``nw``, height ``ny``, depth ``nx``: a
texel is one 32-voxel word, the paper's column of voxels in a texel's
channels, and NumPy's C order is that texture's memory layout, so nothing is
transposed.  The browser also builds the paper's column-preserving xy-mip
pyramid (``hierarchy.levels``: each column the OR of its 2x2 children, z
kept) with the same ORs and uploads levels 1..top as a second R32UI texture,
an atlas (:func:`hivox.viewer.page.atlas_layout`).

The walk.  The fragment shader casts one ray per pixel from the camera model
of :mod:`hivox.viewer.camera` and walks the pyramid top-down with the
adaptive column mask: ``assets/traverse.glsl``, a GLSL ES 3.00 port of
:mod:`hivox._kernels.traverse` with the same state and robustness rules,
documented side by side with it (and where float32 differs).  The hit face
gives the normal (headlight, key light, optional hard shadow through the
same walk).  The level slider stops the walk at xy-mip level k (or octree
level k, with z quantized to 2^k); the clipping sliders shrink its box.

The budget.  A page holds the finest octree level of the grid whose two
textures fit ``max_bytes`` and ``max_texture_size`` (WebGL's
``MAX_3D_TEXTURE_SIZE``), decided from the shape before anything is built,
and names that level on screen when it is not 0
(:func:`hivox.viewer.page.choose_level`).

Testing.  ``window.hivoxViewer`` in the page exposes the camera uniforms and
a debug read-back (the hit cell of every pixel, as integers), so a test can
cast the same rays with :func:`hivox.first_hit` and compare exactly;
``benchmark(n)`` gives the milliseconds of each of n finished frames, the
camera orbiting between them (``bench/bench_viewer.py``).
"""

from __future__ import annotations

from typing import Any

from .camera import default_camera, grid_uniforms, pixel_rays
from .notebook import NotebookView, repr_html, show
from .page import (DEFAULT_MAX_BYTES, DEFAULT_MAX_TEXTURE_SIZE, choose_level, page_html, page_meta,
                   texture_bytes, write_page)


def __getattr__(name: str) -> Any:
    # the HTTP server (http.server, webbrowser) is imported on first use, so
    # `import hivox` (which re-exports `show`) stays light
    if name in ("serve", "ViewerServer"):
        from . import server
        return getattr(server, name)
    raise AttributeError(f"module 'hivox.viewer' has no attribute {name!r}")


__all__ = ["page_html", "write_page", "serve", "show", "repr_html", "choose_level",
           "texture_bytes", "page_meta", "default_camera", "grid_uniforms", "pixel_rays",
           "NotebookView", "ViewerServer", "DEFAULT_MAX_BYTES", "DEFAULT_MAX_TEXTURE_SIZE"]
