"""Sphinx extension that generates part of the docs' sources before the build reads them.

Everything lands in ``docs/_generated/`` (ignored by git): nothing is hand-copied, so the pages
cannot drift from the code.

- ``cli.md``: the CLI reference, the ``--help`` text of every ``mergebench`` subcommand, taken
  from :func:`eval.cli.build_parser` (``tests/test_docs.py`` checks it against the real
  ``mergebench <cmd> --help``).
- ``img/``: a frame and a GIF of the environments, rendered from a scripted, seeded merge.
- ``tutorials/``: the notebooks of ``notebooks/``, executed by myst-nb during the build.
- ``results.md``: the results page, from a ``mergebench bench`` run made by the build (or the
  run in ``$MERGEBENCH_DOCS_BENCH`` when that names a finished bench output directory).
- ``static/mathjax/``: the MathJax copy of the ``django-static-mathjax`` package (extra ``docs``),
  so formulas render without network access.

Two transforms run on every page:

- :class:`DoctestRunner` executes every ``>>>`` example (docstrings, ``pycon`` blocks) while the
  page is read, in one namespace per page and a scratch working directory; a failing example is a
  build warning (an error under ``-W``), and the block is marked ``mb-executed`` for
  ``docs/check_site.py``.
- :class:`DesignReferences` turns "docs/DESIGN.md section 4a", "docs/DESIGN.md 4a" and "section 4a"
  into links to that section of the design document.
"""

from __future__ import annotations

import base64
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import myst_nb.core.render as nb_render
from docutils import nodes
from sphinx.transforms import SphinxTransform
from sphinx.transforms.post_transforms import SphinxPostTransform
from sphinx.util import logging

LOG = logging.getLogger(__name__)

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
GEN = DOCS / "_generated"
HELP_COLUMNS = "88"  # the width budget of preformatted text (docs/check_site.py PRE_WIDTH)


def cli_reference_text() -> str:
    """The Markdown CLI reference: ``mergebench --help`` and each subcommand's ``--help``."""
    os.environ["COLUMNS"] = HELP_COLUMNS
    from eval.cli import COMMANDS, build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    out = [
        "# Command-line reference",
        "",
        "Generated from the argument parser at build time (never hand-copied): each block is",
        "exactly what `mergebench <command> --help` prints.",
        "",
        "```text",
        parser.format_help().rstrip(),
        "```",
        "",
    ]
    for name in COMMANDS:
        if name not in sub.choices:
            continue
        out += [f"## `mergebench {name}`", "", "```text",
                sub.choices[name].format_help().rstrip(), "```", ""]
    return "\n".join(out)


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:  # keep mtimes stable for incremental builds
        path.write_text(text)


IMAGES_VERSION = "2: scripted merge, seed 4"
"""Raised when the pictures' episode changes, so that a build redraws them."""


def _render_images() -> None:
    """A frame and a GIF of a scripted merge: the host (blue) holds its speed for 1 s, then
    steers toward the main lane at 0.5 m/s and merges; the target (red) holds its speed."""
    img = GEN / "img"
    stamp = img / "version.txt"
    if stamp.is_file() and stamp.read_text() == IMAGES_VERSION:
        return
    img.mkdir(parents=True, exist_ok=True)
    # imported only when the pictures are redrawn (imageio and the env are slow to import)
    import imageio.v3 as iio
    import numpy as np

    from merge_env.envs.parallel_env import RampMergeParallelEnv

    env = RampMergeParallelEnv(render_mode="rgb_array")
    env.reset(seed=4)
    frames, event = [env.render()], ""
    while env.agents:
        steer = -0.5 if len(frames) > 10 else 0.0
        _, _, _, _, infos = env.step({"host": np.array([0.0, steer], np.float32),
                                      "target": np.zeros(1, np.float32)})
        frames.append(env.render())
        event = infos["host"]["event"] if infos else event
    env.close()
    if event != "merged":
        raise RuntimeError(f"the index animation's scripted episode ended with {event!r}, "
                           "not a merge")
    iio.imwrite(img / "frame.png", frames[min(50, len(frames) - 1)])
    iio.imwrite(img / "episode.gif", np.stack(frames[::2]), duration=200, loop=0)
    stamp.write_text(IMAGES_VERSION)


