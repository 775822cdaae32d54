"""The package layering of docs/DESIGN.md section 9, checked on the import graph (ast, every import
statement, function-local ones included).

Allowed directions (a unit may import itself and the units listed; ``core`` is the modules directly
under ``merge_env/``: config, road, tracks, samples, targets, io, backends, checks, plugins)::

    merge_env core        <- everything
    merge_env.sim         -> core
    merge_env.prediction  -> core
    merge_env.data        -> core, sim            (synthetic cases)
    merge_env.calibration -> core, sim, data      (presets fitted to merge statistics)
    merge_env.envs        -> core, sim, prediction
    predictors            -> merge_env
    eval                  -> merge_env, predictors

so nothing in ``merge_env`` imports ``predictors`` or ``eval``, and ``sim`` imports neither
``data``, ``prediction`` nor ``envs``.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("merge_env", "predictors", "eval")
CORE = "merge_env"
ALLOWED = {
    CORE: {CORE},
    "merge_env.sim": {CORE},
    "merge_env.prediction": {CORE},
    "merge_env.data": {CORE, "merge_env.sim"},
    "merge_env.calibration": {CORE, "merge_env.sim", "merge_env.data"},
    "merge_env.envs": {CORE, "merge_env.sim", "merge_env.prediction"},
}
MERGE_ENV_UNITS = set(ALLOWED)
ALLOWED["predictors"] = MERGE_ENV_UNITS
ALLOWED["eval"] = MERGE_ENV_UNITS | {"predictors"}
EXCEPTIONS = {
    # the package root registers the envs with gymnasium / PettingZoo (lazily, inside functions)
    ("merge_env/__init__.py", "merge_env.envs"),
    # a short import path for users: re-exports merge_env.envs.sb3
    ("merge_env/sb3.py", "merge_env.envs"),
}


def unit_of(module: str) -> str:
    """The layering unit of a dotted module name: a subpackage of merge_env, merge_env's core,
    or a top-level package."""
    parts = module.split(".")
    if parts[0] == "merge_env" and len(parts) > 1 and (ROOT / "merge_env" / parts[1]).is_dir():
        return ".".join(parts[:2])
    return parts[0]


def module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_in(source: str, package: list[str]) -> list[tuple[int, str]]:
    """``(line, module)`` of every import of a project package in ``source``, sorted by line
    (relative imports resolved against ``package``, the dotted package of the file)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            names = [".".join([*base, node.module] if node.module else base)]
        else:
            continue
        out += [(node.lineno, n) for n in names if n.split(".")[0] in PACKAGES]
    return sorted(out)


def imports_of(path: Path) -> list[tuple[int, str]]:
    pkg = module_of(path).split(".")
    return imports_in(path.read_text(), pkg if path.name == "__init__.py" else pkg[:-1])


def graph() -> dict[tuple[str, str], list[str]]:
    """``{(unit, imported unit): ["file:line", ...]}`` over the packages."""
    edges: dict[tuple[str, str], list[str]] = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            src = unit_of(module_of(path))
            for line, mod in imports_of(path):
                dst = unit_of(mod)
                if dst != src:
                    edges.setdefault((src, dst), []).append(f"{path.relative_to(ROOT)}:{line}")
    return edges


def violations(edges: dict[tuple[str, str], list[str]]) -> list[str]:
    """The edges of ``edges`` the layering forbids, one line each."""
    bad = []
    for (src, dst), where in sorted(edges.items()):
        allowed = ALLOWED.get(src)
        if allowed is None:
            bad.append(f"{src}: a unit without a layering rule (add it to ALLOWED and DESIGN.md 9)")
            continue
        where = [w for w in where if (w.split(":")[0], dst) not in EXCEPTIONS]
        if where and dst not in allowed:
            bad.append(f"{src} -> {dst}: {', '.join(where)}")
    return bad


def test_imports_follow_the_layering():
    bad = violations(graph())
    assert not bad, "imports against the layering:\n" + "\n".join(bad)


def test_the_checker_sees_what_it_forbids():
    """The graph holds the real imports (function-local ones included) and the rules flag a
    forbidden edge."""
    edges = graph()
    assert ("merge_env.envs", "merge_env.sim") in edges and ("eval", "predictors") in edges
    assert ("merge_env.data", "merge_env.sim") in edges  # synthetic.py: function-local imports only
    src = "import eval.cli\n\ndef f():\n    from merge_env.sim import kernels\n    from . import cases\n"
    assert imports_in(src, ["merge_env", "data"]) == [
        (1, "eval.cli"), (4, "merge_env.sim"), (5, "merge_env.data")]
    assert violations({("merge_env.sim", "merge_env.data"): ["merge_env/sim/x.py:3"]}) == [
        "merge_env.sim -> merge_env.data: merge_env/sim/x.py:3"]
    assert violations({("merge_env.envs", "eval"): ["merge_env/envs/x.py:1"]})
    assert violations({("merge_env/__init__.py", "x"): []}) and not violations(
        {("merge_env", "merge_env.envs"): ["merge_env/__init__.py:92"]})


@pytest.mark.parametrize("module, unit", [
    ("merge_env.sim.kernels", "merge_env.sim"), ("merge_env.road", "merge_env"),
    ("merge_env", "merge_env"), ("predictors.hmm", "predictors"), ("eval.commands.train", "eval"),
])
def test_units(module, unit):
    assert unit_of(module) == unit
