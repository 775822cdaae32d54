"""Preset files: every shipped preset survives a JSON round trip; bad files name the field."""

from __future__ import annotations

import json

import pytest

from merge_env.sim.drivers import PRESETS
from merge_env.sim.preset_files import load_preset, save_preset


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


@pytest.mark.parametrize(("name", "base"), [("i80_calibrated", "i80_congested"),
                                            ("us101_calibrated", "us101_moderate")])
def test_shipped_calibration_files_are_the_calibrated_presets(name, base):
    from importlib import resources

    path = resources.files("merge_env.sim").joinpath("calibrations", f"{name}.json")
    doc = json.loads(path.read_text())
    assert load_preset(path) == PRESETS[name]
    cal = doc["calibration"]
    assert cal["base_preset"] == base and cal["trials"] >= 100 and cal["loss_after"] < cal["loss_before"]
