"""examples/critical_plan_choice.py: fixed plans and the oracle reference on the critical task
(tiny budget)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location(
        "critical_plan_choice", ROOT / "examples" / "critical_plan_choice.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fixed_plan_and_oracle_lines(tmp_path, capsys) -> None:
    mod = _example()
    assert mod.main(["--episodes", "2", "--plans", "merge_ahead", "--out", str(tmp_path / "run")]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    f = re.fullmatch(r"fixed merge_ahead +merged without collision +(\d+\.\d)%  \(((?:\w+ \d+(?:, )?)+)\)",
                     lines[0])
    assert f, lines
    counts = {k: int(v) for k, v in (item.split() for item in f.group(2).split(", "))}
    assert sum(counts.values()) == 2
    assert float(f.group(1)) == round(100 * counts.get("merged", 0) / 2, 1)
    assert counts == dict(mod.fixed_plan_outcomes("merge_ahead", 2))
    m = re.fullmatch(r"risk \+ oracle +merged without collision +(\d+\.\d)%  \(2 episodes\)", lines[1])
    assert m, lines
    ep = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    assert len(ep) == 2 and float(m.group(1)) == round(100 * (ep["merged"] & ~ep["collision"]).mean(), 1)
