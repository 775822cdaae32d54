import sys
import types

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    state_test,
)
from pettingzoo.utils.conversions import parallel_to_aec

import merge_env
from merge_env.envs import parallel_env as parallel_env_module
from merge_env.envs.gym_env import RampMergeEnv
from merge_env.envs.parallel_env import OBS_DIM, EnvConfig, RampMergeParallelEnv
from merge_env.sim.simulator import simulate_case


@pytest.fixture(scope="module")
def case():
    for seed in range(20):
        c, reason = simulate_case(seed)
        if reason == "ok":
            return c
    raise AssertionError("no simulated case")


def _logged_actions(case, k):
    h, t = case.host, case.target
    return {"host": np.array([h.a[k + 1], (h.y[k + 1] - h.y[k]) / case.dt]),
            "target": np.array([t.a[k + 1]])}


def test_pettingzoo_api_tests():
    parallel_api_test(merge_env.RampMergeParallelEnv(), num_cycles=150)
    parallel_seed_test(lambda: RampMergeParallelEnv(), num_cycles=100)
    api_test(parallel_to_aec(RampMergeParallelEnv()), num_cycles=100)


def test_pettingzoo_state_and_max_cycles_tests():
    state_test(parallel_env_module.env(), parallel_env_module.parallel_env(), num_cycles=60)
    max_cycles_test(parallel_env_module)  # the module's env() / parallel_env(max_cycles=...)


def test_state_space_follows_the_replayed_case(case):
    env = RampMergeParallelEnv(mode="replay", case=case)
    n_veh = 3 + len(case.others)
    assert env.state_space.shape == (4 * n_veh,)
    env.reset(seed=0)
    assert env.state_space.contains(env.state())


def test_max_steps_is_a_deprecated_alias_of_max_cycles():
    with pytest.warns(DeprecationWarning, match="max_cycles"):
        old = RampMergeParallelEnv(max_steps=3)
    assert old.max_cycles == 3
    for env in (old, RampMergeParallelEnv(max_cycles=3)):
        env.reset(seed=0)
        for _ in range(3):
            _, _, term, trunc, _ = env.step({a: env.action_space(a).sample() * 0 for a in env.agents})
        assert trunc == {"host": True, "target": True} and not any(term.values())


def test_meta_actions_api():
    parallel_api_test(RampMergeParallelEnv(meta_actions=True), num_cycles=60)


def test_seeded_runs_bit_identical():
    def run():
        env = RampMergeParallelEnv()
        obs, _ = env.reset(seed=11)
        out = [obs["host"]]
        rng = np.random.default_rng(0)
        for _ in range(60):
            acts = {a: env.action_space(a).sample() for a in env.agents} if env.agents else None
            if acts is None:
                break
            acts = {a: np.clip(rng.normal(0, 0.5, env.action_space(a).shape), -1, 1).astype(np.float32)
                    for a in env.agents}
            obs, *_ = env.step(acts)
            out.append(obs.get("host", out[-1]))
        return np.array(out)

    assert np.array_equal(run(), run())


def _replay(case, **kw):
    env = RampMergeParallelEnv(**kw)
    env.reset(seed=0, options={"case": case})
    tracks = [case.host, case.target, case.front, *case.others]
    err = 0.0
    for k in range(case.n_frames - 1):
        _, _, term, trunc, _ = env.step(_logged_actions(case, k))
        sc = env.sim_state.scene
        logged = np.array([[tr.x[k + 1], tr.y[k + 1]] for tr in tracks])
        err = max(err, float(np.abs(np.stack([sc.x[0], sc.y[0]], -1) - logged).max()))
        if term["host"] or trunc["host"]:
            break
    return k, term, trunc, err


def test_replay_reproduces_log_within_1e6(case):
    # an episode long enough for the whole log: the replay ends (truncated) at its last frame
    k, term, trunc, err = _replay(case, max_cycles=case.n_frames + 10)
    assert k == case.n_frames - 2 and trunc["host"] and not term["host"]
    assert err < 1e-6
    # the default episode (300 steps = 30 s) truncates a longer log at its limit
    limit = 300
    k, term, trunc, err = _replay(case)
    assert k == min(case.n_frames - 2, limit - 1) and trunc["host"] and not term["host"]
    assert err < 1e-6


def test_replay_hands_over_when_log_runs_into_deviating_agent(case):
    env = RampMergeParallelEnv()
    env.reset(seed=0, options={"case": case})
    # host and target stop dead; the logged vehicle behind the target (slot 5, its follower)
    # would drive into it and must hand over to its driver model instead
    follower = 5
    for _ in range(60):
        _, _, term, trunc, info = env.step({"host": np.array([-8.0, 0.0]), "target": np.array([-8.0])})
        assert info["host"]["event"] != "collision"
        if term["host"] or trunc["host"]:
            break
    assert env._ep.released[follower]


