"""Preset files: every shipped preset survives a JSON round trip; bad files name the field."""

from __future__ import annotations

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


@pytest.mark.parametrize("name", ["i80_congested", "us101_moderate"])
def test_shipped_calibrations_are_the_registered_presets(name):
    path = resources.files("merge_env.sim").joinpath("calibrations", f"{name}.json")
    doc = json.loads(path.read_text())
    # the file is what save_preset writes for the registered preset (the numbers live only there)
    assert doc["preset"] == preset_to_dict(PRESETS[name]) and PRESETS[name].name == name
    cal = doc["calibration"]
    assert cal["base_preset"] == name and cal["trials"] >= 100 and cal["loss_after"] < cal["loss_before"]
    # every fitted parameter the provenance names is a parameter of the preset
    host, target = PRESETS[name].host, PRESETS[name].target
    for key in cal["params"]:
        group, _, field = key.partition(".")
        if field:
            assert hasattr({"host": host, "target": target}[group], field), key
        else:
            assert hasattr(PRESETS[name], group), key
