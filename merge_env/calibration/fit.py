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
(:data:`SCALE_FLOOR`: 0.5 s, 3 m, 0.5 m/s, ...), or by the quantile's realism tolerance
(:class:`LossScale`), plus a penalty when fewer than 90 % of the scenarios end in a merge. Target values that are not finite numbers are left out
(:func:`finite_targets`), and a share (``let_by_share``) is a target by its mean only.

**One study, one fit.** A study is bound to the fingerprint of everything that decides its
losses (:func:`study_fingerprint`: targets, base preset contents, scenarios per trial, seed,
parameter space, loss definition, code version), kept in the study's user attributes; a stored
study with another fingerprint is refused (:class:`StudyMismatchError`, naming what differs)
unless ``new_study`` replaces it. An SQLite study is locked while a run uses it
(:class:`StudyBusyError` for a second run). The sampler's state is saved in the study after every
told batch and restored on resume, so an interrupted and resumed study has the same trials as an
uninterrupted one. Storage problems (a file that is not an SQLite database, an SQLite database
that is not an optuna study, a bad URL, a locked or corrupt database) raise
:class:`StudyStorageError` with one line, and a file that is not an optuna study is never
modified.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import json
import math
import os
import sqlite3
import time as _time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from merge_env import __version__
from merge_env.backends import BackendConfig, BackendKind, map_tasks
from merge_env.calibration.realism import tolerance
from merge_env.config import Outcome
from merge_env.data.errors import one_line
from merge_env.data.stats import QUANTILES, UNITS, StatsConfig, merge_samples, summary
from merge_env.sim.cases import simulate_cases
from merge_env.sim.drivers import DriverPreset, get_preset
from merge_env.sim.preset_files import preset_to_dict

try:  # POSIX: the SQLite study's lock file
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "DEFAULT_SPACE",
    "LOSS_VERSION",
    "NAMED_SPACE",
    "OPTIONAL_SPACE",
    "SCALE_FLOOR",
    "CalibrationResult",
    "LossScale",
    "ParamSpec",
    "StudyBusyError",
    "StudyMismatchError",
    "StudyStorageError",
    "apply_params",
    "calibrate",
    "check_storage",
    "evaluate_preset",
    "finite_targets",
    "report_table",
    "study_fingerprint",
    "study_lock",
    "suggest",
    "target_loss",
    "target_rows",
    "trial_loss",
]

LOSS_VERSION = "2"
"""Version of the loss definition (:func:`target_loss`, :func:`target_rows`); part of a study's
fingerprint, so a changed definition never continues an old study."""


class LossScale(str, enum.Enum):
    """How :func:`target_loss` scales a target quantile's error ``sim - target``.

    * ``RELATIVE`` (the default, every shipped calibration): by ``max(|target|, floor)``
      (:data:`SCALE_FLOOR`), a relative error; a speed quantile of 15 m/s that is 3 m/s off
      costs 0.04, as much as a speed difference of 2 m/s that is 0.4 m/s off.
    * ``TOLERANCE`` (issue 24): by the realism tolerance of the quantile
      (:func:`merge_env.calibration.realism.tolerance`: 1 m/s for speeds, absolute; 0.5 m/s
      for the merge-moment speed differences; 25 % for gaps and distances; ...), so an error of
      one tolerance costs 1 whatever the quantity's size, and a fit cannot win by slowing the
      traffic (every speed quantile then costs its error in m/s).
    """

    RELATIVE = "relative"
    TOLERANCE = "tolerance"


class StudyStorageError(ValueError):
    """The optuna storage cannot be used (one line naming it and the problem)."""


class StudyMismatchError(ValueError):
    """A stored study was run with another fingerprint (one line naming what differs)."""


class StudyBusyError(ValueError):
    """Another calibration run holds the study's lock."""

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
    ParamSpec("host.sync_distance", 0.0, 200.0),
    ParamSpec("host.aux_speed_gain", 0.0, 5.0),
    ParamSpec("host.drop_speed", 0.0, 6.0),
    ParamSpec("host.seek_jam", 0.1, 1.0),
    ParamSpec("host.drop_reach", 0.0, 30.0),
    ParamSpec("target.bias", -2.0, 3.0),
    ParamSpec("target.yield_gap", 0.0, 4.0),
    ParamSpec("target.yield_headway", 0.2, 1.0),
    ParamSpec("gap_factor", 0.6, 1.6, mode="scale"),
)
"""Parameters :func:`calibrate` fits by default (critical gaps, host and traffic speeds, space
gaps, lane-change duration, the host's squeeze (headway factor and speed gain while seeking),
its free auxiliary-lane driving (synchronisation distance and speed above the lane, issue 24),
its speed below a passing target it drops behind, how far behind it such a target may be and
the squeeze of its jam distance (issue 24),
the target's yield bias and gap, the traffic's initial headways)."""


