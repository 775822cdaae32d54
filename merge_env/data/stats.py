"""Merge statistics of a case set (docs/DESIGN.md section 4b), and their comparison with a reference.

The quantities the merging literature uses to judge a merge model, computed the same way on
simulated cases and on cases extracted from real files. The *merger* is the case's host; the
*merge frame* is the case's ``merge_frame`` (first frame of the host in the target lane). At the
merge frame, among every vehicle of the case (target, front, others) in the target (merge) lane,
the *new leader* is the nearest with its front ahead of the host's front and the *new follower*
the nearest with its front at or behind it. Gaps are bumper to bumper:

* ``accepted_lead_gap_m`` = rear of the new leader - front of the merger; ``accepted_lead_gap_s``
  = that / merger speed.
* ``accepted_lag_gap_m`` = rear of the merger - front of the new follower; ``accepted_lag_gap_s``
  = that / follower speed.
* ``merger_minus_follower_speed``, ``leader_minus_merger_speed``, ``merger_speed`` [m/s].
* ``merge_position``: (merger front - gore) / (ramp end - gore) at the merge frame.
* ``lane_change_duration`` [s]: the run of frames around the merge frame in which the merger's
  lateral speed toward the merge lane exceeds :attr:`StatsConfig.lc_speed` (a lateral-speed
  threshold, the usual definition on trajectory data), from its first to its last frame.
* ``let_by_share``: per case 1 if at least one target-lane vehicle had its front behind the
  merger's front at some frame while the merger was on the ramp past the gore (where it could
  have merged) and is ahead of it at the merge frame, else 0; its ``mean`` is the share.
* per frame while the merger is on the ramp / auxiliary lane, past the ramp start and before the
  merge frame: ``state_speed``, ``state_accel``, ``state_dist_to_ramp_end`` and, for the nearest
  target-lane vehicles behind and ahead (front to front), ``state_lag_dx``, ``state_lag_dv``,
  ``state_lead_dx``, ``state_lead_dv`` with ``dx = x_other - x_merger`` and
  ``dv = v_other - v_merger``.

Time gaps are left out (not counted in ``n``) where the dividing speed is below
:attr:`StatsConfig.min_speed`: a time gap is meaningless for a standing vehicle.

Shares (``let_by_share``, unit ``share``: one 0/1 value per case) are compared as shares: the
difference of the two shares in percentage points with a 95 % binomial (Wald) interval, never by
a median (the median of 0/1 values says nothing). ``stats.json`` is strict JSON: a quantity
without values has ``null`` quantiles.

A *reference* (:func:`load_reference`) is a JSON mapping ``{"source": str, "quantities": {key:
{"p10": .., "p50": .., ...}}, "samples": {key: [..]}}`` (``samples`` optional), e.g. the NGSIM
figures shipped in ``merge_env/data/references/`` or the ``stats`` of a real case set.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.road import RoadGeometry
from merge_env.tracks import Case, road_of_cases

__all__ = [
    "MERGE_KEYS",
    "QUANTILES",
    "REFERENCES",
    "SHARE_Z",
    "STATE_KEYS",
    "STAT_KEYS",
    "UNITS",
    "StatsConfig",
    "approach_frames",
    "approach_neighbours",
    "compare",
    "comparison_table",
    "load_reference",
    "merge_samples",
    "reference_for",
    "share_difference",
    "stats_document",
    "strict_json",
    "summarise",
    "summary",
]

MERGE_KEYS: tuple[str, ...] = (
    "accepted_lead_gap_s",
    "accepted_lead_gap_m",
    "accepted_lag_gap_s",
    "accepted_lag_gap_m",
    "merger_minus_follower_speed",
    "leader_minus_merger_speed",
    "merger_speed",
    "merge_position",
    "lane_change_duration",
    "let_by_share",
)
"""Quantities with one value per case (at the merge frame)."""

STATE_KEYS: tuple[str, ...] = (
    "state_speed",
    "state_accel",
    "state_dist_to_ramp_end",
    "state_lag_dx",
    "state_lag_dv",
    "state_lead_dx",
    "state_lead_dv",
)
"""Quantities with one value per pre-merge frame of the merger on the ramp."""

STAT_KEYS: tuple[str, ...] = MERGE_KEYS + STATE_KEYS
"""Every quantity, in table order."""

QUANTILES: tuple[tuple[str, float], ...] = (
    ("p10", 0.10), ("p25", 0.25), ("p50", 0.50), ("p75", 0.75), ("p90", 0.90),
)
"""Summary quantiles: name and level."""

UNITS: Mapping[str, str] = {
    "accepted_lead_gap_s": "s", "accepted_lead_gap_m": "m", "accepted_lag_gap_s": "s",
    "accepted_lag_gap_m": "m", "merger_minus_follower_speed": "m/s",
    "leader_minus_merger_speed": "m/s", "merger_speed": "m/s", "merge_position": "-",
    "lane_change_duration": "s", "let_by_share": "share", "state_speed": "m/s",
    "state_accel": "m/s^2", "state_dist_to_ramp_end": "m", "state_lag_dx": "m",
    "state_lag_dv": "m/s", "state_lead_dx": "m", "state_lead_dv": "m/s",
}
"""Unit of each quantity."""

REFERENCES: Mapping[str, str] = {"ngsim_i80": "ngsim_i80.json", "ngsim_us101": "ngsim_us101.json"}
"""Shipped references (name -> file in ``merge_env/data/references``)."""

MAX_STATE_SAMPLES = 5000
"""Per-frame quantities keep at most this many samples in a stats document (evenly strided)."""



@dataclass(frozen=True)
class StatsConfig:
    """Definitions behind the statistics (modelling choices of the measurement).

    Attributes:
        min_speed: time gaps are left out where the dividing speed is below this [m/s].
        lc_speed: lateral speed toward the merge lane above which the merger is changing lane
            [m/s] (for ``lane_change_duration``).
    """

    min_speed: float = 0.5
    lc_speed: float = 0.1


def _grid(case: Case) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64],
                                NDArray[np.float64]]:
    """``x, v (V-1, T)`` with NaN where absent, ``lane (V-1, T)`` (0 absent) and ``length (V-1,)``
    of every vehicle but the host, on the case's frames."""
    tracks = (case.target, case.front, *case.others)
    n, f0 = case.n_frames, case.first_frame
    x = np.full((len(tracks), n), np.nan)
    v = np.full((len(tracks), n), np.nan)
    lane = np.zeros((len(tracks), n), dtype=np.int64)
    for i, tr in enumerate(tracks):
        s = slice(tr.first_frame - f0, tr.last_frame - f0 + 1)
        x[i, s], v[i, s], lane[i, s] = tr.x, tr.v, tr.lane
    length = np.array([tr.length for tr in tracks])
    return x, v, lane, length


