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

**Files** in ``out_dir``: a case directory (:mod:`merge_env.data.cases`, documented in
``docs/data-format.md``): ``tracks/cases-00000.parquet`` ... (the shards), ``cases.parquet``
(one row per case, written last) and ``_meta/manifest.json`` (parameters and, per finished
shard, its size, sha256, case ids and counts; rewritten atomically after every shard) plus
``_meta/summary.json`` (the only file with timings). With ``ngsim_format=True`` the shards are
``trajectories-00000.txt`` ... in ``out_dir`` (the original 18-column NGSIM form, cases laid
out one after another, optional NGSIM-like noise seeded by ``(seed, shard)``) beside
``_meta/``. ``out_dir`` may be a URI (``s3://``, ``gs://``, ``file://``, ...): every file
goes through :mod:`merge_env.io` (a temporary name and a rename, or on object stores one
upload under the final name once the file is complete), so an interrupted run leaves only
finished shards on every filesystem; running again with the same parameters verifies them against the
manifest, simulates damaged or missing ones again and continues where it stopped. The same
command gives byte-identical shards, case table and manifest.

**Processes.** Workers are tied to the process that started them (Linux ``PR_SET_PDEATHSIG``
plus a parent-watching thread everywhere), so a ``kill -9`` of the run ends its workers too;
a lock on ``_meta/.lock`` refuses a second run into a directory still being written.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import posixpath
import re
import sys
import time as _time
from collections.abc import Callable
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from merge_env.backends import BackendConfig, check_backend, task_pool
from merge_env.config import DEFAULT_TIME, LIMITS, Outcome, TimeConfig
from merge_env.data.cases import (
    CASE_TABLE,
    META_DIR,
    TRACKS_DIR,
    read_cases,
    write_case_table,
    write_cases,
)
from merge_env.data.extract import count_samples
from merge_env.data.ngsim import NgsimNoise, write_ngsim
from merge_env.io import Location, atomic_write_json, location, make_dir, run_lock
from merge_env.tracks import Case

if TYPE_CHECKING:
    from merge_env.sim.drivers import DriverPreset

__all__ = [
    "DEFAULT_SHARD_SIZE",
    "LOCK",
    "MANIFEST",
    "SUMMARY",
    "generate",
    "generate_cases",
    "no_case_limit",
    "scenario_seeds",
    "simulate_shard",
]

DEFAULT_SHARD_SIZE = 250
"""Attempts per shard."""
MANIFEST = f"{META_DIR}/manifest.json"
"""The run's manifest, relative to the output directory."""
SUMMARY = f"{META_DIR}/summary.json"
"""The run's summary (with timings), relative to the output directory."""
LOCK = f"{META_DIR}/.lock"
"""Lock file held while a run writes into the output directory."""
_FORMAT = "mergebench-synthetic"
_VERSION = 2


def scenario_seeds(seed: int, start: int, count: int) -> NDArray[np.int64]:
    """Scenario seeds of the attempts from ``start`` to ``start + count - 1`` of a run with ``seed``.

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
    preset: str | DriverPreset = "i80_congested",
    time: TimeConfig = DEFAULT_TIME,
) -> tuple[list[Case], dict[str, int]]:
    """The cases of shard ``shard`` (attempts ``shard*shard_size ...``) and the simulator's
    counts per reason (``ok``, ``no_merge``, ...)."""
    # imported here: the simulator (numba kernels) loads only where cases are simulated
    from merge_env.sim.cases import simulate_cases

    seeds = scenario_seeds(seed, shard * shard_size, shard_size)
    cases, counts = simulate_cases(seeds, preset=preset, time=time)
    return cases, {k: int(v) for k, v in counts.items() if v}


def no_case_limit(shard_size: int) -> int:
    """Attempts in a row that may give no case before a run stops (``20 * shard_size``): a
    preset whose scenarios all fail is an error, not an endless (or memory-hungry) run."""
    return 20 * int(shard_size)


def _check_no_case_run(manifest: dict[str, Any], needed: list[int], shard_size: int,
                       preset: Any) -> None:
    """Raise if the shards so far end in :func:`no_case_limit` attempts without a case."""
    empty = 0
    for k in reversed(needed):
        rec = manifest["shards"][str(k)]
        if rec["cases"]:
            break
        empty += sum(rec["sim"].values())
    if empty >= no_case_limit(shard_size):
        name = preset if isinstance(preset, str) else preset.get("name", "?")
        raise ValueError(f"preset {name!r}: the simulator produced no case in {empty} attempts "
                         f"in a row (skipped: {_reasons(manifest, needed)})")


def _reasons(manifest: dict[str, Any], needed: list[int]) -> str:
    counts: dict[str, int] = {}
    for k in needed:
        for r, n in manifest["shards"][str(k)]["sim"].items():
            if r != "ok":
                counts[r] = counts.get(r, 0) + n
    return ", ".join(f"{r} {n}" for r, n in sorted(counts.items())) or "none"


def _check_int(name: str, value: Any, lo: int, hi: int) -> None:
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and lo <= value <= hi
    if not ok:
        shown = "a huge number" if isinstance(value, int) and abs(value) > 10**30 else repr(value)
        raise ValueError(f"{name}: must be an integer in [{lo}, {hi}], got {shown}")


def _check_args(n_cases: int, seed: int, shard_size: int) -> None:
    _check_int("n_cases", n_cases, 0, LIMITS.cases)
    _check_int("seed", seed, 0, LIMITS.seed)
    _check_int("shard_size", shard_size, 1, LIMITS.shard_size)


def generate_cases(
    n_cases: int,
    seed: int = 0,
    preset: str | DriverPreset = "i80_congested",
    *,
    shard_size: int = DEFAULT_SHARD_SIZE,
    time: TimeConfig = DEFAULT_TIME,
    progress: bool = False,
) -> list[Case]:
    """Exactly ``n_cases`` synthetic cases, in memory, in one process.

    The same ``(n_cases, seed, preset, shard_size)`` always give the same cases, identical to
    what :func:`generate` writes.

    Args:
        n_cases: number of cases (exact).
        seed: run seed (non-negative).
        preset: simulator preset (a name or a :class:`merge_env.sim.drivers.DriverPreset`).
        shard_size: attempts simulated together.
        time: time configuration.
        progress: show a tqdm progress bar (cases).

    Raises:
        ValueError: on bad arguments, or if ``20 * shard_size`` attempts in a row give no case.
    """
    _check_args(n_cases, seed, shard_size)
    out: list[Case] = []
    empty = 0
    bar = None
    if progress:
        bar = tqdm(total=n_cases, unit="case", desc="simulate")
    # imported here, as in simulate_shard
    from merge_env.sim.cases import simulate_cases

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
            if empty >= no_case_limit(shard_size):
                raise ValueError(
                    f"preset {preset!r}: the simulator produced no case in {empty} attempts"
                )
    finally:
        if bar is not None:
            bar.close()
    return out[:n_cases]


# ----------------------------------------------------------------------------- files
def _shard_name(k: int, ngsim_format: bool) -> str:
    return f"trajectories-{k:05d}.txt" if ngsim_format else f"{TRACKS_DIR}/cases-{k:05d}.parquet"


_SHARD_FILE = {False: re.compile(r"cases-\d{5,}\.parquet"),
               True: re.compile(r"trajectories-\d{5,}\.txt")}


def _shard_dir(out: Location, ngsim_format: bool) -> Location:
    return out if ngsim_format else out / TRACKS_DIR


def _write_shard(cases: list[Case], path: Location, *, ngsim_format: bool, noise: dict[str, Any] | None,
                 noise_seed: tuple[int, int]) -> None:
    if ngsim_format:
        if not cases:
            path.unlink()
            return  # nothing to write; the manifest records a shard of 0 cases
        nz = NgsimNoise(**noise) if noise is not None else None
        rng = np.random.default_rng(list(noise_seed))
        write_ngsim(cases, path, noise=nz, rng=rng)
    else:
        write_cases(cases, path)


def _digest(path: Location) -> tuple[int, str]:
    """Size [bytes] and sha256 (hex) of ``path``."""
    h = hashlib.sha256()
    size = 0
    with path.open_input() as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            size += len(block)
    return size, h.hexdigest()


def _shard_record(cases: list[Case], counts: dict[str, int], name: str,
                  path: Location) -> dict[str, Any]:
    by = {o.value: 0 for o in Outcome}
    for c in cases:
        by[c.outcome.value] += 1
    size, sha = _digest(path) if path.exists() else (0, None)
    return {
        "file": name,
        "bytes": size,
        "sha256": sha,
        "cases": len(cases),
        "by_outcome": by,
        "samples": int(sum(count_samples(c) for c in cases)),
        "sim": counts,
        "case_ids": [c.case_id for c in cases],
    }


def _shard_job(
    out_dir: str, seed: int, shard: int, shard_size: int, preset: str | DriverPreset,
    ngsim_format: bool, noise: dict[str, Any] | None, time_cfg: dict[str, float], keep: int | None,
) -> tuple[int, dict[str, Any]]:
    """Worker: simulate shard ``shard``, write it (atomically) into ``out_dir`` (a path or URI,
    :attr:`merge_env.io.Location.uri`), return its manifest record."""
    cases, counts = simulate_shard(seed, shard, shard_size, preset, TimeConfig(**time_cfg))
    if keep is not None:
        cases = cases[:keep]
    name = _shard_name(shard, ngsim_format)
    path = location(out_dir) / name
    _write_shard(cases, path, ngsim_format=ngsim_format, noise=noise, noise_seed=(seed, shard))
    return shard, _shard_record(cases, counts, name, path)


def _verify_shard(out: Location, rec: dict[str, Any]) -> str | None:
    """What is wrong with a recorded shard on disk, or ``None`` if it is as recorded."""
    path = out / rec["file"]
    if rec["sha256"] is None:  # an NGSIM shard of 0 cases: no file
        return None if rec["cases"] == 0 and not path.exists() else "unexpected file"
    if not path.is_file():
        return "missing"
    size, sha = _digest(path)
    if size != rec["bytes"]:
        return f"damaged ({size} bytes, the manifest says {rec['bytes']})"
    if sha != rec["sha256"]:
        return "damaged (sha256 differs from the manifest)"
    return None


def _int_map(v: Any) -> bool:
    return isinstance(v, dict) and all(
        isinstance(k, str) and isinstance(n, int) and not isinstance(n, bool) and n >= 0
        for k, n in v.items())


def _count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _record_problem(k: Any, rec: Any, ngsim_format: Any) -> str | None:
    if not isinstance(k, str) or not k.isdigit():
        return f"shard key {k!r} is not a shard number"
    if not isinstance(rec, dict):
        return f"shards[{k!r}] is not an object"
    if rec.get("file") != _shard_name(int(k), bool(ngsim_format)):
        return f"shards[{k!r}].file is {rec.get('file')!r}, expected " \
               f"{_shard_name(int(k), bool(ngsim_format))!r}"
    sha = rec.get("sha256")
    checks = {
        "bytes": _count(rec.get("bytes")),
        "sha256": "sha256" in rec and (
            sha is None or (isinstance(sha, str) and bool(re.fullmatch(r"[0-9a-f]{64}", sha)))),
        "cases": _count(rec.get("cases")),
        "samples": _count(rec.get("samples")),
        "by_outcome": _int_map(rec.get("by_outcome")),
        "sim": _int_map(rec.get("sim")),
        "case_ids": isinstance(rec.get("case_ids"), list)
        and all(isinstance(c, str) for c in rec["case_ids"])
        and len(rec["case_ids"]) == rec.get("cases"),
    }
    bad = [key for key, ok in checks.items() if not ok]
    if bad:
        return f"shards[{k!r}]: missing or ill-typed {', '.join(bad)}"
    return None


def _manifest_problem(m: Any) -> str | None:
    """Why ``m`` is not a well-formed manifest of this version, or ``None``."""
    if not isinstance(m, dict):
        return f"a JSON {type(m).__name__}, not an object"
    if m.get("format") != _FORMAT:
        return f"format is {m.get('format')!r}, expected {_FORMAT!r}"
    if m.get("version") != _VERSION:
        return f"version {m.get('version')!r}, this mergebench writes version {_VERSION}"
    if not isinstance(m.get("params"), dict):
        return "no 'params' object"
    if not isinstance(m.get("shards"), dict):
        return "no 'shards' object"
    if not isinstance(m.get("complete"), bool):
        return "no 'complete' flag"
    for k, rec in m["shards"].items():
        problem = _record_problem(k, rec, m["params"].get("ngsim_format"))
        if problem:
            return problem
    return None


def _load_manifest(out: Location, params: dict[str, Any], log: Callable[[str], None]
                   ) -> dict[str, Any]:
    """The manifest to continue from: a new one, or the verified one on disk."""
    mpath = out / MANIFEST
    fix = f"delete {mpath} to start over, or use another --out directory"
    if not mpath.exists():
        if (out / "manifest.json").exists():
            raise ValueError(f"{out}: holds a run in the version-1 layout (manifest.json beside "
                             "the shards); use another --out directory")
        _check_no_unrecorded_shards(out, params["ngsim_format"])
        return {"format": _FORMAT, "version": _VERSION, "params": params, "shards": {},
                "complete": False}
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        raise ValueError(f"{mpath}: unreadable manifest ({exc}); {fix}") from None
    problem = _manifest_problem(manifest)
    if problem:
        raise ValueError(f"{mpath}: malformed manifest: {problem}; {fix}")
    if manifest["params"] != params:
        diff = sorted(k for k in {*params, *manifest["params"]}
                      if manifest["params"].get(k) != params.get(k))
        raise ValueError(
            f"{out}: holds a run with other parameters ({', '.join(diff)} differ); "
            "use another --out directory"
        )
    kept = {}
    for k in sorted(manifest["shards"], key=int):
        rec = manifest["shards"][k]
        problem = _verify_shard(out, rec)
        if problem is None:
            kept[k] = rec
        else:
            log(f"simulate: shard {k} ({rec['file']}) {problem}; simulating it again")
            (out / rec["file"]).unlink()
    manifest["shards"] = kept
    manifest["complete"] = False
    return manifest


def _check_no_unrecorded_shards(out: Location, ngsim_format: bool) -> None:
    """Refuse a directory that no run ever wrote into (no ``_meta/``: a run makes it before any
    shard, and it stays when only the manifest is deleted to start over) but that holds files
    named as this run's shards: they are the user's, and a run would replace or delete them."""
    if (out / META_DIR).exists():
        return
    d = _shard_dir(out, ngsim_format)
    name_re = _SHARD_FILE[ngsim_format]
    found = sorted(q.name for q in d.iterdir() if name_re.fullmatch(q.name)) if d.is_dir() else []
    if found:
        raise ValueError(
            f"{out}: holds {', '.join(found[:3])}{', ...' if len(found) > 3 else ''} but is no "
            f"simulate run (no {META_DIR}/); those files would be replaced: use an empty or new "
            "--out directory"
        )


_TMP_TAIL = r"\.[a-z0-9_]+\.tmp"
"""How :func:`merge_env.io.atomic_path` ends a temporary name (``.NAME.XXXXXXXX.tmp``: mkstemp's
random letters and digits, or hex digits for a staged upload)."""


def _remove_strays(out: Location, ngsim_format: bool, keep: set[str]) -> None:
    """Remove shard files of this run's kind not in ``keep`` and stale temporary files (only
    names :func:`merge_env.io.atomic_path` makes: a user's ``.NAME.backup`` stays)."""
    d = _shard_dir(out, ngsim_format)
    name_re = _SHARD_FILE[ngsim_format]
    tmp_re = re.compile(rf"\.{name_re.pattern}{_TMP_TAIL}")  # atomic_path's temporary names
    for q in d.iterdir():
        rel = q.name if ngsim_format else f"{TRACKS_DIR}/{q.name}"
        if (name_re.fullmatch(q.name) and rel not in keep) or tmp_re.fullmatch(q.name):
            q.unlink()
    # temporaries of the manifest, summary and case table left by a killed run
    for where, names in ((out / META_DIR, (MANIFEST, SUMMARY)), (out, (CASE_TABLE,))):
        pattern = "|".join(re.escape(posixpath.basename(n)) for n in names)
        for q in where.glob(".*"):
            if re.fullmatch(rf"\.(?:{pattern}){_TMP_TAIL}", q.name):
                q.unlink()


def _check_no_foreign_shards(out: Location) -> None:
    """Refuse a directory holding case shards that this kind of run did not write."""
    top = [q.name for q in out.glob("*.parquet") if q.name[0] not in "._" and q.name != CASE_TABLE]
    tracks = [f"{TRACKS_DIR}/{q.name}" for q in (out / TRACKS_DIR).glob("*.parquet")
              if q.name[0] not in "._" and not _SHARD_FILE[False].fullmatch(q.name)]
    foreign = sorted(top + tracks)
    if foreign:
        raise ValueError(
            f"{out}: holds case shards of another kind of run ({', '.join(foreign[:3])}"
            f"{', ...' if len(foreign) > 3 else ''}); use another --out directory"
        )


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
        "preset": p["preset"] if isinstance(p["preset"], str) else p["preset"]["name"],
        "format": "ngsim" if p["ngsim_format"] else "cases",
    }


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def generate(
    n_cases: int,
    seed: int,
    out_dir: str | os.PathLike[str],
    *,
    ngsim_format: bool = False,
    noise: Any = None,
    preset: str | DriverPreset = "i80_congested",
    workers: int = 2,
    shard_size: int | None = None,
    progress: bool = True,
    time: TimeConfig = DEFAULT_TIME,
    log: Callable[[str], None] = _stderr,
    backend: BackendConfig | None = None,
) -> dict[str, Any]:
    """Generate ``n_cases`` synthetic merges into ``out_dir`` with a process pool; resumable.

    The output is a case directory (:mod:`merge_env.data.cases`: ``tracks/cases-00000.parquet``
    ..., ``cases.parquet``, ``_meta/manifest.json``, ``_meta/summary.json``), or with
    ``ngsim_format`` ``trajectories-00000.txt`` ... plus ``_meta/``. The same arguments give
    byte-identical shards, case table and manifest; timings are only in the summary.

    Args:
        n_cases: number of cases wanted (exact).
        seed: run seed (non-negative); same arguments, same files.
        out_dir: output directory (created), a path or a URI (``file://``, ``s3://``, ``gs://``,
            ...; :mod:`merge_env.io`, whose atomic writes hold on every filesystem). If it holds a manifest of a run with the same
            parameters, the recorded shards are verified (size and sha256), damaged or missing
            ones are simulated again (``log`` says which), and the run continues; a manifest
            of other parameters, a malformed one or a run in the version-1 layout is an
            error. While a run writes into a local ``out_dir`` (lock file ``_meta/.lock``),
            another run there is refused; object stores have no lock (one run per prefix).
        ngsim_format: write NGSIM original-format ``.txt`` files instead of Parquet case shards.
        noise: :class:`merge_env.data.ngsim.NgsimNoise` for the NGSIM files (or ``None``).
        preset: simulator preset (``i80_congested``, ``us101_moderate``, ``free_flow``) or a
            :class:`~merge_env.sim.drivers.DriverPreset` (e.g. a calibrated preset file's); the
            manifest then records all its fields, so a resumed run must use the same values.
        workers: processes (1 = in this process). Workers die with the calling process.
        shard_size: attempts per shard; default ``DEFAULT_SHARD_SIZE``, or fewer for small runs
            (about ``n_cases / (4 * workers)``, at least 10, so the pool stays balanced). The cases do not depend on it
            (they are the first ``n_cases`` successes in attempt order), only their split
            into files does.
        progress: show a tqdm progress bar (cases).
        time: time configuration.
        log: receives one line per shard found damaged on resume (default: stderr).
        backend: where shards are simulated (:mod:`merge_env.backends`); default the local
            pool of ``workers`` processes. On Ray each shard is a task that writes its file
            atomically into ``out_dir`` (on a cluster: storage every node reaches); the files
            are the same on every back end. Give a URI or shared mount every node reaches.

    Returns:
        The summary (also written to ``_meta/summary.json``): ``cases``, ``by_outcome``,
        ``samples``, ``skipped`` (simulator rejections by reason), ``attempts``, ``shards``,
        ``seconds``, ``cases_simulated`` (by this run: a resumed run counts only the shards
        it simulated), ``cases_per_minute`` (of those; None when it simulated none), ``seed``,
        ``preset``, ``format``, ``workers``.

    Raises:
        ValueError: on bad arguments, a manifest that is malformed or from different
            parameters, or a directory another run is writing into.
    """
    _check_args(n_cases, seed, 1)
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers: must be a positive integer, got {workers!r}")
    if shard_size is None:
        shard_size = int(min(DEFAULT_SHARD_SIZE, max(10, np.ceil(n_cases * 1.1 / (4 * workers)))))
    _check_args(n_cases, seed, shard_size)
    # the simulator is imported when needed, as everywhere in this module (light import)
    from merge_env.sim.drivers import get_preset
    from merge_env.sim.preset_files import preset_to_dict

    get_preset(preset)  # validates the name
    preset_key: Any = preset if isinstance(preset, str) else preset_to_dict(preset)
    if backend is not None:
        check_backend(backend)  # an unreachable cluster fails before _meta/ is made
    t0 = _time.perf_counter()
    out = make_dir(out_dir)
    noise_d = None
    if noise is not None:
        noise_d = asdict(noise) if not isinstance(noise, dict) else dict(noise)
    params = {"n_cases": int(n_cases), "seed": int(seed), "preset": preset_key,
              "ngsim_format": bool(ngsim_format), "noise": noise_d, "shard_size": int(shard_size),
              "time": asdict(time)}
    if not (out / MANIFEST).exists():  # before the lock makes _meta/ there
        _check_no_unrecorded_shards(out, bool(ngsim_format))
    with run_lock(out, LOCK, "simulate"):
        manifest = _load_manifest(out, params, log)
        _check_no_foreign_shards(out)
        return _run(manifest, out, params, preset, workers, progress, t0, backend)