OPTIONAL_SPACE: tuple[ParamSpec, ...] = (
    ParamSpec("host.aux_gain_spread", 0.0, 5.0),
    ParamSpec("host.aux_speed_floor", 0.0, 0.9),
    ParamSpec("host.pass_gain_cut", 0.0, 6.0),
    ParamSpec("host.drop_floor", 0.0, 0.9),
    ParamSpec("target.pass_speed_gain", 0.0, 4.0),
)
"""Parameters :func:`calibrate` fits only when they are named (``calibrate --params``), not by
default: issue 24's round-10 host terms (the spread of the free auxiliary-lane speed gain by the
host's desired speed [m/s], the floor of that driving as a share of its desired speed [-], the
gain lowered while the target behind it passes [m/s]; all 0 = off in the shipped presets), the
round-14 floor of the drop behind a passing target as a share of the host's desired speed [-]
(0 = off in every shipped preset) and the passing target's speed gain [m/s]. Kept out of
:data:`DEFAULT_SPACE` so that a default fit searches what it always searched."""

NAMED_SPACE: Mapping[str, ParamSpec] = {spec.path: spec for spec in (*DEFAULT_SPACE, *OPTIONAL_SPACE)}
"""Every parameter ``calibrate --params`` may name, by path."""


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
    """``(key, stat, value)`` of every finite numeric target quantile / mean in a reference
    mapping; of a share (unit ``share``, e.g. ``let_by_share``) only its mean: the quantiles of
    0/1 values are no target."""
    rows = []
    for key, q in targets.get("quantities", {}).items():
        for name in ("mean",) if UNITS.get(key) == "share" else _STAT_NAMES:
            val = q.get(name)
            if isinstance(val, (int, float)) and not isinstance(val, bool) and math.isfinite(val):
                rows.append((key, name, float(val)))
    return rows


