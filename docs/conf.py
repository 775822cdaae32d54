"""Sphinx configuration of the mergebench documentation site (``make docs``).

The build generates part of its own sources before reading them (``docs/_ext/mergebench_docs.py``):
the CLI reference from the argument parser, the environment images, the executed tutorials and the
results page from a ``mergebench bench`` run. Warnings are errors (``-W`` in the Makefile).
"""

from __future__ import annotations

import importlib.util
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
# tqdm.auto warns in a kernel without ipywidgets (the build's): the bars fall back to text, the
# warning names the build machine's site-packages and says nothing about the page
os.environ["PYTHONWARNINGS"] = ",".join(
    filter(None, [os.environ.get("PYTHONWARNINGS"), "ignore:IProgress not found"]))
os.environ["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
# the pages' shell cells run `mergebench`, installed beside the Python that builds the site
os.environ["PATH"] = str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")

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
# autosummary writes one page per module into _generated/api and never removes one: the page of
# a module that has since moved would fail the build (-W), so such stale pages go first
for _page in (DOCS / "_generated" / "api").glob("*.rst"):
    if importlib.util.find_spec(_page.stem.split(".")[0]) is not None:
        try:
            _found = importlib.util.find_spec(_page.stem) is not None
        except ImportError:  # a parent that is no longer a package
            _found = False
        if not _found:
            _page.unlink()
# made by the extension at build time: the local MathJax copy (no CDN; the site reads offline)
(DOCS / "_generated" / "static").mkdir(parents=True, exist_ok=True)
html_static_path = ["_generated/static"]
mathjax_path = "mathjax/tex-svg-full.js"

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# tutorials: executed during the build, results cached between builds (jupyter-cache)
nb_execution_mode = "cache"
nb_execution_cache_path = str(DOCS / "_build" / ".jupyter_cache")
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_execution_in_temp = True  # pages write their small data sets in a scratch directory
nb_execution_show_tb = True
# a warning or anything else a cell writes to stderr fails the build: a reader should not meet the
# build machine's warnings (and paths) on the page
nb_output_stderr = "error"
nb_merge_streams = True  # a shell cell's lines are one output block, not one block per write
nb_render_markdown_format = "myst"  # Markdown outputs (the tables of the tutorials) with tables

autosummary_generate = True
autosummary_imported_members = False
# packages re-export names from their modules (``merge_env.Case``): document each name once, where
# it is defined
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
# numpy's aliases stay names in signatures (expanded, ArrayLike is a 3-line union of private types)
autodoc_type_aliases = {
    "ArrayLike": "numpy.typing.ArrayLike",
    "NDArray": "numpy.typing.NDArray",
    "DTypeLike": "numpy.typing.DTypeLike",
}
autodoc_preserve_defaults = True  # a default as the source writes it, not its 20-line repr
python_maximum_signature_line_length = 88  # longer signatures: one argument per line
autodoc_inherit_docstrings = False  # third-party base classes' docstrings are not ours to render
autodoc_member_order = "bysource"
napoleon_google_docstring = True
napoleon_numpy_docstring = True
napoleon_attr_annotations = False  # the Attributes sections give shapes and units in words
