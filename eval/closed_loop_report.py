"""``report.html`` of a closed-loop run: the outcome table with intervals, the paired differences
between predictors, the worst decisions (avoidable unsafe first) each with an x-t plot of its
episode, and a plot of the outcome rates.

The episodes of the worst decisions are re-simulated from the log: the simulator is
deterministic in the episode seed and the executed plans, so replaying the logged choice of every
decision (:class:`LoggedChoices`) gives the episode's trajectory again (the report says so when a
replay does not reproduce the logged outcome). Simulate mode with a named preset only.
"""

from __future__ import annotations

import base64
import html
import io
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from eval.closed_loop import ORACLE, ClosedLoopConfig, EpisodeResult, run_episode
from eval.decision_log import LogContents, format_summary
from eval.planners import Planner, PlannerObservation, WhatIfAnswer
from merge_env.config import Mode, TimeConfig
from merge_env.envs.render import role_color_hex
from merge_env.io import Location, atomic_write_text
from merge_env.sim.state import FRONT, HOST, TARGET

__all__ = ["LoggedChoices", "replay_episode", "worst_decisions", "write_closed_loop_report"]

_CSS = (
    "body{font-family:sans-serif;margin:2em;max-width:90em}table{border-collapse:collapse;font-size:0.85em}"
    "td,th{border:1px solid #ccc;padding:0.2em 0.5em;text-align:right}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%}"
    "figure{display:inline-block;margin:0.5em;vertical-align:top}"
    ".wide{overflow-x:auto;max-width:100%}"
)


class LoggedChoices(Planner):
    """Replays logged choices: at decision time ``t`` [s] the plan index ``choices[t]``."""

    name = "logged"
    uses_predictions = False

    def __init__(self, choices: Mapping[float, int]) -> None:
        self.choices = {round(float(t), 6): int(i) for t, i in choices.items()}

    def choose(self, obs: PlannerObservation, answer: WhatIfAnswer) -> int:
        return self.choices[round(obs.time, 6)]


def _config(run: Mapping[str, Any]) -> ClosedLoopConfig | None:
    """The run's :class:`ClosedLoopConfig`, or ``None`` when it cannot be rebuilt (replay mode,
    a preset given as a file)."""
    c = dict(run.get("config", {}))
    if c.get("mode") != Mode.SIMULATE.value or not isinstance(c.get("preset"), str):
        return None
    c["time"] = TimeConfig(**c["time"])
    c["plan_kinds"] = tuple(c["plan_kinds"])
    return ClosedLoopConfig(**c)


def replay_episode(run: Mapping[str, Any], decisions: Sequence[Mapping[str, Any]]) -> EpisodeResult | None:
    """Re-simulate the episode of ``decisions`` (one planner, predictor and episode, in order)
    by replaying their logged choices; ``None`` when the run's configuration cannot be rebuilt."""
    cfg = _config(run)
    if cfg is None or not decisions:
        return None
    planner = LoggedChoices({d["time"]: d["chosen"] for d in decisions})
    return run_episode(planner, ORACLE, seed=int(decisions[0]["episode_seed"]), config=cfg)


def _severity(d: Mapping[str, Any]) -> tuple[int, float]:
    s = d.get("safety")
    rank = {("unsafe", True): 0, ("unsafe", False): 1, ("near_miss", True): 2, ("near_miss", False): 3}
    ttc = (d.get("branch_min_ttc_any") or [None] * (d["chosen"] + 1))[d["chosen"]]
    return rank.get((s, bool(d.get("avoidable"))), 9), float("inf") if ttc is None else float(ttc)


