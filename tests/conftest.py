"""Shared fixtures: a third-party distribution installed on sys.path (plug-in tests); a local Ray
instance (back-end tests). The ``hang_guard(seconds)`` marker: a test that runs longer fails with
a traceback of where it was (catches hangs in the fuzz suites; not a speed check). The
Hypothesis profiles of the whole suite (derandomized by default; see below)."""

from __future__ import annotations

import faulthandler
import signal
import sys
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# Hypothesis profiles, registered once for the whole suite. Every property test is derandomized
# by default ("suite"), so a test run draws the same examples each time and CI cannot go red
# on a fresh draw; the fuzz suites read MERGEBENCH_FUZZ_PROFILE: "readers-fuzz" (their default:
# 50 examples, derandomized) or "readers-fuzz-ci" (300 fresh examples per run, for deliberate
# fuzzing; a failure found that way becomes an explicit @example).
_FUZZ_CHECKS = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
settings.register_profile("suite", derandomize=True, deadline=None)
settings.register_profile("readers-fuzz", max_examples=50, deadline=None, derandomize=True,
                          suppress_health_check=_FUZZ_CHECKS)
settings.register_profile("readers-fuzz-ci", max_examples=300, deadline=None,
                          derandomize=False, suppress_health_check=_FUZZ_CHECKS)
settings.load_profile("suite")


def pytest_configure(config) -> None:
    config.addinivalue_line(
        "markers", "hang_guard(seconds): fail the test with a traceback if it has not finished after "
        "that long (a hang; speed is measured in benchmarks/, never asserted)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    """The ``hang_guard`` marker: SIGALRM prints the stack of where the test hung to the
    terminal and fails it (and fails any re-run of it every 5 s after); if the interpreter cannot
    get there (stuck in C code), faulthandler ends the run 600 s later."""
    marker = item.get_closest_marker("hang_guard")
    if marker is None or not hasattr(signal, "SIGALRM"):
        yield
        return
    seconds = float(marker.args[0])

    dumped = []

    def hung(signum, frame):
        # where it hung, on the terminal at once: output captured for the test would be lost if
        # the run ends here, and a property test's shrinking may re-run the hanging example
        if not dumped:
            dumped.append(True)
            capman = item.config.pluginmanager.getplugin("capturemanager")
            if capman is not None:
                capman.suspend(in_=True)
            try:
                sys.stderr.write(f"\nhang_guard: {item.nodeid} still running after "
                                 f"{seconds:.0f} s; its stack:\n")
                faulthandler.dump_traceback(file=sys.stderr, all_threads=False)
                sys.stderr.flush()
            finally:
                if capman is not None:
                    capman.resume()
        pytest.fail(f"hang_guard: {item.name} still running after {seconds:.0f} s (a hang?)")

    previous = signal.signal(signal.SIGALRM, hung)
    # then every 5 s: a Hypothesis test shrinks a failure by re-running it, so each re-run of a
    # hanging example fails too instead of hanging
    signal.setitimer(signal.ITIMER_REAL, seconds, 5.0)
    faulthandler.dump_traceback_later(seconds + 600.0, exit=True)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def install_distribution(tmp_path, monkeypatch) -> Iterator[Callable[[str, str, str], Path]]:
    """``install(module, source, entry_points_txt) -> site``: writes ``module.py`` and a
    ``<module>-0.1.dist-info`` (METADATA, entry_points.txt) into a fresh directory put first on
    sys.path, as pip would install a plug-in package; the module is forgotten afterwards."""
    site = tmp_path / "site"
    site.mkdir()
    modules: list[str] = []

    def install(module: str, source: str, entry_points_txt: str) -> Path:
        (site / f"{module}.py").write_text(textwrap.dedent(source))
        dist = site / f"{module}-0.1.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module.replace('_', '-')}\nVersion: 0.1\n")
        (dist / "entry_points.txt").write_text(textwrap.dedent(entry_points_txt))
        modules.append(module)
        return site

    monkeypatch.syspath_prepend(str(site))
    yield install
    for m in modules:
        sys.modules.pop(m, None)


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance with 2 CPUs for the tests of one module (skips without the ``ray``
    extra); the back ends reuse it instead of starting their own. Shut down after the module, so
    tests that need no open session (an unreachable address) are not affected."""
    ray = pytest.importorskip("ray", reason="the ray extra is not installed")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
