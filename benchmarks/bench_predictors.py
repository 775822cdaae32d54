"""Predictor benchmark: accuracy table, training time, inference throughput, what-if latency.

Run:  .venv/bin/python benchmarks/bench_predictors.py [--cases-seed 0] [--repeats 5]

Data: the default synthetic data of ``mergebench bench`` (simulated ``i80_congested`` cases,
fixed seed, ~7,800 samples), labelled with :func:`merge_env.prediction.labelling.build_samples` and split
by case exactly as ``mergebench bench`` splits it (~9 % of the samples, whole cases, seed 0). Every predictor is trained on the training split and
scored on the test split; the table prints B, G, C, D, B_c (global normalisation) with the
ratio of B to the ``uniform`` baseline measured in the same run (target: B <= 0.75 * uniform).

Speed (single torch thread, this machine, other jobs may share the cores):
- fit time on the training split (target < 120 s);
- batched inference throughput on the test queries (target >= 5,000 samples/s, MDN >= 2,000);
- what-if latency for K = 5 plans, M = 4 with IRL (target median < 2 ms), split into query
  building (prototypes, criticality) and the predictor, against highway-env's copy-and-roll-out
  answer (deep copy of ``merge-v0`` and a 3 s roll-out per candidate) measured in the same run.
"""

from __future__ import annotations

import argparse
import copy
import time
from typing import Any

import numpy as np
import torch

TARGETS = {"fit_s": 120.0, "throughput": 5000.0, "throughput_mdn": 2000.0, "whatif_ms": 2.0}


def _data(seed: int) -> tuple[Any, Any]:
    from eval.benchmark import BenchConfig, default_cases
    from merge_env.prediction.labelling import build_samples
    from merge_env.road import RoadGeometry
    from merge_env.samples import split_by_case

    cfg = BenchConfig(seed=seed)
    t0 = time.perf_counter()
    cases = default_cases(cfg, progress=False)
    samples = build_samples(cases, RoadGeometry.i80())
    try:  # the same split as `mergebench bench` (a share of samples, by whole cases)
        tr, te = split_by_case(samples.case_id, cfg.test_fraction, cfg.seed, by="samples")
    except TypeError:  # older split_by_case without `by`
        tr, te = split_by_case(samples.case_id, cfg.test_fraction, cfg.seed)
    train, test = samples.subset(tr), samples.subset(te)
    print(
        f"data: {len(cases)} cases -> {len(samples)} samples, {len(train)} train / {len(test)} "
        f"test ({np.unique(test.case_id).size} test cases), {time.perf_counter() - t0:.1f} s"
    )
    print(f"test gt counts {np.bincount(test.gt, minlength=4).tolist()}, "
          f"outcomes yield/pass {np.bincount(test.outcome, minlength=2).tolist()}")
    return train, test


