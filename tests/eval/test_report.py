import pytest

from eval.report import PAPER_TABLE_I, format_table, leaning, summary_lines


def _results():
    return {
        "predictors": {
            "a": {"B": 0.1, "G": 0.05, "C": 0.03, "D": 0.01, "Bc": 0.09, "n_samples": 10,
                  "normalisation": "global", "ci": {k: [0.0, 1.0] for k in ("B", "G", "C", "D", "Bc")}},
            "b": {"B": 0.2, "G": 0.1, "C": 0.01, "D": 0.04, "Bc": 0.15, "n_samples": 10,
                  "normalisation": "global"},
        },
        "n_bootstrap": 100,
        "ci_level": 0.9,
    }


def test_table_layout():
    t = format_table(_results())
    rows = [r for r in t.splitlines() if r.startswith("|")]
    assert rows[0] == "| metric | a | b | paper HMM\u2020 | paper MDN\u2020 | paper IRL\u2020 |"
    assert rows[2].startswith("| B (Brier) | 0.1000 [0.0000, 1.0000] | 0.2000 | 0.1403 | 0.1099 | 0.1821 |")
    assert rows[-1] == "| N (test samples) | 10 | 10 | 708 | 708 | 708 |"
    assert "90% bootstrap" in t and "**global**" in t
    no_paper = format_table(_results(), with_paper=False, with_ci=False)
    assert "paper" not in no_paper.split("\n")[0] and "[" not in no_paper.split("\n")[2]


def test_paper_numbers_as_printed():
    # HMM and MDN satisfy B_c = D + G + C to the printed precision; the paper's IRL column
    # does not (0.1117 + 0.0178 + 0.0698 = 0.1993, printed 0.2053): kept as printed, noted
    for name in ("hmm", "mdn"):
        r = PAPER_TABLE_I[name]
        assert r["Bc"] == pytest.approx(r["D"] + r["G"] + r["C"], abs=2e-4)
    irl = PAPER_TABLE_I["irl"]
    assert irl["Bc"] - (irl["D"] + irl["G"] + irl["C"]) == pytest.approx(0.0060, abs=1e-9)


def test_leaning_and_summary():
    assert leaning({"C": 0.03, "D": 0.01}) == "conservative"
    assert leaning({"C": 0.01, "D": 0.04}) == "non-defensive"
    assert leaning({"C": 0.02, "D": 0.02}) == "balanced"
    lines = summary_lines(_results())
    assert "leans conservative (C > D)" in lines[0] and "leans non-defensive (D > C)" in lines[1]


def test_paired_table_marks_separated_pairs():
    from eval.report import format_paired_table

    res = {"n_bootstrap": 10, "ci_level": 0.95, "paired": {
        "a - b": {"B": {"diff": -0.02, "ci": [-0.03, -0.01], "p_a_better": 1.0},
                  "Bc": {"diff": 0.001, "ci": [-0.004, 0.006], "p_a_better": 0.4}}}}
    md = format_paired_table(res)
    assert "| a - b | -0.0200 [-0.0300, -0.0100]* | +0.0010 [-0.0040, +0.0060] |" in md
    assert format_paired_table({"predictors": {}}) == ""
