"""Preset files: every shipped preset survives a JSON round trip; bad files name the field."""

from __future__ import annotations

import dataclasses
import json
from importlib import resources

import pytest

from merge_env.sim.drivers import PRESETS
from merge_env.sim.preset_files import load_preset, preset_to_dict, save_preset


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_round_trip_equals_the_preset(tmp_path, name):
    path = save_preset(PRESETS[name], tmp_path / f"{name}.json", calibration={"note": "x"})
    assert load_preset(path) == PRESETS[name]
    assert json.loads(path.read_text())["calibration"] == {"note": "x"}


def test_invalid_value_names_file_and_field(tmp_path):
    path = save_preset(PRESETS["i80_congested"], tmp_path / "p.json")
    doc = json.loads(path.read_text())
    doc["preset"]["host"]["crit_lead_median"] = -1.0
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"p\.json: preset\.host: HostModel\.crit_lead_median"):
        load_preset(path)
    path.write_text("{}")
    with pytest.raises(ValueError, match="not a mergebench preset file"):
        load_preset(path)


@pytest.mark.parametrize("name", ["i80_congested", "us101_moderate", "i80_congested_aux", "us101_moderate_aux"])
def test_shipped_calibrations_are_the_registered_presets(name):
    path = resources.files("merge_env.sim").joinpath("calibrations", f"{name}.json")
    doc = json.loads(path.read_text())
    # the file is what save_preset writes for the registered preset (the numbers live only there)
    assert doc["preset"] == preset_to_dict(PRESETS[name]) and PRESETS[name].name == name
    cal = doc["calibration"]
    assert cal["base_preset"] == name.removesuffix("_aux") and cal["trials"] >= 100 and cal["loss_after"] < cal["loss_before"]
    _assert_params_are_fields(PRESETS[name], cal["params"])


def _assert_params_are_fields(preset, params):
    """Every parameter a provenance names (``host.x``, ``target.x`` or a preset field) is a
    parameter of ``preset``."""
    groups = {"host": preset.host, "target": preset.target}
    for key in params:
        group, _, field = key.partition(".")
        assert hasattr(groups[group], field) if field else hasattr(preset, group), key


@pytest.mark.parametrize("name, base", [("us101_moderate_r10", "us101_moderate_aux"),
                                        ("us101_moderate_r11", "us101_moderate_r10"),
                                        ("us101_moderate_r13", "us101_moderate_r11"),
                                        ("us101_moderate_r15", "us101_moderate_r13")])
def test_searched_candidate_is_the_registered_preset(name, base):
    """The candidates of issue 24's searches under the acceptance rule (round 10 from
    ``us101_moderate_aux``, each later one from the one before; not ``calibrate`` studies): the file is what
    ``save_preset`` writes for the registered preset, on its base's road and IDM, with the three
    round-10 host terms on, and only the fields its provenance names moved from the base."""
    path = resources.files("merge_env.sim").joinpath("calibrations", f"{name}.json")
    doc = json.loads(path.read_text())
    preset, prev = PRESETS[name], PRESETS[base]
    assert doc["preset"] == preset_to_dict(preset) and preset.name == name
    assert doc["calibration"]["base_preset"] == base
    assert preset.road == prev.road and preset.idm == prev.idm
    host, target = preset.host, preset.target
    assert host.aux_gain_spread > 0 and host.aux_speed_floor > 0 and host.pass_gain_cut > 0
    searched = set(doc["calibration"]["params"])
    _assert_params_are_fields(preset, searched)
    if "traffic_speed" not in searched:
        assert preset.traffic_speed == prev.traffic_speed
    for group, now, before in (("host", host, prev.host), ("target", target, prev.target)):
        for f in dataclasses.fields(now):
            if f"{group}.{f.name}" not in searched:
                assert getattr(now, f.name) == getattr(before, f.name), f"{group}.{f.name}"


def _set(path: str, value):
    """A change to the preset document: ``preset.<path> = value`` (``version`` / ``-version``
    at the top)."""

    def change(doc):
        if path == "-version":
            del doc["version"]
            return
        keys = path.split(".")
        node = doc if keys[0] == "version" else doc["preset"]
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        last = keys[-1]
        node[int(last) if last.isdigit() else last] = value

    return change