def _throughput(model: Any, queries: Any, repeats: int) -> float:
    from merge_env.samples import QueryBatch

    big = QueryBatch.concat([queries] * max(1, 4000 // max(len(queries), 1)))
    model.predict_proba(big.subset(slice(0, 10)))  # warm up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.predict_proba(big)
        best = min(best, time.perf_counter() - t0)
    return len(big) / best


def _whatif(model: Any, test: Any, n_scenes: int, repeats: int) -> dict[str, float]:
    from merge_env.prediction.host_plans import make_host_plans
    from merge_env.prediction.queries import build_queries
    from merge_env.prediction.whatif import what_if
    from merge_env.road import RoadGeometry

    road = RoadGeometry.i80()
    kinds = ("merge_ahead", "merge_behind", "wait", "abort", "keep")
    idx = np.linspace(0, len(test) - 1, n_scenes).astype(int)
    totals, builds, preds = [], [], []
    for i in idx:
        h, d = test.queries.history[i], test.queries.dims[i]
        plans, names = make_host_plans(h, d, road, kinds)
        what_if(h, d, plans, model, road, plan_names=names)  # warm up
        for _ in range(repeats):
            t0 = time.perf_counter()
            what_if(h, d, plans, model, road, plan_names=names)
            totals.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            q = build_queries(np.repeat(h[None], 5, 0), np.repeat(d[None], 5, 0), plans, road)
            t1 = time.perf_counter()
            model.predict_proba(q)
            t2 = time.perf_counter()
            builds.append(t1 - t0)
            preds.append(t2 - t1)
    return {
        "total_ms": 1e3 * float(np.median(totals)),
        "p90_ms": 1e3 * float(np.percentile(totals, 90)),
        "build_ms": 1e3 * float(np.median(builds)),
        "predict_ms": 1e3 * float(np.median(preds)),
    }


def _highway_env_baseline(k: int = 5, repeats: int = 3) -> float | None:
    """Median ms of highway-env's copy-and-roll-out answer for K candidates (3 s each)."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401

        env = gym.make("merge-v0")
        env.reset(seed=0)
        base = env.unwrapped
        steps = round(3.0 * base.config["policy_frequency"])
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for a in range(k):
                sim = copy.deepcopy(base)
                for _ in range(steps):
                    sim.step(a % sim.action_space.n)
            times.append(time.perf_counter() - t0)
        env.close()
        return 1e3 * float(np.median(times))
    except Exception as exc:  # highway-env missing or its API changed
        print(f"highway-env baseline unavailable: {exc}")
        return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases-seed", type=int, default=0, help="seed of the default data")
    p.add_argument("--repeats", type=int, default=5, help="timing repeats")
    p.add_argument("--scenes", type=int, default=40, help="what-if scenes")
    p.add_argument(
        "--predictors", nargs="+",
        default=["uniform", "cv", "hmm", "mdn", "irl", "irl:demonstration=future"],
    )  # fmt: skip
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    from eval.metrics import brier_decomposition
    from predictors.registry import make

    train, test = _data(args.cases_seed)
    rows: list[dict[str, Any]] = []
    models: dict[str, Any] = {}
    for spec in args.predictors:
        name, _, kw_s = spec.partition(":")
        kw = dict(item.split("=", 1) for item in kw_s.split(",")) if kw_s else {}
        model = make(name, random_state=0, **kw)
        t0 = time.perf_counter()
        model.fit(train)
        fit_s = time.perf_counter() - t0
        probs = model.predict_proba(test.queries)
        s = brier_decomposition(probs, test.gt, test.queries.criticality, normalisation="global")
        thr = _throughput(model, test.queries, args.repeats)
        rows.append({"name": spec, "fit_s": fit_s, "thr": thr, **{k: s[k] for k in ("B", "G", "C", "D", "Bc")}})
        models[spec] = model
        print(f"  {spec}: fit {fit_s:.1f} s, {thr:,.0f} samples/s, B {s['B']:.4f}", flush=True)

    b_uni = next(r["B"] for r in rows if r["name"] == "uniform")
    print(f"\nheld-out test split: N = {len(test)}, normalisation = global; uniform B = {b_uni:.4f}")
    print(f"{'predictor':<26}{'B':>8}{'G':>8}{'C':>8}{'D':>8}{'B_c':>8}{'B/unif':>8}"
          f"{'<=0.75':>8}{'fit s':>8}{'samples/s':>11}")
    for r in rows:
        thr_target = TARGETS["throughput_mdn"] if r["name"].startswith("mdn") else TARGETS["throughput"]
        ok = "yes" if r["B"] <= 0.75 * b_uni else "no"
        flag = "" if r["fit_s"] < TARGETS["fit_s"] and r["thr"] >= thr_target else "  (speed target missed)"
        print(f"{r['name']:<26}{r['B']:8.4f}{r['G']:8.4f}{r['C']:8.4f}{r['D']:8.4f}{r['Bc']:8.4f}"
              f"{r['B'] / b_uni:8.3f}{ok:>8}{r['fit_s']:8.1f}{r['thr']:11,.0f}{flag}")
    print("paper Table I (NGSIM): HMM 0.1403/0.0710/0.0476/0.1365/0.2551, MDN 0.1099/0.0564/"
          "0.0493/0.1303/0.2361, IRL 0.1821/0.1117/0.0178/0.0698/0.2053 (B/G/C/D/B_c)")

    if "irl" in models:
        w = _whatif(models["irl"], test, args.scenes, args.repeats)
        hw = _highway_env_baseline()
        print(f"\nwhat-if, K = 5 plans, M = 4, IRL, {args.scenes} scenes x {args.repeats}: median "
              f"{w['total_ms']:.2f} ms (p90 {w['p90_ms']:.2f}; queries {w['build_ms']:.2f} ms + "
              f"predictor {w['predict_ms']:.2f} ms); target < {TARGETS['whatif_ms']} ms: "
              f"{'met' if w['total_ms'] < TARGETS['whatif_ms'] else 'MISSED'}")
        if hw is not None:
            print(f"highway-env copy-and-roll-out, K = 5, 3 s each: {hw:.1f} ms "
                  f"({hw / 5:.1f} ms per candidate); ratio {hw / w['total_ms']:.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
