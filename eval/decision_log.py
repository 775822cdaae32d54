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

Decisions are judged twice (docs/DESIGN.md section 10a; definitions with examples in
``docs/closed-loop.md``). *Absolutely* (:mod:`eval.outcomes`): the ``safety`` of the executed
plan's branch (``safe`` / ``near_miss`` / ``unsafe``, naming the collision partner) and whether it
was ``avoidable`` (another candidate's branch was safe). *Relatively* (:class:`DecisionLabel`,
:func:`label_decision`), by attribution to the prediction: the planner decides once on the
prediction (``chosen``) and once on the reactions each candidate plan really met
(``truth_choice``), and the two choices' **outcomes** (their branches) are compared:

* **non-defensive** when the prediction's choice met a worse outcome than the truth's choice
  (unsafe or a near miss where the truth's choice was safer: a real threat was under-estimated);
* **planner defect** when the executed branch was avoidable (unsafe or a near miss while another
  candidate's branch was safe) but the planner's truth choice was no safer: the prediction is not
  to blame, the planner is (an oracle-driven planner that crashes lands here);
* **conservative** when both choices were safe and the prediction's choice made less progress
  than the truth's (it did not enter the merge lane where the truth's choice did, or ended more
  than :data:`eval.outcomes.PROGRESS_TOLERANCE` behind it: an over-estimated threat);
* **consistent** otherwise (the same outcome; or no candidate was safe and the prediction's
  choice was no worse than the truth's); **unknown** when the truth for every plan is not
  available (replay mode: only the executed plan's outcome is known,
  ``truth_source = "executed_only"``).

So an avoidable unsafe (or near-miss) decision is never ``consistent`` or ``conservative``.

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
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

from eval.bootstrap import (
    paired_ratio_bootstrap,
    ratio_bootstrap,
    weighted_median_bootstrap,
    wilson_interval,
)
from eval.outcomes import PROGRESS_TOLERANCE, Safety, is_avoidable
from merge_env.io import Location, atomic_path, location

__all__ = [
    "DECISION_FIELDS",
    "LOG_DIGEST",
    "PAIRED_METRICS",
    "RATE_LABELS",
    "SUMMARY_BOOT",
    "SYNC_EVERY_S",
    "DecisionLabel",
    "DecisionLogWriter",
    "LogContents",
    "TruthSource",
    "discard_unstarted_log",
    "format_summary",
    "label_decision",
    "paired_outcomes",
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
    PLANNER_DEFECT = "planner_defect"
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
    "branch_collision", "branch_min_ttc", "branch_collision_with", "branch_min_ttc_any",
    "branch_safety", "branch_entered", "branch_x_end", "safety", "avoidable",
    "truth_choice", "truth_choice_name", "label",
    "realised_pattern", "realised_complete", "C", "D", "min_ttc", "collision",
)  # fmt: skip
"""Keys of a ``"decision"`` record. Units: ``time`` [s], ``criticality`` and
``expected_criticality`` [1/s], ``front_clearance`` (per plan, kinematic, ``null`` = never in
the merge lane) [m], ``target_clearance`` (``K x M``: host-target bumper gap along each plan and
prototype while the host is in the merge lane, ``null`` = never in it) [m],
``traffic_clearance`` (per plan: the same to the other merge-lane vehicles at constant speed)
[m], ``ramp_margin`` (per plan, :func:`eval.planners.ramp_margin`) [m], ``min_ttc`` and
``branch_min_ttc`` [s] (``null`` = no closing
conflict, infinite TTC), ``branch_min_ttc_any`` (per plan, to any vehicle) [s],
``branch_collision_with`` (per plan, the host's first collision partner in the branch,
:func:`eval.outcomes.collision_partners`, ``null`` = none), ``branch_safety`` (per plan,
:class:`eval.outcomes.Safety`), ``branch_entered`` / ``branch_x_end`` (per plan, the branch's
progress, :func:`eval.outcomes.branch_progress`) [-, m]; ``safety`` and ``avoidable`` are the
executed plan's (``null`` in replay mode). ``probs``/``criticality`` are ``K x M`` nested lists, plans least to
most progressive; ``branch_*`` are ``K`` lists (``null`` in replay mode). ``reason`` is the
planner's reason for its choice (:class:`eval.planners.Decision`), ``null`` when it gives none."""


def label_decision(
    chosen: int,
    truth_choice: int | None,
    safety: Sequence[Safety | str] | None = None,
    entered: ArrayLike | None = None,
    x_end: ArrayLike | None = None,
    tolerance: float = PROGRESS_TOLERANCE,
) -> DecisionLabel:
    """The relative label of a decision, from the outcomes of the branches (module docstring).

    Args:
        chosen: index of the executed plan (the planner's choice on the prediction).
        truth_choice: index the planner picks with the true reactions, or ``None`` if unknown.
        safety: ``K`` :class:`~eval.outcomes.Safety` of the candidates' branches.
        entered: ``(K,)`` whether each branch's host entered the merge lane.
        x_end: ``(K,)`` each branch's host front position at the horizon end [m].
        tolerance: progress difference that counts [m].

    Raises:
        ValueError: ``truth_choice`` given without the branch outcomes.
    """
    if truth_choice is None:
        return DecisionLabel.UNKNOWN
    if safety is None or entered is None or x_end is None:
        raise ValueError("label_decision: a known truth_choice needs the branches' safety, entered and x_end")
    c, t = int(chosen), int(truth_choice)
    s = [Safety(v) for v in safety]
    if s[c].severity > s[t].severity:
        return DecisionLabel.NON_DEFENSIVE
    if is_avoidable(s, c):
        return DecisionLabel.PLANNER_DEFECT
    ent = np.asarray(entered, dtype=bool)
    xe = np.asarray(x_end, dtype=np.float64)
    if s[c] is Safety.SAFE and s[t] is Safety.SAFE and c != t:
        less = (ent[t] and not ent[c]) or (ent[t] == ent[c] and xe[c] < xe[t] - tolerance)
        if less:
            return DecisionLabel.CONSERVATIVE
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
    t = type(obj)  # fast paths for the exact built-in types and plain arrays (the same values)
    if t is float:
        return obj if math.isfinite(obj) else None
    if t is str or t is int or t is bool or obj is None:
        return obj
    if t is list or t is tuple:
        out = []
        for v in obj:  # the built-in scalars inline (a decision record's lists hold a few hundred)
            tv = type(v)
            if tv is float:
                out.append(v if math.isfinite(v) else None)
            elif tv is str or tv is int or tv is bool or v is None:
                out.append(v)
            else:
                out.append(_clean(v))
        return out
    if t is dict:
        return {k if type(k) is str else str(k): _clean(v) for k, v in obj.items()}
    if t is np.ndarray and (obj.dtype.kind in "biu" or (obj.dtype.kind == "f" and np.isfinite(obj).all())):
        return obj.tolist()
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


_LINE_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
"""The encoder of every log line (``json.dumps`` with these options builds a new one per call)."""


def _record_line(rec: Mapping[str, Any]) -> str:
    """One record as its log line (without the newline; ``json.dumps(rec, separators=(",", ":"),
    allow_nan=False)``)."""
    return _LINE_ENCODER.encode(rec)


def _episode_digest(before: Any, rec: Mapping[str, Any]) -> str:
    """:data:`LOG_DIGEST` of ``rec`` given ``before``, a :mod:`hashlib` SHA-256 of the log so far."""
    h = before.copy()
    h.update(_record_line({k: v for k, v in rec.items() if k != LOG_DIGEST}).encode("utf-8"))
    return h.hexdigest()


SYNC_EVERY_S = 1.0
"""Least time between two ``fsync`` calls of a :class:`DecisionLogWriter` that syncs at episode
ends (``at_episodes``) [s]."""


class DecisionLogWriter:
    """Append-only JSON Lines log, flushed every line and ``fsync``'d every ``fsync_every``.

    Every line is flushed to the operating system as it is written, so a process that dies
    (killed, out of memory) loses at most the line it was writing; ``fsync`` makes the lines
    durable against a machine that stops (power loss).

    Each ``"episode"`` record gets its :data:`LOG_DIGEST` (over the file's bytes so far, read
    once when an existing file is opened).

    Args:
        path: the ``.jsonl`` file (its directory is created); an existing file is appended to.
        fsync_every: lines between ``os.fsync`` calls (>= 1).
        at_episodes: a due ``fsync`` waits for the next ``"episode"`` record and for
            :data:`SYNC_EVERY_S` since the last one (:func:`resume_log` continues a log after its
            last episode record, so a sync within an episode makes no more of it resumable; one
            sync per second at most bounds what a stopped machine loses to about a second of
            episodes). The file is always synced when closed.
        keep: also keep the records written, as :func:`read_log` would read them back
            (:attr:`contents`), so a run need not read its own log again at the end.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str], fsync_every: int = 20, *, keep: bool = False,
                 at_episodes: bool = False) -> None:
        if not isinstance(fsync_every, int) or fsync_every < 1:
            raise ValueError(f"DecisionLogWriter.fsync_every: must be an int >= 1, got {fsync_every!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fsync_every = fsync_every
        self._digest = hashlib.sha256(self.path.read_bytes() if self.path.exists() else b"")
        self._fh: IO[str] | None = open(self.path, "a", encoding="utf-8")
        self._since_sync = 0
        self._at_episodes = bool(at_episodes)
        self._synced_at = time.monotonic()
        self.n_written = 0
        self.contents: LogContents | None = LogContents() if keep else None
        """With ``keep``: the records written by this writer (not those of a file it appended
        to), each the JSON value of its line (what :func:`read_log` reads)."""

    def write(self, record: Mapping[str, Any], *, is_json: bool = False) -> None:
        """Write one record (a mapping with a ``"record"`` key) as one line, then flush.

        ``is_json``: the record is already the JSON value :func:`read_log` reads back (dicts
        with ``str`` keys, lists, ``str``, ``int``, ``bool``, ``None`` and finite floats only,
        as the closed loop builds its decision and episode records), so it is written (and kept)
        as it is instead of through the copy that turns numpy values, tuples and non-finite
        floats into JSON (the encoder still refuses a non-finite float or a non-JSON type); a
        decision record is then kept as the same object (the caller leaves it as it is).
        """
        if self._fh is None:
            raise ValueError(f"DecisionLogWriter: {self.path} is closed")
        if "record" not in record:
            raise ValueError("DecisionLogWriter.write: a record needs a 'record' key")
        if is_json:
            rec = dict(record) if record["record"] == "episode" else record  # (the digest is added below)
        else:
            rec = _clean(record)
        if rec["record"] == "episode":
            rec[LOG_DIGEST] = _episode_digest(self._digest, rec)
        line = _record_line(rec) + "\n"
        self._fh.write(line)
        self._fh.flush()
        self._digest.update(line.encode("utf-8"))
        if self.contents is not None:  # the cleaned record is the JSON value of its line
            self.contents.sink(rec["record"]).append(rec)
        self.n_written += 1
        self._since_sync += 1
        if self._since_sync >= self.fsync_every and (
            not self._at_episodes
            or (rec["record"] == "episode" and time.monotonic() - self._synced_at >= SYNC_EVERY_S)
        ):
            self.sync()

    def sync(self) -> None:
        """``fsync`` the file now."""
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._since_sync = 0
            self._synced_at = time.monotonic()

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

    def sink(self, kind: str) -> list[dict[str, Any]]:
        """The list records of ``kind`` (``"run"``, ``"decision"``, ``"episode"``) go to (a
        throw-away list for any other kind)."""
        return {"run": self.runs, "decision": self.decisions, "episode": self.episodes}.get(kind, [])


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
        except RecursionError:
            raise ValueError(f"decision log {str(p)!r}, line {i}: JSON nested too deeply") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("record"), str):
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
    for _, _, rec in _complete_records(p, data):
        out.sink(rec["record"]).append(rec)
    if tail.strip():
        try:
            rec = json.loads(tail.decode("utf-8"))
            ok = isinstance(rec, dict) and isinstance(rec.get("record"), str)
        except (ValueError, UnicodeDecodeError, RecursionError):
            ok = False
        if ok:
            out.sink(rec["record"]).append(rec)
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
                  path: str | os.PathLike[str] | Location, *, plain: bool = False) -> Path | Location:
    """Write records (e.g. ``read_log(...).decisions``) to Parquet atomically (``path`` a path
    or URI, :mod:`merge_env.io`).

    Nested values (``state``) become struct columns, ``K x M`` lists become list columns.
    An empty sequence writes an empty table. ``plain``: the records are JSON values already
    (:func:`read_log`'s, :attr:`DecisionLogWriter.contents`), written without cleaning a copy
    (numpy values to Python, non-finite floats to ``null``) first.
    """
    # imported here: pyarrow loads with the first file read or written (`import merge_env` stays light)
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = location(path).plain()
    rows = records if plain else [_clean(dict(r)) for r in records]
    table = pa.Table.from_pylist(rows) if records else pa.table({})
    _atomic(p, lambda tmp: pq.write_table(table, tmp))
    return p


# ----------------------------------------------------------------------------- summary
SUMMARY_BOOT = 1000
"""Bootstrap replicates of the summary's intervals (resampled by episode, seed 0)."""

RATE_LABELS = (DecisionLabel.CONSERVATIVE, DecisionLabel.NON_DEFENSIVE, DecisionLabel.PLANNER_DEFECT,
               DecisionLabel.CONSISTENT)
"""The relative labels whose rates the summary reports."""


def _rate(num: float, den: float) -> float | None:
    return float(num) / float(den) if den else None


def _partner(e: Mapping[str, Any]) -> str | None:
    """An episode's collision partner (``"unknown"`` for a collision logged without one)."""
    p = e.get("collision_with")
    if p is None and e.get("collision"):
        return "unknown"
    return None if p is None else str(p)


def _episode_rate(flags: Sequence[bool]) -> dict[str, Any]:
    k, n = int(sum(flags)), len(flags)
    return {"rate": _rate(k, n), "ci": wilson_interval(k, n), "count": k}


def summarise(
    decisions: Iterable[Mapping[str, Any]], episodes: Iterable[Mapping[str, Any]]
) -> dict[str, Any]:
    """Outcomes and rates per ``planner x predictor`` (key ``"<planner>/<predictor>"``), each
    with a 95 % interval (``*_ci``, ``[lo, hi]``; ``null`` when undefined).

    Episode rates (fractions of episodes, Wilson score intervals,
    :func:`eval.bootstrap.wilson_interval`): ``merge_rate`` (merged without a collision),
    ``collision_rate`` (any collision partner, ``road`` included) with ``collisions_by_partner``
    (counts), ``near_miss_rate`` (no collision, minimum TTC to any vehicle below the run's
    threshold). Decision rates (fractions of decisions, bootstrap by episode,
    :func:`eval.bootstrap.ratio_bootstrap`, because the decisions of an episode are correlated):
    ``unsafe_rate`` / ``avoidable_rate`` (of decisions with branch outcomes) and the label rates
    ``conservative`` / ``non_defensive`` / ``planner_defect`` / ``consistent`` (of labelled
    decisions). ``time_to_merge_mean`` / ``time_to_merge_median`` [s] over merged episodes
    (bootstrap by episode). Also ``n_episodes``, ``n_decisions``, ``n_labelled``, ``unknown``
    (count), ``mean_C`` / ``mean_D`` (per-sample normalisation) and ``mean_min_ttc`` [s] over
    decisions with a finite realised host-target TTC.
    """
    groups: dict[str, dict[str, list[Mapping[str, Any]]]] = {}
    for d in decisions:
        groups.setdefault(f"{d['planner']}/{d['predictor']}", {"d": [], "e": []})["d"].append(d)
    for e in episodes:
        groups.setdefault(f"{e['planner']}/{e['predictor']}", {"d": [], "e": []})["e"].append(e)
    out: dict[str, Any] = {}
    for key in sorted(groups):
        ds, es = groups[key]["d"], groups[key]["e"]
        eps = sorted({int(e["episode"]) for e in es} | {int(d.get("episode", 0)) for d in ds})
        pos = {ep: i for i, ep in enumerate(eps)}
        per_ep = np.zeros((len(eps), 3 + len(RATE_LABELS)))  # judged, unsafe, avoidable, labels...; labelled below
        labelled = np.zeros(len(eps))
        for d in ds:
            i = pos[int(d.get("episode", 0))]
            if d.get("safety") is not None:
                per_ep[i, 0] += 1
                per_ep[i, 1] += d["safety"] == "unsafe"
                per_ep[i, 2] += bool(d.get("avoidable"))
            if d["label"] != DecisionLabel.UNKNOWN.value:
                labelled[i] += 1
                for j, lab in enumerate(RATE_LABELS):
                    per_ep[i, 3 + j] += d["label"] == lab.value
        partners = [_partner(e) for e in es]
        merged = [bool(e.get("merged")) and p is None for e, p in zip(es, partners)]
        near = [p is None and e.get("safety") == "near_miss" for e, p in zip(es, partners)]
        ttm = [float(e["time_to_merge"]) for e, m in zip(es, merged) if m and e.get("time_to_merge") is not None]
        cs = [float(d["C"]) for d in ds if d.get("C") is not None]
        dd = [float(d["D"]) for d in ds if d.get("D") is not None]
        ttc = [float(d["min_ttc"]) for d in ds if d.get("min_ttc") is not None]
        planner, _, predictor = key.partition("/")
        row: dict[str, Any] = {
            "planner": planner, "predictor": predictor, "n_episodes": len(es), "n_decisions": len(ds),
            "n_labelled": int(labelled.sum()), "unknown": len(ds) - int(labelled.sum()),
        }  # fmt: skip
        for name, flags in (("merge_rate", merged), ("collision_rate", [p is not None for p in partners]),
                            ("near_miss_rate", near)):
            r = _episode_rate(flags)
            row[name], row[f"{name}_ci"] = r["rate"], r["ci"]
        row["collisions_by_partner"] = dict(sorted(
            {p: partners.count(p) for p in set(partners) if p is not None}.items()))
        for j, name in ((1, "unsafe_rate"), (2, "avoidable_rate")):
            row[name], row[f"{name}_ci"] = ratio_bootstrap(per_ep[:, j], per_ep[:, 0], n_boot=SUMMARY_BOOT)
        for j, lab in enumerate(RATE_LABELS):
            row[lab.value], row[f"{lab.value}_ci"] = ratio_bootstrap(per_ep[:, 3 + j], labelled, n_boot=SUMMARY_BOOT)
        t = np.zeros(len(es))
        m = np.zeros(len(es))
        for i, (e, ok) in enumerate(zip(es, merged)):
            if ok and e.get("time_to_merge") is not None:
                t[i], m[i] = float(e["time_to_merge"]), 1.0
        row["time_to_merge_mean"], row["time_to_merge_mean_ci"] = ratio_bootstrap(t, m, n_boot=SUMMARY_BOOT)
        row["time_to_merge_median"], row["time_to_merge_median_ci"] = weighted_median_bootstrap(ttm, n_boot=SUMMARY_BOOT)
        row.update(
            mean_C=float(np.mean(cs)) if cs else None, mean_D=float(np.mean(dd)) if dd else None,
            mean_min_ttc=float(np.mean(ttc)) if ttc else None, normalisation="per_sample",
        )
        out[key] = _clean(row)
    return out


PAIRED_METRICS = ("merge_rate", "collision_rate", "near_miss_rate", "time_to_merge_mean")
"""Episode outcomes differenced between predictors by :func:`paired_outcomes`."""


def _episode_terms(e: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """``(num, den)`` of each :data:`PAIRED_METRICS` for one episode record."""
    p = _partner(e)
    merged = bool(e.get("merged")) and p is None and e.get("time_to_merge") is not None
    return {
        "merge_rate": (float(merged), 1.0), "collision_rate": (float(p is not None), 1.0),
        "near_miss_rate": (float(p is None and e.get("safety") == "near_miss"), 1.0),
        "time_to_merge_mean": (float(e["time_to_merge"]) if merged else 0.0, float(merged)),
    }  # fmt: skip


def paired_outcomes(episodes: Iterable[Mapping[str, Any]], *, n_boot: int = SUMMARY_BOOT) -> dict[str, Any]:
    """Differences of episode outcomes between every two predictors of a planner, on the
    episodes both ran (paired bootstrap by episode, :func:`eval.bootstrap.paired_ratio_bootstrap`).

    Returns:
        ``{"<planner>: <a> - <b>": {metric: {"diff", "ci", "p_a_lower", "n"} or None}}`` over
        :data:`PAIRED_METRICS` (``a`` before ``b`` in sorted order).
    """
    by: dict[str, dict[str, dict[int, Mapping[str, Any]]]] = {}
    for e in episodes:
        by.setdefault(str(e["planner"]), {}).setdefault(str(e["predictor"]), {})[int(e["episode"])] = e
    out: dict[str, Any] = {}
    for planner in sorted(by):
        preds = sorted(by[planner])
        for i, a in enumerate(preds):
            for b in preds[i + 1:]:
                shared = sorted(set(by[planner][a]) & set(by[planner][b]))
                if not shared:
                    continue
                ta = [_episode_terms(by[planner][a][ep]) for ep in shared]
                tb = [_episode_terms(by[planner][b][ep]) for ep in shared]
                out[f"{planner}: {a} - {b}"] = {
                    m: paired_ratio_bootstrap([t[m][0] for t in ta], [t[m][1] for t in ta],
                                              [t[m][0] for t in tb], [t[m][1] for t in tb], n_boot=n_boot)
                    for m in PAIRED_METRICS
                }
    return _clean(out)


def _fmt(v: Any, ci: Any = None, pct: bool = False) -> str:
    if v is None:
        return "-"
    txt = f"{100 * v:.1f}%" if pct else (f"{v:.2f}" if isinstance(v, float) else str(v))
    if ci:
        lo, hi = ci
        txt += f" [{100 * lo:.1f}, {100 * hi:.1f}]" if pct else f" [{lo:.2f}, {hi:.2f}]"
    return txt


def format_summary(summary: Mapping[str, Mapping[str, Any]], paired: Mapping[str, Any] | None = None) -> str:
    """A Markdown table of :func:`summarise`'s output with 95 % intervals in brackets (label rates
    are over labelled decisions; ``unknown`` counts the decisions without branch truth, e.g. in
    replay mode; C and D use the per-sample normalisation), and, with ``paired``
    (:func:`paired_outcomes`), a table of the differences between predictors."""
    head = (
        "| planner | predictor | episodes | decisions | merged | collisions | collision partners "
        "| near misses | avoidable decisions | conservative | non-defensive | planner defect "
        "| consistent | unknown | time to merge [s] | median [s] | mean C | mean D |\n"
        "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    rows = []
    for s in summary.values():
        partners = ", ".join(f"{k} {v}" for k, v in s.get("collisions_by_partner", {}).items()) or "-"
        rows.append(
            f"| {s['planner']} | {s['predictor']} | {s['n_episodes']} | {s['n_decisions']} | "
            f"{_fmt(s['merge_rate'], s['merge_rate_ci'], True)} | "
            f"{_fmt(s['collision_rate'], s['collision_rate_ci'], True)} | {partners} | "
            f"{_fmt(s['near_miss_rate'], s['near_miss_rate_ci'], True)} | "
            f"{_fmt(s['avoidable_rate'], s['avoidable_rate_ci'], True)} | "
            + " | ".join(_fmt(s[lab.value], None, True) for lab in RATE_LABELS)
            + f" | {s['unknown']} | {_fmt(s['time_to_merge_mean'], s['time_to_merge_mean_ci'])} | "
            f"{_fmt(s['time_to_merge_median'], s['time_to_merge_median_ci'])} | "
            f"{_fmt(s['mean_C'])} | {_fmt(s['mean_D'])} |"
        )
    text = head + "\n".join(rows) + "\n"
    if paired:
        text += (
            "\nPaired differences between predictors on shared episodes (a - b, 95 % bootstrap "
            "interval by episode):\n\n| pair | episodes | merged | collisions | near misses "
            "| time to merge [s] |\n|---|---:|---:|---:|---:|---:|\n"
        )
        for pair, row in paired.items():
            n = next((v["n"] for v in row.values() if v), 0)
            cells = [_fmt(row[m]["diff"], row[m]["ci"], m != "time_to_merge_mean") if row.get(m) else "-"
                     for m in PAIRED_METRICS]
            text += f"| {pair} | {n} | " + " | ".join(cells) + " |\n"
    return text
