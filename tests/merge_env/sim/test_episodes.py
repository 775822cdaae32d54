"""The episode engine's parameter batches (merge_env.sim.episodes): kernel arguments carried
through joins, leaves and branches equal those packed afresh from the joined fields."""

from __future__ import annotations

import numpy as np

from merge_env.sim.episodes import cat_params
from merge_env.sim.packing import kernel_args, packed_kernel_args, take_params
from merge_env.sim.sampling import sample_scenarios


def _fresh(params):
    """Kernel arguments packed from ``params``' fields (a copy without the cache)."""
    return kernel_args(params.take(np.arange(params.seeds.shape[0])))


def _assert_same(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape
        assert g.flags.c_contiguous
        np.testing.assert_array_equal(g, w)


def test_take_params_carries_packed_kernel_args():
    _, params, _ = sample_scenarios([11, 12, 13, 14], "i80_congested", None, n_steps=5)
    assert packed_kernel_args(take_params(params, [0, 1])) is None  # nothing packed: nothing carried
    kernel_args(params)
    rows = [3, 1, 1, 0]  # reordered and repeated (a branch repeats a scene per plan)
    taken = take_params(params, rows)
    _assert_same(packed_kernel_args(taken), _fresh(taken))
    assert int(taken.seeds[0]) == int(params.seeds[3])


def test_cat_params_concatenates_packed_kernel_args():
    _, a, _ = sample_scenarios([21, 22], "us101_moderate", None, n_steps=5)
    _, b, _ = sample_scenarios([23], "us101_moderate", None, n_steps=5)
    assert packed_kernel_args(cat_params([a, b])) is None
    kernel_args(a), kernel_args(b)
    joined = cat_params([a, b])
    _assert_same(packed_kernel_args(joined), _fresh(joined))
    np.testing.assert_array_equal(joined.seeds, np.concatenate([a.seeds, b.seeds]))
