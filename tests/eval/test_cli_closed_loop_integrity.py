"""Integrity of ``mergebench closed-loop`` runs (issue 21): the run lock, ``--resume`` checking
every record of the log against the run, and failed starts that leave nothing behind."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eval.cli import main

REPO = Path(__file__).resolve().parents[2]
ARGS = ["closed-loop", "--planner", "gap", "--predictor", "oracle", "--seed", "1", "--no-progress"]


def cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], env=env, text=True,
                          capture_output=True, timeout=timeout, **kw)  # fmt: skip


def test_resume_beside_a_running_run_is_refused_with_one_line(tmp_path):
    out = tmp_path / "run"
    args = [*ARGS, "--episodes", "400", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    first = subprocess.Popen([sys.executable, "-m", "eval.cli", *args], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    log = out / "decisions.jsonl"
    try:
        deadline = time.monotonic() + 120
        while first.poll() is None and time.monotonic() < deadline and (
                not log.exists() or b'"record":"episode"' not in log.read_bytes()):
            time.sleep(0.05)
        assert first.poll() is None, "the first run ended before the test could start the second"
        r = cli(*args, "--resume", timeout=60)  # the old code ran every episode a second time
        assert r.returncode == 2, r.stderr[-2000:]
        assert r.stderr.strip().splitlines() == [
            f"mergebench closed-loop: error: {out}: another closed-loop run (or its workers) is "
            "writing here; wait for it to end or use another --out directory"
        ]
        assert first.poll() is None  # the running run goes on
    finally:
        first.kill()
        first.wait()


def _episode_blocks(log: Path) -> tuple[str, list[list[str]]]:
    """The run record line and the lines of each episode (its decisions, then its record)."""
    lines = log.read_text().splitlines()
    blocks, cur = [], []
    for line in lines[1:]:
        cur.append(line)
        if json.loads(line)["record"] == "episode":
            blocks.append(cur)
            cur = []
    assert not cur
    return lines[0], blocks


def _write(log: Path, run: str, blocks: list[list[str]]) -> None:
    log.write_text("\n".join([run, *(line for b in blocks for line in b)]) + "\n")


def _edit(line: str, **changes) -> str:
    return json.dumps({**json.loads(line), **changes}, separators=(",", ":"))


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cl") / "run"
    assert main([*ARGS, "--episodes", "3", "--out", str(out)]) == 0
    run, blocks = _episode_blocks(out / "decisions.jsonl")
    assert len(blocks) == 3 and all(len(b) >= 2 for b in blocks)
    return out, run, blocks


def test_resume_refuses_duplicated_forged_and_out_of_order_records(finished_run, tmp_path, capsys):
    out, run, blocks = finished_run
    capsys.readouterr()
    d = tmp_path / "run"

    def resume_fails_at(edited: list[list[str]], line: int, why: str) -> None:
        d.mkdir(exist_ok=True)
        _write(d / "decisions.jsonl", run, edited)
        before = (d / "decisions.jsonl").read_bytes()
        assert main([*ARGS, "--episodes", "3", "--out", str(d), "--resume"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"decisions.jsonl', line {line}: " in err[0] and why in err[0], err
        assert (d / "decisions.jsonl").read_bytes() == before  # nothing cut or appended
        assert not (d / "summary.json").exists()

    n0, n1 = len(blocks[0]), len(blocks[1])
    # episode 0 pasted again after episode 1 (the old code kept both, and counted it twice)
    resume_fails_at([blocks[0], blocks[1], blocks[0]], 2 + n0 + n1, "repeats episode 0, completed on line")
    # episodes 1 and 2 swapped
    resume_fails_at([blocks[0], blocks[2], blocks[1]], 2 + n0, "where the run logs episode 1")
    # an episode record of another run (its episode number edited)
    forged = [*blocks[1][:-1], _edit(blocks[1][-1], episode=7)]
    resume_fails_at([blocks[0], forged], 1 + n0 + n1, "episode 7")
    # a decision record whose chosen plan was edited to a name it does not have
    edited = [_edit(blocks[0][0], chosen_name="teleport"), *blocks[0][1:]]
    resume_fails_at([edited, blocks[1]], 2, "its chosen plan is not one of its plans")
    # a decision removed from an episode
    resume_fails_at([[*blocks[0][:-2], blocks[0][-1]], blocks[1]], n0, "disagree with the")
    # consistent edits: an episode's outcome, a decision's numbers (caught by the episode digest)
    ep0 = json.loads(blocks[0][-1])
    edited = [*blocks[0][:-1], _edit(blocks[0][-1], collision=not ep0["collision"])]
    resume_fails_at([edited, blocks[1]], 1 + n0, "its log_sha256 does not match the log up to it")
    edited = [*blocks[1][:-2], _edit(blocks[1][-2], C=0.5), blocks[1][-1]]
    resume_fails_at([blocks[0], edited], 1 + n0 + n1, "its log_sha256 does not match")
    spaced = [blocks[1][0].replace('{"record"', '{ "record"', 1), *blocks[1][1:]]  # same JSON
    resume_fails_at([blocks[0], spaced], 1 + n0 + n1, "its log_sha256 does not match")
    # the same log, untouched, resumes and ends like the uninterrupted run
    _write(d / "decisions.jsonl", run, blocks[:2])
    assert main([*ARGS, "--episodes", "3", "--out", str(d), "--resume"]) == 0
    assert (d / "decisions.jsonl").read_bytes() == (out / "decisions.jsonl").read_bytes()


def test_a_bad_seed_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "cl"
    assert main([*ARGS[:-3], "--seed", "-1", "--no-progress", "--episodes", "1", "--out", str(out)]) == 2
    assert "--seed: must be an integer in [0, 4294967295], got -1" in capsys.readouterr().err
    assert not out.exists()  # the old code left a decisions.jsonl that refused the rerun
    assert main([*ARGS, "--episodes", "1", "--out", str(out)]) == 0


def _file_size_limit(n_bytes: int):
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, resource.RLIM_INFINITY))

    return limit


def test_a_run_that_cannot_write_its_log_leaves_nothing_that_blocks_a_rerun(tmp_path):
    out = tmp_path / "cl"
    args = [*ARGS, "--episodes", "1", "--out", str(out)]
    # a full disk: no file may grow past 300 bytes (the run record is longer)
    r = cli(*args, preexec_fn=_file_size_limit(300))
    assert r.returncode == 2, r.stderr[-2000:]
    (line,) = r.stderr.strip().splitlines()  # the CLI's one wording of OS errors
    assert line.startswith("mergebench closed-loop: error: ") and str(out) in line
    assert line.endswith("[EFBIG]")
    assert not (out / "decisions.jsonl").exists()
    for extra in ([], ["--resume"]):  # neither a rerun nor --resume is blocked
        r = cli(*args, *extra)
        assert r.returncode == 0, r.stderr[-2000:]
        (out / "decisions.jsonl").unlink()
