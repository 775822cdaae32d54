"""What-if queries: K plans -> (K, M) probabilities, prototypes and criticalities, purely."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.prediction.host_plans import make_host_plans, make_host_plans_batch
from merge_env.prediction.queries import build_queries
from merge_env.prediction.whatif import (
    WhatIfResult,
    plans_off_road,
    rows_independent,
    what_if,
    what_if_scenes,
)
from merge_env.road import RoadGeometry
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples
from predictors.irl import IRLPredictor

ROAD = RoadGeometry.i80()


@pytest.fixture(scope="module")
def scene():
    s = make_synthetic_samples(8, 4, seed=11)
    model = IRLPredictor(max_iter=50).fit(s)
    i = 5
    return s.queries.history[i].copy(), s.queries.dims[i].copy(), model


def test_what_if_matches_direct_queries(scene) -> None:
    hist, dims, model = scene
    plans, names = make_host_plans(hist, dims, ROAD, kinds=("merge_ahead", "merge_behind", "wait", "abort", "keep"))
    hist0, dims0, plans0 = hist.copy(), dims.copy(), plans.copy()
    res = what_if(hist, dims, plans, model, ROAD, plan_names=names)
    assert isinstance(res, WhatIfResult)
    k, t = plans.shape[:2]
    assert res.probs.shape == (k, 4) and res.criticality.shape == (k, 4)
    assert res.prototypes.shape == (k, 4, t, 2) and res.infeasible.shape == (k, 4)
    assert res.plan_names == names and res.pattern_names == model.pattern_names_
    np.testing.assert_allclose(res.probs.sum(1), 1.0, atol=1e-12)
    # same answer as building the K queries by hand and predicting
    q = build_queries(np.repeat(hist[None], k, 0), np.repeat(dims[None], k, 0), plans, ROAD)
    np.testing.assert_allclose(res.probs, model.predict_proba(q), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.prototypes[..., 0], q.prototypes, rtol=1e-12)
    np.testing.assert_array_equal(res.prototypes[..., 1], hist[1, -1, 1])  # target's lane position
    np.testing.assert_allclose(res.criticality, q.criticality, rtol=1e-9)
    # inputs untouched; the result is read-only
    assert np.array_equal(hist, hist0) and np.array_equal(dims, dims0) and np.array_equal(plans, plans0)
    with pytest.raises(ValueError):
        res.probs[0, 0] = 1.0
    assert res.expected_criticality().shape == (k,)
    assert len(res.most_likely()) == k
    # the plan changes the answer: merging ahead vs aborting
    assert not np.allclose(np.log(res.probs[0]), np.log(res.probs[3]))
    assert not np.allclose(res.criticality[0], res.criticality[3])


def test_single_plan_and_default_names(scene) -> None:
    hist, dims, _ = scene
    plans, _ = make_host_plans(hist, dims, ROAD)
    res = what_if(hist, dims, plans[0], ConstantVelocityPredictor(scale=1.0).fit(make_synthetic_samples(2, 2)), ROAD)
    assert res.probs.shape == (1, 4) and res.plan_names == ("plan_0",)


def test_what_if_validates_inputs(scene) -> None:
    hist, dims, model = scene
    plans, _ = make_host_plans(hist, dims, ROAD)
    with pytest.raises(ValueError, match="history"):
        what_if(hist[:2], dims, plans, model, ROAD)
    with pytest.raises(ValueError, match="dims"):
        what_if(hist, dims[:2], plans, model, ROAD)
    with pytest.raises(ValueError, match="steps"):
        what_if(hist, dims, plans[:, :10], model, ROAD)
    with pytest.raises(ValueError, match="plan names"):
        what_if(hist, dims, plans, model, ROAD, plan_names=["a"])
    with pytest.raises(ValueError, match="predict_proba"):
        what_if(hist, dims, plans, object(), ROAD)  # type: ignore[arg-type]
    bad = plans.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        what_if(hist, dims, bad, model, ROAD)


def test_env_what_if_does_not_change_the_env(scene) -> None:
    from merge_env.envs.gym_env import RampMergeEnv

    _, _, model = scene
    env = RampMergeEnv()
    env.reset(seed=3)
    for _ in range(5):
        env.step(env.action_space.sample() * 0)
    hist, dims = env.scene_history()
    plans, names = make_host_plans(hist, dims, env.road)
    res = env.what_if(plans, model)
    assert res.probs.shape == (len(names), 4)
    hist2, dims2 = env.scene_history()
    assert np.array_equal(hist, hist2) and np.array_equal(dims, dims2)
    # the same query from the function gives the same answer
    np.testing.assert_array_equal(res.probs, what_if(hist, dims, plans, model, env.road).probs)


def test_what_if_keeps_the_names_and_order_of_host_plans(scene) -> None:
    """The answer to env.what_if(make_host_plans(...)) is named by plan kind, least to most
    progressive (it used to say plan_0..plan_3, in most-progressive-first order)."""
    from eval.planners import RiskPlanner, WhatIfAnswer
    from merge_env.envs.parallel_env import RampMergeParallelEnv
    from merge_env.prediction.host_plans import HostPlans

    _, _, model = scene
    env = RampMergeParallelEnv()
    env.reset(seed=3)
    hp = make_host_plans(*env.scene_history(), env.road)
    assert isinstance(hp, HostPlans)
    res = env.what_if(hp, model)
    assert res.plan_names == ("abort", "wait", "merge_behind", "merge_ahead") == hp.names
    hist, dims = env.scene_history()
    direct = what_if(hist, dims, hp.plans, model, env.road, plan_names=hp.names)
    np.testing.assert_array_equal(res.probs, direct.probs)
    with pytest.raises(ValueError, match="differ from the plans' own names"):
        what_if(hist, dims, hp, model, env.road, plan_names=tuple(reversed(hp.names)))
    # unnamed plans: a planner that picks by kind refuses instead of guessing (risk took plan_3)
    unnamed = what_if(hist, dims, hp.plans, model, env.road)
    assert unnamed.plan_names == ("plan_0", "plan_1", "plan_2", "plan_3")
    with pytest.raises(ValueError, match="not plan kinds"):
        RiskPlanner().choose(_obs_of(hist, dims, env.road), WhatIfAnswer.from_result(unnamed))
    chosen = RiskPlanner().choose(_obs_of(hist, dims, env.road), WhatIfAnswer.from_result(res))
    assert res.plan_names[chosen] != "abort"


def _obs_of(hist, dims, road):
    from eval.planners import PlannerObservation

    return PlannerObservation.from_scene(hist, dims, road)


class _Unnormalised:
    """A predictor whose rows sum to 3.6 (issue 25)."""

    def predict_proba(self, queries):
        return np.full((queries.history.shape[0], 4), 0.9)


def test_rows_not_summing_to_one_are_refused(scene) -> None:
    hist, dims, _ = scene
    plans, names = make_host_plans(hist, dims, ROAD)
    with pytest.raises(ValueError, match=r"row 0 \(plan '.*'\) sums to 3\.6, not 1"):
        what_if(hist, dims, plans, _Unnormalised(), ROAD, plan_names=names)


def test_a_plan_that_leaves_the_road_gets_the_cap_not_zero(scene) -> None:
    hist, dims, model = scene
    plans, names = make_host_plans(hist, dims, ROAD, kinds=("merge_ahead", "keep"))
    off = plans.copy()
    off[1, 5:, 1] = ROAD.left_edge - 10.0  # plan 1 swerves 10 m past the road's left edge
    res = what_if(hist, dims, off, model, ROAD, plan_names=names)
    ref = what_if(hist, dims, plans, model, ROAD, plan_names=names)
    np.testing.assert_array_equal(res.criticality[1], 10.0)  # DEFAULT_CAP: never the safest
    np.testing.assert_array_equal(res.criticality[0], ref.criticality[0])
    assert res.expected_criticality()[1] == pytest.approx(10.0)


def test_plans_off_road_per_scene_and_batched() -> None:
    """A plan whose body crosses the left road edge is off the road; with leading scene axes
    each row is that scene's answer (the batched what-if's one call)."""
    road = RoadGeometry.i80()
    dims = np.array([[4.0, 1.8], [5.0, 1.8], [4.5, 1.8]])
    x = 150.0 + np.arange(1, 31)[:, None] * 0.5
    lane_y = road.lane_center(road.merge_lane)
    on = np.concatenate([x, np.full_like(x, lane_y)], axis=1)
    off = on.copy()
    off[20:, 1] = road.left_edge + 0.5  # half a width past the left edge: the body leaves the road
    plans = np.stack([on, off])  # (2, 30, 2)
    np.testing.assert_array_equal(plans_off_road(plans, dims, road), [False, True])
    wide = dims.copy()
    wide[0, 1] = 0.5  # a narrow host stays on the road along the same plan
    both = plans_off_road(np.stack([plans, plans]), np.stack([dims, wide]), road)
    np.testing.assert_array_equal(both, [[False, True], [False, False]])


class _Counting(ConstantVelocityPredictor):
    """The cv model with the sizes of the batches it was asked counted."""

    def __init__(self, scale: float | None = None, random_state: int = 0) -> None:
        super().__init__(scale=scale, random_state=random_state)
        self.calls: list[int] = []

    def predict_proba(self, queries):
        self.calls.append(len(queries))
        return super().predict_proba(queries)


class _Dependent(_Counting):
    rows_independent = False


def test_a_rows_independent_predictor_is_asked_once_for_all_scenes_with_the_same_answers() -> None:
    """what_if_scenes asks a predictor that keeps the batch contract once for the N K queries
    of all scenes, one that does not once per scene; every scene's answer is bit for bit
    what_if's for that scene alone either way."""
    s = make_synthetic_samples(4, 3, seed=5)
    hist, dims = s.queries.history[[0, 4, 8, 11]], s.queries.dims[[0, 4, 8, 11]]
    plans = make_host_plans_batch(hist, dims, ROAD)
    once, per_scene = _Counting(scale=2.0).fit(s), _Dependent(scale=2.0).fit(s)
    assert rows_independent(once) and not rows_independent(per_scene)
    assert ConstantVelocityPredictor.rows_independent and not IRLPredictor.rows_independent
    k = plans.plans.shape[1]
    a = what_if_scenes(hist, dims, plans, once, ROAD, others=[None] * 4)
    b = what_if_scenes(hist, dims, plans, per_scene, ROAD, others=[None] * 4)
    assert once.calls == [4 * k] and per_scene.calls == [k] * 4
    for i in range(4):
        alone = what_if(hist[i], dims[i], plans.plans[i], ConstantVelocityPredictor(scale=2.0).fit(s), ROAD,
                        plan_names=plans.names)
        assert np.array_equal(a[i].probs, alone.probs) and np.array_equal(b[i].probs, alone.probs)
        assert not a[i].probs.flags.writeable
