"""MDN predictor: the mixture likelihood, the product over the horizon and calibration."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from predictors.conformance import make_synthetic_samples
from predictors.mdn import MDNPredictor, _mixture_log_lik, rollout_states

torch.set_num_threads(1)


def test_mixture_log_lik_is_a_bivariate_normal() -> None:
    # one dominant component with known mean, scales, correlation
    mu, s, rho_raw = np.array([0.5, -1.0]), np.array([0.7, 1.3]), 0.4
    rho = np.tanh(rho_raw) * 0.95
    out = torch.tensor([[50.0, *mu, *np.log(s), rho_raw, 0.0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    y = torch.tensor([[0.2, 0.1]], dtype=torch.float64)
    ours = float(_mixture_log_lik(out, y, 2)[0])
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
    m = MDNPredictor(n_epochs=15, step_stride=1, batch_size=256).fit(train)
    assert m.temperature_ > 1.0  # the raw product over 30 steps is over-confident
    p = m.predict_proba(test.queries)
    # a small budget on a small synthetic set: a clear margin over uniform (the >= 25 % target
    # is measured on the simulator's data by benchmarks/bench_predictors.py)
    assert np.mean((p - np.eye(4)[test.gt]) ** 2) < 0.8 * 0.1875


def test_invalid_hyperparameters() -> None:
    train = make_synthetic_samples(3, 2, seed=0)
    for kw in ({"temperature": 0}, {"temperature": "hot"}, {"activation": "sigmoid"}, {"n_epochs": 0}):
        with pytest.raises(ValueError):
            MDNPredictor(**kw).fit(train)


def test_state_without_accelerations(tmp_path) -> None:
    from predictors.conformance import check_predictor

    train = make_synthetic_samples(10, 6, seed=5)
    params = {"include_accelerations": False, "n_epochs": 2, "hidden": (8,)}
    check_predictor(MDNPredictor, train, params=params, tmp_dir=tmp_path)
    m = MDNPredictor(**params).fit(train)
    assert m.x_mean_.shape == (7,)  # the two acceleration features are left out
