"""Road geometry of a ramp merge, in the road frame.

Frame (docs/DESIGN.md section 2): ``x`` is longitudinal, in the direction of travel (NGSIM
``Local_Y``); ``y`` is lateral and increases toward the ramp (NGSIM ``Local_X``). Lanes keep
NGSIM numbering: lane ``k`` occupies ``(k-1)*w <= y < k*w`` for lane width ``w``, so lane 1 is
the leftmost. The model keeps a few main lanes (``main_lanes``, left to right; the last one is
the lane the host merges into) and the ramp (acceleration / auxiliary) lane just right of it.

Along ``x`` the ramp lane is full width up to ``ramp_end``, then tapers linearly to zero width
at ``taper_end``. Merging is permitted from ``gore`` on (the painted gore / solid line ends
there). Upstream of the section the ramp carries on (the on-ramp), so the ramp band has no
lower bound in ``x``; ``ramp_start`` is where ramp vehicles enter the observed section.

All helpers are vectorised over any broadcastable shape of positions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.config import Role

__all__ = ["OFF_ROAD", "ROAD_META_KEYS", "ROAD_PRESETS", "RoadGeometry", "merge_lane_mask", "merge_lane_others",
           "others_of_mask"]

ROAD_PRESETS: tuple[str, ...] = ("i80", "us101", "free_flow")
"""Names of the preset geometries (:meth:`RoadGeometry.preset`), as cases name them in their
``meta["road"]``."""

OFF_ROAD = 0
"""Lane index returned for a point on no modelled lane."""

ROAD_META_KEYS: tuple[str, ...] = (
    "road_lane_width", "road_main_lanes", "road_ramp_lane", "road_section_length",
    "road_ramp_start", "road_gore", "road_ramp_end", "road_taper_end",
)
"""Case ``meta`` keys holding a road geometry that is not a preset (:meth:`RoadGeometry.to_meta`;
``road_main_lanes`` is a comma-separated string such as ``"5,6"``, lengths in metres)."""


@dataclass(frozen=True)
class RoadGeometry:
    """Geometry of a ramp-merge section.

    Attributes:
        lane_width: width of every lane [m].
        main_lanes: NGSIM numbers of the modelled main lanes, left to right; the last is the
            merge (target) lane. Must be consecutive.
        ramp_lane: NGSIM number of the ramp / acceleration lane; must be ``main_lanes[-1] + 1``.
        section_length: length of the observed section [m]; vehicles leave at ``x > section_length``.
        ramp_start: where ramp vehicles enter the observed section [m].
        gore: first longitudinal position from which merging is permitted [m].
        ramp_end: end of the full-width ramp lane [m].
        taper_end: where the tapered ramp lane has zero width [m].
        name: human-readable preset name.
    """

    lane_width: float = 3.66
    main_lanes: tuple[int, ...] = (5, 6)
    ramp_lane: int = 7
    section_length: float = 505.0
    ramp_start: float = 67.0
    gore: float = 117.8
    ramp_end: float = 202.3
    taper_end: float = 275.0
    name: str = "i80"

    def __post_init__(self) -> None:
        object.__setattr__(self, "main_lanes", tuple(int(k) for k in self.main_lanes))
        self.validate()

    # ------------------------------------------------------------------ presets
    @classmethod
    def preset(cls, name: str) -> RoadGeometry:
        """The preset geometry called ``name`` (one of :data:`ROAD_PRESETS`).

        Raises:
            ValueError: an unknown name (the message lists the presets).
        """
        if name not in ROAD_PRESETS:
            raise ValueError(f"unknown road {name!r}; presets: {', '.join(ROAD_PRESETS)}")
        return getattr(cls, name)()

    @classmethod
    def i80(cls) -> RoadGeometry:
        """NGSIM I-80 (Emeryville, CA), the Powell St on-ramp (lane 7) merging into lane 6.

        Calibration (docs/DESIGN.md section 4a, from the NGSIM I-80 data analysis and FHWA fact sheet
        FHWA-HRT-06-137): study area 505 m (1,650 ft), lanes 3.66 m (12 ft), lane 7 visible from
        about 67 m, gore at 117.8 m, the lane-7 band ends at 202.3 m (84.5 m of acceleration
        lane), taper to about 275 m (inferred). Only lanes 5 and 6 are modelled beside the ramp.
        """
        return cls()

    @classmethod
    def us101(cls) -> RoadGeometry:
        """NGSIM US-101 (Los Angeles, CA): the Ventura on-ramp feeding auxiliary lane 6 beside
        main lane 5.

        Calibration (docs/DESIGN.md section 4a; FHWA-HRT-07-030): study area 640 m, merge zone of the
        auxiliary lane 188.6-407.1 m (218.5 m), ramp vehicles appear at about 150 m. The
        auxiliary lane plays the ramp lane's role; the taper length (to 430 m) is inferred.
        """
        return cls(
            main_lanes=(4, 5),
            ramp_lane=6,
            section_length=640.0,
            ramp_start=150.0,
            gore=188.6,
            ramp_end=407.1,
            taper_end=430.0,
            name="us101",
        )

    @classmethod
    def free_flow(cls) -> RoadGeometry:
        """A generic free-flow merge: 250 m acceleration lane plus a 60 m taper (inferred)."""
        return cls(
            section_length=600.0,
            ramp_start=0.0,
            gore=50.0,
            ramp_end=300.0,
            taper_end=360.0,
            name="free_flow",
        )

    # ----------------------------------------------------------- case metadata
    def to_meta(self) -> dict[str, float | int | str]:
        """The geometry as flat case ``meta`` entries (:data:`ROAD_META_KEYS`; the name goes in
        ``meta["road"]``), so a case recorded on a road that is no preset (a CommonRoad scene)
        carries its own road."""
        return {
            "road_lane_width": float(self.lane_width),
            "road_main_lanes": ",".join(str(k) for k in self.main_lanes),
            "road_ramp_lane": int(self.ramp_lane),
            "road_section_length": float(self.section_length),
            "road_ramp_start": float(self.ramp_start),
            "road_gore": float(self.gore),
            "road_ramp_end": float(self.ramp_end),
            "road_taper_end": float(self.taper_end),
        }

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> RoadGeometry | None:
        """The geometry a case's ``meta`` carries (:meth:`to_meta`), or None if it carries none.

        Raises:
            ValueError: some but not all of :data:`ROAD_META_KEYS` present, or a bad value
                (the message names the key).
        """
        have = [k for k in ROAD_META_KEYS if meta.get(k) is not None]
        if not have:
            return None
        missing = [k for k in ROAD_META_KEYS if k not in have]
        if missing:
            raise ValueError(f"meta: road geometry incomplete, missing {', '.join(missing)}")
        try:
            lanes = tuple(int(v) for v in str(meta["road_main_lanes"]).split(","))
        except ValueError:
            raise ValueError(f"meta: road_main_lanes: expected lane numbers like '5,6', got "
                             f"{meta['road_main_lanes']!r}") from None
        f = {k: meta[f"road_{k}"] for k in ("lane_width", "section_length", "ramp_start", "gore",
                                            "ramp_end", "taper_end")}
        return cls(main_lanes=lanes, ramp_lane=int(meta["road_ramp_lane"]),
                   name=str(meta.get("road", "custom")), **{k: float(v) for k, v in f.items()})

    def differences(self, other: RoadGeometry, tol: float = 1e-3) -> list[str]:
        """Fields in which two geometries differ (lengths by more than ``tol`` m), as
        ``"field a vs b"`` strings; empty when they agree."""
        out = []
        for k in ("lane_width", "section_length", "ramp_start", "gore", "ramp_end", "taper_end"):
            a, b = getattr(self, k), getattr(other, k)
            if abs(a - b) > tol:
                out.append(f"{k} {a:.4g} vs {b:.4g} m")
        for k in ("main_lanes", "ramp_lane"):
            if getattr(self, k) != getattr(other, k):
                out.append(f"{k} {getattr(self, k)} vs {getattr(other, k)}")
        return out

    # --------------------------------------------------------------- validation
    def validate(self) -> None:
        """Raise ``ValueError`` naming the field if the geometry is inconsistent."""
        for f in ("lane_width", "section_length", "ramp_start", "gore", "ramp_end", "taper_end"):
            v = getattr(self, f)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"RoadGeometry.{f}: must be a finite number, got {v!r}")
        if self.lane_width <= 0:
            raise ValueError(f"RoadGeometry.lane_width: must be positive, got {self.lane_width}")
        if len(self.main_lanes) == 0:
            raise ValueError("RoadGeometry.main_lanes: needs at least one main lane")
        if any(k < 1 for k in self.main_lanes):
            raise ValueError(f"RoadGeometry.main_lanes: NGSIM lane numbers start at 1, got {self.main_lanes}")
        if any(b - a != 1 for a, b in zip(self.main_lanes, self.main_lanes[1:])):
            raise ValueError(
                f"RoadGeometry.main_lanes: must be consecutive, left to right, got {self.main_lanes}"
            )
        if self.ramp_lane != self.main_lanes[-1] + 1:
            raise ValueError(
                f"RoadGeometry.ramp_lane: must lie just right of the merge lane "
                f"{self.main_lanes[-1]}, got {self.ramp_lane}"
            )
        if self.section_length <= 0:
            raise ValueError(
                f"RoadGeometry.section_length: must be positive, got {self.section_length}"
            )
        if not (self.ramp_start <= self.gore < self.ramp_end <= self.taper_end):
            raise ValueError(
                "RoadGeometry.gore: need ramp_start <= gore < ramp_end <= taper_end, got "
                f"{self.ramp_start}, {self.gore}, {self.ramp_end}, {self.taper_end}"
            )
        if self.taper_end > self.section_length:
            raise ValueError(
                f"RoadGeometry.taper_end: must lie inside the section ({self.section_length} m), "
                f"got {self.taper_end}"
            )

    # ---------------------------------------------------------------- lanes
    @property
    def merge_lane(self) -> int:
        """NGSIM number of the lane the host merges into (the rightmost main lane)."""
        return self.main_lanes[-1]

    @property
    def lanes(self) -> tuple[int, ...]:
        """All modelled lanes, left to right: the main lanes then the ramp lane."""
        return (*self.main_lanes, self.ramp_lane)

    @property
    def left_edge(self) -> float:
        """Lateral position of the left edge of the leftmost modelled lane [m]."""
        return (self.main_lanes[0] - 1) * self.lane_width

    @property
    def merge_edge(self) -> float:
        """Lateral position of the line between the merge lane and the ramp lane [m]."""
        return self.merge_lane * self.lane_width

    def lane_center(self, lane: ArrayLike) -> NDArray[np.float64]:
        """Lateral position of the centre line of NGSIM lane(s) ``lane`` [m]."""
        return (np.asarray(lane, dtype=np.float64) - 0.5) * self.lane_width

    def lateral_offset(self, y: ArrayLike, lane: ArrayLike) -> NDArray[np.float64]:
        """Signed offset of ``y`` from the centre of ``lane`` [m], positive toward the ramp."""
        return np.asarray(y, dtype=np.float64) - self.lane_center(lane)

    def ramp_width(self, x: ArrayLike) -> NDArray[np.float64]:
        """Usable width of the ramp lane at longitudinal position(s) ``x`` [m].

        Full ``lane_width`` up to ``ramp_end``, linear taper to 0 at ``taper_end``, 0 beyond.
        """
        x = np.asarray(x, dtype=np.float64)
        taper = max(self.taper_end - self.ramp_end, 1e-9)
        frac = np.clip((self.taper_end - x) / taper, 0.0, 1.0)
        return self.lane_width * frac

    def right_edge(self, x: ArrayLike) -> NDArray[np.float64]:
        """Lateral position of the right road edge at ``x`` [m] (outer edge of the ramp lane)."""
        return self.merge_edge + self.ramp_width(x)

    def lane_of(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.int64]:
        """NGSIM lane number containing the point(s) ``(x, y)``, or ``OFF_ROAD`` (0).

        Shapes broadcast; the result has the broadcast shape.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        lane = np.floor(y / self.lane_width).astype(np.int64) + 1
        in_main = (lane >= self.main_lanes[0]) & (lane <= self.merge_lane)
        in_ramp = (lane == self.ramp_lane) & (y < self.right_edge(x))
        return np.where(in_main | in_ramp, lane, OFF_ROAD)

    def body_overlaps_lane(
        self,
        x: ArrayLike,
        y: ArrayLike,
        length: ArrayLike,
        width: ArrayLike,
        lane: int | ArrayLike,
    ) -> NDArray[np.bool_]:
        """Whether an axis-aligned vehicle body intersects the band of ``lane``.

        Args:
            x: front-centre longitudinal position(s) [m].
            y: front-centre lateral position(s) [m].
            length: body length(s) [m]; the body spans ``[x - length, x]``.
            width: body width(s) [m]; the body spans ``[y - width/2, y + width/2]``.
            lane: NGSIM lane number(s).

        For the ramp lane, the band is only as wide as the ramp is at the vehicle's rear.
        Touching edges do not count as overlap.
        """
        x, y, length, width, lane = np.broadcast_arrays(
            *(np.asarray(a, dtype=np.float64) for a in (x, y, length, width, lane))
        )
        lo = (lane - 1.0) * self.lane_width
        hi = lane * self.lane_width
        ramp = lane == self.ramp_lane
        hi = np.where(ramp, self.merge_edge + self.ramp_width(x - length), hi)
        half = width / 2.0
        return ((y + half) > lo) & ((y - half) < hi) & (hi > lo)

    def body_on_road(
        self, x: ArrayLike, y: ArrayLike, length: ArrayLike, width: ArrayLike
    ) -> NDArray[np.bool_]:
        """Whether a vehicle body lies laterally within the road at its front ``x``.

        Longitudinal limits (leaving the section) are not checked here.
        """
        x, y, length, width = np.broadcast_arrays(
            *(np.asarray(a, dtype=np.float64) for a in (x, y, length, width))
        )
        half = width / 2.0
        # the taper narrows downstream, so the front of the body sees the narrowest road
        right = np.maximum(self.right_edge(x), self.merge_edge)
        return ((y - half) >= self.left_edge - 1e-9) & ((y + half) <= right + 1e-9)

    def distance_to_ramp_end(self, x: ArrayLike) -> NDArray[np.float64]:
        """Remaining full-width ramp length ahead of ``x`` [m] (negative past ``ramp_end``)."""
        return self.ramp_end - np.asarray(x, dtype=np.float64)


