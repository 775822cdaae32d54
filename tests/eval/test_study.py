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
from eval.decision_log import read_log
from eval.scenarios import ScenarioFilter, episode_seeds, initial_conflict
from eval.study import collisions_by_partner, online_outcomes, partner_class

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


TINY = ["--family", *MEMBERS, "--planners", "risk_bounded", "--episodes", "3", "--train-cases", "8",
        "--test-cases", "5", "--no-progress"]  # fmt: skip


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("study") / "s"
    p = cli("study", *TINY, "--bootstrap", "40", "--out", str(out))
    assert p.returncode == 0, p.stderr
    return out


def test_outputs_read_back(study: Path) -> None:
    for name in ("study.json", "study.md", "online.parquet", "offline.parquet", "study_risk_bounded.png",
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
    rng = doc["offline_range"]  # the family's spread, as study.md reports it
    for k in ("C", "D"):
        vals = [m[k] for m in off.values()]
        assert rng[k] == pytest.approx([min(vals), max(vals)])
        assert rng[f"{k}_ratio"] == pytest.approx(max(vals) / min(vals))
        assert f"({rng[f'{k}_ratio']:.1f}x)" in (study / "study.md").read_text()
    online = pd.read_parquet(study / "online.parquet")
    assert len(online) == 1 * (len(MEMBERS) + 1) * 3  # planners x (members + oracle) x episodes
    assert set(online["predictor"]) == {*MEMBERS, "oracle"}
    p = doc["planners"]["risk_bounded"]
    oracle_ttm = online[online["predictor"] == "oracle"].set_index("episode")["time_to_merge"]
    for spec in MEMBERS:
        rows = online[online["predictor"] == spec].set_index("episode")
        assert p["online"][spec]["collision"] == pytest.approx(rows["collision"].mean())
        assert p["online"][spec]["delay"] == pytest.approx((rows["time_to_merge"] - oracle_ttm).mean())
        assert p["online"][spec]["planner_defect"] == pytest.approx(
            rows["n_planner_defect"].sum() / rows["n_decisions"].sum())
    # the outcomes are the closed loop's own episode records, read back
    eps = pd.read_parquet(study / "closed_loop" / "episodes.parquet")
    both = online.merge(eps, on=["planner", "predictor", "episode"], suffixes=("", "_log"))
    assert len(both) == len(online)
    assert (both["collision"] == both["collision_with"].notna()).all()
    assert (both["near_miss"] == (both["collision_with"].isna() & (both["safety"] == "near_miss"))).all()
    for spec, counts in p["collisions_by_partner"].items():
        n = int(online[online["predictor"] == spec]["collision"].sum())
        assert sum(counts.values()) == n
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
    assert after["planners"]["risk_bounded"]["online"] == before["planners"]["risk_bounded"]["online"]


def test_online_outcomes_on_hand_made_records() -> None:
    def dec(ep: int, label: str, avoidable: bool) -> dict:
        return {"planner": "p", "predictor": "m", "episode": ep, "label": label, "avoidable": avoidable}

    def epi(ep: int, partner: str | None, safety: str, merged: bool, ttm: float | None, n: int,
            min_ttc: float | None) -> dict:
        return {"planner": "p", "predictor": "m", "episode": ep, "collision": partner is not None,
                "collision_with": partner, "safety": safety, "merged": merged,
                "time_to_merge": ttm, "n_decisions": n, "min_ttc": min_ttc}

    decisions = [
        dec(0, "consistent", False), dec(0, "conservative", False),
        dec(1, "non_defensive", True),  # an avoidable near miss: the episode counts avoidable
        dec(2, "planner_defect", True), dec(2, "consistent", False),
        dec(3, "consistent", False), dec(4, "consistent", False),
    ]
    episodes = [
        epi(0, None, "near_miss", True, 5.0, 2, 1.2),  # a near miss to some vehicle, merged
        epi(1, None, "safe", False, None, 1, None),  # never merged: charged max_time
        # merged before the collision: not merged, and unsafe, not a near miss
        epi(2, "traffic:4", "unsafe", False, 9.0, 2, 0.0),
        epi(3, "target-front", "unsafe", False, None, 1, 0.8),  # the target alone collided
        epi(4, "road", "unsafe", False, None, 1, None),
    ]
    t = online_outcomes(decisions, list(reversed(episodes)), max_time=60.0)
    assert t["episode"].tolist() == [0, 1, 2, 3, 4]  # sorted
    assert t["collision"].tolist() == [0.0, 0.0, 1.0, 1.0, 1.0]
    assert t["collision_traffic"].tolist() == [0.0, 0.0, 1.0, 0.0, 0.0]
    assert t["collision_target_only"].tolist() == [0.0, 0.0, 0.0, 1.0, 0.0]
    assert t["collision_road"].tolist() == [0.0, 0.0, 0.0, 0.0, 1.0]
    assert t["collision_target"].sum() == 0.0 and t["collision_unknown"].sum() == 0.0
    assert t["near_miss"].tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert t["unsafe"].tolist() == [1.0, 0.0, 1.0, 1.0, 1.0]
    assert t["avoidable"].tolist() == [0.0, 1.0, 1.0, 0.0, 0.0]
    assert t["merged"].tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert t["min_ttc"].tolist() == [1.2, np.inf, 0.0, 0.8, np.inf]
    assert t["n_conservative"].tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert t["n_non_defensive"].tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]
    assert t["n_planner_defect"].tolist() == [0.0, 0.0, 1.0, 0.0, 0.0]
    assert t["time_to_merge"].tolist() == [5.0, 60.0, 60.0, 60.0, 60.0]
    assert collisions_by_partner(t, ["m", "other"]) == {
        "m": {"traffic": 1, "road": 1, "target_only": 1}, "other": {}}


