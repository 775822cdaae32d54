"""The paper's mini benchmark end to end: data -> samples -> train -> evaluate -> report.

:func:`run_benchmark` is what ``mergebench bench`` runs. With no data directory it makes the
embedded default data set: synthetic I-80-like interactive merges from the simulator (the
``i80_congested`` preset, fitted to NGSIM I-80 merge statistics) with a fixed seed, as many
cases as it takes to reach about 7,800 prediction samples (the paper's count), with prediction
instants spaced ``sample_stride`` frames apart so that the samples come from many cases (about
560 instead of about 60 with every frame), split by case into 80 % training and 20 % test
samples. Every predictor is trained on the training split and scored on the test split
with the Brier score and the fatality-aware decomposition (G, C, D, B_c), with bootstrap
confidence intervals over cases, and every pair of predictors is compared with a paired
bootstrap by case (:func:`eval.bootstrap.paired_differences`).

Outputs in ``out_dir``: ``results.json`` (scores, paired differences, data summary, config,
versions; no wall times, so two runs with one seed give identical files), ``timings.json`` (wall
times), ``table.md`` (the paper's Table I layout and the paired differences), ``stats.json`` (the
data set's merge statistics against its NGSIM reference, :mod:`merge_env.data.stats`), PNG plots
and ``report.html`` (all of it in one self-contained page).
"""

from __future__ import annotations

import functools
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eval import scoring
from eval.bootstrap import paired_differences
from eval.plots import (
    plot_merge_stats,
    plot_probability_vs_criticality,
    plot_reliability,
    plot_xt_sample,
)
from eval.report import format_paired_table, format_table, summary_lines, write_html_report
from merge_env.backends import BackendConfig, map_tasks
from merge_env.data import stats as st
from merge_env.data.cases import read_cases
from merge_env.data.stats import STAT_KEYS
from merge_env.data.synthetic import generate_cases
from merge_env.io import Location, atomic_path, atomic_write_text, make_dir
from merge_env.prediction.labelling import build_samples, sample_frames
from merge_env.samples import split_by_case
from merge_env.sim.drivers import get_preset, preset_from_file
from merge_env.tracks import roads_of_cases
from predictors.registry import make_seeded

__all__ = ["DEFAULT_PREDICTORS", "BenchConfig", "run_benchmark"]

DEFAULT_PREDICTORS: tuple[str, ...] = ("uniform", "cv", "hmm", "mdn", "irl")
"""Predictors the benchmark trains and scores by default: two baselines and the paper's three."""


