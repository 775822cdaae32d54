"""Scene state of the ramp-merge simulator: frozen dataclasses of numpy arrays.

Shapes are written once here and used everywhere: ``B`` scenarios (batch), ``V`` vehicles per
scenario. Vehicle slot 0 is the host (merging vehicle), slot 1 the target (the main-lane vehicle
approaching from behind), slot 2 the target's front vehicle, slots 3.. other traffic
(:data:`HOST`, :data:`TARGET`, :data:`FRONT`). Positions follow docs/DESIGN.md section 2: ``x``
longitudinal (direction of travel), ``y`` lateral toward the ramp, reference point = front centre,
rear = ``x - length``.

The arrays are made read-only when a state is built through :meth:`SceneState.create` or returned by
:func:`merge_env.sim.dynamics.step`; a new state is produced every step (no mutation).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.checks import check_finite, check_positive, check_shape

__all__ = [
    "FRONT",
    "HOST",
    "PACKED_KEY",
    "TARGET",
    "DriverState",
    "HostMode",
    "SceneState",
    "TargetDecision",
]

HOST = 0
"""Vehicle slot of the host (the merging vehicle)."""
TARGET = 1
"""Vehicle slot of the target (main-lane vehicle the host interacts with)."""
FRONT = 2
"""Vehicle slot of the target's front vehicle."""

PACKED_KEY = "_blk"
"""Instance-dict key under which :mod:`merge_env.sim.packing` caches the packed kernel block of a
state a step made (:func:`merge_env.sim.packing.packed_kinematics`, ``packed_drivers``): not a
field, so ``replace`` / ``with_`` / ``take`` do not carry it, and pickling drops it. Only
:mod:`merge_env.sim.packing` reads or writes it."""

_KIN = ("x", "y", "v", "a", "vy", "length", "width")


