"""The benchmark scripts name hivox's modules and functions by their paths:
a module moved or renamed would break a script only when it runs, on the GPU
machine, where a device call is dear.  Every hivox import of every script in
``bench/``, at module level or inside a function, must resolve (except the
fallbacks for older trees, in ``except ImportError:`` handlers)."""

import ast
import importlib
import pathlib

import pytest

BENCH = pathlib.Path(__file__).resolve().parent.parent / "bench"
SCRIPTS = sorted(BENCH.glob("*.py"))


def _fallback(handler):
    """Whether an ``except`` clause catches ImportError (an old-tree fallback)."""
    t = handler.type
    caught = t.elts if isinstance(t, ast.Tuple) else [t]
    names = {n.id for n in caught if isinstance(n, ast.Name)}
    return bool({"ImportError", "ModuleNotFoundError"} & names)


def hivox_imports(source):
    """(line, module, name or None) of every hivox import outside an
    ImportError fallback."""
    out = []

    def visit(node, skip):
        if isinstance(node, ast.ExceptHandler) and _fallback(node):
            skip = True
        if not skip and isinstance(node, ast.Import):
            out.extend((node.lineno, a.name, None) for a in node.names
                       if a.name.split(".")[0] == "hivox")
        if not skip and isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                and node.module.split(".")[0] == "hivox":
            out.extend((node.lineno, node.module, a.name) for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child, skip)

    visit(ast.parse(source), False)
    return out


def resolves(module, name):
    m = importlib.import_module(module)
    if name is None or hasattr(m, name):
        return True
    try:
        importlib.import_module(f"{module}.{name}")
        return True
    except ImportError:
        return False


def test_the_scripts_are_found():
    assert len(SCRIPTS) >= 10 and any(p.name == "bench_cuda.py" for p in SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_every_hivox_import_of_a_benchmark_resolves(script):
    bad = []
    for line, module, name in hivox_imports(script.read_text()):
        try:
            ok = resolves(module, name)
        except ImportError:
            ok = False
        if not ok:
            bad.append(f"{script.name}:{line}: from {module} import {name}" if name
                       else f"{script.name}:{line}: import {module}")
    assert not bad, "stale imports:\n" + "\n".join(bad)


def test_the_check_finds_a_moved_module_and_skips_fallbacks():
    src = ("def f():\n    from hivox.backends import cuda_runtime as RT\n"
           "try:\n    from hivox.rendering import shadows\n"
           "except ImportError:\n    from hivox import no_such_module\n")
    found = hivox_imports(src)
    assert [(m, n) for _, m, n in found] == [("hivox.backends", "cuda_runtime"),
                                              ("hivox.rendering", "shadows")]
    assert not resolves("hivox.backends", "cuda_runtime")
    assert resolves("hivox.rendering", "shadows")
