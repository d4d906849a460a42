"""Sphinx configuration of the openmm_chain documentation (numpydoc + MyST Markdown).

Build: ``sphinx-build -W docs docs/_build/html`` from the repository root (the test suite
does this with warnings as errors, ``tests/test_docs.py``).
"""

import os
import re
import sys

# The package from this checkout, installed or not.
sys.path.insert(0, os.path.abspath(".."))

import openmm_chain  # noqa: E402

project = "openmm_chain"
author = "the openmm_chain contributors"
copyright = "2026, the openmm_chain contributors"
release = version = openmm_chain.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "*.csv"]
root_doc = "index"

# numpydoc renders the docstrings; class members are listed by autodoc, not twice.
numpydoc_show_class_members = False
numpydoc_xref_param_type = False
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False}
# The docstrings name their units in the type line ("float, nm"): no cross-references.
nitpicky = False

myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
# The figures and the README sections are included from outside docs/.
suppress_warnings = ["myst.header"]

html_theme = "alabaster"
html_title = f"openmm_chain {release}"
html_static_path = []


# Docstrings write absolute values as plain text (``max |F|``, ``|x|``), which
# reStructuredText would read as substitution references: escape those bars (outside
# ``literals``) as the docstrings are read, so they stay readable in the source.
_LITERAL = re.compile(r"(``.*?``)")
_BARS = re.compile(r"\|(?=\S)([^|`]*?\S)\|")


def _escape_bars(app, what, name, obj, options, lines):
    for k, line in enumerate(lines):
        parts = _LITERAL.split(line)
        lines[k] = "".join(p if p.startswith("``") else _BARS.sub(r"\\|\1\\|", p)
                           for p in parts)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars)
