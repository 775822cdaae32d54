"""Maximum-entropy inverse reinforcement learning predictor (paper section IV-C).

The target is assumed to choose its future ``q`` with probability ``P(q) ∝ exp(-θᵀ f(q))``
(Ziebart et al. 2008), with the trajectory features ``f`` of
:func:`predictors.features.trajectory_features` (speed deviation, acceleration, jerk, headway to
the front vehicle, headway to the host, conflict and timing at the merging point), standardised
by their spread on the training set.

Training maximises the likelihood of each demonstrated future against a sampled set of candidate
trajectories of the same sample (the partition function's integral approximated by a sum over
the demonstration, the M prototypes and ``n_perturbed`` random smooth perturbations of the
demonstration). The negative log-likelihood with a small L2 penalty,

    NLL(θ) = mean_k [ θᵀ f(q_demo,k) + log Σ_c exp(-θᵀ f(q_c,k)) ] + l2 ‖θ‖²,

is convex in θ and minimised with L-BFGS (scipy) using its exact gradient. At test time
``P_j = softmax_j(-θᵀ f(prototype_j) / τ)`` over the M prototypes (τ = 1 is the plain max-ent
model; ``temperature="auto"`` fits τ on held-out cases).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize
from scipy.special import logsumexp

from merge_env.config import Role
from merge_env.samples import QueryBatch, SampleBatch, split_by_case
from predictors.base import (
    ArraySpec,
    ReactionPredictor,
    fit_temperature,
    header_number,
    positive_number,
)
from predictors.features import IRL_FEATURES, trajectory_features

__all__ = ["IRLPredictor"]

_DEMOS = ("future", "prototype")


class IRLPredictor(ReactionPredictor):
    """Max-entropy IRL with a linear cost over trajectory features.

    Args:
        n_perturbed: perturbed candidate trajectories per sample (besides the M prototypes).
        perturb_scale: standard deviation of the perturbation's acceleration offset [m/s^2];
            the perturbation adds ``c0 + c1 t / T_h`` to the demonstration's acceleration with
            ``c0, c1 ~ N(0, perturb_scale^2)``.
        l2: L2 penalty on θ (standardised features).
        demonstration: the demonstrated trajectory: ``"prototype"`` (default: the real future
            in the prototype representation, i.e. its nearest prototype ``gt``, so θ learns to
            rank prototypes against the other prototypes and perturbations of the
            demonstration) or ``"future"`` (the target's raw real future; on the simulator's
            data this ranks prototypes less well, see benchmarks/bench_predictors.py).
        headway_scale: distance scale of the headway features [m].
        timing_scale: time scale of the merge-conflict feature [s].
        max_iter: L-BFGS iteration budget.
        temperature: the prototype costs are divided by this before the softmax (1 = the plain
            max-ent model). ``"auto"`` holds out ``validation_fraction`` of the training cases,
            learns θ on the rest and fits the temperature by maximum likelihood of the held-out
            ground-truth patterns (θ is learned against perturbed candidates, whose spread need
            not match the prototypes').
        validation_fraction: fraction of training cases held out when ``temperature="auto"``.
        random_state: seed of the perturbations and of the validation split.

    Attributes:
        theta_: ``(D,)`` cost weights on standardised features (:data:`IRL_FEATURES` order).
        feature_scale_: ``(D,)`` standard deviations used to standardise the features.
        n_iter_: L-BFGS iterations used; ``train_nll_``: final training NLL.
        temperature_: the temperature used.
    """

    kind = "irl"

    def __init__(
        self,
        n_perturbed: int = 8,
        perturb_scale: float = 0.8,
        l2: float = 1e-3,
        demonstration: str = "prototype",
        headway_scale: float = 5.0,
        timing_scale: float = 1.0,
        max_iter: int = 200,
        temperature: float | str = "auto",
        validation_fraction: float = 0.2,
        random_state: int = 0,
    ) -> None:
        self.n_perturbed = n_perturbed
        self.perturb_scale = perturb_scale
        self.l2 = l2
        self.demonstration = demonstration
        self.headway_scale = headway_scale
        self.timing_scale = timing_scale
        self.max_iter = max_iter
        self.temperature = temperature
        self.validation_fraction = validation_fraction
        self.random_state = random_state

    def _validate_params(self) -> None:
        if int(self.n_perturbed) < 0:
            raise ValueError(f"IRLPredictor.n_perturbed: must be >= 0, got {self.n_perturbed}")
        for name in ("perturb_scale", "headway_scale", "timing_scale"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"IRLPredictor.{name}: must be positive")
        if float(self.l2) < 0:
            raise ValueError(f"IRLPredictor.l2: must be >= 0, got {self.l2}")
        if self.demonstration not in _DEMOS:
            raise ValueError(f"IRLPredictor.demonstration: one of {_DEMOS}, got {self.demonstration!r}")
        if int(self.max_iter) < 1:
            raise ValueError("IRLPredictor.max_iter: must be >= 1")
        if self.temperature != "auto":
            positive_number(self.temperature, "IRLPredictor.temperature ('auto' or a number)")
        if not 0 < float(self.validation_fraction) < 1:
            raise ValueError("IRLPredictor.validation_fraction: must lie in (0, 1)")

    def _features(self, q: QueryBatch, x: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.float64]) -> NDArray[np.float64]:
        return trajectory_features(
            q, x, v, a, headway_scale=float(self.headway_scale), timing_scale=float(self.timing_scale)
        )

    def _candidates(
        self, train: SampleBatch
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        q = train.queries
        n, t = q.n_samples, q.horizon_steps
        if self.demonstration == "future":
            dx, dv, da = (train.target_future[..., i] for i in (0, 2, 3))
        else:
            rows = np.arange(n)
            dx, dv, da = q.prototypes[rows, train.gt], q.proto_v[rows, train.gt], q.proto_a[rows, train.gt]
        p = int(self.n_perturbed)
        rng = np.random.default_rng(self.random_state)
        c = rng.normal(0.0, float(self.perturb_scale), size=(n, p, 2))
        tau = np.arange(1, t + 1) / t
        pa = da[:, None, :] + c[..., :1] + c[..., 1:] * tau
        cur = q.history[:, int(Role.TARGET), -1]
        pv = np.maximum(cur[:, None, None, 2] + np.cumsum(pa, axis=-1) * q.dt, 0.0)
        px = cur[:, None, None, 0] + np.cumsum(pv, axis=-1) * q.dt
        x = np.concatenate([dx[:, None], q.prototypes, px], axis=1)
        v = np.concatenate([dv[:, None], q.proto_v, pv], axis=1)
        a = np.concatenate([da[:, None], q.proto_a, pa], axis=1)
        return x, v, a

    def _fit(self, train: SampleBatch) -> None:
        if self.temperature != "auto" or np.unique(train.case_id).size < 2:
            self._fit_theta(train)
            self.temperature_ = 1.0 if self.temperature == "auto" else float(self.temperature)
            return
        tr, va = split_by_case(train.case_id, float(self.validation_fraction), int(self.random_state))
        self._fit_theta(train.subset(tr))
        held = train.subset(va)
        f = self._features(held.queries, held.queries.prototypes, held.queries.proto_v, held.queries.proto_a)
        self.temperature_ = fit_temperature(-(f / self.feature_scale_) @ self.theta_, held.gt)

    def _fit_theta(self, train: SampleBatch) -> None:
        q = train.queries
        x, v, a = self._candidates(train)
        f = self._features(q, x, v, a)  # (N, C, D); candidate 0 is the demonstration
        flat = f.reshape(-1, f.shape[-1])
        if not np.all(np.isfinite(flat)):
            raise ValueError("IRLPredictor.fit: the trajectory features are not finite "
                             "(samples with inf / NaN states?)")
        with np.errstate(over="ignore", invalid="ignore"):
            scale = flat.std(axis=0)
        if not np.all(np.isfinite(scale)):
            # features near the float range (x 1e150) overflow in the squares: the std of
            # each column in units of its largest |value| instead
            big = np.max(np.abs(flat), axis=0)
            big = np.where(big > 0, big, 1.0)
            scale = (flat / big).std(axis=0) * big
        scale = np.where((scale > 1e-12) & np.isfinite(scale), scale, 1.0)
        f = (f - flat.mean(axis=0)) / scale
        f_demo = f[:, 0]
        l2 = float(self.l2)
        n = f.shape[0]

        def nll(theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            s = -(f @ theta)  # (N, C)
            lse = logsumexp(s, axis=1)
            w = np.exp(s - lse[:, None])
            val = float(np.mean(f_demo @ theta + lse) + l2 * theta @ theta)
            grad = (f_demo - np.einsum("nc,ncd->nd", w, f)).sum(axis=0) / n + 2 * l2 * theta
            return val, grad

        res = minimize(
            nll, np.zeros(f.shape[-1]), jac=True, method="L-BFGS-B",
            options={"maxiter": int(self.max_iter)},
        )  # fmt: skip
        self.theta_ = np.asarray(res.x, dtype=np.float64)
        self.feature_scale_ = scale
        self.n_iter_ = int(res.nit)
        self.train_nll_ = float(res.fun)

    def cost(self, queries: QueryBatch) -> NDArray[np.float64]:
        """Cost ``θᵀ f`` of each prototype, ``(N, M)`` (lower is more likely)."""
        self._check_queries(queries)
        f = self._features(queries, queries.prototypes, queries.proto_v, queries.proto_a)
        return (f / self.feature_scale_) @ self.theta_

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        return -self.cost(queries) / self.temperature_

    def feature_weights(self) -> dict[str, float]:
        """θ per feature name (weights of standardised features; > 0 penalises the feature)."""
        self._check_fitted()
        return dict(zip(IRL_FEATURES, (float(t) for t in self.theta_)))

    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        return (
            {"theta": self.theta_, "feature_scale": self.feature_scale_},
            {"n_iter": self.n_iter_, "train_nll": self.train_nll_, "temperature": self.temperature_},
        )

    def _state_spec(self, extra: dict[str, Any]) -> dict[str, ArraySpec]:
        d = (len(IRL_FEATURES),)
        return {"theta": ArraySpec(d), "feature_scale": ArraySpec(d, positive=True)}

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:
        self.theta_ = np.asarray(arrays["theta"], dtype=np.float64)
        self.feature_scale_ = np.asarray(arrays["feature_scale"], dtype=np.float64)
        self.n_iter_ = int(header_number(extra["n_iter"], "n_iter", integer=True))
        self.train_nll_ = header_number(extra["train_nll"], "train_nll", finite=False)
        self.temperature_ = positive_number(extra["temperature"], "temperature")
