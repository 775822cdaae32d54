"""Issue 24's realism check of ``mergebench stats`` outputs against a reference, as a Markdown table.

    python tools/realism_table.py REF STATS.json [STATS2.json ...]

REF is a shipped reference name (``ngsim_us101``, ``ngsim_i80``) or a reference JSON. For each
target quantile of REF it prints the simulated value of every stats file and whether it lies
within the issue's tolerance:

* approach states (``state_*``) and other quantiles: 1 m/s for speeds, 25 % for distances [m];
* the I-80 accepted lead time gap p25 / p75: 0.2 s;
* merge-moment medians: 25 % for gaps (s, m), 0.5 m/s with the target's sign for the speed
  differences (``merger_minus_follower_speed``, ``leader_minus_merger_speed``).

A closing line per stats file counts the ``state_*`` quantiles within tolerance.
"""

from __future__ import annotations

import json
import math
import sys
from importlib import resources
from pathlib import Path

SPEED_DIFFS = ("merger_minus_follower_speed", "leader_minus_merger_speed")
STATS = ("p10", "p25", "p50", "p75", "p90")


def load_reference(ref: str) -> dict:
    """A reference by shipped name or path."""
    p = Path(ref)
    if not p.exists():
        p = Path(str(resources.files("merge_env.data").joinpath("references", f"{ref}.json")))
    return json.loads(p.read_text())


def within(key: str, stat: str, target: float, sim: float) -> bool:
    """Whether ``sim`` is within issue 24's tolerance of ``target`` (module docstring)."""
    if sim is None or not math.isfinite(sim):
        return False
    if key in SPEED_DIFFS:
        return abs(sim - target) <= 0.5 and (sim > 0) == (target > 0)
    if key == "accepted_lead_gap_s" and stat in ("p25", "p75"):
        return abs(sim - target) <= 0.2
    if key.endswith("speed") or key.endswith("_dv"):
        return abs(sim - target) <= 1.0
    return abs(sim - target) <= 0.25 * abs(target)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    ref = load_reference(argv[0])
    runs = [json.loads(Path(a).read_text())["quantities"] for a in argv[1:]]
    print("| quantity | stat | real | " + " | ".join(Path(a).parent.name for a in argv[1:]) + " |")
    print("|---|---|---|" + "---|" * len(runs))
    hits = [0] * len(runs)
    total = 0
    for key, q in ref["quantities"].items():
        for stat in STATS:
            if not isinstance(q.get(stat), (int, float)):
                continue
            tgt = float(q[stat])
            total += key.startswith("state_")
            cells = []
            for i, run in enumerate(runs):
                sim = run.get(key, {}).get(stat)
                ok = within(key, stat, tgt, sim if sim is not None else math.nan)
                hits[i] += ok and key.startswith("state_")
                cells.append(f"{sim:.3g}{'' if ok else ' (x)'}" if sim is not None else "-")
            print(f"| {key} | {stat} | {tgt:g} | " + " | ".join(cells) + " |")
    if total:
        print("\napproach quantiles within tolerance: "
              + ", ".join(f"{Path(a).parent.name} {h} of {total}" for a, h in zip(argv[1:], hits)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
