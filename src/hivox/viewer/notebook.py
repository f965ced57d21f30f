"""The viewer inline in notebooks: JupyterLab, classic Notebook and VS Code
all render an ``<iframe srcdoc>`` from ``_repr_html_``, with scripts, in its
own document (so several viewers on one page never share a script or a
WebGL context).  No widget library is needed: the viewer talks to nothing.

Size caps: a notebook saves every output in the .ipynb, so the embedded
page is capped twice, through the pyramid: its textures by ``max_bytes``
and its compressed data by ``max_embed_bytes`` (see
:mod:`hivox.viewer.page`).  ``BitGrid._repr_html_`` (every grid left at
the end of a cell) uses the tighter ``REPR_MAX_EMBED_BYTES``.
"""

from __future__ import annotations

import html
import numbers
import warnings
from typing import TYPE_CHECKING, Any

from .page import page_html, write_page
from .._typing import PathLike

if TYPE_CHECKING:
    from ..grid import BitGrid
    from ..hierarchy import Hierarchy

NOTEBOOK_MAX_BYTES = 32 * 2 ** 20        # a 512^3 grid's textures (22 MiB) fit
NOTEBOOK_MAX_EMBED_BYTES = 8 * 2 ** 20
REPR_MAX_EMBED_BYTES = 2 * 2 ** 20
DEFAULT_HEIGHT = 480


def _css_size(value: float | str, name: str) -> str:
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        if value <= 0:
            raise ValueError(f"`{name}` must be positive, got {value!r}")
        return f"{float(value):g}px"
    if isinstance(value, str) and value.strip() and all(c.isalnum() or c in ".%" for c in value):
        return value
    raise ValueError(f"`{name}` must be a number of pixels or a CSS length such as '100%', got {value!r}")


def iframe(page: str, *, width: float | str = "100%", height: float | str = DEFAULT_HEIGHT) -> str:
    """An ``<iframe srcdoc>`` holding ``page`` (its own document, scripts
    allowed, downloads allowed for the screenshot button, nothing else)."""
    w, h = _css_size(width, "width"), _css_size(height, "height")
    return (f'<iframe class="hivox-viewer" title="hivox viewer" srcdoc="{html.escape(page, quote=True)}" '
            f'style="width:{w};height:{h};border:0;border-radius:6px;display:block" '
            f'sandbox="allow-scripts allow-downloads" allow="fullscreen"></iframe>')


class NotebookView:
    """What :func:`show` returns: displays as the viewer in a notebook
    (``_repr_html_``); ``html`` is the page, ``save(path)`` writes it."""

    html: str
    width: float | str
    height: float | str

    def __init__(self, page: str, width: float | str = "100%",
                 height: float | str = DEFAULT_HEIGHT) -> None:
        self.html = page
        self.width = width
        self.height = height

    def _repr_html_(self) -> str:
        return iframe(self.html, width=self.width, height=self.height)

    def save(self, path: PathLike) -> str:
        """Write the page to ``path`` (.html), atomically."""
        from ..io.atomic import atomic_open
        import os
        path = os.fspath(path)
        if os.path.splitext(path)[1].lower() not in (".html", ".htm"):
            raise ValueError(f"`path` must end in .html or .htm, got {path!r}")
        with atomic_open(path, "wb") as fh:
            fh.write(self.html.encode("utf-8"))
        return path

    def __repr__(self) -> str:
        return f"<hivox viewer page, {len(self.html) / 2 ** 20:.1f} MiB>"


def show(obj: BitGrid | Hierarchy | PathLike, *, width: float | str = "100%",
         height: float | str = DEFAULT_HEIGHT, max_bytes: int = NOTEBOOK_MAX_BYTES,
         max_embed_bytes: int | None = NOTEBOOK_MAX_EMBED_BYTES,
         **page_options: Any) -> NotebookView:
    """The viewer of ``obj`` (BitGrid, Hierarchy or grid file path) for a
    notebook cell: returns a :class:`NotebookView` (leave it last in the
    cell, or pass it to ``IPython.display.display``).

    ``width``/``height`` size the frame (pixels or a CSS length);
    ``max_bytes`` and ``max_embed_bytes`` cap what the notebook embeds
    (a coarser octree level is shown, and named, when the grid exceeds
    them); other options as for :func:`hivox.viewer.page_html`.
    """
    _css_size(width, "width")
    _css_size(height, "height")
    page = page_html(obj, max_bytes=max_bytes, max_embed_bytes=max_embed_bytes, **page_options)
    return NotebookView(page, width, height)


def repr_html(grid: BitGrid) -> str | None:
    """What ``BitGrid._repr_html_`` returns: a one-line summary and the
    viewer, capped at ``REPR_MAX_EMBED_BYTES`` of data.  Never raises (a
    notebook would show a traceback instead of the grid): on failure it
    warns and returns None, and the notebook falls back to ``repr``."""
    try:
        page = page_html(grid, max_bytes=NOTEBOOK_MAX_BYTES, max_embed_bytes=REPR_MAX_EMBED_BYTES,
                         title=f"BitGrid {'×'.join(map(str, grid.shape))}")
    except Exception as exc:  # noqa: BLE001 - a repr must not raise
        warnings.warn(f"hivox viewer: could not embed the grid ({type(exc).__name__}: {exc})",
                      RuntimeWarning, stacklevel=2)
        return None
    summary = html.escape(repr(grid))
    return (f'<div class="hivox-repr"><div style="font:12px monospace;margin:0 0 4px">{summary}</div>'
            f'{iframe(page, height=400)}</div>')


__all__ = ["show", "repr_html", "iframe", "NotebookView", "write_page"]