def approach_frames(case: Case, road: RoadGeometry) -> NDArray[np.int64]:
    """Indices (from the case's first frame) of the frames of the per-frame approach states
    (``state_*`` of :func:`merge_samples`): the merger in the ramp lane, at or past the ramp
    start, before the merge frame."""
    h = case.host
    pre = np.arange(case.n_frames) < case.merge_frame - case.first_frame
    return np.flatnonzero((h.lane == road.ramp_lane) & pre & (h.x >= road.ramp_start))


def approach_neighbours(
    case: Case, road: RoadGeometry, frames: NDArray[np.int64],
    grid: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]] | None = None,
) -> dict[str, tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]:
    """The merger's nearest merge-lane vehicle behind (``"lag"``) and ahead (``"lead"``) at
    ``frames`` (:func:`approach_frames`): per side ``(frames that have one, dx, dv)``, ``dx =
    x_other - x_merger`` [m] front to front and ``dv = v_other - v_merger`` [m/s] (the
    ``state_lag_*`` / ``state_lead_*`` samples of :func:`merge_samples`). ``grid``: the case's
    other vehicles' ``(x, v, lane, length)`` on its frames where the caller has built them
    (:func:`merge_samples` does), else built here."""
    x, v, lane, _ = _grid(case) if grid is None else grid
    h = case.host
    in_ml = lane[:, frames] == road.merge_lane
    dx = x[:, frames] - h.x[None, frames]
    cols = np.arange(frames.size)
    out = {}
    for side, ahead in (("lag", False), ("lead", True)):
        idx = _nearest(dx, in_ml, ahead=ahead)
        has = idx >= 0
        sel = idx[has]
        out[side] = (frames[has], dx[sel, cols[has]], v[:, frames][sel, cols[has]] - h.v[frames][has])
    return out


