"""Shared conformance checks for reaction predictors, and a tiny synthetic sample generator.

:func:`check_predictor` runs the checks every registered predictor must pass (docs/DESIGN.md
section 7): error before fit, output shape ``(N, M)``, finite, non-negative rows summing to 1
within 1e-6, seeded determinism, identical outputs after a save/load round trip (through the
class and through :func:`predictors.registry.load_model`), a batch of one equals the
corresponding row of a batch, and a clear error for queries with another pattern set.

:func:`make_synthetic_samples` builds a plausible, learnable :class:`SampleBatch` directly from
arrays (no simulator): third-party predictor authors can use both to test their plug-ins.
"""

from __future__ import annotations

import inspect
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.road import RoadGeometry
from merge_env.samples import DEFAULT_PATTERNS, QueryBatch, SampleBatch
from predictors import registry
from predictors.base import NotFittedError, PatternMismatchError, ReactionPredictor

__all__ = ["check_predictor", "make_synthetic_samples"]


def make_synthetic_samples(
    n_cases: int = 20,
    samples_per_case: int = 10,
    *,
    pattern_names: Sequence[str] = DEFAULT_PATTERNS,
    seed: int = 0,
    time: TimeConfig = DEFAULT_TIME,
    road: RoadGeometry | None = None,
) -> SampleBatch:
    """A small synthetic, learnable sample batch built from closed-form kinematics.

    Each case draws a target speed, a host position relative to the target and a yield / pass
    decision (more likely ``pass`` when the target is already close to or beside the host's
    rear, or faster than it). The target starts reacting in its history (its current
    acceleration leans toward its pattern), prototypes are first-order acceleration profiles
    toward pattern-specific levels (least to most aggressive), and the real future follows the
    chosen pattern's level with noise. ``gt`` is the nearest prototype by RMSE of ``x``.

    Args:
        n_cases: number of cases (>= 2).
        samples_per_case: prediction instants per case.
        pattern_names: the M >= 2 pattern names, least to most aggressive.
        seed: random seed; the same seed gives bit-identical batches.
        time: time discretisation.
        road: road geometry (default I-80).

    Returns:
        A :class:`SampleBatch` of ``n_cases * samples_per_case`` samples.
    """
    if n_cases < 2 or samples_per_case < 1:
        raise ValueError("make_synthetic_samples: needs n_cases >= 2 and samples_per_case >= 1")
    road = road or RoadGeometry.i80()
    names = tuple(pattern_names)
    m = len(names)
    if m < 2:
        raise ValueError("make_synthetic_samples: needs at least 2 patterns")
    rng = np.random.default_rng(seed)
    dt, t_steps, h = time.dt, time.horizon_steps, time.history_steps
    n = n_cases * samples_per_case
    case = np.repeat(np.arange(n_cases), samples_per_case)

    # case-level draws, then per-sample perturbations
    v_t = np.clip(rng.uniform(3.0, 9.0, n_cases)[case] + rng.normal(0, 0.3, n), 0.5, None)
    dv = rng.normal(0.0, 1.0, n_cases)[case]
    gap_h = rng.uniform(-6.0, 14.0, n_cases)[case] + rng.normal(0, 1.0, n)
    courtesy = rng.normal(0.0, 1.0, n_cases)
    p_pass = 1.0 / (1.0 + np.exp(0.45 * gap_h - 1.0 * (-dv) + courtesy[case]))
    passes = (rng.uniform(size=n_cases) < p_pass[::samples_per_case])[case]
    half = m // 2
    strong = rng.uniform(size=n_cases)[case]
    g_true = np.where(passes, half + (strong * (m - half)).astype(int), (strong * half).astype(int))
    levels = np.linspace(-2.0, 1.2, m)
    a_now = 0.6 * levels[g_true] + rng.normal(0, 0.2, n)

    lt, lh, lf = (np.full(n, 4.5) + rng.uniform(-0.3, 0.3, n) for _ in range(3))
    wt, wh, wf = np.full(n, 1.8), np.full(n, 1.8), np.full(n, 1.8)
    x_t = rng.uniform(120.0, 170.0, n)
    x_h = x_t + gap_h + lh
    v_h = np.clip(v_t + dv, 0.5, None)
    x_f = x_t + rng.uniform(8.0, 25.0, n) + lf
    v_f = np.clip(v_t + rng.normal(0, 1.0, n), 0.5, None)

    # history (N, 3, H1, 4), constant acceleration backwards in time
    s = dt * np.arange(-h, 1)  # (H1,)
    def hist(x0, v0, a0, y0):
        v = np.clip(v0[:, None] + a0[:, None] * s, 0.0, None)
        x = x0[:, None] + v0[:, None] * s + 0.5 * a0[:, None] * s**2
        return np.stack([x, np.broadcast_to(y0[:, None], x.shape), v, np.broadcast_to(a0[:, None], x.shape)], -1)

    y_ramp = np.full(n, road.lane_center(road.ramp_lane))
    y_main = np.full(n, road.lane_center(road.merge_lane))
    history = np.stack(
        [hist(x_h, v_h, np.zeros(n), y_ramp - 0.5), hist(x_t, v_t, a_now, y_main), hist(x_f, v_f, np.zeros(n), y_main)],
        axis=1,
    )
    dims = np.stack([np.stack([lh, wh], -1), np.stack([lt, wt], -1), np.stack([lf, wf], -1)], 1)

    tau = dt * np.arange(1, t_steps + 1)
    host_x = x_h[:, None] + v_h[:, None] * tau
    host_y = (y_ramp - 0.5)[:, None] + (y_main - y_ramp + 0.5)[:, None] * np.clip(tau / time.horizon, 0, 1)
    host_plan = np.stack([host_x, host_y], -1)

    # prototypes (N, M, T): first-order acceleration profiles toward each pattern's level
    a_now_m = a_now[:, None, None]
    a = a_now_m + (levels[None, :, None] - a_now_m) * (1.0 - np.exp(-tau / 0.6))
    pv = np.maximum(v_t[:, None, None] + np.cumsum(a, axis=-1) * dt, 0.0)
    px = x_t[:, None, None] + np.cumsum(pv, axis=-1) * dt
    pa = a

    real_level = levels[g_true] + rng.normal(0, 0.25, n)
    ar = a_now[:, None] + (real_level - a_now)[:, None] * (1.0 - np.exp(-tau / 0.6))
    ar = ar + rng.normal(0, 0.05, (n, t_steps))
    vr = np.maximum(v_t[:, None] + np.cumsum(ar, axis=-1) * dt, 0.0)
    xr = x_t[:, None] + np.cumsum(vr, axis=-1) * dt
    target_future = np.stack([xr, np.broadcast_to(y_main[:, None], xr.shape), vr, ar], -1)

    rmse = np.sqrt(np.mean((px - xr[:, None, :]) ** 2, axis=-1))
    gt = rmse.argmin(axis=1)

    merge_point = host_x[:, 0] - lh
    reached = px >= merge_point[:, None, None]
    first = np.where(reached.any(-1), tau[reached.argmax(-1)], np.inf)
    beyond = time.horizon + np.maximum(merge_point[:, None] - px[..., -1], 0) / np.maximum(pv[..., -1], 1e-3)
    ttc = np.where(np.isfinite(first), first, beyond)
    ttc = np.where(x_t[:, None] >= merge_point[:, None], 0.0, ttc)
    crit = np.minimum(np.divide(1.0, ttc, out=np.full_like(ttc, np.inf), where=ttc > 0), 10.0)

    queries = QueryBatch(
        history=history,
        dims=dims,
        host_plan=host_plan,
        prototypes=px,
        proto_v=pv,
        proto_a=pa,
        infeasible=np.zeros((n, m), dtype=bool),
        criticality=crit,
        merge_point=merge_point,
        ramp_end=np.full(n, road.ramp_end),
        merge_edge=np.full(n, road.merge_edge),
        pattern_names=names,
        dt=dt,
    )
    return SampleBatch(
        queries=queries,
        target_future=target_future,
        gt=gt,
        proto_rmse=rmse,
        outcome=(gt >= half).astype(np.int8),
        case_id=np.array([f"syn/{seed}/{c}" for c in case]),
        frame=np.tile(np.arange(samples_per_case), n_cases) + 100,
    )


