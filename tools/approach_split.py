"""Issue 24's approach states of a preset, split by outcome and by the target's decision (round 8).

    python tools/approach_split.py PRESET.json [--seed S | --seeds A:B] [--cases N]
                                   [--set FIELD=VALUE ...] [--phases]

Simulates in process (``simulate_cases``, no files written) either the scenarios of ``mergebench
simulate --seed S --cases N`` (the first N cases of ``merge_env.data.synthetic.scenario_seeds(S,
0, ...)``; ``--seed 0`` by default) or the scenario seeds A to B-1 (``--seeds 100000:101000``),
with the preset file's fields changed by ``--set`` (``host.drop_speed=4``, ``target.bias=-1.5``,
``host.patience=0:3`` for a pair). Prints one JSON object: the approach quantiles within
tolerance of ``ngsim_us101`` (``merge_env.calibration.realism``, as ``tools/realism_table.py``
counts them) and their mean error in tolerances, the misses, the merge-moment medians and
whether each is within tolerance, the yield and let-by shares, the skip reasons, and per
outcome the cases, approach frames per case and the share of all lag frames whose lag is
faster than the merger by more than 0.9 / 1.9 m/s (the real p90 and the edge of its
tolerance). ``--phases`` adds the frames of each outcome by the target's decision at that
step (undecided / yield / pass) and, for passing cases after the pass decision, by the time
since it (the step function is wrapped to record the decision; the simulation is unchanged).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

import merge_env.sim.cases as sim_cases
from merge_env.calibration.realism import tolerance, within
from merge_env.config import Outcome
from merge_env.data.stats import (
    approach_frames,
    approach_neighbours,
    load_reference,
    merge_samples,
    summary,
)
from merge_env.data.synthetic import scenario_seeds
from merge_env.sim.drivers import DriverPreset, preset_from_file

STATS = ("p10", "p25", "p50", "p75", "p90")
PHASE_BINS = ((0.0, 1.0), (1.0, 3.0), (3.0, 6.0), (6.0, 10.0), (10.0, math.inf))
"""Time since the target's pass decision [s] of the ``--phases`` split."""


def with_fields(preset: DriverPreset, changes: Sequence[str]) -> DriverPreset:
    """``preset`` with ``FIELD=VALUE`` changes (``host.x``, ``target.x`` or a top-level field;
    ``lo:hi`` for a pair)."""
    parts: dict[str, dict[str, Any]] = {"host": {}, "target": {}, "": {}}
    for item in changes:
        key, sep, text = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: expected FIELD=VALUE")
        value: Any = tuple(float(t) for t in text.split(":")) if ":" in text else float(text)
        group, _, name = key.rpartition(".")
        if group not in parts:
            raise SystemExit(f"--set {item!r}: FIELD is host.NAME, target.NAME or a preset field")
        parts[group][name] = value
    try:
        host = dataclasses.replace(preset.host, **parts["host"])
        target = dataclasses.replace(preset.target, **parts["target"])
        return dataclasses.replace(preset, host=host, target=target, **parts[""])
    except (TypeError, ValueError) as exc:
        raise SystemExit(f"--set: {exc}") from None


def _simulate(preset: DriverPreset, seed: int | None, seeds: range | None, n_cases: int) -> tuple[list[Any], dict[str, int], np.ndarray]:
    if seeds is not None:
        arr = np.arange(seeds.start, seeds.stop, dtype=np.int64)
        cases, counts = sim_cases.simulate_cases(arr, preset)
        return cases, counts, arr
    arr = scenario_seeds(int(seed or 0), 0, int(1.25 * n_cases) + 20)
    cases, counts = sim_cases.simulate_cases(arr, preset)
    if len(cases) < n_cases:
        raise SystemExit(f"only {len(cases)} cases from {arr.size} scenarios")
    return cases[:n_cases], counts, arr


