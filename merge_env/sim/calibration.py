"""Calibration of a driver preset to merge-statistics targets (``mergebench calibrate``).

The preset's behaviour parameters (a :class:`ParamSpec` list, :data:`DEFAULT_SPACE`) are fitted
so that :mod:`merge_env.data.stats` of simulated cases match target quantiles (a reference JSON
such as the shipped NGSIM figures, or the ``stats`` of a real case set). The optimiser is
optuna's TPE sampler (seeded) with an SQLite trial database, so an interrupted run continues the
same study when started again with the same storage; every trial simulates the same scenario
seeds with the batched simulator (common random numbers: differences between trials come from
the parameters only).

Loss: the mean over every target quantile ``q`` of every target quantity of
``((sim_q - target_q) / scale)^2`` with ``scale = max(|target_q|, floor)`` and a floor per unit
(:data:`SCALE_FLOOR`: 0.5 s, 3 m, 0.5 m/s, ...), plus a penalty when fewer than 90 % of the
scenarios end in a merge.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from merge_env.backends import BackendConfig, BackendKind, map_tasks
from merge_env.config import Outcome
from merge_env.data.stats import QUANTILES, UNITS, merge_samples, summary
from merge_env.sim.drivers import DriverPreset, get_preset
from merge_env.sim.simulator import simulate_cases

__all__ = [
    "DEFAULT_SPACE",
    "SCALE_FLOOR",
    "CalibrationResult",
    "ParamSpec",
    "apply_params",
    "calibrate",
    "evaluate_preset",
    "report_table",
    "suggest",
    "target_loss",
    "target_rows",
    "trial_loss",
]

SCALE_FLOOR: Mapping[str, float] = {"s": 0.5, "m": 3.0, "m/s": 0.5, "m/s^2": 0.2, "-": 0.1,
                                    "share": 0.1}
"""Smallest error scale per unit: an error of this size counts as 1 (loss units)."""

_STAT_NAMES = (*tuple(name for name, _ in QUANTILES), "mean")


@dataclass(frozen=True)
class ParamSpec:
    """One calibrated parameter of a :class:`DriverPreset`.

    Attributes:
        path: dotted field path in the preset, e.g. ``"host.crit_lead_median"`` or
            ``"traffic_speed"``.
        low, high: search range.
        log: search on a log scale.
        mode: ``"set"`` (the field takes the value) or ``"scale"`` (every element of a numeric
            tuple field, or the number, is multiplied by the value: keeps ranges ordered).
    """

    path: str
    low: float
    high: float
    log: bool = False
    mode: str = "set"

    def __post_init__(self) -> None:
        if not self.low < self.high:
            raise ValueError(f"ParamSpec({self.path}).low: need low < high, got {self.low}, {self.high}")
        if self.mode not in ("set", "scale"):
            raise ValueError(f"ParamSpec({self.path}).mode: 'set' or 'scale', got {self.mode!r}")


DEFAULT_SPACE: tuple[ParamSpec, ...] = (
    ParamSpec("traffic_speed", 0.6, 1.4, mode="scale"),
    ParamSpec("host.speed_ratio", 0.6, 1.6, mode="scale"),
    ParamSpec("host.desired_ratio", 0.7, 1.5, mode="scale"),
    ParamSpec("host.crit_lead_median", 0.05, 1.5, log=True),
    ParamSpec("host.crit_lag_median", 0.05, 1.5, log=True),
    ParamSpec("host.min_space", 0.5, 6.0),
    ParamSpec("host.lc_median", 2.5, 7.0),
    ParamSpec("host.seek_headway", 0.15, 1.0),
    ParamSpec("host.seek_speed_gain", 0.0, 3.0),
    ParamSpec("target.bias", -2.0, 3.0),
    ParamSpec("target.yield_gap", 0.0, 4.0),
    ParamSpec("target.yield_headway", 0.2, 1.0),
    ParamSpec("gap_factor", 0.6, 1.6, mode="scale"),
)
"""Parameters :func:`calibrate` fits by default (critical gaps, host and traffic speeds, space
gaps, lane-change duration, the host's squeeze (headway factor and speed gain while seeking),
the target's yield bias and gap, the traffic's initial headways)."""


def _get(obj: Any, path: str) -> Any:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _with(obj: Any, parts: Sequence[str], value: Any) -> Any:
    if len(parts) == 1:
        return dataclasses.replace(obj, **{parts[0]: value})
    return dataclasses.replace(obj, **{parts[0]: _with(getattr(obj, parts[0]), parts[1:], value)})


def apply_params(preset: DriverPreset, space: Sequence[ParamSpec], values: Mapping[str, float]) -> DriverPreset:
    """The preset with each parameter of ``space`` set (or scaled) to ``values[path]``.

    Raises:
        ValueError: if a path names no field, or the result is not a valid preset.
    """
    out = preset
    for spec in space:
        if spec.path not in values:
            continue
        try:
            cur = _get(preset, spec.path)
        except AttributeError:
            raise ValueError(f"ParamSpec.path: {spec.path!r} names no field of DriverPreset") from None
        val = float(values[spec.path])
        if spec.mode == "scale":
            new = tuple(float(c) * val for c in cur) if isinstance(cur, tuple) else float(cur) * val
        else:
            new = val
        out = _with(out, spec.path.split("."), new)
    return out


def target_rows(targets: Mapping[str, Any]) -> list[tuple[str, str, float]]:
    """``(key, stat, value)`` of every numeric target quantile / mean in a reference mapping."""
    rows = []
    for key, q in targets.get("quantities", {}).items():
        for name in _STAT_NAMES:
            if isinstance(q.get(name), (int, float)):
                rows.append((key, name, float(q[name])))
    return rows


def target_loss(stats: Mapping[str, Mapping[str, float]], targets: Mapping[str, Any],
                ok_share: float = 1.0, yield_share: float = 0.5) -> float:
    """The calibration loss of ``stats`` (a :func:`merge_env.data.stats.summary`) against ``targets``.

    ``ok_share`` (scenarios that merged) below 0.9 and ``yield_share`` (cases the target
    yielded) outside 0.3-0.7 are penalised: both outcomes must stay common (docs/DESIGN.md 4).
    """
    rows = target_rows(targets)
    if not rows:
        raise ValueError("targets: no numeric quantiles to calibrate to")
    errs = []
    for key, name, val in rows:
        sim = stats.get(key, {}).get(name, math.nan)
        scale = max(abs(val), SCALE_FLOOR[UNITS[key]])
        errs.append(((sim - val) / scale) ** 2 if math.isfinite(sim) else 25.0)
    return float(np.mean(errs) + 5.0 * max(0.0, 0.9 - ok_share)
                 + 5.0 * max(0.0, abs(yield_share - 0.5) - 0.2))


def evaluate_preset(preset: DriverPreset, seeds: Sequence[int]) -> tuple[dict[str, Any], float, float]:
    """Simulate ``seeds`` with ``preset``: ``(stats summary, share of scenarios that merged,
    share of cases in which the target yielded)``."""

    cases, counts = simulate_cases(list(seeds), preset)
    total = max(1, sum(counts.values()))
    yields = sum(c.outcome is Outcome.YIELD for c in cases) / max(1, len(cases))
    return summary(merge_samples(cases, road=preset.road)), counts.get("ok", 0) / total, yields


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of :func:`calibrate`.

    Attributes:
        preset: the best preset found. params: its parameter values (``{path: value}``).
        before, after: stats summaries of the base and best presets on the same seeds.
        loss_before, loss_after: their losses. n_trials: trials in the study (all runs).
        seconds: wall time of this run [s]. study_name, storage: where the trials live.
    """

    preset: DriverPreset
    params: dict[str, float]
    before: dict[str, Any]
    after: dict[str, Any]
    loss_before: float
    loss_after: float
    n_trials: int
    seconds: float
    study_name: str
    storage: str


