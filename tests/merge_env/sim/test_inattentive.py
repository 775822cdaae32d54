"""Issue 22's inattentive targets (``TargetModel.inattentive_share``, presets ``i80_inattentive``
and ``us101_inattentive``): a share of 0 changes nothing, and an inattentive target does not brake
for a host cutting in until the host's whole body is in its lane. The critical presets they derive
from (``i80_critical``, ``us101_critical``) differ from their calibrated presets only in the
fields of the one derivation."""

from dataclasses import asdict, replace

import numpy as np
import pytest

from merge_env.sim.drivers import PRESETS, TargetModel
from merge_env.sim.kernels import target_inattentive
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.simulator import SimState, sim_step, simulate_cases
from merge_env.sim.state import HOST, TARGET

INATTENTIVE = {"i80_inattentive": "i80_critical", "us101_inattentive": "us101_critical"}


def _flat(obj, prefix=""):
    """A preset as ``{"road.gore": 117.8, ...}``: every leaf field by its dotted path."""
    out = {}
    for key, value in (asdict(obj) if prefix == "" else obj).items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


@pytest.mark.parametrize(("critical", "calibrated", "accel_lane"), [("i80_critical", "i80_congested", 35.0),
                                                                    ("us101_critical", "us101_moderate", 60.0)])
def test_critical_presets_differ_only_in_the_derivation(critical, calibrated, accel_lane):
    """``<site>_critical`` is its calibrated preset with only the derivation's fields changed: the
    target's refusal terms, a ramp of ``accel_lane`` m of acceleration lane (35 m on I-80, 60 m on
    US-101) + 30 m taper from the gore, smaller initial gaps; traffic, drivers, host and the rest
    of the road are the calibrated ones."""
    crit, base = _flat(PRESETS[critical]), _flat(PRESETS[calibrated])
    changed = {k for k in base if crit[k] != base[k]}
    assert changed == {"name", "road.ramp_end", "road.taper_end", "target.bias", "target.courtesy_sd",
                       "target.c_urgency", "target.c_nudge", "target.c_standoff", "gap_factor"}
    assert crit["road.ramp_end"] == base["road.gore"] + accel_lane
    assert crit["road.taper_end"] == base["road.gore"] + (accel_lane + 30.0)
    assert (crit["target.bias"], crit["target.courtesy_sd"], crit["gap_factor"]) == (-2.0, 3.0, (0.6, 1.1))
    assert (crit["target.c_urgency"], crit["target.c_nudge"], crit["target.c_standoff"]) == (0.5, 0.5, 0.1)
    assert crit["target.inattentive_share"] == 0.0


def test_share_zero_is_the_old_model():
    """No target is inattentive at a share of 0 (every shipped preset), all at 1; the presets
    other than the inattentive ones keep a share of 0, and each inattentive preset is its critical
    preset with only the share changed (so the same draws)."""
    courtesy = np.array([-1e9, -3.0, 0.0, 3.0])
    assert not target_inattentive(courtesy, 0.0, TargetModel().inattentive_courtesy()).any()
    assert target_inattentive(courtesy, 1.0, 0.0).all()
    for name, preset in PRESETS.items():
        assert preset.target.inattentive_share == (0.6 if name in INATTENTIVE else 0.0), name
    for inatt_name, crit_name in INATTENTIVE.items():
        crit, inatt = PRESETS[crit_name], PRESETS[inatt_name]
        assert replace(inatt, name=crit.name, target=replace(inatt.target, inattentive_share=0.0)) == crit
    inatt = PRESETS["i80_inattentive"]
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


@pytest.mark.parametrize(("inatt", "crit"), sorted(INATTENTIVE.items()))
def test_inattentive_target_does_not_brake_for_a_cut_in(inatt, crit):
    """The same scripted cut-in on the critical preset (share 0) and its inattentive one: a host
    0.5 m over the line and changing lanes makes the attentive target brake; the inattentive
    one accelerates exactly as with the host 1 m short of the line and not moving (not in its
    lane at all). Once the host's whole body is in the lane (over by more than its width) both
    brake alike."""
    attentive = _cut_in(crit, 0.5, -1.0)
    inattentive = _cut_in(inatt, 0.5, -1.0)
    unseen = _cut_in(inatt, -1.0, 0.0)
    assert attentive < -0.5 < 0.0 < inattentive
    assert inattentive == unseen
    assert _cut_in(inatt, 2.5, -1.0) == _cut_in(crit, 2.5, -1.0) < -0.5
