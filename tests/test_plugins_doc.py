"""docs/plugins.md: every Python block runs as written (the plug-in examples work)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"
BLOCKS = re.findall(r"```\{code-cell\} python3\n(.*?)```", DOC.read_text(), re.S)


def test_the_doc_has_one_example_per_plugin_kind() -> None:
    assert len(BLOCKS) == 2
    assert "ReactionPredictor" in BLOCKS[0] and "Planner" in BLOCKS[1]
    for block in BLOCKS:  # about 20 lines of plug-in code each, plus a few lines using it
        assert len(block.strip().splitlines()) <= 45


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_doc_example_runs(i: int, capsys) -> None:
    from eval import planners
    from predictors import registry

    ns: dict = {"__name__": f"plugins_doc_{i}"}
    try:
        exec(compile(BLOCKS[i], f"docs/plugins.md block {i}", "exec"), ns)
        out = capsys.readouterr().out
        if i == 0:
            assert "{'alpha': 0.5}" in out
            assert ns["model"].kind == "frequency"
        else:
            assert "{'p_yield': 0.6}" in out
            reasons = [d["reason"] for d in ns["result"].decisions]
            assert reasons and all(isinstance(r, str) and r for r in reasons)
    finally:
        for reg, name in ((registry, "frequency"), (planners, "polite_ahead")):
            if name in reg.available():
                try:
                    reg.unregister(name)
                except ValueError:
                    pass
