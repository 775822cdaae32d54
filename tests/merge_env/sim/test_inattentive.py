"""Issue 22's inattentive targets (``TargetModel.inattentive_share``, preset ``i80_inattentive``):
a share of 0 changes nothing, and an inattentive target does not brake for a host cutting in
until the host's whole body is in its lane."""

from dataclasses import replace

import numpy as np
import pytest

from merge_env.sim.drivers import PRESETS, TargetModel
from merge_env.sim.kernels import target_inattentive
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.simulator import SimState, sim_step, simulate_cases
from merge_env.sim.state import HOST, TARGET


def test_share_zero_is_the_old_model():
    """No target is inattentive at a share of 0 (every shipped preset), all at 1; the presets
    other than ``i80_inattentive`` keep a share of 0, and ``i80_inattentive`` is ``i80_critical``
    with only the share changed (so the same draws)."""
    courtesy = np.array([-1e9, -3.0, 0.0, 3.0])
    assert not target_inattentive(courtesy, 0.0, TargetModel().inattentive_courtesy()).any()
    assert target_inattentive(courtesy, 1.0, 0.0).all()
    for name, preset in PRESETS.items():
        assert preset.target.inattentive_share == (0.6 if name == "i80_inattentive" else 0.0), name
    crit, inatt = PRESETS["i80_critical"], PRESETS["i80_inattentive"]
    assert replace(inatt, name=crit.name, target=replace(inatt.target, inattentive_share=0.0)) == crit
    # the share's quantile of N(0, courtesy_sd = 3): 3 * Phi^-1(0.6) = +0.7600 logit units
    assert inatt.target.inattentive_courtesy() == pytest.approx(3.0 * 0.2533471031357997)
    share = target_inattentive(np.random.default_rng(0).normal(0, 3.0, 20000), 0.6,
                               inatt.target.inattentive_courtesy()).mean()
    assert share == pytest.approx(0.6, abs=0.015)
    # an explicit share of 0 on a calibrated preset gives its cases bit for bit
    base = PRESETS["i80_congested"]
    zero = replace(base, target=replace(base.target, inattentive_share=0.0))
    a, _ = simulate_cases([1, 2, 3], base)
    b, _ = simulate_cases([1, 2, 3], zero)
    assert all(x.equals(y) for x, y in zip(a, b))
    with pytest.raises(ValueError, match="inattentive_share"):
        TargetModel(inattentive_share=1.5)


def _cut_in(preset: str, over: float, vy: float):
    """One step of a scripted cut-in on scenario seed 5: the host level with the target's
    speed, its rear 4 m ahead of the target's front, its body ``over`` m over the merge line,
    moving toward it at ``vy`` m/s; the target's courtesy set to -5 (below the 0.6 quantile,
    +0.76: inattentive where the share is 0.6). Returns the target's acceleration [m/s^2]."""
    sim, params, eps = sample_scenarios([5], preset, n_steps=1)
    params = replace(params, drivers=replace(params.drivers, courtesy=np.array([-5.0])))
    sc = sim.scene
    x, y, v, a, vy_ = sc.x.copy(), sc.y.copy(), sc.v.copy(), sc.a.copy(), sc.vy.copy()
    x[0, HOST] = x[0, TARGET] + sc.length[0, HOST] + 4.0
    y[0, HOST] = params.road.merge_edge - over + 0.5 * sc.width[0, HOST]
    v[0, HOST], vy_[0, HOST], a[0, :] = v[0, TARGET], vy, 0.0
    scene = replace(sc, x=x, y=y, v=v, a=a, vy=vy_)
    return sim_step(SimState(scene, sim.drivers), params, eps[:, 0]).scene.a[0, TARGET]


def test_inattentive_target_does_not_brake_for_a_cut_in():
    """The same scripted cut-in on ``i80_critical`` (share 0) and ``i80_inattentive``: a host
    0.5 m over the line and changing lanes makes the attentive target brake; the inattentive
    one accelerates exactly as with the host 1 m short of the line and not moving (not in its
    lane at all). Once the host's whole body is in the lane (over by more than its width) both
    brake alike."""
    attentive = _cut_in("i80_critical", 0.5, -1.0)
    inattentive = _cut_in("i80_inattentive", 0.5, -1.0)
    unseen = _cut_in("i80_inattentive", -1.0, 0.0)
    assert attentive < -0.5 < 0.0 < inattentive
    assert inattentive == unseen
    assert _cut_in("i80_inattentive", 2.5, -1.0) == _cut_in("i80_critical", 2.5, -1.0) < -0.5
