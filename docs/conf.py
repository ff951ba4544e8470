"""Sphinx configuration of lipsafe's documentation: the guide, the design and the results (MyST Markdown) and
the API reference (autodoc from the ``:param:`` docstrings), furo's theme. Built warning-free by the tests:

    python -m sphinx -W -b html docs site
"""

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = "lipsafe"
author = "lipsafe developers"
extensions = ["sphinx.ext.autodoc", "myst_parser"]
html_theme = "furo"
exclude_patterns = ["_build"]
autodoc_typehints = "description"
autodoc_member_order = "bysource"
autodoc_inherit_docstrings = False  # gymnasium's and stable-baselines3's own docstrings are theirs to document
myst_heading_anchors = 3

# The guide and the results link to the committed result pages beside the code (`../benchmarks/results/...md`),
# which are files of the repository, not pages of this site: they become downloads (copied into the build).
_OUTSIDE = re.compile(r"\[([^\]]+)\]\((\.\./[^)#\s]+)(#[^)\s]*)?\)")


def _link_outside_files(app, docname, source):
    source[0] = _OUTSIDE.sub(lambda m: "{download}" + f"`{m[1]} <{m[2]}>`", source[0])


def setup(app):
    app.connect("source-read", _link_outside_files)
