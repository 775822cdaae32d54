"""The suite's ``hang_guard`` marker (tests/conftest.py), run as pytest runs it: a hanging test
is failed after its time, with its stack on the terminal, and the run goes on."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path


def test_a_hanging_test_fails_with_its_stack_and_the_run_goes_on(tmp_path):
    shutil.copy(Path(__file__).parent / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_inner.py").write_text(textwrap.dedent("""
        import pytest

        @pytest.mark.hang_guard(1)
        def test_spins():
            while True:
                pass

        def test_after():
            assert True
    """))
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "test_inner.py"], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "hang_guard: test_inner.py::test_spins still running after 1 s; its stack:" in run.stderr
    assert re.search(r'test_inner\.py", line \d+ in test_spins', run.stderr), run.stderr
    assert "1 failed, 1 passed" in run.stdout
