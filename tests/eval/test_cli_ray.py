"""The long commands on ``--backend ray`` give the same files as on the local back end."""

from __future__ import annotations

import pytest

from eval.cli import main


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    out = tmp_path_factory.mktemp("cases")
    assert main(["simulate", "--cases", "24", "--seed", "3", "--out", str(out), "--no-progress"]) == 0
    return out


def test_evaluate_identical_on_ray(ray_local, cases, tmp_path) -> None:
    common = ["evaluate", "--predictor", "uniform", "cv", "irl", "--data", str(cases),
              "--bootstrap", "100", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "local.json")]) == 0
    assert main([*common, "--out", str(tmp_path / "ray.json"), "--backend", "ray",
                 "--workers", "2"]) == 0
    assert (tmp_path / "local.json").read_bytes() == (tmp_path / "ray.json").read_bytes()


@pytest.mark.parametrize(("flags", "message"), [
    (["--ray-address", "127.0.0.1:1"], "--ray-address: only the ray back end takes a cluster address"),
    (["--workers", "0"], "--workers: must be a positive integer, got 0"),
])  # fmt: skip
def test_bad_backend_flags_are_one_line_errors(cases, tmp_path, capsys, flags, message) -> None:
    """BackendConfig's own check, worded with the flag's name."""
    rc = main(["evaluate", "--predictor", "uniform", "--data", str(cases), "--out",
               str(tmp_path / "x.json"), *flags, "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_closed_loop_identical_on_ray(ray_local, tmp_path) -> None:
    common = ["closed-loop", "--planner", "gap", "risk", "--predictor", "uniform", "cv",
              "--episodes", "4", "--seed", "1", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--workers", "2"]) == 0
    for name in ("decisions.jsonl", "summary.json", "summary.md"):
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "ray" / name).read_bytes(), name


def test_closed_loop_local_pool_identical(tmp_path) -> None:
    common = ["closed-loop", "--planner", "gap", "--predictor", "uniform", "--episodes", "3",
              "--seed", "2", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    assert main([*common, "--out", str(tmp_path / "two"), "--workers", "2"]) == 0
    for name in ("decisions.jsonl", "summary.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in ("summary.json", ".lock")}


def test_simulate_identical_on_ray(ray_local, tmp_path) -> None:
    common = ["simulate", "--cases", "30", "--seed", "5", "--shard-size", "10", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "local"), "--workers", "2"]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--workers", "2"]) == 0
    local, ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert len(local) >= 5 and local == ray  # shards, case table and manifest, byte for byte
