"""Check an NGSIM-format round trip of simulated cases: roles and outcomes kept, case by case.

    mergebench simulate --cases 2000 --seed 0 --out PQ               # the truth (Parquet cases)
    mergebench simulate --cases 2000 --seed 0 --ngsim-format --out NG
    mergebench extract NG/trajectories-*.txt --out EX                # (--location us-101 for US-101)
    python tools/check_round_trip.py PQ EX

The same seed gives the same cases in both forms and shard k of PQ is trajectories-0000k of NG.
The NGSIM writer numbers each case's vehicles in role order (host, target, front, others), so
the extracted target is the simulated one when ``target_id - host_id == 1`` (front: 2). Exits 1
if any case differs.
"""

from __future__ import annotations

import sys

import pandas as pd


def main(pq_dir: str, ex_dir: str) -> int:
    a = pd.read_parquet(f"{pq_dir}/cases.parquet")
    b = pd.read_parquet(f"{ex_dir}/cases.parquet")
    a["shard_no"] = a["shard"].str.extract(r"(\d+)")[0].astype(int)
    b["shard_no"] = b["case_id"].str.extract(r"trajectories-(\d+)")[0].astype(int)
    a = a.sort_values("shard_no", kind="stable").reset_index(drop=True)  # case order within a shard
    b = b.sort_values(["shard_no", "host_id"], kind="stable").reset_index(drop=True)
    if len(a) != len(b):
        print(f"{len(a)} simulated cases, {len(b)} extracted")
        return 1
    same = {
        "shard": int((a.shard_no == b.shard_no).sum()),
        "outcome": int((a.outcome == b.outcome).sum()),
        "target": int((b.target_id - b.host_id == 1).sum()),
        "front": int((b.front_id - b.host_id == 2).sum()),
    }
    print(f"{len(a)} cases; equal: " + ", ".join(f"{k} {v}" for k, v in same.items()))
    return 0 if all(v == len(a) for v in same.values()) else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
