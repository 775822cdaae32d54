"""The CLI as a careful user meets it: model paths, bad names and parameters, raw data given
where cases are expected, Ctrl-C (issue 14)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import merge_env.prediction.labelling as labelling
from eval import closed_loop
from eval.cli import interrupt_handler, main

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[2]


def mergebench(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "eval.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def test_train_writes_exactly_the_out_path_and_evaluate_and_closed_loop_take_it(data_dir, tmp_path, capsys):
    model = tmp_path / "hmm.model"
    assert main(["train", "--predictor", "hmm", "--data", str(data_dir), "--out", str(model),
                 "--param", "n_iter=3", "--no-progress"]) == 0  # fmt: skip
    assert model.is_file() and not (tmp_path / "hmm.model.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hmm.model"]  # no temporary left
    out = tmp_path / "results.json"
    assert main(["evaluate", "--predictor", str(model), "--data", str(data_dir), "--out", str(out),
                 "--no-split", "--bootstrap", "0", "--no-progress"]) == 0  # fmt: skip
    res = json.loads(out.read_text())["predictors"]["hmm"]
    assert res["origin"] == "model file" and res["kind"] == "hmm" and 0 < res["B"] < 1
    cl = tmp_path / "cl"
    assert main(["closed-loop", "--planner", "gap", "--predictor", str(model), "--episodes", "1",
                 "--out", str(cl), "--no-progress"]) == 0  # fmt: skip
    summary = json.loads((cl / "summary.json").read_text())
    assert list(summary) == ["gap/hmm"] and summary["gap/hmm"]["n_episodes"] == 1
    capsys.readouterr()


def test_unknown_hyperparameter_is_a_clear_error(data_dir, tmp_path):
    r = mergebench("train", "--predictor", "hmm", "--data", str(data_dir), "--out", "m.npz",
                   "--param", "foo=1", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "--param foo: predictor 'hmm' has no hyperparameter 'foo'" in line
    assert "n_states" in line and "random_state" in line
    assert not (tmp_path / "m.npz").exists()


@pytest.fixture
def no_labelling(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("labelling started before the predictor names were checked")

    monkeypatch.setattr(labelling, "build_samples", fail)
    monkeypatch.setattr(closed_loop, "train_predictor", fail)


def test_unknown_names_and_parameters_are_rejected_before_labelling(data_dir, tmp_path, capsys, no_labelling):
    common = ["--data", str(data_dir), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main(["train", "--predictor", "hmmm", *common]) == 2
    assert "unknown predictor 'hmmm'" in capsys.readouterr().err
    assert main(["evaluate", "--predictor", "cv", "hmmm", *common]) == 2
    err = capsys.readouterr().err
    assert "unknown predictor 'hmmm': not a model file, and not a predictor name" in err and "irl" in err
    assert main(["evaluate", "--predictor", "cv", "--param", "n_states=2", *common]) == 2
    assert "--param n_states: predictor 'cv' has no hyperparameter" in capsys.readouterr().err
    assert main(["evaluate", "--predictor", str(tmp_path / "missing.npz"), *common]) == 2
    assert "model file" in capsys.readouterr().err
    assert main(["closed-loop", "--planner", "gap", "--predictor", "cv", "hmmm", "--episodes", "1",
                 "--out", str(tmp_path / "cl"), "--no-progress"]) == 2  # fmt: skip
    assert "unknown predictor 'hmmm'" in capsys.readouterr().err
    assert not (tmp_path / "cl").exists()


@pytest.mark.parametrize("command", [
    ["simulate", "--cases", "2"],
    ["calibrate", "--targets", "ngsim_i80", "--trials", "1"],
    ["closed-loop", "--planner", "gap", "--predictor", "cv", "--episodes", "1"],
])
def test_unknown_preset_is_one_line_and_nothing_is_written(command, tmp_path, capsys, no_labelling):
    out = tmp_path / "new" / "o"  # calibrate's PRESET.json, the others' directory
    assert main([*command, "--preset", "nope", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope" in err[0] and "i80_congested" in err[0]
    assert not list(tmp_path.iterdir())


def test_evaluate_on_raw_ngsim_text_hints_at_extract(tmp_path):
    raw = tmp_path / "ngsim"
    raw.mkdir()
    row = "1 1 1 1113433136100 16.467 35.381 6042842.116 2133117.662 14.3 6.4 2 40.00 0.00 2 0 0 0.00 0.00"
    (raw / "trajectories-0400-0415.txt").write_text(row + "\n")
    r = mergebench("evaluate", "--predictor", "uniform", "--data", str(raw), "--out", "r.json", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "no cases found" in line and "raw data file(s) (.txt)" in line
    assert f"mergebench extract {raw}{os.sep}*.txt --out CASES_DIR" in line


def interrupt(args: list[str], cwd: Path, ready: str) -> subprocess.CompletedProcess[str]:
    """Run ``mergebench ARGS``, send SIGINT (as Ctrl-C does) once stderr matches ``ready`` (a
    regular expression).

    The child starts with SIGINT's default disposition, as a command typed at a terminal does: a
    test run launched in the background of a non-interactive shell (``cmd &``) inherits SIGINT
    ignored, and Python then installs no KeyboardInterrupt handler at all."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen([sys.executable, "-m", "eval.cli", *args], cwd=cwd, env=env, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    seen = ""
    try:
        while not re.search(ready, seen):
            ch = p.stderr.read(1)
            if not ch:
                break
            seen += ch
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, out, seen + err)