def _ro(arr: NDArray[Any]) -> NDArray[Any]:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class SceneState:
    """Kinematic state of ``B`` scenarios of ``V`` vehicles.

    Attributes:
        t: ``(B,)`` int64 number of steps since reset.
        x: ``(B, V)`` longitudinal position of the front centre [m].
        y: ``(B, V)`` lateral position of the front centre [m].
        v: ``(B, V)`` longitudinal speed [m/s], ``>= 0``.
        a: ``(B, V)`` longitudinal acceleration applied during the last step [m/s^2].
        vy: ``(B, V)`` lateral speed applied during the last step [m/s].
        length: ``(B, V)`` body length [m].
        width: ``(B, V)`` body width [m].
        present: ``(B, V)`` bool, whether the vehicle slot holds a vehicle on the road (absent
            vehicles are ignored by leaders, collisions and observations).
    """

    t: NDArray[np.int64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    v: NDArray[np.float64]
    a: NDArray[np.float64]
    vy: NDArray[np.float64]
    length: NDArray[np.float64]
    width: NDArray[np.float64]
    present: NDArray[np.bool_]

    @classmethod
    def create(
        cls,
        x: ArrayLike,
        y: ArrayLike,
        v: ArrayLike,
        length: ArrayLike,
        width: ArrayLike,
        a: ArrayLike | None = None,
        vy: ArrayLike | None = None,
        present: ArrayLike | None = None,
        t: ArrayLike | None = None,
    ) -> SceneState:
        """Build and validate a state from array-likes of shape ``(B, V)`` (``t``: ``(B,)``).

        Raises:
            ValueError: naming the field, on a shape mismatch, non-finite value, negative speed
                or non-positive body size.
        """
        x = np.array(x, dtype=np.float64, copy=True)
        if x.ndim != 2:
            raise ValueError(f"SceneState.x: expected shape (B, V), got {x.shape}")
        shape = x.shape
        zeros = np.zeros(shape)
        vals: dict[str, Any] = {"x": x}
        for name, val in (("y", y), ("v", v), ("length", length), ("width", width),
                          ("a", zeros if a is None else a), ("vy", zeros if vy is None else vy)):
            arr = np.array(np.broadcast_to(np.asarray(val, dtype=np.float64), shape), copy=True)
            vals[name] = arr
        vals["present"] = np.array(
            np.broadcast_to(np.asarray(True if present is None else present, dtype=bool), shape),
            copy=True,
        )
        vals["t"] = np.array(
            np.broadcast_to(np.asarray(0 if t is None else t, dtype=np.int64), shape[:1]),
            copy=True,
        )
        st = cls(**{k: _ro(v_) for k, v_ in vals.items()})
        st.validate()
        return st

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field if shapes or values are inconsistent."""
        shape = self.x.shape
        if self.x.ndim != 2:
            raise ValueError(f"SceneState.x: expected shape (B, V), got {shape}")
        for name in (*_KIN, "present"):
            check_shape("SceneState", name, getattr(self, name), shape)
        check_shape("SceneState", "t", self.t, shape[:1])
        for name in _KIN:
            check_finite("SceneState", name, getattr(self, name))
        if np.any(self.v < 0):
            raise ValueError("SceneState.v: speeds must be >= 0 m/s")
        for name in ("length", "width"):
            check_positive("SceneState", name, getattr(self, name), "m")

    @property
    def batch_size(self) -> int:
        """Number of scenarios ``B``."""
        return int(self.x.shape[0])

    @property
    def n_vehicles(self) -> int:
        """Number of vehicle slots ``V``."""
        return int(self.x.shape[1])

    def take(self, idx: ArrayLike) -> SceneState:
        """Sub-batch (or repeated batch) of scenarios ``idx`` (any integer index array)."""
        idx = np.asarray(idx)
        return SceneState(**{f.name: _ro(getattr(self, f.name)[idx].copy()) for f in fields(self)})

    def kinematics(self) -> NDArray[np.float64]:
        """``(B, V, 4)`` array of ``(x, y, v, a)``."""
        return np.stack([self.x, self.y, self.v, self.a], axis=-1)

    def with_(self, **changes: Any) -> SceneState:
        """A copy with some fields replaced (arrays made read-only, not validated)."""
        return replace(self, **{k: _ro(np.asarray(v_)) for k, v_ in changes.items()})

    def __getstate__(self) -> dict[str, Any]:
        """Pickle / copy the fields only (not the packed kernel block a step may attach: a copy
        would no longer share memory with the fields)."""
        return {k: v for k, v in self.__dict__.items() if k != PACKED_KEY}


class HostMode(enum.IntEnum):
    """Phase of the merging-host driver model."""

    APPROACH = 0
    """On the ramp upstream of the gore: no merging allowed."""
    SEEK = 1
    """Past the gore, looking for an acceptable gap (and nudging toward the merge lane)."""
    CHANGING = 2
    """Executing the lane change into the merge lane."""
    MERGED = 3
    """In the merge lane, lane change finished."""


class TargetDecision(enum.IntEnum):
    """Current decision of the interactive target model."""

    UNDECIDED = 0
    """Not (yet) interacting, or in a side-by-side standoff: keeps following its front vehicle."""
    YIELD = 1
    """Lets the host in ahead: treats the host as its leader."""
    PASS = 2
    """Refuses: closes up on its front vehicle and ignores the host until it intrudes."""


@dataclass(frozen=True, eq=False)
class DriverState:
    """Internal state of the driver models, per scenario.

    Attributes:
        host_mode: ``(B,)`` int8 :class:`HostMode`.
        lc_t0: ``(B,)`` time the host's lane change started [s] (NaN if none).
        lc_y0: ``(B,)`` lateral position at lane-change start [m].
        lc_dur: ``(B,)`` duration of the current lane change [s].
        forced: ``(B,)`` bool, the host entered its forced-merge regime near the ramp end.
        decision: ``(B,)`` int8 :class:`TargetDecision`.
        n_changes: ``(B,)`` int64 number of times the target switched between yield and pass.
        noise: ``(B,)`` AR(1) utility noise of the target's choice [logit units].
        pass_steps: ``(B,)`` int64 consecutive steps the target has been deciding to pass.
        standoff_steps: ``(B,)`` int64 steps the host and target spent side by side while the
            host was seeking a gap.
        interaction_step: ``(B,)`` int64 first step of interaction (-1 before).
        merge_step: ``(B,)`` int64 first step the host's reference point was in the merge lane
            (-1 before).
    """

    host_mode: NDArray[np.int8]
    lc_t0: NDArray[np.float64]
    lc_y0: NDArray[np.float64]
    lc_dur: NDArray[np.float64]
    forced: NDArray[np.bool_]
    decision: NDArray[np.int8]
    n_changes: NDArray[np.int64]
    noise: NDArray[np.float64]
    pass_steps: NDArray[np.int64]
    standoff_steps: NDArray[np.int64]
    interaction_step: NDArray[np.int64]
    merge_step: NDArray[np.int64]

    @classmethod
    def initial(cls, batch: int) -> DriverState:
        """The state at reset for ``batch`` scenarios."""
        return cls(
            host_mode=np.zeros(batch, np.int8),
            lc_t0=np.full(batch, np.nan),
            lc_y0=np.zeros(batch),
            lc_dur=np.ones(batch),
            forced=np.zeros(batch, bool),
            decision=np.zeros(batch, np.int8),
            n_changes=np.zeros(batch, np.int64),
            noise=np.zeros(batch),
            pass_steps=np.zeros(batch, np.int64),
            standoff_steps=np.zeros(batch, np.int64),
            interaction_step=np.full(batch, -1, np.int64),
            merge_step=np.full(batch, -1, np.int64),
        )

    def take(self, idx: ArrayLike) -> DriverState:
        """Sub-batch (or repeated batch) of scenarios ``idx``."""
        idx = np.asarray(idx)
        return DriverState(**{f.name: getattr(self, f.name)[idx].copy() for f in fields(self)})

    def __getstate__(self) -> dict[str, Any]:
        """Pickle / copy the fields only (not the packed kernel block a step may attach: a copy
        would no longer share memory with the fields)."""
        return {k: v for k, v in self.__dict__.items() if k != PACKED_KEY}
