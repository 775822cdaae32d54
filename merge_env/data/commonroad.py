"""CommonRoad scenarios: read ramp-merge scenes and extract merge cases (extra ``commonroad``).

Requires ``commonroad-io`` (``pip install mergebench[commonroad]``); it is imported only inside
the functions, so the rest of the package works without it.

**Expected scenes** (like CommonRoad's NGSIM US-101 scenarios, 2020a XML, 0.1 s steps): main
lanes split into several lanelets along the road, an on-ramp lanelet with no left neighbour
that runs (successor) into an auxiliary lanelet beside the rightmost main lane, merges from the
auxiliary lane into the main lane, every vehicle present from the first time step, 3-17 s long.

**Lanelet mapping** (by adjacency and geometry):

* the *auxiliary* lanelet: has a left neighbour (same direction), no right neighbour, and a
  predecessor with no left neighbour (the *on-ramp* lanelet); further on-ramp lanelets upstream
  (predecessors without a left neighbour) and auxiliary lanelets downstream (successors with a
  left and no right neighbour) belong to the same lanes;
* the *merge lane* is the auxiliary lanelet's left neighbour; every main lanelet is numbered by
  the count of same-direction left neighbours to its left (1 = leftmost), so the segments of one
  lane share a number; the auxiliary lanelet gets ``merge + 1`` and the on-ramp ``merge + 2``
  (NGSIM US-101 numbering: 5 main, 6 auxiliary, 7 on-ramp);
* the *road frame*: ``x`` is the arc length along the merge lane's chained centre lines (its
  most upstream lanelet followed by successors), ``y = (merge - 0.5) * lane_width - d``, with
  ``d`` the signed distance to the left of that reference line; the lane width is the merge
  lanelet's mean width. Positions are shifted from the shape centre (CommonRoad) to the front
  centre (NGSIM convention) by half the vehicle length. Speeds are the states' velocities, and
  accelerations the states' where given, else the gradient of the speed.
* Each vehicle's lane per step is the lanelet containing its centre (0 when none).

The road geometry handed to :func:`merge_env.data.extract.extract_cases` has ``gore`` at the
start of the auxiliary lanelets, ``ramp_end`` at the end of the last full-width one and
``taper_end`` at the end of the chain (downstream auxiliary lanelets that narrow are the taper;
:func:`write_commonroad` writes the road's taper as one such lanelet), ``ramp_start`` at the
start of the on-ramp lanelet and the section ending at the end of the reference line; ramp lanes
are the auxiliary and on-ramp lanes. Vehicles with fewer than ``min_frames`` steps are skipped and
counted as ``short_track``.

**Time step**: ``timeStepSize`` is read from the header and must be a positive, finite number
of seconds; tracks keep it (:attr:`CommonRoadData.dt`) and :func:`extract_commonroad`
resamples them to the extraction's time step (0.1 s by default), so cases always have the
benchmark's ``dt`` and correctly scaled speeds and accelerations.

**Bad input**: a file that cannot be used raises :class:`CommonRoadFormatError` with one line
naming the file and the problem: not XML, not ``<commonRoad>``, an unsupported
``commonRoadVersion`` (a 2018b header on a 2020a body is recognised and explained), a bad
``timeStepSize``, an orientation that is not a finite angle within +-1e4 rad (commonroad-io
would loop forever wrapping it, so such a file is rejected in both modes), lanelet bounds
that are not finite polylines, anything commonroad-io rejects.
A bad obstacle is skipped, counted by reason (``non_finite_value`` for NaN / inf positions,
speeds or accelerations, ``bad_dimensions``, ``bad_state``, ``frame_gap``,
``impossible_speed``) and described in :attr:`CommonRoadData.problems` (file, obstacle, time
step); with ``strict`` it raises. A readable scene without a ramp merge raises
:class:`NoRampMergeError`; :func:`extract_commonroad` (and so ``mergebench extract`` on a batch
of scenes) skips it instead and counts it as ``scene_no_ramp_merge`` unless ``strict``.

:func:`write_commonroad` is the small writer used by the tests (and for exporting synthetic
cases): a straight road with the main lanes split into lanelets at the gore and the ramp end
(and between, with ``aux_segments`` > 1), on-ramp lanelet(s) up to the gore and auxiliary
lanelet(s) from the gore to the ramp end.
"""

from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.data.errors import one_line
from merge_env.data.extract import ExtractConfig, VehicleTable, extract_cases
from merge_env.io import atomic_path
from merge_env.road import RoadGeometry
from merge_env.tracks import MAX_SPEED, Case, Track

__all__ = [
    "SUPPORTED_VERSIONS",
    "CommonRoadData",
    "CommonRoadFormatError",
    "LaneMap",
    "NoRampMergeError",
    "extract_commonroad",
    "map_lanelets",
    "read_commonroad",
    "resample_track",
    "write_commonroad",
]


class CommonRoadFormatError(ValueError):
    """A scenario that cannot be read or has no recognisable ramp merge; the message names
    the file and the problem (and the obstacle and time step where there is one)."""


