"""Calibration: recovering known parameters, resuming a study, the CLI's outputs."""

from __future__ import annotations

import json
import math
import re
import sqlite3

import optuna
import pytest

from eval.cli import main
from merge_env.backends import BackendConfig
from merge_env.calibration.fit import (
    ParamSpec,
    apply_params,
    calibrate,
    evaluate_preset,
    study_lock,
    target_loss,
    target_rows,
)
from merge_env.sim.drivers import get_preset
from merge_env.sim.preset_files import load_preset, save_preset

SPEED = (ParamSpec("traffic_speed", 0.8, 1.6, mode="scale"),)


def test_apply_params_sets_and_scales():
    base = get_preset("i80_congested")
    p = apply_params(base, (*SPEED, ParamSpec("host.crit_lead_median", 0.1, 1.0)),
                     {"traffic_speed": 1.5, "host.crit_lead_median": 0.5})
    assert p.traffic_speed == pytest.approx(tuple(1.5 * v for v in base.traffic_speed))
    assert p.host.crit_lead_median == 0.5 and p.host.crit_lag_median == base.host.crit_lag_median
    with pytest.raises(ValueError, match="no field"):
        apply_params(base, (ParamSpec("host.nonsense", 0, 1),), {"host.nonsense": 0.5})


def test_loss_is_zero_on_the_targets_and_grows_away():
    stats = {"merger_speed": {"p50": 4.0}, "accepted_lag_gap_s": {"p50": 2.0, "p10": 1.0}}
    targets = {"quantities": stats}
    assert target_loss(stats, targets) == 0.0
    off = {"merger_speed": {"p50": 4.5}, "accepted_lag_gap_s": {"p50": 2.0, "p10": 1.0}}
    # (0.5 / max(4, 0.5))^2 over three target rows
    assert target_loss(off, targets) == pytest.approx((0.5 / 4.0) ** 2 / 3)


def test_calibration_recovers_a_known_traffic_speed(tmp_path):
    base = get_preset("i80_congested")
    known = apply_params(base, SPEED, {"traffic_speed": 1.3})
    stats, _, _ = evaluate_preset(known, range(500, 560))  # other scenarios than the fit's
    targets = {"quantities": {k: {q: stats[k][q] for q in ("p25", "p50", "p75")}
                              for k in ("merger_speed", "state_speed")}}
    res = calibrate(base, targets, 12, storage=f"sqlite:///{tmp_path / 's.db'}", space=SPEED,
                    n_cases=60, seed=1, progress=False)
    assert res.params["traffic_speed"] == pytest.approx(1.3, abs=0.15)
    assert res.loss_after < res.loss_before
    assert res.n_trials == 12