def finite_targets(targets: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """``targets`` without the quantities that hold no finite target value (a ``stats.json`` of
    a case set without a quantity has ``null`` / NaN quantiles there), and the keys left out."""
    keep = {k for k, _, _ in target_rows(targets)}
    quantities = targets.get("quantities", {})
    dropped = [k for k in quantities if k not in keep]
    return {**targets, "quantities": {k: q for k, q in quantities.items() if k in keep}}, dropped


def target_loss(stats: Mapping[str, Mapping[str, float]], targets: Mapping[str, Any],
                ok_share: float = 1.0, yield_share: float = 0.5,
                scale: LossScale = LossScale.RELATIVE) -> float:
    """The calibration loss of ``stats`` (a :func:`merge_env.data.stats.summary`) against ``targets``:
    the mean over the target rows of ``((sim - target) / s)^2``, ``s`` as ``scale`` says
    (:class:`LossScale`), a missing value costing 25.

    ``ok_share`` (scenarios that merged) below 0.9 and ``yield_share`` (cases the target
    yielded) outside 0.3-0.7 are penalised: both outcomes must stay common (docs/DESIGN.md 4).
    """
    rows = target_rows(targets)
    if not rows:
        raise ValueError("targets: no numeric quantiles to calibrate to")
    by_tolerance = LossScale(scale) is LossScale.TOLERANCE
    errs = []
    for key, name, val in rows:
        sim = stats.get(key, {}).get(name, math.nan)
        scale_q = tolerance(key, name, val) if by_tolerance else max(abs(val), SCALE_FLOOR[UNITS[key]])
        errs.append(((sim - val) / scale_q) ** 2 if math.isfinite(sim) else 25.0)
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


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def study_fingerprint(base: DriverPreset, targets: Mapping[str, Any], *, n_cases: int, seed: int,
                      space: Sequence[ParamSpec],
                      loss_scale: LossScale = LossScale.RELATIVE) -> dict[str, str]:
    """What decides a study's losses, part by part (``{part: value or short hash}``): the target
    rows, the base preset's contents, scenarios per trial, seed, parameter space, loss definition
    (:data:`LOSS_VERSION`, :data:`SCALE_FLOOR`, the stats definitions, and the
    :class:`LossScale` where it is not the default, so a relative study's fingerprint is what it
    was before the choice existed) and code version."""
    scale = LossScale(loss_scale)
    return {
        "targets": _digest(target_rows(targets)),
        "base preset": _digest(preset_to_dict(base)),
        "cases per trial": str(int(n_cases)),
        "seed": str(int(seed)),
        "parameter space": _digest([dataclasses.astuple(p) for p in space]),
        "loss definition": f"{LOSS_VERSION}/"
                           f"{_digest([dict(SCALE_FLOOR), dataclasses.asdict(StatsConfig())])}"
                           + ("" if scale is LossScale.RELATIVE else f"/{scale.value}"),
        "code version": __version__,
    }


def _sqlite_path(storage: str) -> Path | None:
    """The database file of an ``sqlite:///`` URL (None for other URLs and in-memory ones)."""
    if not storage.startswith("sqlite:///"):
        return None
    rest = storage[len("sqlite:///"):].split("?", 1)[0]
    return Path(rest) if rest and rest != ":memory:" else None


def check_storage(storage: str) -> None:
    """Refuse, before optuna touches it, an SQLite file that is not an optuna study.

    A missing file is fine (the study is created). An existing one must be an SQLite database
    holding optuna's tables (``studies``, ``version_info``); anything else (an empty file,
    another format, a corrupt, locked or foreign database) raises :class:`StudyStorageError`
    and the file is left as it is (it is opened read-only).
    """
    path = _sqlite_path(storage)
    if path is None or not path.exists():
        return
    where = f"storage {storage}"
    if path.is_dir():
        raise StudyStorageError(f"{where}: {path} is a directory, not an SQLite database")
    with path.open("rb") as f:
        head = f.read(16)
    if head != b"SQLite format 3\x00":
        what = "an empty file" if not head else "not an SQLite database"
        raise StudyStorageError(f"{where}: {path} is {what}, so not an optuna study; remove it "
                                "or give another --storage (it was left as it is)")
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=1.0)
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise StudyStorageError(f"{where}: cannot read {path} ({one_line(exc)})") from None
    if tables and not {"studies", "version_info"} <= tables:
        raise StudyStorageError(
            f"{where}: {path} is an SQLite database but not an optuna study (tables: "
            f"{', '.join(sorted(tables)[:5])}); give another --storage (it was left as it is)")


@contextlib.contextmanager
def study_lock(storage: str) -> Iterator[None]:
    """Hold the lock of an SQLite study (``<db>.lock`` beside it, ``flock``) for a run.

    Raises:
        StudyBusyError: another run holds it. Storages other than SQLite files are not locked.
    """
    path = _sqlite_path(storage)
    if path is None or fcntl is None:
        yield
        return
    lock = path.with_name(path.name + ".lock")
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise StudyBusyError(f"storage {storage}: another calibrate run is using this study "
                                 f"(lock {lock} held); wait for it to finish") from None
        yield
    finally:
        os.close(fd)  # releases the lock


_SAMPLER_ATTR = "mergebench_sampler"
_FINGERPRINT_ATTR = "mergebench_fingerprint"


def _random_states(sampler: Any) -> dict[str, np.random.RandomState]:
    """Every numpy ``RandomState`` inside an optuna sampler, by attribute path (e.g.
    ``_rng._rng``, ``_random_sampler._rng._rng`` in TPE): what its next draws depend on; the rest
    is the configuration the sampler is built with again on resume."""
    found: dict[str, np.random.RandomState] = {}

    def walk(obj: Any, path: str, depth: int) -> None:
        if isinstance(obj, np.random.RandomState):
            found[path] = obj
            return
        if depth > 4 or not type(obj).__module__.startswith("optuna"):
            return
        for key, value in sorted(vars(obj).items()) if hasattr(obj, "__dict__") else ():
            walk(value, f"{path}.{key}" if path else key, depth + 1)

    walk(sampler, "", 0)
    return found


def _save_sampler(study: Any) -> None:
    """The sampler's random states in the study, as JSON (a study file must not be able to run
    code when it is resumed, so no pickle)."""
    state = {path: [name, keys.tolist(), int(pos), int(has_gauss), float(gauss)]
             for path, rs in _random_states(study.sampler).items()
             for name, keys, pos, has_gauss, gauss in [rs.get_state()]}
    study.set_user_attr(_SAMPLER_ATTR, state)


