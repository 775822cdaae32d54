"""Ground-truth labelling: turn merge cases into labelled prediction samples (docs/DESIGN.md section 3).

For every case, samples are taken at each frame ``k`` from ``max(interaction_start, first + H)``
to ``merge_frame - 1`` with ``k + T <= last_frame`` (full history window and full horizon). The
host plan of a sample is the host's logged future; the ground truth ``gt`` is the prototype
nearest to the target's real future by RMSE of ``x`` over the horizon, and the RMSE to every
prototype is kept (``proto_rmse``) so ambiguous samples can be reported. All queries of all cases
are built first and the prototypes are computed in one batched call.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from merge_env.config import DEFAULT_TIME, Outcome, TimeConfig
from merge_env.prediction.prototypes import DEFAULT_PROTOTYPE_CONFIG, PrototypeConfig
from merge_env.prediction.queries import build_queries
from merge_env.road import RoadGeometry
from merge_env.samples import QueryBatch, SampleBatch
from merge_env.tracks import Case

__all__ = ["build_samples", "nearest_prototype", "sample_frames"]


def sample_frames(case: Case, time: TimeConfig = DEFAULT_TIME, stride: int = 1) -> NDArray[np.int64]:
    """Prediction frames ``k`` of a case, from ``max(interaction_start, first + H)`` to
    ``merge_frame - 1`` with ``k + T <= last_frame`` (possibly empty), every ``stride``-th
    frame from the first.

    Spaced instants (``stride > 1``) carry nearly as much information per case as every frame,
    since neighbouring frames of one case are strongly correlated.
    """
    if int(stride) < 1:
        raise ValueError(f"stride: must be a positive number of frames, got {stride}")
    h, t = time.history_steps, time.horizon_steps
    lo = max(case.interaction_start, case.first_frame + h)
    hi = min(case.merge_frame - 1, case.last_frame - t)
    return np.arange(lo, hi + 1, int(stride), dtype=np.int64) if hi >= lo else np.zeros(0, dtype=np.int64)


def nearest_prototype(
    prototypes: NDArray[np.float64], future_x: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Index of the nearest prototype by RMSE of ``x`` and the RMSE to every prototype.

    Args:
        prototypes: ``(N, M, T)`` prototype positions [m].
        future_x: ``(N, T)`` real positions [m].

    Returns:
        ``(gt (N,) int64, rmse (N, M) [m])``; ties go to the lower index.
    """
    p = np.asarray(prototypes, dtype=np.float64)
    f = np.asarray(future_x, dtype=np.float64)
    if p.ndim != 3 or f.shape != (p.shape[0], p.shape[2]):
        raise ValueError(f"prototypes (N, M, T) and future_x (N, T) disagree: {p.shape}, {f.shape}")
    rmse = np.sqrt(np.mean((p - f[:, None, :]) ** 2, axis=-1))
    return np.argmin(rmse, axis=1).astype(np.int64), rmse


