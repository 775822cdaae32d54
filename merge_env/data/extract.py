"""Merge-case extraction from recorded vehicle tracks (docs/DESIGN.md section 3).

Definitions (all frames are the recording's frame numbers; ``x`` is the front-centre position):

* **Host**: a vehicle that starts in a ramp lane (``ExtractConfig.ramp_lanes``; I-80: lane 7;
  US-101: auxiliary lane 6 and on-ramp 7) and later moves into the merge lane (the rightmost
  main lane; I-80: 6, US-101: 5). With ``require_ramp_entry=False`` a vehicle that only passes
  through a ramp lane also counts.
* **Merge frame** ``m``: the first frame whose lane is the merge lane right after a frame in a
  ramp lane.
* **Target, front, outcome, interaction start**: :func:`merge_env.targets.merge_roles` (one
  definition shared with the simulator; ``docs/extraction.md``): at ``m`` the new follower F
  and new leader L; F (``yield``) if it was alongside or ahead of the host during the
  interaction window (the host's ramp run before ``m``, at most ``target_lookback``, past the
  gore), else L (``pass``) if it was alongside or behind, else F as a yield if it came within
  ``interaction_gap`` (a free gap). The front is the target's leader at ``m``. The interaction
  start (not before the first frame all three roles cover) is the first window frame with the
  bodies' time gap below ``interaction_gap``; ``r`` is the first frame of the window.
* **Case frames**: from ``min(r, interaction start - keep_before)`` (but not before the first
  frame all three roles cover) to ``keep_after`` seconds after the merge (or the last covered frame).
  Prediction samples are later taken at frames ``k`` from ``max(interaction_start, first +
  H)`` to ``m - 1`` with ``k + T <= last`` (``H``, ``T`` history and horizon steps), so a case
  needs ``last >= m - 1 + T``.
* **Others**: every other vehicle in a modelled lane within ``others_distance`` of the host at
  some case frame, clipped to the case frames.

Hosts that cannot give a case are skipped and counted by reason: ``no_target`` (no merge-lane
vehicle at ``m``), ``no_front`` (the target has no leader),
``no_interaction`` (a free gap whose follower never came within the interaction gap),
``short_future`` (fewer than ``T - 1`` frames after the merge), ``short_history`` (no sample
frame with a full history window), ``invalid_case`` (inconsistent tracks), and, across the files
of one extraction, ``duplicate_merge`` (a merge another file or scene already gave, kept once:
:func:`drop_duplicate_merges`); the summary lists up
to :data:`SKIP_EXAMPLES` of them per reason (``skip_examples``, as ``file/v<host>/f<merge>``).
Vehicles the reader dropped are reported with their reasons under ``read_skipped``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, Outcome, TimeConfig
from merge_env.road import ROAD_PRESETS, RoadGeometry
from merge_env.targets import TargetRule, merge_roles
from merge_env.tracks import Case, Track

__all__ = [
    "DUPLICATE_TOLERANCE",
    "SKIP_EXAMPLES",
    "SKIP_REASONS",
    "ExtractConfig",
    "VehicleTable",
    "count_samples",
    "drop_duplicate_merges",
    "extract_cases",
    "merge_summaries",
    "same_merge",
]

SKIP_REASONS: tuple[str, ...] = (
    "no_target",
    "no_front",
    "no_interaction",
    "short_future",
    "short_history",
    "invalid_case",
)
"""Reasons a host is skipped by :func:`extract_cases`."""
SKIP_EXAMPLES = 5
"""Example hosts listed per skip reason in a summary (``skip_examples``)."""
DUPLICATE_TOLERANCE = 0.05
"""Largest difference of position [m] and speed [m/s] at which two role tracks of merges with the
same host and merge frame are one merge (:func:`same_merge`)."""


@dataclass(frozen=True)
class ExtractConfig:
    """Parameters of merge-case extraction (see the module docstring for the definitions).

    Attributes:
        ramp_lanes: lanes a host merges from; ``None`` = ``(road.ramp_lane,)``.
        merge_lane: lane merged into; ``None`` = ``road.merge_lane``.
        require_ramp_entry: hosts must start in a ramp lane.
        target_lookback: longest interaction window before the merge [s].
        beside_margin: body overlap beyond which a merge-lane vehicle counts as alongside the
            host [m] (:class:`merge_env.targets.TargetRule`).
        interaction_gap: time gap between host and target bodies below which they interact [s].
        keep_before: frames kept before the interaction start [s].
        keep_after: frames kept after the merge frame [s] (at least the horizon + 0.5 s is
            advisable; samples need the horizon after every frame up to the merge).
        others_distance: distance from the host within which other vehicles are kept [m].
        time: time configuration (horizon and history steps).
    """

    ramp_lanes: tuple[int, ...] | None = None
    merge_lane: int | None = None
    require_ramp_entry: bool = True
    target_lookback: float = TargetRule.lookback
    beside_margin: float = TargetRule.beside_margin
    interaction_gap: float = TargetRule.interaction_gap
    keep_before: float = 2.0
    keep_after: float = 5.0
    others_distance: float = 80.0
    time: TimeConfig = DEFAULT_TIME

    def __post_init__(self) -> None:
        if self.ramp_lanes is not None:
            object.__setattr__(self, "ramp_lanes", tuple(int(k) for k in self.ramp_lanes))
            if not self.ramp_lanes:
                raise ValueError("ExtractConfig.ramp_lanes: needs at least one lane")
        for f in ("target_lookback", "beside_margin", "interaction_gap", "keep_before", "keep_after",
                  "others_distance"):
            v = getattr(self, f)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"ExtractConfig.{f}: must be a non-negative number, got {v!r}")

    def rule(self) -> TargetRule:
        """The :class:`merge_env.targets.TargetRule` of this configuration."""
        return TargetRule(beside_margin=self.beside_margin, interaction_gap=self.interaction_gap,
                          lookback=self.target_lookback)

    def lanes_for(self, road: RoadGeometry) -> tuple[tuple[int, ...], int]:
        """``(ramp_lanes, merge_lane)`` resolved against ``road``."""
        ramp = self.ramp_lanes if self.ramp_lanes is not None else (road.ramp_lane,)
        merge = self.merge_lane if self.merge_lane is not None else road.merge_lane
        if merge in ramp:
            raise ValueError(f"ExtractConfig: merge lane {merge} is also a ramp lane {ramp}")
        return ramp, merge


@dataclass(frozen=True, eq=False)
class VehicleTable:
    """Columnar vehicle tracks, rows sorted by vehicle key then frame, frames consecutive.

    Attributes:
        columns: ``vehicle_id, frame, x, y, v, a, lane, length, width, vehicle_class`` arrays,
            each ``(R,)`` for ``R`` rows (SI units).
        starts: ``(V,)`` first row of each vehicle.
        ends: ``(V,)`` one past the last row of each vehicle.
        source: provenance (file name) used in case IDs and errors.
        read_skipped: reasons the reader dropped vehicles, passed into the summary.
    """

    columns: dict[str, NDArray[Any]]
    starts: NDArray[np.int64]
    ends: NDArray[np.int64]
    source: str = ""
    read_skipped: dict[str, int] | None = None

    @classmethod
    def from_tracks(cls, tracks: Sequence[Track], source: str = "") -> VehicleTable:
        """Build from :class:`Track` objects (each a vehicle; IDs may repeat over time)."""
        if not tracks:
            cols = {k: np.zeros(0) for k in _COLS}
            return cls(cols, np.zeros(0, np.int64), np.zeros(0, np.int64), source)
        counts = np.array([t.n_frames for t in tracks], dtype=np.int64)
        ends = np.cumsum(counts)
        starts = ends - counts

        def rep(vals: list[Any], dtype: Any) -> NDArray[Any]:
            return np.repeat(np.asarray(vals, dtype=dtype), counts)

        cols = {
            "vehicle_id": rep([t.vehicle_id for t in tracks], np.int64),
            "frame": np.concatenate([t.frames for t in tracks]),
            "x": np.concatenate([t.x for t in tracks]),
            "y": np.concatenate([t.y for t in tracks]),
            "v": np.concatenate([t.v for t in tracks]),
            "a": np.concatenate([t.a for t in tracks]),
            "lane": np.concatenate([t.lane for t in tracks]).astype(np.int16),
            "length": rep([t.length for t in tracks], np.float64),
            "width": rep([t.width for t in tracks], np.float64),
            "vehicle_class": rep([t.vehicle_class for t in tracks], np.int64),
        }
        return cls(cols, starts, ends, source)

    @classmethod
    def from_ngsim(cls, data: Any) -> VehicleTable:
        """Build from :class:`merge_env.data.ngsim.NgsimData`."""
        t = data.table
        cols = {k: t[k].to_numpy() for k in _COLS}
        src = data.file if data.location is None else f"{data.file}:{data.location}"
        return cls(cols, data.starts, data.ends, src, dict(data.skipped))

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles in the table."""
        return int(self.starts.shape[0])

    def track(self, k: int, first: int | None = None, last: int | None = None) -> Track:
        """Vehicle ``k`` as a :class:`Track`, optionally limited to frames ``first..last``."""
        s, e = int(self.starts[k]), int(self.ends[k])
        f0 = int(self.columns["frame"][s])
        if first is not None:
            s2 = s + max(0, first - f0)
            e = min(e, s + (last - f0) + 1) if last is not None else e
            s = s2
        c = self.columns
        return Track(
            int(c["vehicle_id"][s]), c["frame"][s:e], c["x"][s:e], c["y"][s:e], c["v"][s:e],
            c["a"][s:e], c["lane"][s:e], float(c["length"][s]), float(c["width"][s]),
            int(c["vehicle_class"][s]),
        )


