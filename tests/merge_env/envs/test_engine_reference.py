"""The single envs on the episode engine (issue 27): their episodes equal, bit for bit, the ones
the envs' former engine (``MergeEpisode`` stepping ``sim_step`` itself) gave, stored in
``data/merge_episode_reference.npz`` by ``tools/make_engine_reference.py`` (simulate mode with and
without actuation noise; replays where logged vehicles hand over)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from merge_env import RampMergeParallelEnv

ROOT = Path(__file__).resolve().parents[3]
DATA = Path(__file__).parent / "data" / "merge_episode_reference.npz"


def _maker():
    spec = importlib.util.spec_from_file_location("make_engine_reference", ROOT / "tools" / "make_engine_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


MAKER = _maker()


@pytest.fixture(scope="module")
def reference():
    return dict(np.load(DATA))


@pytest.fixture(scope="module")
def cases():
    return MAKER.cases()


@pytest.mark.parametrize("name", list(MAKER.runs()))
def test_episode_equals_the_former_engines(name, reference, cases):
    got = MAKER.run(name, MAKER.runs()[name], cases)
    assert set(got) == {k for k in reference if k.startswith(f"{name}.")}
    for key, want in reference.items():
        if key.startswith(f"{name}."):
            assert got[key].shape == want.shape, key
            assert np.array_equal(got[key], want), key


def test_the_replays_hand_over_and_the_simulations_run(reference):
    # what the comparison above covers: logged followers of the braking agents handed over
    for name in ("replay_c0", "replay_noise_c1"):
        assert reference[f"{name}.released"][5] and reference[f"{name}.state"].shape[0] == MAKER.STEPS + 1
    assert reference["sim_s3.state"].shape[0] > 20 and reference["sim_noise_s5.state"].shape[0] > 20


def test_the_env_runs_on_the_engine():
    env = RampMergeParallelEnv()
    env.reset(seed=2)
    eng = env._ep.engine
    assert eng.ids == [0] and not eng.handed_over(0)
    env.step({"host": np.zeros(2, np.float32), "target": np.zeros(1, np.float32)})
    assert eng.step_of(0) == 1 and env.sim_state is eng.live_state(0)  # the engine's own state, no copy