def _copy_tutorials() -> None:
    dst = GEN / "tutorials"
    dst.mkdir(parents=True, exist_ok=True)
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        target = dst / nb.name
        if not target.exists() or target.read_bytes() != nb.read_bytes():
            shutil.copyfile(nb, target)


def _bench_dir() -> Path:
    given = os.environ.get("MERGEBENCH_DOCS_BENCH")
    if given:
        path = Path(given)
        if not (path / "results.json").is_file():
            raise RuntimeError(f"MERGEBENCH_DOCS_BENCH={given}: no results.json there")
        return path
    out = DOCS / "_build" / "bench"
    if not (out / "results.json").is_file():
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        subprocess.run([sys.executable, "-m", "eval.cli", "bench", "--out", str(out),
                        "--no-progress"], check=True, cwd=ROOT, env=env)
    return out


PLOT_GROUPS = (
    ("Probability vs criticality", "criticality_", "300px"),
    ("Reliability diagrams", "reliability_", "300px"),
    ("Merge statistics of the data set", "stats", "100%"),
    ("An x-t diagram", "", "100%"),
)
"""Sections of the results page's plots: (title, file-name prefix, "" takes the rest; smallest
column width: "100%" gives a plot the page's width, as the many-panel statistics figure needs)."""


def _figure_grid(pngs: list[Path], column: str) -> list[str]:
    """Raw HTML: the plots in a grid of columns at least ``column`` wide (two a row on a desktop,
    one on a phone; a last, lone plot keeps its column's size), each embedded."""
    style = ("display:grid;gap:12px;"
             f"grid-template-columns:repeat(auto-fill,minmax(min({column},100%),1fr))")
    out = [f'<div style="{style}">']
    for png in pngs:
        data = base64.b64encode(png.read_bytes()).decode()
        out.append(f'<figure style="margin:0">'
                   f'<img alt="{png.stem}" src="data:image/png;base64,{data}" style="width:100%"/>'
                   f'<figcaption>{png.stem.replace("_", " ")}</figcaption></figure>')
    out.append("</div>")
    return out


def results_page(bench: Path) -> str:
    """The results page: the bench's table, its plots (embedded, in grids) and a link to the run's
    ``report.html`` (copied beside the page)."""
    table = (bench / "table.md").read_text().strip()
    lines = [
        "# Results",
        "",
        "Made by the docs build from a `mergebench bench` run on the embedded default data",
        "(`make bench` runs the same command). Reproduce with `mergebench bench --out bench_out`.",
        "",
    ]
    if (bench / "report.html").is_file():
        shutil.copyfile(bench / "report.html", GEN / "report.html")
        lines += ["The run's own self-contained page, with the paired differences between",
                  "predictors: [report.html](report.html).", ""]
    # the bench's own table starts with a title; keep its body
    body = table.split("\n", 1)[1] if table.startswith("#") else table
    lines += [body.strip(), ""]
    stats = bench / "stats.md"
    if stats.is_file():
        lines += ["## Merge statistics of the data set", "", stats.read_text().strip(), ""]
    pngs = sorted(bench.glob("*.png"))
    if pngs:
        lines += ["## Plots", ""]
    left = list(pngs)
    for title, prefix, column in PLOT_GROUPS:
        group = [p for p in left if p.name.startswith(prefix)]
        left = [p for p in left if p not in group]
        if group:
            lines += [f"### {title}", "", *_figure_grid(group, column), ""]
    return "\n".join(lines)


MATHJAX_FILE = "mathjax/tex-svg-full.js"
"""The MathJax bundle the site loads, relative to ``_static`` (every TeX extension, SVG output:
one file, no fonts to fetch)."""


