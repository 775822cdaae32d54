"""Property-based fuzzing of preset files, reference / targets JSON and the bounded CLI flag
values (issue 25).

Random changes of a valid shipped preset (any field set to a hostile JSON value: ``null``,
booleans, strings, huge or non-finite numbers, lists of the wrong length, deep nesting) and of
a shipped reference. Properties:

* :func:`~merge_env.sim.preset_files.load_preset` either returns a preset whose every number
  is finite and that passes the dataclasses' own checks (it equals a rebuild from its own
  dictionary), or raises ``ValueError`` with one line that starts with the file's path: never
  another exception type (no TypeError, OverflowError, RecursionError);
* :func:`~merge_env.data.stats.load_reference` the same (one line naming the file);
* :func:`eval.commands.options.check_bound` accepts exactly the integers in ``[lo, hi]`` and
  names the flag otherwise.

Settings: the ``readers-fuzz`` profile of tests/merge_env/data/test_fuzz_readers.py (50
examples per property; ``MERGEBENCH_FUZZ_PROFILE=readers-fuzz-ci`` for 300).
"""

from __future__ import annotations

import copy
import json
import math
import os
from importlib import resources

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from eval.commands.options import LIMITS, check_bound
from merge_env.data.stats import load_reference
from merge_env.sim.drivers import PRESETS
from merge_env.sim.preset_files import load_preset, preset_from_dict, preset_to_dict, save_preset

FUZZ = settings.get_profile(os.environ.get("MERGEBENCH_FUZZ_PROFILE", "readers-fuzz"))

BASE = json.loads(json.dumps({"format": "mergebench-preset", "version": 1,
                              "preset": preset_to_dict(PRESETS["i80_congested"])}))
REF = json.loads(resources.files("merge_env.data").joinpath("references", "ngsim_i80.json").read_text())

HOSTILE = st.one_of(
    st.none(), st.booleans(), st.text(max_size=5), st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.just(-1.0), st.just(0), st.just(1e300),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6), st.just({}),
    st.just("x" * 1000), st.just([[[[[]]]]]),
)  # fmt: skip


def _paths(node, prefix=()):
    """Every (path, value) of a JSON document, containers included."""
    yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


PRESET_PATHS = [p for p, _ in _paths(BASE) if p]
REF_PATHS = [p for p, _ in _paths(REF) if p]


def _changed(doc, changes):
    out = copy.deepcopy(doc)
    for path, value in changes:
        node = out
        try:
            for k in path[:-1]:
                node = node[k]
            node[path[-1]] = copy.deepcopy(value)  # no object shared between changes
        except (KeyError, IndexError, TypeError):
            continue  # an earlier change replaced a parent
    return out


def _all_finite(obj) -> bool:
    return all(math.isfinite(v) for _, v in _paths(obj) if isinstance(v, float))


@FUZZ
@given(changes=st.lists(st.tuples(st.sampled_from(PRESET_PATHS), HOSTILE), min_size=1, max_size=4))
@example(changes=[(("preset", "target", "bias"), None)])
@example(changes=[(("preset", "idm", "v0"), [float("nan"), 1.0, 2.0, 3.0])])
@example(changes=[(("version",), 10**400)])
def test_preset_files_load_valid_or_fail_in_one_line(tmp_path, changes):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(_changed(BASE, changes)), encoding="utf-8")
    try:
        preset = load_preset(path)
    except ValueError as exc:
        text = str(exc)
        assert text.startswith(f"{path}: ") and "\n" not in text and len(text) < 600, text
        return
    as_dict = preset_to_dict(preset)
    assert _all_finite(as_dict) and preset_from_dict(as_dict) == preset
    assert isinstance(preset.name, str) and 0 < len(preset.name) <= 100


@FUZZ
@given(depth=st.integers(1, 200_000), where=st.sampled_from(["preset", "name", "version"]))
def test_deep_preset_json_is_one_line(tmp_path, depth, where):
    nested = "[" * depth + "]" * depth
    doc = {"format": "mergebench-preset", "version": 1, "preset": {"name": "x"}}
    text = json.dumps(doc).replace('"x"' if where == "name" else ('1' if where == "version" else '{"name": "x"}'),
                                   nested, 1)  # fmt: skip
    path = tmp_path / "d.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"^{path}: "):
        load_preset(path)


@FUZZ
@given(changes=st.lists(st.tuples(st.sampled_from(REF_PATHS), HOSTILE), min_size=1, max_size=4))
@example(changes=[(("samples",), {"accepted_lead_gap": ["x"]})])
def test_references_load_valid_or_fail_in_one_line(tmp_path, changes):
    path = tmp_path / "ref.json"
    path.write_text(json.dumps(_changed(REF, changes)), encoding="utf-8")
    try:
        ref = load_reference(path)
    except ValueError as exc:
        text = str(exc)
        assert text.startswith(f"{path}: ") and "\n" not in text and len(text) < 600, text
        return
    for q in ref["quantities"].values():
        assert all(not isinstance(v, bool) and (math.isnan(v) or abs(v) <= 1e12)
                   for k, v in q.items() if k != "note")  # fmt: skip


def test_saved_presets_pass_the_fuzzed_checks(tmp_path):
    for name, preset in PRESETS.items():
        assert load_preset(save_preset(preset, tmp_path / f"{name}.json")) == preset


@FUZZ
@given(flag=st.sampled_from(sorted(LIMITS)), lo=st.integers(0, 1),
       value=st.one_of(st.integers(-(10**40), 10**40), st.booleans(), st.floats(), st.none()))
@example(flag="--cases", lo=0, value=10**12)
@example(flag="--workers", lo=1, value=1000)
def test_bounded_flags_accept_exactly_their_range(flag, lo, value):
    hi = LIMITS[flag]
    ok = isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi
    if ok:
        assert check_bound(flag, value, lo=lo) == value
    else:
        with pytest.raises(ValueError, match=rf"^{flag}: must be an integer in \[{lo}, {hi}\], got "):
            check_bound(flag, value, lo=lo)