class NoRampMergeError(CommonRoadFormatError):
    """A readable scene without an on-ramp -> auxiliary lanelet pair (not a merge scene)."""


SUPPORTED_VERSIONS: tuple[str, ...] = ("2018b", "2020a")
"""``commonRoadVersion`` values read (as commonroad-io reads them)."""


@dataclass(frozen=True, eq=False)
class CommonRoadData:
    """The vehicles of one CommonRoad scenario in the road frame.

    Attributes:
        file: the source file path.
        tracks: one :class:`Track` per usable obstacle, SI units, frame = time step.
        lane_map: the lanelet mapping.
        skipped: obstacles dropped, by reason (``short_track``, ``non_finite_value``,
            ``bad_dimensions``, ``bad_state``, ``frame_gap``, ``impossible_speed``).
        problems: one message per obstacle dropped for a defect, naming file, obstacle and
            (where there is one) the time step.
        dt: the scenario's ``timeStepSize`` [s].
    """

    file: str
    tracks: list[Track]
    lane_map: LaneMap
    skipped: dict[str, int]
    problems: tuple[str, ...]
    dt: float


def _require_commonroad() -> None:
    try:
        import commonroad  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "reading CommonRoad scenarios needs commonroad-io: pip install 'mergebench[commonroad]'"
        ) from exc


@dataclass(frozen=True)
class LaneMap:
    """Lanelet -> lane mapping of one scenario.

    Attributes:
        lane_of_lanelet: lanelet ID -> NGSIM-style lane number.
        merge_lane: number of the rightmost main lane.
        aux_lane: number of the auxiliary lane (``merge_lane + 1``).
        ramp_lane: number of the on-ramp lane (``merge_lane + 2``).
        reference: ``(P, 2)`` reference polyline (merge-lane centre line, upstream to
            downstream) [m].
        lane_width: mean width of the merge lanelets [m].
        road: road geometry in the road frame (see the module docstring).
    """

    lane_of_lanelet: dict[int, int]
    merge_lane: int
    aux_lane: int
    ramp_lane: int
    reference: NDArray[np.float64]
    lane_width: float
    road: RoadGeometry


def _project(ref: NDArray[np.float64], pts: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                         NDArray[np.float64]]:
    """Arc length along ``ref`` and signed left offset of points ``pts`` ``(N, 2)``."""
    if pts.shape[0] > 4096:  # bound the (N, S, 2) temporaries
        parts = [_project(ref, pts[i : i + 4096]) for i in range(0, pts.shape[0], 4096)]
        return np.concatenate([a for a, _ in parts]), np.concatenate([b for _, b in parts])
    seg0, seg1 = ref[:-1], ref[1:]
    d = seg1 - seg0
    seg_len = np.hypot(d[:, 0], d[:, 1])
    cum = np.r_[0.0, np.cumsum(seg_len)]
    rel = pts[:, None, :] - seg0[None, :, :]  # (N, S, 2)
    t = np.clip((rel * d[None]).sum(-1) / np.maximum(seg_len**2, 1e-12)[None], 0.0, 1.0)
    proj = seg0[None] + t[..., None] * d[None]
    dist2 = ((pts[:, None, :] - proj) ** 2).sum(-1)
    j = np.argmin(dist2, axis=1)
    n = np.arange(pts.shape[0])
    s = cum[j] + t[n, j] * seg_len[j]
    # left offset: z of cross(tangent, p - proj)
    tang = d[j] / np.maximum(seg_len[j], 1e-12)[:, None]
    diff = pts - proj[n, j]
    left = tang[:, 0] * diff[:, 1] - tang[:, 1] * diff[:, 0]
    return s, left


class _Lanelets:
    """A scenario's lanelets by ID with their same-direction neighbours (:meth:`left_of`,
    :meth:`right_of`), upstream / downstream links and the main-lane rank (:meth:`rank`)."""

    def __init__(self, scenario: Any) -> None:
        self.by_id = {ll.lanelet_id: ll for ll in scenario.lanelet_network.lanelets}

    def left_of(self, ll: Any) -> Any:
        if ll.adj_left is not None and ll.adj_left_same_direction:
            return self.by_id.get(ll.adj_left)
        return None

    def right_of(self, ll: Any) -> Any:
        if ll.adj_right is not None and ll.adj_right_same_direction:
            return self.by_id.get(ll.adj_right)
        return None

    def linked(self, ll: Any, link: str) -> list[Any]:
        """The lanelets of ``ll``'s ``link`` (``"predecessor"`` / ``"successor"``) present."""
        return [self.by_id[p] for p in (getattr(ll, link) or []) if p in self.by_id]

    def rank(self, ll: Any) -> int:
        """Lane number of ``ll``: 1 + the lanelets to its left (1: leftmost)."""
        k, cur, seen = 1, ll, {ll.lanelet_id}
        while (nxt := self.left_of(cur)) is not None and nxt.lanelet_id not in seen:
            seen.add(nxt.lanelet_id)
            cur, k = nxt, k + 1
        return k


