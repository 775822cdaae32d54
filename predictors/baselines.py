"""Baseline predictors that give every results table a floor.

- :class:`UniformPredictor` (``uniform``): ``P_j = 1 / M``; its Brier score is
  ``(M - 1) / M^2`` (0.1875 for M = 4).
- :class:`ConstantVelocityPredictor` (``cv``): extrapolates the target at its current speed and
  scores each prototype by ``softmax(-RMSE_j / scale)``, with RMSE of ``x`` over the horizon
  between the extrapolation and prototype ``j``; ``scale`` is fitted by maximum likelihood of the
  ground-truth patterns unless given.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar
from scipy.special import log_softmax

from merge_env.config import Role
from merge_env.samples import QueryBatch, SampleBatch
from predictors.base import ReactionPredictor, header_number, positive_number

__all__ = ["ConstantVelocityPredictor", "UniformPredictor"]


class UniformPredictor(ReactionPredictor):
    """Every pattern equally likely. Learns nothing but the pattern set.

    Args:
        random_state: unused (the predictor is deterministic); accepted like every predictor's.
    """

    kind = "uniform"
    rows_independent = True  # every row the same constant

    def __init__(self, random_state: int = 0) -> None:
        self.random_state = random_state  # unused (deterministic); kept for a uniform interface

    def _fit(self, train: SampleBatch) -> None:
        self.n_train_ = int(train.n_samples)

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        return np.zeros((queries.n_samples, queries.n_patterns))

    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        return {}, {"n_train": self.n_train_}

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:
        self.n_train_ = int(header_number(extra["n_train"], "n_train", integer=True))
        if self.n_train_ < 0:
            raise ValueError(f"n_train: must be >= 0, got {self.n_train_}")


def _cv_rmse(queries: QueryBatch) -> NDArray[np.float64]:
    cur = queries.history[:, int(Role.TARGET), -1]
    t = queries.dt * np.arange(1, queries.horizon_steps + 1)
    x_cv = cur[:, None, 0] + cur[:, None, 2] * t  # (N, T)
    return np.sqrt(np.mean((queries.prototypes - x_cv[:, None, :]) ** 2, axis=-1))


class ConstantVelocityPredictor(ReactionPredictor):
    """Kinematic baseline: constant-velocity extrapolation scored against the prototypes.

    Args:
        scale: RMSE scale [m] of the softmax; ``None`` fits it on the training data by maximum
            likelihood of the ground-truth patterns (bounded to 0.05..100 m).
        random_state: unused (the fit is deterministic); accepted like every predictor's.

    Attributes:
        scale_: the scale used [m].
    """

    kind = "cv"
    rows_independent = True  # row-wise RMSE and softmax (checked by predictors.conformance)

    def __init__(self, scale: float | None = None, random_state: int = 0) -> None:
        self.scale = scale
        self.random_state = random_state

    def _validate_params(self) -> None:
        if self.scale is not None:
            positive_number(self.scale, "ConstantVelocityPredictor.scale")

    def _fit(self, train: SampleBatch) -> None:
        if self.scale is not None:
            self.scale_ = float(self.scale)
            return
        rmse = _cv_rmse(train.queries)
        gt = train.gt
        rows = np.arange(len(gt))

        def nll(log_s: float) -> float:
            lp = log_softmax(-rmse / np.exp(log_s), axis=1)
            return float(-lp[rows, gt].mean())

        res = minimize_scalar(nll, bounds=(np.log(0.05), np.log(100.0)), method="bounded")
        self.scale_ = float(np.exp(res.x))

    def _predict_log_scores(self, queries: QueryBatch) -> NDArray[np.float64]:
        return -_cv_rmse(queries) / self.scale_

    def _get_state(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        return {}, {"scale": self.scale_}

    def _set_state(self, arrays: dict[str, NDArray[Any]], extra: dict[str, Any]) -> None:
        self.scale_ = positive_number(extra["scale"], "scale")
