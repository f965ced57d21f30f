"""The self-contained viewer page: the grid's words (deflated, base64), the
camera, the shaders and the script, inlined into one HTML file.

The budget rule (one place; viewer.js reads its outcome, never re-decides)
---------------------------------------------------------------------------
The page uploads two R32UI 3D textures: the words of the grid it shows
(``nw x ny x nx`` texels) and the atlas of that grid's xy-mip levels 1..top
(:func:`atlas_layout`, about 0.4x the words).  :func:`choose_level` picks
the FINEST octree level ``b`` of the source grid (``grid.hierarchy().octree[b]``,
the OR of ``2^b`` cubes: level 0 is the grid itself) whose two textures

- take at most ``max_bytes`` bytes (:func:`texture_bytes`), and
- have no side longer than ``max_texture_size`` texels (WebGL's
  ``MAX_3D_TEXTURE_SIZE``: 2048 on most GPUs, 256 guaranteed),

from the shape alone, before anything is built.  ``max_embed_bytes``, when
given, then also caps the page's embedded data: while the compressed words
of level ``b`` exceed it, ``b`` grows by one.  Whenever ``b > 0`` the page
names the level on screen and says which limit chose it.  The embedded data
never exceeds the texture bytes by more than base64's 4/3 either, so
``max_bytes`` alone already bounds a page's size.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import zlib
from importlib import resources
from typing import TYPE_CHECKING, Any

import numpy as np

from .camera import AXES, check_camera, default_camera, occupied_box
from .._typing import Axis, MeshMode, PathLike, Pyramid, Shape, ShapeLike

if TYPE_CHECKING:
    from ..grid import BitGrid
    from ..hierarchy import Hierarchy

DEFAULT_MAX_BYTES = 64 * 2 ** 20           # 512^3 (22 MiB) fits, 768^3 (74 MiB) does not
DEFAULT_MAX_TEXTURE_SIZE = 2048
PYRAMIDS = ("octree", "xy")
SHADERS = ("traverse.glsl", "voxels.frag.glsl", "fullscreen.vert.glsl", "mesh.vert.glsl",
           "mesh.frag.glsl")
MESH_MODES = ("off", "both", "only")
FORMAT = "hivox-viewer/1"


# ------------------------------------------------------------ the budget

def _ceil_div(a, b):
    return -(-a // b)


def level_shapes(nx: int, ny: int) -> list[tuple[int, int]]:
    """xy-mip column shapes ``(X_L, Y_L)``, L = 0..top (as in
    :mod:`hivox.hierarchy`)."""
    out = [(int(nx), int(ny))]
    while out[-1][0] > 1 or out[-1][1] > 1:
        x, y = out[-1]
        out.append((_ceil_div(x, 2), _ceil_div(y, 2)))
    return out


def atlas_layout(nx: int, ny: int) -> tuple[list[tuple[int, int, int, int]], int, int]:
    """``(table, depth, height)`` of the texture holding xy-mip levels
    1..top: ``table[L] = (depth offset, row offset, X_L, Y_L)`` (row 0 is
    level 0 itself, in its own texture).  Level 1 sits at the origin, levels
    2..top side by side along the depth axis from row ``Y_1``.  viewer.js's
    ``atlasLayout`` is the same function."""
    shapes = level_shapes(nx, ny)
    table = [(0, 0, int(nx), int(ny))]
    if len(shapes) == 1:
        return table, 1, 1
    x1, y1 = shapes[1]
    table.append((0, 0, x1, y1))
    off = 0
    for x, y in shapes[2:]:
        table.append((off, y1, x, y))
        off += x
    depth = max(x1, off)
    height = y1 + (shapes[2][1] if len(shapes) > 2 else 0)
    return table, depth, height


def octree_shape(shape: ShapeLike, level: int) -> Shape:
    """Shape of octree level ``level`` of a grid of ``shape``."""
    return tuple(_ceil_div(int(n), 2 ** level) for n in shape)


def octree_levels(shape: ShapeLike) -> int:
    """Number of octree levels (``len(grid.hierarchy().octree)``)."""
    return (int(max(shape)) - 1).bit_length() + 1      # ceil(log2(max)) + 1, exactly


def texture_bytes(shape: Shape) -> int:
    """Bytes of the two textures a page of a grid of ``shape`` uploads."""
    nx, ny, nz = shape
    nw = _ceil_div(nz, 32)
    _, depth, height = atlas_layout(nx, ny)
    return 4 * nw * (nx * ny + depth * height)


def texture_side(shape: Shape) -> int:
    """Longest side, in texels, of the two textures."""
    nx, ny, nz = shape
    _, depth, height = atlas_layout(nx, ny)
    return max(_ceil_div(nz, 32), ny, nx, depth, height)


def _check_budget(max_bytes, max_texture_size, max_embed_bytes=None):
    for name, v in (("max_bytes", max_bytes), ("max_texture_size", max_texture_size)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"`{name}` must be a positive integer, got {v!r}")
    if max_texture_size < 256:
        raise ValueError(f"`max_texture_size` must be at least 256 (WebGL2's guaranteed "
                         f"MAX_3D_TEXTURE_SIZE), got {max_texture_size!r}")
    if max_embed_bytes is not None and (isinstance(max_embed_bytes, bool) or not isinstance(
            max_embed_bytes, (int, np.integer)) or max_embed_bytes < 1):
        raise ValueError(f"`max_embed_bytes` must be a positive integer or None, got {max_embed_bytes!r}")


def choose_level(shape: ShapeLike, max_bytes: int = DEFAULT_MAX_BYTES,
                 max_texture_size: int = DEFAULT_MAX_TEXTURE_SIZE) -> int:
    """The finest octree level of a grid of ``shape`` whose page textures
    fit ``max_bytes`` and ``max_texture_size`` (the module docstring's
    rule).  Arithmetic on the shape only."""
    _check_budget(max_bytes, max_texture_size)
    shape = tuple(int(n) for n in shape)
    for b in range(octree_levels(shape)):
        s = octree_shape(shape, b)
        if texture_bytes(s) <= max_bytes and texture_side(s) <= max_texture_size:
            return b
    raise ValueError(f"`max_bytes` must be at least {texture_bytes((1, 1, 1))} (the textures of "
                     f"a single cell), got {max_bytes!r}")


def _human(n):
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0


def _why(shape, b, max_bytes, max_texture_size, embed_note):
    """The on-screen sentence naming the level shown and the limit that chose it."""
    nx, ny, nz = shape
    s = octree_shape(shape, b)
    head = (f"Showing octree level {b} ({s[0]}×{s[1]}×{s[2]} cells of {2 ** b}³ voxels) "
            f"of the {nx}×{ny}×{nz} grid: ")
    if embed_note:
        return head + embed_note
    prev = octree_shape(shape, b - 1)
    if texture_side(prev) > max_texture_size:
        return head + (f"level {b - 1} needs {texture_side(prev)} texels a side, over this "
                       f"page's max_texture_size of {max_texture_size}.")
    return head + (f"level {b - 1} needs {_human(texture_bytes(prev))} of textures, over this "
                   f"page's budget of {_human(max_bytes)} (max_bytes).")


# ------------------------------------------------------------ the inputs

def _as_source(obj, name="obj"):
    """``(grid, hierarchy or None, path or None)`` for a BitGrid, a
    Hierarchy or a grid file path."""
    from ..grid import BitGrid
    from ..hierarchy import Hierarchy
    if isinstance(obj, (str, os.PathLike)):
        from ..io.formats import load
        path = os.fspath(obj)
        return load(path), None, path
    if isinstance(obj, Hierarchy):
        return obj.grid, obj, None
    if isinstance(obj, BitGrid):
        return obj, None, None
    raise TypeError(f"`{name}` must be a hivox.BitGrid, a hivox.Hierarchy or a grid file path, "
                    f"got {type(obj).__name__}")


def _as_mesh(mesh):
    """(V, 3) float64 vertices and (F, 3) int64 faces of ``mesh``: a
    ``(vertices, faces)`` pair or an object with ``vertices``/``faces``."""
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        v, f = mesh.vertices, mesh.faces
    else:
        try:
            v, f = mesh
        except (TypeError, ValueError):
            raise TypeError("`mesh` must be a (vertices, faces) pair or an object with "
                            f"`vertices` and `faces`, got {type(mesh).__name__}") from None
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f)
    if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
        raise ValueError(f"`mesh` vertices must be a finite (V, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"`mesh` faces must be an integer (F, 3) array, got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"`mesh` faces index vertices 0..{len(v) - 1}, got {f.min()}..{f.max()}")
    return v, f.astype(np.int64)


def _encode(raw, compress):
    data = zlib.compress(raw, 6) if compress else raw
    return {"encoding": "deflate+base64" if compress else "base64", "bytes": len(raw)}, \
        base64.b64encode(data).decode("ascii")


def _level_grid(grid, hierarchy, b):
    if b == 0:
        return grid.to("cpu")
    h = hierarchy if hierarchy is not None else grid.hierarchy()
    return h.octree[b].to("cpu")


# ------------------------------------------------------------ the page

def _asset(name):
    return resources.files("hivox.viewer").joinpath("assets", name).read_text(encoding="utf-8")


def _json_script(obj):
    # inside <script type="application/json">: no "<" may close the element
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def build(obj: BitGrid | Hierarchy | PathLike, *, level: int | None = None,
          pyramid: Pyramid = "octree", title: str | None = None, max_bytes: int = DEFAULT_MAX_BYTES,
          max_texture_size: int = DEFAULT_MAX_TEXTURE_SIZE, max_embed_bytes: int | None = None,
          mesh: Any = None, mesh_mode: MeshMode = "both", camera: dict[str, Any] | None = None,
          up: Axis = "z", shadows: bool = True, compress: bool = True
          ) -> tuple[dict[str, Any], str, tuple[str, str] | None]:
    """The page's parts, before templating: ``(meta, words_b64, mesh_b64)``
    (see :func:`page_html` for the parameters).  Every argument is checked
    before any work."""
    grid, hierarchy, path = _as_source(obj)
    if pyramid not in PYRAMIDS:
        raise ValueError(f"`pyramid` must be one of {', '.join(map(repr, PYRAMIDS))}, got {pyramid!r}")
    if level is not None and (isinstance(level, bool) or not isinstance(level, (int, np.integer))):
        raise TypeError(f"`level` must be an integer or None, got {level!r}")
    if title is not None and not isinstance(title, str):
        raise TypeError(f"`title` must be a string, got {type(title).__name__}")
    if up not in AXES:
        raise ValueError(f"`up` must be 'x', 'y' or 'z', got {up!r}")
    if mesh_mode not in MESH_MODES:
        raise ValueError(f"`mesh_mode` must be one of {', '.join(map(repr, MESH_MODES))}, got {mesh_mode!r}")
    _check_budget(max_bytes, max_texture_size, max_embed_bytes)
    if camera is not None:
        camera = check_camera(camera)
    mesh_vf = _as_mesh(mesh) if mesh is not None else None
    shape = grid.shape
    b = choose_level(shape, max_bytes, max_texture_size)
    top = len(level_shapes(*octree_shape(shape, b)[:2])) - 1
    # the octree levels a page can show run from b to b + its xy pyramid's top
    if level is not None:
        if pyramid == "octree":
            hi = min(b + top, octree_levels(shape) - 1)
            if not b <= level <= hi:
                if level < b and 0 <= level:
                    raise ValueError(
                        f"`level` must be in {b}..{hi}: octree level {level} of this "
                        f"{shape[0]}x{shape[1]}x{shape[2]} grid needs "
                        f"{_human(texture_bytes(octree_shape(shape, level)))} of textures "
                        f"(max_bytes={max_bytes}, max_texture_size={max_texture_size}), got {level!r}")
                raise ValueError(f"`level` must be in {b}..{hi} for this grid's octree, got {level!r}")
        elif not 0 <= level <= top:
            raise ValueError(f"`level` must be in 0..{top} for the xy-mip pyramid of the grid "
                             f"the page holds, got {level!r}")
    embed_note = None
    while True:
        shown = _level_grid(grid, hierarchy, b)
        words = np.ascontiguousarray(shown.words, dtype="<u4")
        words_meta, words_b64 = _encode(words.tobytes(), compress)
        if max_embed_bytes is None or len(words_b64) <= max_embed_bytes or max(shown.shape) == 1:
            break
        embed_note = (f"level {b} embeds {_human(len(words_b64))} of data, over this page's "
                      f"max_embed_bytes of {_human(max_embed_bytes)}.")
        b += 1
    if level is not None and pyramid == "octree" and level < b:
        raise ValueError(f"`level` must be at least {b}: {embed_note}")
    j = 0 if level is None else (level - b if pyramid == "octree" else level)
    j = min(j, len(level_shapes(*shown.shape[:2])) - 1)
    if title is None:
        title = os.path.basename(path) if path else "hivox grid"
    mesh_meta, mesh_b64 = None, None
    notice = _why(shape, b, max_bytes, max_texture_size, embed_note) if b > 0 else ""
    if mesh_vf is not None:
        v, f = mesh_vf
        vg = ((v - shown.origin) / shown.pitch).astype("<f4")
        vm, vb = _encode(vg.tobytes(), compress)
        fm, fb = _encode(np.ascontiguousarray(f, dtype="<u4").tobytes(), compress)
        room = None if max_embed_bytes is None else max_embed_bytes - len(words_b64)
        if room is not None and len(vb) + len(fb) > room:
            notice = (notice + " " if notice else "") + (
                f"The {len(f):,} triangles are not embedded: {_human(len(vb) + len(fb))}, over "
                f"the page's max_embed_bytes.")
        else:
            mesh_meta = {"triangles": int(len(f)), "vertices": vm, "faces": fm}
            mesh_b64 = (vb, fb)
    fit = None
    if camera is None:
        camera = default_camera(shown.shape, shown.origin, shown.pitch, words, up=up)
        box = occupied_box(words, shown.shape)
        box = np.array([[0, 0, 0], list(shown.shape)]) if box is None else box
        fit = [(shown.origin + box[0] * shown.pitch).tolist(), (shown.origin + box[1] * shown.pitch).tolist()]
    meta = {
        "format": FORMAT,
        "title": title,
        "source": {"shape": list(shape), "origin": grid.origin.tolist(), "pitch": grid.pitch.tolist(),
                   "count": int(grid.count())},
        "level": int(b),
        "notice": notice,
        "grid": {"shape": list(shown.shape), "origin": shown.origin.tolist(),
                 "pitch": shown.pitch.tolist(), "count": int(shown.count()) if b else int(grid.count())},
        "words": words_meta,
        "texture_bytes": texture_bytes(shown.shape),
        "max_bytes": int(max_bytes),
        "max_texture_size": int(max_texture_size),
        "camera": camera,
        "fit": fit,                # the page reframes `camera` on this world box for its aspect
        "initial": {"pyramid": pyramid, "level": int(j), "shadows": bool(shadows),
                    "mesh": mesh_mode if mesh_meta else "off"},
        "mesh": mesh_meta,
    }
    return meta, words_b64, mesh_b64


def _fill(template, parts):
    """Replace every ``{{NAME}}`` of ``template`` in ONE pass (inserted
    text is never scanned again)."""
    return re.sub(r"\{\{([A-Z]+)\}\}", lambda m: parts[m.group(1)], template)


def page_html(obj: BitGrid | Hierarchy | PathLike, *, level: int | None = None,
              pyramid: Pyramid = "octree", title: str | None = None,
              max_bytes: int = DEFAULT_MAX_BYTES, max_texture_size: int = DEFAULT_MAX_TEXTURE_SIZE,
              max_embed_bytes: int | None = None, mesh: Any = None, mesh_mode: MeshMode = "both",
              camera: dict[str, Any] | None = None, up: Axis = "z", shadows: bool = True,
              compress: bool = True) -> str:
    """The viewer as one self-contained HTML page (no network access: all
    script, shaders and data inline).

    Parameters
    ----------
    obj : BitGrid, Hierarchy or path
        The grid (a file path is read with :func:`hivox.load`).
    level : int, optional
        The hierarchy level shown first: an octree level of the grid
        (``pyramid="octree"``) or an xy-mip level of the grid the page holds
        (``pyramid="xy"``).  Default the finest the page holds.
    pyramid : {"octree", "xy"}
        The pyramid the level slider starts on.
    title : str, optional
        Shown in the corner and as the page title.
    max_bytes : int
        Texture budget: the page holds the finest octree level of the grid
        whose textures take at most this many bytes (see the module
        docstring); the level is named on screen when it is not 0.
    max_texture_size : int
        Longest 3D texture side allowed (WebGL's MAX_3D_TEXTURE_SIZE).
    max_embed_bytes : int, optional
        Also cap the page's embedded (compressed, base64) data.
    mesh : (vertices, faces) or mesh object, optional
        World-space triangles shown on the "mesh" toggle beside the voxels.
    mesh_mode : {"both", "only", "off"}
        What the mesh toggle starts on.
    camera : dict, optional
        See :mod:`hivox.viewer.camera`; default a three-quarter view of the
        set voxels.
    up : {"z", "y", "x"}
        World axis drawn upward by the default camera.
    shadows : bool
        Whether the key light's hard shadow starts on.
    compress : bool
        Deflate the words (decoded by the browser's DecompressionStream).

    Returns
    -------
    str
    """
    meta, words_b64, mesh_b64 = build(
        obj, level=level, pyramid=pyramid, title=title, max_bytes=max_bytes,
        max_texture_size=max_texture_size, max_embed_bytes=max_embed_bytes, mesh=mesh,
        mesh_mode=mesh_mode, camera=camera, up=up, shadows=shadows, compress=compress)
    return _assemble(meta, words_b64, mesh_b64)


def _assemble(meta, words_b64, mesh_b64):
    from .._version import __version__
    js = _asset("viewer.js")
    shaders = {name: _asset(name) for name in SHADERS}
    for name, text in [("viewer.js", js)] + list(shaders.items()):
        if "</script" in text.lower():
            raise RuntimeError(f"asset {name} holds '</script', which would end its inline element")
    mesh_html = ""
    if mesh_b64 is not None:
        mesh_html = (f'<script type="text/plain" id="hivox-mesh-vertices">{mesh_b64[0]}</script>\n'
                     f'<script type="text/plain" id="hivox-mesh-faces">{mesh_b64[1]}</script>')
    return _fill(_asset("viewer.html"), {
        "VERSION": html.escape(__version__),
        "TITLE": html.escape(meta["title"]),
        "CSS": _asset("viewer.css"),
        "META": _json_script(meta),
        "SHADERS": _json_script(shaders),
        "WORDS": words_b64,
        "MESH": mesh_html,
        "JS": js,
    })


def page_meta(page: str) -> dict[str, Any]:
    """The ``meta`` JSON a page carries (for tests and tools)."""
    m = re.search(r'<script type="application/json" id="hivox-meta">(.*?)</script>', page, re.S)
    if m is None:
        raise ValueError("`page` is not a hivox viewer page (no hivox-meta element)")
    return json.loads(m.group(1))


def write_page(obj: BitGrid | Hierarchy | PathLike, path: PathLike, **options: Any) -> str:
    """Write :func:`page_html` of ``obj`` to ``path`` atomically (a
    temporary file renamed into place).  ``path`` must end in ``.html`` or
    ``.htm``, which no grid format uses, so a page never lands on an input
    grid file.  Returns the path."""
    from ..io.atomic import atomic_open
    path = os.fspath(path)
    if os.path.splitext(path)[1].lower() not in (".html", ".htm"):
        raise ValueError(f"`path` must end in .html or .htm, got {path!r}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"`path`'s folder does not exist: {folder}")
    text = page_html(obj, **options)
    with atomic_open(path, "wb") as fh:
        fh.write(text.encode("utf-8"))
    return path
