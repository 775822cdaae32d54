"""Vehicle tracks and merge cases: the recorded (or simulated) material of the benchmark.

A :class:`Track` is one vehicle over a contiguous run of frames, in SI units and the road frame
(see :mod:`merge_env.road`). A :class:`Case` is one merge interaction (docs/DESIGN.md section 3): the
host (merging vehicle), the target (main-lane vehicle it interacts with), the target's front
vehicle, other nearby vehicles, the merge frame, the outcome and provenance.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.checks import check_finite, check_positive, check_shape
from merge_env.config import Outcome
from merge_env.road import ROAD_PRESETS, RoadGeometry

__all__ = ["MAX_SPEED", "Case", "Track", "road_of_cases", "roads_of_cases"]

MAX_SPEED = 60.0
"""Speed above which a recorded value is rejected as impossible [m/s] (216 km/h)."""

_TRACK_ARRAYS = ("frames", "x", "y", "v", "a", "lane")


def _as(arr: Any, dtype: Any) -> NDArray[Any]:
    out = np.array(arr, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Track:
    """One vehicle over a contiguous run of frames.

    Attributes:
        vehicle_id: identifier of the vehicle within its source (NGSIM Vehicle_ID, or the
            simulator's vehicle index).
        frames: ``(T,)`` int64 frame numbers, consecutive (step 1).
        x: ``(T,)`` longitudinal position of the front centre [m].
        y: ``(T,)`` lateral position of the front centre [m].
        v: ``(T,)`` longitudinal speed [m/s], ``0 <= v <= MAX_SPEED``.
        a: ``(T,)`` longitudinal acceleration [m/s^2].
        lane: ``(T,)`` int16 NGSIM lane number per frame (0 = off the modelled lanes).
        length: body length [m].
        width: body width [m].
        vehicle_class: NGSIM v_Class (1 motorcycle, 2 auto, 3 truck).
    """

    vehicle_id: int
    frames: NDArray[np.int64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    v: NDArray[np.float64]
    a: NDArray[np.float64]
    lane: NDArray[np.int16]
    length: float
    width: float
    vehicle_class: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "frames", _as(self.frames, np.int64))
        for name in ("x", "y", "v", "a"):
            object.__setattr__(self, name, _as(getattr(self, name), np.float64))
        object.__setattr__(self, "lane", _as(self.lane, np.int16))
        object.__setattr__(self, "length", float(self.length))
        object.__setattr__(self, "width", float(self.width))
        object.__setattr__(self, "vehicle_id", int(self.vehicle_id))
        object.__setattr__(self, "vehicle_class", int(self.vehicle_class))
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field and the vehicle if the track is inconsistent."""
        who = f"Track(vehicle_id={self.vehicle_id})"
        n = self.frames.shape[0] if self.frames.ndim == 1 else -1
        for name in _TRACK_ARRAYS:
            check_shape(who, name, getattr(self, name), (n,))
        if n == 0:
            raise ValueError(f"{who}.frames: a track needs at least one frame")
        steps = np.diff(self.frames)
        if np.any(steps != 1):
            bad = int(np.flatnonzero(steps != 1)[0])
            raise ValueError(
                f"{who}.frames: must be consecutive and increasing; frame "
                f"{int(self.frames[bad])} is followed by {int(self.frames[bad + 1])}"
            )
        for name in ("x", "y", "v", "a"):
            check_finite(who, name, getattr(self, name), frames=self.frames)
        if np.any(self.v < -1e-9) or np.any(self.v > MAX_SPEED):
            bad = int(np.flatnonzero((self.v < -1e-9) | (self.v > MAX_SPEED))[0])
            raise ValueError(
                f"{who}.v: impossible speed {self.v[bad]:.2f} m/s at frame "
                f"{int(self.frames[bad])} (allowed 0..{MAX_SPEED})"
            )
        for name in ("length", "width"):
            check_positive(who, name, getattr(self, name), "m")

    # ------------------------------------------------------------------ access
    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.frames.shape[0])

    @property
    def first_frame(self) -> int:
        """First frame of the track."""
        return int(self.frames[0])

    @property
    def last_frame(self) -> int:
        """Last frame of the track."""
        return int(self.frames[-1])

    def covers(self, first: int, last: int) -> bool:
        """Whether the track has every frame in ``[first, last]``."""
        return self.first_frame <= first and last <= self.last_frame

    def index(self, frame: int | NDArray[np.int64]) -> NDArray[np.int64]:
        """Row index of ``frame`` (array-friendly); raises ``KeyError`` outside the track."""
        idx = np.asarray(frame, dtype=np.int64) - self.first_frame
        if np.any(idx < 0) or np.any(idx >= self.n_frames):
            raise KeyError(
                f"vehicle {self.vehicle_id}: frame(s) outside {self.first_frame}..{self.last_frame}"
            )
        return idx

    def window(self, first: int, last: int) -> Track:
        """The sub-track with frames ``first..last`` inclusive."""
        i0, i1 = int(self.index(first)), int(self.index(last)) + 1
        return Track(
            self.vehicle_id,
            self.frames[i0:i1],
            self.x[i0:i1],
            self.y[i0:i1],
            self.v[i0:i1],
            self.a[i0:i1],
            self.lane[i0:i1],
            self.length,
            self.width,
            self.vehicle_class,
        )

    def states(self) -> NDArray[np.float64]:
        """``(T, 4)`` array of ``(x, y, v, a)`` per frame."""
        return np.stack([self.x, self.y, self.v, self.a], axis=-1)

    def equals(self, other: Track, atol: float = 0.0) -> bool:
        """Field-wise equality, positions/speeds within ``atol``."""
        if (
            self.vehicle_id != other.vehicle_id
            or self.n_frames != other.n_frames
            or not np.array_equal(self.frames, other.frames)
            or not np.array_equal(self.lane, other.lane)
            or self.vehicle_class != other.vehicle_class
        ):
            return False
        arrs = ("x", "y", "v", "a")
        return all(
            np.allclose(getattr(self, k), getattr(other, k), atol=atol, rtol=0) for k in arrs
        ) and np.isclose(self.length, other.length, atol=atol) and np.isclose(
            self.width, other.width, atol=atol
        )


