"""``mergebench closed-loop --batch N``: episodes run N at a time in one batched engine, the
outputs the same for every N; a bad N is one line and exit 2 (issue 21, throughput)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ARGS = ["closed-loop", "--planner", "gap", "risk_bounded", "--predictor", "oracle", "--episodes", "4",
        "--seed", "2", "--no-progress"]  # fmt: skip


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], env=env, text=True,
                          capture_output=True, timeout=300)  # fmt: skip


def test_batch_never_changes_the_outputs(tmp_path: Path) -> None:
    outs = {}
    for n in ("1", "3"):
        out = tmp_path / f"b{n}"
        p = cli(*ARGS, "--batch", n, "--out", str(out))
        assert p.returncode == 0, p.stderr
        outs[n] = out
    for name in ("decisions.jsonl", "summary.json", "paired.json", "decisions.parquet", "episodes.parquet"):
        assert (outs["1"] / name).read_bytes() == (outs["3"] / name).read_bytes(), name
    # 8 episode records (2 planners x 4 episodes), in episode-major order
    lines = (outs["3"] / "decisions.jsonl").read_text().splitlines()
    assert sum('"record":"episode"' in line for line in lines) == 8


def test_bad_batch_is_one_line_and_exit_2(tmp_path: Path) -> None:
    for bad in ("0", "257"):
        p = cli(*ARGS, "--batch", bad, "--out", str(tmp_path / bad))
        assert p.returncode == 2
        assert p.stderr.strip() == f"mergebench closed-loop: error: --batch: must be an integer in [1, 256], got {bad}"
        assert not (tmp_path / bad).exists()