def test_partner_classes_and_old_logs() -> None:
    assert [partner_class(p) for p in (None, "target", "front", "traffic:7", "road", "target-traffic:3",
                                       "unknown")] == [
        None, "target", "front", "traffic", "road", "target_only", "unknown"]  # fmt: skip
    # a collision the log does not name a partner for still counts, as "unknown"
    e = {"planner": "p", "predictor": "m", "episode": 0, "collision": True, "collision_with": None,
         "safety": "unsafe", "merged": False, "time_to_merge": None, "n_decisions": 0}
    t = online_outcomes([], [e])
    assert t["collision"].tolist() == [1.0] and t["collision_unknown"].tolist() == [1.0]
    # a log from before absolute outcomes: one line naming the record and the missing fields
    old = {k: v for k, v in e.items() if k not in ("collision_with", "safety")}
    with pytest.raises(ValueError, match=r"episode record of p/m episode 0 lacks \['collision_with', 'safety'\]"):
        online_outcomes([], [old])
    with pytest.raises(ValueError, match=r"decision record .* lacks \['avoidable'\]"):
        online_outcomes([{"planner": "p", "predictor": "m", "episode": 0, "label": "consistent"}], [e])


def test_critical_scenarios_flag(tmp_path: Path, capsys) -> None:
    out = tmp_path / "crit"
    members = MEMBERS[:3]
    args = ["study", "--family", *members, "--planners", "trusting", "--episodes", "2", "--train-cases",
            "6", "--test-cases", "4", "--bootstrap", "20", "--no-progress", "--scenarios", "critical",
            "--critical-ttc", "1.0", "--out", str(out)]  # fmt: skip
    p = cli(*args)
    assert p.returncode == 0, p.stderr
    doc = _strict((out / "study.json").read_text())
    assert doc["config"]["scenarios"] == "critical"
    assert doc["config"]["scenario_filter"] == {"max_gap": 0.0, "max_ttc": 1.0}
    assert "critical scenes only" in (out / "study.md").read_text()
    # the episodes are the closed loop's critical scenes: the first two of the run seed's block
    eps = pd.read_parquet(out / "closed_loop" / "episodes.parquet")
    seeds = sorted(set(eps["episode_seed"]))
    assert seeds == episode_seeds(2, 0, "i80_congested", "critical", ScenarioFilter(max_ttc=1.0))
    gap, ttc = initial_conflict(seeds, "i80_congested")
    assert ((gap <= 0.0) | (ttc <= 1.0)).all() and seeds != [0, 1]
    run = read_log(out / "closed_loop" / "decisions.jsonl").runs[0]
    assert run["study"]["scenarios"] == "critical"
    assert run["study"]["scenario_filter"] == {"max_gap": 0.0, "max_ttc": 1.0}
    # the scene selection is part of the resume fingerprint: other scenes are refused
    assert main([*args[:-6], "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "scenario" in err
    # the filter flags need --scenarios critical
    assert main(["study", "--family", *members, "--critical-gap", "1", "--out", str(tmp_path / "x")]) == 2
    assert "--critical-gap / --critical-ttc: only with --scenarios critical" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
