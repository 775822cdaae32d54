"""MDN predictor: the mixture likelihood, block actions, the product over the horizon, the ensemble
and calibration."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from predictors.conformance import make_synthetic_samples
from predictors.mdn import MDNPredictor, block_rollout, mixture_log_lik, rollout_states

torch.set_num_threads(1)


def test_mixture_log_lik_is_a_bivariate_normal() -> None:
    # one dominant component with known mean, scales, correlation
    mu, s, rho_raw = np.array([0.5, -1.0]), np.array([0.7, 1.3]), 0.4
    rho = np.tanh(rho_raw) * 0.95
    out = torch.tensor([[50.0, *mu, *np.log(s), rho_raw, 0.0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    y = torch.tensor([[0.2, 0.1]], dtype=torch.float64)
    ours = float(mixture_log_lik(out, y, 2)[0])
    cov = np.array([[s[0] ** 2, rho * s[0] * s[1]], [rho * s[0] * s[1], s[1] ** 2]])
    assert ours == pytest.approx(multivariate_normal(mu, cov).logpdf([0.2, 0.1]), abs=1e-9)


def test_rollout_states_start_from_now_and_follow_the_candidate() -> None:
    s = make_synthetic_samples(3, 2, seed=0)
    q = s.queries
    states, actions = rollout_states(q, q.prototypes, q.proto_v, q.proto_a)
    n, m, t = q.prototypes.shape
    assert states.shape == (n, m, t, 9) and actions.shape == (n, m, t, 2)
    cur = q.history[:, :, -1]
    np.testing.assert_allclose(states[:, 0, 0, 3], cur[:, 1, 2])  # target speed now
    np.testing.assert_allclose(states[:, :, 1, 3], q.proto_v[:, :, 0])  # then along the prototype
    np.testing.assert_allclose(actions[..., 1], q.proto_a)


def test_block_actions_are_mean_accelerations_from_the_block_start() -> None:
    s = make_synthetic_samples(3, 2, seed=0)
    q = s.queries
    steps, _ = rollout_states(q, q.prototypes, q.proto_v, q.proto_a)
    n, m, t = q.prototypes.shape  # T = 30
    cur = q.history[:, :, -1]
    v_h = np.concatenate([cur[:, 0, 2, None], np.diff(q.host_plan[..., 0], prepend=cur[:, 0, 0, None]) / q.dt], 1)
    v_t = np.concatenate([np.repeat(cur[:, None, 1, 2, None], m, 1), q.proto_v], 2)  # step 0 = now
    for block in (1, 5, 7):
        states, actions = block_rollout(q, q.prototypes, q.proto_v, q.proto_a, block)
        starts = np.arange(0, t, block)
        assert states.shape == (n, m, len(starts), 9) and actions.shape == (n, m, len(starts), 2)
        np.testing.assert_array_equal(states, steps[:, :, starts])
        # speed change over each block / its duration (the last block of 7 has 2 steps)
        for b, s0 in enumerate(starts):
            s1 = min(s0 + block, t)
            dur = (s1 - s0) * q.dt
            want_h = np.broadcast_to(((v_h[:, s1] - v_h[:, s0]) / dur)[:, None], (n, m))
            np.testing.assert_allclose(actions[:, :, b, 0], want_h, atol=1e-9)
            np.testing.assert_allclose(actions[:, :, b, 1], (v_t[:, :, s1] - v_t[:, :, s0]) / dur, atol=1e-9)
    # where the prototype's accelerations are consistent with its speeds, 1-step blocks are them
    _, one = block_rollout(q, q.prototypes, q.proto_v, q.proto_a, 1)
    ok = np.isclose(np.diff(v_t, axis=2) / q.dt, q.proto_a)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(one[..., 1][ok], q.proto_a[ok], atol=1e-9)
    # a real future: the speed change over the block, whatever its logged acceleration says
    fut = s.target_future[:, None]
    _, act = block_rollout(q, fut[..., 0], fut[..., 2], fut[..., 3] + 1.0, 5)
    v_now = q.history[:, 1, -1, 2]
    np.testing.assert_allclose(act[:, 0, 0, 1], (fut[:, 0, 4, 2] - v_now) / 0.5, atol=1e-9)
    np.testing.assert_allclose(act[:, 0, 1, 1], (fut[:, 0, 9, 2] - fut[:, 0, 4, 2]) / 0.5, atol=1e-9)


def test_ensemble_averages_the_networks_log_likelihoods() -> None:
    train = make_synthetic_samples(20, 6, seed=3)
    q = make_synthetic_samples(4, 3, seed=4).queries
    params = {"n_epochs": 2, "hidden": (8,), "temperature": 1.0}
    ens = MDNPredictor(n_nets=3, **params).fit(train)
    assert len(ens.state_dicts_) == 3
    singles = []
    for e in range(3):
        one = MDNPredictor(n_nets=1, **params)
        one.__dict__.update({k: v for k, v in ens.__dict__.items() if k.endswith("_")})
        one.state_dicts_, one._net_cache = [ens.state_dicts_[e]], None
        singles.append(one.log_likelihoods(q))
    np.testing.assert_allclose(ens.log_likelihoods(q), np.mean(singles, axis=0), rtol=1e-12)
    assert not np.allclose(singles[0], singles[1])  # differently seeded members


def test_product_over_horizon_and_temperature() -> None:
    train = make_synthetic_samples(30, 8, seed=1)
    q = make_synthetic_samples(5, 4, seed=2).queries
    m = MDNPredictor(n_epochs=3, temperature=2.0, hidden=(16, 16)).fit(train)
    ll = m.log_likelihoods(q)
    expected = np.exp(ll / 2.0 - (ll / 2.0).max(1, keepdims=True))
    np.testing.assert_allclose(m.predict_proba(q), expected / expected.sum(1, keepdims=True), rtol=1e-9)
    assert m.temperature_ == 2.0


def test_mdn_beats_uniform_and_auto_temperature_is_fitted() -> None:
    train = make_synthetic_samples(60, 10, seed=1)
    test = make_synthetic_samples(30, 10, seed=2)
    m = MDNPredictor(n_epochs=15, batch_size=256).fit(train)
    assert m.temperature_ > 1.0  # the raw product over 30 steps is over-confident
    p = m.predict_proba(test.queries)
    # a small budget on a small synthetic set: a clear margin over uniform (the >= 25 % target
    # is measured on the simulator's data by benchmarks/bench_predictors.py)
    assert np.mean((p - np.eye(4)[test.gt]) ** 2) < 0.8 * 0.1875


def test_invalid_hyperparameters() -> None:
    train = make_synthetic_samples(3, 2, seed=0)
    bad = ({"temperature": 0}, {"temperature": "hot"}, {"activation": "sigmoid"}, {"n_epochs": 0},
           {"block_steps": 0}, {"n_nets": 0})
    for kw in bad:
        with pytest.raises(ValueError):
            MDNPredictor(**kw).fit(train)


def test_state_without_accelerations(tmp_path) -> None:
    from predictors.conformance import check_predictor

    train = make_synthetic_samples(10, 6, seed=5)
    params = {"include_accelerations": False, "n_epochs": 2, "hidden": (8,), "n_nets": 2}
    check_predictor(MDNPredictor, train, params=params, tmp_dir=tmp_path)
    m = MDNPredictor(**params).fit(train)
    assert m.x_mean_.shape == (7,)  # the two acceleration features are left out