@dataclass(frozen=True)
class BenchConfig:
    """Configuration of a benchmark run.

    Attributes:
        seed: seed of data generation, the split, every predictor and the bootstrap.
        preset: simulator preset of the default synthetic data (``i80_congested``: the preset
            fitted to NGSIM I-80 merge statistics, docs/calibration.md).
        preset_file: a calibrated preset (``mergebench calibrate --out``) used instead of
            ``preset`` for the default data.
        target_samples: total number of prediction samples the default data aims at.
        sample_stride: frames between two prediction instants of a case (10 = 1 s).
        test_fraction: share of *samples* held out for testing, by whole cases (the paper held
            out 708 / 7,810; 0.2 here so that the intervals separate the predictors).
        predictors: registered predictor names to train and score.
        normalisation: ``"global"`` (the paper's S over the whole test set) or ``"per_sample"``.
        n_bootstrap: bootstrap resamples (over cases) for confidence intervals.
        ci_level: confidence level of the intervals.
        max_cases: upper bound on simulated cases, whatever the sample count.
    """

    seed: int = 0
    preset: str = "i80_congested"
    preset_file: str | None = None
    target_samples: int = 7810
    sample_stride: int = 10
    test_fraction: float = 0.2
    predictors: tuple[str, ...] = DEFAULT_PREDICTORS
    normalisation: str = "global"
    n_bootstrap: int = 1000
    ci_level: float = 0.95
    max_cases: int = 5000
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0 < self.test_fraction < 1:
            raise ValueError(f"BenchConfig.test_fraction: must lie in (0, 1), got {self.test_fraction}")
        if self.target_samples < 10:
            raise ValueError(f"BenchConfig.target_samples: too few ({self.target_samples})")
        if self.normalisation not in ("global", "per_sample"):
            raise ValueError(
                f"BenchConfig.normalisation: 'global' or 'per_sample', got {self.normalisation!r}"
            )
        if not self.predictors:
            raise ValueError("BenchConfig.predictors: needs at least one predictor")
        if self.sample_stride < 1:
            raise ValueError(f"BenchConfig.sample_stride: must be >= 1 frame, got {self.sample_stride}")


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("mergebench", "numpy", "scipy", "torch", "hmmlearn", "osqp", "gymnasium", "pettingzoo"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def bench_preset(cfg: BenchConfig) -> Any:
    """The :class:`merge_env.sim.drivers.DriverPreset` of the default data."""

    return preset_from_file(cfg.preset_file) if cfg.preset_file else get_preset(cfg.preset)


def default_cases(cfg: BenchConfig, progress: bool) -> list[Any]:
    """Simulate cases in blocks until the sample target is reached (deterministic in the seed)."""

    preset = bench_preset(cfg)
    cases: list[Any] = []
    n_samples = 0
    block = 0
    while n_samples < cfg.target_samples and len(cases) < cfg.max_cases:
        # each block has its own derived seed, so the data set only grows by appending
        new = generate_cases(256, seed=cfg.seed * 100_003 + block, preset=preset, progress=progress)
        for c in new:
            if n_samples >= cfg.target_samples:
                break
            cases.append(c)
            n_samples += len(sample_frames(c, stride=cfg.sample_stride))
        block += 1
    return cases


def run_benchmark(
    out_dir: str | os.PathLike[str],
    *,
    data: str | os.PathLike[str] | None = None,
    config: BenchConfig | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    road: str | None = None,
    backend: BackendConfig | None = None,
) -> dict[str, Any]:
    """Run the benchmark and write its outputs.

    Args:
        out_dir: output directory (created if missing), a path or a URI (``file://``,
            ``s3://``, ``gs://``, ...); every file is written atomically (:mod:`merge_env.io`).
        data: a directory (or file) of Parquet cases; ``None`` makes the default synthetic set.
        config: benchmark configuration; defaults to :class:`BenchConfig()`.
        progress: show progress bars.
        log: where stage messages go.
        road: road preset of the cases, only for cases whose metadata names no preset road
            (default: the road in the cases' metadata, :func:`merge_env.tracks.roads_of_cases`,
            each case its own; a different one is an error).
        backend: where the predictors train (:mod:`merge_env.backends`; one unit per
            predictor; default in this process). The results do not depend on it.

    Returns:
        The results mapping written to ``results.json``.
    """

    cfg = config or BenchConfig()
    out = make_dir(out_dir)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    # ---------------------------------------------------------------- data
    if data is None:
        name = cfg.preset_file or cfg.preset
        log(f"[1/4] simulating the default data set ({name}, seed {cfg.seed})")
        cases = default_cases(cfg, progress)
        source = f"synthetic:{name}:seed={cfg.seed}"
    else:
        log(f"[1/4] reading cases from {data}")
        cases = read_cases(data)
        source = str(data)
    if len(cases) < 2:
        raise ValueError(f"the benchmark needs at least 2 cases, got {len(cases)} from {source}")
    timings["data_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    roads = roads_of_cases(cases, road, source=source)  # CommonRoad scenes keep their own
    samples = build_samples(cases, roads, progress=progress, stride=cfg.sample_stride)
    train_idx, test_idx = split_by_case(samples.case_id, cfg.test_fraction, cfg.seed, by="samples")
    train, test = samples.subset(train_idx), samples.subset(test_idx)
    timings["samples_s"] = time.perf_counter() - t1
    m = samples.queries.n_patterns
    log(
        f"      {len(cases)} cases -> {len(samples)} samples: {len(train)} train / {len(test)} test "
        f"(split by case)"
    )

    # ------------------------------------------------------- train and score
    log(f"[2/4] training and scoring {len(cfg.predictors)} predictors")
    per_pred: dict[str, Any] = {}
    probs_by_pred: dict[str, np.ndarray] = {}
    unit = functools.partial(fit_and_score, cfg=cfg, train=train, test=test)
    scored = map_tasks(unit, cfg.predictors, backend, desc="predictors", progress=progress,
                       unit="predictor")
    for name, (scores, probs, times) in zip(cfg.predictors, scored):
        per_pred[name], probs_by_pred[name] = scores, probs
        timings.update(times)

    paired = {}
    if len(probs_by_pred) >= 2:
        paired = paired_differences(
            probs_by_pred, test.gt, test.queries.criticality, test.case_id, n_boot=cfg.n_bootstrap,
            level=cfg.ci_level, seed=cfg.seed, normalisation=cfg.normalisation,
        )
    gt_counts = np.bincount(test.gt, minlength=m)
    results: dict[str, Any] = {
        "benchmark": "mergebench mini benchmark (Zhan et al., ITSC 2018, Table I layout)",
        "seed": cfg.seed,
        "config": {k: v for k, v in asdict(cfg).items() if k != "extra"} | cfg.extra,
        "versions": _versions(),
        "data": {
            "source": source,
            "n_cases": len(cases),
            "n_samples": len(samples),
            "n_train": len(train),
            "n_test": len(test),
            "n_test_cases": int(np.unique(test.case_id).size),
            "patterns": list(samples.pattern_names),
            "test_gt_counts": {p: int(c) for p, c in zip(samples.pattern_names, gt_counts)},
            "test_outcomes": {
                "yield": int(np.sum(test.outcome == 0)),
                "pass": int(np.sum(test.outcome == 1)),
            },
        },
        "n_bootstrap": cfg.n_bootstrap,
        "ci_level": cfg.ci_level,
        "predictors": per_pred,
        "paired": {
            pair: {k: {"diff": v["diff"], "ci": list(v["ci"]), "p_a_better": v["p_a_better"]}
                   for k, v in row.items()}
            for pair, row in paired.items()
        },
    }

    # ------------------------------------------------------------- reports
    log("[3/4] writing results.json, table.md, stats.json, plots and report.html")
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, sort_keys=False) + "\n")
    table = format_table(results)
    paired_md = format_paired_table(results)
    atomic_write_text(out / "table.md", "# mergebench benchmark\n\n" + table + "\n" + paired_md)
    t2 = time.perf_counter()
    ref_name = st.reference_for(roads[0].name)
    ref = st.load_reference(ref_name) if ref_name else None
    doc = st.stats_document(cases, source, ref, None if len(set(roads)) > 1 else roads[0])
    atomic_write_text(out / "stats.json", json.dumps(doc, indent=1, allow_nan=False) + "\n")
    stats_md = st.comparison_table(doc["quantities"], doc.get("comparison"), ref)
    figures = _write_plots(out, test, probs_by_pred, doc, ref)
    write_html_report(out / "report.html", results, table, paired_md, stats_md, figures)
    timings["plots_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    atomic_write_text(out / "timings.json", json.dumps(timings, indent=2) + "\n")

    log("[4/4] done\n")
    log(table)
    for line in summary_lines(results):
        log(line)
    log(f"\noutputs in {out}/ ({timings['total_s']:.0f} s)")
    return results


def fit_and_score(
    name: str, *, cfg: BenchConfig, train: Any, test: Any
) -> tuple[dict[str, Any], NDArray[np.float64], dict[str, float]]:
    """One unit of the benchmark: train predictor ``name`` (seeded with ``cfg.seed``), score it on
    ``test`` (:func:`eval.scoring.fit_and_score`).

    Returns:
        ``(scores, probs (N, M), timings)``: the metrics with their intervals by case, the
        predicted probabilities and the fit / predict seconds.
    """
    scores, probs, times = scoring.fit_and_score(
        make_seeded(name, cfg.seed), train=train, test=test, normalisation=cfg.normalisation,
        n_boot=cfg.n_bootstrap, level=cfg.ci_level, seed=cfg.seed,
    )  # fmt: skip
    del scores["ci_level"]  # results.json states the level once, in its config
    return scores, probs, {f"fit_{name}_s": times["fit_s"], f"predict_{name}_s": times["predict_s"]}


def _write_plots(
    out: Location, test: Any, probs_by_pred: dict[str, np.ndarray], stats_doc: dict[str, Any],
    reference: dict[str, Any] | None,
) -> list[Location]:
    """Per-predictor probability-vs-criticality and reliability plots, an example x-t diagram and
    the ECDFs of the data set's merge statistics against its reference."""
    # imported here: matplotlib loads only when something is plotted
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    paths: list[Location] = []

    def save(fig: Any, p: Location) -> None:
        with atomic_path(p, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)

    for name, probs in probs_by_pred.items():
        for kind, fn in (("criticality", plot_probability_vs_criticality), ("reliability", plot_reliability)):
            p = out / f"{kind}_{name}.png"
            fig = fn(probs, test.gt, test.queries.criticality, title=name) if kind == "criticality" else fn(
                probs, test.gt, title=name
            )
            save(fig, p)
            paths.append(p)
    # the example: the test sample whose ground truth is least ambiguous among the most
    # interactive (a yield pattern, since those show the gap opening)
    idx = _example_index(test)
    p = out / "xt_example.png"
    fig = plot_xt_sample(test, idx, probs={k: v[idx] for k, v in probs_by_pred.items()})
    save(fig, p)
    paths.append(p)

    p = out / "stats.png"
    samples = {k: np.asarray(v) for k, v in stats_doc["samples"].items()}
    with atomic_path(p, suffix=".png") as tmp:
        plot_merge_stats(samples, STAT_KEYS, reference=reference,
                         label=f"{stats_doc['n_cases']} cases", path=tmp)
    paths.append(p)
    return paths


def _example_index(test: Any) -> int:
    rmse = np.take_along_axis(test.proto_rmse, test.gt[:, None], axis=1)[:, 0]
    order = np.argsort(rmse, kind="stable")
    for i in order:
        if test.gt[i] in (0, 1):
            return int(i)
    return int(order[0])


