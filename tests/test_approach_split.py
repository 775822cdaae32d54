"""Smoke test of ``tools/approach_split.py`` (issue 24 round 8's split of the approach states)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PRESET = str(ROOT / "merge_env/sim/calibrations/us101_moderate_aux.json")


def _tool():
    spec = importlib.util.spec_from_file_location("approach_split", ROOT / "tools/approach_split.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(capsys, *args):
    assert _tool().main([PRESET, "--seeds", "100000:100030", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_split_by_outcome_and_decision(capsys):
    out = _run(capsys, "--phases")
    assert 0 <= out["within"] <= 30 and out["cases"] == out["yield"]["cases"] + out["pass"]["cases"] > 20
    assert out["yield"]["lag_frames_share"] + out["pass"]["lag_frames_share"] == pytest.approx(1.0, abs=2e-3)
    assert sum(p["frames_share"] for p in out["phases"].values()) == pytest.approx(1.0, abs=1e-2)
    assert any(k.startswith("pass case, pass ") for k in out["phases"])


def test_set_changes_the_preset(capsys):
    base = _run(capsys)
    changed = _run(capsys, "--set", "host.drop_speed=5.5", "--set", "host.patience=0:1")
    assert changed["changes"] == ["host.drop_speed=5.5", "host.patience=0:1"]
    assert changed["pass"] != base["pass"]
    with pytest.raises(SystemExit, match="FIELD=VALUE"):
        _tool().with_fields(None, ["host.drop_speed"])
