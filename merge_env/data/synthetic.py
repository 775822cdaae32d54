"""Synthetic interactive merges from the simulator, as case shards or NGSIM-format files.

**Distribution.** Case ``i`` of a run with seed ``S`` is the simulator's scenario with scenario
seed :func:`scenario_seeds` ``(S, i)`` (a 63-bit integer hashed from ``(S, i)`` by
:class:`numpy.random.SeedSequence`, so runs with different seeds never share scenarios). Each
scenario draws its traffic state and drivers from the preset (``merge_env.sim.drivers.PRESETS``;
docs/DESIGN.md section 4a): the main-lane traffic speed and stop-and-go wave, the host on the ramp
shortly upstream of the gore, the target in the merge lane a little behind the host's rear,
its front and further main-lane vehicles at preset gap factors of their IDM equilibrium gaps,
per-driver IDM parameters, the host's log-normal critical gaps and lane-change duration, and
the target's latent courtesy. Every drawn parameter is stored in the case's ``meta``
(``param_*``, with ``seed`` and ``preset``). Scenarios the simulator rejects (``no_merge``,
``collision``, ``ramp_end``) are counted in the summary under ``skipped`` and replaced by the
next attempts, so a run yields exactly ``n_cases`` cases.

**Shards.** Attempts are grouped in shards of ``shard_size`` consecutive attempt indices; shard
``k`` covers attempts ``k*shard_size ... (k+1)*shard_size - 1`` and depends only on ``(seed,
preset, k)``. Shards are generated until ``n_cases`` successes are reached; the last needed
shard is cut to the exact count and later shards are not kept. The output therefore does not
depend on the number of workers or on interruptions.

**Files** in ``out_dir``: ``cases-00000.parquet`` ... (the case format of
:mod:`merge_env.data.cases`), or with ``ngsim_format=True`` ``trajectories-00000.txt`` ... (the
original 18-column NGSIM form, cases laid out one after another, optional NGSIM-like noise
seeded by ``(seed, shard)``); ``manifest.json`` (parameters and finished shards, rewritten
atomically after every shard) and ``summary.json``. Every file is written under a temporary name
and renamed, so an interrupted run leaves only finished shards; running again with the same
parameters continues where it stopped.
"""

from __future__ import annotations

import json
import os
import time as _time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, Outcome, TimeConfig
from merge_env.io import atomic_write_json
from merge_env.tracks import Case

__all__ = [
    "DEFAULT_SHARD_SIZE",
    "MANIFEST",
    "SUMMARY",
    "generate",
    "generate_cases",
    "scenario_seeds",
    "simulate_shard",
]

DEFAULT_SHARD_SIZE = 250
"""Attempts per shard."""
MANIFEST = "manifest.json"
SUMMARY = "summary.json"
_FORMAT = "mergebench-synthetic"
_VERSION = 1


