"""The predictor interface: errors, parameters and safe model files."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from merge_env.samples import DEFAULT_PATTERNS
from predictors.base import (
    FORMAT_VERSION,
    ModelFileError,
    NotFittedError,
    PatternMismatchError,
    read_model_file,
)
from predictors.baselines import ConstantVelocityPredictor, UniformPredictor
from predictors.conformance import make_synthetic_samples
from predictors.irl import IRLPredictor
from predictors.registry import load_model


@pytest.fixture(scope="module")
def train():
    return make_synthetic_samples(6, 5, seed=7)


def test_not_fitted_error_is_like_sklearns(train) -> None:
    assert issubclass(NotFittedError, ValueError) and issubclass(NotFittedError, AttributeError)
    with pytest.raises(NotFittedError, match="not fitted"):
        ConstantVelocityPredictor().predict_proba(train.queries)


def test_params_follow_sklearn_habits(train) -> None:
    m = IRLPredictor(l2=0.5)
    assert m.get_params()["l2"] == 0.5 and not any(k.endswith("_") for k in vars(m))
    assert "l2=0.5" in repr(m)
    m.set_params(max_iter=3)
    assert m.max_iter == 3
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        m.set_params(nope=1)
    with pytest.raises(ValueError, match="demonstration"):
        IRLPredictor(demonstration="dream").fit(train)
    with pytest.raises(ValueError, match="SampleBatch"):
        UniformPredictor().fit(train.queries)  # type: ignore[arg-type]


def test_uniform_brier_is_known(train) -> None:
    p = UniformPredictor().fit(train).predict_proba(train.queries)
    o = np.eye(4)[train.gt]
    assert np.mean((p - o) ** 2) == pytest.approx(3 / 16)


def test_pattern_set_mismatch_is_a_clear_error(train) -> None:
    m = ConstantVelocityPredictor().fit(train)
    q = train.queries
    with pytest.raises(PatternMismatchError, match="trained for the 4 patterns"):
        m.predict_proba(replace(q, pattern_names=("a", "b", "c", "d")))
    three = make_synthetic_samples(3, 3, seed=1, pattern_names=DEFAULT_PATTERNS[:3])
    with pytest.raises(PatternMismatchError, match="queried with the 3 patterns"):
        m.predict_proba(three.queries)


def test_model_file_header_and_errors(train, tmp_path) -> None:
    m = ConstantVelocityPredictor().fit(train)
    path = m.save(tmp_path / "cv.model")  # exactly the path given, whatever its suffix
    assert path == tmp_path / "cv.model" and path.is_file() and not (tmp_path / "cv.model.npz").exists()
    meta, arrays = read_model_file(path)
    assert meta["kind"] == "cv" and meta["format_version"] == FORMAT_VERSION
    assert tuple(meta["pattern_names"]) == DEFAULT_PATTERNS
    # a loaded model keeps the pattern set it was trained for
    loaded = load_model(path)
    assert loaded.pattern_names_ == DEFAULT_PATTERNS and loaded.scale_ == m.scale_

    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="corrupt"):
        load_model(corrupt)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ModelFileError):
        ConstantVelocityPredictor.load(garbage)
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.npz")

    def rewrite(name: str, **changes) -> object:
        new = dict(meta, **changes)
        out = tmp_path / name
        np.savez(out, __meta__=np.array(json.dumps(new)), **arrays)
        return out

    with pytest.raises(ModelFileError, match="format version 99"):
        load_model(rewrite("v99.npz", format_version=99))
    with pytest.raises(ModelFileError, match="holds a 'cv' model, not 'uniform'"):
        UniformPredictor.load(path)
    with pytest.raises(ModelFileError, match="unknown predictor"):
        load_model(rewrite("kind.npz", kind="martian"))
    with pytest.raises(ModelFileError, match="no __meta__"):
        np.savez(tmp_path / "plain.npz", a=np.zeros(3))
        load_model(tmp_path / "plain.npz")
    # a model file holding a pickled object array is refused, not executed
    evil = tmp_path / "evil.npz"
    np.savez(evil, __meta__=np.array(json.dumps(meta)), x=np.array([object()], dtype=object))
    with pytest.raises(ModelFileError):
        load_model(evil)


def test_irl_weights_of_wrong_shape_are_rejected(train, tmp_path) -> None:
    m = IRLPredictor(max_iter=5).fit(train)
    path = m.save(tmp_path / "irl.npz")
    meta, arrays = read_model_file(path)
    arrays["theta"] = np.zeros(3)
    np.savez(tmp_path / "bad.npz", __meta__=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(ModelFileError, match=r"member 'theta': shape \(3,\), expected \(10,\)"):
        load_model(tmp_path / "bad.npz")
