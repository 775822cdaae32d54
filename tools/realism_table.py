"""Issue 24's realism check of ``mergebench stats`` outputs against a reference, as a Markdown table.

    python tools/realism_table.py REF STATS.json [STATS2.json ...]

REF is a shipped reference name (``ngsim_us101``, ``ngsim_i80``) or a reference JSON. For each
target quantile of REF it prints the simulated value of every stats file and whether it lies
within the issue's tolerance (defined once, in ``merge_env.calibration.realism``):

* approach states (``state_*``) and other quantiles: 1 m/s for speeds, 25 % for distances [m];
* the I-80 accepted lead time gap p25 / p75: 0.2 s;
* merge-moment medians: 25 % for gaps (s, m), 0.5 m/s with the target's sign for the speed
  differences (``merger_minus_follower_speed``, ``leader_minus_merger_speed``).

A closing line per stats file counts the ``state_*`` quantiles within tolerance and gives their
mean error in tolerances (the mean over them of ``|sim - real| / tolerance``).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from merge_env.calibration.realism import tolerance, within
from merge_env.data.stats import load_reference

STATS = ("p10", "p25", "p50", "p75", "p90")


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    ref = load_reference(argv[0])
    runs = [json.loads(Path(a).read_text())["quantities"] for a in argv[1:]]
    print("| quantity | stat | real | " + " | ".join(Path(a).parent.name for a in argv[1:]) + " |")
    print("|---|---|---|" + "---|" * len(runs))
    hits = [0] * len(runs)
    errors = [0.0] * len(runs)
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
                if key.startswith("state_"):
                    errors[i] += (abs(sim - tgt) if sim is not None else math.inf) / tolerance(key, stat, tgt)
                cells.append(f"{sim:.3g}{'' if ok else ' (x)'}" if sim is not None else "-")
            print(f"| {key} | {stat} | {tgt:g} | " + " | ".join(cells) + " |")
    if total:
        print("\napproach quantiles within tolerance: "
              + ", ".join(f"{Path(a).parent.name} {h} of {total} (error {e / total:.2f})"
                          for a, h, e in zip(argv[1:], hits, errors)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