_COLS = ("vehicle_id", "frame", "x", "y", "v", "a", "lane", "length", "width", "vehicle_class")


def count_samples(case: Case, time: TimeConfig = DEFAULT_TIME) -> int:
    """Number of prediction samples a case yields (frames ``k`` from ``max(interaction_start,
    first + H)`` to ``merge_frame - 1`` with ``k + T <= last``)."""
    k0 = max(case.interaction_start, case.first_frame + time.history_steps)
    k1 = min(case.merge_frame - 1, case.last_frame - time.horizon_steps)
    return max(0, k1 - k0 + 1)


def same_merge(a: Case, b: Case, tol: float = DUPLICATE_TOLERANCE) -> bool:
    """Whether two cases are one recorded merge: same road (``meta["road"]``), same host,
    target and front vehicle IDs, same merge frame, and role tracks (host, target, front) that
    share frames and agree on them within ``tol`` (``x``, ``y`` [m], ``v`` [m/s]), as the
    scene variants of one CommonRoad recording (or one NGSIM file read twice) give."""
    if a.merge_frame != b.merge_frame or a.meta.get("road") != b.meta.get("road"):
        return False
    for ta, tb in zip(a.roles, b.roles):
        if ta.vehicle_id != tb.vehicle_id:
            return False
        f0, f1 = max(ta.first_frame, tb.first_frame), min(ta.last_frame, tb.last_frame)
        if f1 < f0:
            return False
        ia, ib = ta.index(np.arange(f0, f1 + 1)), tb.index(np.arange(f0, f1 + 1))
        for k in ("x", "y", "v"):
            if np.max(np.abs(getattr(ta, k)[ia] - getattr(tb, k)[ib])) > tol:
                return False
    return True


