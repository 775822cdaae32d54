"""Shared fixtures: a third-party distribution installed on sys.path (plug-in tests); a local Ray
instance (back-end tests)."""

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


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance with 2 CPUs for the tests of one module (skips without the ``ray``
    extra); the back ends reuse it instead of starting their own. Shut down after the module, so
    tests that need no open session (an unreachable address) are not affected."""
    ray = pytest.importorskip("ray", reason="the ray extra is not installed")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