@dataclass(frozen=True, eq=False)
class Case:
    """One merge interaction.

    Attributes:
        case_id: unique identifier (e.g. ``"i80-0400-0415/v1234"`` or ``"sim/s42/17"``).
        host: the merging vehicle; covers every frame ``first_frame..last_frame``.
        target: the main-lane vehicle the host interacts with; same coverage as the host.
        front: the target's leader; same coverage as the host.
        others: other nearby vehicles, each over any sub-run of the case's frames.
        merge_frame: first frame the host's reference point is in the merge lane.
        interaction_start: first frame at which the host and target interact; prediction
            samples are taken from here (and not before the history window is full).
        outcome: whether the target yielded (ends behind the host) or passed.
        dt: time between frames [s].
        source: provenance: the source file (NGSIM / CommonRoad) or ``"simulator"``.
        meta: further provenance, e.g. vehicle IDs in the source file, simulator seed and
            preset, driver parameters. Values are str, int, float or bool.
    """

    case_id: str
    host: Track
    target: Track
    front: Track
    merge_frame: int
    interaction_start: int
    outcome: Outcome
    others: tuple[Track, ...] = ()
    dt: float = 0.1
    source: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "outcome", Outcome(self.outcome))
        object.__setattr__(self, "others", tuple(self.others))
        object.__setattr__(self, "merge_frame", int(self.merge_frame))
        object.__setattr__(self, "interaction_start", int(self.interaction_start))
        object.__setattr__(self, "meta", MappingProxyType(dict(self.meta)))
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the case and field if the case is inconsistent."""
        who = f"Case({self.case_id!r})"
        if not isinstance(self.case_id, str) or not self.case_id:
            raise ValueError(f"Case.case_id: must be a non-empty string, got {self.case_id!r}")
        for role in ("host", "target", "front"):
            tr = getattr(self, role)
            if not isinstance(tr, Track):
                raise ValueError(f"{who}.{role}: must be a Track, got {type(tr).__name__}")
        first, last = self.host.first_frame, self.host.last_frame
        for role in ("target", "front"):
            tr = getattr(self, role)
            if tr.first_frame != first or tr.last_frame != last:
                raise ValueError(
                    f"{who}.{role}: must cover the host's frames {first}..{last}, "
                    f"covers {tr.first_frame}..{tr.last_frame}"
                )
        ids = [self.host.vehicle_id, self.target.vehicle_id, self.front.vehicle_id]
        if len(set(ids)) != 3:
            raise ValueError(f"{who}: host, target and front must be distinct vehicles, got {ids}")
        for i, tr in enumerate(self.others):
            if not isinstance(tr, Track):
                raise ValueError(f"{who}.others[{i}]: must be a Track")
            if tr.first_frame < first or tr.last_frame > last:
                raise ValueError(
                    f"{who}.others[{i}] (vehicle {tr.vehicle_id}): frames "
                    f"{tr.first_frame}..{tr.last_frame} outside the case's {first}..{last}"
                )
        if not first <= self.merge_frame <= last:
            raise ValueError(
                f"{who}.merge_frame: {self.merge_frame} outside the case's frames {first}..{last}"
            )
        if not first <= self.interaction_start <= self.merge_frame:
            raise ValueError(
                f"{who}.interaction_start: {self.interaction_start} must lie in "
                f"{first}..merge_frame={self.merge_frame}"
            )
        check_positive(who, "dt", self.dt, "s")

    @property
    def first_frame(self) -> int:
        """First frame of the case (the earliest frame of any track)."""
        return self.host.first_frame

    @property
    def last_frame(self) -> int:
        """Last frame of the case (the latest frame of any track)."""
        return self.host.last_frame

    @property
    def n_frames(self) -> int:
        """Number of frames from first_frame to last_frame inclusive."""
        return self.host.n_frames

    @property
    def roles(self) -> tuple[Track, Track, Track]:
        """``(host, target, front)``, in :class:`merge_env.config.Role` order."""
        return (self.host, self.target, self.front)

    @property
    def vehicles(self) -> tuple[Track, ...]:
        """Every track in vehicle-slot order: host, target, front, then the others."""
        return (self.host, self.target, self.front, *self.others)

    def scene_log(self) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The case as a scene log over the host's frames ``first_frame..last_frame``:
        ``(kin (F, V, 4), present (F, V))``, ``(x, y, v, a)`` of every vehicle of
        :attr:`vehicles` (zeros where a vehicle has no track frame, ``present`` False there)."""
        tracks = self.vehicles
        f0, f1 = self.first_frame, self.last_frame
        kin = np.zeros((f1 - f0 + 1, len(tracks), 4))
        present = np.zeros((f1 - f0 + 1, len(tracks)), bool)
        for i, tr in enumerate(tracks):
            lo, hi = max(tr.first_frame, f0), min(tr.last_frame, f1)
            if hi < lo:
                continue
            kin[lo - f0 : hi - f0 + 1, i] = tr.states()[tr.index(np.arange(lo, hi + 1))]
            present[lo - f0 : hi - f0 + 1, i] = True
        return kin, present

    def role_states(self) -> NDArray[np.float64]:
        """``(3, T, 4)`` array of ``(x, y, v, a)`` for host, target, front over the case."""
        return np.stack([tr.states() for tr in self.roles], axis=0)

    def equals(self, other: Case, atol: float = 0.0) -> bool:
        """Equality of roles, frames, outcome and tracks (within ``atol``)."""
        return (
            self.case_id == other.case_id
            and self.merge_frame == other.merge_frame
            and self.interaction_start == other.interaction_start
            and self.outcome == other.outcome
            and len(self.others) == len(other.others)
            and all(a.equals(b, atol) for a, b in zip(self.roles, other.roles))
            and all(a.equals(b, atol) for a, b in zip(self.others, other.others))
        )


