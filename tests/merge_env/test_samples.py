import numpy as np
import pytest

from merge_env.samples import DEFAULT_PATTERNS, QueryBatch, SampleBatch, split_by_case


def make_queries(n=6, m=4, t=30, h1=11, **over):
    rng = np.random.default_rng(0)
    kw = dict(
        history=rng.normal(size=(n, 3, h1, 4)),
        dims=np.tile([[4.5, 1.8]], (n, 3, 1)),
        host_plan=rng.normal(size=(n, t, 2)),
        prototypes=rng.normal(size=(n, m, t)),
        proto_v=rng.normal(size=(n, m, t)),
        proto_a=rng.normal(size=(n, m, t)),
        infeasible=np.zeros((n, m), bool),
        criticality=np.abs(rng.normal(size=(n, m))),
        merge_point=rng.normal(size=n),
        ramp_end=np.full(n, 202.3),
        merge_edge=np.full(n, 21.96),
        pattern_names=DEFAULT_PATTERNS[:m] if m <= 4 else tuple(f"p{i}" for i in range(m)),
    )
    kw.update(over)
    return QueryBatch(**kw)


def make_samples(n=6, m=4, t=30, case_id=None, **over):
    q = make_queries(n=n, m=m, t=t)
    kw = dict(
        queries=q,
        target_future=np.zeros((n, t, 4)),
        gt=np.arange(n) % m,
        proto_rmse=np.ones((n, m)),
        outcome=np.arange(n) % 2,
        case_id=case_id if case_id is not None else np.array([f"c{i // 2}" for i in range(n)]),
        frame=np.arange(n),
    )
    kw.update(over)
    return SampleBatch(**kw)


def test_query_batch_shapes():
    q = make_queries()
    assert (q.n_samples, q.n_patterns, q.horizon_steps, len(q)) == (6, 4, 30, 6)


def test_subset_and_concat_round_trip():
    s = make_samples()
    a, b = s.subset(slice(0, 2)), s.subset(np.array([2, 3, 4, 5]))
    back = SampleBatch.concat([a, b])
    assert len(back) == 6
    np.testing.assert_array_equal(back.queries.history, s.queries.history)
    np.testing.assert_array_equal(back.case_id, s.case_id)
    mask = s.gt == 0
    assert len(s.subset(mask)) == int(mask.sum())


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"history": np.zeros((6, 2, 11, 4))}, r"QueryBatch\.history: expected shape"),
        ({"dims": np.zeros((6, 3, 2))}, r"QueryBatch\.dims: must be positive \[m\], got 0\.0 at index \(0, 0, 0\)"),
        ({"prototypes": np.zeros((6, 4, 29))}, r"QueryBatch\.prototypes: expected shape \(6, 4, 30\)"),
        ({"criticality": -np.ones((6, 4))}, r"criticality: must be non-negative"),
        ({"merge_point": np.full(6, np.nan)}, r"merge_point: non-finite value at index \(0,\)"),
        ({"pattern_names": ("a", "a", "b", "c")}, r"pattern_names: names must be unique"),
        ({"infeasible": np.zeros((6, 3), bool)}, r"infeasible: expected shape"),
        ({"dt": 0.0}, r"QueryBatch\.dt: must be positive \[s\], got 0\.0"),
    ],
)
def test_query_batch_errors(over, match):
    with pytest.raises(ValueError, match=match):
        make_queries(**over)


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"gt": np.full(6, 4)}, r"SampleBatch\.gt: pattern indices must lie in 0\.\.3"),
        ({"outcome": np.full(6, 2)}, r"SampleBatch\.outcome"),
        ({"target_future": np.zeros((6, 30, 2))}, r"SampleBatch\.target_future: expected shape"),
        ({"frame": np.arange(5)}, r"SampleBatch\.frame"),
        ({"queries": "x"}, r"SampleBatch\.queries: must be a QueryBatch"),
    ],
)
def test_sample_batch_errors(over, match):
    with pytest.raises(ValueError, match=match):
        make_samples(**over)


def test_concat_rejects_mixed_pattern_sets():
    a = make_queries(m=4)
    b = make_queries(m=3)
    with pytest.raises(ValueError, match="pattern_names"):
        QueryBatch.concat([a, b])
    with pytest.raises(ValueError, match="at least one"):
        SampleBatch.concat([])


def test_split_by_case_never_splits_a_case():
    ids = np.repeat([f"case{i}" for i in range(20)], 7)
    tr, te = split_by_case(ids, 0.25, seed=3)
    assert len(np.intersect1d(tr, te)) == 0 and len(tr) + len(te) == len(ids)
    assert not set(ids[tr]) & set(ids[te])
    assert len(set(ids[te])) == 5
    _, te2 = split_by_case(ids, 0.25, seed=3)
    np.testing.assert_array_equal(te, te2)
    with pytest.raises(ValueError, match="test_fraction"):
        split_by_case(ids, 1.0, seed=0)
    with pytest.raises(ValueError, match="at least 2 cases"):
        split_by_case(["a", "a"], 0.5, seed=0)


def test_split_by_samples_hits_the_sample_share():
    rng = np.random.default_rng(1)
    lengths = rng.integers(20, 90, size=130)
    ids = np.repeat([f"c{i}" for i in range(130)], lengths)
    tr, te = split_by_case(ids, 0.09, seed=0, by="samples")
    assert not set(ids[tr]) & set(ids[te])
    # whole cases of at most 89 samples: the share is met to within one case
    assert abs(len(te) - 0.09 * len(ids)) <= 45
    with pytest.raises(ValueError, match="by must be"):
        split_by_case(ids, 0.09, seed=0, by="frames")
