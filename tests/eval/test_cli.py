import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from eval.cli import build_parser, main


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.startswith("mergebench 0.1")


def test_bare_command_prints_usage_and_exits_2():
    # as typed: `mergebench` with no COMMAND is a usage error (it exited 0 before)
    out = subprocess.run([sys.executable, "-m", "eval.cli"], capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.startswith("usage: mergebench") and "a COMMAND is required" in out.stderr
    assert "Traceback" not in out.stderr


def test_every_available_command_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert p.format_help().startswith(f"usage: mergebench {name}")


def test_console_entry_point_runs():
    """The installed ``mergebench`` console script (what a user types), not ``python -m``."""
    script = shutil.which("mergebench", path=str(Path(sys.executable).parent))
    assert script is not None, "the mergebench console script is not installed beside python"
    out = subprocess.run([script, "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.startswith("mergebench ")
    out = subprocess.run([script, "stats", "--help"], capture_output=True, text=True, check=True)
    assert out.stdout.startswith("usage: mergebench stats")