def _run(manifest: dict[str, Any], out: Location, params: dict[str, Any],
         preset: str | DriverPreset, workers: int, progress: bool, t0: float,
         backend: BackendConfig | None = None) -> dict[str, Any]:
    """The body of :func:`generate`, under the run lock (``params["preset"]`` is the preset's
    manifest form; ``preset`` what the workers simulate)."""
    n_cases, seed, shard_size = params["n_cases"], params["seed"], params["shard_size"]
    ngsim_format = params["ngsim_format"]
    mpath = out / MANIFEST
    (out / CASE_TABLE).unlink()  # unfinished until written again at the end
    (out / SUMMARY).unlink()
    _remove_strays(out, ngsim_format, {r["file"] for r in manifest["shards"].values()})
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
        bar = tqdm(total=n_cases, unit="case", desc="simulate")

    def progress_total() -> int:
        needed, _ = done_plan()
        return min(n_cases, sum(manifest["shards"][str(k)]["cases"] for k in needed))

    job_args = (out.uri, int(seed))
    tail = (preset, bool(ngsim_format), params["noise"], params["time"])
    # a worker per shard at most: the run needs at least ceil(n_cases / shard_size) shards
    be = (backend or BackendConfig(workers=int(workers))).for_units(-(-n_cases // shard_size))
    if n_cases == 0:
        be = BackendConfig()
    # on success the pool waits for started shards (no file may land after the clean-up below);
    # on an error or Ctrl-C it returns at once: local workers end with this process
    simulated_now: set[int] = set()  # shards this run simulated (throughput counts only these)
    with task_pool(be, wait_on_exit=True) as pool:
        running: dict[Any, int] = {}
        try:
            while True:
                needed, end = done_plan()
                if end is not None or n_cases == 0:
                    break
                # expected shards still needed, from the success rate so far
                have = sum(manifest["shards"][str(k)]["cases"] for k in needed)
                att = sum(sum(manifest["shards"][str(k)]["sim"].values()) for k in needed)
                rate = (have / att) if att else 1.0
                _check_no_case_run(manifest, needed, shard_size, params["preset"])
                missing = max(n_cases - have, 1)
                # at most the pool's free slots are submitted, so only those are listed (a rate
                # of 0 would otherwise ask for ~1e9 shards)
                want = max(1, int(min(np.ceil(missing / max(rate * shard_size, 1e-9)), 1e9)))
                next_k = len(needed)
                free = max(0, be.in_flight - len(running))
                todo = list(itertools.islice(
                    (k for k in range(next_k, next_k + want)
                     if str(k) not in manifest["shards"] and k not in running.values()), free))
                for k in todo:
                    running[pool.submit(_shard_job, *job_args, k, shard_size, *tail, None)] = k
                if running:
                    for handle in pool.wait(list(running)):
                        running.pop(handle)
                        kk, rec = pool.result(handle)
                        manifest["shards"][str(kk)] = rec
                        simulated_now.add(int(kk))
                        atomic_write_json(mpath, manifest, indent=1, sort_keys=True)
                if bar is not None:
                    bar.n = progress_total()
                    bar.refresh()
        finally:
            pool.cancel(list(running))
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
            simulated_now.add(last)
        else:
            path = out / rec["file"]
            cut = read_cases(path)[:keep]
            _write_shard(cut, path, ngsim_format=False, noise=None, noise_seed=(seed, last))
            rec = _shard_record(cut, rec["sim"], rec["file"], path)
        manifest["shards"][str(last)] = rec
    manifest["shards"] = {str(k): manifest["shards"][str(k)] for k in needed}
    _remove_strays(out, ngsim_format, {r["file"] for r in manifest["shards"].values()})
    manifest["complete"] = True
    atomic_write_json(mpath, manifest, indent=1, sort_keys=True)
    if not ngsim_format:
        write_case_table(out)
    summary = _summary(manifest, needed)
    el = _time.perf_counter() - t0
    summary["seconds"] = round(el, 3)
    # a resumed run reports the rate of what it simulated itself (None: it simulated nothing)
    fresh = sum(manifest["shards"][str(k)]["cases"] for k in needed if k in simulated_now)
    summary["cases_simulated"] = int(fresh)
    summary["cases_per_minute"] = round(fresh / el * 60.0, 1) if el > 0 and fresh else None
    summary["workers"] = int(workers)
    atomic_write_json(out / SUMMARY, summary, indent=1, sort_keys=True)
    return summary
