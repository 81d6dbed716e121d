"""Sphinx configuration of the sb3_bcql documentation (``sphinx-build -W docs docs/_build/html``)."""

from __future__ import annotations

import sb3_bcql

project = "sb3_bcql"
author = "sb3_bcql contributors"
copyright = "2026, sb3_bcql contributors"
version = release = sb3_bcql.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "description"
autodoc_inherit_docstrings = False
autodoc_typehints_format = "short"
templates_path: list[str] = []
exclude_patterns = ["_build"]
html_theme = "sphinx_rtd_theme"
html_static_path: list[str] = []
html_title = f"sb3_bcql {release}"
