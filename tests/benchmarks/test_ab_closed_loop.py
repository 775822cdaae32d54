"""benchmarks/ab_closed_loop.py as typed: both sides run, the table row's ratio is theirs, and a
wrong checkout is one line (no timing is asserted)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "ab_closed_loop.py"
NEEDS_TWO_CORES = pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="the script needs two cores")


@NEEDS_TWO_CORES
def test_one_checkout_against_itself_gives_a_row_with_its_ratio() -> None:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--baseline", str(ROOT), "--candidate", str(ROOT),
         "--episodes", "2", "--configs", "oracle/gap"],
        capture_output=True, text=True, timeout=600, check=True,
    ).stdout  # fmt: skip
    row = re.search(r"^\| oracle/gap \| ([\d.]+) \| ([\d.]+) \((\d+)\) \| ([\d.]+)x \|$", out, re.M)
    assert row, out
    base, cand, runs, ratio = float(row[1]), float(row[2]), int(row[3]), float(row[4])
    assert base > 0 and cand > 0 and runs >= 1
    assert ratio == pytest.approx(cand / base, abs=0.006)


def test_a_directory_that_is_no_checkout_is_refused_in_one_line(tmp_path) -> None:
    got = subprocess.run(
        [sys.executable, str(SCRIPT), "--baseline", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert got.returncode == 2
    assert "--baseline" in got.stderr and "not a mergebench checkout" in got.stderr
    assert "Traceback" not in got.stderr


@NEEDS_TWO_CORES
def test_a_side_that_fails_stops_the_other_instead_of_leaving_it_waiting(tmp_path) -> None:
    """A baseline checkout whose closed loop cannot even be imported: the candidate side, which
    would wait for the baseline to be warm forever, is stopped and the run names the side."""
    broken = tmp_path / "broken"
    (broken / "eval").mkdir(parents=True)
    (broken / "eval" / "__init__.py").write_text("")
    (broken / "eval" / "closed_loop.py").write_text("raise ImportError('no closed loop here')\n")
    got = subprocess.run(
        [sys.executable, str(SCRIPT), "--baseline", str(broken), "--candidate", str(ROOT),
         "--episodes", "1", "--configs", "oracle/gap"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert got.returncode == 1
    assert "ab_closed_loop: the baseline side failed" in got.stderr and "oracle/gap" in got.stderr


def test_a_config_that_is_not_predictor_slash_planner_is_refused(tmp_path) -> None:
    got = subprocess.run([sys.executable, str(SCRIPT), "--baseline", str(ROOT), "--configs", "gap"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert got.returncode == 2 and "expected PREDICTOR/PLANNER" in got.stderr
