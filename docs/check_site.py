"""Checks a built docs site as a reader would meet it (run by ``make docs`` after the build).

- every internal link (``href``/``src`` to a local file, with its ``#anchor``) resolves;
- the environment pages show their images, and every image file exists;
- the executed tutorials carry their outputs (text and at least one image each);
- the results page holds the benchmark table and its plots.

Exits 1 with one line per problem.
"""

from __future__ import annotations

import re
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.images: list[str] = []
        self.ids: set[str] = set()
        self.outputs = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "a" and "href" in a:
            self.links.append(a["href"])
        if tag == "img" and "src" in a:
            self.images.append(a["src"])
        if "cell_output" in a.get("class", ""):
            self.outputs += 1


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def check(site: Path) -> list[str]:
    """Problems found in the built site ``site`` (empty when it is fine)."""
    problems: list[str] = []
    pages = {p: _parse(p) for p in site.rglob("*.html") if "_modules" not in p.parts}
    for path, page in pages.items():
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
    problems = check(site)
    for line in problems:
        print(f"check_site: {line}", file=sys.stderr)
    n = len(list(site.rglob("*.html")))
    print(f"check_site: {n} pages, {len(problems)} problems")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
