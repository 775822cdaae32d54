"""Scoring a predictor on prediction samples: the one fit-and-score of ``bench`` and ``evaluate``.

:func:`score` gives ``B G C D Bc`` (:func:`eval.metrics.brier_decomposition`), the sample count,
the normalisation and, with ``n_boot > 0``, the bootstrap intervals by case
(:func:`eval.bootstrap.bootstrap_ci`); :func:`fit_and_score` fits a predictor (unless it is
already fitted), predicts and scores.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eval.bootstrap import bootstrap_ci
from eval.metrics import brier_decomposition
from merge_env.backends import fixed_torch_threads
from predictors.family import predict_with_truth

__all__ = ["SCORE_KEYS", "fit_and_score", "score"]

SCORE_KEYS = ("B", "G", "C", "D", "Bc")
"""The metrics of a score, in table order."""


def score(
    probs: Any, test: Any, *, normalisation: str, n_boot: int, level: float, seed: int,
    per_sample: bool = False,
) -> dict[str, Any]:
    """Scores of ``probs (N, M)`` on the samples ``test`` (a :class:`merge_env.samples.SampleBatch`).

    Returns:
        ``{B, G, C, D, Bc, n_samples, normalisation}``, with ``n_boot > 0`` also ``ci`` (metric
        -> ``[lo, hi]``, cases resampled ``n_boot`` times with ``seed``) and ``ci_level``, with
        ``per_sample`` also ``per_sample`` (metric -> ``(N,)`` contributions, rounded to 1e-10).
    """
    probs = np.asarray(probs, dtype=np.float64)
    crit = test.queries.criticality
    scores = brier_decomposition(probs, test.gt, crit, normalisation=normalisation)
    out: dict[str, Any] = {k: float(scores[k]) for k in SCORE_KEYS}
    out["n_samples"] = int(scores["n_samples"])
    out["normalisation"] = normalisation
    if n_boot > 0:
        ci = bootstrap_ci(
            probs, test.gt, crit, test.case_id, n_boot=n_boot, level=level, seed=seed,
            normalisation=normalisation,
        )  # fmt: skip
        out["ci"] = {k: [float(ci[k][0]), float(ci[k][1])] for k in SCORE_KEYS}
        out["ci_level"] = level
    if per_sample:
        out["per_sample"] = {
            k: np.asarray(v, dtype=np.float64).round(10).tolist() for k, v in scores["per_sample"].items()
        }
    return out


def fit_and_score(
    model: Any, *, train: Any, test: Any, normalisation: str, n_boot: int, level: float, seed: int,
    per_sample: bool = False,
) -> tuple[dict[str, Any], NDArray[np.float64], dict[str, float]]:
    """Fit ``model`` on ``train`` (None: it is fitted already), predict ``test`` and :func:`score` it.

    Runs torch on one thread (:func:`merge_env.backends.fixed_torch_threads`): the predictors'
    networks are small, thread hand-offs cost more than they save on a loaded machine, and the
    scores must not depend on the process or back end the unit runs in. A family member that
    mixes with the oracle gets the ground truth (:func:`predictors.family.predict_with_truth`).

    Returns:
        ``(scores, probs (N, M), timings)``: :func:`score`'s dict, the predicted probabilities and
        ``{"fit_s", "predict_s"}`` [s] (``fit_s`` 0 without ``train``).
    """
    timings = {"fit_s": 0.0}
    with fixed_torch_threads(1):
        if train is not None:
            ts = time.perf_counter()
            model.fit(train)
            timings["fit_s"] = time.perf_counter() - ts
        ts = time.perf_counter()
        probs = predict_with_truth(model, test.queries, test.gt)
        timings["predict_s"] = time.perf_counter() - ts
    res = score(probs, test, normalisation=normalisation, n_boot=n_boot, level=level, seed=seed,
                per_sample=per_sample)
    return res, probs, timings
