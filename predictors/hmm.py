"""Hierarchical HMM + GMM predictor (paper section IV-A).

Situation inference: one Gaussian HMM per situation ``k`` (``yield`` / ``pass``, from the case
outcome) is trained with Baum-Welch (:class:`hmmlearn.hmm.GaussianHMM`) on the observation
sequences of each case (the history windows of its consecutive samples stitched together,
:func:`case_sequences`) (gaps and speeds of host, target and front, and the host's
lateral position; :func:`predictors.features.observation_sequences`, standardised). At inference
the forward algorithm gives each HMM's log-likelihood of the history; with the situation priors
(training frequencies) these give the posteriors ``p^k``.

Motion prediction: one Gaussian mixture per situation over the joint host-target future
(:func:`predictors.features.joint_future_features`: target and host displacement from constant
speed at a few horizon times plus the current context). ``f^k_j`` is the density of situation
``k``'s GMM at prototype ``j`` (with the host plan), and

    P_j = Σ_k p^k f^k_j / Σ_j' Σ_k p^k f^k_j'

computed in log space. The forward pass and the GMM densities are batched numpy over all
queries (the forward pass is tested equal to hmmlearn's ``score``).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import logsumexp

from merge_env.samples import QueryBatch, SampleBatch
from predictors.base import ArraySpec, ReactionPredictor, bounded_count
from predictors.features import OBSERVATION_FEATURES, joint_future_features, observation_sequences

__all__ = [
    "GaussianHMMParams",
    "GaussianMixtureParams",
    "HMMPredictor",
    "case_sequences",
    "forward_log_likelihood",
    "gmm_log_density",
]

_SITUATIONS = ("yield", "pass")
_LOG2PI = float(np.log(2.0 * np.pi))
PARAM_BOUNDS: dict[str, int] = {"n_states": 64, "n_iter": 100_000, "n_mix": 64}
"""Upper bound of each count hyperparameter (``n_states = 10**6`` would need 1e12 transition
probabilities)."""


def _check_shapes(cls: str, params: Any, want: dict[str, tuple[int, ...]]) -> None:
    for name, shape in want.items():
        got = np.shape(getattr(params, name))
        if got != shape:
            raise ValueError(f"{cls}.{name}: expected shape {shape}, got {got}")


@dataclass(frozen=True, eq=False)
class GaussianHMMParams:
    """Parameters of one diagonal Gaussian HMM with ``S`` states over ``D``-dimensional observations.

    Attributes:
        startprob: ``(S,)`` initial state distribution.
        transmat: ``(S, S)`` transition matrix (rows sum to 1).
        means: ``(S, D)`` emission means.
        variances: ``(S, D)`` emission variances (diagonal covariances).
    """

    startprob: NDArray[np.float64]
    transmat: NDArray[np.float64]
    means: NDArray[np.float64]
    variances: NDArray[np.float64]

    def __post_init__(self) -> None:
        s, d = (*np.shape(self.means), 0, 0)[:2]  # (a wrong ndim fails the check below)
        want = {"startprob": (s,), "transmat": (s, s), "means": (s, d), "variances": (s, d)}
        _check_shapes("GaussianHMMParams", self, want)

    @classmethod
    def from_hmmlearn(cls, hmm: Any) -> GaussianHMMParams:
        """The parameters of a fitted ``hmmlearn.hmm.GaussianHMM`` with ``covariance_type="diag"``."""
        return cls(hmm.startprob_, hmm.transmat_, hmm.means_, np.diagonal(hmm.covars_, axis1=1, axis2=2))


@dataclass(frozen=True, eq=False)
class GaussianMixtureParams:
    """Parameters of one full-covariance Gaussian mixture with ``C`` components in ``D`` dimensions.

    Attributes:
        weights: ``(C,)`` mixing weights (a zero weight marks an unused component).
        means: ``(C, D)`` component means.
        prec_chol: ``(C, D, D)`` Cholesky factors of the precisions (scikit-learn's
            ``precisions_cholesky_``).
    """

    weights: NDArray[np.float64]
    means: NDArray[np.float64]
    prec_chol: NDArray[np.float64]

    def __post_init__(self) -> None:
        c, d = (*np.shape(self.means), 0, 0)[:2]  # (a wrong ndim fails the check below)
        _check_shapes("GaussianMixtureParams", self, {"weights": (c,), "means": (c, d), "prec_chol": (c, d, d)})

    @classmethod
    def from_sklearn(cls, gmm: Any, n_components: int | None = None) -> GaussianMixtureParams:
        """The parameters of a fitted ``sklearn.mixture.GaussianMixture`` (``covariance_type="full"``),
        padded to ``n_components`` with zero-weight unit components (so that mixtures fitted with
        fewer components stack)."""
        c, d = gmm.means_.shape
        pad = 0 if n_components is None else int(n_components) - c
        eye = np.broadcast_to(np.eye(d), (pad, d, d))
        return cls(
            np.concatenate([gmm.weights_, np.zeros(pad)]),
            np.concatenate([gmm.means_, np.zeros((pad, d))]),
            np.concatenate([gmm.precisions_cholesky_, eye]),
        )


def _stack(params: Sequence[Any]) -> tuple[NDArray[np.float64], ...]:
    """Each field of equal-shaped parameter dataclasses stacked along a new first axis."""
    return tuple(np.stack([getattr(p, f.name) for p in params]) for f in fields(params[0]))


def forward_log_likelihood(obs: NDArray[np.float64], hmm: GaussianHMMParams) -> NDArray[np.float64]:
    """Log-likelihood of observation sequences under a diagonal Gaussian HMM (forward algorithm).

    Args:
        obs: ``(N, L, D)`` N sequences of L observations.
        hmm: the HMM's parameters (``S`` states, ``D`` dimensions).

    Returns:
        ``(N,)`` ``log p(obs_n)``, equal to hmmlearn's ``GaussianHMM.score`` of each sequence.
    """
    obs = np.asarray(obs, dtype=np.float64)
    means, variances = hmm.means, hmm.variances
    if obs.ndim != 3 or obs.shape[-1] != means.shape[1]:
        raise ValueError(f"forward_log_likelihood: obs must be (N, L, {means.shape[1]}), got {obs.shape}")
    diff = obs[:, :, None, :] - means[None, None]  # (N, L, S, D)
    log_e = -0.5 * (np.sum(np.log(variances), -1) + means.shape[1] * _LOG2PI)
    log_e = log_e[None, None] - 0.5 * np.sum(diff**2 / variances[None, None], -1)  # (N, L, S)
    with np.errstate(divide="ignore"):
        log_a, log_pi = np.log(hmm.transmat), np.log(hmm.startprob)
    alpha = log_pi[None] + log_e[:, 0]
    for t in range(1, obs.shape[1]):  # over time only (L ~ 11); vectorised over N and S
        alpha = logsumexp(alpha[:, :, None] + log_a[None], axis=1) + log_e[:, t]
    return logsumexp(alpha, axis=1)


def gmm_log_density(z: NDArray[np.float64], gmm: GaussianMixtureParams) -> NDArray[np.float64]:
    """Log-density of points under a full-covariance Gaussian mixture.

    Args:
        z: ``(..., D)`` points.
        gmm: the mixture's parameters (``C`` components, ``D`` dimensions).

    Returns:
        ``(...)`` log-densities (equal to scikit-learn's ``score_samples``).
    """
    means, prec_chol = gmm.means, gmm.prec_chol
    d = means.shape[1]
    y = np.einsum("...d,cde->...ce", z, prec_chol) - np.einsum("cd,cde->ce", means, prec_chol)
    log_det = np.sum(np.log(np.diagonal(prec_chol, axis1=1, axis2=2)), axis=1)
    with np.errstate(divide="ignore"):
        lw = np.log(gmm.weights)
    comp = lw + log_det - 0.5 * d * _LOG2PI - 0.5 * np.sum(y**2, axis=-1)
    return logsumexp(comp, axis=-1)


def case_sequences(
    obs: NDArray[np.float64], case_id: NDArray[np.str_], frame: NDArray[np.int64]
) -> tuple[NDArray[np.float64], list[int]]:
    """Stitch the overlapping history windows of consecutive samples into whole sequences.

    Samples of one case at consecutive frames ``k, k+1, ...`` have history windows shifted by
    one frame, so a run of them is one observation sequence: the first window followed by the
    newest frame of every later sample. Baum-Welch then sees each case's trajectory once,
    instead of every frame ``H1`` times.

    Args:
        obs: ``(N, H1, D)`` observation windows.
        case_id: ``(N,)`` case of each sample.
        frame: ``(N,)`` prediction frame of each sample.

    Returns:
        ``(X, lengths)``: the concatenated sequences ``(sum(lengths), D)`` and their lengths,
        as hmmlearn's ``fit(X, lengths)`` takes them.
    """
    order = np.lexsort((frame, case_id))
    cid, fr = case_id[order], frame[order]
    new_run = np.ones(len(order), dtype=bool)
    new_run[1:] = (cid[1:] != cid[:-1]) | (fr[1:] != fr[:-1] + 1)
    starts = np.flatnonzero(new_run)
    ends = np.append(starts[1:], len(order))
    o = obs[order]
    # each run: the whole first window, then the newest frame of each later sample
    first = o[starts]  # (R, H1, D)
    pieces = [first[i] if e - s_ == 1 else np.concatenate([first[i], o[s_ + 1 : e, -1]]) for i, (s_, e) in enumerate(zip(starts, ends))]
    lengths = [len(p) for p in pieces]
    return np.concatenate(pieces), lengths


class HMMPredictor(ReactionPredictor):
    """One Gaussian HMM and one GMM per situation (yield / pass); the paper's formula for P_j.

    Args:
        n_states: hidden states of each HMM.
        n_iter: Baum-Welch iterations.
        n_mix: components of each situation's GMM.
        future_steps: horizon steps (1-based) of the joint future features.
        reg_covar: covariance regularisation of the GMMs (standardised features).
        min_covar: floor on the HMMs' emission variances (standardised features).
        random_state: seed of the HMM and GMM initialisations.

    Attributes:
        situations_: situations that had training samples (subset of ``("yield", "pass")``).
        log_prior_: ``(K,)`` log situation priors (training frequencies).
        obs_mean_, obs_scale_: ``(D_o,)`` standardisation of the observations.
        z_mean_, z_scale_: ``(D_z,)`` standardisation of the joint future features.
        startprob_, transmat_, means_, vars_: HMM parameters, ``(K, S)``, ``(K, S, S)``,
            ``(K, S, D_o)``, ``(K, S, D_o)``.
        gmm_weights_, gmm_means_, gmm_prec_chol_: GMM parameters, ``(K, C)``, ``(K, C, D_z)``,
            ``(K, C, D_z, D_z)``.
        hmms_, gmms_: the same per situation, as :class:`GaussianHMMParams` /
            :class:`GaussianMixtureParams` (what :func:`forward_log_likelihood` and
            :func:`gmm_log_density` take).
    """

    kind = "hmm"

    def __init__(
        self,
        n_states: int = 3,
        n_iter: int = 20,
        n_mix: int = 3,
        future_steps: tuple[int, ...] = (10, 20, 30),
        reg_covar: float = 1e-3,
        min_covar: float = 1e-3,
        random_state: int = 0,
    ) -> None:
        self.n_states = n_states
        self.n_iter = n_iter
        self.n_mix = n_mix
        self.future_steps = future_steps
        self.reg_covar = reg_covar
        self.min_covar = min_covar
        self.random_state = random_state

    def _validate_params(self) -> None:
        for name, hi in PARAM_BOUNDS.items():
            bounded_count(getattr(self, name), f"HMMPredictor.{name}", hi)
        steps = tuple(self.future_steps) if isinstance(self.future_steps, (tuple, list)) else ()
        if not 1 <= len(steps) <= 64:
            raise ValueError(f"HMMPredictor.future_steps: 1 to 64 steps, got {self.future_steps!r}")
        for s in steps:
            bounded_count(s, "HMMPredictor.future_steps", 10_000)
        for name in ("reg_covar", "min_covar"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"HMMPredictor.{name}: must be positive")

    def _z(self, q: QueryBatch, target_x: NDArray[np.float64]) -> NDArray[np.float64]:
        return joint_future_features(q, target_x, tuple(int(s) for s in self.future_steps))

    def _fit(self, train: SampleBatch) -> None:
        # imported here: hmmlearn loads only when an HMM is fitted
        from hmmlearn.hmm import GaussianHMM
        from sklearn.mixture import GaussianMixture

        q = train.queries
        obs = observation_sequences(q)
        n, _, d_o = obs.shape
        flat = obs.reshape(-1, d_o)
        self.obs_mean_ = flat.mean(axis=0)
        self.obs_scale_ = np.where(flat.std(axis=0) > 1e-9, flat.std(axis=0), 1.0)
        obs = (obs - self.obs_mean_) / self.obs_scale_
        z = self._z(q, train.target_future[:, None, :, 0])[:, 0]
        self.z_mean_ = z.mean(axis=0)
        self.z_scale_ = np.where(z.std(axis=0) > 1e-9, z.std(axis=0), 1.0)
        z = (z - self.z_mean_) / self.z_scale_

        s_count = int(self.n_states)
        sits: list[str] = []
        prior: list[float] = []
        hmms: list[GaussianHMMParams] = []
        gmms: list[GaussianMixtureParams] = []
        for k, name in enumerate(_SITUATIONS):
            sel = train.outcome == k
            n_k = int(sel.sum())
            if n_k < max(2, int(self.n_mix)):
                continue
            hmm = GaussianHMM(
                n_components=s_count, covariance_type="diag", n_iter=int(self.n_iter),
                min_covar=float(self.min_covar), random_state=int(self.random_state) + k,
                implementation="log",
            )  # fmt: skip
            x_seq, lengths = case_sequences(obs[sel], train.case_id[sel], train.frame[sel])
            logger = logging.getLogger("hmmlearn")
            level = logger.level
            logger.setLevel(logging.ERROR)  # convergence chatter, restored below
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    hmm.fit(x_seq, lengths=lengths)
            finally:
                logger.setLevel(level)
            gmm = GaussianMixture(
                n_components=min(int(self.n_mix), n_k), covariance_type="full",
                reg_covar=float(self.reg_covar), random_state=int(self.random_state) + k,
                max_iter=200,
            ).fit(z[sel])  # fmt: skip
            sits.append(name)
            prior.append(n_k / n)
            hmms.append(GaussianHMMParams.from_hmmlearn(hmm))
            gmms.append(GaussianMixtureParams.from_sklearn(gmm, n_components=int(self.n_mix)))
        if not sits:
            raise ValueError("HMMPredictor.fit: needs training samples of at least one situation")
        self.situations_ = tuple(sits)
        self.log_prior_ = np.log(np.asarray(prior))
        self.startprob_, self.transmat_, self.means_, self.vars_ = _stack(hmms)
        self.gmm_weights_, self.gmm_means_, self.gmm_prec_chol_ = _stack(gmms)

    @property
    def hmms_(self) -> tuple[GaussianHMMParams, ...]:
        """Each situation's HMM, in :attr:`situations_` order (views of the stacked attributes)."""
        return tuple(map(GaussianHMMParams, self.startprob_, self.transmat_, self.means_, self.vars_))

    @property
    def gmms_(self) -> tuple[GaussianMixtureParams, ...]:
        """Each situation's GMM, in :attr:`situations_` order (views of the stacked attributes)."""
        return tuple(map(GaussianMixtureParams, self.gmm_weights_, self.gmm_means_, self.gmm_prec_chol_))

    def situation_posteriors(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Posterior ``p^k`` of each situation in :attr:`situations_`, ``(N, K)``."""
        self._check_queries(queries)
        return np.exp(self._log_posteriors(queries))

    def _log_posteriors(self, queries: QueryBatch) -> NDArray[np.float64]:
        obs = (observation_sequences(queries) - self.obs_mean_) / self.obs_scale_
        ll = np.stack([forward_log_likelihood(obs, hmm) for hmm in self.hmms_], axis=1)
        lp = ll + self.log_prior_
        return lp - logsumexp(lp, axis=1, keepdims=True)

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        lp = self._log_posteriors(queries)  # (N, K)
        z = (self._z(queries, queries.prototypes) - self.z_mean_) / self.z_scale_  # (N, M, Dz)
        lf = np.stack([gmm_log_density(z, gmm) for gmm in self.gmms_], axis=-1)  # (N, M, K)
        return logsumexp(lp[:, None, :] + lf, axis=-1)

    _STATE = (
        "log_prior_", "obs_mean_", "obs_scale_", "z_mean_", "z_scale_", "startprob_",
        "transmat_", "means_", "vars_", "gmm_weights_", "gmm_means_", "gmm_prec_chol_",
    )  # fmt: skip

    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        return {k: getattr(self, k) for k in self._STATE}, {"situations": list(self.situations_)}

    def _state_spec(self, extra: dict[str, Any]) -> dict[str, ArraySpec]:
        sits = extra["situations"]
        if not isinstance(sits, list) or not sits or len(set(sits)) != len(sits) or not set(sits) <= set(_SITUATIONS):
            raise ValueError(f"situations: distinct names out of {_SITUATIONS}, got {sits!r}")
        k, s, c = len(sits), int(self.n_states), int(self.n_mix)
        d_o, d_z = len(OBSERVATION_FEATURES), 2 * len(tuple(self.future_steps)) + 4
        return {
            "log_prior_": ArraySpec((k,)), "obs_mean_": ArraySpec((d_o,)),
            "obs_scale_": ArraySpec((d_o,), positive=True), "z_mean_": ArraySpec((d_z,)),
            "z_scale_": ArraySpec((d_z,), positive=True),
            "startprob_": ArraySpec((k, s), nonnegative=True),
            "transmat_": ArraySpec((k, s, s), nonnegative=True),
            "means_": ArraySpec((k, s, d_o)), "vars_": ArraySpec((k, s, d_o), positive=True),
            "gmm_weights_": ArraySpec((k, c), nonnegative=True), "gmm_means_": ArraySpec((k, c, d_z)),
            "gmm_prec_chol_": ArraySpec((k, c, d_z, d_z)),
        }  # fmt: skip

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:
        for k in self._STATE:
            setattr(self, k, np.asarray(arrays[k], dtype=np.float64))
        self.situations_ = tuple(extra["situations"])
        if not np.all(np.diagonal(self.gmm_prec_chol_, axis1=-2, axis2=-1) > 0):
            raise ValueError("gmm_prec_chol_: Cholesky factors need a positive diagonal")
