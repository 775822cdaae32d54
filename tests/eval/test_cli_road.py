"""The road comes from the cases' metadata in every command that reads cases (us101 cases)."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from eval.cli import main
from eval.metrics import brier_decomposition
from merge_env.data.cases import write_cases
from merge_env.prediction.labelling import build_samples
from merge_env.road import RoadGeometry
from merge_env.sim.simulator import simulate_cases
from predictors.baselines import ConstantVelocityPredictor

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def us101(tmp_path_factory):
    d = tmp_path_factory.mktemp("us101")
    cases, _ = simulate_cases(range(10), preset="us101_moderate")
    assert len(cases) >= 4 and {c.meta["road"] for c in cases} == {"us101"}
    write_cases(cases, d / "cases.parquet")
    return d, cases


def _cv_b(cases, road):
    s = build_samples(cases, road)
    model = ConstantVelocityPredictor().fit(s)
    return len(s), brier_decomposition(model.predict_proba(s.queries), s.gt, s.queries.criticality)["B"]


def test_evaluate_scores_on_the_cases_road(us101, tmp_path, capsys) -> None:
    d, cases = us101
    n101, b101 = _cv_b(cases, RoadGeometry.us101())
    n80, b80 = _cv_b(cases, RoadGeometry.i80())
    assert (n101, b101) != (n80, b80)  # the road matters to the score
    out = tmp_path / "r.json"
    argv = ["evaluate", "--predictor", "cv", "--data", str(d), "--train-data", str(d),
            "--out", str(out), "--bootstrap", "10", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    res = json.loads(out.read_text())
    assert res["data"]["n_test"] == n101
    assert res["predictors"]["cv"]["B"] == pytest.approx(b101, rel=1e-9)
    assert main([*argv, "--road", "us101"]) == 0  # agreeing is fine
    capsys.readouterr()
    out.unlink()
    assert main([*argv, "--road", "i80"]) == 2
    err = capsys.readouterr().err
    assert "road 'i80' was requested" in err and "says road 'us101'" in err and "Traceback" not in err
    assert not out.exists()


def test_train_on_the_cases_road(us101, tmp_path, capsys) -> None:
    d, cases = us101
    n101, _ = _cv_b(cases, RoadGeometry.us101())
    model = tmp_path / "cv.npz"
    assert main(["train", "--predictor", "cv", "--data", str(d), "--out", str(model), "--no-progress"]) == 0
    assert f"trained cv on {n101} samples" in capsys.readouterr().out
    assert main(["train", "--predictor", "cv", "--data", str(d), "--out", str(tmp_path / "b.npz"),
                 "--road", "i80", "--no-progress"]) == 2  # fmt: skip
    assert "says road 'us101'" in capsys.readouterr().err
    assert main(["train", "--predictor", "cv", "--data", str(d), "--out", str(tmp_path / "b.npz"),
                 "--road", "nowhere", "--no-progress"]) == 2  # fmt: skip


def test_render_draws_the_cases_road(us101, tmp_path, capsys) -> None:
    """On us101 the host drives in lane 6 (y 18.3-22 m): drawn on asphalt, not on grass as
    with the i80 geometry, whose ramp lane is lane 7."""
    d, cases = us101
    gif = tmp_path / "a.gif"
    assert main(["render", str(d), "--out", str(gif), "--step", "50"]) == 0
    frame = np.asarray(imageio.mimread(gif)[0])[..., :3].astype(int)
    from merge_env.envs.render import case_frames

    want = case_frames(cases[0], RoadGeometry.us101(), step=50)[0]
    np.testing.assert_array_equal(frame, want)
    assert main(["render", str(d), "--out", str(tmp_path / "b.gif"), "--road", "i80"]) == 2
    assert "says road 'us101'" in capsys.readouterr().err
    assert not (tmp_path / "b.gif").exists()


def test_bench_on_us101_data(us101, tmp_path, capsys) -> None:
    d, cases = us101
    n101, _ = _cv_b(cases, RoadGeometry.us101())
    out = tmp_path / "bench"
    argv = ["bench", "--data", str(d), "--out", str(out), "--predictors", "uniform", "cv",
            "--bootstrap", "10", "--sample-stride", "1", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["data"]["n_samples"] == n101
    assert main([*argv, "--road", "free_flow"]) == 2
    assert "says road 'us101'" in capsys.readouterr().err


def test_stats_refuses_a_disagreeing_road(us101, tmp_path, capsys) -> None:
    """Issue 24: `stats --road` overrode the cases' road silently (exit 0, wrong figures)."""
    d, _ = us101
    out = tmp_path / "s.json"
    assert main(["stats", str(d), "--out", str(out), "--no-plots", "--road", "i80"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "says road 'us101'" in err and not out.exists()
    assert main(["stats", str(d), "--out", str(out), "--no-plots", "--road", "us101"]) == 0
