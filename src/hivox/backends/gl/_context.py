"""The OpenGL context of the GL backend, its limits, and the shader programs.

By default every thread that voxelizes gets its own headless context:
OpenGL 4.5 core through EGL (``moderngl.create_standalone_context(
backend="egl", require=450)``), no window and no display server, made
current at every hivox call (so other moderngl contexts of the thread must
be made current again after one: ``with ctx:``).  Which EGL
device is used follows glcontext's ``GLCONTEXT_DEVICE_INDEX`` variable.  A
renderer that already has a context (so that the voxel textures live beside
its own resources) hands it over with :func:`use_context`.

Programs are built from the ``.glsl`` files next to this module: ``#include
"name"`` pulls in a shared file (once per program), and variants are
``#define`` lines inserted after ``#version``.
"""

from __future__ import annotations

import ctypes
import pathlib
import re
import threading
from typing import Any

REQUIRED_VERSION = 450
INSTALL_HINT = "pip install 'hivox[gl]' (moderngl and glcontext), with an EGL driver (Mesa or NVIDIA)"

# GL enums moderngl does not name
GL_CLIP_DISTANCE0 = 0x3000
GL_CONSERVATIVE_RASTERIZATION_NV = 0x9346
GL_COLOR_LOGIC_OP = 0x0BF2
GL_OR = 0x1507
GL_COPY = 0x1503

_HERE = pathlib.Path(__file__).resolve().parent
_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.M)


class GLUnavailableError(RuntimeError):
    """No OpenGL 4.5 context could be created (no moderngl, no EGL driver, or
    a driver below 4.5)."""


def _moderngl():
    try:
        import moderngl
    except ImportError as exc:
        raise ImportError(f"device='gl' needs moderngl: {INSTALL_HINT}") from exc
    return moderngl


# ------------------------------------------------------------ shader sources

def _read(name):
    path = _HERE / name
    try:
        return path.read_text()
    except OSError as exc:
        raise RuntimeError(f"hivox GL shader {name!r} is missing from {_HERE} (broken install?)") from exc


def shader_source(name, defines=()):
    """GLSL text of ``name`` with includes expanded and ``#define`` lines
    added after its ``#version`` line."""
    seen = set()

    def expand(text):
        def sub(m):
            inc = m.group(1)
            if inc in seen:
                return ""
            seen.add(inc)
            return expand(_read(inc))
        return _INCLUDE.sub(sub, text)

    text = expand(_read(name))
    head, sep, rest = text.partition("\n")
    if not head.startswith("#version"):
        raise RuntimeError(f"hivox GL shader {name!r} must start with #version")
    extra = "".join(f"#define {d}\n" for d in defines)
    return head + sep + extra + rest


# ------------------------------------------------------------ the context

class Capabilities:
    """What the context can do (read once from the driver)."""

    def __init__(self, ctx):
        info = ctx.info
        self.renderer = str(info.get("GL_RENDERER", "?"))
        self.vendor = str(info.get("GL_VENDOR", "?"))
        self.version = str(info.get("GL_VERSION", "?"))
        self.version_code = int(ctx.version_code)
        self.max_3d_texture = int(info["GL_MAX_3D_TEXTURE_SIZE"])
        self.max_texture = int(info["GL_MAX_TEXTURE_SIZE"])
        vp = info["GL_MAX_VIEWPORT_DIMS"]
        fw = int(info.get("GL_MAX_FRAMEBUFFER_WIDTH", vp[0]))
        fh = int(info.get("GL_MAX_FRAMEBUFFER_HEIGHT", vp[1]))
        self.max_viewport = (min(int(vp[0]), fw), min(int(vp[1]), fh))
        self.max_color_attachments = int(info.get("GL_MAX_COLOR_ATTACHMENTS", 8))
        self.max_draw_buffers = int(info.get("GL_MAX_DRAW_BUFFERS", 8))
        self.max_ssbo_bytes = int(info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 1 << 27))
        ext = set(ctx.extensions)
        self.nv_conservative_raster = "GL_NV_conservative_raster" in ext and _enable_ok(
            ctx, GL_CONSERVATIVE_RASTERIZATION_NV)

    def as_dict(self):
        return dict(self.__dict__)


def _enable_ok(ctx, cap):
    """Whether glEnable(cap) is accepted (the driver lists an extension it
    then rejects, or the reverse)."""
    ctx.error  # noqa: B018 - reading clears any pending error
    ctx.enable_direct(cap)
    ok = ctx.error == "GL_NO_ERROR"
    ctx.disable_direct(cap)
    ctx.error  # noqa: B018
    return ok


