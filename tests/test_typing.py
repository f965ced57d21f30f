"""The public API is annotated, the annotations agree with the code, and mypy
passes (``python -m mypy src/hivox``, configured in pyproject.toml's
``[tool.mypy]``; ``.ci/run`` runs it too).

The public API: every name of ``hivox.__all__``, every entry of
``docs/api.rst`` (its modules member by member: their ``__all__``, else the
functions and classes they define), and the modules of :data:`MODULES`; for
a class, its ``__init__``, ``__call__`` and public methods and properties.
Every parameter but ``self`` / ``cls`` and every return must be annotated.

:data:`PENDING` lists the modules not yet annotated (being changed
elsewhere): their names are skipped, and a pending module that has become
fully annotated fails the test until it is taken off the list, so the list
only shrinks.
"""

import importlib
import importlib.util
import inspect
import os
import subprocess
import sys
import typing

import pytest

import hivox
from hivox import _typing as T
from test_docs import API, ROOT, _entries, _resolve

#: public modules users call that docs/api.rst does not list member by member
MODULES = ("hivox.io.binvox", "hivox.io.npz", "hivox.io.ply", "hivox.io.vox", "hivox.io.dense",
           "hivox.io.meshes", "hivox.io.mesh", "hivox.apps.fill", "hivox.apps.ops",
           "hivox.apps.collide", "hivox.apps.distance", "hivox.apps.repair", "hivox.hierarchy",
           "hivox.grid", "hivox.warmup")

#: modules whose annotations are still to come: shrink this list, never grow it
PENDING = {
}

#: internal modules whose annotations are still to come (mypy's per-module
#: overrides in pyproject.toml may name these and the PENDING ones only)
PENDING_INTERNAL = {"hivox.backends.cpu.trace", "hivox.backends.cuda.trace", "hivox._kernels"}


def _members(module):
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n, v in vars(module).items() if not n.startswith("_")
                 and (inspect.isfunction(v) or inspect.isclass(v))
                 and getattr(v, "__module__", None) == module.__name__]
    for n in names:
        v = getattr(module, n)
        if inspect.isfunction(v) or inspect.isclass(v):
            yield f"{module.__name__}.{n}", v


def _public_objects():
    """name -> function or class, each object once (by its first name)."""
    with open(API, encoding="utf-8") as fh:
        entries = _entries(fh.read())
    found = {}
    roots = [("hivox." + e, _resolve(e)) for e in sorted(entries | set(hivox.__all__))]
    roots += [(m, importlib.import_module(m)) for m in MODULES]
    for name, obj in roots:
        items = _members(obj) if inspect.ismodule(obj) else [(name, obj)]
        for n, v in items:
            if inspect.isfunction(v) or inspect.isclass(v):
                found.setdefault(id(v), (n, v))
    return sorted(found.values(), key=lambda t: t[0])


def _callables(name, obj):
    """(name, function, is_method) of a function, or of a class's methods."""
    if not inspect.isclass(obj):
        yield name, obj, False
        return
    for n, a in vars(obj).items():
        if n.startswith("_") and n not in ("__init__", "__call__"):
            continue
        if isinstance(a, property):
            yield f"{name}.{n}", a.fget, True
        elif isinstance(a, classmethod):
            yield f"{name}.{n}", a.__func__, True
        elif isinstance(a, staticmethod):
            yield f"{name}.{n}", a.__func__, False
        elif inspect.isfunction(a):
            yield f"{name}.{n}", a, True


def _unannotated(func, is_method):
    """The parameters (and "return") of ``func`` without an annotation."""
    sig = inspect.signature(func)
    params = list(sig.parameters.values())[1 if is_method else 0:]
    out = [p.name for p in params if p.annotation is inspect.Parameter.empty]
    if sig.return_annotation is inspect.Signature.empty:
        out.append("return")
    return out


def _report():
    """module -> ["name: missing, ..."] for every public callable lacking annotations."""
    out = {}
    for name, obj in _public_objects():
        module = getattr(obj, "__module__", "")
        for n, f, is_method in _callables(name, obj):
            missing = _unannotated(f, is_method)
            if missing:
                out.setdefault(module, []).append(f"{n}: {', '.join(missing)}")
    return out


REPORT = _report()


def test_the_public_api_is_annotated():
    bad = {m: items for m, items in REPORT.items()
           if not any(m == p or m.startswith(p + ".") for p in PENDING)}
    assert not bad, f"annotate these (parameters and return): {bad}"


@pytest.mark.parametrize("module", sorted(PENDING))
def test_pending_modules_are_still_pending(module):
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} does not exist yet")
    assert module in REPORT, (f"{module} is annotated now: take it off PENDING in "
                              f"tests/test_typing.py (and off pyproject.toml's mypy overrides)")


