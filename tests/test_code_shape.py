"""The shape of the code in ``merge_env/``: no function longer than 120 lines or with more than 12
positional parameters, and no literal ``True`` / ``False`` passed positionally to a function of
the package (a flag is named at its call site: a keyword or an enum).

Functions over the limits would be listed in :data:`ALLOWED` with their size (none are now); the
list may only shrink: a new offender, an allowed one that grew, or an entry that is no longer
needed (the function is within the limits or gone) fails the test.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "merge_env"
MAX_LINES = 120
"""Longest function, ``def`` line to its last line (``end_lineno``) inclusive."""
MAX_POSITIONAL = 12
"""Most positional parameters (``posonlyargs + args``; ``self`` / ``cls`` count)."""

ALLOWED: dict[str, tuple[int, int]] = {
    # "path:qualname": (positional parameters, lines) as they are now; shrink, never grow
    # (empty since issue 27's follow-up cut the data readers' long functions into named steps)
}


def _functions(tree: ast.AST, prefix: str = ""):
    """``(qualname, node)`` of every function in ``tree``, nested ones and methods included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            name = f"{prefix}{node.name}"
            yield name, node
            yield from _functions(node, f"{name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def _trees() -> dict[str, ast.Module]:
    return {p.relative_to(ROOT).as_posix(): ast.parse(p.read_text(), str(p)) for p in sorted(ROOT.rglob("*.py"))}


def measure(trees: dict[str, ast.Module]) -> dict[str, tuple[int, int]]:
    """``{"path:qualname": (positional parameters, lines)}`` of every function of ``trees``."""
    out = {}
    for path, tree in trees.items():
        for name, node in _functions(tree):
            n_pos = len(node.args.posonlyargs) + len(node.args.args)
            out[f"{path}:{name}"] = (n_pos, node.end_lineno - node.lineno + 1)
    return out


def offenders(sizes: dict[str, tuple[int, int]]) -> dict[str, tuple[int, int]]:
    return {k: v for k, v in sizes.items() if v[0] > MAX_POSITIONAL or v[1] > MAX_LINES}


def test_function_sizes_within_limits_or_allowed() -> None:
    found = offenders(measure(_trees()))
    new = {k: v for k, v in found.items() if k not in ALLOWED}
    grew = {k: (ALLOWED[k], v) for k, v in found.items()
            if k in ALLOWED and (v[0] > ALLOWED[k][0] or v[1] > ALLOWED[k][1])}
    stale = sorted(set(ALLOWED) - set(found))
    assert not new, f"functions over {MAX_POSITIONAL} positional parameters or {MAX_LINES} lines: {new}"
    assert not grew, f"allowed functions grew (allowed, now): {grew}"
    assert not stale, f"no longer over the limits: remove from ALLOWED: {stale}"


def test_the_measure_counts_positional_parameters_and_lines() -> None:
    """A known answer: keyword-only parameters do not count, ``self`` does, the def line and
    the last line do; nested functions and methods are named by their qualname."""
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES - 1))
    src = (f"def long(a, /, b, *args, c, d=1, **kw):\n{body}\n"
           "class C:\n    def m(self, a, b, c, d, e, f, g, h, i, j, k, l):\n        def inner(x):\n"
           "            return x\n        return inner\n")
    sizes = measure({"m.py": ast.parse(src)})
    assert sizes["m.py:long"] == (2, MAX_LINES)
    assert sizes["m.py:C.m"] == (13, 4) and sizes["m.py:C.m.inner"] == (1, 2)
    assert offenders(sizes) == {"m.py:C.m": (13, 4)}
    longer = measure({"m.py": ast.parse(src.replace("    x0 = 0\n", "    x0 = 0\n    y = 0\n"))})
    assert offenders(longer) == {"m.py:long": (2, MAX_LINES + 1), "m.py:C.m": (13, 4)}


def _package_function_names(trees: dict[str, ast.Module]) -> set[str]:
    return {node.name for tree in trees.values() for _, node in _functions(tree)}


def positional_flags(trees: dict[str, ast.Module]) -> list[str]:
    """``path:line callee`` of every call to a function of the package (by name, or a method on
    ``self`` / ``cls``) that passes a literal ``True`` / ``False`` positionally."""
    names = _package_function_names(trees)
    out = []
    for path, tree in trees.items():
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            f = node.func  # a plain name, or a method of self / cls (not list.index(True) and the like)
            callee = f.id if isinstance(f, ast.Name) else None
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in ("self", "cls"):
                callee = f.attr
            if callee in names and any(isinstance(a, ast.Constant) and isinstance(a.value, bool)
                                       for a in node.args):
                out.append(f"{path}:{node.lineno} {callee}")
    return out


def test_no_positional_flags_at_call_sites() -> None:
    trees = _trees()
    assert positional_flags(trees) == []
    bad = {"m.py": ast.parse("def f(a, flag):\n    return a\nf(1, True)\nf(1, flag=True)\n[1].index(True)\n"
                             "class C:\n    def g(self, on):\n        return self.g(False)\n")}
    assert positional_flags(bad) == ["m.py:3 f", "m.py:8 g"]


CACHE_OWNER = "sim/packing.py"
"""The one module that keeps caches on other modules' (frozen) objects: the packed blocks."""
FOREIGN_CACHE_EXCEPTIONS = {
    # a cache on gymnasium's Box (a third-party object), not on an object of the package
    "envs/parallel_env.py:_tolerant_bounds",
}


def foreign_private_access(trees: dict[str, ast.Module]) -> list[str]:
    """``path:function`` of every read or write of another object's private state outside
    :data:`CACHE_OWNER`: ``object.__setattr__(x, "_name", ...)`` or ``x.__dict__`` with ``x``
    not ``self``."""
    out = []
    for path, tree in trees.items():
        if path == CACHE_OWNER:
            continue
        for name, fn in _functions(tree):
            for node in ast.walk(fn):
                hit = False
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr == "__setattr__" and isinstance(node.func.value, ast.Name)
                        and node.func.value.id == "object" and len(node.args) >= 2):
                    target, key = node.args[0], node.args[1]
                    hit = (not (isinstance(target, ast.Name) and target.id == "self")
                           and isinstance(key, ast.Constant) and str(key.value).startswith("_"))
                elif isinstance(node, ast.Attribute) and node.attr == "__dict__":
                    hit = not (isinstance(node.value, ast.Name) and node.value.id == "self")
                if hit and f"{path}:{name}" not in FOREIGN_CACHE_EXCEPTIONS:
                    out.append(f"{path}:{name}")
    return sorted(set(out))


def test_only_packing_touches_the_packed_caches() -> None:
    """The vector env, the step and the case builder reach the packed blocks through
    :mod:`merge_env.sim.packing`'s public functions, not by writing private attributes."""
    assert foreign_private_access(_trees()) == []
    bad = {"m.py": ast.parse("def f(s, p):\n    object.__setattr__(s, '_blk', 1)\n    return p.__dict__.get('_k')\n"
                             "def g(self):\n    object.__setattr__(self, '_x', 1)\n    object.__setattr__(s, 'x', 1)\n")}
    assert foreign_private_access(bad) == ["m.py:f"]
