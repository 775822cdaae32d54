"""``mergebench study`` (eval/study.py) as a user runs it: the CLI as a subprocess on a tiny size,
the outputs read back with json / pandas; the online outcome adapter on hand-made records."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import kendalltau

from eval.cli import main
from eval.study import online_outcomes

ROOT = Path(__file__).resolve().parents[2]
MEMBERS = ["cv+temp:1", "cv+shift:-0.6", "cv+shift:0.6", "cv+mix_oracle:0.6"]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], capture_output=True, text=True,
                          env=env, timeout=600)  # fmt: skip


def _strict(text: str) -> dict:
    def bad(c: str) -> None:
        raise ValueError(f"non-strict JSON constant {c}")

    return json.loads(text, parse_constant=bad)


TINY = ["--family", *MEMBERS, "--planners", "risk", "--episodes", "3", "--train-cases", "8",
        "--test-cases", "5", "--no-progress"]  # fmt: skip


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("study") / "s"
    p = cli("study", *TINY, "--bootstrap", "40", "--out", str(out))
    assert p.returncode == 0, p.stderr
    return out


def test_outputs_read_back(study: Path) -> None:
    for name in ("study.json", "study.md", "online.parquet", "offline.parquet", "study_risk.png",
                 "report.html", "closed_loop/decisions.jsonl"):  # fmt: skip
        assert (study / name).is_file(), name
    doc = _strict((study / "study.json").read_text())
    off = {m["member"]: m for m in doc["offline"]}
    assert list(off) == MEMBERS
    base = off["cv+temp:1"]
    # shifting mass toward less / more critical patterns moves D / C the expected way
    assert off["cv+shift:-0.6"]["D"] > base["D"] and off["cv+shift:-0.6"]["C"] < base["C"]
    assert off["cv+shift:0.6"]["C"] > base["C"] and off["cv+shift:0.6"]["D"] < base["D"]
    assert off["cv+mix_oracle:0.6"]["B"] < base["B"]  # closer to the truth
    for m in off.values():
        assert m["Bc"] == pytest.approx(m["G"] + m["C"] + m["D"])
    online = pd.read_parquet(study / "online.parquet")
    assert len(online) == 1 * (len(MEMBERS) + 1) * 3  # planners x (members + oracle) x episodes
    assert set(online["predictor"]) == {*MEMBERS, "oracle"}
    p = doc["planners"]["risk"]
    oracle_ttm = online[online["predictor"] == "oracle"].set_index("episode")["time_to_merge"]
    for spec in MEMBERS:
        rows = online[online["predictor"] == spec].set_index("episode")
        assert p["online"][spec]["collision"] == pytest.approx(rows["collision"].mean())
        assert p["online"][spec]["delay"] == pytest.approx((rows["time_to_merge"] - oracle_ttm).mean())
    # every tau is scipy's on the members' point values (None where one side is constant)
    for k in ("B", "Bc", "C", "D"):
        x = [off[s][k] for s in MEMBERS]
        for o in doc["outcomes"]:
            y = [p["online"][s][o] for s in MEMBERS]
            got = p["tau"][k][o]["tau"]
            if np.ptp(y) == 0:
                assert got is None
            else:
                assert got == pytest.approx(kendalltau(x, y).statistic)
    assert (study / "study.md").read_text().startswith("# mergebench study")


def test_second_run_refused_and_bad_family(study: Path, tmp_path: Path, capsys) -> None:
    # in process (main as the entry point calls it): these fail before any work
    assert main(["study", "--family", *MEMBERS, "--planners", "risk", "--episodes", "3",
                 "--train-cases", "8", "--test-cases", "5", "--out", str(study)]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "decisions.jsonl" in err and len(err.strip().splitlines()) == 1
    out = tmp_path / "bad"
    assert main(["study", "--family", "cv+temp:1", "cv+warp:2", "hmm", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cv+warp:2" in err and "unknown kind 'warp'" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_resume_keeps_the_episodes(study: Path) -> None:
    log = (study / "closed_loop" / "decisions.jsonl").read_bytes()
    before = _strict((study / "study.json").read_text())
    # another bootstrap size: the episodes are kept, the taus recomputed
    assert main(["study", *TINY, "--bootstrap", "30", "--out", str(study), "--resume"]) == 0
    assert (study / "closed_loop" / "decisions.jsonl").read_bytes() == log
    after = _strict((study / "study.json").read_text())
    assert after["config"]["n_bootstrap"] == 30
    assert after["offline"][0]["B"] == before["offline"][0]["B"]
    assert after["planners"]["risk"]["online"] == before["planners"]["risk"]["online"]


def test_online_outcomes_on_hand_made_records() -> None:
    def dec(ep: int, label: str, min_ttc: float | None, bc: list[bool], chosen: int) -> dict:
        return {"planner": "p", "predictor": "m", "episode": ep, "label": label, "min_ttc": min_ttc,
                "branch_collision": bc, "chosen": chosen}

    decisions = [
        dec(0, "consistent", 3.0, [False, False], 1), dec(0, "conservative", 1.2, [False, False], 0),
        dec(1, "non_defensive", None, [False, True], 1),  # avoidable: another branch was safe
        dec(2, "consistent", 0.0, [True, True], 0),  # unavoidable
    ]
    episodes = [
        {"planner": "p", "predictor": "m", "episode": i, "collision": i == 2, "merged": i != 1,
         "time_to_merge": None if i == 1 else 5.0 + i, "n_decisions": 2 if i == 0 else 1}
        for i in range(3)
    ]  # fmt: skip
    t = online_outcomes(decisions, episodes, near_miss_ttc=1.5, max_time=60.0)
    assert t["near_miss"].tolist() == [1.0, 0.0, 0.0]  # episode 2 collided: not a near miss
    assert t["collision"].tolist() == [0.0, 0.0, 1.0]
    assert t["unsafe"].tolist() == [1.0, 0.0, 1.0]
    assert t["avoidable"].tolist() == [0.0, 1.0, 0.0]
    assert t["n_conservative"].tolist() == [1.0, 0.0, 0.0]
    assert t["n_non_defensive"].tolist() == [0.0, 1.0, 0.0]
    assert t["time_to_merge"].tolist() == [5.0, 60.0, 7.0]
