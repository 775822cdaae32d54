"""Sphinx configuration of the mergebench documentation site (``make docs``).

The build generates part of its own sources before reading them (``docs/_ext/mergebench_docs.py``):
the CLI reference from the argument parser, the environment images, the executed tutorials and the
results page from a ``mergebench bench`` run. Warnings are errors (``-W`` in the Makefile).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS / "_ext"))
# notebooks run with their small budget; the kernel inherits this environment
os.environ.setdefault("MERGEBENCH_NB_FAST", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")

from merge_env import __version__  # noqa: E402

project = "mergebench"
author = "mergebench developers"
copyright = "2026, mergebench developers"
release = version = __version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "mergebench_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "_ext", "**.ipynb_checkpoints"]
html_theme = "furo"
html_title = f"mergebench {release}"
html_static_path: list[str] = []

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# tutorials: executed during the build, results cached between builds (jupyter-cache)
nb_execution_mode = "cache"
nb_execution_cache_path = str(DOCS / "_build" / ".jupyter_cache")
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_execution_show_tb = True

autosummary_generate = True
autosummary_imported_members = False
# packages re-export names from their modules (``merge_env.Case``): document each name once, where
# it is defined
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "signature"
autodoc_inherit_docstrings = False  # third-party base classes' docstrings are not ours to render
autodoc_member_order = "bysource"
napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_attr_annotations = False  # the Attributes sections give shapes and units in words
