"""build_queries: a valid QueryBatch, consistent with the prototypes and criticality modules."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from merge_env.prediction.criticality import criticality, merging_point
from merge_env.prediction.prototypes import Solver, build_prototypes
from merge_env.prediction.queries import build_queries
from merge_env.road import RoadGeometry
from merge_env.samples import DEFAULT_PATTERNS, QueryBatch

ROAD = RoadGeometry.i80()
_spec = importlib.util.spec_from_file_location(
    "_proto_tests", Path(__file__).with_name("test_prototypes.py")
)
_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_mod)
random_states = _mod.random_states


def test_query_batch_fields():
    hist, dims, plans = random_states(300, seed=5)
    q = build_queries(hist, dims, plans, ROAD)
    assert isinstance(q, QueryBatch)
    assert q.n_samples == 300 and q.pattern_names == DEFAULT_PATTERNS
    p = build_prototypes(hist, dims, plans, ROAD)
    np.testing.assert_array_equal(q.prototypes, p.x)
    np.testing.assert_array_equal(q.infeasible, p.infeasible)
    np.testing.assert_allclose(q.merge_point, merging_point(plans, dims[:, 0], ROAD))
    cr = criticality(p.x, p.v, q.merge_point, 0.1, x0=hist[:, 1, -1, 0])
    np.testing.assert_array_equal(q.criticality, cr)
    assert np.all(q.ramp_end == ROAD.ramp_end) and np.all(q.merge_edge == ROAD.merge_edge)
    assert q.criticality.min() >= 0 and q.criticality.max() <= 10


def test_front_extrapolated_from_history_only():
    """Only the current frame's front state matters (constant-velocity extrapolation)."""
    hist, dims, plans = random_states(50, seed=6)
    q1 = build_queries(hist, dims, plans, ROAD)
    h2 = hist.copy()
    h2[:, 2, :-1, :] += 7.0  # older front history changes nothing
    q2 = build_queries(h2, dims, plans, ROAD)
    np.testing.assert_array_equal(q1.prototypes, q2.prototypes)
    h3 = hist.copy()
    h3[:, 2, -1, 0] = hist[:, 1, -1, 0] + 9.0  # front close ahead: pass prototypes are capped
    q3, p3 = build_queries(h3, dims, plans, ROAD, return_prototypes=True)
    assert not np.array_equal(q3.prototypes, q1.prototypes)
    steps = np.arange(1, 31) * 0.1
    rear = h3[:, 2, -1, 0, None] + h3[:, 2, -1, 2, None] * steps - dims[:, 2, 0, None]
    gap = rear[:, None, :] - q3.prototypes
    ok = p3.solver != Solver.OSQP_SLACK
    assert ok.mean() > 0.9
    assert np.all(gap[ok] >= 1.5 - 1e-3)


def test_errors_name_the_argument():
    hist, dims, plans = random_states(4)
    with pytest.raises(ValueError, match="host_plans"):
        build_queries(hist, dims, plans[:, :20], ROAD)
    with pytest.raises(ValueError, match="history"):
        build_queries(hist[:, :2], dims, plans, ROAD)
