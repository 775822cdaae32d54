"""``mergebench train`` and ``mergebench evaluate`` end to end on a few simulated cases."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from eval.cli import main
from predictors.registry import load_model

torch.set_num_threads(1)


def test_train_then_evaluate(data_dir, tmp_path, capsys) -> None:
    model = tmp_path / "irl.npz"
    rc = main(["train", "--predictor", "irl", "--data", str(data_dir), "--out", str(model),
               "--param", "max_iter=30", "--no-progress"])  # fmt: skip
    assert rc == 0 and model.is_file()
    assert "trained irl on" in capsys.readouterr().out
    assert load_model(model).kind == "irl"

    out = tmp_path / "results.json"
    rc = main(["evaluate", "--predictor", "uniform", "cv", str(model), "--data", str(data_dir),
               "--out", str(out), "--bootstrap", "30", "--test-fraction", "0.3", "--per-sample",
               "--no-progress"])  # fmt: skip
    assert rc == 0
    res = json.loads(out.read_text())
    preds = res["predictors"]
    assert set(preds) == {"uniform", "cv", "irl"}
    for r in preds.values():
        assert {"B", "G", "C", "D", "Bc", "n_samples", "normalisation", "ci"} <= set(r)
        assert r["normalisation"] == "global" and r["n_samples"] == res["data"]["n_test"]
        # (up to rounding: the uniform predictor's B is the same in every resample)
        assert r["ci"]["B"][0] - 1e-12 <= r["B"] <= r["ci"]["B"][1] + 1e-12
        assert r["Bc"] == pytest.approx(r["G"] + r["C"] + r["D"])
    assert preds["uniform"]["B"] == pytest.approx(3 / 16)
    assert preds["irl"]["origin"] == "model file" and preds["cv"]["origin"].startswith("trained")
    probs = np.array(res["per_sample"]["probs"]["cv"])
    assert probs.shape == (res["data"]["n_test"], 4)
    assert sum(preds["cv"]["per_sample"]["B"]) == pytest.approx(preds["cv"]["B"])
    assert "uniform" in capsys.readouterr().out


def test_evaluate_model_files_on_all_data_and_errors(data_dir, tmp_path, capsys) -> None:
    model = tmp_path / "cv.npz"
    assert main(["train", "--predictor", "cv", "--data", str(data_dir), "--out", str(model),
                 "--no-progress"]) == 0  # fmt: skip
    out = tmp_path / "all.json"
    assert main(["evaluate", "--predictor", str(model), "--data", str(data_dir), "--out", str(out),
                 "--no-split", "--bootstrap", "0", "--normalisation", "per_sample",
                 "--no-progress"]) == 0  # fmt: skip
    res = json.loads(out.read_text())
    assert res["data"]["split"] == "none" and res["predictors"]["cv"]["normalisation"] == "per_sample"
    # names cannot be trained when every case is scored
    assert main(["evaluate", "--predictor", "cv", "--data", str(data_dir), "--out", str(out),
                 "--no-split", "--no-progress"]) == 2  # fmt: skip
    assert main(["train", "--predictor", "nope", "--data", str(data_dir), "--out", str(model),
                 "--no-progress"]) == 2  # fmt: skip
    assert "unknown predictor 'nope'" in capsys.readouterr().err
    assert main(["train", "--predictor", "cv", "--data", str(data_dir), "--out", str(model),
                 "--param", "oops", "--no-progress"]) == 2  # fmt: skip