def _fresh(factory: Callable[..., ReactionPredictor], params: dict[str, Any], seed: int) -> ReactionPredictor:
    kw = dict(params)
    try:
        sig = inspect.signature(factory)
        if "random_state" in sig.parameters:
            kw.setdefault("random_state", seed)
    except (TypeError, ValueError):
        pass
    return factory(**kw)


def check_predictor(
    factory: Callable[..., ReactionPredictor] | str,
    train: SampleBatch | None = None,
    test: QueryBatch | None = None,
    *,
    params: dict[str, Any] | None = None,
    seed: int = 0,
    tmp_dir: str | Path | None = None,
    atol: float = 1e-9,
) -> None:
    """Run the shared conformance checks on a predictor.

    Args:
        factory: a registry name or a callable returning an unfitted predictor.
        train: training samples (default: a small synthetic batch).
        test: queries to predict (default: another synthetic batch).
        params: hyperparameters passed to the factory (e.g. small training budgets).
        seed: ``random_state`` given to factories that take one.
        tmp_dir: directory for the save/load round trip (default: a temporary directory).
        atol: tolerance of the batch-of-one check (round trips must be exact).

    Raises:
        AssertionError: a check failed (the message says which).
    """

    if isinstance(factory, str):
        name = factory
        factory = registry.get_factory(name)
    params = dict(params or {})
    train = train if train is not None else make_synthetic_samples(12, 8, seed=101)
    test = test if test is not None else make_synthetic_samples(4, 5, seed=202).queries
    n, m = test.n_samples, test.n_patterns

    model = _fresh(factory, params, seed)
    assert isinstance(model, ReactionPredictor), "factory must return a ReactionPredictor"
    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        for call in (lambda: model.predict_proba(test), lambda: model.save(Path(d) / "unfitted")):
            try:
                call()
            except NotFittedError:
                pass
            else:
                raise AssertionError("using the predictor before fit must raise NotFittedError")
    assert model.get_params() is not None
    assert model.fit(train) is model, "fit must return self"
    p = model.predict_proba(test)
    assert isinstance(p, np.ndarray) and p.shape == (n, m), f"shape {getattr(p, 'shape', None)} != {(n, m)}"
    assert np.all(np.isfinite(p)), "probabilities must be finite"
    assert np.all(p >= 0), "probabilities must be non-negative"
    assert np.allclose(p.sum(axis=1), 1.0, atol=1e-6, rtol=0), "rows must sum to 1 within 1e-6"

    p2 = _fresh(factory, params, seed).fit(train).predict_proba(test)
    assert np.array_equal(p, p2), "same seed must give identical outputs"

    for i in (0, n - 1):
        one = model.predict_proba(test.subset([i]))
        assert np.allclose(one[0], p[i], atol=atol, rtol=0), f"batch of one != row {i} of the batch"
    if getattr(type(model), "rows_independent", False) is True:
        # the batch contract (ReactionPredictor.rows_independent): every row bit for bit the
        # same in any batch: alone, in slices, reversed, and repeated inside a larger batch
        for i in range(n):
            assert np.array_equal(model.predict_proba(test.subset([i]))[0], p[i]), \
                f"rows_independent: row {i} alone differs from row {i} of the batch"
        half = n // 2
        parts = np.concatenate([model.predict_proba(test.subset(slice(0, half))),
                                model.predict_proba(test.subset(slice(half, n)))])
        assert np.array_equal(parts, p), "rows_independent: the batch's halves differ from the batch"
        rev = np.arange(n)[::-1]
        assert np.array_equal(model.predict_proba(test.subset(rev)), p[rev]), \
            "rows_independent: the reversed batch differs"
        big = np.tile(np.arange(n), 3)
        assert np.array_equal(model.predict_proba(test.subset(big)), p[big]), \
            "rows_independent: a larger batch holding the rows differs"

    with tempfile.TemporaryDirectory(dir=tmp_dir) as d:
        path = model.save(Path(d) / "model.npz")
        p3 = type(model).load(path).predict_proba(test)
        assert np.array_equal(p, p3), "save/load round trip must give identical outputs"
        p4 = registry.load_model(path).predict_proba(test)
        assert np.array_equal(p, p4), "registry.load_model round trip must give identical outputs"

    other = tuple(f"{nm}_x" for nm in test.pattern_names)
    try:
        model.predict_proba(replace(test, pattern_names=other))
    except PatternMismatchError:
        pass
    else:
        raise AssertionError("queries with another pattern set must raise PatternMismatchError")
