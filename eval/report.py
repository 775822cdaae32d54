"""Reports of benchmark results: the paper's Table I layout in Markdown, and summary lines.

The input is the ``results`` mapping that :func:`eval.benchmark.run_benchmark` writes to
``results.json``: ``results["predictors"][name]`` holds ``B G C D Bc n_samples normalisation``
and ``ci`` (``{metric: [low, high]}``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["METRIC_ROWS", "PAPER_TABLE_I", "format_table", "leaning", "summary_lines"]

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
