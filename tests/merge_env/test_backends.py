"""merge_env.backends: the same results on every back end, retries, clear errors."""

from __future__ import annotations

import functools
import os
import socket
import sys
import textwrap

import pytest

from merge_env.backends import BackendConfig, BackendError, BackendKind, map_tasks, run_tasks


def square(x: int) -> int:
    return x * x


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("unit 3 is bad")
    return x


def die_once(marker_dir: str, x: int) -> int:
    """Kills its own worker process the first time it runs unit 2 (a worker dying mid-task)."""
    marker = os.path.join(marker_dir, f"ran-{x}")
    if x == 2 and not os.path.exists(marker):
        with open(marker, "w"):
            pass
        os._exit(1)
    return 10 * x


def test_config_validation() -> None:
    assert BackendConfig(kind="ray").kind is BackendKind.RAY
    for bad in ({"workers": 0}, {"workers": 1.5}, {"max_retries": -1}, {"kind": "spark"},
                {"address": "host:1"}):
        with pytest.raises(ValueError):
            BackendConfig(**bad)


@pytest.mark.parametrize("workers", [1, 2])
def test_local_backend_results_in_order(workers: int) -> None:
    cfg = BackendConfig(workers=workers)
    assert map_tasks(square, range(7), cfg) == [i * i for i in range(7)]
    assert sorted(i for i, _ in run_tasks(square, range(7), cfg)) == list(range(7))


@pytest.mark.parametrize("workers", [1, 2])
def test_local_backend_raises_the_units_error(workers: int) -> None:
    with pytest.raises(ValueError, match="unit 3 is bad"):
        map_tasks(fail_on_three, range(5), BackendConfig(workers=workers))


def test_unreachable_cluster_fails_fast() -> None:
    pytest.importorskip("ray", reason="the ray extra is not installed")
    with socket.socket() as s:  # a free loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(BackendError, match=f"cannot reach the Ray cluster at '127.0.0.1:{port}'"):
        map_tasks(square, range(2), BackendConfig(kind="ray", address=f"127.0.0.1:{port}"))


def test_missing_ray_gives_the_extra_hint(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(BackendError, match=r'pip install "mergebench\[ray\]"'):
        map_tasks(square, range(2), BackendConfig(kind="ray"))




def test_ray_matches_local(ray_local) -> None:
    cfg = BackendConfig(kind="ray", workers=2)
    assert map_tasks(square, range(9), cfg) == map_tasks(square, range(9), BackendConfig())
    assert ray_local.is_initialized()  # a session opened by the caller is left open


def test_ray_raises_the_units_own_error(ray_local) -> None:
    with pytest.raises(ValueError, match="unit 3 is bad"):
        map_tasks(fail_on_three, range(5), BackendConfig(kind="ray"))


def test_ray_retries_a_killed_worker(ray_local, tmp_path) -> None:
    fn = functools.partial(die_once, str(tmp_path))
    assert map_tasks(fn, range(4), BackendConfig(kind="ray")) == [0, 10, 20, 30]
    assert (tmp_path / "ran-2").exists()  # the unit really died once


def test_ray_worker_missing_a_package(ray_local, tmp_path, monkeypatch) -> None:
    (tmp_path / "driver_only_mod.py").write_text(textwrap.dedent("""
        def f(x):
            return x + 1
    """))
    monkeypatch.syspath_prepend(str(tmp_path))  # on the driver's path only, not the workers'
    import driver_only_mod

    with pytest.raises(BackendError, match="a Ray worker cannot import driver_only_mod"):
        map_tasks(driver_only_mod.f, range(2), BackendConfig(kind="ray"))