def scenario_seeds(seed: int, start: int, count: int) -> NDArray[np.int64]:
    """Scenario seeds of attempts ``start .. start+count-1`` of a run with ``seed``.

    Returns:
        ``(count,)`` non-negative int64 seeds, each a hash of ``(seed, attempt)``.
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    out = np.empty(count, dtype=np.int64)
    for j in range(count):
        st = np.random.SeedSequence([int(seed), start + j]).generate_state(2, np.uint32)
        out[j] = ((int(st[0]) << 31) | (int(st[1]) >> 1)) & ((1 << 62) - 1)
    return out


def simulate_shard(
    seed: int,
    shard: int,
    shard_size: int,
    preset: str = "i80_congested",
    time: TimeConfig = DEFAULT_TIME,
) -> tuple[list[Case], dict[str, int]]:
    """The cases of shard ``shard`` (attempts ``shard*shard_size ...``) and the simulator's
    counts per reason (``ok``, ``no_merge``, ...)."""
    from merge_env.sim.simulator import simulate_cases

    seeds = scenario_seeds(seed, shard * shard_size, shard_size)
    cases, counts = simulate_cases(seeds, preset=preset, time=time)
    return cases, {k: int(v) for k, v in counts.items() if v}


def _check_args(n_cases: int, seed: int, shard_size: int) -> None:
    if not isinstance(n_cases, (int, np.integer)) or n_cases < 0:
        raise ValueError(f"n_cases: must be a non-negative integer, got {n_cases!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    if not isinstance(shard_size, (int, np.integer)) or shard_size < 1:
        raise ValueError(f"shard_size: must be a positive integer, got {shard_size!r}")


def generate_cases(
    n_cases: int,
    seed: int = 0,
    preset: str = "i80_congested",
    *,
    shard_size: int = DEFAULT_SHARD_SIZE,
    time: TimeConfig = DEFAULT_TIME,
    progress: bool = False,
) -> list[Case]:
    """Exactly ``n_cases`` synthetic cases, in memory, in one process.

    The same ``(n_cases, seed, preset, shard_size)`` always give the same cases, identical to
    what :func:`generate` writes.

    Args:
        n_cases: number of cases (exact). seed: run seed (non-negative). preset: simulator
        preset. shard_size: attempts simulated together. time: time configuration.
        progress: show a tqdm progress bar (cases).

    Raises:
        ValueError: on bad arguments, or if ``20 * shard_size`` attempts in a row give no case.
    """
    _check_args(n_cases, seed, shard_size)
    out: list[Case] = []
    empty = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_cases, unit="case", desc="simulate")
    from merge_env.sim.simulator import simulate_cases

    attempt = 0
    try:
        while len(out) < n_cases:
            # attempts are independent scenarios, so simulating them in blocks of any size gives
            # the same cases; blocks are sized to what is still missing (+15 % for rejections)
            block = int(min(shard_size, np.ceil((n_cases - len(out)) * 1.15) + 2))
            seeds = scenario_seeds(seed, attempt, block)
            cases, _ = simulate_cases(seeds, preset=preset, time=time)
            attempt += block
            out.extend(cases)
            if bar is not None:
                bar.update(min(len(cases), n_cases - bar.n))
            empty = 0 if cases else empty + block
            if empty >= 20 * shard_size:
                raise ValueError(
                    f"preset {preset!r}: the simulator produced no case in {empty} attempts"
                )
    finally:
        if bar is not None:
            bar.close()
    return out[:n_cases]


# ----------------------------------------------------------------------------- files
def _shard_name(k: int, ngsim_format: bool) -> str:
    return f"trajectories-{k:05d}.txt" if ngsim_format else f"cases-{k:05d}.parquet"


def _write_shard(cases: list[Case], path: Path, ngsim_format: bool, noise: dict[str, Any] | None,
                 noise_seed: tuple[int, int]) -> None:
    if ngsim_format:
        from merge_env.data.ngsim import NgsimNoise, write_ngsim

        if not cases:
            return  # nothing to write; the manifest records a shard of 0 cases
        nz = NgsimNoise(**noise) if noise is not None else None
        rng = np.random.default_rng(list(noise_seed))
        write_ngsim(cases, path, noise=nz, rng=rng)
    else:
        from merge_env.data.cases import write_cases

        write_cases(cases, path)


def _shard_record(cases: list[Case], counts: dict[str, int], name: str) -> dict[str, Any]:
    from merge_env.data.extract import count_samples

    by = {o.value: 0 for o in Outcome}
    for c in cases:
        by[c.outcome.value] += 1
    return {
        "file": name,
        "cases": len(cases),
        "by_outcome": by,
        "samples": int(sum(count_samples(c) for c in cases)),
        "sim": counts,
        "case_ids": [c.case_id for c in cases],
    }


def _shard_job(
    out_dir: str, seed: int, shard: int, shard_size: int, preset: str, ngsim_format: bool,
    noise: dict[str, Any] | None, time_cfg: dict[str, float], keep: int | None,
) -> tuple[int, dict[str, Any]]:
    """Worker: simulate shard ``shard``, write it (atomically), return its manifest record."""
    cases, counts = simulate_shard(seed, shard, shard_size, preset, TimeConfig(**time_cfg))
    if keep is not None:
        cases = cases[:keep]
    name = _shard_name(shard, ngsim_format)
    _write_shard(cases, Path(out_dir) / name, ngsim_format, noise, (seed, shard))
    return shard, _shard_record(cases, counts, name)


def _summary(manifest: dict[str, Any], needed: list[int]) -> dict[str, Any]:
    by = {o.value: 0 for o in Outcome}
    skipped: dict[str, int] = {}
    attempts = cases = samples = 0
    for k in needed:
        rec = manifest["shards"][str(k)]
        cases += rec["cases"]
        samples += rec["samples"]
        for o, n in rec["by_outcome"].items():
            by[o] = by.get(o, 0) + n
        for r, n in rec["sim"].items():
            attempts += n
            if r != "ok":
                skipped[r] = skipped.get(r, 0) + n
    p = manifest["params"]
    return {
        "cases": cases,
        "by_outcome": by,
        "samples": samples,
        "skipped": skipped,
        "attempts": attempts,
        "shards": [manifest["shards"][str(k)]["file"] for k in needed],
        "seed": p["seed"],
        "preset": p["preset"],
        "format": "ngsim" if p["ngsim_format"] else "cases",
    }


def generate(
    n_cases: int,
    seed: int,
    out_dir: str | os.PathLike[str],
    *,
    ngsim_format: bool = False,
    noise: Any = None,
    preset: str = "i80_congested",
    workers: int = 2,
    shard_size: int | None = None,
    progress: bool = True,
    time: TimeConfig = DEFAULT_TIME,
) -> dict[str, Any]:
    """Generate ``n_cases`` synthetic merges into ``out_dir`` with a process pool; resumable.

    Args:
        n_cases: number of cases wanted (exact).
        seed: run seed (non-negative); same arguments, same files.
        out_dir: output directory (created). If it holds a manifest of a run with the same
            parameters, finished shards are kept and the run continues; a manifest of other
            parameters is an error.
        ngsim_format: write NGSIM original-format ``.txt`` files instead of Parquet case shards.
        noise: :class:`merge_env.data.ngsim.NgsimNoise` for the NGSIM files (or ``None``).
        preset: simulator preset (``i80_congested``, ``us101_moderate``, ``free_flow``).
        workers: processes (1 = in this process).
        shard_size: attempts per shard; default ``DEFAULT_SHARD_SIZE``, or fewer for small runs
            (about ``n_cases / (4 * workers)``, at least 10, so the pool stays balanced). The cases do not depend on it
            (they are the first ``n_cases`` successes in attempt order), only their split
            into files does.
        progress: show a tqdm progress bar (cases).
        time: time configuration.

    Returns:
        The summary (also written to ``summary.json``): ``cases``, ``by_outcome``, ``samples``,
        ``skipped`` (simulator rejections by reason), ``attempts``, ``shards``, ``seconds``,
        ``cases_per_minute``, ``seed``, ``preset``, ``format``.

    Raises:
        ValueError: on bad arguments or a manifest from different parameters.
    """
    _check_args(n_cases, seed, 1)
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers: must be a positive integer, got {workers!r}")
    if shard_size is None:
        shard_size = int(min(DEFAULT_SHARD_SIZE, max(10, np.ceil(n_cases * 1.1 / (4 * workers)))))
    _check_args(n_cases, seed, shard_size)
    from merge_env.sim.drivers import get_preset

    get_preset(preset)  # validates the name
    t0 = _time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    noise_d = None
    if noise is not None:
        noise_d = asdict(noise) if not isinstance(noise, dict) else dict(noise)
    params = {"n_cases": int(n_cases), "seed": int(seed), "preset": str(preset),
              "ngsim_format": bool(ngsim_format), "noise": noise_d, "shard_size": int(shard_size),
              "time": asdict(time)}
    mpath = out / MANIFEST
    if mpath.exists():
        try:
            manifest = json.loads(mpath.read_text())
            ok = manifest.get("format") == _FORMAT and manifest.get("version") == _VERSION
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"{mpath}: not a mergebench synthetic-run manifest")
        if manifest["params"] != params:
            diff = sorted(k for k in params if manifest["params"].get(k) != params[k])
            raise ValueError(
                f"{out}: holds a run with other parameters ({', '.join(diff)} differ); "
                "use another --out directory"
            )
        # drop records whose file has gone missing
        manifest["shards"] = {
            k: r for k, r in manifest["shards"].items()
            if r["cases"] == 0 or (out / r["file"]).exists()
        }
    else:
        manifest = {"format": _FORMAT, "version": _VERSION, "params": params, "shards": {},
                    "complete": False}
    atomic_write_json(mpath, manifest, indent=1, sort_keys=True)

    def done_plan() -> tuple[list[int], int | None]:
        """Shards needed so far (contiguous from 0) and whether the count is reached."""
        total, needed = 0, []
        k = 0
        while str(k) in manifest["shards"] and total < n_cases:
            needed.append(k)
            total += manifest["shards"][str(k)]["cases"]
            k += 1
        return needed, (k if total >= n_cases else None)

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_cases, unit="case", desc="simulate")

    def progress_total() -> int:
        needed, _ = done_plan()
        return min(n_cases, sum(manifest["shards"][str(k)]["cases"] for k in needed))

    time_cfg = asdict(time)
    job_args = (str(out), int(seed))
    tail = (str(preset), bool(ngsim_format), noise_d, time_cfg)
    pool = ProcessPoolExecutor(max_workers=workers) if workers > 1 and n_cases > 0 else None
    try:
        running: dict[Future[Any], int] = {}
        while True:
            needed, end = done_plan()
            if end is not None or n_cases == 0:
                break
            # expected shards still needed, from the success rate so far
            have = sum(manifest["shards"][str(k)]["cases"] for k in needed)
            att = sum(sum(manifest["shards"][str(k)]["sim"].values()) for k in needed)
            rate = (have / att) if att else 1.0
            missing = max(n_cases - have, 1)
            want = int(np.ceil(missing / max(rate * shard_size, 1e-9)))
            next_k = len(needed)
            todo = [k for k in range(next_k, next_k + max(want, 1))
                    if str(k) not in manifest["shards"] and k not in running.values()]
            if pool is None:
                for k in todo[:1]:
                    kk, rec = _shard_job(*job_args, k, shard_size, *tail, None)
                    manifest["shards"][str(kk)] = rec
                    atomic_write_json(mpath, manifest, indent=1, sort_keys=True)
            else:
                for k in todo[: max(0, 2 * workers - len(running))]:
                    running[pool.submit(_shard_job, *job_args, k, shard_size, *tail, None)] = k
                if running:
                    finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                    for fut in finished:
                        running.pop(fut)
                        kk, rec = fut.result()
                        manifest["shards"][str(kk)] = rec
                        atomic_write_json(mpath, manifest, indent=1, sort_keys=True)
            if bar is not None:
                bar.n = progress_total()
                bar.refresh()
        for fut in running:
            fut.cancel()
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.n = progress_total()
            bar.close()
    needed, _ = done_plan()
    # cut the last needed shard to the exact count; remove shards beyond it
    total = sum(manifest["shards"][str(k)]["cases"] for k in needed)
    if needed and total > n_cases:
        last = needed[-1]
        rec = manifest["shards"][str(last)]
        keep = rec["cases"] - (total - n_cases)
        if ngsim_format:  # the file holds no case structure: simulate the shard again
            _, rec = _shard_job(*job_args, last, shard_size, *tail, keep)
        else:
            from merge_env.data.cases import read_cases

            cut = read_cases(out / rec["file"])[:keep]
            _write_shard(cut, out / rec["file"], False, None, (seed, last))
            rec = _shard_record(cut, rec["sim"], rec["file"])
        manifest["shards"][str(last)] = rec
    for k in [k for k in manifest["shards"] if int(k) not in needed]:
        f = out / manifest["shards"][k]["file"]
        f.unlink(missing_ok=True)
        del manifest["shards"][k]
    manifest["complete"] = True
    atomic_write_json(mpath, manifest, indent=1, sort_keys=True)
    summary = _summary(manifest, needed)
    el = _time.perf_counter() - t0
    summary["seconds"] = round(el, 3)
    summary["cases_per_minute"] = round(summary["cases"] / el * 60.0, 1) if el > 0 else None
    summary["workers"] = int(workers)
    atomic_write_json(out / SUMMARY, summary, indent=1, sort_keys=True)
    return summary