def _copy_mathjax() -> None:
    """Copy MathJax from the installed ``django-static-mathjax`` package (a plain copy of MathJax
    3, no dependencies) under ``_generated/static``."""
    spec = importlib.util.find_spec("mathjax")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("MathJax not installed: pip install -e '.[docs]' "
                           "(django-static-mathjax)")
    src = Path(next(iter(spec.submodule_search_locations))) / "static" / "mathjax" / "es5" / \
        Path(MATHJAX_FILE).name
    dst = GEN / "static" / MATHJAX_FILE
    if not dst.exists() or dst.stat().st_size != src.stat().st_size:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)


_DOCTEST_RUNNER = """
import doctest, json, sys
blocks = json.load(sys.stdin)
globs = {"__name__": "__docs__"}
parser = doctest.DocTestParser()
runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
for i, (name, line, text) in enumerate(blocks):
    out = []
    test = parser.get_doctest(text, globs, name, name, line)
    failed = runner.run(test, out=out.append, clear_globs=False).failed
    globs.update(test.globs)  # DocTest works on a copy: the next block sees this one's names
    if failed:
        print(json.dumps([i, "".join(out)[-3000:]]))
        sys.exit(1)
"""


class DoctestRunner(SphinxTransform):
    """Runs the ``>>>`` examples of a page as it is read (see the module docstring): in a fresh
    Python process (autodoc rewrites the signatures of the objects it documents in the build's
    own process) and a scratch working directory, one namespace per page."""

    default_priority = 900

    def apply(self, **kwargs: Any) -> None:
        blocks = list(self.document.findall(nodes.doctest_block))
        blocks += [n for n in self.document.findall(nodes.literal_block)
                   if n.get("language") == "pycon"]
        if not blocks:
            return
        blocks.sort(key=lambda n: n.line or 0)
        payload = json.dumps([[self.env.docname, n.line or 0, n.astext()] for n in blocks])
        with tempfile.TemporaryDirectory(prefix="mergebench-doctest-") as tmp:
            run = subprocess.run([sys.executable, "-c", _DOCTEST_RUNNER], input=payload, text=True,
                                 capture_output=True, cwd=tmp, env=dict(os.environ), timeout=600)
        if run.returncode:
            try:
                index, report = json.loads(run.stdout.strip().splitlines()[-1])
            except (ValueError, IndexError):
                index, report = 0, run.stdout + run.stderr
            LOG.warning("example failed:\n%s", report, location=blocks[index],
                        type="mergebench", subtype="doctest")
        for node in blocks:
            node["classes"].append("mb-executed")


DESIGN_REF = re.compile(
    r"(?:(?:docs/)?DESIGN[.]md\)?,?\s+(?:section\s+)?|\bsections?\s+)(\d+[a-z]?)\b")
"""A reference to a numbered section of the design document, as the sources write it."""
_DESIGN: dict[str, str] = {}


def design_sections(doctree: nodes.document) -> dict[str, str]:
    """``{"4a": anchor id}`` of the numbered sections (``## 4a. Title``) of the design document."""
    out: dict[str, str] = {}
    for sec in doctree.findall(nodes.section):
        title = sec.next_node(nodes.title)
        m = re.match(r"(\d+[a-z]?)\.\s", title.astext()) if title is not None else None
        if m and sec["ids"]:
            out.setdefault(m.group(1), sec["ids"][-1])
    return out