def suggest(trial: Any, space: Sequence[ParamSpec]) -> dict[str, float]:
    """The optuna ``trial``'s values of the parameters in ``space`` (``{path: value}``)."""
    return {s.path: trial.suggest_float(s.path, s.low, s.high, log=s.log) for s in space}


def trial_loss(values: Mapping[str, float], *, base: DriverPreset, space: Sequence[ParamSpec],
               seeds: Sequence[int], targets: Mapping[str, Any]) -> float:
    """One unit of calibration: the loss of ``base`` with the parameter ``values`` (1e3 when the
    values make an invalid preset)."""
    try:
        cand = apply_params(base, space, values)
    except ValueError:
        return 1e3
    st, ok, ys = evaluate_preset(cand, seeds)
    return target_loss(st, targets, ok, ys)


def _optimize_batched(study: Any, space: Sequence[ParamSpec], base: DriverPreset,
                      seeds: Sequence[int], targets: Mapping[str, Any], remaining: int, batch: int,
                      backend: BackendConfig | None, bar: Any,
                      hook: Callable[[int], None] | None) -> None:
    """Ask ``batch`` trials, simulate them as units on ``backend``, tell them in trial order."""

    # imported here: optuna loads only when a calibration runs
    import optuna

    for t in study.trials:  # trials of an interrupted batch: never told
        if t.state == optuna.trial.TrialState.RUNNING:
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    unit = functools.partial(trial_loss, base=base, space=space, seeds=list(seeds), targets=targets)
    while remaining > 0:
        trials = [study.ask() for _ in range(min(batch, remaining))]
        values = []
        for trial in trials:
            if hook is not None:
                hook(trial.number)
            values.append(suggest(trial, space))
        for trial, loss in zip(trials, map_tasks(unit, values, backend)):
            study.tell(trial, loss)
            bar.update(1)
        remaining -= len(trials)


