"""Reports of benchmark results: the paper's Table I layout in Markdown, and summary lines.

The input is the ``results`` mapping that :func:`eval.benchmark.run_benchmark` writes to
``results.json``: ``results["predictors"][name]`` holds ``B G C D Bc n_samples normalisation``
and ``ci`` (``{metric: [low, high]}``); ``results["paired"]["a - b"][metric]`` holds ``diff``,
``ci`` and ``p_a_better`` of the paired bootstrap. :func:`write_html_report` puts the tables and
the plots (embedded as base64 PNG) into one self-contained ``report.html``.
"""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from merge_env.io import Location, atomic_write_text, location

__all__ = [
    "METRIC_ROWS",
    "PAPER_TABLE_I",
    "format_paired_table",
    "format_table",
    "leaning",
    "summary_lines",
    "write_html_page",
    "write_html_report",
]

METRIC_ROWS: tuple[tuple[str, str], ...] = (
    ("B", "B (Brier)"),
    ("G", "G (ground truth part)"),
    ("C", "C (conservatism)"),
    ("D", "D (non-defensiveness)"),
    ("Bc", "B_c = D + G + C"),
)
"""Rows of the table: result key and label, in the paper's order."""

PAPER_TABLE_I: Mapping[str, Mapping[str, float]] = {
    "hmm": {"B": 0.1403, "G": 0.0710, "C": 0.0476, "D": 0.1365, "Bc": 0.2551},
    "mdn": {"B": 0.1099, "G": 0.0564, "C": 0.0493, "D": 0.1303, "Bc": 0.2361},
    "irl": {"B": 0.1821, "G": 0.1117, "C": 0.0178, "D": 0.0698, "Bc": 0.2053},
}
"""Zhan et al. (ITSC 2018), Table I: NGSIM I-80, 7,102 training and 708 test samples.

Kept exactly as printed. Note that the printed IRL column is not self-consistent: its
G + C + D = 0.1117 + 0.0178 + 0.0698 = 0.1993, while B_c is printed as 0.2053 (the HMM and
MDN columns add up to within rounding).
"""


def _fmt(x: float) -> str:
    return f"{x:.4f}"


