"""Scale-out: ``mergebench simulate`` cases per minute on the local pool and on Ray, in one run.

Runs the same ``simulate`` command (same seed, same case count) as the user types it:

* ``--backend local --workers 2`` (the default process pool): the baseline;
* ``--backend ray --workers 1`` and ``--workers 2`` (a local Ray instance started by the
  command, so Ray's start-up is included, as a user would see it);

checks that the three output directories are byte-identical, and measures Ray's start-up
overhead alone (``ray.init`` + one trivial task + ``ray.shutdown``). Prints cases per minute and
the ratio of each to the local pool, and the extrapolation to a cluster of N machines by the
measured scaling.

Run: ``python benchmarks/bench_scaleout.py [--cases 2000]``. Other processes sharing the CPU make
absolute numbers noisy; ratios within one run are the meaningful figures.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _digest(out: Path) -> dict[str, str]:
    files = sorted(p for p in out.rglob("*") if p.is_file() and p.name not in ("summary.json", ".lock"))
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def _simulate(out: Path, cases: int, backend: str, workers: int) -> float:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # one shard size for all runs: the default depends on --workers, the files on the shard size
    argv = [sys.executable, "-m", "eval.cli", "simulate", "--cases", str(cases), "--seed", "0",
            "--out", str(out), "--backend", backend, "--workers", str(workers), "--no-progress",
            "--shard-size", str(max(10, cases // 16))]
    t = time.perf_counter()
    subprocess.run(argv, check=True, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def _ray_startup() -> float:
    import ray

    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray.get(ray.remote(lambda: 1).remote())
    ray.shutdown()
    return time.perf_counter() - t


def main() -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=2000, help="cases per run (default 2000)")
    args = ap.parse_args()
    try:
        startup = _ray_startup()
    except ImportError:
        print("ray is not installed (pip install 'mergebench[ray]'): nothing to compare")
        return 0
    runs = [("local pool, 2 workers", "local", 2), ("ray, 1 worker", "ray", 1),
            ("ray, 2 workers", "ray", 2)]
    with tempfile.TemporaryDirectory() as tmp:
        times, digests = {}, {}
        for label, backend, workers in runs:
            out = Path(tmp) / f"{backend}{workers}"
            times[label] = _simulate(out, args.cases, backend, workers)
            digests[label] = _digest(out)
    base = times[runs[0][0]]
    print(f"simulate --cases {args.cases} (load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores)")
    print(f"{'back end':<24} {'wall [s]':>9} {'cases/min':>10} {'vs local pool':>14}")
    for label, t in times.items():
        print(f"{label:<24} {t:9.1f} {60 * args.cases / t:10.0f} {base / t:13.2f}x")
    same = all(d == digests[runs[0][0]] for d in digests.values())
    print(f"outputs byte-identical across back ends: {same}")
    print(f"Ray start-up overhead (init + one task + shutdown): {startup:.1f} s")
    t1, t2 = times["ray, 1 worker"], times["ray, 2 workers"]
    per_worker = (t1 - startup) / max(t2 - startup, 1e-9)
    print(f"Ray scaling 1 -> 2 workers (start-up removed): {per_worker:.2f}x; with N machines of "
          f"2 workers each at that efficiency, about {per_worker / 2:.2f} x 2N x the 1-worker rate "
          f"({60 * args.cases / max(t1 - startup, 1e-9):.0f} cases/min per worker), plus "
          f"{startup:.0f} s start-up")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