def build_samples(
    cases: Sequence[Case],
    road: RoadGeometry | Sequence[RoadGeometry],
    proto_cfg: PrototypeConfig | None = None,
    time: TimeConfig = DEFAULT_TIME,
    progress: bool = False,
    stride: int = 1,
) -> SampleBatch:
    """Labelled samples of all cases.

    Args:
        cases: merge cases (:class:`merge_env.tracks.Case`), each with ``dt == time.dt``.
        road: road geometry of the cases, or one per case (:func:`merge_env.tracks.roads_of_cases`:
            CommonRoad scenes keep their own); the samples come in case order either way.
        proto_cfg: prototype configuration (default patterns if None).
        time: time configuration (history window, horizon).
        progress: show a tqdm progress bar over the cases.
        stride: take every ``stride``-th prediction frame of a case (:func:`sample_frames`).

    Returns:
        A :class:`SampleBatch` (possibly with 0 samples) whose queries use the host's logged
        future as host plan.

    Raises:
        ValueError: if a case's ``dt`` differs from ``time.dt``.
    """
    if not isinstance(road, RoadGeometry):
        roads = list(road)
        if len(roads) != len(cases):
            raise ValueError(f"build_samples: {len(roads)} roads for {len(cases)} cases")
        distinct = list(dict.fromkeys(roads))
        if len(distinct) > 1:
            # one batch per geometry (the queries hold each sample's ramp end and merge edge),
            # put back in case order
            parts = []
            for g in distinct:
                part = build_samples([c for c, r in zip(cases, roads) if r == g], g, proto_cfg,
                                     time, progress, stride)
                if len(part):
                    parts.append(part)
            if not parts:
                return _empty(distinct[0], proto_cfg, time)
            batch = SampleBatch.concat(parts)
            pos = {c.case_id: i for i, c in enumerate(cases)}
            order = np.argsort(np.array([pos[cid] for cid in batch.case_id]), kind="stable")
            return batch.subset(order)
        road = distinct[0] if distinct else RoadGeometry.i80()
    h, t = time.history_steps, time.horizon_steps
    hists, dims, plans, futures, outcomes, ids, frames = [], [], [], [], [], [], []
    it = cases
    if progress:
        it = tqdm(cases, desc="labelling", unit="case")
    for case in it:
        if abs(case.dt - time.dt) > 1e-9:
            raise ValueError(
                f"Case({case.case_id!r}).dt: {case.dt} s differs from TimeConfig.dt={time.dt} s"
            )
        ks = sample_frames(case, time, stride)
        if ks.size == 0:
            continue
        states = case.role_states()  # (3, F, 4)
        idx = ks - case.first_frame
        win = idx[:, None] + np.arange(-h, 1)[None, :]  # (n, H1)
        fut = idx[:, None] + np.arange(1, t + 1)[None, :]  # (n, T)
        hists.append(np.transpose(states[:, win, :], (1, 0, 2, 3)))
        plans.append(states[0][fut][..., :2])
        futures.append(states[1][fut])
        d = np.array([[tr.length, tr.width] for tr in case.roles])
        dims.append(np.broadcast_to(d, (ks.size, 3, 2)))
        outcomes.append(np.full(ks.size, 0 if case.outcome is Outcome.YIELD else 1, np.int8))
        ids.append(np.full(ks.size, case.case_id, dtype=object))
        frames.append(ks)
    if not hists:
        return _empty(road, proto_cfg, time)
    hist = np.concatenate(hists)
    fut = np.concatenate(futures)
    q = build_queries(hist, np.concatenate(dims), np.concatenate(plans), road, proto_cfg, time)
    gt, rmse = nearest_prototype(q.prototypes, fut[..., 0])
    return SampleBatch(
        queries=q,
        target_future=fut,
        gt=gt,
        proto_rmse=rmse,
        outcome=np.concatenate(outcomes),
        case_id=np.concatenate(ids).astype(str),
        frame=np.concatenate(frames),
    )


def _empty(road: RoadGeometry, proto_cfg: PrototypeConfig | None, time: TimeConfig) -> SampleBatch:
    cfg = DEFAULT_PROTOTYPE_CONFIG if proto_cfg is None else proto_cfg
    m, t, h1 = cfg.n_patterns, time.horizon_steps, time.history_steps + 1
    z = np.zeros
    q = QueryBatch(
        history=z((0, 3, h1, 4)), dims=z((0, 3, 2)), host_plan=z((0, t, 2)),
        prototypes=z((0, m, t)), proto_v=z((0, m, t)), proto_a=z((0, m, t)),
        infeasible=z((0, m), bool), criticality=z((0, m)), merge_point=z(0),
        ramp_end=z(0), merge_edge=z(0), pattern_names=cfg.names, dt=time.dt,
    )  # fmt: skip
    return SampleBatch(
        queries=q, target_future=z((0, t, 4)), gt=z(0, np.int64), proto_rmse=z((0, m)),
        outcome=z(0, np.int8), case_id=np.array([], dtype=str), frame=z(0, np.int64),
    )  # fmt: skip
