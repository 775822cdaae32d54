"""Shared fixtures: a third-party distribution installed on sys.path (plug-in tests)."""

from __future__ import annotations

import sys
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest


@pytest.fixture
def install_distribution(tmp_path, monkeypatch) -> Iterator[Callable[[str, str, str], Path]]:
    """``install(module, source, entry_points_txt) -> site``: writes ``module.py`` and a
    ``<module>-0.1.dist-info`` (METADATA, entry_points.txt) into a fresh directory put first on
    sys.path, as pip would install a plug-in package; the module is forgotten afterwards."""
    site = tmp_path / "site"
    site.mkdir()
    modules: list[str] = []

    def install(module: str, source: str, entry_points_txt: str) -> Path:
        (site / f"{module}.py").write_text(textwrap.dedent(source))
        dist = site / f"{module}-0.1.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text(textwrap.dedent(entry_points_txt))
        modules.append(module)
        return site

    monkeypatch.syspath_prepend(str(site))
    yield install
    for m in modules:
        sys.modules.pop(m, None)
