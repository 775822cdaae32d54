"""Fixtures shared by the CLI tests."""

from __future__ import annotations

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
