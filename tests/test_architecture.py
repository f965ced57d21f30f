"""The architecture, checked: every import of ``src/hivox`` (function-level
ones too, and the modules the device registry and ``importlib`` name) is
parsed, and the layers of DEVELOPERS.md must hold.

Layers, bottom up (an arrow may only point down or sideways within a layer):

1. ``_config``, ``_optional``, ``_jit``, ``_inputs``, ``_typing``, ``_kernels/*``:
   the foundations; they import nothing above them (``_kernels`` only
   ``_kernels`` and ``_jit``).
2. ``backends/*``: import only layer 1 and their own backend folder (the
   CPU's drivers are shared by the GL backend, which voxelizes into host
   grids); never a front-end module.
3. everything else (``_devices``, ``grid``, ``hierarchy``, the front ends,
   ``apps``, ``rendering``, ``scale``, ``io``, ``cli``): reaches a backend
   only through ``_devices.backend(device)`` and never compares device
   strings itself.

No import cycles, but the documented convenience methods of ``BitGrid``
(``grid | other``, ``grid.save``, ``grid.to_trimesh``, ``grid.hierarchy``, the
notebook viewer ``grid._repr_html_``)
and ``voxelize(..., fill=...)``, which reach the layers above by design.
"""

import ast
import os

import pytest

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src", "hivox")
FOUNDATIONS = ("hivox._config", "hivox._optional", "hivox._jit", "hivox._inputs", "hivox._typing",
               "hivox._version")
CONVENIENCES = {
    ("hivox.grid", "hivox.apps.ops"), ("hivox.grid", "hivox.io.formats"),
    ("hivox.grid", "hivox.io.convert"), ("hivox.grid", "hivox.hierarchy"),
    ("hivox.grid", "hivox.viewer"),
    ("hivox.voxelize", "hivox.apps.fill"),
}
DEVICE_NAMES = ("cpu", "gl", "cuda")


def _modules():
    mods = {}
    for folder, _, files in os.walk(SRC):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(folder, f)
                rel = os.path.relpath(path, os.path.dirname(SRC))[:-3].replace(os.sep, ".")
                mods[rel[:-9] if rel.endswith(".__init__") else rel] = path
    return mods


MODULES = _modules()


def _owner(name):
    """The module a dotted import target lives in (a name imported from a
    module maps to that module)."""
    while name and name not in MODULES:
        name = name.rsplit(".", 1)[0] if "." in name else ""
    return name


def _resolve(mod, node):
    is_pkg = MODULES[mod].endswith("__init__.py")
    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
    targets = []
    if isinstance(node, ast.Import):
        targets = [a.name for a in node.names if a.name.startswith("hivox")]
    elif isinstance(node, ast.ImportFrom):
        if node.level:
            stem = ".".join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
        else:
            stem = node.module or ""
        if stem.startswith("hivox"):
            targets = [f"{stem}.{a.name}" if f"{stem}.{a.name}" in MODULES else stem
                       for a in node.names]
    return [t for t in map(_owner, targets) if t]


def _string_imports(mod, tree):
    """Modules named by importlib.import_module(...) calls and by the device
    registry's "module:factory" strings."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module" \
                and node.args and isinstance(node.args[0], ast.Constant):
            name = node.args[0].value
            if name.startswith("."):
                pkg = mod if MODULES[mod].endswith("__init__.py") else mod.rsplit(".", 1)[0]
                name = pkg + name
            out.append(_owner(name))
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and node.value.startswith("hivox.") and ":" in node.value:
            out.append(_owner(node.value.split(":")[0]))
    return [m for m in out if m]


def _graph():
    edges = {}
    for mod, path in MODULES.items():
        with open(path) as fh:
            tree = ast.parse(fh.read())
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps.update(_resolve(mod, node))
        deps.update(_string_imports(mod, tree))
        deps.discard(mod)
        edges[mod] = deps
    return edges


GRAPH = _graph()


def _layer(mod):
    if mod in FOUNDATIONS or mod.startswith("hivox._kernels"):
        return 1
    if mod.startswith("hivox.backends"):
        return 2
    return 3


def test_the_graph_sees_function_level_and_registry_imports():
    # the parser must see what the rules below are about, or they prove nothing
    assert "hivox.backends.cpu" in GRAPH["hivox._devices"]            # the registry strings
    assert "hivox.apps.ops" in GRAPH["hivox.grid"]                     # a function-level import
    assert "hivox.backends.cuda.voxelize" in GRAPH["hivox.backends.cuda"]   # importlib


def test_foundations_import_nothing_above_them():
    bad = [(m, d) for m, deps in GRAPH.items() if _layer(m) == 1 for d in deps if _layer(d) != 1]
    assert not bad, bad
    bad = [(m, d) for m, deps in GRAPH.items() if m.startswith("hivox._kernels")
           for d in deps if not (d.startswith("hivox._kernels") or d == "hivox._jit")]
    assert not bad, bad


def test_backends_never_import_the_front_end():
    bad = [(m, d) for m, deps in GRAPH.items() if _layer(m) == 2 for d in deps if _layer(d) == 3]
    assert not bad, bad


def test_front_end_reaches_backends_only_through_the_registry():
    """No front-end module imports a backend module (``hivox.gl``, the front
    end of GL-resident results, is built on the GL backend's pipeline)."""
    allowed = {("hivox._devices", d) for d in GRAPH["hivox._devices"]}
    allowed |= {("hivox.gl", d) for d in GRAPH["hivox.gl"] if d.startswith("hivox.backends.gl")}
    bad = [(m, d) for m, deps in GRAPH.items() if _layer(m) == 3 for d in deps
           if _layer(d) == 2 and (m, d) not in allowed and d != "hivox.backends"]
    assert not bad, bad


def test_no_import_cycles_but_the_documented_conveniences():
    edges = {m: {d for d in deps if (m, d) not in CONVENIENCES} for m, deps in GRAPH.items()}
    # the registry's factories are reached lazily from _devices: a backend
    # importing a foundation that imports _devices would close a cycle
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in edges.get(m, ()):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, cycles[:5]


def _device_comparisons(tree):
    """Comparisons with a device name and .startswith("cuda")-style tests."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            for side in [node.left] + node.comparators:
                if isinstance(side, ast.Constant) and side.value in DEVICE_NAMES:
                    found.append((node.lineno, side.value))
                if isinstance(side, (ast.Tuple, ast.List, ast.Set)) and any(
                        isinstance(e, ast.Constant) and e.value in DEVICE_NAMES for e in side.elts):
                    found.append((node.lineno, "in (...)"))
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "startswith" \
                and node.args and isinstance(node.args[0], ast.Constant) \
                and str(node.args[0].value).startswith(DEVICE_NAMES):
            found.append((node.lineno, f"startswith({node.args[0].value!r})"))
    return found


@pytest.mark.parametrize("mod", sorted(m for m in MODULES if _layer(m) == 3
                                       and m != "hivox._devices"))
def test_no_device_string_comparisons_outside_the_registry(mod):
    with open(MODULES[mod]) as fh:
        tree = ast.parse(fh.read())
    assert not _device_comparisons(tree), f"{mod} compares device strings: " \
        f"{_device_comparisons(tree)}; ask hivox._devices instead"


def test_the_comparison_finder_finds_comparisons():
    tree = ast.parse('if d == "cuda": pass\nif x.startswith("cuda"): pass\n'
                     'if d in ("cpu", "gl"): pass\n')
    assert len(_device_comparisons(tree)) == 3
