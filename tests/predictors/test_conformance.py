"""The shared conformance check over every registered predictor, and the check's own teeth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from merge_env.samples import QueryBatch, SampleBatch
from predictors import registry
from predictors.base import ReactionPredictor
from predictors.conformance import check_predictor, make_synthetic_samples

torch.set_num_threads(1)

# small training budgets so the whole module runs in seconds
FAST_PARAMS = {
    "hmm": {"n_iter": 5, "n_mix": 2},
    "mdn": {"n_epochs": 2, "hidden": (16,)},
    "irl": {"n_perturbed": 4, "max_iter": 50},
}


@pytest.fixture(scope="module")
def data() -> tuple[SampleBatch, QueryBatch]:
    return make_synthetic_samples(12, 8, seed=101), make_synthetic_samples(4, 5, seed=202).queries


@pytest.mark.parametrize("name", ["uniform", "cv", "hmm", "mdn", "irl"])
def test_builtin_predictors_conform(name: str, data, tmp_path) -> None:
    train, test = data
    check_predictor(name, train, test, params=FAST_PARAMS.get(name), tmp_dir=tmp_path)


def test_every_available_predictor_conforms(data, tmp_path) -> None:
    train, test = data
    for name in registry.available():
        check_predictor(name, train, test, params=FAST_PARAMS.get(name), tmp_dir=tmp_path)


def test_synthetic_samples_are_seeded_and_labelled() -> None:
    a = make_synthetic_samples(5, 4, seed=3)
    b = make_synthetic_samples(5, 4, seed=3)
    c = make_synthetic_samples(5, 4, seed=4)
    assert np.array_equal(a.queries.history, b.queries.history)
    assert np.array_equal(a.target_future, b.target_future)
    assert not np.array_equal(a.queries.history, c.queries.history)
    # gt is the nearest prototype by RMSE of x
    rmse = np.sqrt(np.mean((a.queries.prototypes - a.target_future[:, None, :, 0]) ** 2, -1))
    assert np.array_equal(a.gt, rmse.argmin(1))
    assert a.n_samples == 20 and len(np.unique(a.case_id)) == 5
    with pytest.raises(ValueError):
        make_synthetic_samples(1, 4)


class _Unnormalised(ReactionPredictor):
    kind = "test_unnormalised"

    def __init__(self, random_state: int = 0) -> None:
        self.random_state = random_state

    def _fit(self, train: SampleBatch) -> None:
        self.w_ = 1.0

    def _predict_log_scores(self, queries: QueryBatch) -> np.ndarray:
        return np.zeros((queries.n_samples, queries.n_patterns))

    def predict_proba(self, queries: QueryBatch) -> np.ndarray:  # bypasses the normalisation
        self._check_queries(queries)
        return np.full((queries.n_samples, queries.n_patterns), 0.3)


class _Random(_Unnormalised):
    kind = "test_random"

    def predict_proba(self, queries: QueryBatch) -> np.ndarray:
        self._check_queries(queries)
        p = np.random.default_rng().uniform(size=(queries.n_samples, queries.n_patterns))
        return p / p.sum(1, keepdims=True)


class _Lazy(_Unnormalised):
    kind = "test_lazy"

    def _check_fitted(self) -> None:  # forgets to complain before fit
        if not hasattr(self, "pattern_names_"):
            self.pattern_names_ = ("yield_strong", "yield_mild", "pass_mild", "pass_strong")
            self.n_patterns_ = 4

    def predict_proba(self, queries: QueryBatch) -> np.ndarray:
        return ReactionPredictor.predict_proba(self, queries)


@pytest.mark.parametrize(
    ("cls", "msg"),
    [(_Unnormalised, "sum to 1"), (_Random, "identical"), (_Lazy, "NotFittedError")],
)
def test_conformance_check_catches_broken_predictors(cls, msg, data) -> None:
    train, test = data
    with pytest.raises(AssertionError, match=msg):
        check_predictor(cls, train, test)


class _BatchSized(ReactionPredictor):
    """Claims the batch contract but its scores move with the batch size, by far less than the
    batch-of-one tolerance: its rows change with the batch, which the conformance check must
    catch."""

    kind = "test_batch_sized"
    rows_independent = True

    def __init__(self, random_state: int = 0) -> None:
        self.random_state = random_state

    def _fit(self, train: SampleBatch) -> None:
        pass

    def _predict_log_scores(self, queries: QueryBatch) -> np.ndarray:
        x_end = queries.prototypes[:, :, -1]
        drift = 1e-12 * queries.n_samples * np.arange(queries.n_patterns)
        return -np.abs(x_end - x_end[:, :1]) / 10.0 + drift


def test_a_false_batch_contract_fails_the_check(data, tmp_path) -> None:
    train, test = data
    # it passes the batch-of-one check (a tolerance) that runs first, and fails the contract's
    with pytest.raises(AssertionError, match="rows_independent: row 0 alone differs"):
        check_predictor(_BatchSized, train, test, tmp_dir=tmp_path)
