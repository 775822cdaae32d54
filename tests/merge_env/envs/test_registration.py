"""The Gymnasium ids as users meet them: ``gymnasium.make`` / ``make_vec`` of v1 and v0, the
package-level exports, and one seed giving one scenario in the single and the vector env."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import merge_env
from merge_env import RampMergeVectorEnv
from merge_env.envs.gym_env import RampMergeEnv, RampMergeEnvV0
from merge_env.envs.parallel_env import RampMergeParallelEnv
from merge_env.envs.seeding import episode_sequences, legacy_scenario_seed
from merge_env.sim.simulator import sample_scenarios

pytestmark = pytest.mark.filterwarnings("ignore:.*RampMerge-v0 is out of date")


def test_ids_and_exports() -> None:
    assert merge_env.GYM_ENV_ID == "mergebench/RampMerge-v1"
    assert isinstance(gymnasium.make(merge_env.GYM_ENV_ID).unwrapped, RampMergeEnv)
    assert type(gymnasium.make(merge_env.GYM_ENV_ID_V0).unwrapped) is RampMergeEnvV0
    assert RampMergeVectorEnv.__module__ == "merge_env.envs.vector_env"
    assert "RampMergeVectorEnv" in merge_env.__all__


def test_make_vec_gives_the_native_vector_env() -> None:
    envs = gymnasium.make_vec(merge_env.GYM_ENV_ID, 4, vectorization_mode="vector_entry_point",
                              max_steps=50, preset="us101_moderate")
    assert isinstance(envs, RampMergeVectorEnv)
    assert (envs.num_envs, envs.max_steps, envs.preset.name) == (4, 50, "us101_moderate")
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (4, 35)
    # the default vectorization of an id with a vector entry point is the same
    assert isinstance(gymnasium.make_vec(merge_env.GYM_ENV_ID, 2), RampMergeVectorEnv)
    with pytest.raises(ValueError, match=r"argument\(s\) \['meta_actions'\] not supported by the vector env"):
        gymnasium.make_vec(merge_env.GYM_ENV_ID, 2, vectorization_mode="vector_entry_point",
                           meta_actions=True)


def test_one_seed_one_scenario_in_the_single_and_the_vector_env() -> None:
    single = gymnasium.make(merge_env.GYM_ENV_ID)
    vec = RampMergeVectorEnv(1)
    obs, _ = single.reset(seed=3)
    vobs, _ = vec.reset(seed=3)
    np.testing.assert_array_equal(obs, vobs[0])
    rng = np.random.default_rng(0)
    for _ in range(60):  # the same trajectory under the same actions while the episode lasts
        act = rng.uniform([-2.0, -0.5], [1.0, 0.5]).astype(np.float32)
        obs, r, term, trunc, _ = single.step(act)
        vobs, vr, vterm, vtrunc, _ = vec.step(act[None])
        np.testing.assert_array_equal(obs, vobs[0])
        assert r == vr[0] and term == vterm[0] and trunc == vtrunc[0]
        if term or trunc:
            break
    # the parallel env starts the same scenario
    pobs, _ = RampMergeParallelEnv().reset(seed=3)
    np.testing.assert_array_equal(pobs["host"], single.reset(seed=3)[0])


def test_v0_keeps_its_scenario_of_a_seed() -> None:
    old = gymnasium.make(merge_env.GYM_ENV_ID_V0)
    obs, _ = old.reset(seed=3)
    s_scn, _ = episode_sequences(3)
    sim, _, _ = sample_scenarios([legacy_scenario_seed(s_scn)])
    np.testing.assert_array_equal(old.unwrapped.sim_state.scene.x, sim.scene.x)
    new, _ = gymnasium.make(merge_env.GYM_ENV_ID).reset(seed=3)
    assert not np.array_equal(obs, new)
