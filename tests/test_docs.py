"""The API reference (``docs/api.rst``) names every public name: each entry
of ``hivox.__all__`` is an autosummary entry or a ``.. data::`` there, so a
new public function cannot be left out of the site silently, and every entry
still names something importable.  CI builds the site itself with warnings as
errors (the command of README.md's "Documentation" section, also in
``.ci/run``)."""

import importlib
import os
import re

import hivox

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
API = os.path.join(ROOT, "docs", "api.rst")


def _entries(text):
    """The names listed under each ``.. autosummary::`` (relative to
    ``hivox``, the page's current module) and each ``.. data::``."""
    names = set(re.findall(r"^\.\. data:: (\S+)$", text, re.M))
    for block in re.findall(r"^\.\. autosummary::\n((?:[ \t]+.*\n|\n)*)", text, re.M):
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith(":"):
                names.add(line)
    return names


def _resolve(name):
    """The object ``hivox.<name>`` names (a submodule or an attribute path)."""
    obj = hivox
    for i, part in enumerate(name.split(".")):
        if not hasattr(obj, part):
            obj = importlib.import_module("hivox." + ".".join(name.split(".")[:i + 1]))
        else:
            obj = getattr(obj, part)
    return obj


def test_api_reference_lists_every_public_name():
    with open(API, encoding="utf-8") as fh:
        entries = _entries(fh.read())
    missing = sorted(set(hivox.__all__) - entries)
    assert not missing, f"docs/api.rst lacks these names of hivox.__all__: {missing}"


def test_api_reference_entries_exist():
    with open(API, encoding="utf-8") as fh:
        entries = _entries(fh.read())
    for name in sorted(entries):
        _resolve(name)   # raises AttributeError / ImportError naming a stale entry


def test_entries_parser_sees_a_removed_name():
    # the check above is only as good as the parser: an entry taken out of a
    # table must disappear from what it reads
    text = ".. autosummary::\n   :toctree: generated\n\n   BitGrid\n   voxelize\n\nafter\n"
    assert _entries(text) == {"BitGrid", "voxelize"}
    assert "voxelize" not in _entries(text.replace("   voxelize\n", ""))


def test_ci_builds_the_documented_command():
    # README's documentation command, verbatim, is a line of .ci/run
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        readme = fh.read()
    section = readme.split("## Documentation", 1)[1].split("\n## ", 1)[0]
    command = re.search(r"```bash\n(.*)\n```", section).group(1)
    assert "sphinx -W" in command
    with open(os.path.join(ROOT, ".ci", "run"), encoding="utf-8") as fh:
        assert command in fh.read().splitlines()
