import gymnasium
import numpy as np
import pytest

import merge_env
from merge_env.envs.parallel_env import RampMergeParallelEnv
from merge_env.envs.policies import first_safe_gap_action
from merge_env.envs.rewards import REWARD_PRESETS, REWARD_TERMS, RewardWeights
from merge_env.envs.vector_env import EVENTS, RampMergeVectorEnv

pytestmark = pytest.mark.filterwarnings("ignore:.*RampMerge-v0 is out of date")


def _run(env_kwargs: dict, steps: int = 40) -> list[dict[str, float]]:
    env = gymnasium.make(merge_env.GYM_ENV_ID, **env_kwargs)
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
    assert w.packed().tolist() == [0.01, -0.005, -0.01, 1.0, -0.1, 2.0, -10.0, -10.0, -0.01, -5.0]
    assert REWARD_PRESETS["v1"] == w
    assert REWARD_PRESETS["v0"].packed().tolist() == [0.01, -0.005, -0.01, 1.0, -0.1, 2.0, -10.0, -10.0, 0.0, 0.0]


def test_v0_id_keeps_the_old_weights_and_dict_overrides_apply_to_them() -> None:
    assert gymnasium.make(merge_env.GYM_ENV_ID_V0).unwrapped._ep.reward_weights == REWARD_PRESETS["v0"]
    env = gymnasium.make(merge_env.GYM_ENV_ID_V0, reward_weights={"collision": -1.0})
    assert env.unwrapped._ep.reward_weights == RewardWeights(time=0.0, no_merge=0.0, collision=-1.0)
    vec = gymnasium.make_vec(merge_env.GYM_ENV_ID_V0, 2)  # as before v1: a SyncVectorEnv of v0 envs
    assert isinstance(vec, gymnasium.vector.SyncVectorEnv)
    assert all(e.unwrapped._ep.reward_weights == REWARD_PRESETS["v0"] for e in vec.envs)
    assert RampMergeParallelEnv(reward_weights="v0")._ep.reward_weights == REWARD_PRESETS["v0"]
    with pytest.raises(ValueError, match="unknown preset 'v9'"):
        RewardWeights.coerce("v9")


POLICIES = {
    "zero": lambda obs, rng: np.zeros((len(obs), 2), np.float32),
    "random": lambda obs, rng: np.stack([rng.uniform(-8, 4, len(obs)), rng.uniform(-2.5, 2.5, len(obs))], 1),
    "first_safe_gap": lambda obs, rng: first_safe_gap_action(obs),
}


def _episodes(policy: str, reward_weights: str, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Returns and outcomes (event name, or "timeout") of the first episode of ``n`` scenarios
    (seed 0) under ``policy``, through ``gymnasium.make_vec``."""
    env = gymnasium.make_vec(merge_env.GYM_ENV_ID, n, vectorization_mode="vector_entry_point",
                             reward_weights=reward_weights)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    ret, done, outcome = np.zeros(n), np.zeros(n, bool), np.full(n, "", object)
    while not done.all():
        obs, r, term, trunc, info = env.step(POLICIES[policy](obs, rng))
        ret += np.where(done, 0.0, r)
        new = (term | trunc) & ~done
        outcome[new] = [EVENTS[e] if t else "timeout" for e, t in zip(info["event"][new], term[new])]
        done |= new
    return ret, outcome


def _mean_by_outcome(weights: str) -> dict[str, float]:
    runs = [_episodes(p, weights) for p in POLICIES]
    ret = np.concatenate([r for r, _ in runs])
    out = np.concatenate([o for _, o in runs])
    return {k: float(ret[out == k].mean()) for k in np.unique(out)}


def test_returns_order_merged_above_timed_out_above_collided() -> None:
    # 100 random scenarios under a never-merging, a random and a merging policy: every outcome
    # occurs (checked), and the mean return orders them as the task does
    by = _mean_by_outcome("v1")
    assert {"merged", "timeout", "collision", "off_road"} <= set(by)
    assert by["merged"] > by["timeout"] > by["collision"]
    assert by["timeout"] > max(v for k, v in by.items() if k not in ("merged", "timeout"))
    # the defect of the v0 weights: a time-out scored more than a merge
    old = _mean_by_outcome("v0")
    assert old["timeout"] > old["merged"]


def test_never_merging_scores_well_below_merging_into_the_first_safe_gap() -> None:
    never, never_out = _episodes("zero", "v1")
    gap, gap_out = _episodes("first_safe_gap", "v1")
    assert (never_out == "timeout").all()
    assert (gap_out == "merged").mean() >= 0.9 and not (gap_out == "collision").any()
    assert gap.mean() > never.mean() + 3.0  # v1: about -1.4 against -7.5
    # v0 (no time cost, no no-merge penalty) hardly told them apart (0.63 against 0.47)
    never0, _ = _episodes("zero", "v0")
    gap0, _ = _episodes("first_safe_gap", "v0")
    assert gap0.mean() - never0.mean() < 1.0


def test_time_and_no_merge_terms_on_a_time_out() -> None:
    env = gymnasium.make(merge_env.GYM_ENV_ID, max_steps=20)
    env.reset(seed=3)
    terms = []
    while True:
        _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
        terms.append(info["reward_terms"])
        if term or trunc:
            break
    assert trunc and len(terms) == 20
    assert [t["time"] for t in terms] == [-0.01] * 20
    assert [t["no_merge"] for t in terms] == [0.0] * 19 + [-5.0]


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
