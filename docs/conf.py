"""Sphinx configuration of the gdc_jax docs (docs/; build: see docs/index.md, "Building")."""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
# The guides import experiments/ and data_gen/, which run from a checkout (not the wheel);
# the notebook kernels are subprocesses and inherit the environment.
sys.path[:0] = [str(ROOT), str(DOCS / "_ext")]
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The guides train and restore several models of one shape: JAX's persistent compilation cache
# shares what they compile alike (a micro training: about 19 s of CPU, 6.5 s once cached).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(DOCS / "_build" / ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

project = "gdc_jax"
author = "the gdc_jax authors"
copyright = "the gdc_jax authors, MIT License"  # pylint: disable=redefined-builtin
release = version = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx-mathjax-offline",  # MathJax 3 from the package, so pages render formulas offline
    "myst_nb",
    "sphinx_copybutton",
    "gdc_docs",  # docs/_ext/gdc_docs.py: the docstring and coverage checks, formula blocks
]

exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "**/.ipynb_checkpoints", "*.png"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
root_doc = "index"

# Warnings are errors in CI (-W --keep-going); every cross-reference to a gdc_jax name must
# resolve. Names of other libraries are not checked: without network there is no
# intersphinx inventory for them.
nitpicky = True
# `name` in a docstring links where it names a documented object, and reads as code otherwise.
default_role = "py:obj"
nitpick_ignore_regex = [(r"py:.*", r"(?!gdc_jax\b).*")]

# autodoc / napoleon: the docstrings are Google style (Args:, Returns:, Raises:).
autodoc_default_options = {"members": True, "member-order": "bysource",
                           "show-inheritance": True}
autodoc_typehints = "signature"
autodoc_preserve_defaults = True  # show `DEFAULT_TILE`, not its value
autodoc_mock_imports = ["bpy"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True  # Attributes: as fields, not attribute entries (a Flax field would be listed twice)
napoleon_attr_annotations = True
python_use_unqualified_type_names = True
python_maximum_signature_line_length = 90
add_module_names = False
toc_object_entries_show_parents = "hide"

# MyST and the executed notebooks (the guides): run on every build, a cell's error fails it.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_execution_timeout = 600
nb_merge_streams = True
nb_render_markdown_format = "myst"  # Markdown outputs (the results tables) with tables
nb_execution_excludepatterns = []

html_theme = "sphinx_book_theme"
html_title = "gdc_jax"
html_static_path = ["_static"]
html_css_files = ["gdc.css"]
html_theme_options = {
    "show_toc_level": 2,
    "navigation_with_keys": False,
    "use_download_button": False,
    "home_page_in_toc": True,
}
html_last_updated_fmt = None
html_copy_source = False
html_show_sourcelink = False
