"""HMM + GMM predictor: batched forward pass and GMM densities against hmmlearn / sklearn."""

from __future__ import annotations

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM
from sklearn.mixture import GaussianMixture

from predictors.conformance import make_synthetic_samples
from predictors.hmm import (
    GaussianHMMParams,
    GaussianMixtureParams,
    HMMPredictor,
    case_sequences,
    forward_log_likelihood,
    gmm_log_density,
)


def test_forward_pass_equals_hmmlearn_score() -> None:
    rng = np.random.default_rng(0)
    hmm = GaussianHMM(n_components=3, covariance_type="diag", random_state=0, n_iter=5)
    x = rng.normal(size=(200, 4)) + np.repeat(rng.normal(size=(20, 4)) * 3, 10, axis=0)
    hmm.fit(x, lengths=[10] * 20)
    seqs = rng.normal(size=(7, 11, 4)) * 2
    params = GaussianHMMParams(
        hmm.startprob_, hmm.transmat_, hmm.means_, np.diagonal(hmm.covars_, axis1=1, axis2=2)
    )
    ours = forward_log_likelihood(seqs, params)
    assert np.array_equal(ours, forward_log_likelihood(seqs, GaussianHMMParams.from_hmmlearn(hmm)))
    theirs = np.array([hmm.score(s) for s in seqs])
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-8)
    with pytest.raises(ValueError, match="obs must be"):
        forward_log_likelihood(seqs[..., :2], params)
    with pytest.raises(ValueError, match=r"GaussianHMMParams.transmat: expected shape \(3, 3\)"):
        GaussianHMMParams(hmm.startprob_, hmm.transmat_[:2], hmm.means_, params.variances)


def test_gmm_density_equals_sklearn() -> None:
    rng = np.random.default_rng(1)
    z = rng.normal(size=(300, 5)) @ rng.normal(size=(5, 5))
    gmm = GaussianMixture(3, covariance_type="full", random_state=0).fit(z)
    pts = rng.normal(size=(4, 6, 5))
    ours = gmm_log_density(pts, GaussianMixtureParams(gmm.weights_, gmm.means_, gmm.precisions_cholesky_))
    np.testing.assert_allclose(ours, gmm.score_samples(pts.reshape(-1, 5)).reshape(4, 6), rtol=1e-10)
    # padded with zero-weight components (to stack with larger mixtures): the same density
    padded = GaussianMixtureParams.from_sklearn(gmm, n_components=5)
    assert padded.weights.shape == (5,) and np.all(padded.weights[3:] == 0)
    np.testing.assert_allclose(gmm_log_density(pts, padded), ours, rtol=1e-12)
    with pytest.raises(ValueError, match=r"GaussianMixtureParams.prec_chol: expected shape \(3, 5, 5\)"):
        GaussianMixtureParams(gmm.weights_, gmm.means_, gmm.precisions_cholesky_[:, :4])


def test_case_sequences_stitch_consecutive_windows() -> None:
    # windows of a long sequence 0..9 (length 3), frames 2..9, plus a break in case b
    seq = np.arange(10.0)[:, None]
    frames = np.arange(2, 10)
    obs = np.stack([seq[f - 2 : f + 1] for f in frames])
    case = np.array(["a"] * 8)
    x, lengths = case_sequences(obs, case, frames)
    assert lengths == [10] and np.array_equal(x[:, 0], np.arange(10.0))
    case2 = np.array(["a"] * 4 + ["b"] * 4)
    x, lengths = case_sequences(obs[::-1], case2[::-1], frames[::-1])  # order-insensitive
    assert lengths == [6, 6]
    assert np.array_equal(x[:6, 0], np.arange(6.0)) and np.array_equal(x[6:, 0], np.arange(4.0, 10.0))


def test_hmm_learns_situations_and_beats_uniform() -> None:
    train = make_synthetic_samples(60, 10, seed=1)
    test = make_synthetic_samples(30, 10, seed=2)
    model = HMMPredictor(n_iter=10).fit(train)
    assert model.situations_ == ("yield", "pass")
    post = model.situation_posteriors(test.queries)
    assert post.shape == (test.n_samples, 2) and np.allclose(post.sum(1), 1)
    assert np.mean(post.argmax(1) == test.outcome) > 0.8
    p = model.predict_proba(test.queries)
    brier = np.mean((p - np.eye(4)[test.gt]) ** 2)
    assert brier < 0.75 * 0.1875


def test_paper_formula_in_log_space() -> None:
    train = make_synthetic_samples(20, 6, seed=3)
    q = make_synthetic_samples(5, 3, seed=4).queries
    model = HMMPredictor(n_iter=5).fit(train)
    post = model.situation_posteriors(q)  # p^k
    from predictors.features import joint_future_features

    z = (joint_future_features(q, q.prototypes) - model.z_mean_) / model.z_scale_
    f = np.stack(
        [
            np.exp(gmm_log_density(z, GaussianMixtureParams(model.gmm_weights_[k], model.gmm_means_[k], model.gmm_prec_chol_[k])))
            for k in range(2)
        ],
        -1,
    )  # f^k_j
    num = np.sum(post[:, None, :] * f, -1)
    expected = num / num.sum(1, keepdims=True)
    np.testing.assert_allclose(model.predict_proba(q), expected, rtol=1e-6, atol=1e-12)


def test_single_situation_training_still_works() -> None:
    train = make_synthetic_samples(20, 5, seed=5)
    only_pass = train.subset(train.outcome == 1)
    model = HMMPredictor(n_iter=3).fit(only_pass)
    assert model.situations_ == ("pass",)
    p = model.predict_proba(train.queries)
    assert np.allclose(p.sum(1), 1)
