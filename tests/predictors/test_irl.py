"""Max-entropy IRL: features with known answers, the convex NLL and its gradient, accuracy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import check_grad

from predictors.conformance import make_synthetic_samples
from predictors.features import IRL_FEATURES, trajectory_features
from predictors.irl import IRLPredictor


def test_features_of_a_constant_speed_candidate() -> None:
    q = make_synthetic_samples(2, 2, seed=0).queries
    cur = q.history[:, 1, -1]
    t = q.dt * np.arange(1, q.horizon_steps + 1)
    x = (cur[:, None, 0] + cur[:, None, 2] * t)[:, None]
    v = np.broadcast_to(cur[:, None, None, 2], x.shape)
    a = np.zeros_like(x)
    f = trajectory_features(q, x, v, a)
    assert f.shape == (q.n_samples, 1, len(IRL_FEATURES))
    np.testing.assert_allclose(f[..., 0], 0.0, atol=1e-12)  # no speed deviation
    np.testing.assert_allclose(f[..., 1], 0.0)  # no acceleration
    # the only jerk is dropping the current acceleration at the first step
    np.testing.assert_allclose(f[:, 0, 2], (cur[:, 3] / q.dt) ** 2 / q.horizon_steps)
    assert np.all((f[..., 3] >= 0) & (f[..., 3] <= 1)) and np.all((f[..., 5] > 0) & (f[..., 5] <= 1))
    assert np.all(np.abs(f[..., 6]) <= 5)


def test_host_headway_is_zero_without_lane_overlap() -> None:
    q = make_synthetic_samples(2, 2, seed=0).queries
    from dataclasses import replace

    far = q.host_plan.copy()
    far[..., 1] = q.merge_edge[:, None] + 5.0  # host stays far on the ramp
    q2 = replace(q, host_plan=far)
    f = trajectory_features(q2, q2.prototypes, q2.proto_v, q2.proto_a)
    np.testing.assert_array_equal(f[..., 4], 0.0)


def test_training_prefers_smooth_demonstrations_and_beats_uniform() -> None:
    train = make_synthetic_samples(60, 10, seed=1)
    test = make_synthetic_samples(30, 10, seed=2)
    m = IRLPredictor().fit(train)
    w = m.feature_weights()
    assert set(w) == set(IRL_FEATURES)
    p = m.predict_proba(test.queries)
    assert np.mean((p - np.eye(4)[test.gt]) ** 2) < 0.75 * 0.1875
    # P_j = softmax(-cost / tau), tau fitted on held-out cases
    assert m.temperature_ > 0
    c = m.cost(test.queries) / m.temperature_
    e = np.exp(-(c - c.min(1, keepdims=True)))
    np.testing.assert_allclose(p, e / e.sum(1, keepdims=True), rtol=1e-9)
    # with temperature 1 it is the plain max-ent softmax over the prototypes
    plain = IRLPredictor(temperature=1.0, demonstration="future").fit(train)
    c = plain.cost(test.queries)
    e = np.exp(-(c - c.min(1, keepdims=True)))
    np.testing.assert_allclose(plain.predict_proba(test.queries), e / e.sum(1, keepdims=True), rtol=1e-9)
    assert plain.feature_weights()["jerk"] > 0  # real futures are smoother than perturbations


def test_nll_gradient_and_l2() -> None:
    """The optimiser's objective is convex with an exact gradient: re-derive it here."""
    from scipy.special import logsumexp

    train = make_synthetic_samples(10, 4, seed=3)
    m = IRLPredictor(n_perturbed=3, demonstration="future")
    x, v, a = m._candidates(train)
    f = trajectory_features(train.queries, x, v, a)
    f = f / f.reshape(-1, f.shape[-1]).std(0)

    def nll(th):
        s = -(f @ th)
        return np.mean(f[:, 0] @ th + logsumexp(s, axis=1)) + 0.1 * th @ th

    def grad(th):
        s = -(f @ th)
        w = np.exp(s - logsumexp(s, axis=1, keepdims=True))
        return (f[:, 0] - np.einsum("nc,ncd->nd", w, f)).mean(0) + 0.2 * th

    th = np.random.default_rng(0).normal(size=f.shape[-1])
    assert check_grad(nll, grad, th) < 1e-5
    # the fitted theta is the minimiser: the gradient vanishes there
    fitted = IRLPredictor(n_perturbed=3, l2=0.1, max_iter=500, demonstration="future", temperature=1.0).fit(train)
    assert np.linalg.norm(grad(fitted.theta_)) < 1e-4


def test_candidates_are_seeded() -> None:
    train = make_synthetic_samples(4, 3, seed=3)
    a = IRLPredictor(random_state=1, demonstration="future")._candidates(train)[0]
    b = IRLPredictor(random_state=1, demonstration="future")._candidates(train)[0]
    c = IRLPredictor(random_state=2, demonstration="future")._candidates(train)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # candidate 0 is the demonstration, 1..M the prototypes
    np.testing.assert_array_equal(a[:, 0], train.target_future[..., 0])
    np.testing.assert_array_equal(a[:, 1:5], train.queries.prototypes)
    d = IRLPredictor(demonstration="prototype")._candidates(train)[0]
    np.testing.assert_array_equal(d[:, 0], train.queries.prototypes[np.arange(len(train)), train.gt])
    with pytest.raises(ValueError):
        IRLPredictor(n_perturbed=-1).fit(train)


def test_huge_features_give_a_finite_scale_that_load_accepts(tmp_path, monkeypatch) -> None:
    plain = IRLPredictor._features
    monkeypatch.setattr(IRLPredictor, "_features", lambda self, *a: plain(self, *a) * 1e160)  # squares overflow
    model = IRLPredictor(max_iter=20).fit(make_synthetic_samples(6, 3, seed=2))
    assert np.all(np.isfinite(model.feature_scale_)) and np.all(model.feature_scale_ > 1e150)
    path = model.save(tmp_path / "irl.npz")
    back = type(model).load(path)  # the file it wrote is one it reads (issue 25: scale was inf)
    np.testing.assert_array_equal(back.feature_scale_, model.feature_scale_)