def _restore_sampler(sampler: Any, state: Any, where: str) -> None:
    """Put the random states saved by :func:`_save_sampler` into ``sampler`` (built anew with
    the same configuration).

    Raises:
        StudyStorageError: the saved state does not fit this sampler (another optuna version,
            or a study written by an earlier mergebench).
    """
    states = _random_states(sampler)
    if not isinstance(state, dict) or set(state) != set(states):
        raise StudyStorageError(f"{where}: the study's saved sampler state does not fit this "
                                "optuna sampler; pass --new-study to replace the study")
    for path, rs in states.items():
        try:
            name, keys, pos, has_gauss, gauss = state[path]
            rs.set_state((str(name), np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss),
                          float(gauss)))
        except (TypeError, ValueError, OverflowError):
            raise StudyStorageError(f"{where}: the study's saved sampler state {path} is not a "
                                    "random state; pass --new-study to replace the study") from None


def suggest(trial: Any, space: Sequence[ParamSpec]) -> dict[str, float]:
    """The optuna ``trial``'s values of the parameters in ``space`` (``{path: value}``)."""
    return {s.path: trial.suggest_float(s.path, s.low, s.high, log=s.log) for s in space}


def trial_loss(values: Mapping[str, float], *, base: DriverPreset, space: Sequence[ParamSpec],
               seeds: Sequence[int], targets: Mapping[str, Any],
               loss_scale: LossScale = LossScale.RELATIVE) -> float:
    """One unit of calibration: the loss of ``base`` with the parameter ``values`` (1e3 when the
    values make an invalid preset)."""
    try:
        cand = apply_params(base, space, values)
    except ValueError:
        return 1e3
    st, ok, ys = evaluate_preset(cand, seeds)
    return target_loss(st, targets, ok, ys, loss_scale)


def _run_trials(study: Any, space: Sequence[ParamSpec], base: DriverPreset,
                seeds: Sequence[int], targets: Mapping[str, Any], remaining: int, batch: int,
                backend: BackendConfig | None, bar: Any,
                hook: Callable[[int], None] | None, loss_scale: LossScale) -> None:
    """Ask ``batch`` trials, simulate them (in this process for one local trial at a time, else
    as units on ``backend``), tell them in trial order, save the sampler's state."""
    # imported here: optuna loads only when a calibration runs
    import optuna

    unit = functools.partial(trial_loss, base=base, space=space, seeds=list(seeds), targets=targets,
                             loss_scale=loss_scale)
    local = batch <= 1 and (backend is None or backend.kind is BackendKind.LOCAL)
    while remaining > 0:
        trials = [study.ask() for _ in range(min(batch, remaining))]
        try:
            values = []
            for trial in trials:
                if hook is not None:
                    hook(trial.number)
                values.append(suggest(trial, space))
            losses = [unit(values[0])] if local else map_tasks(unit, values, backend)
        except BaseException:
            for trial in trials:  # interrupted: these trials never finished
                with contextlib.suppress(Exception):
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
            raise
        for trial, loss in zip(trials, losses):
            study.tell(trial, loss)
            bar.update(1)
        _save_sampler(study)
        remaining -= len(trials)


