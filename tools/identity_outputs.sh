#!/usr/bin/env bash
# The project's public outputs from one checkout, for a before / after identity check of a change
# that must not alter them (a refactoring, a faster kernel):
#
#   tools/identity_outputs.sh REPO OUT      # e.g. a `git worktree` of the old commit, then HEAD
#   tools/identity_outputs.sh --compare OUT_BEFORE OUT_AFTER
#
# Outputs: the simulated cases of 3 presets x 3 seeds (Parquet shards, case table, manifest),
# `mergebench bench --seed 0` (results.json, table.md) and a 20-episode closed-loop grid (2 planners x
# 2 predictors x 5 episodes: summary.json, decisions.jsonl). --compare lists every file that differs
# after dropping wall-clock fields (timings.json, keys ending in _s or naming seconds, rates, times).
# PYTHON (default: python) must have the project's dependencies; REPO goes first on PYTHONPATH.
set -euo pipefail
PY=${PYTHON:-python}
if [[ ${1:-} == --compare ]]; then
    exec "$PY" - "$2" "$3" <<'PYEOF'
import json, sys
from pathlib import Path

TIMING = ("wall", "seconds", "elapsed", "per_minute", "created", "started", "finished", "timestamp")

def timing(key):
    return key.endswith("_s") or any(t in key.lower() for t in TIMING)

def strip(o):
    if isinstance(o, dict):
        return {k: strip(v) for k, v in o.items() if not timing(k)}
    if isinstance(o, list):
        return [strip(v) for v in o]
    return o

def load(p):
    if p.suffix == ".json":
        return strip(json.loads(p.read_text()))
    if p.suffix == ".jsonl":
        return [strip(json.loads(line)) for line in p.read_text().splitlines()]
    return p.read_bytes()

SKIP = {"timings.json"}  # wall-clock times only
a, b = Path(sys.argv[1]), Path(sys.argv[2])
fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name not in SKIP}
fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name not in SKIP}
bad = sorted(str(r) for r in fa ^ fb) + sorted(str(r) for r in fa & fb if load(a / r) != load(b / r))
print(f"{len(fa & fb)} files compared, {len(bad)} differ" + "".join(f"\n  {r}" for r in bad))
sys.exit(1 if bad else 0)
PYEOF
fi
REPO=$(cd "$1" && pwd)
OUT=$2
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
cd "$REPO"
mb() { PYTHONPATH="$REPO" "$PY" -m eval.cli "$@"; }
for preset in i80_congested us101_moderate free_flow; do
    for seed in 0 1 2; do
        mb simulate --preset "$preset" --cases 40 --seed "$seed" --out "$OUT/sim_${preset}_$seed" --no-progress >/dev/null
    done
done
mb bench --seed 0 --out "$OUT/bench" --no-progress >/dev/null
mb closed-loop --planner gap risk --predictor cv uniform --episodes 5 --seed 0 --out "$OUT/closed_loop" --no-progress >/dev/null
echo "outputs of $(git -C "$REPO" rev-parse --short HEAD) in $OUT"
