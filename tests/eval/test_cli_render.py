import imageio.v2 as imageio
import pytest

from eval.cli import main
from merge_env.data.cases import write_cases
from merge_env.data.synthetic import generate_cases


@pytest.fixture(scope="module")
def case_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("cases") / "c.parquet"
    cases = generate_cases(2, seed=11)
    write_cases(cases, p)
    return p, cases


def test_render_first_and_named_case(case_file, tmp_path, capsys):
    path, cases = case_file
    assert main(["render", str(path), "--out", str(tmp_path / "a.gif"), "--step", "10"]) == 0
    frames = imageio.mimread(tmp_path / "a.gif")
    assert len(frames) == len(range(0, cases[0].n_frames, 10))
    assert cases[0].case_id in capsys.readouterr().out
    assert main(["render", str(path), "--out", str(tmp_path / "b.gif"), "--case-id",
                 cases[1].case_id, "--step", "20"]) == 0
    assert len(imageio.mimread(tmp_path / "b.gif")) == len(range(0, cases[1].n_frames, 20))


def test_render_errors(case_file, tmp_path, capsys):
    path, _ = case_file
    assert main(["render", str(path), "--out", str(tmp_path / "a.png")]) == 2
    assert "expected a .gif" in capsys.readouterr().err
    assert main(["render", str(path), "--out", str(tmp_path / "a.gif"), "--case-id", "nope"]) == 2
    assert "no case 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "a.gif").exists()


def test_render_a_closed_loop_episode(tmp_path, capsys):
    """``render RUN --episode N`` draws episode N of a closed-loop run, re-simulated from its
    logged choices: as many frames as the logged episode has steps, its logged outcome."""
    import json

    run = tmp_path / "run"
    assert main(["closed-loop", "--planner", "gap", "--predictor", "oracle", "--episodes", "2",
                 "--out", str(run), "--no-progress", "--max-time", "20"]) == 0
    capsys.readouterr()
    episodes = [json.loads(line) for line in (run / "decisions.jsonl").read_text().splitlines()]
    ep1 = next(r for r in episodes if r["record"] == "episode" and r["episode"] == 1)
    assert main(["render", str(run), "--episode", "1", "--out", str(tmp_path / "e.gif")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("gap / oracle episode 1 (")
    steps = round(ep1["duration"] / 0.1) + 1
    assert f"{steps} frames" in out and len(imageio.mimread(tmp_path / "e.gif")) == steps
    for argv, words in (
        (["--episode", "7"], "no finished episode 7 of gap / oracle (finished: 0..1)"),
        (["--episode", "0", "--planner", "risk"], "--planner: 'risk' is not in the run (gap)"),
        ([], "--episode: "),
        (["--episode", "0", "--road", "i80"], "--road: a closed-loop episode is drawn on its run's road"),
    ):
        assert main(["render", str(run), "--out", str(tmp_path / "x.gif"), *argv]) == 2
        assert words in capsys.readouterr().err
    assert not (tmp_path / "x.gif").exists()