def _nearest(dx: NDArray[np.float64], ok: NDArray[np.bool_], ahead: bool) -> NDArray[np.int64]:
    """Index per column of the nearest vehicle ahead (``dx > 0``) or behind (``dx <= 0``); -1 if none."""
    sel = ok & ((dx > 0) if ahead else (dx <= 0))
    key = np.where(sel, dx if ahead else -dx, np.inf)
    idx = np.argmin(key, axis=0)
    return np.where(np.isfinite(key[idx, np.arange(key.shape[1])]), idx, -1)


def _lane_change_duration(case: Case, k: int, road: RoadGeometry, lc_speed: float) -> float:
    y = case.host.y
    if y.size < 2:
        return math.nan
    # lateral speed toward the merge lane (y decreases toward lower lane numbers)
    vy = -np.gradient(y, case.dt)
    moving = vy > lc_speed
    if not moving[k]:
        # the host may cross the line at a frame of slow motion; take the nearest moving frame
        near = np.flatnonzero(moving)
        if near.size == 0:
            return math.nan
        k = int(near[np.argmin(np.abs(near - k))])
    lo = k
    while lo > 0 and moving[lo - 1]:
        lo -= 1
    hi = k
    while hi < y.size - 1 and moving[hi + 1]:
        hi += 1
    return (hi - lo) * case.dt


def merge_samples(
    cases: Sequence[Case], road: RoadGeometry | None = None, config: StatsConfig | None = None
) -> dict[str, NDArray[np.float64]]:
    """Raw samples of every quantity of :data:`STAT_KEYS` over ``cases``.

    Args:
        cases: merge cases (simulated or extracted).
        road: geometry of every case; ``None`` takes each case's own
            (:func:`merge_env.tracks.road_of_cases`).
        config: measurement definitions.

    Returns:
        ``{key: (n_key,) float64}``; values that cannot be measured in a case (no new leader,
        a standing vehicle for a time gap, ...) are left out.
    """
    cfg = config or StatsConfig()
    out: dict[str, list[Any]] = {k: [] for k in STAT_KEYS}
    for case in cases:
        rd = road or road_of_cases([case], source=f"case {case.case_id!r}")
        ml = rd.merge_lane
        k = case.merge_frame - case.first_frame
        h = case.host
        x, v, lane, length = _grid(case)
        in_ml = lane == ml
        dx = x - h.x[None, :]  # front to front, (V-1, T)
        # ---- at the merge frame
        lead = _nearest(dx[:, k:k + 1], in_ml[:, k:k + 1], ahead=True)[0]
        lag = _nearest(dx[:, k:k + 1], in_ml[:, k:k + 1], ahead=False)[0]
        vh = float(h.v[k])
        out["merger_speed"].append(vh)
        if lead >= 0:
            gap = float(x[lead, k] - length[lead] - h.x[k])
            out["accepted_lead_gap_m"].append(gap)
            if vh >= cfg.min_speed:
                out["accepted_lead_gap_s"].append(gap / vh)
            out["leader_minus_merger_speed"].append(float(v[lead, k] - vh))
        if lag >= 0:
            gap = float(h.x[k] - h.length - x[lag, k])
            out["accepted_lag_gap_m"].append(gap)
            if v[lag, k] >= cfg.min_speed:
                out["accepted_lag_gap_s"].append(gap / float(v[lag, k]))
            out["merger_minus_follower_speed"].append(float(vh - v[lag, k]))
        out["merge_position"].append(float((h.x[k] - rd.gore) / (rd.ramp_end - rd.gore)))
        lcd = _lane_change_duration(case, k, rd, cfg.lc_speed)
        if math.isfinite(lcd):
            out["lane_change_duration"].append(lcd)
        # ---- let-by: behind the merger's front while it was on the ramp past the gore,
        # ahead of it at the merge frame
        pre = np.arange(case.n_frames) < k
        on_ramp = (h.lane == rd.ramp_lane) & pre
        chance = on_ramp & (h.x >= rd.gore)
        behind_then = np.any(in_ml & (dx <= 0) & chance[None, :], axis=1)
        ahead_now = in_ml[:, k] & (dx[:, k] > 0)
        out["let_by_share"].append(float(np.any(behind_then & ahead_now)))
        # ---- per-frame states on the ramp before the merge frame
        frames = approach_frames(case, rd)
        if frames.size:
            out["state_speed"].append(h.v[frames])
            out["state_accel"].append(h.a[frames])
            out["state_dist_to_ramp_end"].append(rd.ramp_end - h.x[frames])
            for side, (_, n_dx, n_dv) in approach_neighbours(case, rd, frames, (x, v, lane, length)).items():
                out[f"state_{side}_dx"].append(n_dx)
                out[f"state_{side}_dv"].append(n_dv)
    res = {}
    for key, vals in out.items():
        if key in STATE_KEYS:
            res[key] = np.concatenate(vals) if vals else np.zeros(0)
        else:
            res[key] = np.asarray(vals, dtype=np.float64)
    return res


