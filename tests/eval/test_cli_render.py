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