def test_ctrl_c_during_train_is_one_line_and_exit_130(data_dir, tmp_path):
    r = interrupt(["train", "--predictor", "mdn", "--data", str(data_dir), "--out", "m.npz",
                   "--param", "n_epochs=100000"], tmp_path, "fit mdn")  # fmt: skip
    assert r.returncode == 130, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "KeyboardInterrupt" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == "mergebench train: interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing half-written


def test_ctrl_c_during_calibrate_is_one_line(tmp_path):
    """Issue 24: optuna logged the failed trial with a 53-line traceback before the line."""
    # once the bar shows 3 or more trials done (tqdm skips counts between its refreshes: waiting
    # for exactly " 3/500 " could miss it and send Ctrl-C after the run had ended)
    r = interrupt(["calibrate", "--targets", "ngsim_i80", "--trials", "500", "--cases", "20",
                   "--out", "p.json"], tmp_path, r"\| *([3-9]|[1-9][0-9]+)/500 ")  # fmt: skip
    assert r.returncode == 130, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.replace("\r", "\n").splitlines()
             if ln.strip() and not ln.startswith("calibrate i80_congested")]
    assert lines == ["mergebench calibrate: interrupted; run the same command to resume"]


def test_ctrl_c_during_simulate_says_how_to_resume(tmp_path):
    # once the first shard is done (the bar shows a rate): steady state, compilation finished
    r = interrupt(["simulate", "--cases", "100000", "--workers", "1", "--shard-size", "20", "--out", "sim"],
                  tmp_path, r"[0-9.]+case/s")  # fmt: skip
    assert r.returncode == 130, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "KeyboardInterrupt" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == "mergebench simulate: interrupted; run the same command to resume"


def test_ctrl_c_during_closed_loop_says_how_to_resume(tmp_path):
    r = interrupt(["closed-loop", "--planner", "gap", "--predictor", "cv", "--episodes", "500",
                   "--train-cases", "4", "--out", "cl"], tmp_path, r"[0-9.]+ep/s")  # fmt: skip
    assert r.returncode == 130, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == (
        "mergebench closed-loop: interrupted; run the same command with --resume to resume"
    )
    assert (tmp_path / "cl" / "decisions.jsonl").is_file()


def test_ctrl_c_inside_generated_code_still_exits_130(tmp_path):
    # numba's first compilation runs generated source through exec(); a KeyboardInterrupt that
    # passes out of such an exec() is marked unhandled by CPython, and under `python -m` the
    # process then died by SIGINT (-2) although the CLI caught it (seen with a cold numba cache)
    (tmp_path / "interrupted_cli.py").write_text(
        "import sys\n"
        "import eval.commands.stats as stats\n"
        "stats.run = lambda args: exec('raise KeyboardInterrupt')\n"
        "from eval.cli import main\n"
        "sys.exit(main(['stats', 'cases']))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(tmp_path)])}
    r = subprocess.run([sys.executable, "-m", "interrupted_cli"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 130, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == "mergebench stats: interrupted"


def test_ctrl_c_inside_an_import_lock_callback_is_sent_again_not_lost(monkeypatch):
    # a KeyboardInterrupt raised in importlib's module-lock weakref callback is printed as
    # "Exception ignored" and lost (seen in CI: Ctrl-C just after `train` began, torch importing)
    sent = []
    monkeypatch.setattr(os, "kill", lambda pid, sig: sent.append((pid, sig)))
    ns: dict = {}
    code = "def cb(handler, signum):\n    import sys\n    handler(signum, sys._getframe())\n"
    exec(compile(code, "<frozen importlib._bootstrap>", "exec"), ns)
    ns["cb"](interrupt_handler, signal.SIGINT)  # returns: raising here would be lost
    deadline = time.monotonic() + 10
    while not sent and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sent == [(os.getpid(), signal.SIGINT)]
    with pytest.raises(KeyboardInterrupt):  # anywhere else: Python's default behaviour
        interrupt_handler(signal.SIGINT, sys._getframe())


def test_ctrl_c_dropped_in_a_weakref_callback_is_sent_again(tmp_path):
    # CPython reports an exception raised in a weakref callback to sys.unraisablehook and drops
    # it (SQLAlchemy's pool re-raises a Ctrl-C there). The command below loses its first
    # KeyboardInterrupt that way; the CLI must still stop.
    (tmp_path / "lost_cli.py").write_text(
        "import gc, sys, time, weakref\n"
        "import eval.commands.stats as stats\n"
        "class Conn: pass\n"
        "def finalise(ref):\n"
        "    raise KeyboardInterrupt  # as a pool re-raises inside its callback\n"
        "def run(args):\n"
        "    c = Conn(); keep = weakref.ref(c, finalise); del c; gc.collect()\n"
        "    time.sleep(30)  # the lost interrupt must come back: no 30 s wait\n"
        "    return 0\n"
        "stats.run = run\n"
        "from eval.cli import main\n"
        "sys.exit(main(['stats', 'cases']))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(tmp_path)])}
    r = subprocess.run([sys.executable, "-m", "lost_cli"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120,
                       preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    assert r.returncode == 130, r.stderr[-2000:]  # without it: the sleep ends, exit 0
    assert r.stderr.strip().splitlines() == ["mergebench stats: interrupted"]
