"""``mergebench closed-loop --resume`` after a SIGKILL in the middle of a run (issue 14)."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pandas as pd
from pandas.testing import assert_frame_equal

from eval.cli import main

REPO = Path(__file__).resolve().parents[2]
EPISODES = 10
ARGS = ["closed-loop", "--planner", "gap", "risk", "--predictor", "cv", "--episodes", str(EPISODES),
        "--train-cases", "4", "--seed", "3", "--no-progress"]  # fmt: skip
TOTAL = 2 * EPISODES  # planners x predictors x episodes


def n_episode_records(log: Path) -> int:
    return log.read_bytes().count(b'"record":"episode"') if log.exists() else 0


def test_resume_after_sigkill_gives_the_uninterrupted_outputs(tmp_path, capsys, kill_cli_when):
    ref, run = tmp_path / "ref", tmp_path / "run"
    assert main([*ARGS, "--out", str(ref)]) == 0
    capsys.readouterr()

    log = run / "decisions.jsonl"
    rc = kill_cli_when([*ARGS, "--out", str(run)], lambda: n_episode_records(log) >= 4)
    assert rc == -signal.SIGKILL
    done = n_episode_records(log)
    assert 4 <= done < TOTAL, f"killed after {done} of {TOTAL} episodes"
    assert not (run / "summary.json").exists()

    # the same command without --resume is refused before any training, pointing at --resume
    assert main([*ARGS, "--out", str(run)]) == 2
    cap = capsys.readouterr()
    assert "continue that run with --resume" in cap.err and "trained" not in cap.out
    # other settings are refused, naming what differs
    assert main([*ARGS[:-2], "4", "--no-progress", "--out", str(run), "--resume"]) == 2
    assert "other settings (seed differ)" in capsys.readouterr().err

    assert main([*ARGS, "--out", str(run), "--resume"]) == 0
    capsys.readouterr()
    assert json.loads((run / "summary.json").read_text()) == json.loads((ref / "summary.json").read_text())
    assert (run / "summary.json").read_bytes() == (ref / "summary.json").read_bytes()
    assert (run / "decisions.jsonl").read_bytes() == (ref / "decisions.jsonl").read_bytes()
    for name in ("episodes.parquet", "decisions.parquet"):
        assert_frame_equal(pd.read_parquet(run / name), pd.read_parquet(ref / name))
    # resuming a finished run runs nothing more and keeps the outputs
    assert main([*ARGS, "--out", str(run), "--resume"]) == 0
    assert (run / "decisions.jsonl").read_bytes() == (ref / "decisions.jsonl").read_bytes()
