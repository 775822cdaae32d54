"""Fixtures shared by the CLI tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from merge_env.data.cases import write_cases
from merge_env.sim.simulator import simulate_cases


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """A directory holding one Parquet shard of a few simulated merges (seeds 0..7)."""
    d = tmp_path_factory.mktemp("cases")
    cases, _ = simulate_cases(range(8), preset="i80_congested")
    assert len(cases) >= 4
    write_cases(cases, d / "cases.parquet")
    return d


REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def kill_cli_when() -> Callable[..., int]:
    """``kill(args, ready, timeout_s=240)``: run ``python -m eval.cli ARGS`` (this checkout), send
    it SIGKILL as soon as ``ready()`` is true (polled every 10 ms; or when the time is up) and
    return its exit status (``-SIGKILL`` if it was still running)."""

    def kill(args: list[str], ready: Callable[[], bool], timeout_s: float = 240) -> int:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        p = subprocess.Popen([sys.executable, "-m", "eval.cli", *args], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        try:
            deadline = time.monotonic() + timeout_s
            while not ready() and p.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
        finally:
            p.wait()
        return p.returncode

    return kill
