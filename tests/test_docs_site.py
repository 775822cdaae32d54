"""The documentation's contracts, checked without building the site.

- every public name of the packages has a docstring (the API reference is made from them);
- the generated CLI reference is exactly what ``mergebench <command> --help`` prints;
- the decision-log page documents every decision field;
- every page listed in a toctree exists.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PACKAGES = ("merge_env", "predictors", "eval")


def _modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        for info in pkgutil.walk_packages(mod.__path__, prefix=pkg + "."):
            names.append(info.name)
    return sorted(names)


def _public(module: object) -> list[tuple[str, object]]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    out = []
    for n in names:
        obj = getattr(module, n)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            if getattr(obj, "__module__", None) == module.__name__:
                out.append((n, obj))
    return out


def _missing_docstrings() -> list[str]:
    missing = []
    for name in _modules():
        module = importlib.import_module(name)
        if not (module.__doc__ or "").strip():
            missing.append(name)
        for attr, obj in _public(module):
            if not (obj.__doc__ or "").strip():
                missing.append(f"{name}.{attr}")
            if inspect.isclass(obj):
                for meth, fn in vars(obj).items():
                    if meth.startswith("_") or not (inspect.isfunction(fn) or isinstance(fn, property)):
                        continue
                    if not inspect.getdoc(getattr(obj, meth)):
                        missing.append(f"{name}.{attr}.{meth}")
    return missing


def test_every_public_name_has_a_docstring() -> None:
    assert _missing_docstrings() == []


def test_docstring_check_fails_on_a_missing_docstring(monkeypatch) -> None:
    import merge_env.road as road

    def undocumented() -> None:
        pass

    undocumented.__module__ = road.__name__
    monkeypatch.setattr(road, "undocumented", undocumented, raising=False)
    monkeypatch.setattr(road, "__all__", [*road.__all__, "undocumented"])
    assert "merge_env.road.undocumented" in _missing_docstrings()


def _generator():
    spec = importlib.util.spec_from_file_location("mergebench_docs", DOCS / "_ext" / "mergebench_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cli_reference_matches_help_output() -> None:
    gen = _generator()
    text = gen.cli_reference_text()
    from eval.cli import COMMANDS

    env = dict(os.environ, COLUMNS=gen.HELP_COLUMNS,
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    blocks = re.findall(r"```text\n(.*?)\n```", text, re.S)
    assert len(blocks) == len(COMMANDS) + 1
    for cmd in ("", *COMMANDS):
        argv = [sys.executable, "-m", "eval.cli", *([cmd] if cmd else []), "--help"]
        out = subprocess.run(argv, capture_output=True, text=True, env=env, check=True).stdout
        # `python -m eval.cli` and the installed `mergebench` script print the same prog name
        assert out.rstrip() in blocks, f"CLI reference differs from `mergebench {cmd} --help`"


def test_decision_log_page_lists_every_field() -> None:
    from eval.decision_log import DECISION_FIELDS

    page = (DOCS / "closed-loop.md").read_text()
    documented = set(re.findall(r"`(\w+)`", page))
    assert [f for f in DECISION_FIELDS if f not in documented] == []


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("**/*.md") if "_" not in p.parts[-2]))
def test_toctree_entries_exist(page: str) -> None:
    for path in DOCS.glob(f"**/{page}"):
        for block in re.findall(r"```\{toctree\}(.*?)```", path.read_text(), re.S):
            for line in block.splitlines():
                line = line.strip()
                if not line or line.startswith(":"):
                    continue
                if line.startswith("_generated/"):
                    continue  # made by the build itself (docs/_ext/mergebench_docs.py)
                assert any((path.parent / f"{line}{s}").exists() for s in (".md", ".rst", ".ipynb")), line
