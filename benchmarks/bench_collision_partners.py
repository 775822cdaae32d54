"""Collisions of closed-loop episodes by partner (issue 21: the driver models' non-target crashes).

Runs :func:`eval.closed_loop.run_episode` (what ``mergebench closed-loop --seed 0`` runs: episode
``i`` on simulator seed ``i``) for each shipped planner with the oracle predictor on both presets,
and for every episode that ended in a collision finds who overlaps whom in its last frame
(:func:`merge_env.sim.kernels.overlap_matrix`): host-target, host and another vehicle (by slot: 2
the target's front, 5 the target's follower, ...) or target and another vehicle. Prints one line
per preset x planner (episodes, merged without a collision, collisions by partner) and writes
them as JSON.

Run: ``.venv/bin/python benchmarks/bench_collision_partners.py [--episodes 1000] [--out FILE]``
(about 1-2 minutes per 1,000 episodes and planner on an idle core).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from eval import planners as planner_registry
from eval.closed_loop import ORACLE, ClosedLoopConfig, EpisodeResult, run_episode
from eval.worlds import SimWorld
from merge_env.sim.kernels import overlap_matrix


def partners(res: EpisodeResult, seed: int, cfg: ClosedLoopConfig) -> tuple[str, list[int]]:
    """``(kind, other slots)`` of the collision that ended episode ``res``."""
    last = res.trajectory[-1]
    w = SimWorld(seed, cfg)
    pres = np.asarray(w.sim.scene.present[0])
    m = overlap_matrix(last[None, :, 0], last[None, :, 1], w.length[None], w.width[None], pres[None])[0]
    if m[0, 1]:
        return "host-target", []
    if m[0].any():
        return "host-other", [int(j) for j in np.flatnonzero(m[0])]
    return "target-other", [int(j) for j in np.flatnonzero(m[1]) if j != 0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--planner", nargs="+", default=["gap", "risk", "yield_gate"])
    ap.add_argument("--preset", nargs="+", default=["i80_congested", "us101_moderate"])
    ap.add_argument("--out", default=None, help="JSON file of the counts")
    args = ap.parse_args()
    out = {}
    for preset in args.preset:
        cfg = ClosedLoopConfig(preset=preset)
        for name in args.planner:
            planner = planner_registry.make(name)
            c: dict = {"episodes": args.episodes, "merged": 0, "collisions": 0, "host-target": 0,
                       "host-other": 0, "target-other": 0, "other_slots": {}}
            for i in range(args.episodes):
                res = run_episode(planner, ORACLE, seed=i, config=cfg, episode=i)
                c["merged"] += int(res.merged and not res.collision)
                if res.collision:
                    kind, slots = partners(res, i, cfg)
                    c["collisions"] += 1
                    c[kind] += 1
                    for j in slots:
                        c["other_slots"][str(j)] = c["other_slots"].get(str(j), 0) + 1
            out[f"{preset}/{name}"] = c
            print(preset, name, c, flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
