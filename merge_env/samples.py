"""Prediction queries and labelled samples (docs/DESIGN.md section 3), as batched arrays.

A :class:`QueryBatch` is what a predictor sees: for each of ``N`` prediction instants ``k``, the
history of host, target and front, the host plan over the horizon, and the ``M`` prototype
trajectories of the target built for that plan with their criticalities. A :class:`SampleBatch`
adds the ground truth: the target's real future, the nearest prototype ``gt`` and provenance.

Shapes use ``N`` samples, ``R = 3`` roles (:class:`merge_env.config.Role` order: host, target,
front), ``H1 = history_steps + 1`` history frames ``k-H..k`` (the last is the current frame),
``T = horizon_steps`` future frames ``k+1..k+T`` and ``M`` patterns. Channels of state arrays are
``(x, y, v, a)`` in m, m, m/s, m/s^2.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.checks import check_finite, check_positive, check_shape

__all__ = ["DEFAULT_PATTERNS", "QueryBatch", "SampleBatch", "split_by_case"]

DEFAULT_PATTERNS: tuple[str, ...] = ("yield_strong", "yield_mild", "pass_mild", "pass_strong")
"""Default M = 4 reaction patterns, from least to most aggressive (increasing criticality)."""


def _freeze(obj: Any, name: str, dtype: Any) -> None:
    arr = np.array(getattr(obj, name), dtype=dtype, copy=True)
    arr.setflags(write=False)
    object.__setattr__(obj, name, arr)


@dataclass(frozen=True, eq=False)
class QueryBatch:
    """What a reaction predictor is asked: ``N`` (state, host plan, prototypes) queries.

    Attributes:
        history: ``(N, 3, H1, 4)`` states of host, target, front at frames ``k-H..k``.
        dims: ``(N, 3, 2)`` body ``(length, width)`` of host, target, front [m].
        host_plan: ``(N, T, 2)`` host ``(x, y)`` at frames ``k+1..k+T`` [m] (the candidate plan,
            or the logged future in offline evaluation).
        prototypes: ``(N, M, T)`` target ``x`` per pattern at frames ``k+1..k+T`` [m].
        proto_v: ``(N, M, T)`` target speed per pattern [m/s].
        proto_a: ``(N, M, T)`` target acceleration per pattern [m/s^2].
        infeasible: ``(N, M)`` True where a pattern's QP needed slack (its targets could not all
            be met within the bounds); such prototypes are still usable trajectories.
        criticality: ``(N, M)`` Cr_j = 1/TTC of the target's front to the merging point [1/s],
            capped (see :mod:`merge_env.prediction.criticality`).
        merge_point: ``(N,)`` longitudinal merging point x_mp of the host plan [m].
        ramp_end: ``(N,)`` longitudinal position of the end of the full-width ramp lane [m].
        merge_edge: ``(N,)`` lateral position of the line between merge and ramp lane [m].
        pattern_names: the ``M`` pattern names, least to most aggressive.
        dt: time step [s].
    """

    history: NDArray[np.float64]
    dims: NDArray[np.float64]
    host_plan: NDArray[np.float64]
    prototypes: NDArray[np.float64]
    proto_v: NDArray[np.float64]
    proto_a: NDArray[np.float64]
    infeasible: NDArray[np.bool_]
    criticality: NDArray[np.float64]
    merge_point: NDArray[np.float64]
    ramp_end: NDArray[np.float64]
    merge_edge: NDArray[np.float64]
    pattern_names: tuple[str, ...] = DEFAULT_PATTERNS
    dt: float = 0.1

    _FLOAT = (
        "history", "dims", "host_plan", "prototypes", "proto_v", "proto_a",
        "criticality", "merge_point", "ramp_end", "merge_edge",
    )  # fmt: skip
    _ARRAYS = (*_FLOAT, "infeasible")

    def __post_init__(self) -> None:
        for name in self._FLOAT:
            _freeze(self, name, np.float64)
        _freeze(self, "infeasible", np.bool_)
        object.__setattr__(self, "pattern_names", tuple(str(p) for p in self.pattern_names))
        object.__setattr__(self, "dt", float(self.dt))
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field if shapes or values are inconsistent."""
        c = "QueryBatch"
        n, m = self.n_samples, self.n_patterns
        check_shape(c, "history", self.history, (None, 3, None, 4))
        h1, t = self.history.shape[2], self.host_plan.shape[1] if self.host_plan.ndim == 3 else 0
        if h1 < 1:
            raise ValueError(f"{c}.history: needs at least the current frame")
        check_shape(c, "dims", self.dims, (n, 3, 2))
        check_shape(c, "host_plan", self.host_plan, (n, None, 2))
        if t < 1:
            raise ValueError(f"{c}.host_plan: needs at least one future step")
        if m < 2:
            raise ValueError(f"{c}.pattern_names: needs at least 2 patterns, got {m}")
        if len(set(self.pattern_names)) != m:
            raise ValueError(f"{c}.pattern_names: names must be unique, got {self.pattern_names}")
        for name in ("prototypes", "proto_v", "proto_a"):
            check_shape(c, name, getattr(self, name), (n, m, t))
        check_shape(c, "infeasible", self.infeasible, (n, m))
        check_shape(c, "criticality", self.criticality, (n, m))
        for name in ("merge_point", "ramp_end", "merge_edge"):
            check_shape(c, name, getattr(self, name), (n,))
        for name in self._FLOAT:
            check_finite(c, name, getattr(self, name))
        check_positive(c, "dims", self.dims, "m")
        if np.any(self.criticality < 0):
            raise ValueError(f"{c}.criticality: must be non-negative (1/TTC)")
        check_positive(c, "dt", self.dt, "s")

    @property
    def n_samples(self) -> int:
        """Number of queries N."""
        return int(self.history.shape[0])

    @property
    def n_patterns(self) -> int:
        """Number of patterns M."""
        return len(self.pattern_names)

    @property
    def horizon_steps(self) -> int:
        """Number of future steps T."""
        return int(self.host_plan.shape[1])

    def __len__(self) -> int:
        return self.n_samples

    def subset(self, idx: NDArray[Any] | slice | Sequence[int]) -> QueryBatch:
        """The queries at ``idx`` (index array, boolean mask or slice).

        A slice of this (validated, read-only) batch is a valid batch: its rows are views of
        this batch's, taken without copying or validating again (the batched what-if slices
        every scene's queries out of one batch); an index array or mask copies and validates."""
        if isinstance(idx, slice):
            out = object.__new__(type(self))
            for f in fields(self):
                v = getattr(self, f.name)
                object.__setattr__(out, f.name, v[idx] if f.name in self._ARRAYS else v)
            return out
        return replace(self, **{f: getattr(self, f)[idx] for f in self._ARRAYS})

    @staticmethod
    def concat(batches: Sequence[QueryBatch]) -> QueryBatch:
        """Concatenate batches with the same pattern set, dt and shapes along ``N``."""
        if not batches:
            raise ValueError("QueryBatch.concat: needs at least one batch")
        first = batches[0]
        for b in batches[1:]:
            if b.pattern_names != first.pattern_names or b.dt != first.dt:
                raise ValueError("QueryBatch.concat: batches differ in pattern_names or dt")
        arrays = {
            f: np.concatenate([getattr(b, f) for b in batches], axis=0)
            for f in (*first._FLOAT, "infeasible")
        }
        return replace(first, **arrays)