def _check_bounds(lls: _Lanelets, where: str) -> None:
    """Every lanelet bound a finite polyline of at least two points, else
    :class:`CommonRoadFormatError`."""
    for ll in lls.by_id.values():
        for side in ("left", "center", "right"):
            v = np.asarray(getattr(ll, f"{side}_vertices"), dtype=np.float64)
            if v.ndim != 2 or v.shape[0] < 2 or v.shape[1] != 2 or not np.all(np.isfinite(v)):
                raise CommonRoadFormatError(
                    f"{where}: lanelet {ll.lanelet_id}: {side} bound needs at least two finite "
                    f"points, got {v.tolist()[:4]}")


def _ramp_merge(lls: _Lanelets, where: str) -> tuple[list[Any], list[Any]]:
    """``(ramp_chain, aux_chain)``: the on-ramp's lanelets (upstream first) and the auxiliary
    lane's (the first on-ramp -> auxiliary pair beside a main lane, then downstream), else
    :class:`NoRampMergeError`."""
    aux = []
    for ll in lls.by_id.values():
        if lls.left_of(ll) is None or lls.right_of(ll) is not None:
            continue
        ramps = [p for p in lls.linked(ll, "predecessor") if lls.left_of(p) is None]
        if ramps:
            aux.append((ll, ramps[0]))
    if not aux:
        raise NoRampMergeError(
            f"{where}: no ramp merge found (need an on-ramp lanelet without a left neighbour "
            "whose successor is an auxiliary lanelet right of a main lanelet)"
        )
    aux_ll, ramp_ll = aux[0]
    # the on-ramp may be split too: its upstream lanelets without a left neighbour
    ramp_chain = [ramp_ll]
    while True:
        preds = [p for p in lls.linked(ramp_chain[0], "predecessor")
                 if lls.left_of(p) is None and p not in ramp_chain]
        if not preds:
            break
        ramp_chain.insert(0, preds[0])
    # ... and so may the auxiliary lane: downstream lanelets right of a main lanelet
    aux_chain = [aux_ll]
    while True:
        succ = [q for q in lls.linked(aux_chain[-1], "successor")
                if lls.left_of(q) is not None and lls.right_of(q) is None and q not in aux_chain]
        if not succ:
            break
        aux_chain.append(succ[0])
    return ramp_chain, aux_chain


def _merge_lane_chain(lls: _Lanelets, merge_ll: Any, lane_of: dict[int, int], merge: int) -> list[Any]:
    """The merge lane's lanelets through ``merge_ll``, upstream first (each link followed
    until the lane ends or loops)."""
    chain = [merge_ll]
    for link in ("predecessor", "successor"):
        cur = merge_ll
        while True:
            nxt = [q for q in lls.linked(cur, link) if lane_of.get(q.lanelet_id) == merge]
            if not nxt or nxt[0] in chain:
                break
            cur = nxt[0]
            if link == "predecessor":
                chain.insert(0, cur)
            else:
                chain.append(cur)
    return chain


def _lanelet_widths(ll: Any) -> NDArray[np.float64]:
    """Lanelet width at each vertex [m]."""
    return np.hypot(*(np.asarray(ll.left_vertices) - np.asarray(ll.right_vertices)).T)


def _road_geometry(chain: list[Any], ramp_chain: list[Any], aux_chain: list[Any], merge: int,
                   where: str) -> tuple[NDArray[np.float64], float, RoadGeometry]:
    """``(ref, lane_width, road)``: the reference line along the merge lane's ``chain``, the
    mean lane width [m] and the :class:`RoadGeometry` of the ramp and auxiliary chains on it."""
    pts = [np.asarray(chain[0].center_vertices, dtype=np.float64)]
    for ll in chain[1:]:
        cv = np.asarray(ll.center_vertices, dtype=np.float64)
        pts.append(cv[1:] if np.allclose(cv[0], pts[-1][-1]) else cv)
    ref = np.concatenate(pts)
    w = float(np.mean([float(np.mean(_lanelet_widths(ll))) for ll in chain]))

    def span(ll: Any) -> tuple[float, float]:
        s, _ = _project(ref, np.asarray(ll.center_vertices, dtype=np.float64))
        return float(s.min()), float(s.max())

    r0 = min(span(r)[0] for r in ramp_chain)
    g0 = span(aux_chain[0])[0]
    g1 = max(span(a)[1] for a in aux_chain)
    # a taper: the auxiliary chain's downstream lanelets that narrow below full width; the
    # ramp lane ends (full width) where they begin
    full = [float(np.min(_lanelet_widths(a))) >= _TAPER_FULL_SHARE * w for a in aux_chain]
    n_full = len(full) - full[::-1].index(True) if any(full) else len(full)
    ramp_end = max(span(a)[1] for a in aux_chain[:n_full])
    total = float(np.sum(np.hypot(*np.diff(ref, axis=0).T)))
    try:
        road = RoadGeometry(
            lane_width=w,
            main_lanes=(merge - 1, merge) if merge > 1 else (merge,),
            ramp_lane=merge + 1,
            section_length=max(total, g1),
            ramp_start=min(r0, g0),
            gore=g0,
            ramp_end=ramp_end,
            taper_end=g1,
            name="commonroad",
        )
    except ValueError as exc:
        raise CommonRoadFormatError(f"{where}: unusable ramp geometry ({exc})") from exc
    return ref, w, road