def drop_duplicate_merges(
    batches: Sequence[tuple[list[Case], dict[str, Any]]], time: TimeConfig = DEFAULT_TIME,
    tol: float = DUPLICATE_TOLERANCE,
) -> list[tuple[list[Case], dict[str, Any]]]:
    """Keep each recorded merge once across the extraction results of several files / scenes.

    A case that is :func:`same_merge` as a case of an earlier batch (or earlier in its own) is
    dropped from its batch and counted in that batch's summary as ``skipped.duplicate_merge``
    (hosts stay counted; ``cases``, ``samples`` and ``by_outcome`` count the kept cases), with
    ``"<dropped id> = <kept id>"`` examples under ``skip_examples.duplicate_merge``. So a merge
    that several scene variants repeat weighs once in statistics and cannot fall on both
    sides of a train / test split.

    Args:
        batches: ``(cases, summary)`` per file, as :func:`extract_cases` returns them.
        time: time configuration (for the sample count).
        tol: :func:`same_merge` tolerance.

    Returns:
        New ``(cases, summary)`` pairs in the same order (the summaries are copies).
    """
    seen: dict[tuple[Any, ...], list[Case]] = {}
    out = []
    for cases, summ in batches:
        kept, dups = [], []
        for cs in cases:
            key = (cs.meta.get("road"), cs.host.vehicle_id, cs.merge_frame)
            first = next((k for k in seen.get(key, []) if same_merge(k, cs, tol)), None)
            if first is None:
                seen.setdefault(key, []).append(cs)
                kept.append(cs)
            else:
                dups.append(f"{cs.case_id} = {first.case_id}")
        s = {**summ, "skipped": dict(summ.get("skipped", {})),
             "skip_examples": {k: list(v) for k, v in summ.get("skip_examples", {}).items()}}
        if dups:
            s["skipped"]["duplicate_merge"] = s["skipped"].get("duplicate_merge", 0) + len(dups)
            s["skip_examples"]["duplicate_merge"] = dups[:SKIP_EXAMPLES]
            s["cases"] = len(kept)
            s["samples"] = int(sum(count_samples(cs, time) for cs in kept))
            s["by_outcome"] = {o.value: sum(cs.outcome is o for cs in kept) for o in Outcome}
        out.append((kept, s))
    return out