def roads_of_cases(cases: Sequence[Case], road: str | None = None, *,
                   source: str = "cases") -> list[RoadGeometry]:
    """The road geometry of each case, from its metadata (``meta["road"]``).

    Cases from the simulator and from the NGSIM / CommonRoad extractors name their road. A
    preset name (:data:`merge_env.road.ROAD_PRESETS`) gives that geometry; cases on a road that
    is no preset (CommonRoad scenes) carry the geometry itself (:meth:`RoadGeometry.to_meta`),
    one per scene, so scenes cut differently give different geometries. An explicit ``road``
    that disagrees with the cases' (any ``road`` for cases carrying their own geometry) is an
    error; cases that name no preset and carry no geometry (older extracts) need an explicit
    ``road``.

    Args:
        cases: the cases (all named after one road).
        road: an explicitly requested preset name, e.g. a CLI ``--road`` (``None``: from the data).
        source: what to call the cases in messages (e.g. their directory).

    Returns:
        One :class:`merge_env.road.RoadGeometry` per case (equal geometries are one object).

    Raises:
        ValueError: cases named after several roads, a requested road that disagrees with the
            cases', an unknown road name, or no road named anywhere.
    """
    names = sorted({str(c.meta["road"]) for c in cases if "road" in c.meta})
    if len(names) > 1:
        raise ValueError(f"{source}: cases from several roads ({', '.join(names)}); use one road's cases")
    name = names[0] if names else None
    if name in ROAD_PRESETS:
        if road is not None and road != name:
            raise ValueError(
                f"{source}: road {road!r} was requested but the cases' metadata says road {name!r}; "
                "drop --road (the road comes from the cases)"
            )
        return [RoadGeometry.preset(name)] * len(cases)
    own: list[RoadGeometry | None] = []
    seen: list[RoadGeometry] = []
    for c in cases:
        try:
            g = RoadGeometry.from_meta(c.meta)
        except ValueError as exc:
            raise ValueError(f"{source}: case {c.case_id!r}: {exc}") from None
        if g is not None:
            g = next((s for s in seen if not s.differences(g)), None) or g
            if g not in seen:
                seen.append(g)
        own.append(g)
    if seen:
        if road is not None:
            g0 = seen[0]
            raise ValueError(
                f"{source}: road {road!r} was requested but the cases carry their own road "
                f"geometry ({name}: gore {g0.gore:.1f} m, ramp end {g0.ramp_end:.1f} m); drop --road"
            )
        bare = next((c for c, g in zip(cases, own) if g is None), None)
        if bare is not None:
            raise ValueError(f"{source}: case {bare.case_id!r} carries no road geometry but "
                             "others do; use one extraction's cases")
        return [g for g in own if g is not None]
    if road is None:
        what = f"road {name!r}, not a preset" if name else "no road"
        raise ValueError(
            f"{source}: the cases' metadata names {what}; pass --road ({', '.join(ROAD_PRESETS)})"
        )
    return [RoadGeometry.preset(road)] * len(cases)


def road_of_cases(cases: Sequence[Case], road: str | None = None, *, source: str = "cases") -> RoadGeometry:
    """The one road geometry the cases were recorded on (:func:`roads_of_cases`, which see).

    Raises:
        ValueError: as :func:`roads_of_cases`, and cases on several geometries (CommonRoad
            scenes cut differently; use :func:`roads_of_cases` where each case may keep its own).
    """
    roads = roads_of_cases(cases, road, source=source)
    if not roads:  # no cases: the requested road (roads_of_cases refused none requested)
        return RoadGeometry.preset(str(road))
    first = roads[0]
    for c, g in zip(cases, roads):
        if g is not first and (diff := first.differences(g)):
            raise ValueError(f"{source}: cases on several {first.name} road geometries (case "
                             f"{c.case_id!r}: {', '.join(diff[:3])}); use one road's cases")
    return first
