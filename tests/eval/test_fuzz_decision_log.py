"""Property-based fuzzing of the decision-log reader (issue 25).

Random lines inserted into a small valid log (hostile JSON: deep nesting, records whose
``record`` is not a string, huge integers, non-UTF-8 bytes, truncation). Property:
:func:`eval.decision_log.read_log` either returns the records or raises ``ValueError`` with one
line naming the file: never another exception type (no RecursionError, TypeError).
Settings: the ``readers-fuzz`` profile (tests/merge_env/data/test_fuzz_readers.py).
"""

from __future__ import annotations

import json
import os

from hypothesis import example, given, settings
from hypothesis import strategies as st

from eval.decision_log import read_log

FUZZ = settings.get_profile(os.environ.get("MERGEBENCH_FUZZ_PROFILE", "readers-fuzz"))

VALID = [
    json.dumps({"record": "run", "seed": 0, "episodes": 1}),
    json.dumps({"record": "decision", "planner": "gap", "predictor": "cv", "episode": 0}),
    json.dumps({"record": "episode", "planner": "gap", "predictor": "cv", "episode": 0}),
]
HOSTILE_LINES = st.one_of(
    st.integers(1, 50_000).map(lambda d: "[" * d + "]" * d),
    st.integers(1, 50_000).map(lambda d: '{"record": ' + "[" * d + "]" * d + "}"),
    st.sampled_from(['{"record": ["x"]}', '{"record": {"a": 1}}', '{"record": null}', "[]", "5",
                     '{"record": "episode", "episode": ' + "9" * 5000 + "}", "\udcff", "{"]),
    st.text(max_size=30),
)  # fmt: skip


@FUZZ
@given(lines=st.lists(st.tuples(st.integers(0, 3), HOSTILE_LINES), min_size=1, max_size=3),
       cut=st.integers(0, 40))
@example(lines=[(1, '{"record": ["x"]}')], cut=0)
@example(lines=[(3, "[" * 100_000 + "]" * 100_000)], cut=0)
def test_decision_logs_read_or_fail_in_one_line(tmp_path, lines, cut):
    text = list(VALID)
    for pos, line in lines:
        text.insert(pos, line)
    data = ("\n".join(text) + "\n").encode("utf-8", "surrogateescape")
    path = tmp_path / "decisions.jsonl"
    path.write_bytes(data[: len(data) - cut])
    try:
        contents = read_log(path)
    except ValueError as exc:
        msg = str(exc)
        assert msg.startswith(f"decision log {str(path)!r}") and "\n" not in msg, msg
        return
    assert all(isinstance(r, dict) for r in contents.runs + contents.decisions + contents.episodes)