def test_cli_writes_a_preset_that_simulate_accepts(tmp_path, capsys):
    out = tmp_path / "cal" / "p.json"
    targets = tmp_path / "t.json"
    targets.write_text(json.dumps({"source": "hand", "quantities": {"merger_speed": {"p50": 5.0}}}))
    args = ["calibrate", "--preset", "i80_congested", "--targets", str(targets), "--trials", "2",
            "--cases", "20", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    doc = json.loads(out.read_text())
    assert doc["calibration"]["trials"] == 2 and doc["calibration"]["targets"] == "hand"
    preset = load_preset(out)
    assert preset.name == "p"  # the file's name labels the calibrated preset (issue 24)
    md = out.with_suffix(".md").read_text()
    assert "| merger_speed | p50 | 5 |" in md
    assert out.with_suffix(".db").is_file()
    # a second run with more trials continues the same study
    assert main([*args[:6], "3", *args[7:]]) == 0
    assert json.loads(out.read_text())["calibration"]["trials"] == 3
    sim = tmp_path / "sim"
    assert main(["simulate", "--cases", "3", "--out", str(sim), "--preset-file", str(out),
                 "--workers", "1", "--no-progress"]) == 0
    from merge_env.data.cases import read_cases

    cases = read_cases(sim)
    assert len(cases) == 3
    assert cases[0].meta["param_traffic_speed"] >= preset.traffic_speed[2] - 1e-9
    assert {c.meta["preset"] for c in cases} == {"p"}
    assert all(re.fullmatch(r"sim/p-[0-9a-f]{8}/s\d+", c.case_id) for c in cases)


def test_cli_params_fits_only_the_named_parameters(tmp_path, capsys):
    """``--params`` restricts the fit to part of the default space (issue 24's recalibration of
    the new term alone); the other fields keep the base preset's values; a name outside the space
    is a one-line error (exit 2) naming the flag."""
    out = tmp_path / "p.json"
    targets = tmp_path / "t.json"
    targets.write_text(json.dumps({"source": "hand", "quantities": {"state_lag_dv": {"p50": -2.0}}}))
    args = ["calibrate", "--preset", "us101_moderate", "--targets", str(targets), "--trials", "3",
            "--cases", "20", "--out", str(out), "--no-progress",
            "--params", "host.sync_distance,host.aux_speed_gain"]
    assert main(args) == 0
    doc = json.loads(out.read_text())
    assert sorted(doc["calibration"]["params"]) == ["host.aux_speed_gain", "host.sync_distance"]
    base, fitted = get_preset("us101_moderate"), load_preset(out)
    assert fitted.target == base.target and fitted.traffic_speed == base.traffic_speed
    rest = {k: v for k, v in vars(fitted.host).items() if k not in ("sync_distance", "aux_speed_gain")}
    assert rest == {k: v for k, v in vars(base.host).items() if k in rest}
    capsys.readouterr()
    assert main([*args[:-1], "host.sync_distance,host.nonsense"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--params: unknown parameter 'host.nonsense'" in err


def test_cli_params_names_the_optional_round_10_terms(tmp_path, capsys):
    """Issue 24's round-10 host terms are not in the default space (a default fit searches what
    it always searched) but ``--params`` may name them: the study searches them in their ranges,
    the fit takes a tried value, and every other field keeps the base preset's."""
    from merge_env.calibration.fit import DEFAULT_SPACE, OPTIONAL_SPACE

    names = ["host.aux_gain_spread", "host.pass_gain_cut"]
    assert not {s.path for s in DEFAULT_SPACE} & {s.path for s in OPTIONAL_SPACE}
    assert set(names) <= {s.path for s in OPTIONAL_SPACE}
    out = tmp_path / "p.json"
    targets = tmp_path / "t.json"
    targets.write_text(json.dumps({"source": "hand", "quantities": {"state_lag_dv": {"p10": -5.6}}}))
    assert main(["calibrate", "--preset", "us101_moderate_aux", "--targets", str(targets),
                 "--trials", "2", "--cases", "20", "--out", str(out), "--no-progress",
                 "--params", ",".join(names)]) == 0
    doc = json.loads(out.read_text())
    assert sorted(doc["calibration"]["params"]) == names
    base, fitted = get_preset("us101_moderate_aux"), load_preset(out)
    assert (base.host.aux_gain_spread, base.host.pass_gain_cut) == (0.0, 0.0)
    storage = f"sqlite:///{out.with_suffix('.db')}"
    (summary,) = optuna.get_all_study_summaries(storage)
    tried = [t.params for t in optuna.load_study(study_name=summary.study_name, storage=storage).trials]
    assert len(tried) == 2 and all(sorted(t) == names for t in tried)
    spec = {s.path: s for s in OPTIONAL_SPACE}
    assert any(t[n] > 0.0 for t in tried for n in names)  # the sampler moved them off 0
    assert all(spec[n].low <= t[n] <= spec[n].high for t in tried for n in names)
    assert fitted.host.aux_gain_spread in {t["host.aux_gain_spread"] for t in tried}
    assert fitted.host.pass_gain_cut in {t["host.pass_gain_cut"] for t in tried}
    rest = {k: v for k, v in vars(fitted.host).items() if k not in ("aux_gain_spread", "pass_gain_cut")}
    assert rest == {k: v for k, v in vars(base.host).items() if k in rest}
    assert fitted.target == base.target


def test_cli_rejects_a_bad_preset_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "mergebench-preset", "version": 1,
                               "preset": {"name": "x", "hostt": {}}}))
    assert main(["simulate", "--cases", "1", "--out", str(tmp_path / "o"), "--preset-file",
                 str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "hostt" in err and len(err.strip().splitlines()) == 1


def _study(storage):
    st = optuna.load_study(study_name="calibrate-i80_congested", storage=storage)
    return [(t.params, t.value) for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE]


def test_batched_trials_same_study_on_local_pool_and_ray(tmp_path, ray_local):
    targets = {"quantities": {"merger_speed": {"p50": 6.0}}}
    runs = {}
    for name, be in (("pool", BackendConfig(workers=2)), ("ray", BackendConfig(kind="ray", workers=2))):
        storage = f"sqlite:///{tmp_path / (name + '.db')}"
        res = calibrate("i80_congested", targets, 4, storage=storage, space=SPEED, n_cases=20,
                        progress=False, backend=be, batch=2)
        assert res.n_trials == 4
        runs[name] = _study(storage)
    assert runs["pool"] == runs["ray"] and len(runs["pool"]) == 4


@pytest.mark.parametrize(("batched", "n_done"), [(False, 3), (True, 2)], ids=["sequential", "batched"])
def test_interrupted_study_resumes(tmp_path, batched, n_done):
    """Interrupted before trial 3 (batched: in the second batch, trials 2 and 3), a second run
    continues the same study: the finished trials are kept as they were, the rest are run."""
    storage = f"sqlite:///{tmp_path / 's.db'}"
    targets = {"quantities": {"merger_speed": {"p50": 6.0}}}
    how = {"backend": BackendConfig(workers=2), "batch": 2} if batched else {}

    def interrupt(number):
        if number == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        calibrate("i80_congested", targets, 6, storage=storage, space=SPEED, n_cases=20,
                  progress=False, objective_hook=interrupt, **how)
    done = _study(storage)
    assert len(done) == n_done
    res = calibrate("i80_congested", targets, 6, storage=storage, space=SPEED, n_cases=20,
                    progress=False, **how)
    assert res.n_trials == 6 and len(_study(storage)) == 6 and _study(storage)[:n_done] == done
    # ... and is the study an uninterrupted run makes: the sampler's state was restored (a
    # reseeded sampler replayed its first draws; issue 24)
    whole = f"sqlite:///{tmp_path / 'whole.db'}"
    calibrate("i80_congested", targets, 6, storage=whole, space=SPEED, n_cases=20,
              progress=False, **how)
    assert _study(storage) == _study(whole)


def test_sampler_state_is_json_and_a_pickled_one_is_never_loaded(tmp_path, monkeypatch):
    """The sampler's state is kept as JSON random states: a study whose saved state is a pickle
    (an earlier version's, or a hostile file's) is refused in one line, never unpickled."""
    import base64
    import pickle

    storage = f"sqlite:///{tmp_path / 's.db'}"
    targets = {"quantities": {"merger_speed": {"p50": 6.0}}}
    calibrate("i80_congested", targets, 3, storage=storage, space=SPEED, n_cases=20, progress=False)
    st = optuna.load_study(study_name="calibrate-i80_congested", storage=storage)
    state = st.user_attrs["mergebench_sampler"]
    assert json.loads(json.dumps(state)) == state and state  # plain JSON, one entry per RandomState
    assert all(v[0] == "MT19937" and len(v[1]) == 624 for v in state.values())

    class Boom:
        def __reduce__(self):
            return (pytest.fail, ("a pickled sampler state was loaded",))

    st.set_user_attr("mergebench_sampler", base64.b64encode(pickle.dumps(Boom())).decode())
    with pytest.raises(ValueError, match=r"saved sampler state does not fit .* --new-study"):
        calibrate("i80_congested", targets, 4, storage=storage, space=SPEED, n_cases=20,
                  progress=False)


def _cli(tmp_path, *extra, targets=None):
    if targets is None:
        targets = tmp_path / "t.json"
        if not targets.exists():
            targets.write_text(json.dumps({"source": "hand",
                                           "quantities": {"merger_speed": {"p50": 5.0}}}))
    return ["calibrate", "--targets", str(targets), "--trials", "2", "--cases", "20",
            "--out", str(tmp_path / "cal" / "p.json"), "--no-progress", *extra]


def _err(capsys):
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_cli_refuses_a_study_run_with_other_targets_preset_or_cases(tmp_path, capsys):
    """Issue 24: the study key was only the preset name, so a run with other --targets,
    --preset-file or --cases continued (and reported) the old study."""
    assert main(_cli(tmp_path)) == 0
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"source": "b", "quantities": {"merger_speed": {"p50": 7.0}}}))
    capsys.readouterr()
    assert main(_cli(tmp_path, targets=other)) == 2
    err = _err(capsys)
    assert "study 'calibrate-i80_congested'" in err and "other targets (" in err
    assert "--new-study" in err and "cases per trial" not in err
    assert main([*_cli(tmp_path)[:-1], "--cases", "30", "--no-progress"]) == 2
    assert "other cases per trial (20 vs 30)" in _err(capsys)
    # issue 24: the loss scale decides the losses, so it is part of the study's fingerprint
    assert main(_cli(tmp_path, "--loss", "tolerance")) == 2
    assert "other loss definition (" in _err(capsys)
    # a preset file of the same name (its file's) with other contents is another base
    base = tmp_path / "mine" / "i80_congested.json"
    base.parent.mkdir()
    save_preset(apply_params(get_preset("i80_congested"), SPEED, {"traffic_speed": 1.1}), base)
    assert main([*_cli(tmp_path), "--preset-file", str(base)]) == 2
    assert "other base preset (" in _err(capsys)
    assert main(_cli(tmp_path, "--new-study", targets=other)) == 0
    doc = json.loads((tmp_path / "cal" / "p.json").read_text())
    assert doc["calibration"]["trials"] == 2 and doc["calibration"]["targets"] == "b"
    assert doc["calibration"]["loss"] == "relative"


