"""Executes notebooks/walkthrough.ipynb with a small budget (MERGEBENCH_NB_FAST=1)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[2]


def test_walkthrough_notebook_executes(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("MERGEBENCH_NB_FAST", "1")
    monkeypatch.setenv("MERGEBENCH_NB_OUT", str(tmp_path))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    nb = nbformat.read(ROOT / "notebooks" / "walkthrough.ipynb", as_version=4)
    client = NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()
    text = "".join(
        o.get("text", "") + o.get("data", {}).get("text/markdown", "")  # tables shown as Markdown
        for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    assert re.search(r"16 cases: \d+ yield, \d+ pass", text)
    assert "| B (Brier) |" in text and "leans" in text
    # the uniform forecast's Brier score is the known (M-1)/M^2
    assert re.search(r"uniform: B=0\.1875", text)
    for name in ("case.gif", "case_xt.png", "xt_sample.png", "criticality_irl.png", "reliability.png"):
        assert (tmp_path / name).is_file(), name
    assert len(re.findall(r"P = \[", text)) == 4  # one line per candidate host plan
