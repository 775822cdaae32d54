"""The long commands on ``--backend ray`` give the same files as on the local back end."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pandas as pd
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
    (["--workers", "0"], "--workers: must be an integer in [1, 256], got 0"),
    (["--workers", "1000"], "--workers: must be an integer in [1, 256], got 1000"),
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
    # the Ray tasks resolve the URI themselves (merge_env.io) to write their shards
    assert main([*common, "--out", (tmp_path / "ray").as_uri(), "--backend", "ray",
                 "--workers", "2"]) == 0
    local, ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert len(local) >= 5 and local == ray  # shards, case table and manifest, byte for byte


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/stat", "rb") as fh:
        return int(fh.read().rsplit(b")", 1)[1].split()[1])


def _descends_from_us(pid: int) -> bool:
    try:
        while pid > 1:
            pid = _parent(pid)
            if pid == os.getpid():
                return True
    except (OSError, ValueError, IndexError):
        pass
    return False


def _workers_running_a_unit() -> list[int]:
    """Pids of this test's Ray workers that are running a unit (Ray titles a worker
    ``ray::<function>`` while it runs a task, ``ray::IDLE`` otherwise); workers of other Ray
    instances on the machine are left alone."""
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as fh:
                title = fh.read()
        except OSError:
            continue
        if title.startswith(b"ray::_call") and _descends_from_us(int(d)):
            pids.append(int(d))
    return pids


@pytest.mark.hang_guard(180)
def test_simulate_survives_a_killed_ray_worker(ray_local, tmp_path) -> None:
    """SIGKILL a Ray worker while it simulates a shard: Ray runs the shard again, and the output
    has every shard once, byte-identical to the local back end's."""
    if not os.path.isdir("/proc/self"):
        pytest.skip("finds Ray's worker processes through /proc (Linux)")
    common = ["simulate", "--cases", "60", "--seed", "7", "--shard-size", "20", "--no-progress"]
    assert main([*common, "--out", str(tmp_path / "local"), "--workers", "2"]) == 0
    killed: list[int] = []
    stop = threading.Event()

    def kill_one_running_worker() -> None:
        while not stop.is_set() and not killed:
            for pid in _workers_running_a_unit():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.005)

    killer = threading.Thread(target=kill_one_running_worker, daemon=True)
    killer.start()
    try:
        rc = main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--workers", "2"])
    finally:
        stop.set()
        killer.join()
    assert killed, "no Ray worker was seen running a shard"
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)  # it really died
    assert rc == 0
    local, ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert len(local) >= 5 and local == ray
    manifest = json.loads((tmp_path / "ray" / "_meta" / "manifest.json").read_text())
    ids = [c for rec in manifest["shards"].values() for c in rec["case_ids"]]
    table = pd.read_parquet(tmp_path / "ray" / "cases.parquet")
    assert len(ids) == len(set(ids)) == 60 and table["case_id"].tolist() == ids
    assert len(pd.read_parquet(tmp_path / "ray" / "tracks")["case_id"].unique()) == 60
