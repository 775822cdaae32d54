"""Benchmark: read + extract a 1.2-million-row NGSIM-format file; synthetic generator speed.

Run: ``.venv/bin/python benchmarks/bench_ngsim.py [--rows 1200000] [--gen-cases 2000]``

1. Builds (vectorised, in a temporary directory, not committed) an I-80-like recording in the
   original 18-column whitespace form: main lanes 1-6 and ramp lane 7, vehicles entering at
   staggered times and following a lane's space-time path (stop-and-go waves), ramp vehicles
   changing into lane 6, NGSIM-like position noise. About 1.2 million rows, ~9,000 frames.
2. In a fresh subprocess each (peak RSS = the child's ``VmHWM``, i.e. ``ru_maxrss`` of that
   process image alone):
   * baseline: ``pandas.read_csv(path, sep=r"\\s+", header=None)`` of the same file;
   * ``read_ngsim`` (Savitzky-Golay smoothing) + ``extract_cases``.
   Prints wall time, peak RSS and the ratio to the baseline; targets < 30 s and < 2 GB.
3. The synthetic generator: ``generate_cases`` (in memory, one process) and ``generate``
   (process pool, writes shards), in cases per minute, total and per worker.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PEAK_MB = """
import resource, sys, time, json

def peak_mb():
    # VmHWM: peak RSS of this process image (ru_maxrss can carry the parent's peak over exec)
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
"""

CHILD_BASELINE = PEAK_MB + """
import pandas as pd
t = time.perf_counter()
df = pd.read_csv(sys.argv[1], sep=r"\\s+", header=None)
el = time.perf_counter() - t
print(json.dumps({"s": el, "rows": len(df),
                  "rss_mb": peak_mb()}))
"""

CHILD_READER = PEAK_MB + """
sys.path.insert(0, sys.argv[2])
from merge_env.data.ngsim import read_ngsim
from merge_env.data.extract import extract_cases
t = time.perf_counter()
d = read_ngsim(sys.argv[1])
t1 = time.perf_counter()
cases, summary = extract_cases(d)
el = time.perf_counter() - t
print(json.dumps({"s": el, "read_s": t1 - t, "extract_s": el - (t1 - t), "rows": d.n_rows,
                  "vehicles": d.n_vehicles, "cases": summary["cases"], "hosts": summary["hosts"],
                  "skipped": summary["skipped"], "read_skipped": summary["read_skipped"],
                  "rss_mb": peak_mb()}))
"""


def make_recording(n_rows: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Per-row SI arrays (vid, frame, x, y, v, a, lane, length, width, cls, total)."""
    rng = np.random.default_rng(seed)
    dt, section = 0.1, 505.0
    n_frames = 9000  # 15 min at 10 Hz
    t = np.arange(-2000, n_frames + 2000) * dt
    # one space-time path per lane: mean speed + stop-and-go wave
    lanes = np.arange(1, 8)
    vbar = {k: 6.0 + 0.6 * (6 - min(k, 6)) for k in lanes}
    vbar[7] = 3.5
    paths = {}
    for k in lanes:
        v = np.maximum(vbar[k] + 2.5 * np.sin(2 * np.pi * t / 60.0 + k), 0.3)
        paths[k] = np.cumsum(v) * dt
    rows_per_vehicle = section / 6.5 / dt  # ~780 frames
    n_veh = int(n_rows / rows_per_vehicle * 1.035)
    lane = rng.choice(lanes, n_veh, p=[0.14, 0.14, 0.14, 0.14, 0.14, 0.14, 0.16])
    vid = np.arange(1, n_veh + 1)
    entry = np.sort(rng.uniform(0, n_frames, n_veh)).astype(np.int64)
    pieces: dict[str, list[np.ndarray]] = {k: [] for k in
                                           ("vid", "frame", "x", "y", "v", "a", "lane")}
    length = np.clip(rng.normal(4.6, 0.5, n_veh), 3.5, 12.0)
    width = np.clip(rng.normal(1.9, 0.1, n_veh), 1.5, 2.6)
    out_len, out_wid = [], []
    for k in lanes:
        sel = np.flatnonzero(lane == k)
        path = paths[k]
        x0 = 67.0 if k == 7 else 0.0
        # vehicle i at frame f is at path[f - entry_i + 2000] - path[2000] + x0
        for i in sel:  # per vehicle (not per row): ~1,500 vehicles
            f0 = int(entry[i])
            base = path[f0 + 2000 - 2000 : f0 + 2000 + n_frames]  # from entry
            xi = base - base[0] + x0
            n = int(np.searchsorted(xi, section))
            n = min(n, n_frames - f0)
            if n < 20:
                continue
            xi = xi[:n]
            fi = np.arange(f0, f0 + n)
            li = np.full(n, k)
            yi = np.full(n, (k - 0.5) * 3.66)
            if k == 7:  # ramp vehicle: merge into lane 6 between gore and ramp end
                xm = rng.uniform(120.0, 200.0)
                j = int(np.searchsorted(xi, xm))
                s = 1 / (1 + np.exp(-(np.arange(n) - j) / 8.0))
                yi = yi - 3.66 * s
                li = np.where(yi < 6 * 3.66, 6, 7)
            vi = np.gradient(xi, dt)
            pieces["vid"].append(np.full(n, vid[i]))
            pieces["frame"].append(fi + 1)
            pieces["x"].append(xi)
            pieces["y"].append(yi)
            pieces["v"].append(vi)
            pieces["a"].append(np.gradient(vi, dt))
            pieces["lane"].append(li)
            out_len.append(np.full(n, length[i]))
            out_wid.append(np.full(n, width[i]))
    cols = {k: np.concatenate(v) for k, v in pieces.items()}
    cols["length"] = np.concatenate(out_len)
    cols["width"] = np.concatenate(out_wid)
    cols["cls"] = np.full(cols["vid"].shape[0], 2)
    # group rows by vehicle (vehicles were built lane by lane)
    order = np.lexsort((cols["frame"], cols["vid"]))
    cols = {k: v[order] for k, v in cols.items()}
    _, inv, counts = np.unique(cols["vid"], return_inverse=True, return_counts=True)
    cols["total"] = counts[inv]
    return cols


