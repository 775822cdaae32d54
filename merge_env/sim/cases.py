"""Case generation: model-driven roll-outs of sampled scenarios cut into
:class:`merge_env.tracks.Case` objects (:func:`simulate_cases`, :func:`simulate_case`), their roles
chosen by the extractor's definition (:func:`merge_env.targets.merge_roles`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from merge_env.config import DEFAULT_TIME, TimeConfig
from merge_env.road import RoadGeometry
from merge_env.sim.drivers import DriverPreset, get_preset, preset_label
from merge_env.sim.kernels import roll_events_kernel
from merge_env.sim.packing import kernel_consts, packed_kinematics
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.scenario import SimParams, SimState
from merge_env.sim.state import HOST, TARGET, DriverState, TargetDecision
from merge_env.sim.step import sim_step
from merge_env.targets import merge_roles
from merge_env.tracks import Case, Track

__all__ = [
    "MAX_TIME",
    "POST_MERGE",
    "ROLE_SLACK",
    "simulate_case",
    "simulate_cases",
]

POST_MERGE = 4.5
"""Simulated time kept after the merge frame in a case [s] (>= horizon + 0.5 s)."""

ROLE_SLACK = 0.75
"""Least slack of a simulated merge's roles (:attr:`merge_env.targets.MergeRoles.slack`) [m]:
closer calls are dropped as ``"ambiguous_target"`` (an NGSIM file's rounded, smoothed, noisy
positions could decide them the other way; modelling choice)."""

MAX_TIME = 90.0
"""Time limit of a simulated case; a host that has not merged by then is ``"no_merge"`` [s]."""


def _roll(
    sim: SimState, params: SimParams, eps: NDArray[np.float64], max_steps: int, post_steps: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], list[str], list[DriverState], SimState]:
    """Run model-driven scenarios; returns kinematics (B, S+1, V, 4), end step, reason, final."""
    B, V = sim.scene.x.shape
    traj = np.zeros((B, max_steps + 1, V, 4))
    traj[:, 0] = sim.scene.kinematics()
    done = np.zeros(B, bool)
    end = np.full(B, max_steps, np.int64)
    reason = np.array(["no_merge"] * B, dtype=object)
    snap: list[DriverState | None] = [None] * B
    for k in range(max_steps):
        sim = sim_step(sim, params, eps[:, k])
        sc = sim.scene
        kin = packed_kinematics(sc)  # sim_step's packed kinematics (x, y, v, a, vy)
        traj[:, k + 1] = sc.kinematics() if kin is None else kin[:4].transpose(1, 2, 0)
        col, bad = roll_events_kernel(sc.x, sc.y, sc.length, sc.width, sc.present, kernel_consts(params))
        ms = sim.drivers.merge_step
        fin = (ms >= 0) & (sc.t >= ms + post_steps)
        for b in np.flatnonzero(~done & (col | bad | fin)):
            done[b] = True
            end[b] = k + 1
            reason[b] = "collision" if col[b] else ("ramp_end" if bad[b] else "ok")
            snap[b] = sim.drivers.take([b])
        if done.all():
            break
    for b in np.flatnonzero(~done):
        snap[b] = sim.drivers.take([b])
    return traj, end, list(reason), snap, sim  # type: ignore[return-value]


def _track(vid: int, frames: NDArray[np.int64], kin: NDArray[np.float64], length: float,
           width: float, road: RoadGeometry, lane: NDArray[np.int16] | None = None) -> Track:
    if lane is None:
        lane = road.lane_of(kin[:, 0], kin[:, 1]).astype(np.int16)
    else:
        lane = np.ascontiguousarray(lane)
    return Track(vid, frames, kin[:, 0], kin[:, 1], np.maximum(kin[:, 2], 0.0), kin[:, 3], lane,
                 length, width)


def _build_case(
    b: int, traj: NDArray[np.float64], end: int, ds: DriverState, params: SimParams,
    sim0: SimState, preset_name: str, label: str,
) -> tuple[Case | None, str]:
    """The case of scenario ``b`` with its roles chosen by :func:`merge_env.targets.merge_roles`
    (the definition the extractor uses), or ``(None, skip reason)`` when that finds none.
    ``preset_name`` goes in ``meta["preset"]``, ``label`` (:func:`preset_label`) in the case ID."""
    road = params.road
    kin = traj[b, : end + 1]  # (S, V, 4)
    frames = np.arange(end + 1, dtype=np.int64)
    sc = sim0.scene
    lanes = road.lane_of(kin[:, :, 0], kin[:, :, 1]).astype(np.int16)  # (S, V), one call
    merge_frame = int(ds.merge_step[0])
    roles = merge_roles(kin[:, :, 0], kin[:, :, 2], lanes, sc.length[b], HOST, merge_frame,
                        ramp_lanes=(road.ramp_lane,), merge_lane=road.merge_lane, gore=road.gore,
                        dt=params.time.dt)
    if roles.reason is not None:
        return None, roles.reason
    if roles.slack < ROLE_SLACK:
        return None, "ambiguous_target"
    tracks = [
        _track(i, frames, kin[:, i], float(sc.length[b, i]), float(sc.width[b, i]), road,
               lanes[:, i])
        for i in range(sc.n_vehicles)
    ]
    target, front = roles.target, roles.front
    inter = int(ds.interaction_step[0]) if target == TARGET else roles.interaction_start
    inter = merge_frame if inter < 0 or inter > merge_frame else inter
    seed = int(params.seeds[b])
    meta: dict[str, Any] = {
        "seed": seed, "preset": preset_name, "road": road.name,
        "standoff": bool(ds.standoff_steps[0] >= 10), "standoff_steps": int(ds.standoff_steps[0]),
        "decision_changes": int(ds.n_changes[0]), "forced_merge": bool(ds.forced[0]),
        "final_decision": TargetDecision(int(ds.decision[0])).name.lower(),
        "target_slot": int(target), "front_slot": int(front),
    }
    meta.update({f"param_{k}": v for k, v in params.drivers.scenario_dict(b).items()})
    others = tuple(tracks[i] for i in range(sc.n_vehicles) if i not in (HOST, target, front))
    return Case(
        case_id=f"sim/{label}/s{seed}", host=tracks[HOST], target=tracks[target],
        front=tracks[front], merge_frame=merge_frame, interaction_start=inter,
        outcome=roles.outcome, others=others, dt=params.time.dt, source="simulator", meta=meta,
    ), "ok"


def simulate_cases(
    seeds: Sequence[int] | NDArray[np.int64],
    preset: str | DriverPreset = "i80_congested",
    road: RoadGeometry | None = None,
    time: TimeConfig = DEFAULT_TIME,
    batch_size: int = 256,
) -> tuple[list[Case], dict[str, int]]:
    """Simulate one interactive merge per seed, vectorised over scenarios.

    Each scenario depends only on its seed (``simulate_case(s)`` gives the same case as
    ``simulate_cases([s, ...])``). A case keeps the whole episode from the first frame to
    :data:`POST_MERGE` seconds after the merge frame.

    Args:
        seeds: non-negative integer seeds. preset: preset name. road: geometry (default: the
        preset's). time: time config. batch_size: scenarios stepped together.

    Returns:
        ``(cases, counts)``: the successful cases in seed order and a count per outcome reason
        (``"ok"``, ``"no_merge"``, ``"collision"``, ``"ramp_end"``, and the skip reasons of
        :func:`merge_env.targets.merge_roles` for merges without a target by its definition, and
        ``"ambiguous_target"`` for merges whose roles it decides by less than
        :data:`ROLE_SLACK`).
    """
    pr = get_preset(preset)
    label = preset_label(pr)
    seeds_arr = np.asarray(seeds, dtype=np.int64).reshape(-1)
    max_steps = round(MAX_TIME / time.dt)
    post = round(POST_MERGE / time.dt)
    cases: list[Case] = []
    counts = {"ok": 0, "no_merge": 0, "collision": 0, "ramp_end": 0}
    for s0 in range(0, seeds_arr.size, batch_size):
        chunk = seeds_arr[s0 : s0 + batch_size]
        sim0, params, eps = sample_scenarios(chunk, pr, road, time, n_steps=max_steps)
        traj, end, reason, snaps, _ = _roll(sim0, params, eps, max_steps, post)
        for b in range(chunk.size):
            why = reason[b]
            if why == "ok":
                case, why = _build_case(b, traj, int(end[b]), snaps[b], params, sim0, pr.name,
                                        label)
                if case is not None:
                    cases.append(case)
            counts[why] = counts.get(why, 0) + 1
    return cases, counts


def simulate_case(
    seed: int,
    preset: str | DriverPreset = "i80_congested",
    road: RoadGeometry | None = None,
    time: TimeConfig = DEFAULT_TIME,
) -> tuple[Case | None, str]:
    """Simulate one interactive merge: ``(case, "ok")`` or ``(None, reason)``.

    Reasons: ``"no_merge"`` (time limit), ``"collision"`` (two model vehicles collided),
    ``"ramp_end"`` (host left the road / ran out of ramp), or a skip reason of
    :func:`merge_env.targets.merge_roles` (``"no_interaction"`` ...: the merge has no target by
    the extraction definition) or ``"ambiguous_target"``. Deterministic in ``seed``.
    """
    cases, counts = simulate_cases([int(seed)], preset, road, time)
    if cases:
        return cases[0], "ok"
    return None, next(k for k, n in counts.items() if n)
