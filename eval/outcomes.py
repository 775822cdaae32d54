"""Absolute outcomes of closed-loop branches and episodes (docs/DESIGN.md section 10a).

A decision is judged *absolutely* from the branch of the executed plan (the simulator rolled
out with the host following that plan, :func:`merge_env.sim.simulator.branch`), and an episode
from what really happened in it:

* **who collided**, :func:`collision_partners`: the other party of the host's first collision,
  ``"target"``, ``"front"`` (the target's front vehicle), ``"traffic:<slot>"`` (any other
  vehicle, by its vehicle slot) or ``"road"`` (the host ran off the road or out of ramp, the
  simulator's ``ramp_end`` event); a collision of the target with another vehicle that does not
  involve the host is named ``"target-front"`` / ``"target-traffic:<slot>"`` (it ends an
  episode too, :func:`merge_env.sim.dynamics.host_end_reasons`); ``None``: no collision;
* **the closest call**, :func:`min_ttc_any`: the smallest time to collision [s] between the
  host and *any* other present vehicle (:func:`merge_env.sim.kernels.pair_ttc`, the one TTC of
  the package), ``inf`` when the host never closes in on a vehicle it overlaps laterally;
* **safety**, :func:`safety_of`: :attr:`Safety.UNSAFE` for a collision (``road`` included),
  :attr:`Safety.NEAR_MISS` for a minimum TTC below a threshold (1.5 s by default,
  :data:`NEAR_MISS_TTC`), :attr:`Safety.SAFE` otherwise;
* **avoidable**, :func:`is_avoidable`: the executed branch was unsafe or a near miss while
  another candidate's branch was safe;
* **progress**, :func:`branch_progress`: whether the host's front centre entered the merge lane
  within the branch and where it ended [m], which the relative labels compare
  (:func:`eval.decision_log.label_decision`).

Every function is pure (arrays in, arrays out).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from merge_env.road import RoadGeometry
from merge_env.sim.dynamics import collision_matrix, road_events
from merge_env.sim.kernels import pair_ttc_rows
from merge_env.sim.state import FRONT, HOST, TARGET, SceneState

__all__ = [
    "NEAR_MISS_TTC",
    "PROGRESS_TOLERANCE",
    "ROAD",
    "Safety",
    "branch_progress",
    "collision_partners",
    "first_collision",
    "first_collision_of",
    "is_avoidable",
    "min_ttc_any",
    "name_partners",
    "partner_name",
    "safety_of",
]

ROAD = "road"
"""Partner name of a host that ran off the road or out of ramp."""

NEAR_MISS_TTC = 1.5
"""Default near-miss threshold on the minimum TTC to any vehicle [s]."""

PROGRESS_TOLERANCE = 0.5
"""Two branches whose hosts end within this distance [m] (and agree on entering the merge lane)
made the same progress (:func:`eval.decision_log.label_decision`)."""


class Safety(str, enum.Enum):
    """Absolute outcome of a branch (or a realised stretch), worst last."""

    SAFE = "safe"
    NEAR_MISS = "near_miss"
    UNSAFE = "unsafe"

    @property
    def severity(self) -> int:
        """0 safe, 1 near miss, 2 unsafe."""
        return ("safe", "near_miss", "unsafe").index(self.value)


def partner_name(slot: int) -> str:
    """Name of the vehicle in ``slot`` as a collision partner of the host."""
    if slot == TARGET:
        return "target"
    if slot == FRONT:
        return "front"
    if slot == HOST:
        return "host"
    return f"traffic:{int(slot)}"


def _scene(kin: NDArray[np.float64], length: ArrayLike, width: ArrayLike, present: ArrayLike) -> SceneState:
    """A ``(B, V)`` scene of ``kin (B, V, 4)`` frames (``length``, ``width``, ``present``
    broadcast to ``(B, V)``)."""
    return SceneState.create(
        x=kin[..., 0], y=kin[..., 1], v=np.maximum(kin[..., 2], 0.0), length=length, width=width,
        present=present,
    )


def _first_overlap(row: NDArray[np.bool_]) -> int:
    """The slot an overlap row names first: the target, then the front, then the lowest slot."""
    for slot in (TARGET, FRONT):
        if slot < row.size and row[slot]:
            return slot
    return int(np.flatnonzero(row)[0])


def collision_partners(
    kin: ArrayLike, length: ArrayLike, width: ArrayLike, present: ArrayLike, road: RoadGeometry
) -> list[str | None]:
    """The collision partner of the host in each frame.

    Args:
        kin: ``(B, V, 4)`` frames of ``(x, y, v, a)`` of every vehicle.
        length, width: body sizes ``(V,)`` or ``(B, V)`` [m].
        present: ``(V,)`` or ``(B, V)`` bool.
        road: road geometry (off road, ramp end).

    Returns:
        ``B`` names (module docstring): the host's vehicle partner first, else a collision of
        the target (``"target-<partner>"``), else ``"road"``, else ``None``.
    """
    k = np.asarray(kin, dtype=np.float64)
    if k.ndim != 3 or k.shape[2] < 3:
        raise ValueError(f"collision_partners: kin must be (B, V, 4), got {k.shape}")
    cm, bad = _frame_events(k, length, width, present, road)
    return name_partners(cm[:, HOST], cm[:, TARGET], bad)


def _frame_events(k: NDArray[np.float64], length: ArrayLike, width: ArrayLike, present: ArrayLike,
                  road: RoadGeometry) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """``(collision matrix (B, V, V), host off road or out of ramp (B,))`` of ``(B, V, 4)`` frames."""
    sc = _scene(k, length, width, present)
    return collision_matrix(sc), road_events(sc, road)[:, HOST]


def name_partners(host_overlaps: NDArray[np.bool_], target_overlaps: NDArray[np.bool_],
                  host_road: NDArray[np.bool_]) -> list[str | None]:
    """The collision partner of the host in each of ``B`` frames (:func:`collision_partners`)
    from what the host's and the target's bodies overlap, ``(B, V)`` bool each (rows of
    :func:`merge_env.sim.dynamics.collision_matrix`), and whether the host is off the road or
    out of ramp, ``(B,)`` bool."""
    host_hit, target_hit = host_overlaps.any(axis=1), target_overlaps.any(axis=1)
    out: list[str | None] = [None] * host_overlaps.shape[0]
    for b in np.flatnonzero(host_hit | target_hit | host_road).tolist():  # the frames with an event
        if host_hit[b]:
            out[b] = partner_name(_first_overlap(host_overlaps[b]))
        elif target_hit[b]:
            out[b] = "target-" + partner_name(_first_overlap(target_overlaps[b].copy()))
        else:
            out[b] = ROAD
    return out


def first_collision_of(host_overlaps: NDArray[np.bool_], target_overlaps: NDArray[np.bool_],
                       host_road: NDArray[np.bool_]) -> tuple[list[str | None], NDArray[np.int64]]:
    """:func:`first_collision` of ``K`` roll-outs over ``T`` steps from their events: the host's
    and the target's overlaps ``(K, T, V)`` and the host's road events ``(K, T)`` (e.g. those a
    :class:`merge_env.sim.branching.BranchResult` recorded)."""
    event = host_overlaps.any(axis=2) | target_overlaps.any(axis=2) | host_road  # (K, T)
    hit = event.any(axis=1)
    steps = np.where(hit, np.argmax(event, axis=1), -1).astype(np.int64)
    partners: list[str | None] = [None] * event.shape[0]
    for i in np.flatnonzero(hit).tolist():
        t = int(steps[i])
        partners[i] = name_partners(host_overlaps[i, t][None], target_overlaps[i, t][None],
                                    host_road[i, t][None])[0]
    return partners, steps


def first_collision(
    kin: ArrayLike, length: ArrayLike, width: ArrayLike, present: ArrayLike, road: RoadGeometry
) -> tuple[list[str | None], NDArray[np.int64]]:
    """The first collision along each of ``K`` roll-outs.

    Args:
        kin: ``(K, T, V, 4)`` kinematics of every vehicle at steps ``1..T`` (e.g.
            :attr:`merge_env.sim.simulator.BranchResult.states`).
        length, width, present: ``(V,)`` (as :func:`collision_partners`), or ``(K, V)`` per
            roll-out (roll-outs of several scenes at once).
        road: road geometry.

    Returns:
        ``(partners, steps)``: per roll-out the partner of its first collision
        (:func:`collision_partners`, ``None``: none) and its step index ``0..T-1`` (``-1``).
    """
    k = np.asarray(kin, dtype=np.float64)
    if k.ndim != 4:
        raise ValueError(f"first_collision: kin must be (K, T, V, 4), got {k.shape}")
    n_k, n_t, n_v = k.shape[:3]

    def per_frame(a: ArrayLike) -> Any:  # (K, V) per roll-out -> (K T, V) per frame
        arr = np.asarray(a)
        return np.broadcast_to(arr[:, None, :], (n_k, n_t, n_v)).reshape(n_k * n_t, n_v) if arr.ndim == 2 else arr

    cm, bad = _frame_events(k.reshape(n_k * n_t, n_v, k.shape[3]), per_frame(length), per_frame(width),
                            per_frame(present), road)
    return first_collision_of(cm[:, HOST].reshape(n_k, n_t, n_v), cm[:, TARGET].reshape(n_k, n_t, n_v),
                              bad.reshape(n_k, n_t))


def min_ttc_any(kin: ArrayLike, length: ArrayLike, width: ArrayLike, present: ArrayLike) -> NDArray[np.float64]:
    """Smallest time to collision between the host and any other present vehicle [s].

    Args:
        kin: ``(..., S, V, 4)`` kinematics over ``S`` steps.
        length, width: ``(V,)`` body sizes [m]. present: ``(V,)`` (or broadcastable to
            ``(..., S, V)``) bool.

    Returns:
        ``(...)`` the minimum over steps and vehicles of :func:`merge_env.sim.kernels.pair_ttc`
        (host first), ``inf`` when never closing in; 0 while the bodies overlap.
    """
    k = np.asarray(kin, dtype=np.float64)
    if k.ndim < 3:
        raise ValueError(f"min_ttc_any: kin must be (..., S, V, 4), got {k.shape}")
    v_n = k.shape[-2]
    if v_n < 2:
        return np.full(k.shape[:-3], np.inf)
    ln = np.broadcast_to(np.asarray(length, np.float64), k.shape[:-1])
    wd = np.broadcast_to(np.asarray(width, np.float64), k.shape[:-1])
    pres = np.broadcast_to(np.asarray(present, bool), k.shape[:-1])
    others = k[..., 1:, :]
    h = np.broadcast_to(k[..., :1, :], others.shape)
    args = [h[..., 0], h[..., 1], h[..., 2], np.broadcast_to(ln[..., :1], others.shape[:-1]),
            np.broadcast_to(wd[..., :1], others.shape[:-1]),
            others[..., 0], others[..., 1], others[..., 2], ln[..., 1:], wd[..., 1:]]
    flat = [np.ascontiguousarray(np.broadcast_to(a, others.shape[:-1]).reshape(-1)) for a in args]
    ttc = pair_ttc_rows(*flat).reshape(others.shape[:-1])
    ttc = np.where(pres[..., 1:] & pres[..., :1], ttc, np.inf)
    return ttc.min(axis=(-1, -2))


def safety_of(partner: str | None, min_ttc: float | None, near_miss_ttc: float = NEAR_MISS_TTC) -> Safety:
    """:class:`Safety` of an outcome: unsafe with a collision partner, a near miss when the
    minimum TTC to any vehicle [s] (``None``/``inf``: never closing in) is below
    ``near_miss_ttc``, else safe."""
    if partner is not None:
        return Safety.UNSAFE
    if min_ttc is not None and float(min_ttc) < near_miss_ttc:
        return Safety.NEAR_MISS
    return Safety.SAFE


def is_avoidable(safety: Sequence[Safety | str], chosen: int) -> bool:
    """Whether the executed branch ``safety[chosen]`` was unsafe or a near miss while another
    candidate's branch was safe."""
    s = [Safety(v) for v in safety]
    return s[chosen] is not Safety.SAFE and any(v is Safety.SAFE for i, v in enumerate(s) if i != chosen)


def branch_progress(
    host_kin: ArrayLike, road: RoadGeometry
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """What each branch achieved for the host.

    Args:
        host_kin: ``(K, T, >=2)`` host ``(x, y, ...)`` at steps ``1..T``.
        road: geometry (the merge lane).

    Returns:
        ``(entered (K,), x_end (K,))``: whether the host's front centre was in the merge lane at
        some step, and its front position at the last step [m].
    """
    h = np.asarray(host_kin, dtype=np.float64)
    if h.ndim != 3 or h.shape[2] < 2:
        raise ValueError(f"branch_progress: host_kin must be (K, T, >=2), got {h.shape}")
    entered = (road.lane_of(h[..., 0], h[..., 1]) == road.merge_lane).any(axis=1)
    return entered, h[:, -1, 0].copy()
