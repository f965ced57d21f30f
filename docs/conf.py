"""Sphinx configuration of hivox's API reference.

Build (warnings are errors), from the repository root::

    pip install '.[docs]' && python -m sphinx -W --keep-going -n -b html docs docs/_build/html

Needs no GPU and none of the optional extras: importing hivox compiles
nothing and imports no optional dependency (each is imported inside the
function that needs it), so autodoc needs no mocked modules.
"""

import argparse
import importlib
import inspect
import io
import os
import sys

from docutils import nodes
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import make_refnode

# the source tree first, so an uninstalled checkout documents itself
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "src")))

import hivox  # noqa: E402
from hivox import cli  # noqa: E402

project = "hivox"
author = "the hivox authors"
copyright = "the hivox authors"
version = release = hivox.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
]
# no intersphinx: the build never reaches the network

templates_path = ["_templates"]
exclude_patterns = ["_build"]
# stubs of every autosummary entry, written at build time (git-ignored)
autosummary_generate = True
autodoc_typehints = "none"     # the numpydoc sections name the types
autodoc_member_order = "bysource"
default_role = "literal"
numpydoc_show_class_members = False   # the class template lists members

# private modules and functions (a name part with a leading underscore) are
# named in docstrings for readers of the source, never documented here
nitpick_ignore_regex = [(r"py:.*", r"(.*\.)?_[a-z].*")]

html_theme = "pydata_sphinx_theme"
html_title = f"hivox {release}"
html_static_path = []
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}


def _help(parser):
    """``parser``'s help text, wrapped at 80 columns whatever the terminal."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "80"
    try:
        return parser.format_help()
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


class HelpDirective(SphinxDirective):
    """``.. hivox-help::``: the text of ``hivox --help``."""

    def run(self):
        text = _help(cli._parser())
        return [nodes.literal_block(text, text)]


class CommandsDirective(SphinxDirective):
    """``.. hivox-commands::``: one section per ``hivox`` subcommand holding
    its ``hivox COMMAND --help`` text, from the command's own parser."""

    def run(self):
        parser = cli._parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        out = []
        for name, p in sub.choices.items():
            section = nodes.section(ids=[f"hivox-{name}"], names=[f"hivox {name}"])
            section += nodes.title(text=f"hivox {name}")
            text = _help(p)
            section += nodes.literal_block(text, text)
            self.state.document.note_implicit_target(section)
            out.append(section)
        return out


def _import(path):
    """The object a dotted path names (modules, then attributes), or None."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj
    return None


def _key(obj):
    """The identity of a module, class or function (a bound method's
    function: ``Camera.auto`` is a new object on every access), else None."""
    obj = getattr(obj, "__func__", obj)
    if inspect.ismodule(obj) or inspect.isclass(obj) or inspect.isfunction(obj):
        return id(obj)
    return None


_DOCUMENTED = {}   # _key(object) -> its documented names; per process (ids)


def _canonical(names):
    """Of the documented names of one object, the one in the module that
    defines it (a re-export's page documents it too), else the shortest."""
    obj = _import(next(iter(names)))
    obj = getattr(obj, "__func__", obj)
    home = f"{getattr(obj, '__module__', None)}.{getattr(obj, '__qualname__', None)}"
    return home if home in names else min(names, key=len)


def resolve_short_names(app, env, node, contnode):
    """Resolve a Python reference Sphinx did not find, as a reader of the
    docstring in its own module would: ``Camera.auto`` or ``auto_view`` (a
    documented object whose name ends so, the only one of the role's type),
    or a path through a re-export (``hivox.batch.local_gpu_cluster``,
    documented as ``hivox.scale.batch.local_gpu_cluster``).  Anything else
    stays a warning."""
    if node.get("refdomain") != "py":
        return None
    domain = env.get_domain("py")
    objects = domain.objects
    if not _DOCUMENTED:
        for name, entry in objects.items():
            if not entry.aliased:   # aliased: an autodoc ``:canonical:`` name
                _DOCUMENTED.setdefault(_key(_import(name)), set()).add(name)
        _DOCUMENTED.pop(None, None)
    target = node["reftarget"].lstrip(".~")
    objtypes = set(domain.objtypes_for_role(node["reftype"]) or ())
    found = {n for n, e in objects.items()
             if n.endswith("." + target) and not e.aliased and e.objtype in objtypes}
    if len(found) > 1:
        keys = {_key(_import(n)) for n in found}
        if len(keys) == 1 and None not in keys:
            found = {_canonical(found)}
    if len(found) != 1:
        found = set()
        for path in (target, f"{node.get('py:module')}.{target}"):
            found |= _DOCUMENTED.get(_key(_import(path)), set())
        found = {_canonical(found)} if found else set()
    if len(found) != 1:
        return None
    name = found.pop()
    entry = objects[name]
    return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode, name)


def setup(app):
    app.connect("missing-reference", resolve_short_names)
    app.add_directive("hivox-commands", CommandsDirective)
    app.add_directive("hivox-help", HelpDirective)