def calibrate(
    preset: str | DriverPreset,
    targets: Mapping[str, Any],
    n_trials: int,
    *,
    storage: str,
    space: Sequence[ParamSpec] = DEFAULT_SPACE,
    n_cases: int = 300,
    seed: int = 0,
    study_name: str | None = None,
    progress: bool = True,
    objective_hook: Callable[[int], None] | None = None,
    backend: BackendConfig | None = None,
    batch: int = 1,
) -> CalibrationResult:
    """Fit ``space`` of ``preset`` to ``targets`` with optuna's seeded TPE sampler.

    Args:
        preset: base preset (name or object).
        targets: a reference mapping (:func:`merge_env.data.stats.load_reference`).
        n_trials: total trials wanted in the study; a resumed study runs only the missing ones.
        storage: optuna storage URL (``sqlite:///path.db``), created if missing.
        space: calibrated parameters.
        n_cases: scenarios simulated per trial (the same seeds in every trial).
        seed: seed of the sampler and of the scenario seeds.
        study_name: default ``calibrate-<preset name>``.
        progress: tqdm progress bar over the trials.
        objective_hook: called with the trial number before each trial (tests use it to
            interrupt a run).
        backend: where trials are simulated (:mod:`merge_env.backends`); default this process.
        batch: trials asked of the sampler at a time and simulated in parallel on ``backend``;
            they are told back in trial order, so the study is the same on every back end for a
            given ``batch`` (``batch = 1``: one trial after the other, as ``study.optimize``).
            An interrupted batch leaves its trials unfinished in the storage; a resumed run
            marks them failed and runs the missing ones.

    Returns:
        A :class:`CalibrationResult`.
    """
    # imported here: optuna loads only when a calibration runs
    import optuna

    t0 = _time.perf_counter()
    base = get_preset(preset)
    name = study_name or f"calibrate-{base.name}"
    seeds = list(range(seed * 1_000_003, seed * 1_000_003 + int(n_cases)))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=name, storage=storage, load_if_exists=True, direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=seed, n_startup_trials=min(10, max(2, n_trials // 4))),
    )
    before, ok0, y0 = evaluate_preset(base, seeds)
    loss0 = target_loss(before, targets, ok0, y0)
    done = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
    if done == 0:
        # the base preset is the first trial, so calibration never ends worse than it started
        start = {s.path: 1.0 if s.mode == "scale" else float(_get(base, s.path)) for s in space}
        study.enqueue_trial({s.path: min(max(start[s.path], s.low), s.high) for s in space},
                            skip_if_exists=True)

    def objective(trial: Any) -> float:
        if objective_hook is not None:
            objective_hook(trial.number)
        return trial_loss(suggest(trial, space), base=base, space=space, seeds=seeds,
                          targets=targets)

    remaining = max(0, int(n_trials) - done)
    bar = tqdm(total=remaining, desc=f"calibrate {base.name}", unit="trial", disable=not progress)
    try:
        if batch <= 1 and (backend is None or backend.kind is BackendKind.LOCAL):
            study.optimize(objective, n_trials=remaining, callbacks=[lambda s, t: bar.update(1)])
        else:
            _optimize_batched(study, space, base, seeds, targets, remaining, max(1, batch),
                              backend, bar, objective_hook)
    finally:
        bar.close()
    best = study.best_trial
    params = {s.path: float(best.params[s.path]) for s in space if s.path in best.params}
    best_preset = apply_params(base, space, params)
    after, ok1, y1 = evaluate_preset(best_preset, seeds)
    return CalibrationResult(
        preset=best_preset, params=params, before=before, after=after, loss_before=loss0,
        loss_after=target_loss(after, targets, ok1, y1),
        n_trials=sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials),
        seconds=_time.perf_counter() - t0, study_name=name, storage=storage,
    )


def report_table(targets: Mapping[str, Any], before: Mapping[str, Any], after: Mapping[str, Any]) -> str:
    """Markdown table: every target quantile with the value before and after calibration."""
    lines = ["| quantity | stat | target | before | after |", "|---|---|---|---|---|"]
    for key, name, val in target_rows(targets):
        b = before.get(key, {}).get(name, math.nan)
        a = after.get(key, {}).get(name, math.nan)
        lines.append(f"| {key} | {name} | {val:.3g} | {b:.3g} | {a:.3g} |")
    return "\n".join(lines) + "\n"