def test_the_checker_sees_a_missing_annotation():
    # the test above is only as good as this: an unannotated parameter, a
    # missing return, and a class's methods (self left out) must show
    def f(a: int, b) -> int: ...

    def g(a: int): ...

    class C:
        def __init__(self, x: int) -> None: ...

        def m(self, y): ...

        @property
        def p(self): ...

    assert _unannotated(f, False) == ["b"]
    assert _unannotated(g, False) == ["return"]
    found = {n: _unannotated(fn, m) for n, fn, m in _callables("C", C)}
    assert found == {"C.__init__": [], "C.m": ["y", "return"], "C.p": ["return"]}


def test_the_public_surface_is_found():
    names = {n for n, _ in _public_objects()}
    for name in ("hivox.BitGrid", "hivox.voxelize", "hivox.io.formats.load", "hivox.gl.GLGrid",
                 "hivox.scale.batch.voxelize_many", "hivox.io.binvox.read_binvox",
                 "hivox.viewer.page_html", "hivox.TiledGrid"):
        assert name in names, name


# ------------------------------------------------ the Literals and their tuples

def _values(obj):
    return set(obj.keys()) if isinstance(obj, dict) else set(obj)


def _agreements():
    """(Literal alias name, "module:NAME") of every runtime set of strings a
    Literal of hivox._typing spells out."""
    return [
        ("Method", "hivox._inputs:METHODS"), ("Method", "hivox.cli:METHOD_NAMES"),
        ("Method", "hivox.viewer.cli:METHOD_NAMES"),
        ("Lattice", "hivox._inputs:LATTICES"),
        ("Fill", "hivox.apps.fill:FILLS"), ("Fill", "hivox.cli:FILL_NAMES"),
        ("Rule", "hivox.apps.ops:RULES"),
        ("Surface", "hivox.apps.repair:SURFACES"), ("Offset", "hivox.apps.repair:OFFSETS"),
        ("Axis", "hivox.rendering.camera:AXES"), ("Axis", "hivox.cli:AXIS_NAMES"),
        ("Pyramid", "hivox.viewer.page:PYRAMIDS"), ("Pyramid", "hivox.rendering.preview:PYRAMIDS"),
        ("RenderMethod", "hivox.rendering.preview:RENDER_METHODS"),
        ("Traversal", "hivox.trace:TRAVERSALS"),
        ("Sampling", "hivox.backends.gl._pipeline:SAMPLINGS"),
        ("ConservativeRaster", "hivox.backends.gl._pipeline:CONSERVATIVE_RASTERS"),
        ("GLWriter", "hivox.backends.gl._pipeline:WRITERS"),
        ("Primitive", "hivox.gl:PRIMITIVES"),
        ("MeshMode", "hivox.viewer.page:MESH_MODES"),
        ("Projection", "hivox.viewer.camera:PROJECTIONS"),
    ]


@pytest.mark.parametrize("alias, where", _agreements())
def test_literals_agree_with_the_runtime_sets(alias, where):
    module, name = where.split(":")
    runtime = _values(getattr(importlib.import_module(module), name))
    assert set(typing.get_args(getattr(T, alias))) == runtime, (
        f"hivox._typing.{alias} and {where} must hold the same values")


def test_every_literal_has_its_runtime_set():
    literals = {n for n, v in vars(T).items() if typing.get_origin(v) is typing.Literal}
    assert literals == {a for a, _ in _agreements()}


# ------------------------------------------------------------------------- mypy

def test_the_package_says_it_is_typed():
    # PEP 561: without the marker, mypy ignores an installed hivox's annotations
    assert os.path.isfile(os.path.join(os.path.dirname(hivox.__file__), "py.typed"))
    with open(os.path.join(ROOT, "pyproject.toml"), encoding="utf-8") as fh:
        assert '"py.typed"' in fh.read()      # package-data: wheels carry it



def _mypy_override_modules():
    try:
        import tomllib
    except ImportError:          # Python 3.10
        tomllib = pytest.importorskip("tomli")
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        config = tomllib.load(fh)["tool"]["mypy"]
    return {m for o in config.get("overrides", []) if "disable_error_code" in o or "ignore_errors" in o
            for m in ([o["module"]] if isinstance(o["module"], str) else o["module"])}


def test_mypy_overrides_only_name_pending_modules():
    allowed = set(PENDING) | PENDING_INTERNAL
    bad = {m for m in _mypy_override_modules()
           if not any(m == a or m.startswith(a + ".") for a in allowed)}
    assert not bad, f"pyproject.toml's mypy overrides relax checks for {bad}, which are not pending"


def test_mypy_passes():
    if importlib.util.find_spec("mypy") is None:
        pytest.skip("mypy is not installed (pip install '.[test]')")
    proc = subprocess.run([sys.executable, "-m", "mypy", "src/hivox"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