def map_lanelets(scenario: Any, where: str = "<scenario>") -> LaneMap:
    """Map a scenario's lanelets to main lanes, auxiliary lane and on-ramp (see module docs).

    Raises:
        NoRampMergeError: if no on-ramp -> auxiliary lanelet pair beside a main lane is found.
        CommonRoadFormatError: if a lanelet bound is not a finite polyline, or the ramp
            geometry is unusable.
    """
    lls = _Lanelets(scenario)
    _check_bounds(lls, where)
    ramp_chain, aux_chain = _ramp_merge(lls, where)
    merge_ll = lls.left_of(aux_chain[0])
    merge = lls.rank(merge_ll)
    lane_of = {lid: lls.rank(ll) for lid, ll in lls.by_id.items()}
    for a in aux_chain:
        lane_of[a.lanelet_id] = merge + 1
    for r in ramp_chain:
        lane_of[r.lanelet_id] = merge + 2
    chain = _merge_lane_chain(lls, merge_ll, lane_of, merge)
    ref, w, road = _road_geometry(chain, ramp_chain, aux_chain, merge, where)
    return LaneMap(lane_of, merge, merge + 1, merge + 2, ref, w, road)


def _lanes_of_points(scenario: Any, lane_map: LaneMap, xy: NDArray[np.float64]) -> NDArray[np.int16]:
    # imported here: shapely (with the commonroad extra) loads only for CommonRoad scenarios
    import shapely

    lane = np.zeros(xy.shape[0], dtype=np.int16)
    for ll in scenario.lanelet_network.lanelets:
        poly = shapely.Polygon(np.concatenate([np.asarray(ll.left_vertices),
                                               np.asarray(ll.right_vertices)[::-1]]))
        inside = shapely.contains_xy(poly, xy[:, 0], xy[:, 1]) & (lane == 0)
        lane[inside] = lane_map.lane_of_lanelet.get(ll.lanelet_id, 0)
    return lane


def _read_header(p: Path) -> tuple[str, float]:
    """``(commonRoadVersion, timeStepSize)`` from the root element, checked before
    commonroad-io reads the file (whose errors on a bad header name neither the file nor the
    problem). Only the root start tag is parsed."""

    try:
        _, root = next(iter(ET.iterparse(str(p), events=("start",))))
    except (ET.ParseError, StopIteration) as exc:
        raise CommonRoadFormatError(f"{p}: not an XML file ({one_line(exc)})") from None
    if root.tag != "commonRoad":
        raise CommonRoadFormatError(
            f"{p}: not a CommonRoad scenario (root element <{root.tag[:40]}>, expected "
            "<commonRoad>)")
    version = root.get("commonRoadVersion")
    if version not in SUPPORTED_VERSIONS:
        raise CommonRoadFormatError(
            f"{p}: commonRoadVersion {version!r} is not supported (supported: "
            f"{', '.join(SUPPORTED_VERSIONS)})")
    if version == "2018b" and root.get("tags") is None:
        raise CommonRoadFormatError(
            f"{p}: the header says commonRoadVersion 2018b but has no 'tags' attribute, which "
            "every 2018b file has; if the file is in the 2020a layout (a <scenarioTags> "
            'element), set commonRoadVersion="2020a"')
    text = root.get("timeStepSize")
    try:
        dt = float(text) if text is not None else float("nan")
    except ValueError:
        dt = float("nan")
    if not (np.isfinite(dt) and dt > 0):
        raise CommonRoadFormatError(
            f"{p}: timeStepSize must be a positive, finite number of seconds, got {text!r}")
    return version, dt


_MAX_ORIENTATION = 1.0e4
"""Largest orientation magnitude accepted [rad]. commonroad-io wraps an orientation into
[-2 pi, 2 pi] by subtracting 2 pi in a loop while it builds each obstacle, so a huge value
(``1e20``, where subtracting 2 pi changes nothing) never returns; real files stay within a few
turns."""


def _check_orientations(p: Path) -> None:
    """Reject a file with an ``<orientation>`` value that is not a finite number within
    :data:`_MAX_ORIENTATION`, before commonroad-io reads it (streamed, elements cleared as they
    close, so memory stays bounded). Non-numeric text and malformed XML are left for
    commonroad-io to reject."""
    depth = 0  # > 0 inside an <orientation> element
    try:
        for event, elem in ET.iterparse(str(p), events=("start", "end")):
            if elem.tag == "orientation":
                depth += 1 if event == "start" else -1
            if event != "end":
                continue
            if depth > 0 and elem.text is not None and elem.text.strip():
                try:
                    value = float(elem.text)
                except ValueError:
                    value = 0.0
                if not abs(value) <= _MAX_ORIENTATION:  # also catches NaN
                    raise CommonRoadFormatError(
                        f"{p}: orientation {elem.text.strip()[:40]} rad is not a finite angle "
                        f"within +-{_MAX_ORIENTATION:g} rad")
            if depth == 0:
                elem.clear()
    except ET.ParseError:
        return  # malformed XML: commonroad-io's own error names it