def test_cli_refuses_a_second_run_on_a_locked_study(tmp_path, capsys):
    db = tmp_path / "cal" / "p.db"
    db.parent.mkdir()
    with study_lock(f"sqlite:///{db}"):
        assert main(_cli(tmp_path)) == 2
    assert "another calibrate run is using this study" in _err(capsys)
    assert not (tmp_path / "cal" / "p.json").exists()


@pytest.mark.parametrize("kind", ["text", "empty", "foreign", "corrupt"])
def test_cli_never_modifies_a_file_that_is_not_an_optuna_study(tmp_path, capsys, kind):
    db = tmp_path / "cal" / "p.db"
    db.parent.mkdir()
    if kind == "foreign":
        con = sqlite3.connect(db)
        con.execute("CREATE TABLE measurements (x REAL)")
        con.commit()
        con.close()
    elif kind == "corrupt":  # an SQLite header over garbage
        db.write_bytes(b"SQLite format 3\x00" + bytes(range(256)) * 8)
    else:
        db.write_bytes(b"" if kind == "empty" else b"my notes, not a database\n")
    before = db.read_bytes()
    assert main(_cli(tmp_path)) == 2
    err = _err(capsys)
    assert ("cannot read" if kind == "corrupt" else "not an optuna study") in err and str(db) in err
    assert db.read_bytes() == before and not (tmp_path / "cal" / "p.json").exists()