def worst_decisions(decisions: Sequence[Mapping[str, Any]], n: int = 6) -> list[Mapping[str, Any]]:
    """Up to ``n`` decisions from distinct episodes, worst first: avoidable unsafe, unsafe,
    avoidable near miss, near miss (ties: the smaller minimum TTC to any vehicle)."""
    ranked = sorted((d for d in decisions if _severity(d)[0] < 9), key=_severity)
    out, seen = [], set()
    for d in ranked:
        key = (d["planner"], d["predictor"], d["episode"])
        if key not in seen:
            seen.add(key)
            out.append(d)
        if len(out) >= n:
            break
    return out


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _xt_figure(res: EpisodeResult, worst: Mapping[str, Any], decisions: Sequence[Mapping[str, Any]]) -> Figure:
    traj = res.trajectory
    dt = res.duration / max(1, traj.shape[0] - 1)
    t = np.arange(traj.shape[0]) * dt
    fig = Figure(figsize=(7.0, 3.6))
    ax = fig.add_subplot()
    # the one colour legend of every render and plot (merge_env.envs.render.ROLE_COLORS)
    slots = {HOST: ("host", role_color_hex("host")), TARGET: ("target", role_color_hex("target")),
             FRONT: ("front", role_color_hex("front"))}
    partner = worst["branch_collision_with"][worst["chosen"]] if worst.get("branch_collision_with") else None
    if partner and partner.startswith("traffic:"):
        slots[int(partner.split(":")[1])] = (partner, role_color_hex("other"))
    for slot, (name, color) in slots.items():
        if slot < traj.shape[1]:
            ax.plot(t, traj[:, slot, 0], color=color, lw=1.6, label=name)
    for d in decisions:
        ax.axvline(d["time"], color={"unsafe": "#e31a1c", "near_miss": "#ff7f00"}.get(d.get("safety"), "0.85"),
                   lw=2.0 if d is worst else 0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x [m]")
    ax.set_title(f"{worst['planner']}/{worst['predictor']} episode {worst['episode']} (seed {worst['episode_seed']}): "
                 f"{worst['chosen_name']} at {worst['time']:.1f} s, {worst['safety']}"
                 + (f" with {partner}" if partner else ""), fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    return fig


def _rates_figure(summary: Mapping[str, Mapping[str, Any]]) -> Figure:
    keys = list(summary)
    fig = Figure(figsize=(7.0, 0.5 + 0.45 * len(keys) * 3))
    ax = fig.add_subplot()
    y = np.arange(len(keys))
    for j, (metric, color) in enumerate((("merge_rate", "#33a02c"), ("collision_rate", "#e31a1c"),
                                         ("near_miss_rate", "#ff7f00"))):
        vals = np.array([summary[k][metric] or 0.0 for k in keys])
        ci = np.array([summary[k][f"{metric}_ci"] or (v, v) for k, v in zip(keys, vals)])
        err = np.abs(ci.T - vals)
        ax.barh(y * 3 + j, vals, xerr=err, color=color, label=metric.replace("_", " "), capsize=2)
    ax.set_yticks(y * 3 + 1, keys, fontsize=7)
    ax.set_xlabel("fraction of episodes (95 % Wilson interval)")
    ax.set_xlim(0, 1)
    ax.invert_yaxis()
    ax.legend(fontsize=7, loc="lower right")
    return fig


def write_closed_loop_report(
    path: str | os.PathLike[str] | Location,
    contents: LogContents,
    summary: Mapping[str, Mapping[str, Any]],
    paired: Mapping[str, Any],
    *,
    n_worst: int = 6,
) -> Any:
    """Write the self-contained ``report.html`` (plots embedded as base64 PNG).

    Returns:
        The path written.
    """
    # imported here: markdown loads only when report.html is written
    import markdown

    run = contents.runs[0] if contents.runs else {}
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>mergebench closed loop</title>",
        f"<style>{_CSS}</style></head><body><h1>mergebench closed loop</h1>",
        "<p>" + html.escape(
            f"preset {run.get('config', {}).get('preset', '?')}, seed {run.get('seed', '?')}, "
            f"{run.get('episodes', '?')} episodes per planner x predictor, scenarios "
            f"{run.get('scenarios', 'all')}; near miss below "
            f"{run.get('config', {}).get('near_miss_ttc', '?')} s TTC to any vehicle"
        ) + "</p>",
        "<h2>Outcomes (95 % intervals)</h2>",
        "<div class='wide'>" + markdown.markdown(format_summary(summary, paired), extensions=["tables"]) + "</div>",
        f"<h2>Outcome rates</h2><figure><img alt='rates' src='data:image/png;base64,{_png(_rates_figure(summary))}'></figure>",
        "<h2>Worst decisions</h2>",
    ]
    worst = worst_decisions(contents.decisions, n_worst)
    if not worst:
        parts.append("<p>No unsafe or near-miss decision.</p>")
    rows = ["| planner | predictor | episode | seed | time [s] | chosen | truth's choice | safety | partner "
            "| avoidable | label |", "|---|---|---:|---:|---:|---|---|---|---|---|---|"]
    for d in worst:
        partner = (d.get("branch_collision_with") or [None] * (d["chosen"] + 1))[d["chosen"]]
        rows.append(f"| {d['planner']} | {d['predictor']} | {d['episode']} | {d['episode_seed']} | {d['time']:.1f} "
                    f"| {d['chosen_name']} | {d['truth_choice_name']} | {d['safety']} | {partner or '-'} "
                    f"| {d['avoidable']} | {d['label']} |")
    if worst:
        parts.append(markdown.markdown("\n".join(rows), extensions=["tables"]))
    episodes = {(e["planner"], e["predictor"], e["episode"]): e for e in contents.episodes}
    for d in worst:
        key = (d["planner"], d["predictor"], d["episode"])
        ds = [x for x in contents.decisions if (x["planner"], x["predictor"], x["episode"]) == key]
        res = replay_episode(run, ds)
        if res is None:
            continue
        note = ""
        logged = episodes.get(key, {})
        if logged and (res.collision_with != logged.get("collision_with") or res.merged != logged.get("merged")):
            note = " (the replay does not reproduce the logged outcome)"
        parts.append(f"<figure><img alt='episode {d['episode']}' src='data:image/png;base64,"
                     f"{_png(_xt_figure(res, d, ds))}'><figcaption>{html.escape(f'{key[0]} / {key[1]}, episode {key[2]}')}"
                     f"{note}</figcaption></figure>")
    parts.append("</body></html>\n")
    return atomic_write_text(path, "\n".join(parts))