def _lag_frames(case: Any, road: Any) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices (case frames) and lag dv [m/s] of the approach frames that have a lag
    (``merge_samples``' ``state_lag_dv``)."""
    frames, _, dv = approach_neighbours(case, road, approach_frames(case, road))["lag"]
    return frames, dv


def main(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("preset_file")
    ap.add_argument("--seed", type=int, default=None, help="scenarios of `simulate --seed S` (default 0)")
    ap.add_argument("--seeds", default=None, help="scenario seeds A:B (A to B-1) instead")
    ap.add_argument("--cases", type=int, default=1000, help="cases of --seed (default 1000)")
    ap.add_argument("--set", dest="changes", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--phases", action="store_true", help="split by the target's decision")
    args = ap.parse_args(argv)
    preset = with_fields(preset_from_file(args.preset_file), args.changes)
    seeds = None
    if args.seeds is not None:
        a, _, b = args.seeds.partition(":")
        seeds = range(int(a), int(b))
    record: dict[str, list[np.ndarray]] = {"dec": [], "ps": []}
    if args.phases:
        step = sim_cases.sim_step

        def recording_step(sim: Any, params: Any, eps: Any) -> Any:
            out = step(sim, params, eps)
            record["dec"].append(np.array(out.drivers.decision))
            record["ps"].append(np.array(out.drivers.pass_steps))
            return out

        sim_cases.sim_step = recording_step  # type: ignore[assignment]
        if seeds is None or len(seeds) > 256:
            raise SystemExit("--phases: pass --seeds A:B with at most 256 seeds (one batch)")
    cases, counts, arr = _simulate(preset, args.seed, seeds, args.cases)
    road = preset.road
    stats = summary(merge_samples(cases, road=road))
    ref = load_reference("ngsim_us101")["quantities"]
    hits, err, misses, moment = 0, 0.0, [], {}
    for key, q in ref.items():
        for st in STATS:
            if not isinstance(q.get(st), (int, float)):
                continue
            tgt, sim = float(q[st]), float(stats.get(key, {}).get(st, math.nan))
            ok = within(key, st, tgt, sim)
            if key.startswith("state_"):
                hits += ok
                err += abs(sim - tgt) / tolerance(key, st, tgt)
                if not ok:
                    misses.append(f"{key}.{st}")
            elif st == "p50":
                moment[key] = {"sim": round(sim, 3), "real": tgt, "within": ok}
    out: dict[str, Any] = {
        "preset": preset.name, "changes": args.changes, "cases": len(cases),
        "within": hits, "error": round(err / 30, 3), "misses": misses, "merge_moment": moment,
        "yield_share": round(sum(c.outcome is Outcome.YIELD for c in cases) / len(cases), 4),
        "let_by_share": round(float(stats["let_by_share"]["mean"]), 4),
        "skipped": {k: v for k, v in counts.items() if k != "ok" and v},
    }
    lag = {id(c): _lag_frames(c, road) for c in cases}
    total = sum(dv.size for _, dv in lag.values())
    for oc in (Outcome.YIELD, Outcome.PASS):
        cs = [c for c in cases if c.outcome is oc]
        dv = np.concatenate([lag[id(c)][1] for c in cs]) if cs else np.zeros(0)
        n_frames = merge_samples(cs, road=road)["state_speed"].size if cs else 0
        out[oc.value] = {"cases": len(cs), "frames_per_case": round(n_frames / max(1, len(cs)), 1),
                         "lag_frames_share": round(dv.size / total, 3),
                         "above_0.9": round(float(np.sum(dv > 0.9)) / total, 3),
                         "above_1.9": round(float(np.sum(dv > 1.9)) / total, 3)}
    if args.phases:
        dec, ps = np.array(record["dec"]), np.array(record["ps"])
        row = {int(s): i for i, s in enumerate(arr)}
        dt = cases[0].dt if cases else 0.1
        phases: dict[str, Any] = {}
        for c in cases:
            b = row[int(c.meta["seed"])]
            frames, dv = lag[id(c)]
            # the decision a frame shows is that of the step before it; the first frame's is
            # the initial one (undecided)
            st = frames + c.first_frame - 1
            first = st < 0
            f_decs = np.where(first, 0, dec[np.maximum(st, 0), b])
            f_pss = np.where(first, 0, ps[np.maximum(st, 0), b]) * dt
            for f_dec, f_ps, f_dv in zip(f_decs, f_pss, dv):
                name = ("undecided", "yield", "pass")[int(f_dec)]
                if c.outcome is Outcome.PASS and name == "pass":
                    lo, hi = next(p for p in PHASE_BINS if p[0] <= f_ps < p[1])
                    name = f"pass {lo:g}-{hi:g} s"
                key = f"{c.outcome.value} case, {name}"
                got = phases.setdefault(key, [0, 0])
                got[0] += 1
                got[1] += int(f_dv > 0.9)
        out["phases"] = {k: {"frames_share": round(n / total, 3), "above_0.9_of_them": round(a / n, 2)}
                         for k, (n, a) in sorted(phases.items())}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
