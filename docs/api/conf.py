"""Sphinx configuration of fishdrake's API reference (autodoc over the docstrings).

Build it (the test suite does the same, ``tests/test_docs.py``):

    sphinx-build -W --keep-going -n -b html docs/api docs/_build/api

Warnings are errors (``-W``), and two checks of this file add warnings of their own:

- every public function, class, method and exception of ``fishdrake`` must have a docstring
  (``autodoc-process-docstring`` sees an empty one: "missing docstring");
- every module under ``fishdrake/`` must be on one of the reference's pages (an
  ``automodule`` directive), so a new module cannot be left out.

``-n`` (nitpicky) makes a cross-reference that does not resolve an error. References to
names outside the package (numpy, pydrake, the standard library: no inventory is fetched
offline) are not checked; every ``fishdrake`` name is.
"""

import pathlib
import re

from docutils import nodes
from docutils.parsers.rst import Directive
from sphinx.util import logging

HERE = pathlib.Path(__file__).resolve().parent
PACKAGE = HERE.parents[1] / "fishdrake"

project = "fishdrake"
author = "the fishdrake developers"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.viewcode"]
exclude_patterns = ["_build"]
html_theme = "alabaster"
# Every documented member, also those without a docstring, so the check below sees them.
autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": True,
                           "member-order": "bysource"}
autodoc_typehints = "description"
autodoc_preserve_defaults = True  # a default shows as written (SHIPPED_STEP_S, not 0.005)
nitpicky = True
# Outside the package nothing is resolvable offline (no intersphinx inventories); a private
# name (a leading underscore) is not documented, so a type annotation naming one is not a
# broken reference.
nitpick_ignore_regex = [(r"py:.*", r"(?!fishdrake\b).*"), (r"py:.*", r"fishdrake\..*\._\w+")]

# What must carry a docstring: the objects a user calls or subclasses.
DOCUMENTED_KINDS = ("function", "class", "method", "exception")

_log = logging.getLogger("fishdrake.docs")


def _check_docstring(app, what, name, obj, options, lines):
    """A public function, class, method or exception of fishdrake without a docstring is a
    warning (an error under ``-W``)."""
    if what not in DOCUMENTED_KINDS or not name.startswith("fishdrake."):
        return
    if any(part.startswith("_") for part in name.split(".")):
        return
    defined_as = f"{getattr(obj, '__module__', None)}.{getattr(obj, '__qualname__', None)}"
    if defined_as != name:
        return  # imported from another module, or inherited: checked where it is defined
    if not any(line.strip() for line in lines):
        _log.warning(f"missing docstring: {what} {name}", type="fishdrake", subtype="docstring")


# The docstrings are plain text with math notation: "|τ|" is an absolute value, never a
# reStructuredText substitution (the package defines none), so a bar outside ``literals``
# is escaped before docutils reads it.
_LITERAL_OR_BAR = re.compile(r"``.*?``|\|")


def _escape_bars(app, what, name, obj, options, lines):
    for i, line in enumerate(lines):
        lines[i] = _LITERAL_OR_BAR.sub(lambda m: "\\|" if m.group(0) == "|" else m.group(0), line)


class PydrakeSystem(Directive):
    """``.. pydrake_system::`` (the port block every system's docstring opens with, in Drake's
    own form): shown as the YAML it is, under the heading "Ports"."""

    has_content = True

    def run(self):
        text = "\n".join(self.content)
        return [nodes.rubric(text="Ports"), nodes.literal_block(text, text, language="yaml")]


def _package_modules():
    names = set()
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        names.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def _check_every_module_listed(app):
    listed = set()
    for page in HERE.glob("*.rst"):
        listed.update(re.findall(r"^\.\. automodule:: (\S+)", page.read_text(), flags=re.M))
    for name in sorted(_package_modules() - listed):
        _log.warning(f"module {name} is on no page of the API reference (docs/api/*.rst)",
                     type="fishdrake", subtype="module")
    for name in sorted(listed - _package_modules()):
        _log.warning(f"docs/api names {name}, which is not a module of fishdrake",
                     type="fishdrake", subtype="module")


def setup(app):
    app.add_directive("pydrake_system", PydrakeSystem)
    app.connect("autodoc-process-docstring", _check_docstring)
    app.connect("autodoc-process-docstring", _escape_bars)
    app.connect("builder-inited", _check_every_module_listed)
    return {"parallel_read_safe": True}