def test_scene_history_and_what_if_delegation(case, monkeypatch):
    env = RampMergeParallelEnv()
    env.reset(seed=1)
    hist, dims = env.scene_history()
    H1 = env.time.history_steps + 1
    assert hist.shape == (3, H1, 4) and dims.shape == (3, 2)
    assert np.array_equal(hist[:, 0], hist[:, -1])  # padded by repeating the first state
    for _ in range(3):
        env.step({"host": np.zeros(2, np.float32), "target": np.zeros(1, np.float32)})
    hist2, _ = env.scene_history()
    assert np.array_equal(hist2[:, -4], hist[:, -1]) and not np.array_equal(hist2[:, -1], hist[:, -1])
    calls = {}

    def fake_what_if(history, dims, host_plans, predictor, road, time, others):
        calls.update(history=history, plans=host_plans, predictor=predictor, road=road, others=others)
        return "result"

    import merge_env.prediction

    fake = types.SimpleNamespace(what_if=fake_what_if)
    monkeypatch.setitem(sys.modules, "merge_env.prediction.whatif", fake)
    monkeypatch.setattr(merge_env.prediction, "whatif", fake, raising=False)
    plans = np.zeros((2, 30, 2))
    assert env.what_if(plans, "pred") == "result"
    assert calls["predictor"] == "pred" and calls["road"] is env.road
    assert np.array_equal(calls["history"], env.scene_history()[0])
    assert calls["others"].ndim == 2 and calls["others"].shape[1] == 3  # the merge-lane traffic


def test_observation_layout():
    env = RampMergeParallelEnv()
    obs, _ = env.reset(seed=2)
    sc = env.sim_state.scene
    o = obs["host"]
    assert o.shape == (OBS_DIM,) and o.dtype == np.float32
    assert o[0] == pytest.approx(sc.x[0, 0] - env.road.ramp_end, abs=1e-3)
    assert o[5] == pytest.approx(sc.x[0, 1] - sc.x[0, 0], abs=1e-3)  # target dx from the host
    assert obs["target"][5] == pytest.approx(sc.x[0, 0] - sc.x[0, 1], abs=1e-3)


@pytest.mark.parametrize(
    ("actions", "match"),
    [({"host": np.array([np.nan, 0.0]), "target": np.array([0.0])}, "non-finite"),
     ({"host": np.array([9.0, 0.0]), "target": np.array([0.0])}, "outside the action space"),
     ({"host": np.array([0.0, 0.0]), "target": np.array([0.0]), "bob": np.array([0.0])}, "unknown agent"),
     ({"host": np.array([0.0, 0.0])}, "missing"),
     ({"host": np.zeros(3), "target": np.array([0.0])}, "shape")],
)
def test_bad_actions_raise(actions, match):
    env = RampMergeParallelEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(actions)


def test_both_envs_take_the_shared_arguments_as_an_env_config(case):
    """Keywords and ``config=EnvConfig(...)`` build the same env; keywords override the config."""
    cfg = EnvConfig(mode="replay", case=case, preset="us101_moderate", meta_actions=True)
    for make in (RampMergeParallelEnv, RampMergeEnv):
        a = make(mode="replay", case=case, preset="us101_moderate", meta_actions=True)
        b = make(config=cfg)
        assert a.mode is b.mode is merge_env.config.Mode.REPLAY and a.default_case is case
        assert a.meta_actions and b.meta_actions and a.road == b.road
        assert a.road.name == b.road.name == "us101"  # the us101_moderate preset's road
        assert make(config=cfg, preset="free_flow").road.name == "free_flow"
        with pytest.raises(TypeError, match="colour"):
            make(colour="red")
        with pytest.raises(TypeError):
            make("replay")  # keyword only
        with pytest.raises(ValueError, match="config: expected an EnvConfig"):
            make(config={"mode": "replay"})


def test_bad_config_and_case_raise(case):
    with pytest.raises(ValueError, match="mode"):
        RampMergeParallelEnv(mode="dream")
    with pytest.raises(ValueError, match="preset"):
        RampMergeParallelEnv(preset="nope")
    with pytest.raises(ValueError, match="render_mode"):
        RampMergeParallelEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="agent"):
        RampMergeParallelEnv().action_space("bob")
    env = RampMergeParallelEnv()
    with pytest.raises(ValueError, match="Case"):
        env.reset(seed=0, options={"case": "not a case"})
    from dataclasses import replace

    from merge_env.tracks import Track

    h = case.host
    jumpy = Track(h.vehicle_id, h.frames, h.x, h.y + np.where(np.arange(h.n_frames) == 5, 3.0, 0.0),
                  h.v, h.a, h.lane, h.length, h.width)
    with pytest.raises(ValueError, match="inconsistent"):
        env.reset(seed=0, options={"case": replace(case, host=jumpy)})


def test_collision_terminates_with_penalty():
    env = RampMergeParallelEnv()
    env.reset(seed=4)
    for _ in range(200):
        # host steers hard into the main lane while the target floors it
        _, rew, term, trunc, info = env.step({"host": np.array([0.0, -2.5], np.float32),
                                              "target": np.array([0.0], np.float32)})
        if term["host"] or trunc["host"]:
            break
    assert term["host"] and info["host"]["event"] in ("collision", "off_road")
    terms = info["host"]["reward_terms"]
    assert rew["host"] == pytest.approx(sum(terms.values()))
    assert terms["collision"] + terms["off_road"] <= -10.0
    assert env.agents == []