_MAX_STEP = 2**31 - 1
"""Largest time step accepted (about 6.8 years at 0.1 s)."""
_TAPER_END_WIDTH = 0.01
"""Width of a written taper lanelet at its downstream end [m] (a lanelet needs some width)."""
_TAPER_FULL_SHARE = 0.95
"""An auxiliary lanelet narrower than this share of the lane width somewhere is a taper."""


class _BadObstacle(Exception):
    """An obstacle that cannot become a track: ``(reason, message)``."""


def _obstacle_arrays(ob: Any, dt: float) -> tuple[NDArray[np.int64], NDArray[np.float64],
                                                  NDArray[np.float64], NDArray[np.float64]]:
    """``(steps, positions (n, 2), speeds, accelerations)`` of one obstacle, checked."""
    states = [ob.initial_state]
    if ob.prediction is not None and hasattr(ob.prediction, "trajectory"):
        states += list(ob.prediction.trajectory.state_list)
    steps = [getattr(s, "time_step", None) for s in states]
    for k in steps:
        if not isinstance(k, (int, np.integer)) or not 0 <= k <= _MAX_STEP:
            raise _BadObstacle("bad_state", f"time step {str(k)[:40]} is not an exact integer "
                                            f"in 0..{_MAX_STEP}")
    try:
        pos = np.array([np.asarray(s.position, dtype=np.float64).reshape(2) for s in states])
        vel = np.array([float(getattr(s, "velocity", 0.0) or 0.0) for s in states])
        acc_list = [getattr(s, "acceleration", None) for s in states]
        acc = (np.array([float(a) for a in acc_list]) if all(a is not None for a in acc_list)
               else None)
    except (TypeError, ValueError, OverflowError) as exc:
        raise _BadObstacle("bad_state", f"state is not a point with exact values "
                                        f"({one_line(exc)})") from None
    step = np.asarray(steps, dtype=np.int64)
    for name, arr in (("position", pos), ("velocity", vel), ("acceleration", acc)):
        if arr is not None and not np.all(np.isfinite(arr)):
            i = int(np.flatnonzero((~np.isfinite(arr.reshape(arr.shape[0], -1))).any(1))[0])
            raise _BadObstacle("non_finite_value", f"time step {int(step[i])}: non-finite "
                                                   f"{name} {arr[i].tolist()}")
    if acc is None:
        acc = np.gradient(vel, dt) if vel.shape[0] > 1 else np.zeros_like(vel)
    return step, pos, vel, acc


def read_commonroad(
    path: str | os.PathLike[str], *, min_frames: int = 5, strict: bool = False
) -> CommonRoadData:
    """Read a CommonRoad XML scenario into road-frame vehicle tracks.

    Args:
        path: a CommonRoad 2020a (or 2018b) XML file.
        min_frames: vehicles with fewer time steps are skipped (``short_track``).
        strict: raise :class:`CommonRoadFormatError` for a bad obstacle instead of skipping
            it.

    Returns:
        :class:`CommonRoadData`: tracks in SI units in the road frame at the scenario's own
        time step (frame = CommonRoad time step), the lanelet mapping, obstacles skipped by
        reason and described one per line, the time step.

    Raises:
        FileNotFoundError: if the file does not exist.
        NoRampMergeError: if the scene has no ramp merge (see :func:`map_lanelets`).
        CommonRoadFormatError: if the file cannot be parsed, its ``timeStepSize`` is not a
            positive finite number, or (``strict``) an obstacle is unusable.
    """
    _require_commonroad()
    # imported here: the optional commonroad extra, needed only for CommonRoad scenarios
    from commonroad.common.file_reader import CommonRoadFileReader

    p = Path(path)
    if p.is_dir():
        raise CommonRoadFormatError(f"{p}: is a directory, not a CommonRoad scenario")
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such CommonRoad file")
    _, dt = _read_header(p)
    _check_orientations(p)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario, _ = CommonRoadFileReader(filename_2020a=str(p)).open()
    except Exception as exc:
        raise CommonRoadFormatError(
            f"{p}: not a readable CommonRoad scenario ({one_line(exc)})") from None
    try:
        lane_map = map_lanelets(scenario, str(p))
    except CommonRoadFormatError:
        raise
    except Exception as exc:  # lanelets commonroad-io accepted but no geometry can use
        raise CommonRoadFormatError(
            f"{p}: unusable lanelet network ({one_line(exc)})") from None
    skipped: dict[str, int] = {}
    problems: list[str] = []

    def skip(reason: str, ob_id: int, msg: str) -> None:
        text = f"{p}: obstacle {ob_id}: {msg}"
        if strict:
            raise CommonRoadFormatError(text)
        skipped[reason] = skipped.get(reason, 0) + 1
        problems.append(text)

    tracks: list[Track] = []
    per: list[tuple[int, NDArray[np.int64], NDArray[np.float64], NDArray[np.float64],
                    NDArray[np.float64], float, float, int]] = []
    for ob in scenario.dynamic_obstacles:
        oid = int(ob.obstacle_id)
        try:
            steps, pos, vel, acc = _obstacle_arrays(ob, dt)
        except _BadObstacle as exc:
            skip(exc.args[0], oid, exc.args[1])
            continue
        if steps.shape[0] < min_frames:
            skipped["short_track"] = skipped.get("short_track", 0) + 1
            continue
        shape = ob.obstacle_shape
        length = float(getattr(shape, "length", 4.5))
        width = float(getattr(shape, "width", 1.8))
        if not (np.isfinite(length) and np.isfinite(width) and length > 0 and width > 0):
            skip("bad_dimensions", oid, f"shape {length} x {width} m is not a positive size")
            continue
        if np.any(np.diff(steps) != 1):
            skip("frame_gap", oid, f"time steps not consecutive from {int(steps[0])}")
            continue
        if np.any(np.abs(vel) > MAX_SPEED):
            i = int(np.flatnonzero(np.abs(vel) > MAX_SPEED)[0])
            skip("impossible_speed", oid, f"time step {int(steps[i])}: speed {vel[i]:.1f} m/s "
                 f"(allowed 0..{MAX_SPEED})")
            continue
        kind = str(ob.obstacle_type).lower()
        cls = 3 if "truck" in kind or "bus" in kind else (1 if "motorcycle" in kind else 2)
        per.append((oid, steps, pos, np.abs(vel), acc, length, width, cls))
    if per:
        allpos = np.concatenate([q[2] for q in per])
        s, left = _project(lane_map.reference, allpos)
        lanes = _lanes_of_points(scenario, lane_map, allpos)
        i = 0
        for vid, steps, _pos, vel, acc, length, width, cls in per:
            n = steps.shape[0]
            sl = slice(i, i + n)
            i += n
            x = s[sl] + length / 2.0
            y = (lane_map.merge_lane - 0.5) * lane_map.lane_width - left[sl]
            tracks.append(Track(vid, steps, x, y, vel, acc, lanes[sl], length, width, cls))
    return CommonRoadData(str(p), tracks, lane_map, skipped, tuple(problems), dt)