def merge_summaries(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Add up extraction summaries (counts per key, nested dicts added key-wise; the first
    :data:`SKIP_EXAMPLES` examples per skip reason kept)."""
    out: dict[str, Any] = {"files": [], "hosts": 0, "cases": 0, "samples": 0,
                           "by_outcome": {o.value: 0 for o in Outcome}, "skipped": {},
                           "skip_examples": {}, "read_skipped": {}}
    for s in summaries:
        out["files"].extend(s.get("files", []))
        for k in ("hosts", "cases", "samples"):
            out[k] += int(s.get(k, 0))
        for k in ("by_outcome", "skipped", "read_skipped"):
            for r, n in s.get(k, {}).items():
                out[k][r] = out[k].get(r, 0) + int(n)
        for r, ex in s.get("skip_examples", {}).items():
            got = out["skip_examples"].setdefault(r, [])
            got.extend(ex[: max(0, SKIP_EXAMPLES - len(got))])
    return out


def _vehicle_table(data: Any) -> VehicleTable:
    """``data`` of :func:`extract_cases` as a :class:`VehicleTable`."""
    if isinstance(data, VehicleTable):
        return data
    if hasattr(data, "table") and hasattr(data, "starts"):
        return VehicleTable.from_ngsim(data)
    return VehicleTable.from_tracks(list(data))


class _Recording:
    """The columns of one :class:`VehicleTable` as the extraction reads them: ``frame``,
    ``lane`` (int64), ``x`` [m], ``v`` [m/s] (float64) by row, ``key`` the vehicle index of each
    row, ``kfirst`` / ``klast`` the first / last frame and ``length_k`` [m] of each vehicle, and
    the rows in frame order (:meth:`rows_at`)."""

    def __init__(self, vt: VehicleTable) -> None:
        c = vt.columns
        self.vt, self.ids = vt, c["vehicle_id"]
        self.frame = c["frame"].astype(np.int64)
        self.lane = c["lane"].astype(np.int64)
        self.x = c["x"].astype(np.float64)
        self.v = c["v"].astype(np.float64)
        self.key = np.repeat(np.arange(vt.n_vehicles), vt.ends - vt.starts)
        none = vt.n_vehicles == 0
        self.kfirst = np.zeros(0, np.int64) if none else self.frame[vt.starts]
        self.klast = np.zeros(0, np.int64) if none else self.frame[vt.ends - 1]
        self.length_k = np.zeros(0) if none else c["length"][vt.starts].astype(np.float64)
        self.by_frame = np.argsort(self.frame, kind="stable")
        self.frame_sorted = self.frame[self.by_frame]

    def rows_at(self, f0: int, f1: int) -> NDArray[np.int64]:
        """Rows of frames ``f0..f1`` (inclusive), in frame order."""
        a, b = np.searchsorted(self.frame_sorted, [f0, f1 + 1])
        return self.by_frame[a:b]

    def row_of(self, k: int, f: int) -> int:
        """Row of vehicle ``k`` at frame ``f`` (within its track)."""
        return int(self.vt.starts[k] + (f - self.kfirst[k]))

    def x_of(self, k: int, f0: int, f1: int) -> NDArray[np.float64]:
        """``x`` of vehicle ``k`` over frames ``f0..f1`` [m]."""
        return self.x[self.row_of(k, f0) : self.row_of(k, f1) + 1]

    def vehicle_id(self, k: int) -> int:
        return int(self.ids[self.vt.starts[k]])


def _merging_hosts(rec: _Recording, ramp: Sequence[int], merge: int, *, require_ramp_entry: bool
                   ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(hosts, rows)``: the vehicles that change from a ramp lane into the merge lane and the
    row of each one's first such change (hosts that start off the ramp dropped if
    ``require_ramp_entry``)."""
    key, lane = rec.key, rec.lane
    in_ramp = np.isin(lane, ramp)
    same = np.r_[key[1:] == key[:-1], False]
    trans = np.flatnonzero(same & in_ramp & np.r_[lane[1:] == merge, False]) + 1
    hk, first_idx = np.unique(key[trans], return_index=True)
    merge_rows = trans[first_idx]
    if require_ramp_entry:
        keep = in_ramp[rec.vt.starts[hk]]
        hk, merge_rows = hk[keep], merge_rows[keep]
    return hk, merge_rows


def _merge_window(rec: _Recording, h: int, m: int, *, look: int, merge: int
                  ) -> tuple[NDArray[np.int64], int, NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """The dense window (frames ``f0..m``, ``f0`` at most ``look`` frames before the merge frame
    ``m``) of host ``h`` and the merge-lane vehicles at ``m``: ``(cols, f0, x, v, lane)`` with
    ``cols (N,)`` the vehicle indices (host first) and ``(S, N)`` arrays (NaN / 0 outside a
    vehicle's track)."""
    f0 = max(int(rec.kfirst[h]), m - look)
    at = rec.rows_at(m, m)
    at = at[(rec.lane[at] == merge) & (rec.key[at] != h)]
    cols_k = np.r_[h, rec.key[at]].astype(np.int64)
    S, N = m - f0 + 1, cols_k.shape[0]
    X, Vw, Lw = np.full((S, N), np.nan), np.zeros((S, N)), np.zeros((S, N), np.int64)
    for j, k in enumerate(cols_k.tolist()):
        a0, a1 = max(f0, int(rec.kfirst[k])), min(m, int(rec.klast[k]))
        if a0 > a1:
            continue
        sl = slice(rec.row_of(k, a0), rec.row_of(k, a1) + 1)
        X[a0 - f0 : a1 - f0 + 1, j] = rec.x[sl]
        Vw[a0 - f0 : a1 - f0 + 1, j] = rec.v[sl]
        Lw[a0 - f0 : a1 - f0 + 1, j] = rec.lane[sl]
    return cols_k, f0, X, Vw, Lw


def _case_span(rec: _Recording, trio: tuple[int, int, int], m: int, f0: int, roles: Any,
               cfg: ExtractConfig) -> tuple[int, int, int] | str:
    """``(first, last, interaction_start)`` frames of the case of host, target and front
    ``trio`` merging at frame ``m`` (window from ``f0``, roles of :func:`merge_roles`), or the
    skip reason (``short_future``, ``short_history``)."""
    tc = cfg.time
    ks = list(trio)
    r = f0 + roles.window_start
    c0 = int(max(rec.kfirst[ks]))
    istart = max(f0 + roles.interaction_start, c0)
    c1 = int(min(rec.klast[ks]))
    if c1 < m - 1 + tc.horizon_steps:
        return "short_future"
    if max(c0, r) > m - 1:
        return "short_history"
    first = max(c0, min(r, istart - round(cfg.keep_before / tc.dt)))
    last = min(c1, m + round(cfg.keep_after / tc.dt))
    if max(istart, first + tc.history_steps) > m - 1:
        return "short_history"
    return first, last, istart


def _nearby_others(rec: _Recording, trio: tuple[int, int, int], first: int, last: int, *,
                   distance: float, lanes: NDArray[np.int64]) -> NDArray[np.int64]:
    """The vehicles other than ``trio`` within ``distance`` [m] of the host (``trio[0]``) along
    x in one of ``lanes`` at some frame of ``first..last``, ordered by their first frame in the
    case, then vehicle ID (deterministic)."""
    key = rec.key
    rows = rec.rows_at(first, last)
    rows = rows[(key[rows] != trio[0]) & (key[rows] != trio[1]) & (key[rows] != trio[2])]
    host_x = rec.x_of(trio[0], first, last)
    near = (np.abs(rec.x[rows] - host_x[rec.frame[rows] - first]) <= distance) & np.isin(rec.lane[rows], lanes)
    other_keys = np.unique(key[rows[near]])
    okf = np.maximum(rec.kfirst[other_keys], first)
    oid = rec.ids[rec.vt.starts[other_keys]]
    return other_keys[np.lexsort((oid, okf))]


def extract_cases(
    data: Any,
    road: RoadGeometry | None = None,
    config: ExtractConfig | None = None,
    *,
    source: str | None = None,
) -> tuple[list[Case], dict[str, Any]]:
    """Extract merge cases from the vehicles of one recording.

    Args:
        data: :class:`merge_env.data.ngsim.NgsimData`, a :class:`VehicleTable` or a sequence
            of :class:`Track` (one recording: frame numbers shared by all vehicles).
        road: road geometry (lane numbers); default :meth:`RoadGeometry.i80`.
        config: :class:`ExtractConfig`.
        source: provenance for case IDs and ``Case.source`` (default: the file name).

    Returns:
        ``(cases, summary)`` with ``summary`` = ``{"files", "hosts", "cases", "samples",
        "by_outcome": {yield, pass}, "skipped": {reason: n}, "read_skipped": {reason: n}}``.
        Cases come in order of merge frame, then host ID.
    """
    road = road or RoadGeometry.i80()
    cfg = config or ExtractConfig()
    vt = _vehicle_table(data)
    src = source if source is not None else vt.source
    stem = Path(src.split(":")[0]).stem if src else "tracks"
    if ":" in src:
        stem = f"{stem}:{src.rsplit(':', 1)[1]}"
    ramp, merge = cfg.lanes_for(road)
    tc = cfg.time
    summary: dict[str, Any] = {
        "files": [src] if src else [],
        "hosts": 0,
        "cases": 0,
        "samples": 0,
        "by_outcome": {o.value: 0 for o in Outcome},
        "skipped": {},
        "skip_examples": {},
        "read_skipped": dict(vt.read_skipped or {}),
    }
    rec = _Recording(vt)
    if rec.frame.shape[0] == 0:
        return [], summary
    hk, merge_rows = _merging_hosts(rec, ramp, merge, require_ramp_entry=cfg.require_ramp_entry)
    summary["hosts"] = int(hk.shape[0])

    def skip(reason: str, host_id: int, m: int) -> None:
        summary["skipped"][reason] = summary["skipped"].get(reason, 0) + 1
        ex = summary["skip_examples"].setdefault(reason, [])
        if len(ex) < SKIP_EXAMPLES:
            ex.append(f"{stem}/v{host_id}/f{m}")

    rule = cfg.rule()
    look = round(rule.lookback / tc.dt)
    lanes_all = np.array(sorted({*road.lanes, *ramp, merge}), dtype=np.int64)
    # a road that is no preset (a CommonRoad scene's) travels with the cases
    road_meta = {} if road.name in ROAD_PRESETS else road.to_meta()
    found: list[tuple[int, int, Case]] = []
    for h, mr in zip(hk.tolist(), merge_rows.tolist()):
        m = int(rec.frame[mr])
        hid = rec.vehicle_id(h)
        cols_k, f0, X, Vw, Lw = _merge_window(rec, h, m, look=look, merge=merge)
        roles = merge_roles(X, Vw, Lw, rec.length_k[cols_k], 0, m - f0, ramp_lanes=ramp,
                            merge_lane=merge, gore=road.gore, dt=tc.dt, rule=rule)
        if roles.reason is not None:
            skip(roles.reason, hid, m)
            continue
        target, front = int(cols_k[roles.target]), int(cols_k[roles.front])
        span = _case_span(rec, (h, target, front), m, f0, roles, cfg)
        if isinstance(span, str):
            skip(span, hid, m)
            continue
        first, last, istart = span
        other_keys = _nearby_others(rec, (h, target, front), first, last,
                                    distance=cfg.others_distance, lanes=lanes_all)
        try:
            others = tuple(
                vt.track(int(k), max(first, int(rec.kfirst[k])), min(last, int(rec.klast[k])))
                for k in other_keys
            )
            case = Case(
                case_id=f"{stem}/v{hid}/f{m}",
                host=vt.track(h, first, last),
                target=vt.track(target, first, last),
                front=vt.track(front, first, last),
                merge_frame=m,
                interaction_start=istart,
                outcome=roles.outcome,
                others=others,
                dt=tc.dt,
                source=src,
                meta={
                    "host_id": hid,
                    "target_id": rec.vehicle_id(target),
                    "front_id": rec.vehicle_id(front),
                    "road": road.name,
                    **road_meta,
                    "extractor": "merge_env.data.extract/2",
                },
            )
        except ValueError:
            skip("invalid_case", hid, m)
            continue
        found.append((m, hid, case))
    found.sort(key=lambda t: (t[0], t[1]))
    cases = [cs for _, _, cs in found]
    summary["cases"] = len(cases)
    summary["samples"] = int(sum(count_samples(cs, tc) for cs in cases))
    for cs in cases:
        summary["by_outcome"][cs.outcome.value] += 1
    return cases, summary