def format_table(results: Mapping[str, Any], *, with_ci: bool = True, with_paper: bool = True) -> str:
    """Markdown table in the layout of the paper's Table I (metrics as rows).

    Args:
        results: the benchmark results mapping (see module docstring).
        with_ci: append the bootstrap confidence interval under each value.
        with_paper: add the paper's own numbers as reference columns, labelled as measured on
            NGSIM I-80 and not comparable one to one.

    Returns:
        The table, with a caption line naming N, the normalisation and the CI level.
    """
    preds: Mapping[str, Mapping[str, Any]] = results["predictors"]
    names = list(preds)
    paper = ["hmm", "mdn", "irl"] if with_paper else []
    header = ["metric", *names, *(f"paper {n.upper()}\u2020" for n in paper)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, label in METRIC_ROWS:
        cells = [label]
        for n in names:
            r = preds[n]
            cell = _fmt(r[key])
            ci = r.get("ci", {}).get(key) if with_ci else None
            if ci is not None:
                cell += f" [{_fmt(ci[0])}, {_fmt(ci[1])}]"
            cells.append(cell)
        cells += [_fmt(PAPER_TABLE_I[n][key]) for n in paper]
        lines.append("| " + " | ".join(cells) + " |")
    n_row = ["N (test samples)", *(str(preds[n]["n_samples"]) for n in names), *("708" for _ in paper)]
    lines.append("| " + " | ".join(n_row) + " |")
    first = preds[names[0]] if names else {}
    level = results.get("ci_level", 0.95)
    caption = (
        f"\nNormalisation of C and D weights: **{first.get('normalisation', 'global')}**. "
        f"Brackets: {level:.0%} bootstrap confidence intervals, resampled by case "
        f"({results.get('n_bootstrap', '?')} resamples)."
    )
    if paper:
        caption += (
            "\n\n\u2020 Reference only: the paper's Table I, measured on manually selected NGSIM "
            "I-80 merges (7,102 train / 708 test samples) with its own prototypes and "
            "implementations. Not comparable one to one with the columns measured here."
        )
    return "\n".join(lines) + "\n" + caption + "\n"


def leaning(result: Mapping[str, float]) -> str:
    """``"conservative"`` when C > D, ``"non-defensive"`` when D > C, else ``"balanced"``."""
    c, d = float(result["C"]), float(result["D"])
    if c > d:
        return "conservative"
    if d > c:
        return "non-defensive"
    return "balanced"


def summary_lines(results: Mapping[str, Any]) -> list[str]:
    """One line per predictor: its scores and whether it leans conservative or non-defensive."""
    out = []
    for name, r in results["predictors"].items():
        lean = leaning(r)
        out.append(
            f"{name:>8}: B={r['B']:.4f}  B_c={r['Bc']:.4f}  C={r['C']:.4f}  D={r['D']:.4f}  "
            f"-> leans {lean}"
            + (" (C > D)" if lean == "conservative" else " (D > C)" if lean == "non-defensive" else "")
        )
    return out


def format_paired_table(results: Mapping[str, Any]) -> str:
    """Markdown table of the paired differences: one row per pair, ``B`` and ``B_c`` columns.

    A difference whose interval excludes 0 is marked with ``*`` (the two predictors are told
    apart at the table's confidence level); negative means the first predictor scores better.
    """
    paired: Mapping[str, Mapping[str, Any]] = results.get("paired", {})
    if not paired:
        return ""
    metrics = list(next(iter(paired.values())))
    labels = dict(METRIC_ROWS)
    head = ["pair (a - b)", *(f"\u0394{labels.get(k, k).split(' ')[0]} [CI]" for k in metrics)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for pair, row in paired.items():
        cells = [pair]
        for k in metrics:
            d = row[k]
            lo, hi = d["ci"]
            star = "*" if lo > 0 or hi < 0 else ""
            cells.append(f"{d['diff']:+.4f} [{lo:+.4f}, {hi:+.4f}]{star}")
        lines.append("| " + " | ".join(cells) + " |")
    level = results.get("ci_level", 0.95)
    return (
        "## Paired differences\n\n" + "\n".join(lines) + "\n\n"
        f"Paired bootstrap by case ({results.get('n_bootstrap', '?')} resamples, {level:.0%}): each "
        "resample weights every predictor's test cases alike. Negative: a scores lower (better) "
        "than b. * the interval excludes 0.\n"
    )


_CSS = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
    "table{border-collapse:collapse;font-size:13px;margin:1em 0}"
    "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%}"
    "figure{display:inline-block;margin:0.5em;vertical-align:top}"
)


def _md_to_html(text: str) -> str:
    # imported here: markdown loads only when report.html is written
    import markdown

    return markdown.markdown(text, extensions=["tables"])


def write_html_report(
    path: str | os.PathLike[str] | Location,
    results: Mapping[str, Any],
    table_md: str,
    paired_md: str,
    stats_md: str,
    figures: Sequence[str | os.PathLike[str] | Location],
) -> Path | Location:
    """Write one self-contained HTML page: tables, paired comparisons, stats, every figure.

    Args:
        path: output file, a path or URI (written atomically, :mod:`merge_env.io`).
        results: the benchmark results mapping (for the heading and the data summary).
        table_md: :func:`format_table`'s Markdown. paired_md: :func:`format_paired_table`'s.
        stats_md: the data set's merge statistics against its reference (Markdown).
        figures: PNG files (paths or URIs) to embed, each as an ``<img>`` with a base64 data URI whose ``alt`` is
            the file name.

    Returns:
        The path written.
    """
    data = results.get("data", {})
    intro = "<p>" + html.escape(
        f"data: {data.get('source', '?')}; {data.get('n_cases', '?')} cases, "
        f"{data.get('n_train', '?')} train / {data.get('n_test', '?')} test samples "
        f"({data.get('n_test_cases', '?')} test cases); seed {results.get('seed', '?')}"
    ) + "</p>"
    body = "\n".join([
        intro, "<h2>Scores</h2>", _md_to_html(table_md), _md_to_html(paired_md) if paired_md else "",
        "<h2>Merge statistics of the data set</h2>", _md_to_html(stats_md),
    ])  # fmt: skip
    return _write_page(path, "mergebench benchmark",
                       str(results.get("benchmark", "mergebench benchmark")), body, figures)


def write_html_page(
    path: str | os.PathLike[str] | Location, title: str, markdown_text: str,
    figures: Sequence[str | os.PathLike[str] | Location],
) -> Path | Location:
    """Write one self-contained HTML page: ``markdown_text`` (tables allowed) and every figure
    (PNG files embedded as base64, each captioned by its file name), atomically; returns the path."""
    return _write_page(path, title, "", _md_to_html(markdown_text), figures)


def _write_page(
    path: str | os.PathLike[str] | Location, title: str, heading: str, body_html: str,
    figures: Sequence[str | os.PathLike[str] | Location],
) -> Path | Location:
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(heading)}</h1>" if heading else "",
        body_html,
        "<h2>Figures</h2>",
    ]
    for fig in figures:
        p = location(fig)
        b64 = base64.b64encode(p.read_bytes()).decode("ascii")
        name = html.escape(p.name)
        parts.append(
            f"<figure><img alt='{name}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{name}</figcaption></figure>"
        )
    parts.append("</body></html>\n")
    return atomic_write_text(path, "\n".join(parts))