@dataclass(frozen=True, eq=False)
class SampleBatch:
    """Labelled prediction samples: queries plus the ground truth.

    Attributes:
        queries: the :class:`QueryBatch` built on the host's logged future.
        target_future: ``(N, T, 4)`` the target's real states at frames ``k+1..k+T``.
        gt: ``(N,)`` index of the prototype nearest to the real target future (RMSE of x).
        proto_rmse: ``(N, M)`` RMSE of x between the real future and each prototype [m].
        outcome: ``(N,)`` case outcome, 0 = yield, 1 = pass.
        case_id: ``(N,)`` case identifier of each sample (str).
        frame: ``(N,)`` prediction frame k.
    """

    queries: QueryBatch
    target_future: NDArray[np.float64]
    gt: NDArray[np.int64]
    proto_rmse: NDArray[np.float64]
    outcome: NDArray[np.int8]
    case_id: NDArray[np.str_]
    frame: NDArray[np.int64]

    def __post_init__(self) -> None:
        _freeze(self, "target_future", np.float64)
        _freeze(self, "gt", np.int64)
        _freeze(self, "proto_rmse", np.float64)
        _freeze(self, "outcome", np.int8)
        _freeze(self, "case_id", np.str_)
        _freeze(self, "frame", np.int64)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field if the labels do not fit the queries."""
        c = "SampleBatch"
        q = self.queries
        if not isinstance(q, QueryBatch):
            raise ValueError(f"{c}.queries: must be a QueryBatch, got {type(q).__name__}")
        n, m, t = q.n_samples, q.n_patterns, q.horizon_steps
        check_shape(c, "target_future", self.target_future, (n, t, 4))
        check_finite(c, "target_future", self.target_future)
        check_shape(c, "gt", self.gt, (n,))
        if n and (self.gt.min() < 0 or self.gt.max() >= m):
            raise ValueError(f"{c}.gt: pattern indices must lie in 0..{m - 1}")
        check_shape(c, "proto_rmse", self.proto_rmse, (n, m))
        check_shape(c, "outcome", self.outcome, (n,))
        if n and not np.all(np.isin(self.outcome, (0, 1))):
            raise ValueError(f"{c}.outcome: must be 0 (yield) or 1 (pass)")
        check_shape(c, "case_id", self.case_id, (n,))
        check_shape(c, "frame", self.frame, (n,))

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return self.queries.n_samples

    def __len__(self) -> int:
        return self.n_samples

    @property
    def pattern_names(self) -> tuple[str, ...]:
        """The M reaction-pattern names, from the queries."""
        return self.queries.pattern_names

    def subset(self, idx: NDArray[Any] | slice | Sequence[int]) -> SampleBatch:
        """The samples at ``idx`` (index array, boolean mask or slice)."""
        label_fields = [f.name for f in fields(self) if f.name != "queries"]
        return replace(
            self,
            queries=self.queries.subset(idx),
            **{f: getattr(self, f)[idx] for f in label_fields},
        )

    @staticmethod
    def concat(batches: Sequence[SampleBatch]) -> SampleBatch:
        """Concatenate sample batches along ``N``."""
        if not batches:
            raise ValueError("SampleBatch.concat: needs at least one batch")
        label_fields = [f.name for f in fields(batches[0]) if f.name != "queries"]
        return SampleBatch(
            queries=QueryBatch.concat([b.queries for b in batches]),
            **{f: np.concatenate([getattr(b, f) for b in batches]) for f in label_fields},
        )


def split_by_case(
    case_ids: Sequence[str] | NDArray[np.str_],
    test_fraction: float,
    seed: int | np.random.Generator,
    *,
    by: str = "cases",
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Split sample indices into train and test by **case**, never by frame.

    Args:
        case_ids: ``(N,)`` case identifier of each sample.
        test_fraction: the share held out for testing, in (0, 1): of the *cases* when
            ``by="cases"``, of the *samples* when ``by="samples"`` (whole cases are drawn in a
            seeded random order until the test split holds the share of samples closest to it).
        seed: seed or generator; the same seed gives the same split.
        by: ``"cases"`` or ``"samples"``.

    Returns:
        ``(train_idx, test_idx)``: sorted sample indices; no case appears in both, and both
        splits hold at least one case.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"split_by_case: test_fraction must lie in (0, 1), got {test_fraction}")
    if by not in ("cases", "samples"):
        raise ValueError(f"split_by_case: by must be 'cases' or 'samples', got {by!r}")
    ids = np.asarray(case_ids).astype(str)
    uniq, inverse, counts = np.unique(ids, return_inverse=True, return_counts=True)
    if uniq.size < 2:
        raise ValueError("split_by_case: needs samples from at least 2 cases")
    rng = np.random.default_rng(seed)
    order = rng.permutation(uniq.size)
    if by == "cases":
        n_test = min(max(1, round(test_fraction * uniq.size)), uniq.size - 1)
    else:
        cum = np.cumsum(counts[order])
        # the prefix of the shuffled cases whose sample count is closest to the target
        n_test = int(np.argmin(np.abs(cum - test_fraction * ids.size))) + 1
        n_test = min(max(1, n_test), uniq.size - 1)
    is_test_case = np.zeros(uniq.size, dtype=bool)
    is_test_case[order[:n_test]] = True
    is_test = is_test_case[inverse]
    return np.flatnonzero(~is_test), np.flatnonzero(is_test)
