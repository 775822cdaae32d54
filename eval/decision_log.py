"""Closed-loop decision logs: labels, the JSON Lines writer and reader, Parquet copies, summaries.

A closed-loop run (:mod:`eval.closed_loop`) writes one JSON object per line to
``decisions.jsonl``, each with a ``"record"`` key:

* ``"run"`` (first line): the run's configuration (planner, predictor, mode, seed, ...);
* ``"decision"``: one planner decision, written as soon as it is complete (its horizon has
  passed, or its episode ended), see :data:`DECISION_FIELDS`;
* ``"episode"``: one episode's outcome (merge success, time to merge, collision, ...).

Every line is flushed when written and the file is ``fsync``'d every ``fsync_every`` lines and
on close, so a run that is killed keeps every completed decision; :func:`read_log` tolerates a
truncated last line (the one being written when the process died). At the end of a run the
decisions and episodes are copied to Parquet (written to a temporary name, then renamed) and
:func:`summarise` gives the rates per planner x predictor.

Decision labels (:class:`DecisionLabel`), following the seed paper's definitions of
conservatism and non-defensiveness, applied to decisions instead of predictions: re-deciding
with the reactions each candidate plan really met (``truth_choice``), the planner's decision was

* **conservative** when it chose a *less* progressive plan than it would have with the truth
  (it over-estimated the threat),
* **non-defensive** when it chose a *more* progressive plan (it under-estimated a real threat),
* **consistent** otherwise; **unknown** when the truth for every plan is not available (replay
  mode: only the executed plan's outcome is known, ``truth_source = "executed_only"``).

Per-decision C and D (:func:`per_sample_cd`) are the fatality-aware decomposition of the
prediction the planner acted on (the executed plan's row), with the realised pattern as ground
truth and the **per-sample** normalisation ``S_k = sum_{j != g} |Cr_j - Cr_g|`` (0 when
``S_k = 0``).
"""

from __future__ import annotations

import enum
import hashlib
import json
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.io import Location, atomic_path, location

__all__ = [
    "DECISION_FIELDS",
    "LOG_DIGEST",
    "DecisionLabel",
    "DecisionLogWriter",
    "LogContents",
    "TruthSource",
    "discard_unstarted_log",
    "format_summary",
    "label_decision",
    "per_sample_cd",
    "read_log",
    "resume_log",
    "summarise",
    "write_parquet",
]


class DecisionLabel(str, enum.Enum):
    """How a decision compares with the decision the truth would have given."""

    CONSISTENT = "consistent"
    CONSERVATIVE = "conservative"
    NON_DEFENSIVE = "non_defensive"
    UNKNOWN = "unknown"


class TruthSource(str, enum.Enum):
    """Where a decision's truth comes from."""

    BRANCH = "branch"
    """Simulate mode: the simulator was branched for every candidate plan."""
    EXECUTED_ONLY = "executed_only"
    """Replay mode: only the executed plan's outcome is known."""


DECISION_FIELDS: tuple[str, ...] = (
    "record", "planner", "predictor", "mode", "episode", "episode_seed", "decision", "step",
    "time", "state", "plan_names", "pattern_names", "probs", "criticality",
    "expected_criticality", "front_clearance", "target_clearance", "traffic_clearance", "ramp_margin",
    "chosen", "chosen_name", "reason", "truth_source", "branch_pattern",
    "branch_collision", "branch_min_ttc", "truth_choice", "truth_choice_name", "label",
    "realised_pattern", "realised_complete", "C", "D", "min_ttc", "collision",
)  # fmt: skip
"""Keys of a ``"decision"`` record. Units: ``time`` [s], ``criticality`` and
``expected_criticality`` [1/s], ``front_clearance`` (per plan, kinematic, ``null`` = never in
the merge lane) [m], ``target_clearance`` (``K x M``: host-target bumper gap along each plan and
prototype while the host is in the merge lane, ``null`` = never in it) [m],
``traffic_clearance`` (per plan: the same to the other merge-lane vehicles at constant speed)
[m], ``ramp_margin`` (per plan, :func:`eval.planners.ramp_margin`) [m], ``min_ttc`` and
``branch_min_ttc`` [s] (``null`` = no closing
conflict, infinite TTC). ``probs``/``criticality`` are ``K x M`` nested lists, plans least to
most progressive; ``branch_*`` are ``K`` lists (``null`` in replay mode). ``reason`` is the
planner's reason for its choice (:class:`eval.planners.Decision`), ``null`` when it gives none."""


