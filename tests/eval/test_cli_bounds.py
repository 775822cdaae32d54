"""Size-like flags have documented upper bounds, and every flag and output path is checked
before any work: one line naming the flag, exit 2, nothing written (issue 25)."""

from __future__ import annotations

import pytest

import merge_env.prediction.labelling as labelling
from eval import closed_loop
from eval.cli import main
from eval.commands.options import LIMITS
from merge_env.config import LIMITS as BOUNDS
from merge_env.data import synthetic


@pytest.fixture
def no_work(monkeypatch):
    """Fail if a command starts its work (labelling, training, simulating) before checking."""

    def fail(*args, **kwargs):
        raise AssertionError("work started before the flags were checked")

    monkeypatch.setattr(labelling, "build_samples", fail)
    monkeypatch.setattr(closed_loop, "train_predictor", fail)
    monkeypatch.setattr(synthetic, "make_dir", fail)


BIG = str(10**12)


@pytest.mark.parametrize(("argv", "message"), [
    (["simulate", "--cases", BIG], "--cases: must be an integer in [0, 10000000], got 1000000000000"),
    (["simulate", "--cases", "2", "--shard-size", BIG], "--shard-size: must be an integer in [1, 10000]"),
    (["simulate", "--cases", "2", "--workers", "1000"], "--workers: must be an integer in [1, 256], got 1000"),
    (["simulate", "--cases", "2", "--seed", str(2**70)], "--seed: must be an integer in [0, 9223372036854775807]"),
    (["evaluate", "--predictor", "cv", "--data", "D", "--bootstrap", "-5"], "--bootstrap: must be an integer in [0, 100000], got -5"),
    (["evaluate", "--predictor", "cv", "--data", "D", "--bootstrap", "1000000000"], "--bootstrap: must be an integer in [0, 100000]"),
    (["evaluate", "--predictor", "cv", "--data", "D", "--seed", "-1"], "--seed: must be an integer in [0, 4294967295], got -1"),
    (["evaluate", "--predictor", "cv", "--data", "D", "--ci-level", "nan"], "--ci-level: must be a finite number in [0, 1]"),
    (["train", "--predictor", "cv", "--data", "D", "--seed", str(2**70)], "--seed: must be an integer in [0, 4294967295], got 1180591620717411303424"),
    (["closed-loop", "--planner", "gap", "--predictor", "cv", "--episodes", "1", "--seed", str(2**70)],
     "--seed: must be an integer in [0, 4294967295], got 1180591620717411303424"),
    (["closed-loop", "--planner", "gap", "--predictor", "cv", "--episodes", "1", "--decision-interval", "inf"],
     "--decision-interval: must be a finite number in [0, 60], got inf"),
    (["closed-loop", "--planner", "gap", "--predictor", "cv", "--episodes", BIG], "--episodes: must be an integer in [1, 1000000]"),
    (["closed-loop", "--planner", "os:system", "--predictor", "cv", "--episodes", "1"],
     "planner 'os:system': builtin_function_or_method system is not a class"),
    (["calibrate", "--targets", "ngsim_i80", "--trials", "1", "--cases", BIG], "--cases: must be an integer in [10, 10000]"),
    (["calibrate", "--targets", "ngsim_i80", "--trials", BIG], "--trials: must be an integer in [1, 100000]"),
    (["bench", "--bootstrap", "1000000000"], "--bootstrap: must be an integer in [1, 100000]"),
    (["render", "x.parquet", "--fps", "0"], "--fps: must be an integer in [1, 100], got 0"),
])  # fmt: skip
def test_out_of_bound_flags_are_one_line_before_any_work(argv, message, tmp_path, capsys, no_work):
    out = tmp_path / ("o.gif" if argv[0] == "render" else "o")
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("argv", [
    ["train", "--predictor", "cv", "--data", "D"],
    ["evaluate", "--predictor", "cv", "--data", "D"],
    ["stats", "D", "--no-plots"],
    ["render", "x.parquet"],
    ["calibrate", "--targets", "ngsim_i80", "--trials", "1"],
])  # fmt: skip
def test_an_existing_directory_as_output_file_fails_before_any_work(argv, tmp_path, capsys, no_work):
    """EISDIR used to come after all the work (issue 25)."""
    target = tmp_path / "exists.gif"  # a directory, named as a file would be
    target.mkdir()
    assert main([*argv, "--out", str(target)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--out {target}: is a directory; give a file name" in err[0], err
    assert list(tmp_path.iterdir()) == [target] and not list(target.iterdir())


def test_too_long_file_names_fail_before_any_work(tmp_path, capsys, no_work):
    out = tmp_path / ("x" * 300 + ".json")
    assert main(["evaluate", "--predictor", "cv", "--data", "D", "--out", str(out)]) == 2
    assert "is longer than 255 bytes" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_the_flag_bounds_are_the_documented_limits():
    assert LIMITS["--cases"] == BOUNDS.cases == 10_000_000
    assert LIMITS["--shard-size"] == BOUNDS.shard_size and LIMITS["--workers"] == BOUNDS.workers
    with pytest.raises(ValueError, match=r"n_cases: must be an integer in \[0, 10000000\]"):
        synthetic.generate(10**12, 0, "unused")  # the API checks the same bounds
    with pytest.raises(ValueError, match=r"shard_size: must be an integer in \[1, 10000\]"):
        synthetic.generate_cases(1, 0, shard_size=10**12)


@pytest.mark.parametrize(("predictor", "param", "message"), [
    ("mdn", "hidden=[40000,40000]", "MDNPredictor.hidden: must be an integer in [1, 4096], got 40000"),
    ("mdn", "lr=1e308", "MDNPredictor.lr: must be at most 10, got 1e+308"),
    ("mdn", "n_components=1000000", "MDNPredictor.n_components: must be an integer in [1, 64]"),
    ("hmm", f"n_states={10**6}", "HMMPredictor.n_states: must be an integer in [1, 64], got 1000000"),
    ("hmm", "n_iter=true", "HMMPredictor.n_iter: must be an integer in [1, 100000], got True"),
])  # fmt: skip
def test_hyperparameter_bounds_fail_before_labelling(predictor, param, message, tmp_path, capsys, no_work):
    out = tmp_path / "m.npz"
    assert main(["train", "--predictor", predictor, "--data", "D", "--param", param, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--param: {message}" in err[0], err
    assert not list(tmp_path.iterdir())
