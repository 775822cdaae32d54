"""Fuzzing the model-file reader: random corruptions of saved models (issue 14).

Whatever is done to a saved model file (bytes flipped, cut or inserted; the JSON header's keys
and values replaced; members removed, added, or replaced by arrays of other shapes and
dtypes), :func:`predictors.registry.load_model` either returns a model whose predictions are
finite probabilities (or the documented :class:`PatternMismatchError` when the header's
pattern set was changed), or raises :class:`ModelFileError` (the documented error class); it
never raises anything else, never hangs (the ``hang_guard`` marker of tests/conftest.py fails a
hung test with a traceback; no timing is asserted) and never allocates more than
:data:`MEMORY_BOUND` (traced with :mod:`tracemalloc`).
"""

from __future__ import annotations

import io
import json
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predictors.base import ModelFileError, PatternMismatchError
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples
from predictors.hmm import HMMPredictor
from predictors.irl import IRLPredictor
from predictors.mdn import MDNPredictor
from predictors.registry import load_model

torch.set_num_threads(1)

MEMORY_BOUND = 64 << 20
"""Peak traced allocation allowed while loading and using one fuzzed file [bytes] (the
models are a few kB)."""

HANG_S = 300.0
"""Seconds after which a test of this module counts as hung (each takes seconds)."""
pytestmark = pytest.mark.hang_guard(HANG_S)

FUZZ = settings(
    max_examples=150,
    deadline=None,  # hangs: the hang_guard marker below; speed is not asserted
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    database=None,
    derandomize=True,  # the same examples on every run (no flaky CI); raise max_examples locally to explore
)


class _Env(dict):
    def __repr__(self) -> str:  # hypothesis prints fixtures of failing examples
        return "env"


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    train = make_synthetic_samples(6, 5, seed=11)
    d = tmp_path_factory.mktemp("fuzz")
    models = {
        "irl": IRLPredictor(max_iter=10, n_perturbed=2),
        "hmm": HMMPredictor(n_iter=2, n_states=2, n_mix=2),
        "mdn": MDNPredictor(n_epochs=1, n_nets=1, hidden=(4,)),
        "cv": ConstantVelocityPredictor(),
    }
    files = {k: m.fit(train).save(d / f"{k}.npz").read_bytes() for k, m in models.items()}
    return _Env(files=files, queries=train.subset(np.arange(4)).queries, dir=d)


def members(data: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    return json.loads(str(arrays.pop("__meta__"))), arrays


def pack(header: str, arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, __meta__=np.array(header), **arrays)
    return buf.getvalue()


def check(env, data: bytes) -> None:
    """Load ``data`` as a model file: a usable model or a ModelFileError, within the bound."""
    path = Path(env["dir"]) / "fuzzed.npz"
    path.write_bytes(data)
    tracemalloc.start()
    try:
        try:
            model = load_model(path)
        except ModelFileError:
            return
        try:
            p = model.predict_proba(env["queries"])
        except PatternMismatchError:  # the header's pattern set was changed: the documented error
            return
        assert np.all(np.isfinite(p)) and np.allclose(p.sum(axis=1), 1.0)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < MEMORY_BOUND, f"peak {peak} bytes"


KINDS = st.sampled_from(["irl", "hmm", "mdn", "cv"])
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@FUZZ
@given(kind=KINDS, data=st.data())
def test_byte_corruptions(env, kind, data) -> None:
    raw = bytearray(env["files"][kind])
    n_edits = data.draw(st.integers(1, 8))
    for _ in range(n_edits):
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "delete"]))
        pos = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if op == "flip" and raw:
            raw[pos] ^= data.draw(st.integers(1, 255))
        elif op == "cut":
            del raw[pos:]
        elif op == "insert":
            raw[pos:pos] = data.draw(st.binary(min_size=1, max_size=16))
        elif raw:
            del raw[pos : pos + data.draw(st.integers(1, 64))]
    check(env, bytes(raw))


@FUZZ
@given(kind=KINDS, data=st.data())
def test_header_corruptions(env, kind, data) -> None:
    meta, arrays = members(env["files"][kind])
    choice = data.draw(st.sampled_from(["whole", "field", "param", "extra", "text"]))
    if choice == "whole":
        header = json.dumps(data.draw(JSON))
    elif choice == "text":
        text = json.dumps(meta)
        pos = data.draw(st.integers(0, len(text)))
        header = text[:pos] + data.draw(st.text(max_size=8)) + text[pos + data.draw(st.integers(0, 8)) :]
    else:
        target = meta if choice == "field" else meta[{"param": "params", "extra": "extra"}[choice]]
        keys = [*sorted(target), "new_key"]
        key = data.draw(st.sampled_from(keys))
        if data.draw(st.booleans()) and key in target:
            del target[key]
        else:
            target[key] = data.draw(JSON)
        header = json.dumps(meta)
    check(env, pack(header, arrays))


DTYPES = st.sampled_from(["<f8", "<f4", ">f8", "<f2", "<i8", "|b1", "<c16", "<U3", "|V8"])


@FUZZ
@given(kind=KINDS, data=st.data())
def test_member_corruptions(env, kind, data) -> None:
    meta, arrays = members(env["files"][kind])
    names = [*sorted(arrays), "extra_member"]
    name = data.draw(st.sampled_from(names))
    op = data.draw(st.sampled_from(["remove", "replace", "values"]))
    if op == "remove":
        arrays.pop(name, None)
    elif op == "values" and name in arrays and arrays[name].dtype.kind == "f" and arrays[name].size:
        a = arrays[name].copy()
        idx = data.draw(st.integers(0, a.size - 1))
        a.flat[idx] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -1.0, 1e300, -1e300]))
        arrays[name] = a
    else:
        shape = tuple(data.draw(st.lists(st.integers(0, 5), max_size=4)))
        arrays[name] = np.zeros(shape, dtype=np.dtype(data.draw(DTYPES)))
    check(env, pack(json.dumps(meta), arrays))


def test_zip_members_of_other_kinds(env) -> None:
    # members that are not .npy files, a stored directory entry, a duplicate name
    base = env["files"]["irl"]
    for extra in ["notes.txt", "sub/", "theta.npy"]:
        buf = io.BytesIO(base)
        with zipfile.ZipFile(buf, "a") as zf:
            zf.writestr(extra, b"x")
        with pytest.raises(ModelFileError):
            check(env, buf.getvalue())
            raise ModelFileError("check returned: the file was accepted")