def resample_track(track: Track, dt_in: float, dt_out: float) -> Track | None:
    """A track recorded every ``dt_in`` seconds (frame ``k`` at ``k * dt_in``) on the grid of
    ``dt_out``: frames ``j`` with ``j * dt_out`` inside the track's time span; positions,
    speeds and accelerations linearly interpolated, the lane taken from the nearest sample.

    Returns:
        The resampled track, or None if no grid time falls inside its span.
    """
    t = track.frames * dt_in
    j0 = int(np.ceil(t[0] / dt_out - 1e-9))
    j1 = int(np.floor(t[-1] / dt_out + 1e-9))
    if j1 < j0:
        return None
    j = np.arange(j0, j1 + 1, dtype=np.int64)
    tj = np.clip(j * dt_out, t[0], t[-1])
    near = np.clip(np.rint((tj - t[0]) / dt_in).astype(np.int64), 0, track.n_frames - 1)

    def at(a: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.interp(tj, t, a)

    return Track(track.vehicle_id, j, at(track.x), at(track.y), at(track.v), at(track.a),
                 track.lane[near], track.length, track.width, track.vehicle_class)


def extract_commonroad(
    path: str | os.PathLike[str], config: ExtractConfig | None = None, *, min_frames: int = 5,
    strict: bool = False,
) -> tuple[list[Case], dict[str, Any]]:
    """Read a CommonRoad scenario and extract its merge cases (as for NGSIM).

    The extraction uses the scenario's own road geometry (:class:`LaneMap`) with the auxiliary
    and on-ramp lanes as ramp lanes unless ``config`` names others. A scenario whose
    ``timeStepSize`` differs from ``config.time.dt`` is resampled to it
    (:func:`resample_track`), so cases always have the benchmark's time step.

    A scene without a ramp merge (:class:`NoRampMergeError`) gives no cases and is counted
    under ``read_skipped`` as ``scene_no_ramp_merge`` with its message in ``problems``, so a
    batch of scenes goes on; with ``strict`` it raises.

    Returns:
        ``(cases, summary)`` as :func:`merge_env.data.extract.extract_cases`, with reader skips
        (``short_track``, ``non_finite_value``, ...) under ``read_skipped`` and one message per
        skipped obstacle or scene under ``problems``.
    """
    cfg = config or ExtractConfig()
    try:
        data = read_commonroad(path, min_frames=min_frames, strict=strict)
    except NoRampMergeError as exc:
        if strict:
            raise
        empty = VehicleTable.from_tracks([], source=str(path))
        _, summary = extract_cases(VehicleTable(empty.columns, empty.starts, empty.ends,
                                                empty.source, {"scene_no_ramp_merge": 1}),
                                   None, cfg)
        summary["problems"] = [str(exc)]
        return [], summary
    lane_map = data.lane_map
    if cfg.ramp_lanes is None:
        cfg = replace(cfg, ramp_lanes=(lane_map.aux_lane, lane_map.ramp_lane),
                      merge_lane=lane_map.merge_lane)
    tracks, skipped = data.tracks, dict(data.skipped)
    dt_out = cfg.time.dt
    if abs(data.dt - dt_out) > 1e-9 * dt_out:
        tracks = []
        for tr in data.tracks:
            r = resample_track(tr, data.dt, dt_out)
            if r is None or r.n_frames < min_frames:
                skipped["short_track"] = skipped.get("short_track", 0) + 1
            else:
                tracks.append(r)
    vt = VehicleTable.from_tracks(tracks, source=str(path))
    vt = VehicleTable(vt.columns, vt.starts, vt.ends, vt.source, skipped)
    cases, summary = extract_cases(vt, lane_map.road, cfg)
    summary["problems"] = list(data.problems)
    return cases, summary


# ----------------------------------------------------------------------------- writer
def write_commonroad(
    data: Case | Sequence[Track],
    path: str | os.PathLike[str],
    road: RoadGeometry | None = None,
    *,
    dt: float = 0.1,
    upstream: float = 0.0,
    id_offset: int = 100,
    all_lanes: bool = True,
    aux_segments: int = 1,
    ramp_segments: int = 1,
) -> Path:
    """Write a case (or tracks sharing frame numbers) as a CommonRoad 2020a XML scenario.

    The road is straight along the CommonRoad x axis, lane ``k`` occupying
    ``-k*w <= y < -(k-1)*w`` (CommonRoad's y points left, the road frame's y right). Main lanes
    ``1 .. road.merge_lane`` (only ``road.main_lanes`` with ``all_lanes=False``; the reader
    numbers lanes from the leftmost lanelet, so leaving lanes out renumbers them) are split
    into lanelets at ``gore``, ``ramp_end`` and ``aux_segments - 1`` points between; the ramp
    lane becomes ``ramp_segments`` on-ramp lanelets from ``upstream`` to ``gore`` (no
    neighbours) followed by ``aux_segments`` auxiliary lanelets from ``gore`` to ``ramp_end``
    right of the merge lane and, where the road has a taper, one lanelet from ``ramp_end`` to
    ``taper_end`` narrowing linearly to almost nothing (main lanes are split there too). Vehicles become
    dynamic obstacles (rectangles) whose centre is the front centre minus half the length, with
    obstacle ID ``vehicle_id + id_offset`` (CommonRoad IDs are shared with the lanelets, which
    are numbered from 1); time step = frame - first frame. The file is written atomically.

    Returns:
        The path written.
    """
    _require_commonroad()
    # imported here: the optional commonroad extra, needed only for CommonRoad scenarios
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.scenario.scenario import Scenario, ScenarioID

    road = road or RoadGeometry.i80()
    tracks = list(data.roles + data.others) if isinstance(data, Case) else list(data)
    if not tracks:
        raise ValueError(f"write_commonroad({path}): nothing to write")
    if aux_segments < 1 or ramp_segments < 1:
        raise ValueError("write_commonroad: aux_segments and ramp_segments must be >= 1")
    scenario = Scenario(dt=dt, scenario_id=ScenarioID(country_id="USA", map_name="Merge",
                                                      map_id=1))
    for ll in _road_lanelets(road, upstream=upstream, all_lanes=all_lanes, aux_segments=aux_segments,
                             ramp_segments=ramp_segments):
        scenario.lanelet_network.add_lanelet(ll)
    for obstacle in _dynamic_obstacles(tracks, id_offset=id_offset):
        scenario.add_objects(obstacle)
    p = Path(path)
    writer = CommonRoadFileWriter(scenario, PlanningProblemSet(), author="mergebench",
                                  affiliation="mergebench", source="mergebench synthetic",
                                  tags=set(), decimal_precision=4, file_format=FileFormat.XML)
    with atomic_path(p, suffix=".xml") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        writer.write_to_file(str(tmp), OverwriteExistingFile.ALWAYS)
    return p


def _road_lanelets(road: RoadGeometry, *, upstream: float, all_lanes: bool, aux_segments: int,
                   ramp_segments: int) -> list[Any]:
    """The CommonRoad lanelets of ``road`` (:func:`write_commonroad` describes the layout and
    the arguments)."""
    # imported here: the optional commonroad extra, needed only for CommonRoad scenarios
    from commonroad.common.common_lanelet import LaneletType
    from commonroad.scenario.lanelet import Lanelet

    w = road.lane_width
    aux_cuts = np.linspace(road.gore, road.ramp_end, aux_segments + 1).tolist()
    # the taper (the ramp lane narrowing from ramp_end to taper_end) is one more lanelet
    taper = road.ramp_end < road.taper_end < road.section_length
    cuts = [upstream, *aux_cuts, *([road.taper_end] if taper else []), road.section_length]
    n_seg = len(cuts) - 1  # main-lane segments; segments 1..aux_segments (+ taper) beside the aux lane
    ramp_cuts = np.linspace(upstream, road.gore, ramp_segments + 1).tolist()
    ids: dict[tuple[int, int], int] = {}

    def lid(lane: int, seg: int) -> int:
        if (lane, seg) not in ids:
            ids[(lane, seg)] = len(ids) + 1
        return ids[(lane, seg)]

    def make(lane: int, seg: int, x0: float, x1: float, *, left: int | None, right: int | None,
             pred: list[int], succ: list[int], kind: Any = LaneletType.MAIN_CARRIAGE_WAY,
             narrowing: bool = False) -> Any:
        xs = np.linspace(x0, x1, 6)
        yl = np.full_like(xs, -(lane - 1) * w)
        # a narrowing lanelet's right edge runs linearly to (almost) its left edge, as the ramp
        # lane's in RoadGeometry.ramp_width
        width = w * np.maximum(np.linspace(1.0, 0.0, 6), _TAPER_END_WIDTH / w) if narrowing else w
        yr = yl - width
        return Lanelet(
            np.stack([xs, yl], 1), np.stack([xs, (yl + yr) / 2], 1), np.stack([xs, yr], 1),
            lid(lane, seg), predecessor=pred, successor=succ,
            adjacent_left=left, adjacent_left_same_direction=True if left is not None else None,
            adjacent_right=right,
            adjacent_right_same_direction=True if right is not None else None,
            lanelet_type={LaneletType.HIGHWAY, kind},
        )

    mains = list(range(1, road.merge_lane + 1)) if all_lanes else list(road.main_lanes)
    ramp = road.ramp_lane
    lls = []
    aux_seg = range(1, aux_segments + 1 + int(taper))
    for seg in range(n_seg):
        for k in mains:
            left = lid(k - 1, seg) if k - 1 in mains else None
            right = lid(k + 1, seg) if k + 1 in mains else (
                lid(ramp, seg) if (k == road.merge_lane and seg in aux_seg) else None)
            pred = [lid(k, seg - 1)] if seg > 0 else []
            succ = [lid(k, seg + 1)] if seg < n_seg - 1 else []
            lls.append(make(k, seg, cuts[seg], cuts[seg + 1], left=left, right=right,
                            pred=pred, succ=succ))
    for j in range(ramp_segments):  # on-ramp: segment ids -ramp_segments .. -1
        seg = j - ramp_segments
        succ = [lid(ramp, seg + 1)] if seg < -1 else [lid(ramp, 1)]
        lls.append(make(ramp, seg, ramp_cuts[j], ramp_cuts[j + 1], left=None, right=None,
                        pred=[lid(ramp, seg - 1)] if j > 0 else [], succ=succ,
                        kind=LaneletType.ACCESS_RAMP))
    for seg in aux_seg:
        pred = [lid(ramp, seg - 1)] if seg > 1 else [lid(ramp, -1)]
        succ = [lid(ramp, seg + 1)] if seg < aux_seg[-1] else []
        lls.append(make(ramp, seg, cuts[seg], cuts[seg + 1], left=lid(road.merge_lane, seg),
                        right=None, pred=pred, succ=succ, kind=LaneletType.ACCESS_RAMP,
                        narrowing=seg > aux_segments))
    return lls


def _dynamic_obstacles(tracks: list[Track], *, id_offset: int) -> list[Any]:
    """The CommonRoad dynamic obstacles of ``tracks`` (rectangles; :func:`write_commonroad`):
    time step = frame - the tracks' first frame."""
    # imported here: the optional commonroad extra, needed only for CommonRoad scenarios
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.state import InitialState, KSState
    from commonroad.scenario.trajectory import Trajectory

    try:  # commonroad-io >= 2025
        # imported here: the optional commonroad extra, needed only for CommonRoad scenarios
        from commonroad.geometry.obstacle_shapes.rect_obstacle_shape import (
            RectObstacleShape as Rectangle,
        )
    except ImportError:  # pragma: no cover - older commonroad-io
        from commonroad.geometry.shape import Rectangle  # type: ignore[no-redef]

    f0 = min(t.first_frame for t in tracks)
    out = []
    for t in tracks:
        cx = t.x - t.length / 2.0
        cy = -t.y
        steps = t.frames - f0
        states = [
            KSState(time_step=int(s), position=np.array([cx[i], cy[i]]), velocity=float(t.v[i]),
                    orientation=0.0, steering_angle=0.0)
            for i, s in enumerate(steps)
        ]
        init = InitialState(time_step=int(steps[0]), position=np.array([cx[0], cy[0]]),
                            velocity=float(t.v[0]), orientation=0.0, acceleration=float(t.a[0]),
                            yaw_rate=0.0, slip_angle=0.0)
        shape = Rectangle(length=t.length, width=t.width)
        pred = None
        if len(states) > 1:
            pred = TrajectoryPrediction(Trajectory(int(steps[1]), states[1:]), shape)
        otype = {1: ObstacleType.MOTORCYCLE, 3: ObstacleType.TRUCK}.get(t.vehicle_class,
                                                                         ObstacleType.CAR)
        out.append(DynamicObstacle(int(t.vehicle_id) + id_offset, otype, shape, init, pred))
    return out
