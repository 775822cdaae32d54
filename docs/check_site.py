"""Checks a built docs site as a reader would meet it (run by ``make docs`` after the build).

- every internal link (``href``/``src`` to a local file, with its ``#anchor``) resolves;
- the environment pages show their images, and every image file exists;
- the executed tutorials carry their outputs (text and at least one image each);
- the results page holds the benchmark table and its plots;
- every Python code block was executed by the build: a myst-nb code cell, or a ``>>>`` example
  run by the build's doctest runner (``docs/_ext/mergebench_docs.py``); a block left as plain text
  fails, and so does an executed block whose output is a traceback;
- no Markdown table is shown as text (printed by a cell, or a Markdown output rendered without
  tables) instead of as a table;
- no preformatted line is wider than :data:`PRE_WIDTH` characters (the width of furo's content
  column at its code font size: wider lines are cut off or scroll);
- no page loads a script or a stylesheet from another site (the site reads offline: math is
  rendered by the local MathJax copy);
- every "section N" or "DESIGN.md N" reference to the design document is a link;
- no page shows a path of the machine that built it.

Exits 1 with one line per problem. Viewcode's source pages (``_modules/``) are not checked for
width or references, nor are the scripts of ``examples/`` that the examples page includes as
they are (class ``mb-source``): they show the repository's code, at its 100 columns.
"""

from __future__ import annotations

import ast
import re
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

PRE_WIDTH = 88
"""Widest line of a ``<pre>`` block, in characters."""

# a design-document reference that a reader should be able to follow: "section 4a", "DESIGN.md 4a"
SECTION_REF = re.compile(r"\bsections? \d+[a-z]?\b|DESIGN\.md,? \d+[a-z]?\b")
PYTHON_LANGS = ("python", "python3", "ipython3", "pycon", "default")
TABLE_AS_TEXT = re.compile(r"\|\s*:?(?:-{3,}|\u2014)+:?\s*\|")
"""The rule row of a Markdown table (``|---|``; "---" typeset as an em dash in a paragraph), seen
in a page's text or an output block."""
_VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source",
         "track", "wbr"}


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.links: list[str] = []
        self.images: list[str] = []
        self.ids: set[str] = set()
        self.outputs = 0
        self.tracebacks = 0
        self.external: list[str] = []
        # (language, executed?, text) of every highlighted code block but repository sources
        self.blocks: list[tuple[str, bool, str]] = []
        self.unlinked_refs: list[str] = []
        self.text: list[str] = []
        self._stack: list[tuple[str, str]] = []  # (tag, class) of the open elements
        self._pre: list[str] | None = None
        self._pre_lang = ""
        self._pre_executed = False
        self._pre_source = False

    def _inside(self, tag: str = "", cls: str = "") -> bool:
        return any((not tag or t == tag) and (not cls or cls in c.split()) for t, c in self._stack)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if "id" in a:
            self.ids.add(a["id"])
        cls = a.get("class", "")
        if tag == "a" and "href" in a:
            self.links.append(a["href"])
        if tag == "img" and "src" in a:
            self.images.append(a["src"])
        if tag == "script" and _is_external(a.get("src", "")):
            self.external.append(a["src"])
        if tag == "link" and "stylesheet" in a.get("rel", "") and _is_external(a.get("href", "")):
            self.external.append(a["href"])
        if "cell_output" in cls.split():
            self.outputs += 1
        if "traceback" in cls.split() or "highlight-ipythontb" in cls.split():
            self.tracebacks += 1
        if tag == "pre":
            self._pre = []
            lang = next((c[len("highlight-"):] for _, cl in reversed(self._stack)
                         for c in cl.split() if c.startswith("highlight-")), "")
            self._pre_lang = lang
            self._pre_executed = self._inside(cls="cell_input") or self._inside(cls="mb-executed")
            self._pre_source = self._inside(cls="mb-source")
        if tag not in _VOID:
            self._stack.append((tag, cls))

    def handle_endtag(self, tag: str) -> None:
        if tag == "pre" and self._pre is not None:
            if not self._pre_source:
                self.blocks.append((self._pre_lang, self._pre_executed, "".join(self._pre)))
            self._pre = None
        while self._stack:
            t, _ = self._stack.pop()
            if t == tag:
                break

    def handle_data(self, data: str) -> None:
        if self._pre is not None:
            self._pre.append(data)
            return
        if self._inside("script") or self._inside("style"):
            return
        self.text.append(data)
        if not self._inside("a"):
            self.unlinked_refs += [m.group(0) for m in SECTION_REF.finditer(data)]


def _is_external(url: str) -> bool:
    return bool(urlsplit(url).scheme in ("http", "https") or url.startswith("//"))


