"""The declared draws: laws, the two stream layouts, and the scene sampler built on them."""

from dataclasses import fields, replace

import numpy as np
import pytest

from merge_env.sim import draws
from merge_env.sim.draws import (
    ClippedLogNormal,
    ClippedNormal,
    Dims,
    Layout,
    Per,
    Sampled,
    ScaledNormal,
    StandardNormal,
    Uniform,
    draw,
)
from merge_env.sim.drivers import DRIVER_DRAWS, DriverParams, get_preset, sample_driver_params
from merge_env.sim.sampling import DESIRED_OVER_TRAFFIC, SCENE_DRAWS, draw_scenes
from merge_env.sim.simulator import sample_scenarios

SPECS = (
    ("a", Sampled(ClippedNormal(lambda p: (10.0, 2.0, 8.0, 11.0)), Per.VEHICLE)),
    ("b", Sampled(ClippedLogNormal(lambda p: (0.5, 0.3, (0.4, 0.7))))),
    ("c", Sampled(Uniform(lambda p: ([0.0, 5.0], [1.0, 6.0])), Per.GIVEN)),
    ("d", Sampled(Uniform(lambda p: (2.0, 4.0)), Per.LANE, scale="b")),
    ("e", Sampled(ScaledNormal(lambda p: 3.0))),
    ("f", Sampled(StandardNormal(), Per.GIVEN)),
)
DIMS = Dims(B=1, V=3, L=2, sizes={"c": 2, "f": 4})


def test_known_values_of_one_scenario():
    """Each law applied to the stream drawn call by call (normals, uniforms, normals)."""
    got = draw(SPECS, None, DIMS, [np.random.default_rng(7)], Layout.PER_SCENARIO)
    rng = np.random.default_rng(7)
    z = rng.standard_normal(4)  # a (3) and b (1), one call
    u = rng.uniform([0.0, 5.0, 2.0, 2.0], [1.0, 6.0, 4.0, 4.0])  # c (2) and d (2)
    z2 = rng.standard_normal(5)  # e (1) and f (4)
    b = np.clip(0.5 * np.exp(0.3 * z[3]), 0.4, 0.7)
    assert np.array_equal(got["a"][0], np.clip(10.0 + 2.0 * z[:3], 8.0, 11.0))
    assert np.array_equal(got["b"], [b])
    assert np.array_equal(got["c"][0], u[:2]) and 5.0 <= got["c"][0, 1] < 6.0
    assert np.array_equal(got["d"][0], b * u[2:])
    assert np.array_equal(got["e"], [3.0 * z2[0]]) and np.array_equal(got["f"][0], z2[1:])
    assert got["a"].shape == (1, 3) and got["b"].shape == (1,) and got["d"].shape == (1, 2)


def test_layouts_agree_for_one_scenario_and_differ_for_more(monkeypatch):
    one = draw(SPECS, None, DIMS, np.random.default_rng(3), Layout.FIELD_MAJOR)
    per = draw(SPECS, None, DIMS, [np.random.default_rng(3)], Layout.PER_SCENARIO)
    monkeypatch.setattr(draws, "AFFINE_UNIFORM", False)
    slow = draw(SPECS, None, DIMS, [np.random.default_rng(3)], Layout.PER_SCENARIO)
    for k in one:
        assert np.array_equal(one[k], per[k]) and np.array_equal(one[k], slow[k]), k
    dims2 = replace(DIMS, B=2)
    fm = draw(SPECS, None, dims2, np.random.default_rng(3), Layout.FIELD_MAJOR)
    ps = draw(SPECS, None, dims2, [np.random.default_rng(3), np.random.default_rng(4)],
              Layout.PER_SCENARIO)
    # field-major: scenario 1's a follows scenario 0's in the same call; per scenario: its own stream
    z = np.random.default_rng(3).standard_normal(6)
    assert np.array_equal(fm["a"], np.clip(10.0 + 2.0 * z.reshape(2, 3), 8.0, 11.0))
    assert np.array_equal(ps["a"][0], one["a"][0]) and not np.array_equal(ps["a"][1], fm["a"][1])
    with pytest.raises(ValueError, match="expected 2 generators, got 1"):
        draw(SPECS, None, dims2, [np.random.default_rng(3)], Layout.PER_SCENARIO)


def test_a_declaration_added_last_keeps_the_earlier_draws():
    """Adding a sampled parameter is one declaration; declared last it changes nothing before it."""
    more = (*SPECS, ("g", Sampled(Uniform(lambda p: (0.0, 1.0)))))
    a = draw(SPECS, None, DIMS, [np.random.default_rng(1)], Layout.PER_SCENARIO)
    b = draw(more, None, DIMS, [np.random.default_rng(1)], Layout.PER_SCENARIO)
    assert all(np.array_equal(a[k], b[k]) for k in a) and 0.0 <= b["g"][0] < 1.0


def test_driver_fields_are_declared_in_draw_order():
    names = [n for n, _ in DRIVER_DRAWS]
    assert names == [f.name for f in fields(DriverParams) if f.name != "delta"]
    assert names[:6] == ["v0", "T", "a", "b", "s0", "traffic_speed"]
    assert [n for n, _ in SCENE_DRAWS][-1] == "eps"


@pytest.mark.parametrize("preset", ["i80_congested", "free_flow"])
def test_a_scenario_is_a_batch_of_one_and_starts_with_the_driver_stream(preset):
    """``sample_scenarios([s])`` is row ``b`` of any batch holding ``s``, and its driver
    parameters are :func:`sample_driver_params` of ``default_rng(s)`` (desired speeds bound)."""
    p = get_preset(preset)
    seeds = [11, 4, 2**33 + 5]
    _, batch, eps_b = sample_scenarios(seeds, preset, n_steps=5)
    for b, s in enumerate(seeds):
        _, one, eps = sample_scenarios([s], preset, n_steps=5)
        ref = sample_driver_params(p, np.random.default_rng(s), 1, 13, len(p.road.main_lanes))
        for f in fields(DriverParams):
            mine, theirs = getattr(one.drivers, f.name), getattr(batch.drivers, f.name)
            if f.name == "v0":
                expect = np.maximum(ref.v0, DESIRED_OVER_TRAFFIC * ref.traffic_speed[:, None])
            else:
                expect = getattr(ref, f.name)
            assert np.array_equal(mine, expect), f.name
            assert np.array_equal(mine, theirs if np.ndim(theirs) == 0 else theirs[b:b + 1]), f.name
        assert np.array_equal(eps, eps_b[b:b + 1]) and eps.shape == (1, 5, 1)


def test_scene_sizes():
    p = get_preset("us101_moderate")
    sc = draw_scenes(p, p.road, np.array([0, 1, 2]), 4, 1)
    assert sc.x.shape == sc.length.shape == (3, 13) and sc.vl_x0.shape == (3, len(p.road.main_lanes))
    assert (sc.length >= 3.8).all() and (sc.length <= 5.6).all() and sc.eps.shape == (3, 4, 1)
    assert (sc.x[:, 2] - sc.length[:, 2] >= sc.x[:, 0] - 1e-9).all()  # the front starts ahead of the host
