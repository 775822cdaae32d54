"""Does the fatality-aware score predict closed-loop outcomes? (docs/DESIGN.md section 10b)

:func:`run_study` is what ``mergebench study`` runs:

1. **Data**: simulated merges of the preset, training cases (seeds ``30_000_000 + 10_000 *
   seed + i``) and held-out test cases (``40_000_000 + 10_000 * seed + i``), both disjoint from
   the closed-loop episode seeds (``100_000 * seed + i``, :func:`eval.closed_loop.run_closed_loop`).
2. **Family**: every base predictor is fitted once on the training samples; every member
   (:mod:`predictors.family`) wraps its fitted base.
3. **Offline**: B, G, C, D, B_c of every member on the held-out samples
   (:func:`eval.metrics.brier_decomposition`; members that mix with the oracle get the ground
   truth).
4. **Online**: paired closed-loop episodes of every member and of the oracle with each planner on
   the same scenarios (:func:`eval.closed_loop.run_closed_loop`, logs in ``OUT/closed_loop/``),
   turned into one row per (planner, predictor, episode) by :func:`online_outcomes`, the one
   adapter between the closed loop's records and the study.
5. **Validity**: for every planner, offline metric and online outcome, Kendall's tau across the
   members with a bootstrap interval (:mod:`eval.validity`): each replicate resamples the test
   cases (offline metrics recomputed from per-case sums, :mod:`eval.bootstrap`), the scenarios
   (episodes, the same for every member: paired) and the members. Headline comparisons: tau(B_c)
   - tau(B) for the unsafe outcomes, tau(D) for the unsafe outcomes, tau(C) for the delay.

Online outcomes per episode (:data:`OUTCOMES`), averaged over the episodes of a member:

==================  =========================================================================
``collision``       the episode ended in a collision (the episode's ``collision_with``: host
                    with target, front, other traffic or the road end, or the target alone);
                    the partners are counted per member (``collisions_by_partner``)
``near_miss``       no collision, but the episode's minimum TTC between the host and any
                    vehicle was below ``near_miss_ttc`` (1.5 s; the episode's ``safety``)
``unsafe``          ``collision`` or ``near_miss``
``avoidable``       some decision was ``avoidable``: its executed branch was unsafe or a near
                    miss while another candidate's branch was safe
``conservative``    share of the episode's decisions labelled conservative (pooled: decisions
                    of all episodes of the member over their number)
``non_defensive``   the same for non-defensive
``planner_defect``  the same for planner_defect (the planner chose an avoidable unsafe or
                    near-miss branch although the prediction was not to blame)
``delay``           time to merge minus the oracle's on the same episode with the same planner
                    [s]; an episode without a merge counts ``max_time``
==================  =========================================================================

Outputs in ``out_dir``: ``study.json`` (strict JSON: NaN as ``null``), ``study.md``,
``online.parquet`` (the per-episode outcome table), ``offline.parquet`` (the per-member metrics),
one PNG per planner (offline metric vs online outcome per member, with intervals) and
``report.html``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from tqdm.auto import tqdm

from eval import planners as planner_registry
from eval.bootstrap import case_multiplicities, case_sums, metrics_from_case_sums
from eval.closed_loop import ORACLE, ClosedLoopConfig, run_closed_loop
from eval.decision_log import read_log
from eval.metrics import METRIC_NAMES, Normalisation, brier_decomposition
from eval.outcomes import NEAR_MISS_TTC, Safety
from eval.plots import plot_metric_vs_outcome
from eval.report import write_html_page
from eval.scenarios import ScenarioFilter, ScenarioSet, episode_seeds
from eval.validity import bootstrap_tau, member_draws, percentile_interval, tau_difference
from merge_env.backends import BackendConfig, fixed_torch_threads
from merge_env.io import Location, atomic_path, atomic_write_text, make_dir
from merge_env.prediction.labelling import build_samples
from merge_env.sim.cases import simulate_cases
from merge_env.sim.drivers import DriverPreset, get_preset
from predictors.family import STANDARD_TRANSFORMS, FamilyMember, parse_member, predict_with_truth
from predictors.registry import get_factory, make_seeded

__all__ = [
    "OUTCOMES",
    "PARTNER_CLASSES",
    "QUICK",
    "UNSAFE_OUTCOMES",
    "StudyConfig",
    "collisions_by_partner",
    "online_outcomes",
    "partner_class",
    "run_study",
    "strict_json",
]

OUTCOMES: tuple[str, ...] = (
    "collision", "near_miss", "unsafe", "avoidable", "conservative", "non_defensive",
    "planner_defect", "delay",
)  # fmt: skip
"""Online outcomes of the study, per member and planner (see the module docstring)."""

UNSAFE_OUTCOMES: tuple[str, ...] = ("collision", "near_miss", "unsafe", "avoidable")
"""The outcomes the headline comparison tau(B_c) - tau(B) is made for."""

# the settings the closed-loop episodes depend on (a resumed study must keep them; the bootstrap
# and the offline test set may change)
_EPISODE_KEYS = ("preset", "planners", "members", "episodes", "train_cases", "sample_stride", "seed",
                 "max_time", "scenarios", "scenario_filter")
_RATIO_OUTCOMES = {"conservative": "n_conservative", "non_defensive": "n_non_defensive",
                   "planner_defect": "n_planner_defect"}

PARTNER_CLASSES: tuple[str, ...] = ("target", "front", "traffic", "road", "target_only", "unknown")
"""Collision partners the study counts (:func:`partner_class`)."""


@dataclass(frozen=True)
class StudyConfig:
    """Size and settings of a study.

    Attributes:
        preset: simulator preset name or a :class:`~merge_env.sim.drivers.DriverPreset`.
        planners: planner names (:mod:`eval.planners`), each run with every member.
        members: family member names (``BASE+TRANSFORM...``, :mod:`predictors.family`).
        episodes: closed-loop episodes per planner x member (the same scenarios for all).
        train_cases: simulated cases the base predictors are trained on.
        test_cases: held-out simulated cases the offline metrics are computed on.
        sample_stride: frames between two prediction instants of a case (10 = 1 s).
        seed: seed of data, models, episodes and the bootstrap.
        n_bootstrap: bootstrap replicates of the taus.
        ci_level: confidence level of the intervals.
        near_miss_ttc: an episode (or branch) whose minimum TTC between the host and any
            vehicle is below this is a near miss [s] (the closed loop's
            :attr:`~eval.closed_loop.ClosedLoopConfig.near_miss_ttc`).
        normalisation: C and D weights, ``"global"`` (the paper's) or ``"per_sample"``.
        max_time: closed-loop episode time limit [s] (also the time charged for an episode
            without a merge).
        scenarios: which sampled scenes the closed-loop episodes use
            (:class:`~eval.scenarios.ScenarioSet`: every seed, or only the scenes that start
            with a host-target conflict, where unsafe outcomes are more frequent).
        scenario_filter: what makes a scene critical (:class:`~eval.scenarios.ScenarioFilter`;
            used with ``scenarios="critical"``).
    """

    preset: str | DriverPreset = "i80_congested"
    planners: tuple[str, ...] = ("risk_bounded", "risk")
    members: tuple[str, ...] = field(default_factory=lambda: tuple(
        f"{b}+{t}" for b in ("cv", "hmm", "irl") for t in STANDARD_TRANSFORMS))
    episodes: int = 300
    train_cases: int = 200
    test_cases: int = 100
    sample_stride: int = 10
    seed: int = 0
    n_bootstrap: int = 1000
    ci_level: float = 0.95
    near_miss_ttc: float = NEAR_MISS_TTC
    normalisation: str = "global"
    max_time: float = 60.0
    scenarios: ScenarioSet = ScenarioSet.ALL
    scenario_filter: ScenarioFilter = field(default_factory=ScenarioFilter)

    def __post_init__(self) -> None:
        # resolved once (an unknown name fails here, naming the known ones); see driver_preset
        object.__setattr__(self, "_driver_preset", get_preset(self.preset))
        try:
            object.__setattr__(self, "scenarios", ScenarioSet(self.scenarios))
        except ValueError:
            raise ValueError(f"StudyConfig.scenarios: must be one of "
                             f"{', '.join(m.value for m in ScenarioSet)}, got {self.scenarios!r}") from None
        if not isinstance(self.scenario_filter, ScenarioFilter):
            raise ValueError("StudyConfig.scenario_filter: must be an eval.scenarios.ScenarioFilter, "
                             f"got {type(self.scenario_filter).__name__}")
        object.__setattr__(self, "planners", tuple(self.planners))
        object.__setattr__(self, "members", tuple(self.members))
        if not self.planners:
            raise ValueError("StudyConfig.planners: needs at least one planner")
        if len(self.members) < 3:
            raise ValueError(f"StudyConfig.members: a rank correlation needs >= 3 members, got {len(self.members)}")
        if len(set(self.members)) != len(self.members):
            raise ValueError("StudyConfig.members: a member is named twice")
        for spec in self.members:
            parse_member(spec)
            get_factory(spec)  # an unknown base fails here
        for name in self.planners:
            planner_registry.get_factory(name)
        for key in ("episodes", "train_cases", "test_cases", "sample_stride"):
            if getattr(self, key) < 1:
                raise ValueError(f"StudyConfig.{key}: must be >= 1, got {getattr(self, key)}")
        if self.train_cases < 2 or self.test_cases < 2:
            raise ValueError("StudyConfig: needs at least 2 training and 2 test cases")
        if self.n_bootstrap < 10:
            raise ValueError(f"StudyConfig.n_bootstrap: must be >= 10, got {self.n_bootstrap}")
        if not 0 < self.ci_level < 1:
            raise ValueError(f"StudyConfig.ci_level: must lie in (0, 1), got {self.ci_level}")
        if not self.near_miss_ttc > 0:
            raise ValueError(f"StudyConfig.near_miss_ttc: must be > 0, got {self.near_miss_ttc}")
        Normalisation(self.normalisation)

    @property
    def driver_preset(self) -> DriverPreset:
        """The preset resolved (:func:`merge_env.sim.drivers.get_preset`) on construction."""
        return self.__dict__["_driver_preset"]

    @property
    def bases(self) -> tuple[str, ...]:
        """The base predictors of the members, in first-use order."""
        return tuple(dict.fromkeys(parse_member(s)[0] for s in self.members))

    def to_json(self) -> dict[str, Any]:
        """The configuration as a JSON-ready dict (a preset object by its name)."""
        d = asdict(self)
        d["preset"] = self.preset if isinstance(self.preset, str) else self.driver_preset.name
        d["scenarios"] = self.scenarios.value
        d["scenario_filter"] = self.scenario_filter.to_json()
        return d


QUICK = {
    "members": tuple(f"{b}+{t}" for b in ("cv", "hmm") for t in (
        "temp:1", "temp:0.5", "temp:3", "shift:-0.6", "shift:-0.3", "shift:0.3", "shift:0.6",
        "bias:-3", "bias:3", "mix_uniform:0.6", "mix_oracle:0.6", "mix_oracle:0.3")),
    "episodes": 40, "train_cases": 80, "test_cases": 40, "n_bootstrap": 500,
}  # fmt: skip
"""The ``--quick`` size: 24 members over cv and hmm, 40 episodes, 80 + 40 cases (documented in
docs/study.md with its run time)."""


# ----------------------------------------------------------------------------- adapter
def partner_class(partner: str | None) -> str | None:
    """The :data:`PARTNER_CLASSES` entry of a collision partner
    (:func:`eval.outcomes.collision_partners`): ``"traffic:<slot>"`` is ``"traffic"``, a
    collision of the target alone (``"target-<partner>"``) is ``"target_only"``, a partner the
    log does not name is ``"unknown"``; ``None``: no collision."""
    if partner is None:
        return None
    p = str(partner)
    if p.startswith("target-"):
        return "target_only"
    if p.startswith("traffic"):
        return "traffic"
    return p if p in PARTNER_CLASSES else "unknown"


def _require(rec: Mapping[str, Any], keys: Sequence[str], kind: str) -> None:
    missing = [k for k in keys if k not in rec]
    if missing:
        raise ValueError(f"online_outcomes: a {kind} record of {rec.get('planner')}/"
                         f"{rec.get('predictor')} episode {rec.get('episode')} lacks {missing} "
                         "(a closed-loop log written before absolute outcomes were logged)")


def online_outcomes(
    decisions: Sequence[Mapping[str, Any]], episodes: Sequence[Mapping[str, Any]], *,
    max_time: float = 60.0,
) -> pd.DataFrame:
    """The online outcome table: one row per (planner, predictor, episode) of a closed-loop log.

    This is the one place the study reads the closed loop's records (the ``"decision"`` and
    ``"episode"`` records of :func:`eval.decision_log.read_log`), from their absolute outcomes
    (:mod:`eval.outcomes`): an episode collided when its ``collision_with`` names a partner (or
    ``collision`` is set), was a near miss when it did not collide and its ``safety`` is
    ``"near_miss"`` (the minimum TTC to any vehicle, ``min_ttc``, below the run's
    ``near_miss_ttc``), and had an avoidable decision when some decision's ``avoidable`` is true
    (the executed branch unsafe or a near miss while another candidate's branch was safe).

    Returns:
        Columns ``planner, predictor, episode`` (int), ``collision``, ``collision_<class>`` for
        each of :data:`PARTNER_CLASSES` (the partner, :func:`partner_class`), ``near_miss,
        unsafe, avoidable, merged`` (0 / 1 floats; ``merged``: without a collision),
        ``min_ttc`` (to any vehicle over the episode [s], ``inf``: never closing in),
        ``n_decisions, n_conservative, n_non_defensive, n_planner_defect`` (counts) and
        ``time_to_merge`` [s] (``max_time`` where the host did not merge), sorted by planner,
        predictor, episode.

    Raises:
        ValueError: a record lacks the absolute outcome fields (one line naming it).
    """
    per: dict[tuple[str, str, int], dict[str, float]] = {}
    for d in decisions:
        _require(d, ("avoidable", "label"), "decision")
        key = (str(d["planner"]), str(d["predictor"]), int(d["episode"]))
        acc = per.setdefault(key, dict.fromkeys(("avoidable", *_RATIO_OUTCOMES.values()), 0.0))
        if d["avoidable"]:
            acc["avoidable"] = 1.0
        for label, col in _RATIO_OUTCOMES.items():
            acc[col] += d["label"] == label
    rows = []
    for e in episodes:
        _require(e, ("collision_with", "safety", "merged", "time_to_merge", "n_decisions"), "episode")
        key = (str(e["planner"]), str(e["predictor"]), int(e["episode"]))
        acc = per.get(key, dict.fromkeys(("avoidable", *_RATIO_OUTCOMES.values()), 0.0))
        cls = partner_class(e["collision_with"])
        if cls is None and e.get("collision"):
            cls = "unknown"
        collision = float(cls is not None)
        near = float(cls is None and e["safety"] == Safety.NEAR_MISS.value)
        merged = cls is None and bool(e["merged"]) and e["time_to_merge"] is not None
        rows.append({
            "planner": key[0], "predictor": key[1], "episode": key[2], "collision": collision,
            **{f"collision_{c}": float(cls == c) for c in PARTNER_CLASSES},
            "near_miss": near, "unsafe": max(collision, near), "avoidable": acc["avoidable"],
            "merged": float(merged),
            "min_ttc": math.inf if e.get("min_ttc") is None else float(e["min_ttc"]),
            "n_decisions": float(e["n_decisions"]),
            **{col: acc[col] for col in _RATIO_OUTCOMES.values()},
            "time_to_merge": float(e["time_to_merge"]) if merged else float(max_time),
        })  # fmt: skip
    cols = ["planner", "predictor", "episode", "collision",
            *(f"collision_{c}" for c in PARTNER_CLASSES), "near_miss", "unsafe", "avoidable",
            "merged", "min_ttc", "n_decisions", *_RATIO_OUTCOMES.values(), "time_to_merge"]
    return pd.DataFrame(rows, columns=cols).sort_values(["planner", "predictor", "episode"],
                                                        ignore_index=True)


def _simulated_samples(offset: int, n: int, cfg: StudyConfig) -> Any:
    seeds = offset + 10_000 * int(cfg.seed) + np.arange(int(n))
    cases, _ = simulate_cases(seeds, cfg.driver_preset)
    if len(cases) < 2:
        raise ValueError(f"study: only {len(cases)} of {n} simulated cases succeeded")
    samples = build_samples(cases, cfg.driver_preset.road, stride=cfg.sample_stride)
    if len(samples) == 0:
        raise ValueError("study: the simulated cases give no prediction samples")
    return samples


def _fit_bases(cfg: StudyConfig, train: Any, progress: bool) -> dict[str, Any]:
    models = {}
    with fixed_torch_threads(1):
        for base in tqdm(cfg.bases, desc="fitting bases", disable=not progress, unit="predictor"):
            models[base] = make_seeded(base, cfg.seed).fit(train)
    return models


def _offline(
    members: Mapping[str, FamilyMember], test: Any, cfg: StudyConfig, weights: NDArray[np.float64],
    progress: bool,
) -> tuple[pd.DataFrame, dict[str, NDArray[np.float64]]]:
    """Point metrics per member and ``{metric: (R, n_members)}`` on the case replicates."""
    norm = Normalisation(cfg.normalisation)
    crit = test.queries.criticality
    rows, reps = [], {k: [] for k in METRIC_NAMES}
    with fixed_torch_threads(1):
        for spec, member in tqdm(members.items(), desc="offline metrics", disable=not progress,
                                 unit="member"):
            probs = predict_with_truth(member, test.queries, test.gt)
            s = brier_decomposition(probs, test.gt, crit, normalisation=norm)
            rows.append({"member": spec, **{k: float(s[k]) for k in METRIC_NAMES}})
            _, sums, _ = case_sums(probs, test.gt, crit, test.case_id, None)
            r = metrics_from_case_sums(sums, weights, test.queries.n_patterns, norm)
            for k in METRIC_NAMES:
                reps[k].append(r[k])
    return pd.DataFrame(rows), {k: np.stack(v, axis=1) for k, v in reps.items()}


def _ratio(num: NDArray[np.float64], den: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.divide(num, den, out=np.zeros_like(num, dtype=np.float64), where=den > 0)


def _online_values(
    table: pd.DataFrame, planner: str, members: Sequence[str], weights: NDArray[np.float64],
) -> tuple[dict[str, NDArray[np.float64]], dict[str, NDArray[np.float64]]]:
    """Per outcome: ``(n_members,)`` point values and ``(R, n_members)`` on the scenario
    replicates (``weights (R, n_episodes)``), for one planner."""
    sub = table[table["planner"] == planner]
    piv = {c: sub.pivot(index="predictor", columns="episode", values=c) for c in
           ("collision", "near_miss", "unsafe", "avoidable", "n_decisions",
            *_RATIO_OUTCOMES.values(), "time_to_merge")}  # fmt: skip
    ep = piv["collision"].columns
    def mat(col: str, rows: Sequence[str]) -> NDArray[np.float64]:
        m = piv[col].reindex(index=list(rows), columns=ep).to_numpy(dtype=np.float64)
        if np.isnan(m).any():
            raise ValueError(f"study: the closed-loop log lacks episodes of {planner} with some member")
        return m

    ones = np.ones((1, len(ep)))
    point, reps = {}, {}
    for c in ("collision", "near_miss", "unsafe", "avoidable"):
        v = mat(c, members)
        point[c], reps[c] = (ones @ v.T)[0] / len(ep), (weights @ v.T) / weights.sum(1, keepdims=True)
    n = mat("n_decisions", members)
    for c, col in _RATIO_OUTCOMES.items():
        v = mat(col, members)
        # a member without decisions (on a replicate) has a share of 0, not NaN
        point[c] = _ratio(v.sum(1), n.sum(1))
        reps[c] = _ratio(weights @ v.T, weights @ n.T)
    delay = mat("time_to_merge", members) - mat("time_to_merge", [ORACLE])
    point["delay"], reps["delay"] = delay.mean(1), (weights @ delay.T) / weights.sum(1, keepdims=True)
    return point, reps


def collisions_by_partner(table: pd.DataFrame, predictors: Sequence[str]) -> dict[str, dict[str, int]]:
    """Collisions (episodes) per partner class (:data:`PARTNER_CLASSES`, classes without one
    left out) of each of ``predictors`` in rows of the online table (:func:`online_outcomes`;
    one planner's rows for per-planner counts)."""
    sub = table
    out: dict[str, dict[str, int]] = {}
    for spec in predictors:
        rows = sub[sub["predictor"] == spec]
        out[spec] = {c: int(n) for c in PARTNER_CLASSES if (n := rows[f"collision_{c}"].sum()) > 0}
    return out


def _read_log(loc: Location) -> Any:
    """:func:`eval.decision_log.read_log` of a log that may be on another filesystem."""
    if loc.local is not None:
        return read_log(loc.local)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "decisions.jsonl"
        path.write_bytes(loc.read_bytes())
        return read_log(path)


def strict_json(obj: Any) -> Any:
    """``obj`` with NaN / inf floats as ``None`` and numpy scalars / arrays as Python values
    (``json.dumps(..., allow_nan=False)`` accepts the result)."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _fmt(x: Any, nd: int = 2) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:+.{nd}f}"


def _ci(c: Sequence[Any]) -> str:
    return f"[{_fmt(c[0])}, {_fmt(c[1])}]"


def _scenes(cfg: Mapping[str, Any]) -> str:
    if cfg.get("scenarios", "all") != ScenarioSet.CRITICAL.value:
        return "every sampled scene"
    f = cfg["scenario_filter"]
    return (f"critical scenes only: initial host-target gap <= {f['max_gap']:g} m or TTC <= "
            f"{f['max_ttc']:g} s")


def _markdown(doc: Mapping[str, Any]) -> str:
    cfg = doc["config"]
    lines = [
        "# mergebench study: does the fatality-aware score predict closed-loop outcomes?", "",
        f"Preset `{cfg['preset']}`, {len(cfg['members'])} members, {cfg['episodes']} episodes per "
        f"planner x member ({_scenes(cfg)}), {doc['data']['n_test']} held-out samples ({doc['data']['n_test_cases']} "
        f"cases), {cfg['n_bootstrap']} bootstrap replicates, {int(100 * cfg['ci_level'])} % "
        f"intervals; run time {doc['timings']['total_s']:.0f} s.", "",
        "## Offline metrics of the family", "",
        "| member | B | G | C | D | B_c |", "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for m in doc["offline"]:
        lines.append(f"| {m['member']} | " + " | ".join(f"{m[k]:.4f}" for k in METRIC_NAMES) + " |")
    r = doc["offline_range"]
    lines += ["", f"C ranges {r['C'][0]:.4f} .. {r['C'][1]:.4f} ({r['C_ratio']:.1f}x), "
              f"D {r['D'][0]:.4f} .. {r['D'][1]:.4f} ({r['D_ratio']:.1f}x).", ""]
    for planner, p in doc["planners"].items():
        lines += [f"## Planner `{planner}`", "", "Kendall's tau across members (interval):", "",
                  "| offline \\ online | " + " | ".join(OUTCOMES) + " |",
                  "|---" * (len(OUTCOMES) + 1) + "|"]
        for k in METRIC_NAMES:
            cells = [f"{_fmt(p['tau'][k][o]['tau'])} {_ci(p['tau'][k][o]['ci'])}" for o in OUTCOMES]
            lines.append(f"| {k} | " + " | ".join(cells) + " |")
        lines += ["", "Headline comparisons:", ""]
        for name, h in p["headline"].items():
            val = h.get("diff", h.get("tau"))
            extra = f"; P(>0) = {h['p_greater']:.2f}" if "p_greater" in h and h["p_greater"] is not None else ""
            lines.append(f"- {name}: {_fmt(val)} {_ci(h['ci'])}{extra}")
        lines += ["", "Online outcomes per member:", "",
                  "| member | " + " | ".join(OUTCOMES) + " |", "|---" * (len(OUTCOMES) + 1) + "|"]
        for spec, row in p["online"].items():
            lines.append(f"| {spec} | " + " | ".join(
                "—" if row[o] is None else f"{row[o]:.3f}" for o in OUTCOMES) + " |")
        hits = {s: c for s, c in p["collisions_by_partner"].items() if c}
        lines += ["", "Collisions by partner (episodes): " + ("; ".join(
            f"{s}: " + ", ".join(f"{k} {n}" for k, n in c.items()) for s, c in hits.items())
            if hits else "none") + "."]
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the study
def run_study(
    out_dir: str | os.PathLike[str],
    config: StudyConfig | None = None,
    *,
    progress: bool = True,
    resume: bool = False,
    backend: BackendConfig | None = None,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run a study and write its outputs (see the module docstring).

    Args:
        out_dir: output directory (created if missing).
        config: the study's size and settings.
        progress: show progress bars.
        resume: continue the closed-loop run whose log is in ``out_dir/closed_loop`` (the same
            configuration); the offline part is recomputed (deterministic).
        backend: where the closed-loop episodes run (:mod:`merge_env.backends`).
        log: where stage messages go.

    Returns:
        The document written to ``study.json``.
    """
    cfg = config or StudyConfig()
    out = make_dir(out_dir)
    cl_dir = out / "closed_loop"
    if (cl_dir / "decisions.jsonl").exists() and not resume:
        raise FileExistsError(f"{cl_dir / 'decisions.jsonl'} exists; continue that study with --resume, "
                              "or choose a new --out directory")
    planners = [(name, planner_registry.make(name)) for name in cfg.planners]
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    log(f"[1/5] simulating {cfg.train_cases} training and {cfg.test_cases} held-out cases")
    train = _simulated_samples(30_000_000, cfg.train_cases, cfg)
    test = _simulated_samples(40_000_000, cfg.test_cases, cfg)
    timings["data_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    log(f"[2/5] fitting {len(cfg.bases)} base predictors on {len(train)} samples; "
        f"offline metrics of {len(cfg.members)} members on {len(test)} samples")
    bases = _fit_bases(cfg, train, progress)
    members = {s: FamilyMember.from_fitted(bases[parse_member(s)[0]], parse_member(s)[1])
               for s in cfg.members}
    rng = np.random.default_rng(cfg.seed)
    n_cases = int(np.unique(test.case_id).size)
    case_w = case_multiplicities(n_cases, cfg.n_bootstrap, rng)
    offline, offline_reps = _offline(members, test, cfg, case_w, progress)
    timings["offline_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    n_runs = len(cfg.planners) * (len(cfg.members) + 1) * cfg.episodes
    log(f"[3/5] closed loop: {len(cfg.planners)} planners x {len(cfg.members) + 1} predictors "
        f"(the members and the oracle) x {cfg.episodes} episodes = {n_runs} episodes")
    cl_cfg = ClosedLoopConfig(preset=cfg.preset, max_time=cfg.max_time, near_miss_ttc=cfg.near_miss_ttc)
    seeds = None
    if cfg.scenarios is ScenarioSet.CRITICAL:
        seeds = episode_seeds(cfg.episodes, cfg.seed, cfg.preset, cfg.scenarios, cfg.scenario_filter,
                              cl_cfg.time)
    run_closed_loop(
        planners, [*members.items(), (ORACLE, ORACLE)], cfg.episodes, cl_dir, config=cl_cfg,
        seed=cfg.seed, progress=progress, resume=resume, backend=backend, episode_seeds=seeds,
        run_info={"study": {k: v for k, v in cfg.to_json().items() if k in _EPISODE_KEYS}},
    )  # fmt: skip
    contents = _read_log(cl_dir / "decisions.jsonl")
    table = online_outcomes(contents.decisions, contents.episodes, max_time=cfg.max_time)
    timings["closed_loop_s"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    log("[4/5] Kendall's tau of every offline metric x online outcome, bootstrap intervals")
    specs = list(cfg.members)
    ep_w = case_multiplicities(cfg.episodes, cfg.n_bootstrap, rng)
    draws = member_draws(len(specs), cfg.n_bootstrap, rng)
    off_point = {k: offline[k].to_numpy() for k in METRIC_NAMES}
    lvl = cfg.ci_level
    per_planner: dict[str, Any] = {}
    online_ci: dict[str, dict[str, Any]] = {}
    for planner in tqdm(cfg.planners, desc="tau", disable=not progress, unit="planner"):
        on_point, on_reps = _online_values(table, planner, specs, ep_w)
        taus = {k: {o: bootstrap_tau(off_point[k], on_point[o], offline_reps[k], on_reps[o], draws,
                                     level=lvl) for o in OUTCOMES} for k in METRIC_NAMES}
        headline: dict[str, Any] = {}
        for o in UNSAFE_OUTCOMES:
            headline[f"tau(Bc) - tau(B) vs {o}"] = tau_difference(taus["Bc"][o], taus["B"][o], level=lvl)
            headline[f"tau(D) vs {o}"] = {"tau": taus["D"][o]["tau"], "ci": taus["D"][o]["ci"]}
        headline["tau(C) vs delay"] = {"tau": taus["C"]["delay"]["tau"], "ci": taus["C"]["delay"]["ci"]}
        headline["tau(C) vs conservative"] = {"tau": taus["C"]["conservative"]["tau"],
                                              "ci": taus["C"]["conservative"]["ci"]}
        headline["tau(D) vs non_defensive"] = {"tau": taus["D"]["non_defensive"]["tau"],
                                               "ci": taus["D"]["non_defensive"]["ci"]}
        online_ci[planner] = {o: [percentile_interval(on_reps[o][:, i], lvl) for i in range(len(specs))]
                              for o in OUTCOMES}
        per_planner[planner] = {
            "online": {s: {o: on_point[o][i] for o in OUTCOMES} for i, s in enumerate(specs)},
            "online_ci": {s: {o: list(online_ci[planner][o][i]) for o in OUTCOMES}
                          for i, s in enumerate(specs)},
            "tau": {k: {o: {"tau": v["tau"], "ci": v["ci"]} for o, v in row.items()}
                    for k, row in taus.items()},
            "headline": headline,
            "collisions_by_partner": collisions_by_partner(table[table["planner"] == planner],
                                                           [*specs, ORACLE]),
        }  # fmt: skip
    timings["validity_s"] = time.perf_counter() - t3

    log("[5/5] writing study.json, study.md, online.parquet, offline.parquet, plots, report.html")
    off_ci = {k: [percentile_interval(offline_reps[k][:, i], lvl) for i in range(len(specs))]
              for k in METRIC_NAMES}
    c, d = off_point["C"], off_point["D"]
    doc = strict_json({
        "study": "does the fatality-aware score predict closed-loop outcomes? (docs/study.md)",
        "config": cfg.to_json(),
        "data": {"n_train": len(train), "n_test": len(test), "n_test_cases": n_cases,
                 "patterns": list(test.pattern_names)},
        "offline": [{**row, "ci": {k: list(off_ci[k][i]) for k in METRIC_NAMES}}
                    for i, row in enumerate(offline.to_dict("records"))],
        "offline_range": {"C": [c.min(), c.max()], "D": [d.min(), d.max()],
                          "C_ratio": c.max() / c.min() if c.min() > 0 else math.inf,
                          "D_ratio": d.max() / d.min() if d.min() > 0 else math.inf},
        "outcomes": list(OUTCOMES),
        "planners": per_planner,
        "timings": {},
    })  # fmt: skip
    figures = []
    for planner in cfg.planners:
        path = out / f"study_{planner}.png"
        with atomic_path(path, suffix=".png") as tmp:
            plot_metric_vs_outcome(
                {k: off_point[k] for k in ("B", "Bc", "C", "D")},
                {k: np.asarray(off_ci[k]) for k in ("B", "Bc", "C", "D")},
                {o: np.asarray([per_planner[planner]["online"][s][o] for s in specs], dtype=float)
                 for o in ("unsafe", "avoidable", "non_defensive", "delay")},
                {o: np.asarray(online_ci[planner][o], dtype=float)
                 for o in ("unsafe", "avoidable", "non_defensive", "delay")},
                {k: {o: per_planner[planner]["tau"][k][o]["tau"]
                     for o in ("unsafe", "avoidable", "non_defensive", "delay")}
                 for k in ("B", "Bc", "C", "D")},
                title=f"{planner}: offline metric vs online outcome per member", path=tmp,
            )  # fmt: skip
        figures.append(path)
    for name, frame in (("online.parquet", table), ("offline.parquet", offline)):
        with atomic_path(out / name, suffix=".parquet") as tmp:
            frame.to_parquet(tmp, index=False)
    timings["total_s"] = time.perf_counter() - t0
    doc["timings"] = {k: round(v, 2) for k, v in timings.items()}
    md = _markdown(doc)
    atomic_write_text(out / "study.md", md + "\n")
    atomic_write_text(out / "study.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    write_html_page(out / "report.html", "mergebench study", md, figures)
    log(md)
    log(f"\noutputs in {out}/ ({timings['total_s']:.0f} s)")
    return doc
