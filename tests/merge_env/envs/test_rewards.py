import gymnasium
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the Gymnasium id)
from merge_env.envs.parallel_env import RampMergeParallelEnv
from merge_env.envs.rewards import REWARD_TERMS, RewardWeights
from merge_env.envs.vector_env import RampMergeVectorEnv


def _run(env_kwargs: dict, steps: int = 40) -> list[dict[str, float]]:
    env = gymnasium.make("mergebench/RampMerge-v0", **env_kwargs)
    env.reset(seed=3)
    out = []
    for _ in range(steps):
        _, r, term, trunc, info = env.step(np.array([0.5, 0.0], np.float32))
        out.append({"r": r, **info["reward_terms"]})
        if term or trunc:
            break
    return out


def test_weights_scale_terms_through_gymnasium_make() -> None:
    base = _run({})
    w = {"progress": 0.02, "comfort": 0.0, "collision": -1.0}
    scaled = _run({"reward_weights": w})
    assert len(base) == len(scaled)
    for b, s in zip(base, scaled):
        assert s["progress"] == pytest.approx(2.0 * b["progress"], rel=1e-12)
        assert s["comfort"] == 0.0
        assert s["r"] == pytest.approx(sum(s[k] for k in REWARD_TERMS), abs=1e-12)
    assert any(b["progress"] != 0.0 for b in base)


def test_default_weights_are_the_env_card() -> None:
    w = RewardWeights()
    assert w.packed().tolist() == [0.01, -0.005, -0.01, 1.0, -0.1, 2.0, -10.0, -10.0]


def test_bad_weights_rejected() -> None:
    with pytest.raises(ValueError, match="unknown key"):
        RampMergeParallelEnv(reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="finite"):
        RewardWeights(progress=float("nan"))


def test_vector_env_uses_the_weights() -> None:
    acts = np.tile([0.5, 0.0], (8, 1))
    runs = []
    for w in (None, RewardWeights(progress=0.03)):
        env = RampMergeVectorEnv(8, reward_weights=w)
        env.reset(seed=1)
        _, _, _, _, info = env.step(acts)
        runs.append(info["reward_terms"]["progress"])
    np.testing.assert_allclose(runs[1], 3.0 * runs[0], rtol=1e-12)
