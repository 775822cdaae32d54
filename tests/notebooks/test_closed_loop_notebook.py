"""Executes notebooks/closed_loop.ipynb with a small budget (MERGEBENCH_NB_FAST=1)."""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[2]


def test_closed_loop_notebook_executes(monkeypatch) -> None:
    monkeypatch.setenv("MERGEBENCH_NB_FAST", "1")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    nb = nbformat.read(ROOT / "notebooks" / "closed_loop.ipynb", as_version=4)
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    outputs = "".join(
        o.get("text", "") + o.get("data", {}).get("text/markdown", "")  # tables shown as Markdown
        for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    assert "decisions in 6 episodes" in outputs  # 2 predictors x 3 episodes
    counts = ast.literal_eval(re.search(r"\{'consistent'[^}]*\}", outputs).group(0))
    # the planted episodes (32..34 of seed 0) hold decisions the timeline must mark
    assert counts["conservative"] + counts["non_defensive"] >= 1
    assert "episode.gif" in outputs and "merged:" in outputs