def test_cli_bad_storage_url_is_one_line(tmp_path, capsys):
    assert main([*_cli(tmp_path), "--storage", "nosuchdb://x/y"]) == 2
    assert "storage nosuchdb://x/y:" in _err(capsys)


def test_cli_skips_targets_without_finite_values(tmp_path, capsys):
    """Issue 24: a stats.json target with a NaN quantity made every trial's loss NaN and the
    run ended with optuna's 'Record does not exist.'"""
    targets = tmp_path / "stats.json"
    targets.write_text('{"source": "real", "quantities": {"merger_speed": {"p50": 5.0, "n": 9}, '
                       '"state_speed": {"p50": NaN, "p90": null, "n": 0}}}')
    assert main(_cli(tmp_path, targets=targets)) == 0
    assert "targets without finite values left out: state_speed" in capsys.readouterr().err
    doc = json.loads((tmp_path / "cal" / "p.json").read_text())
    assert math.isfinite(doc["calibration"]["loss_after"])


def test_a_share_is_a_target_by_its_mean_only():
    rows = target_rows({"quantities": {"let_by_share": {"p10": 0, "p50": 0, "p90": 1,
                                                        "mean": 0.365, "n": 52},
                                       "merger_speed": {"p50": 5.0}}})
    assert rows == [("let_by_share", "mean", 0.365), ("merger_speed", "p50", 5.0)]
