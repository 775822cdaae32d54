"""The README's Python quick start runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_quick_start_runs(capsys):
    code = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    assert "'Bc'" in out and "merge_ahead" in out


def test_readme_rl_quick_start_runs():
    """The second block: SB3 PPO on SB3VecEnv and on the plan-choice vec env."""
    code = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)[1]
    assert "SB3VecEnv" in code and "PlanChoiceVecEnv" in code
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})


def test_readme_names_the_two_commands():
    text = README.read_text()
    assert "make bench" in text and "make test" in text
    ci = (README.parent / ".ci" / "run").read_text()
    assert "make test" in ci


def test_highway_env_is_only_a_bench_extra():
    """The package never imports highway-env: it is the `bench` extra (benchmarks/), and the
    README's dependency table says so (it used to claim highway-env draws the renders)."""
    import tomllib

    root = README.parent
    proj = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    assert not any(d.startswith("highway-env") for d in proj["dependencies"])
    assert any(d.startswith("highway-env") for d in proj["optional-dependencies"]["bench"])
    for pkg in ("merge_env", "predictors", "eval"):
        for f in (root / pkg).rglob("*.py"):
            assert not re.search(r"^\s*(import|from)\s+highway_env", f.read_text(), re.M), f
    row = next(line for line in README.read_text().splitlines() if line.startswith("| highway-env"))
    assert "extra `bench`" in row and "render" not in row
    extras = re.search(r"^\$\(TEST_VENV\)/\.installed: EXTRAS = (\S+)", (root / "Makefile").read_text(), re.M)
    assert extras is not None and "bench" in extras.group(1).split(",")  # the test venv has it