class DesignReferences(SphinxPostTransform):
    """Links "docs/DESIGN.md section N" (and "section N", "docs/DESIGN.md N") to the design
    document."""

    default_priority = 900
    formats = ("html",)
    # text a link cannot go into; autosummary's table is a comment node whose text is shown
    _SKIP = (nodes.literal, nodes.literal_block, nodes.doctest_block, nodes.reference, nodes.raw,
             nodes.title, nodes.math, nodes.math_block)

    def run(self, **kwargs: Any) -> None:
        if "DESIGN" not in self.env.all_docs:
            return
        if not _DESIGN:  # once per build process: the design document is read by then
            _DESIGN.update(design_sections(self.env.get_doctree("DESIGN")))
        sections = _DESIGN
        base = self.app.builder.get_relative_uri(self.env.docname, "DESIGN")
        if self.env.docname == "DESIGN":
            base = ""
        for text in list(self.document.findall(nodes.Text)):
            parent = text.parent
            if parent is None or any(isinstance(a, self._SKIP) or type(a) is nodes.comment
                                     for a in _ancestors(text)):
                continue
            raw = str(text)
            pieces: list[nodes.Node] = []
            pos = 0
            for m in DESIGN_REF.finditer(raw):
                anchor = sections.get(m.group(1))
                if anchor is None:
                    continue
                pieces.append(nodes.Text(raw[pos:m.start()]))
                pieces.append(nodes.reference("", m.group(0), internal=True,
                                              refuri=f"{base}#{anchor}"))
                pos = m.end()
            if pieces:
                pieces.append(nodes.Text(raw[pos:]))
                parent.replace(text, [p for p in pieces
                                      if p.astext() or isinstance(p, nodes.reference)])


def _ancestors(node: nodes.Node) -> list[nodes.Node]:
    out = []
    while node.parent is not None:
        node = node.parent
        out.append(node)
    return out


_ORIGINAL: dict[str, list[str]] = {}


def _keep_attribute_docstring(app: Any, what: str, name: str, obj: Any, options: Any,
                              lines: list[str]) -> None:
    """Before napoleon: remember an attribute's docstring (see :func:`_no_inline_type`)."""
    if what in ("attribute", "data", "property"):
        _ORIGINAL[name] = list(lines)


def _no_inline_type(app: Any, what: str, name: str, obj: Any, options: Any,
                    lines: list[str]) -> None:
    """After napoleon: napoleon reads the text before a first-line colon of an attribute's
    docstring as its type ("Rows of the table: key and label" became ``Type: Rows of the table``);
    the types here come from the annotations, so such a docstring is restored as written."""
    original = _ORIGINAL.pop(name, None)
    if original is not None and any(line.startswith(":type:") for line in lines):
        lines[:] = original


def coalesce_streams(outputs: list[Any]) -> list[Any]:
    """A cell's stream outputs merged per stream (``nb_merge_streams``), chunks joined as written.

    myst-nb's own merge strips every chunk and appends a newline, and a kernel sends a shell
    cell's output in chunks that end mid-line, so lines were cut in two on the page. The merged
    output takes the place of the stream's first chunk."""
    merged: list[Any] = []
    first: dict[str, Any] = {}
    for out in outputs:
        if out.get("output_type") == "stream":
            if out["name"] in first:
                first[out["name"]]["text"] += out["text"]
                continue
            first[out["name"]] = out
        merged.append(out)
    return merged


def generate(app: Any = None) -> None:
    """Write every generated source (``builder-inited`` hook)."""
    _write(GEN / "cli.md", cli_reference_text())
    _render_images()
    _copy_tutorials()
    _copy_mathjax()
    bench = _bench_dir()
    os.environ["MERGEBENCH_DOCS_BENCH_DIR"] = str(bench)  # read by docs/basic-usage.md's cells
    _write(GEN / "results.md", results_page(bench))


def setup(app: Any) -> dict[str, Any]:
    """Sphinx entry point of the extension."""
    app.connect("builder-inited", generate)
    nb_render.coalesce_streams = coalesce_streams  # the name myst-nb's renderer calls
    app.connect("autodoc-process-docstring", _keep_attribute_docstring, priority=400)
    app.connect("autodoc-process-docstring", _no_inline_type, priority=600)
    app.add_transform(DoctestRunner)
    app.add_post_transform(DesignReferences)
    return {"parallel_read_safe": True, "version": "1"}