def summarise(values: NDArray[np.float64]) -> dict[str, float | int]:
    """``{p10, p25, p50, p75, p90, mean, n}`` of ``values`` (NaN summaries when empty)."""
    vals = np.asarray(values, dtype=np.float64)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return {**{name: math.nan for name, _ in QUANTILES}, "mean": math.nan, "n": 0}
    qs = np.quantile(vals, [q for _, q in QUANTILES])
    return {**{name: float(q) for (name, _), q in zip(QUANTILES, qs)}, "mean": float(vals.mean()),
            "n": int(vals.size)}


def summary(samples: Mapping[str, NDArray[np.float64]]) -> dict[str, dict[str, float | int]]:
    """:func:`summarise` of every quantity of ``samples`` (as from :func:`merge_samples`)."""
    return {k: summarise(samples[k]) for k in STAT_KEYS if k in samples}


REFERENCE_MAX_ABS = 1e12
"""Largest magnitude of a number in a reference (speeds, gaps, positions and counts)."""


def _finite_number(val: Any) -> bool:
    """A JSON number (not a bool) at most :data:`REFERENCE_MAX_ABS` in size, or NaN (what older
    stats.json files hold for a quantity without data; :func:`summarise` now writes null); not
    infinite."""
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        return False
    if isinstance(val, int):  # compared as an int: 10**400 has no float
        return abs(val) <= REFERENCE_MAX_ABS
    return math.isnan(val) or abs(val) <= REFERENCE_MAX_ABS


