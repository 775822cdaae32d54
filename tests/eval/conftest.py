"""Fixtures shared by the CLI and closed-loop tests."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from merge_env.data.cases import write_cases
from merge_env.samples import DEFAULT_PATTERNS
from merge_env.sim.simulator import simulate_cases
from predictors.base import ReactionPredictor


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """A directory holding one Parquet shard of a few simulated merges (seeds 0..7)."""
    d = tmp_path_factory.mktemp("cases")
    cases, _ = simulate_cases(range(8), preset="i80_congested")
    assert len(cases) >= 4
    write_cases(cases, d / "cases.parquet")
    return d


REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def reference_world() -> type:
    """The class ``ReferenceWorld`` of ``tests/eval/reference_world.py``: one simulate-mode
    episode written directly on ``sim_step`` and ``branch``, the independent reference of the
    episode engine and of :class:`eval.worlds.SimWorld`."""
    spec = importlib.util.spec_from_file_location("eval_reference_world",
                                                  Path(__file__).with_name("reference_world.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.ReferenceWorld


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


class ConstantPattern(ReactionPredictor):
    """Test predictor: all probability on one pattern, whatever the query."""

    kind = "test_constant"

    def __init__(self, pattern: int = 0) -> None:
        self.pattern = pattern

    def _fit(self, train) -> None:  # pragma: no cover - never trained
        pass

    def _predict_log_scores(self, queries):
        s = np.full((queries.n_samples, queries.n_patterns), -np.inf)
        s[:, self.pattern] = 0.0
        return s


@pytest.fixture
def constant() -> Callable[[int], ConstantPattern]:
    """A fitted :class:`ConstantPattern` for a pattern index (the closed-loop tests' scripted
    predictions)."""

    def make(pattern: int) -> ConstantPattern:
        p = ConstantPattern(pattern)
        p.pattern_names_ = DEFAULT_PATTERNS
        p.n_patterns_ = len(DEFAULT_PATTERNS)
        return p

    return make