def run_child(code: str, *args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1_200_000)
    ap.add_argument("--gen-cases", type=int, default=2000)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    if args.rows <= 0:
        print("NGSIM read benchmark skipped (--rows 0)")
    else:
        bench_reader(args.rows)
    return bench_generator(args.gen_cases, args.workers)


def bench_reader(rows: int) -> None:
    """Part 1 and 2: build the file, time the baseline and the reader + extractor."""
    from merge_env.data.ngsim import NgsimNoise, ngsim_columns, write_ngsim_columns

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trajectories-bench.txt"
        t = time.perf_counter()
        cols = make_recording(rows)
        ngs = ngsim_columns(cols, noise=NgsimNoise(sd_x=0.3, sd_y=0.1), rng=1)
        write_ngsim_columns(ngs, path)
        gen_s = time.perf_counter() - t
        size_mb = path.stat().st_size / 2**20
        print(f"file: {len(ngs['Vehicle_ID']):,} rows, {size_mb:.0f} MiB, "
              f"{len(np.unique(ngs['Vehicle_ID'])):,} vehicles, written in {gen_s:.1f} s")
        base = run_child(CHILD_BASELINE, str(path))
        print(f"baseline pandas.read_csv(sep=r'\\s+'): {base['s']:.2f} s, "
              f"peak RSS {base['rss_mb']:.0f} MB")
        ours = run_child(CHILD_READER, str(path), str(ROOT))
        print(f"read_ngsim + extract_cases: {ours['s']:.2f} s (read {ours['read_s']:.2f} s, "
              f"extract {ours['extract_s']:.2f} s), peak RSS {ours['rss_mb']:.0f} MB; "
              f"{ours['vehicles']:,} vehicles, {ours['hosts']} hosts, {ours['cases']} cases, "
              f"skipped {ours['skipped']}, reader skipped {ours['read_skipped']}")
        print(f"ratio to baseline: time x{ours['s'] / base['s']:.2f}, "
              f"memory x{ours['rss_mb'] / base['rss_mb']:.2f}")
        ok = ours["s"] < 30 and ours["rss_mb"] < 2048
        print(f"target < 30 s and < 2 GB: {'met' if ok else 'MISSED'}")


def bench_generator(n: int, workers: int) -> int:
    """Part 3: cases per minute of the synthetic generator."""
    if n <= 0:
        return 0
    try:
        from merge_env.data import synthetic
    except ImportError as exc:  # pragma: no cover
        print(f"generator: not available ({exc})")
        return 0
    t = time.perf_counter()
    cases = synthetic.generate_cases(n, seed=0)
    el = time.perf_counter() - t
    print(f"generate_cases({n}) in memory, 1 process: {len(cases)} cases in {el:.2f} s = "
          f"{len(cases) / el * 60:,.0f} cases/min")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        summ = synthetic.generate(n, 0, Path(tmp) / "w1", workers=1, progress=False)
        el1 = time.perf_counter() - t
        print(f"generate({n}, workers=1) to Parquet shards: {summ['cases']} cases "
              f"in {el1:.2f} s = {summ['cases'] / el1 * 60:,.0f} cases/min")
        t = time.perf_counter()
        summ = synthetic.generate(n, 0, tmp, workers=workers, progress=False)
        el = time.perf_counter() - t
        print(f"generate({n}, workers={workers}) to Parquet shards: {summ['cases']} cases "
              f"in {el:.2f} s = {summ['cases'] / el * 60:,.0f} cases/min "
              f"({summ['cases'] / el * 60 / workers:,.0f} per worker); speed-up over 1 worker "
              f"x{el1 / el:.2f}")
        if os.getloadavg()[0] > os.cpu_count():
            print(f"note: load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
                  "(other processes compete for the CPUs)")
        t = time.perf_counter()
        summ = synthetic.generate(n, 0, Path(tmp) / "ngsim", workers=workers,
                                  ngsim_format=True, progress=False)
        el = time.perf_counter() - t
        print(f"generate({n}, workers={workers}, ngsim_format=True): {summ['cases']} cases "
              f"in {el:.2f} s = {summ['cases'] / el * 60:,.0f} cases/min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