def load_reference(path_or_name: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a reference: a shipped name (``ngsim_i80``, ``ngsim_us101``) or a JSON file.

    The file may be a reference (``{"source", "quantities", "samples"?}``) or the ``stats.json``
    that ``mergebench stats`` writes (whose ``quantities`` and ``samples`` are used).

    Raises:
        ValueError: naming the file and the problem when it is not a valid reference.
    """
    key = str(path_or_name)
    if key in REFERENCES:
        text = resources.files("merge_env.data").joinpath("references", REFERENCES[key]).read_text()
        where = f"reference {key}"
    else:
        p = Path(path_or_name)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such reference file (or shipped name {sorted(REFERENCES)})")
        text, where = p.read_text(encoding="utf-8"), str(p)
    try:
        ref = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except RecursionError:
        raise ValueError(f"{where}: JSON nested too deeply for a reference") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ValueError(f"{where}: not a valid reference ({str(exc)[:100]})") from None
    if not isinstance(ref, dict) or not isinstance(ref.get("quantities"), dict):
        raise ValueError(f"{where}: needs a 'quantities' mapping of key -> quantiles")
    for k, q in ref["quantities"].items():
        if k not in STAT_KEYS:
            raise ValueError(f"{where}: quantities.{k}: unknown quantity; known: {list(STAT_KEYS)}")
        if not isinstance(q, dict) or not all(
            val is None or _finite_number(val) for name, val in q.items() if name != "note"
        ):
            raise ValueError(f"{where}: quantities.{k}: must map p10..p90/mean/n to numbers "
                             f"(at most {REFERENCE_MAX_ABS:g} in magnitude, or null where the "
                             "quantity has no values)")
    samples = ref.get("samples") or {}
    if not isinstance(samples, dict):
        raise ValueError(f"{where}: samples: must map key -> list of numbers")
    for k, v in samples.items():
        if k not in STAT_KEYS:
            raise ValueError(f"{where}: samples.{k}: unknown quantity; known: {list(STAT_KEYS)}")
        if not isinstance(v, list) or not all(x is None or _finite_number(x) for x in v):
            raise ValueError(f"{where}: samples.{k}: must be a list of numbers (null, or at most "
                             f"{REFERENCE_MAX_ABS:g} in magnitude)")
    ref["samples"] = {k: np.asarray([math.nan if x is None else x for x in v], dtype=np.float64)
                      for k, v in samples.items()}
    # null (strict JSON for "no values") is NaN in memory, as summarise computes it
    ref["quantities"] = {k: {n: math.nan if v is None else v for n, v in q.items()}
                         for k, q in ref["quantities"].items()}
    ref.setdefault("source", where)
    return ref


SHARE_Z = 1.959964
"""Normal quantile of the 95 % binomial interval of a share difference."""


def share_difference(share: float, n: int, ref_share: float, ref_n: int | None) -> dict[str, Any]:
    """A share against a reference share, in percentage points, with a 95 % Wald interval
    (binomial variances of both shares; the reference's only when its ``n`` is known).

    Returns:
        ``{"share", "reference_share", "share_diff_points", "share_diff_ci_points": [lo, hi]}``.
    """
    var = share * (1.0 - share) / max(n, 1)
    if ref_n:
        var += ref_share * (1.0 - ref_share) / ref_n
    d = 100.0 * (share - ref_share)
    half = 100.0 * SHARE_Z * math.sqrt(var)
    return {"share": share, "reference_share": ref_share, "share_diff_points": d,
            "share_diff_ci_points": [d - half, d + half]}


def compare(
    stats: Mapping[str, Mapping[str, float]],
    reference: Mapping[str, Any],
    samples: Mapping[str, NDArray[np.float64]] | None = None,
) -> dict[str, dict[str, Any]]:
    """Row-wise comparison with a reference, for the quantities the reference has a median of
    (shares: a mean).

    Returns:
        ``{key: {"reference_p50", "ratio_of_medians", "median_diff", "wasserstein_iqr"}}``;
        ``wasserstein_iqr`` (the 1-D Wasserstein distance between the two sample sets, both
        restricted to the reference's p25..p75 range, scipy.stats.wasserstein_distance) only
        where the reference holds samples of the key. Shares (unit ``share``) get
        :func:`share_difference` instead.
    """
    # imported here: this part of scipy loads only where it is used
    from scipy.stats import wasserstein_distance

    out: dict[str, dict[str, Any]] = {}
    ref_q = reference.get("quantities", {})
    ref_s = reference.get("samples", {})
    for key, q in ref_q.items():
        if key not in stats:
            continue
        if UNITS[key] == "share":
            share, n = stats[key].get("mean"), stats[key].get("n", 0)
            rshare = q.get("mean")
            if _finite(share) and _finite(rshare) and n:
                out[key] = share_difference(float(share), int(n), float(rshare),
                                            int(q["n"]) if _finite(q.get("n")) else None)
            continue
        if not (_finite(q.get("p50")) and _finite(stats[key].get("p50"))):
            continue
        med, rmed = float(stats[key]["p50"]), float(q["p50"])
        row = {
            "reference_p50": rmed,
            "ratio_of_medians": med / rmed if rmed != 0 else math.nan,
            "median_diff": med - rmed,
        }
        if samples is not None and key in ref_s and key in samples and len(ref_s[key]):
            r = np.asarray(ref_s[key], dtype=np.float64)
            r = r[np.isfinite(r)]
            lo, hi = np.quantile(r, [0.25, 0.75]) if r.size else (math.nan, math.nan)
            a = np.asarray(samples[key])
            a = a[(a >= lo) & (a <= hi)]
            b = r[(r >= lo) & (r <= hi)]
            row["wasserstein_iqr"] = float(wasserstein_distance(a, b)) if a.size and b.size else math.nan
        out[key] = row
    return out


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def strict_json(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by ``None`` (JSON ``null``), so it dumps as
    strict JSON (``allow_nan=False``)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def _f(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def comparison_table(
    stats: Mapping[str, Mapping[str, float]],
    comparison: Mapping[str, Mapping[str, float]] | None = None,
    reference: Mapping[str, Any] | None = None,
) -> str:
    """Markdown table: one row per quantity, its quantiles, and the reference columns if given."""
    head = ["quantity", "unit", "p10", "p25", "p50", "p75", "p90", "mean", "n"]
    if comparison is not None:
        head += ["ref p10", "ref p50", "ref p90", "ratio p50", "diff p50", "W1 (ref IQR)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    ref_q = (reference or {}).get("quantities", {})
    for key in STAT_KEYS:
        if key not in stats:
            continue
        s = stats[key]
        cells = [key, UNITS[key], *(_f(s[name]) for name, _ in QUANTILES), _f(s["mean"]), _f(s["n"])]
        if comparison is not None:
            c = comparison.get(key, {})
            rq = ref_q.get(key, {})
            if UNITS[key] == "share":  # a share against a share, never by its median
                d = c.get("share_diff_points")
                lo, hi = c.get("share_diff_ci_points") or (None, None)
                diff = "-" if d is None else (
                    f"{d:+.1f} pts [{lo:+.1f}, {hi:+.1f}]" if _finite(lo) else f"{d:+.1f} pts")
                ref_share = f"share {_f(rq['mean'])}" if _finite(rq.get("mean")) else "-"
                cells += ["-", ref_share, "-", "-", diff, "-"]
            else:
                cells += [_f(rq.get("p10")), _f(rq.get("p50")), _f(rq.get("p90")),
                          _f(c.get("ratio_of_medians")), _f(c.get("median_diff")),
                          _f(c.get("wasserstein_iqr"))]
        lines.append("| " + " | ".join(cells) + " |")
    caption = ""
    if reference is not None:
        caption = (f"\nReference: {reference.get('source', '?')}. Shares: the reference's share "
                   "and the difference in percentage points (95 % binomial interval).\n")
    return "\n".join(lines) + "\n" + caption


def stats_document(
    cases: Sequence[Case],
    source: str,
    reference: Mapping[str, Any] | None = None,
    road: RoadGeometry | None = None,
) -> dict[str, Any]:
    """The ``stats.json`` mapping of ``cases`` (what ``mergebench stats`` writes).

    Returns:
        ``{"source", "n_cases", "quantities": summary, "samples": {key: list}}`` (per-frame keys
        strided to at most :data:`MAX_STATE_SAMPLES` values, rounded to 4 decimals) and, with a
        reference, ``"reference"`` (its source) and ``"comparison"`` (:func:`compare`). The
        mapping is itself a valid reference for :func:`load_reference`, and strict JSON
        (:func:`strict_json`: ``None`` where a quantity has no values).
    """
    samples = merge_samples(cases, road=road)
    summ = summary(samples)
    doc: dict[str, Any] = {
        "source": source,
        "n_cases": len(cases),
        "quantities": summ,
        "samples": {
            k: [round(float(x), 4) for x in
                (v[:: max(1, -(-v.size // MAX_STATE_SAMPLES))] if k in STATE_KEYS else v)]
            for k, v in samples.items()
        },
    }
    if reference is not None:
        doc["reference"] = reference.get("source", "")
        doc["comparison"] = compare(summ, reference, samples)
    return strict_json(doc)


def reference_for(road_name: str) -> str | None:
    """Name of the shipped reference of a road (``i80`` -> ``ngsim_i80``), or None."""
    name = f"ngsim_{road_name}"
    return name if name in REFERENCES else None