@pytest.mark.parametrize(("path", "value", "message"), [
    ("target.bias", None, r"preset\.target\.bias: must be a finite number, got null"),
    ("target.bias", True, r"preset\.target\.bias: must be a finite number, got true"),
    ("target.bias", "x", r"preset\.target\.bias: must be a finite number, got \"x\""),
    ("target.bias", 10**400, r"preset\.target\.bias: must be at most 1e\+06 in magnitude, got a 401-digit integer"),
    ("idm.v0", [-32.0, 6.0, 20.0, 44.0], r"preset\.idm: IDMDistribution\.v0: need 0 < lo <= mean <= hi"),
    ("idm.T", [0, 0, 0, 0], r"IDMDistribution\.T: need 0 < lo <= mean <= hi and sd >= 0"),
    ("idm.a", [1.0, 0.4, 3.0, 2.0], r"IDMDistribution\.a: need 0 < lo <= mean <= hi"),
    ("idm.delta", -4.0, r"IDMDistribution\.delta: must lie in \(0, 20\]"),
    ("idm.s0", [2.0, 0.9, 1.0], r"preset\.idm\.s0: must hold 4 items, got 3"),
    ("wave_period", [-30.0, 60.0], r"DriverPreset\.wave_period: need 0 < lo <= hi"),
    ("gap_factor", [2.0, 1.0], r"DriverPreset\.gap_factor: need 0 < lo <= hi"),
    ("host.nudge_max", -1.0, r"HostModel\.nudge_max: must be >= 0\.2 m"),
    ("host.safe_decel", -3.0, r"HostModel\.safe_decel: must be positive"),
    ("target.noise_sd", -0.8, r"TargetModel\.noise_sd: must be >= 0"),
    ("name", 5, r"preset\.name: must be a non-empty string, got 5"),
    ("road.name", "x" * 10_000, r"preset\.road\.name: must be at most 100 characters, got 10000"),
    ("road.main_lanes", [5.5, 6], r"preset\.road\.main_lanes\[0\]: must be an integer, got 5\.5"),
    ("version", 99, r"version: unknown preset-file version 99 \(this package reads 1\)"),
    ("-version", None, r"version: missing"),
])  # fmt: skip
def test_every_field_is_typed_finite_and_range_checked_at_load(tmp_path, path, value, message):
    p = save_preset(PRESETS["i80_congested"], tmp_path / "p.json")
    doc = json.loads(p.read_text())
    _set(path, value)(doc)
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=rf"^{p}: .*{message}"):
        load_preset(p)


@pytest.mark.parametrize("item", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_tuple_items_name_the_item(tmp_path, item):
    p = save_preset(PRESETS["i80_congested"], tmp_path / "p.json")
    text = p.read_text()
    doc = json.loads(text)
    doc["preset"]["traffic_speed"][2] = "@@"
    p.write_text(json.dumps(doc).replace('"@@"', item))
    with pytest.raises(ValueError, match=r"preset\.traffic_speed\[2\]: must be a finite number"):
        load_preset(p)


def test_deep_huge_and_oversized_files_are_one_line_errors(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text('{"format": "mergebench-preset", "version": 1, "preset": ' + "[" * 100_000
                 + "]" * 100_000 + "}")
    with pytest.raises(ValueError, match="JSON nested too deeply"):
        load_preset(p)
    p.write_text(" " * (2 << 20))
    with pytest.raises(ValueError, match=r"larger than a preset file can be \(1048576 bytes\)"):
        load_preset(p)
    p.write_text('{"format": "mergebench-preset", "version": 1, "preset": {"name": ' + "9" * 5000 + "}}")
    with pytest.raises(ValueError, match="not a valid preset file"):
        load_preset(p)


def test_a_bad_preset_file_stops_simulate_before_anything_is_written(tmp_path, capsys):
    """``"bias": null`` simulated as NaN (19 pass / 1 yield instead of 4 / 16, exit 0)."""
    from eval.cli import main

    p = save_preset(PRESETS["i80_congested"], tmp_path / "p.json")
    doc = json.loads(p.read_text())
    doc["preset"]["target"]["bias"] = None
    p.write_text(json.dumps(doc))
    out = tmp_path / "run"
    assert main(["simulate", "--cases", "2", "--preset-file", str(p), "--out", str(out),
                 "--no-progress", "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mergebench simulate: error: {p}: preset.target.bias: must be a finite number, got null"]
    assert not out.exists()
