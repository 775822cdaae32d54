"""Model files are checked against their header before use (issue 14).

Each test rewrites a real saved model with plain numpy / zipfile (not the reader under test) and
checks the reader's answer: a :class:`ModelFileError` naming the problem, never a silent
uniform prediction, a raw traceback or numpy's pickle advice.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from predictors.base import MAX_MODEL_BYTES, ModelFileError
from predictors.baselines import ConstantVelocityPredictor
from predictors.conformance import make_synthetic_samples
from predictors.hmm import HMMPredictor
from predictors.irl import IRLPredictor
from predictors.mdn import MDNPredictor
from predictors.registry import load_model

torch.set_num_threads(1)

FACTORIES = {
    "irl": lambda: IRLPredictor(max_iter=20, n_perturbed=2),
    "hmm": lambda: HMMPredictor(n_iter=3, n_states=2, n_mix=2),
    "mdn": lambda: MDNPredictor(n_epochs=1, n_nets=1, hidden=(8,)),
    "cv": lambda: ConstantVelocityPredictor(),
}


@pytest.fixture(scope="module")
def train():
    return make_synthetic_samples(8, 6, seed=3)


@pytest.fixture(scope="module")
def saved(train, tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    return {k: f().fit(train).save(d / f"{k}.npz") for k, f in FACTORIES.items()}


def members(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    return json.loads(str(arrays.pop("__meta__"))), arrays


KEEP = object()


def rewrite(path: Path, out: Path, *, meta: object = KEEP, **arrays: np.ndarray | None) -> Path:
    """``path`` with header ``meta`` (when given) and members replaced (None: removed)."""
    old_meta, old = members(path)
    new = {k: v for k, v in {**old, **arrays}.items() if v is not None}
    header = json.dumps(old_meta if meta is KEEP else meta)
    np.savez(out, __meta__=np.array(header), **new)
    return out


def header_with(path: Path, **changes: object) -> dict:
    meta, _ = members(path)
    return {**meta, **changes}


def test_round_trip_still_works(saved, train) -> None:
    for kind, path in saved.items():
        model = load_model(path)
        assert model.kind == kind
        p = model.predict_proba(train.queries)
        assert np.allclose(p.sum(axis=1), 1.0)


@pytest.mark.parametrize(
    ("kind", "member", "value"),
    [
        ("irl", "theta", np.nan),
        ("irl", "theta", np.inf),
        ("hmm", "vars_", np.nan),
        ("hmm", "means_", -np.inf),
        ("mdn", "net.0.0.weight", np.inf),
    ],
)
def test_non_finite_weights_are_rejected(saved, tmp_path, kind, member, value) -> None:
    _, arrays = members(saved[kind])
    bad = arrays[member].copy()
    bad.flat[0] = value
    out = rewrite(saved[kind], tmp_path / "bad.npz", **{member: bad})
    with pytest.raises(ModelFileError, match=f"member '{member}': holds NaN or infinite"):
        load_model(out)


def test_zero_feature_scale_is_rejected(saved, tmp_path) -> None:
    _, arrays = members(saved["irl"])
    scale = arrays["feature_scale"].copy()
    scale[2] = 0.0
    with pytest.raises(ModelFileError, match="'feature_scale': values must be positive"):
        load_model(rewrite(saved["irl"], tmp_path / "s0.npz", feature_scale=scale))


@pytest.mark.parametrize("kind", ["irl", "mdn"])
@pytest.mark.parametrize("temperature", [0.0, -1.0, float("nan"), float("inf"), True, "hot"])
def test_temperature_must_be_positive_and_finite(saved, tmp_path, kind, temperature) -> None:
    meta = header_with(saved[kind])
    meta["extra"] = {**meta["extra"], "temperature": temperature}
    with pytest.raises(ModelFileError, match="temperature: must be"):
        load_model(rewrite(saved[kind], tmp_path / "t.npz", meta=meta))


@pytest.mark.parametrize("temperature", [0.0, -1.0, float("nan"), float("inf"), True])
def test_temperature_hyperparameter_is_checked_at_fit(train, temperature) -> None:
    with pytest.raises(ValueError, match="temperature"):
        IRLPredictor(temperature=temperature, max_iter=2).fit(train)


def test_cv_scale_must_be_positive(saved, tmp_path) -> None:
    meta = header_with(saved["cv"])
    meta["extra"] = {"scale": 0}
    with pytest.raises(ModelFileError, match="scale: must be positive"):
        load_model(rewrite(saved["cv"], tmp_path / "cv0.npz", meta=meta))


@pytest.mark.parametrize("version", [True, 1.0, "1", None])
def test_format_version_must_be_an_int(saved, tmp_path, version) -> None:
    out = rewrite(saved["irl"], tmp_path / "v.npz", meta=header_with(saved["irl"], format_version=version))
    with pytest.raises(ModelFileError, match=r"header field 'format_version' is"):
        load_model(out)


def test_complex_theta_is_rejected(saved, tmp_path) -> None:
    _, arrays = members(saved["irl"])
    out = rewrite(saved["irl"], tmp_path / "c.npz", theta=arrays["theta"].astype(np.complex128))
    with pytest.raises(ModelFileError, match="'theta': dtype complex128"):
        load_model(out)


@pytest.mark.parametrize("header", [5, None, [1, 2], "text"])
def test_header_that_is_not_an_object(saved, tmp_path, header) -> None:
    out = rewrite(saved["irl"], tmp_path / "h.npz", meta=header)
    with pytest.raises(ModelFileError, match=r"header is a JSON .*, not an object"):
        load_model(out)


def test_unexpected_and_missing_members(saved, tmp_path) -> None:
    with pytest.raises(ModelFileError, match=r"unexpected member\(s\) \['extra'\]"):
        load_model(rewrite(saved["irl"], tmp_path / "x.npz", extra=np.zeros(3)))
    with pytest.raises(ModelFileError, match=r"lacks the member\(s\) \['theta'\]"):
        load_model(rewrite(saved["irl"], tmp_path / "m.npz", theta=None))


def test_oversized_member_is_refused_from_the_zip_directory(saved, tmp_path) -> None:
    # a small file whose extra member deflates to more than MAX_MODEL_BYTES: refused from the
    # sizes in the zip directory, before anything is decompressed
    out = tmp_path / "bomb.npz"
    out.write_bytes(saved["irl"].read_bytes())
    size = MAX_MODEL_BYTES + (1 << 20)
    with zipfile.ZipFile(out, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("pad.npy", "w", force_zip64=True) as fh:
            chunk = bytes(1 << 22)
            for _ in range(size // len(chunk)):
                fh.write(chunk)
    assert out.stat().st_size < size // 100
    with pytest.raises(ModelFileError, match="uncompressed, more than"):
        load_model(out)


def test_hyperparameters_that_imply_other_shapes(saved, tmp_path) -> None:
    # a header asking for a huge network: refused by the width bound (issue 25; before, by
    # shape), nothing that size is allocated
    meta = header_with(saved["mdn"])
    meta["params"] = {**meta["params"], "hidden": [10**9]}
    with pytest.raises(ModelFileError, match=r"MDNPredictor.hidden: must be an integer in \[1, 4096\], got 1000000000"):
        load_model(rewrite(saved["mdn"], tmp_path / "big.npz", meta=meta))
    meta["params"] = {**meta["params"], "hidden": [16, *meta["params"]["hidden"][1:]]}  # in bounds, other shapes
    with pytest.raises(ModelFileError, match=r"'net.0.0.weight': shape \(8, 9\), expected \(16, 9\)"):
        load_model(rewrite(saved["mdn"], tmp_path / "other.npz", meta=meta))
    meta = header_with(saved["hmm"])
    meta["params"] = {**meta["params"], "n_states": 3}
    with pytest.raises(ModelFileError, match="'startprob_': shape"):
        load_model(rewrite(saved["hmm"], tmp_path / "s3.npz", meta=meta))
    # found by the fuzz suite: a huge count loaded fine, then overflowed at prediction
    meta = header_with(saved["mdn"])
    meta["params"] = {**meta["params"], "block_steps": 9.223372036854776e18}
    with pytest.raises(ModelFileError, match=r"MDNPredictor.block_steps: must be an integer in \[1, 1000\]"):
        load_model(rewrite(saved["mdn"], tmp_path / "bs.npz", meta=meta))
    meta = header_with(saved["irl"])
    meta["params"] = {**meta["params"], "no_such_param": 1}
    with pytest.raises(ModelFileError, match=r"invalid header: .*no_such_param"):
        load_model(rewrite(saved["irl"], tmp_path / "p.npz", meta=meta))


def test_non_model_files_do_not_show_numpy_pickle_advice(saved, tmp_path) -> None:
    files = {
        "pickle.npz": pickle.dumps({"a": 1}),
        "text.npz": b"kind: irl\n",
        "empty.npz": b"",
    }
    np.save(tmp_path / "array.npy", np.zeros(3))
    with open(tmp_path / "objects.npy", "wb") as fh:
        np.save(fh, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    for path in [*(tmp_path / n for n in files), tmp_path / "array.npy", tmp_path / "objects.npy"]:
        with pytest.raises(ModelFileError, match="not a model file") as exc:
            load_model(path)
        assert "allow_pickle" not in str(exc.value)
    evil = tmp_path / "evil.npz"
    _, arrays = members(saved["irl"])
    theta = np.array([object()] * arrays["theta"].size, dtype=object)
    np.savez(evil, __meta__=np.array(json.dumps(header_with(saved["irl"]))), feature_scale=arrays["feature_scale"], theta=theta)
    with pytest.raises(ModelFileError) as exc:
        load_model(evil)
    assert "allow_pickle" not in str(exc.value) and "Python objects" in str(exc.value)
    with pytest.raises(ModelFileError, match="is not a file"):
        load_model(tmp_path)