def merge_lane_others(
    kin: ArrayLike, length: ArrayLike, present: ArrayLike, road: RoadGeometry
) -> NDArray[np.float64]:
    """``(V', 3)`` ``(x, v, length)`` of the present vehicles (not host, not target) whose front
    centre is in the merge lane (the target's front and followers), from a frame ``kin (V, 4)``
    of every vehicle's ``(x, y, v, a)`` (slots as :mod:`merge_env.sim.state`): the merge-lane
    traffic every safety check looks at (:mod:`merge_env.prediction.clearances`, the closed
    loop's branches)."""
    k = np.asarray(kin, dtype=np.float64)
    return others_of_mask(k, length, merge_lane_mask(k, present, road))


def merge_lane_mask(kin: ArrayLike, present: ArrayLike, road: RoadGeometry) -> NDArray[np.bool_]:
    """``(..., V)`` bool: the vehicles of :func:`merge_lane_others` in frames ``kin (..., V, 4)``
    with ``present (..., V)`` (e.g. every scene of a batch at once)."""
    k = np.asarray(kin, dtype=np.float64)
    sel = np.array(present, dtype=bool) & (road.lane_of(k[..., 0], k[..., 1]) == road.merge_lane)
    sel[..., [Role.HOST, Role.TARGET]] = False
    return sel


def others_of_mask(kin: NDArray[np.float64], length: ArrayLike, sel: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``(V', 3)`` ``(x, v, length)`` of the vehicles ``sel (V,)`` of one frame ``kin (V, 4)``
    (:func:`merge_lane_others` of its :func:`merge_lane_mask`)."""
    return np.stack([kin[sel, 0], kin[sel, 2], np.asarray(length, dtype=np.float64)[sel]], axis=-1)