class State:
    """A context with its capabilities, compiled programs and framebuffers."""

    def __init__(self, ctx, owned):
        self.ctx = ctx
        self.owned = owned
        self.caps = Capabilities(ctx)
        self._programs = {}
        self._framebuffers = {}
        self._functions = {}
        self._targets = {}

    def activate(self):
        """Make hivox's own context current on this thread (another moderngl
        context made since would otherwise receive its calls); a context
        given with use_context is the caller's to keep current."""
        if self.owned:
            self.ctx.mglo.__enter__()
        return self

    def program(self, vertex, geometry=None, fragment=None, defines=()):
        key = ("draw", vertex, geometry, fragment, tuple(defines))
        prog = self._programs.get(key)
        if prog is None:
            src = {"vertex_shader": shader_source(vertex, defines)}
            if geometry:
                src["geometry_shader"] = shader_source(geometry, defines)
            if fragment:
                src["fragment_shader"] = shader_source(fragment, defines)
            try:
                prog = self.ctx.program(**src)
            except Exception as exc:  # noqa: BLE001 - a driver's compile log
                raise RuntimeError(f"hivox GL: building {vertex}/{geometry}/{fragment} {defines} failed "
                                   f"on {self.caps.renderer}: {exc}") from exc
            self._programs[key] = prog
        return prog

    def compute(self, name, defines=()):
        key = ("compute", name, tuple(defines))
        prog = self._programs.get(key)
        if prog is None:
            try:
                prog = self.ctx.compute_shader(shader_source(name, defines))
            except Exception as exc:  # noqa: BLE001
                raise RuntimeError(f"hivox GL: building {name} failed on {self.caps.renderer}: {exc}") from exc
            self._programs[key] = prog
        return prog

    def framebuffer(self, size):
        """An attachment-less framebuffer of ``size`` pixels (the fragments
        write images, not colours)."""
        size = (int(size[0]), int(size[1]))
        fbo = self._framebuffers.get(size)
        if fbo is None:
            fbo = self._framebuffers[size] = self.ctx.empty_framebuffer(size)
        return fbo

    def logic_op_targets(self, key, make):
        """The logic-op writer's render targets for ``key`` (kept for reuse;
        one set at a time: they are large), made by ``make()`` when missing."""
        t = self._targets.get(key)
        if t is None:
            for old in self._targets.values():
                old.release()
            self._targets = {key: make()}
            t = self._targets[key]
        return t

    def release_cache(self):
        """Free the cached render targets and framebuffers (programs stay)."""
        for t in self._targets.values():
            t.release()
        self._targets = {}
        for f in self._framebuffers.values():
            f.release()
        self._framebuffers = {}

    def logic_op(self, on):
        """Enable the OR logic op on colour writes (off: back to COPY)."""
        fn = self.gl_function("glLogicOp", None, ctypes.c_uint)
        if fn is None:
            raise RuntimeError("writer='logic-op' needs glLogicOp, which this context does not expose")
        if on:
            self.ctx.enable_direct(GL_COLOR_LOGIC_OP)
            fn(GL_OR)
        else:
            fn(GL_COPY)
            self.ctx.disable_direct(GL_COLOR_LOGIC_OP)

    def gl_function(self, name, restype, *argtypes):
        """A raw GL entry point of this context (for the few calls moderngl
        does not wrap), or None when the loader cannot find it."""
        key = name
        fn = self._functions.get(key)
        if fn is None:
            loader = getattr(self.ctx.mglo, "_context", None)
            addr = 0
            for attr in ("load_opengl_function", "load"):
                if loader is not None and hasattr(loader, attr):
                    try:
                        addr = int(getattr(loader, attr)(name) or 0)
                    except Exception:  # noqa: BLE001 - try the next loader
                        addr = 0
                    if addr:
                        break
            if not addr:
                return None
            fn = ctypes.CFUNCTYPE(restype, *argtypes)(addr)
            self._functions[key] = fn
        return fn


_local = threading.local()
_user_state = None
_user_lock = threading.Lock()


def _create():
    moderngl = _moderngl()
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=REQUIRED_VERSION)
    except Exception as exc:  # noqa: BLE001 - the driver's own message
        raise GLUnavailableError(
            f"could not create a headless OpenGL {REQUIRED_VERSION // 100}.{REQUIRED_VERSION % 100 // 10} "
            f"context through EGL ({exc}); {INSTALL_HINT}") from exc
    try:   # objects a caller drops (a GLGrid not released) are freed when collected
        ctx.gc_mode = "auto"
    except (AttributeError, ValueError):   # moderngl < 5.9: released explicitly only
        pass
    return ctx


def state() -> State:
    """The :class:`State` of this thread's context (created on first use),
    made current."""
    if _user_state is not None:
        return _user_state
    st = getattr(_local, "state", None)
    if st is None:
        err = getattr(_local, "error", None)
        if err is not None:
            raise GLUnavailableError(err)
        try:
            st = State(_create(), owned=True)
        except GLUnavailableError as exc:
            _local.error = str(exc)
            raise
        _local.state = st
    return st.activate()


def get_context() -> Any:
    """The moderngl context hivox renders with (created on first use)."""
    return state().ctx


def use_context(ctx: Any) -> None:
    """Voxelize with ``ctx`` (a moderngl context of OpenGL >= 4.5, current on
    the calling threads) from now on, e.g. a renderer's own, so that the
    voxel textures can be sampled by its shaders; ``None`` goes back to
    hivox's own headless contexts."""
    global _user_state
    with _user_lock:
        if ctx is None:
            _user_state = None
            return
        if not hasattr(ctx, "version_code") or not hasattr(ctx, "program"):
            raise TypeError(f"`ctx` must be a moderngl.Context, got {type(ctx).__name__}")
        if int(ctx.version_code) < REQUIRED_VERSION:
            raise ValueError(f"`ctx` must be OpenGL >= 4.5 (compute shaders, image atomics, "
                             f"double precision), got version code {ctx.version_code}")
        _user_state = State(ctx, owned=False)


def available() -> bool:
    """Whether an OpenGL 4.5 context can be had (creates it if needed)."""
    return unavailable_reason() is None


def unavailable_reason() -> str | None:
    """None when the GL backend can run here, else why not (a sentence)."""
    try:
        state()
    except (GLUnavailableError, ImportError) as exc:
        return str(exc)
    return None


def info() -> dict[str, Any]:
    """The renderer, version and limits of the context (a dict)."""
    return state().caps.as_dict()


def release_resources() -> None:
    """Free what hivox keeps between calls on this thread's context (the
    logic-op writer's render targets, framebuffers); programs stay."""
    st = _user_state if _user_state is not None else getattr(_local, "state", None)
    if st is not None:
        st.release_cache()