def label_decision(chosen: int, truth_choice: int | None) -> DecisionLabel:
    """Label a decision by comparing plan indices (plans ordered least to most progressive).

    Args:
        chosen: index of the executed plan.
        truth_choice: index the planner picks with the true reactions, or ``None`` if unknown.
    """
    if truth_choice is None:
        return DecisionLabel.UNKNOWN
    if int(chosen) < int(truth_choice):
        return DecisionLabel.CONSERVATIVE
    if int(chosen) > int(truth_choice):
        return DecisionLabel.NON_DEFENSIVE
    return DecisionLabel.CONSISTENT


def per_sample_cd(
    probs: ArrayLike, gt: ArrayLike, criticality: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Conservatism C and non-defensiveness D of each sample, per-sample normalisation.

    ``C_k = sum_{j: Cr_j > Cr_g} (Cr_j - Cr_g) / S_k * P_j^2``,
    ``D_k = sum_{j: Cr_j < Cr_g} (Cr_g - Cr_j) / S_k * P_j^2``,
    ``S_k = sum_{j != g} |Cr_j - Cr_g|`` (C = D = 0 where ``S_k = 0``).

    Args:
        probs: ``(N, M)`` predicted probabilities.
        gt: ``(N,)`` ground-truth pattern index.
        criticality: ``(N, M)`` Cr [1/s].

    Returns:
        ``(C (N,), D (N,))``.
    """
    p = np.asarray(probs, dtype=np.float64)
    c = np.asarray(criticality, dtype=np.float64)
    g = np.asarray(gt, dtype=np.int64)
    if p.ndim != 2 or c.shape != p.shape or g.shape != p.shape[:1]:
        raise ValueError(
            f"per_sample_cd: need probs (N, M), gt (N,), criticality (N, M); got {p.shape}, "
            f"{g.shape}, {c.shape}"
        )
    if g.size and (g.min() < 0 or g.max() >= p.shape[1]):
        raise ValueError(f"per_sample_cd: gt must lie in 0..{p.shape[1] - 1}")
    cg = np.take_along_axis(c, g[:, None], axis=1)
    diff = c - cg
    s = np.abs(diff).sum(axis=1)
    w = np.divide(diff, s[:, None], out=np.zeros_like(diff), where=s[:, None] > 0)
    p2 = p * p
    cons = np.where(diff > 0, w * p2, 0.0).sum(axis=1)
    nondef = np.where(diff < 0, -w * p2, 0.0).sum(axis=1)
    return cons, nondef


# ----------------------------------------------------------------------------- writing
def _clean(obj: Any) -> Any:
    """JSON-able copy: numpy scalars/arrays to Python, non-finite floats to ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


LOG_DIGEST = "log_sha256"
"""Key of the digest each ``"episode"`` record carries: the SHA-256 (hex) of the log's bytes
before the record's line followed by the record itself as written without this key. A changed
byte anywhere up to and including an episode record no longer matches its digest
(:func:`resume_log` checks them); it detects edits and pasted records, it is no signature."""


def _record_line(rec: Mapping[str, Any]) -> str:
    """One record as its log line (without the newline)."""
    return json.dumps(rec, separators=(",", ":"), allow_nan=False)


def _episode_digest(before: Any, rec: Mapping[str, Any]) -> str:
    """:data:`LOG_DIGEST` of ``rec`` given ``before``, a :mod:`hashlib` SHA-256 of the log so far."""
    h = before.copy()
    h.update(_record_line({k: v for k, v in rec.items() if k != LOG_DIGEST}).encode("utf-8"))
    return h.hexdigest()


class DecisionLogWriter:
    """Append-only JSON Lines log, flushed every line and ``fsync``'d every ``fsync_every``.

    Each ``"episode"`` record gets its :data:`LOG_DIGEST` (over the file's bytes so far, read
    once when an existing file is opened).

    Args:
        path: the ``.jsonl`` file (its directory is created); an existing file is appended to.
        fsync_every: lines between ``os.fsync`` calls (>= 1).

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str], fsync_every: int = 20) -> None:
        if not isinstance(fsync_every, int) or fsync_every < 1:
            raise ValueError(f"DecisionLogWriter.fsync_every: must be an int >= 1, got {fsync_every!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fsync_every = fsync_every
        self._digest = hashlib.sha256(self.path.read_bytes() if self.path.exists() else b"")
        self._fh: IO[str] | None = open(self.path, "a", encoding="utf-8")
        self._since_sync = 0
        self.n_written = 0

    def write(self, record: Mapping[str, Any]) -> None:
        """Write one record (a mapping with a ``"record"`` key) as one line, then flush."""
        if self._fh is None:
            raise ValueError(f"DecisionLogWriter: {self.path} is closed")
        if "record" not in record:
            raise ValueError("DecisionLogWriter.write: a record needs a 'record' key")
        rec = _clean(record)
        if rec["record"] == "episode":
            rec[LOG_DIGEST] = _episode_digest(self._digest, rec)
        line = _record_line(rec) + "\n"
        self._fh.write(line)
        self._fh.flush()
        self._digest.update(line.encode("utf-8"))
        self.n_written += 1
        self._since_sync += 1
        if self._since_sync >= self.fsync_every:
            self.sync()

    def sync(self) -> None:
        """``fsync`` the file now."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._since_sync = 0

    def close(self) -> None:
        """Flush, ``fsync`` and close (idempotent)."""
        if self._fh is not None:
            self.sync()
            self._fh.close()
            self._fh = None

    def __enter__(self) -> DecisionLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading
class LogContents:
    """What :func:`read_log` found.

    Attributes:
        runs: the ``"run"`` records.
        decisions: the ``"decision"`` records, in file order.
        episodes: the ``"episode"`` records.
        truncated: whether the last line was incomplete (and skipped).
    """

    def __init__(self) -> None:
        self.runs: list[dict[str, Any]] = []
        self.decisions: list[dict[str, Any]] = []
        self.episodes: list[dict[str, Any]] = []
        self.truncated = False


def _complete_records(p: Path, data: bytes) -> Iterator[tuple[int, int, dict[str, Any]]]:
    """``(line number, offset just past its newline, record)`` of every newline-terminated record
    of the log ``data`` read from ``p`` (blank lines skipped; what follows the last newline is not
    read)."""
    end = 0
    for i, raw in enumerate(data.split(b"\n")[:-1], start=1):
        end += len(raw) + 1
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise ValueError(f"decision log {str(p)!r}, line {i}: unreadable record ({exc})") from exc
        if not isinstance(rec, dict) or "record" not in rec:
            raise ValueError(f"decision log {str(p)!r}, line {i}: not a log record")
        yield i, end, rec


def read_log(path: str | os.PathLike[str]) -> LogContents:
    """Read a decision log, tolerating a truncated last line.

    Args:
        path: a ``decisions.jsonl`` file or a run directory holding one.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a line other than the last is not valid JSON (naming the file and line).
    """
    p = Path(path)
    if p.is_dir():
        p = p / "decisions.jsonl"
    if not p.is_file():
        raise FileNotFoundError(f"decision log {str(p)!r} does not exist")
    out = LogContents()
    data = p.read_bytes()
    # the writer ends every record with a newline: what follows the last one is a line that was
    # being written when the process died (kept only if it happens to be complete JSON)
    tail = data[data.rfind(b"\n") + 1 :]
    sinks = {"run": out.runs, "decision": out.decisions, "episode": out.episodes}
    for _, _, rec in _complete_records(p, data):
        sinks.get(rec["record"], []).append(rec)
    if tail.strip():
        try:
            rec = json.loads(tail.decode("utf-8"))
            ok = isinstance(rec, dict) and "record" in rec
        except (ValueError, UnicodeDecodeError):
            ok = False
        if ok:
            sinks.get(rec["record"], []).append(rec)
        else:
            out.truncated = True
    return out


EpisodeKey = tuple[int, str, str, int]
"""``(episode, planner, predictor, episode_seed)`` of one episode of a run, in log order."""


def resume_log(
    path: str | os.PathLike[str], run_record: Mapping[str, Any], order: Sequence[EpisodeKey] | None = None,
) -> set[tuple[int, str, str]]:
    """Prepare the log of an interrupted run to be continued, and say what it completed.

    The log must have been written by the same run: its first record must equal ``run_record``
    (as written). With ``order`` (the run's episodes in the order it logs them), every later
    record is checked against the run: each ``"episode"`` record is the next episode of
    ``order`` (no episode twice, none skipped or out of order, none of another run), with the
    mode and episode seed of the run, after exactly its own decisions (``"decision"`` records of
    that episode numbered 0, 1, ... whose chosen plan is one of their plans), and its
    ``n_decisions`` and label counts agree with them. Everything after the last ``"episode"``
    record (the decisions of the episode that was running when the process died, and a
    truncated last line) is cut off, atomically, so that appending the remaining episodes gives
    the log an uninterrupted run writes.

    Args:
        path: the ``decisions.jsonl`` file.
        run_record: the ``"run"`` record the continuing run would write.
        order: the run's episodes as ``(episode, planner, predictor, episode_seed)`` in log
            order (``None``: only the run record is checked).

    Returns:
        The completed episodes as ``(episode, planner, predictor)``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a damaged log, a record that does not belong to the run (both naming the file
            and line), or a log written by another run (naming the settings that differ).
    """
    p = Path(path)
    data = p.read_bytes()
    expected = json.loads(json.dumps(_clean(run_record)))
    done: set[tuple[int, str, str]] = set()
    keep = 0
    check = _RecordCheck(p, expected, order)
    digest, hashed = hashlib.sha256(), 0  # of data[:hashed]
    for line, end, rec in _complete_records(p, data):
        start = data.rfind(b"\n", 0, end - 1) + 1  # of this record's line
        digest.update(data[hashed:start])
        hashed = start
        if keep == 0:
            if rec["record"] != "run":
                raise ValueError(f"decision log {str(p)!r} does not start with a run record")
            if rec != expected:
                diff = sorted(k for k in {*rec, *expected} if rec.get(k) != expected.get(k))
                raise ValueError(
                    f"decision log {str(p)!r} was written by a run with other settings "
                    f"({', '.join(diff)} differ); resume with the same arguments, or choose a new --out"
                )
            keep = end
            continue
        check(line, rec, digest)
        if rec["record"] == "episode":
            done.add((int(rec["episode"]), str(rec["planner"]), str(rec["predictor"])))
            keep = end
    if keep == 0:
        raise ValueError(f"decision log {str(p)!r} has no complete run record; choose a new --out")
    if keep < len(data):
        with atomic_path(p) as tmp:
            tmp.write_bytes(data[:keep])
    return done


class _RecordCheck:
    """The checks of :func:`resume_log` on the records after the run record, one at a time."""

    def __init__(self, p: Path, run: Mapping[str, Any], order: Sequence[EpisodeKey] | None) -> None:
        self.p, self.order = p, None if order is None else list(order)
        self.mode = (run.get("config") or {}).get("mode")
        self.next = 0  # index into order of the episode the records now belong to
        self.decisions: list[str] = []  # labels of that episode's decisions so far
        self.seen: dict[tuple[int, str, str], int] = {}  # completed episode -> its line

    def fail(self, line: int, why: str) -> NoReturn:
        raise ValueError(f"decision log {str(self.p)!r}, line {line}: {why}; this log is not the "
                         "run's own (restore it, or choose a new --out)")

    def __call__(self, line: int, rec: Mapping[str, Any], before: Any) -> None:
        """Check record ``rec`` on ``line``; ``before``: SHA-256 of the log's bytes before it."""
        kind = rec["record"]
        if kind == "run":
            self.fail(line, "a second run record")
        if kind not in ("decision", "episode"):
            self.fail(line, f"unknown record type {kind!r}")
        if self.order is None:
            return
        try:
            key = (int(rec["episode"]), str(rec["planner"]), str(rec["predictor"]))
            seed = int(rec["episode_seed"])
        except (KeyError, TypeError, ValueError):
            self.fail(line, f"{kind} record without a valid episode, planner, predictor and episode_seed")
        what = f"{kind} record of episode {key[0]} ({key[1]} x {key[2]})"
        if key in self.seen:
            self.fail(line, f"{what} repeats episode {key[0]}, completed on line {self.seen[key]}")
        if self.next >= len(self.order):
            self.fail(line, f"{what} after the run's last episode")
        want = self.order[self.next]
        if key != want[:3]:
            self.fail(line, f"{what} where the run logs episode {want[0]} ({want[1]} x {want[2]}) "
                            "next: out of order or not of this run")
        if seed != want[3] or (self.mode is not None and rec.get("mode") != self.mode):
            self.fail(line, f"{what} has another episode seed or mode than the run ({want[3]}, {self.mode})")
        if kind == "decision":
            names = rec.get("plan_names")
            chosen = rec.get("chosen")
            if rec.get("decision") != len(self.decisions):
                self.fail(line, f"{what}: decision {rec.get('decision')!r} where decision "
                                f"{len(self.decisions)} comes next")
            if not (isinstance(names, list) and isinstance(chosen, int) and 0 <= chosen < len(names)
                    and names[chosen] == rec.get("chosen_name")):
                self.fail(line, f"{what}: its chosen plan is not one of its plans")
            self.decisions.append(str(rec.get("label")))
            return
        labels = rec.get("labels")
        counts = {lab: self.decisions.count(lab) for lab in set(self.decisions)}
        if (rec.get("n_decisions") != len(self.decisions) or not isinstance(labels, dict)
                or {k: v for k, v in labels.items() if v} != counts):
            self.fail(line, f"{what}: its n_decisions and labels disagree with the "
                            f"{len(self.decisions)} decision records before it")
        if rec.get(LOG_DIGEST) != _episode_digest(before, rec):
            self.fail(line, f"{what}: its {LOG_DIGEST} does not match the log up to it (a record "
                            "up to this line was edited, added or removed)")
        self.seen[key] = line
        self.next += 1
        self.decisions = []


def discard_unstarted_log(path: str | os.PathLike[str]) -> bool:
    """Remove the log ``path`` of a run that failed before it completed an episode (it holds at
    most the run record and decisions of its first episode, perhaps a half-written line: the
    disk was full, the back end did not start, ...), so that it blocks neither a rerun nor
    ``--resume``; a log with an ``"episode"`` record is kept. Returns whether it was removed."""
    p = Path(path)
    if not p.is_file():
        return False
    for raw in p.read_bytes().split(b"\n"):
        try:
            rec = json.loads(raw.decode("utf-8"))
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(rec, dict) and rec.get("record") == "episode":
            return False
    p.unlink(missing_ok=True)
    return True


def _atomic(path: Path | Location, write: Any) -> None:
    with atomic_path(path) as tmp:
        write(str(tmp))


def write_parquet(records: Sequence[Mapping[str, Any]],
                  path: str | os.PathLike[str] | Location) -> Path | Location:
    """Write records (e.g. ``read_log(...).decisions``) to Parquet atomically (``path`` a path
    or URI, :mod:`merge_env.io`).

    Nested values (``state``) become struct columns, ``K x M`` lists become list columns.
    An empty sequence writes an empty table.
    """
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = location(path).plain()
    table = pa.Table.from_pylist([_clean(dict(r)) for r in records]) if records else pa.table({})
    _atomic(p, lambda tmp: pq.write_table(table, tmp))
    return p


# ----------------------------------------------------------------------------- summary
def _rate(num: float, den: float) -> float | None:
    return float(num) / float(den) if den else None


def summarise(
    decisions: Iterable[Mapping[str, Any]], episodes: Iterable[Mapping[str, Any]]
) -> dict[str, Any]:
    """Rates per ``planner x predictor`` (key ``"<planner>/<predictor>"``).

    For each pair: ``n_episodes``, ``n_decisions``, ``n_labelled`` (decisions whose label is
    known), ``conservative`` / ``non_defensive`` / ``consistent`` (fractions of labelled
    decisions), ``unknown`` (count), ``collision_rate`` and ``merge_success`` (fractions of
    episodes), ``time_to_merge_mean`` / ``time_to_merge_median`` [s] over merged episodes,
    ``mean_C`` / ``mean_D`` (per-sample normalisation) and ``mean_min_ttc`` [s] over decisions
    with a finite realised TTC.
    """
    groups: dict[str, dict[str, list[Mapping[str, Any]]]] = {}
    for d in decisions:
        groups.setdefault(f"{d['planner']}/{d['predictor']}", {"d": [], "e": []})["d"].append(d)
    for e in episodes:
        groups.setdefault(f"{e['planner']}/{e['predictor']}", {"d": [], "e": []})["e"].append(e)
    out: dict[str, Any] = {}
    for key in sorted(groups):
        ds, es = groups[key]["d"], groups[key]["e"]
        labels = [d["label"] for d in ds]
        known = [lab for lab in labels if lab != DecisionLabel.UNKNOWN.value]
        ttm = [float(e["time_to_merge"]) for e in es if e.get("merged") and e.get("time_to_merge") is not None]
        cs = [float(d["C"]) for d in ds if d.get("C") is not None]
        dd = [float(d["D"]) for d in ds if d.get("D") is not None]
        ttc = [float(d["min_ttc"]) for d in ds if d.get("min_ttc") is not None]
        planner, _, predictor = key.partition("/")
        out[key] = {
            "planner": planner,
            "predictor": predictor,
            "n_episodes": len(es),
            "n_decisions": len(ds),
            "n_labelled": len(known),
            **{
                lab.value: _rate(sum(k == lab.value for k in known), len(known))
                for lab in (DecisionLabel.CONSERVATIVE, DecisionLabel.NON_DEFENSIVE, DecisionLabel.CONSISTENT)
            },
            "unknown": len(labels) - len(known),
            "collision_rate": _rate(sum(bool(e.get("collision")) for e in es), len(es)),
            "merge_success": _rate(sum(bool(e.get("merged")) for e in es), len(es)),
            "time_to_merge_mean": float(np.mean(ttm)) if ttm else None,
            "time_to_merge_median": float(np.median(ttm)) if ttm else None,
            "mean_C": float(np.mean(cs)) if cs else None,
            "mean_D": float(np.mean(dd)) if dd else None,
            "mean_min_ttc": float(np.mean(ttc)) if ttc else None,
            "normalisation": "per_sample",
        }
    return out


def format_summary(summary: Mapping[str, Mapping[str, Any]]) -> str:
    """A Markdown table of :func:`summarise`'s output (label rates are over labelled decisions;
    ``unknown`` counts the decisions without branch truth, e.g. in replay mode; C and D use the
    per-sample normalisation)."""

    def f(v: Any, pct: bool = False) -> str:
        if v is None:
            return "-"
        return f"{100 * v:.1f}%" if pct else (f"{v:.3f}" if isinstance(v, float) else str(v))

    head = (
        "| planner | predictor | episodes | decisions | conservative | non-defensive | consistent "
        "| unknown | collisions | merge success | time to merge [s] | mean C | mean D |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    rows = []
    for s in summary.values():
        rows.append(
            f"| {s['planner']} | {s['predictor']} | {s['n_episodes']} | {s['n_decisions']} | "
            f"{f(s['conservative'], True)} | {f(s['non_defensive'], True)} | {f(s['consistent'], True)} | "
            f"{s['unknown']} | {f(s['collision_rate'], True)} | {f(s['merge_success'], True)} | "
            f"{f(s['time_to_merge_mean'])} | {f(s['mean_C'])} | {f(s['mean_D'])} |"
        )
    return head + "\n".join(rows) + "\n"