def _looks_like_python(lang: str, text: str) -> bool:
    """Whether a code block is Python a reader would run (not a formula or a directory tree)."""
    if lang not in PYTHON_LANGS:
        return False
    if lang != "default":
        return True
    try:
        ast.parse(text)
    except SyntaxError:
        return False
    return "import " in text


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def check_page(rel: str, page: _Page, build_paths: tuple[str, ...] = ()) -> list[str]:
    """Problems of one parsed page ``rel`` that need no other page: code, width, scripts, refs."""
    problems: list[str] = []
    if page.tracebacks:
        problems.append(f"{rel}: a code block raised ({page.tracebacks} traceback(s) shown)")
    if TABLE_AS_TEXT.search("".join(page.text)) or any(
            not executed and TABLE_AS_TEXT.search(text) for _, executed, text in page.blocks):
        problems.append(f"{rel}: a Markdown table shown as text, not as a table")
    for lang, executed, text in page.blocks:
        first = text.strip().splitlines()[0] if text.strip() else ""
        if not executed and _looks_like_python(lang, text):
            problems.append(f"{rel}: Python code block not executed by the build: {first[:60]!r}")
        for line in text.splitlines():
            if len(line) > PRE_WIDTH:
                problems.append(f"{rel}: preformatted line of {len(line)} > {PRE_WIDTH} "
                                f"characters: {line[:50]!r}...")
                break
    for url in page.external:
        problems.append(f"{rel}: loads {url} from another site")
    for ref in sorted(set(page.unlinked_refs)):
        problems.append(f"{rel}: unlinked reference {ref!r}")
    shown = "".join(page.text) + "".join(t for _, _, t in page.blocks)
    for path in build_paths:
        if path in shown:
            problems.append(f"{rel}: shows the build machine's path {path}")
    return problems


def check(site: Path, build_paths: tuple[str, ...] = ()) -> list[str]:
    """Problems found in the built site ``site`` (empty when it is fine); ``build_paths``: paths of
    the building machine that no page may show (the repository root, the Python prefix)."""
    problems: list[str] = []
    pages = {p: _parse(p) for p in site.rglob("*.html") if "_modules" not in p.parts}
    for path, page in pages.items():
        problems += check_page(str(path.relative_to(site)), page, build_paths)
        for href in page.links + page.images:
            parts = urlsplit(href)
            if parts.scheme or href.startswith(("mailto:", "data:", "//")):
                continue
            target = (path.parent / unquote(parts.path)).resolve() if parts.path else path
            if not target.exists():
                problems.append(f"{path.relative_to(site)}: broken link {href}")
                continue
            if parts.fragment and target.suffix == ".html" and target in pages:
                if parts.fragment not in pages[target].ids:
                    problems.append(f"{path.relative_to(site)}: missing anchor {href}")
    for path in site.rglob("*.html"):  # source pages load scripts too
        if "_modules" in path.parts:
            problems += [f"{path.relative_to(site)}: loads {u} from another site"
                         for u in _parse(path).external]

    def need(rel: str, what: str, ok: bool) -> None:
        if not ok:
            problems.append(f"{rel}: {what}")

    for rel in ("environments/index.html", "environments/parallel.html", "index.html"):
        p = site / rel
        need(rel, "page missing", p.exists())
        if p.exists():
            need(rel, "no image", bool(pages[p].images))
    for rel in ("_generated/tutorials/walkthrough.html", "_generated/tutorials/closed_loop.html"):
        p = site / rel
        need(rel, "page missing", p.exists())
        if p.exists():
            need(rel, "no executed cell outputs", pages[p].outputs >= 3)
            shown = [s for s in pages[p].images if not s.startswith("_static")]
            need(rel, "fewer than 2 output images", len(shown) >= 2)
            text = p.read_text(encoding="utf-8")
            need(rel, "a figure printed as text instead of shown", "&lt;Figure size" not in text)
    res = site / "_generated/results.html"
    need("results", "page missing", res.exists())
    if res.exists():
        text = res.read_text(encoding="utf-8")
        need("results", "no benchmark table", "B (Brier)" in text and "<table" in text)
        need("results", "no plots", len(re.findall(r"data:image/png;base64", text)) >= 3)
    cli = site / "_generated/cli.html"
    need("cli", "page missing", cli.exists())
    return problems


def main(argv: list[str]) -> int:
    """Command-line entry: ``python docs/check_site.py docs/_build/html``."""
    site = Path(argv[1] if len(argv) > 1 else "docs/_build/html")
    problems = check(site, (str(Path(__file__).resolve().parents[1]), sys.prefix))
    for line in problems:
        print(f"check_site: {line}", file=sys.stderr)
    n = len(list(site.rglob("*.html")))
    print(f"check_site: {n} pages, {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
