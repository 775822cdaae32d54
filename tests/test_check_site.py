"""docs/check_site.py fails on what a reader would meet: a code block that raised or was never run,
preformatted text wider than the page, a script from another site, an unlinked design-document
reference, the build machine's paths. Each check is shown failing on a small page, and passing
on the same page made right."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


check_site = _load("check_site", DOCS / "check_site.py")

CELL = ('<div class="cell docutils container"><div class="cell_input docutils container">'
        '<div class="highlight-ipython3 notranslate"><div class="highlight"><pre>{code}</pre>'
        '</div></div></div>{output}</div>')
STATIC = '<div class="highlight-{lang} notranslate"><div class="highlight"><pre>{code}</pre></div></div>'
TRACEBACK = ('<div class="cell_output docutils container"><div class="output traceback '
             'highlight-ipythontb notranslate"><div class="highlight"><pre>ValueError: no</pre>'
             '</div></div></div>')


def _problems(body: str, head: str = "", paths: tuple[str, ...] = ()) -> list[str]:
    page = check_site._Page()
    page.feed(f"<html><head>{head}</head><body>{body}</body></html>")
    return check_site.check_page("page.html", page, paths)


def test_a_clean_page_passes() -> None:
    body = (CELL.format(code="import numpy as np\nprint(np.pi)", output="")
            + STATIC.format(lang="bash", code="make bench")
            + STATIC.format(lang="default", code="x' = x + v dt")
            + '<p>see <a href="DESIGN.html#a">docs/DESIGN.md section 4a</a></p>'
            + '<div class="highlight-pycon notranslate mb-executed"><div class="highlight">'
              "<pre>&gt;&gt;&gt; 1 + 1\n2</pre></div></div>")
    head = '<script src="_static/mathjax/tex-svg-full.js"></script>'
    assert _problems(body, head, ("/build/root",)) == []


def test_a_cell_that_raised_fails() -> None:
    body = CELL.format(code="raise ValueError('no')", output=TRACEBACK)
    assert any("raised" in p for p in _problems(body))


@pytest.mark.parametrize("lang, code", [
    ("python", "print(1)"),
    ("pycon", "&gt;&gt;&gt; print(1)\n1"),
    ("default", "import gymnasium\nenv = gymnasium.make('x')"),
])
def test_a_python_block_left_unexecuted_fails(lang: str, code: str) -> None:
    probs = _problems(STATIC.format(lang=lang, code=code))
    assert len(probs) == 1 and "not executed" in probs[0]


def test_a_repository_source_shown_as_it_is_is_neither_run_nor_measured() -> None:
    body = ('<div class="highlight-python notranslate mb-source"><div class="highlight"><pre>'
            + "import os\n" + "x = 1  # " + "a" * 120 + "</pre></div></div>")
    assert _problems(body) == []


def test_a_wide_preformatted_line_fails() -> None:
    wide = STATIC.format(lang="text", code="usage: " + "x" * (check_site.PRE_WIDTH - 6))
    fits = STATIC.format(lang="text", code="usage: " + "x" * (check_site.PRE_WIDTH - 7))
    assert any(f"> {check_site.PRE_WIDTH}" in p for p in _problems(wide))
    assert _problems(fits) == []


@pytest.mark.parametrize("head", [
    '<script defer src="https://cdn.jsdelivr.net/npm/mathjax@4/tex-mml-chtml.js"></script>',
    '<link rel="stylesheet" href="//fonts.example.org/font.css"/>',
])
def test_a_script_or_stylesheet_from_another_site_fails(head: str) -> None:
    probs = _problems("<p>x</p>", head)
    assert len(probs) == 1 and "from another site" in probs[0]


@pytest.mark.parametrize("text", ["(docs/DESIGN.md section 4a)", "see section 12", "DESIGN.md 4"])
def test_an_unlinked_design_reference_fails(text: str) -> None:
    probs = _problems(f"<p>{text}</p>")
    assert len(probs) == 1 and "unlinked reference" in probs[0]


@pytest.mark.parametrize("body", [
    CELL.format(code="print(table)", output='<div class="cell_output"><div class="output stream">'
                '<pre>| metric | cv |\n|---|---|\n| B | 0.17 |</pre></div></div>'),
    "<p>| metric | cv | | --- | --- | | B | 0.17 |</p>",
    "<p>| metric | cv | | \u2014 | \u2014 | | B | 0.17 |</p>",  # "---" typeset as em dashes
])
def test_a_markdown_table_shown_as_text_fails(body: str) -> None:
    probs = _problems(body)
    assert len(probs) == 1 and "table shown as text" in probs[0]


def test_the_build_machines_path_fails() -> None:
    body = CELL.format(code="1", output='<div class="cell_output"><pre>/build/root/x.py: W</pre></div>')
    assert any("build machine" in p for p in _problems(body, paths=("/build/root",)))


def test_the_site_check_reports_and_exits_1(tmp_path: Path, capsys) -> None:
    (tmp_path / "index.html").write_text(STATIC.format(lang="python", code="print(1)"))
    assert check_site.main(["check_site", str(tmp_path)]) == 1
    assert "index.html: Python code block not executed" in capsys.readouterr().err


def test_design_references_are_recognised_as_the_sources_write_them() -> None:
    gen = _load("mergebench_docs", DOCS / "_ext" / "mergebench_docs.py")
    found = [m.group(1) for m in gen.DESIGN_REF.finditer(
        "(docs/DESIGN.md section 4a), docs/DESIGN.md 4, DESIGN.md,\nsection 7, sections 12 and a "
        "study area 505 m")]
    assert found == ["4a", "4", "7", "12"]


def test_the_builds_doctest_runner_fails_on_a_wrong_example(tmp_path: Path) -> None:
    """The runner the build uses for ``>>>`` examples: one namespace per page, and a failing
    example reported with its block index (the build turns that into an error under -W)."""
    import json
    import subprocess
    import sys

    gen = _load("mergebench_docs", DOCS / "_ext" / "mergebench_docs.py")

    def run(blocks: list[str]) -> subprocess.CompletedProcess:
        payload = json.dumps([["page", i, b] for i, b in enumerate(blocks)])
        return subprocess.run([sys.executable, "-c", gen._DOCTEST_RUNNER], input=payload,
                              text=True, capture_output=True, cwd=tmp_path)

    good = run([">>> x = 20 + 1", ">>> x * 2\n42"])
    assert good.returncode == 0, good.stdout + good.stderr
    bad = run([">>> x = 21", ">>> x * 2\n41"])
    assert bad.returncode == 1
    index, report = json.loads(bad.stdout.strip().splitlines()[-1])
    assert index == 1 and "Expected:\n    41\nGot:\n    42" in report


def test_stream_chunks_are_merged_as_written() -> None:
    """A shell cell's output arrives in chunks that end mid-line (myst-nb's merge cut such a line
    in two): the build's merge joins them as written, stdout and stderr apart."""
    gen = _load("mergebench_docs", DOCS / "_ext" / "mergebench_docs.py")
    outs = [{"output_type": "stream", "name": "stdout", "text": "1 2 168 11134"},
            {"output_type": "stream", "name": "stdout", "text": "331355\nnext line\n"},
            {"output_type": "display_data", "data": {}},
            {"output_type": "stream", "name": "stdout", "text": "last\n"}]
    merged = gen.coalesce_streams(outs)
    assert [o["output_type"] for o in merged] == ["stream", "display_data"]
    assert merged[0]["text"] == "1 2 168 11134331355\nnext line\nlast\n"