def _open_study(name: str, storage: str, fingerprint: dict[str, str], sampler: Any,
                new_study: bool) -> Any:
    """Create or load the study; check its fingerprint and restore its sampler's state."""
    # imported here: optuna loads only when a calibration runs
    import optuna

    store = optuna.storages.RDBStorage(storage)
    existing = [s.study_name for s in optuna.get_all_study_summaries(store)]
    if name in existing and new_study:
        optuna.delete_study(study_name=name, storage=store)
    elif name in existing:
        study = optuna.load_study(study_name=name, storage=store, sampler=sampler)
        stored = study.user_attrs.get(_FINGERPRINT_ATTR)
        if stored is None and study.trials:
            raise StudyMismatchError(
                f"storage {storage}: study {name!r} has {len(study.trials)} trials but no "
                "fingerprint (made by an earlier version), so what it was fitted to is unknown; "
                "pass --new-study to replace it or give another --out / --storage")
        if stored is not None and stored != fingerprint:
            diff = [f"{k} ({stored.get(k, '?')} vs {v})" for k, v in fingerprint.items()
                    if stored.get(k) != v]
            raise StudyMismatchError(
                f"storage {storage}: study {name!r} was run with other {', '.join(diff)}; pass "
                "--new-study to replace it or give another --out / --storage")
        state = study.user_attrs.get(_SAMPLER_ATTR)
        if state is not None:
            _restore_sampler(study.sampler, state, f"storage {storage}: study {name!r}")
        study.set_user_attr(_FINGERPRINT_ATTR, fingerprint)
        return study
    study = optuna.create_study(study_name=name, storage=store, direction="minimize",
                                sampler=sampler)
    study.set_user_attr(_FINGERPRINT_ATTR, fingerprint)
    return study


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
    new_study: bool = False,
    loss_scale: LossScale = LossScale.RELATIVE,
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
            given ``batch`` (``batch = 1``: one trial after the other). An interrupted batch's
            trials are marked failed, and a resumed run (the sampler's saved state restored)
            runs the missing ones as the uninterrupted run would have.
        new_study: replace a stored study of this name whatever it was run with.
        loss_scale: how the loss scales each quantile's error (:class:`LossScale`; part of the
            study's fingerprint).

    Returns:
        A :class:`CalibrationResult`.

    Raises:
        StudyMismatchError: the stored study has another :func:`study_fingerprint`.
        StudyBusyError: another run holds the SQLite study's lock.
        StudyStorageError: the storage cannot be used (see :func:`check_storage`).
    """
    # imported here: optuna loads only when a calibration runs
    import optuna
    import sqlalchemy.exc

    t0 = _time.perf_counter()
    base = get_preset(preset)
    name = study_name or f"calibrate-{base.name}"
    seeds = list(range(seed * 1_000_003, seed * 1_000_003 + int(n_cases)))
    if not target_rows(targets):
        raise ValueError("targets: no finite quantiles to calibrate to")
    loss_scale = LossScale(loss_scale)
    fingerprint = study_fingerprint(base, targets, n_cases=n_cases, seed=seed, space=space,
                                    loss_scale=loss_scale)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage_errors = (sqlalchemy.exc.SQLAlchemyError, optuna.exceptions.StorageInternalError,
                      sqlite3.Error, ImportError)
    with study_lock(storage):  # first: a second run is told so, whatever the file's state
        check_storage(storage)
        try:
            sampler = optuna.samplers.TPESampler(
                seed=seed, n_startup_trials=min(10, max(2, n_trials // 4)))
            study = _open_study(name, storage, fingerprint, sampler, new_study)
            for t in study.trials:  # trials of a run killed mid-batch: never told
                if t.state == optuna.trial.TrialState.RUNNING:
                    study.tell(t.number, state=optuna.trial.TrialState.FAIL)
            before, ok0, y0 = evaluate_preset(base, seeds)
            loss0 = target_loss(before, targets, ok0, y0, loss_scale)
            done = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
            waiting = any(t.state == optuna.trial.TrialState.WAITING for t in study.trials)
            if done == 0 and not waiting:
                # the base preset is the first trial, so calibration never ends worse than it
                # started
                start = {s.path: 1.0 if s.mode == "scale" else float(_get(base, s.path))
                         for s in space}
                study.enqueue_trial({s.path: min(max(start[s.path], s.low), s.high)
                                     for s in space})
            remaining = max(0, int(n_trials) - done)
            bar = tqdm(total=remaining, desc=f"calibrate {base.name}", unit="trial",
                       disable=not progress)
            try:
                _run_trials(study, space, base, seeds, targets, remaining, max(1, batch),
                            backend, bar, objective_hook, loss_scale)
            finally:
                bar.close()
            best = study.best_trial
            n_done = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
        except storage_errors as exc:
            # SQLAlchemy's text repeats the SQL statement; the driver's own error says the cause
            cause = getattr(exc, "orig", None) or exc
            if isinstance(cause, sqlite3.OperationalError) and "disk i/o" in str(cause).lower():
                cause = "cannot be written (disk I/O error)"  # SQLite's word for a full disk
            raise StudyStorageError(f"storage {storage}: {one_line(cause)}") from None
    params = {s.path: float(best.params[s.path]) for s in space if s.path in best.params}
    best_preset = apply_params(base, space, params)
    after, ok1, y1 = evaluate_preset(best_preset, seeds)
    return CalibrationResult(
        preset=best_preset, params=params, before=before, after=after, loss_before=loss0,
        loss_after=target_loss(after, targets, ok1, y1, loss_scale), n_trials=n_done,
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
