"""Where units of work run: in this process, in a local process pool, or on a Ray cluster.

The long commands (``simulate``, ``evaluate``, ``bench``, ``closed-loop``, ``calibrate``) cut
their work into independent, deterministic units (a shard of seeds, a predictor, a block of
episodes, a trial) and hand them to :func:`run_tasks`, which yields ``(index, result)`` pairs as
units complete. Callers write outputs in index order (or write each unit under its own name), so
the files do not depend on the back end, the number of workers or the completion order: the same
command with ``--backend ray`` gives byte-identical outputs to ``--backend local``.

Back ends (:class:`BackendKind`):

- ``local`` (default): ``workers = 1`` runs in this process; more use a
  :class:`concurrent.futures.ProcessPoolExecutor` whose workers die with their parent
  (:func:`die_with_parent`).
- ``ray``: Ray tasks (``pip install "mergebench[ray]"``). With an address (``--ray-address``, or
  the standard ``RAY_ADDRESS`` variable) the driver connects to that cluster; without one Ray
  starts a local instance with ``workers`` CPUs, shut down again when the work is done. A task
  whose worker process dies is retried by Ray (``max_retries``), and since a unit's outputs are
  written by the driver (or atomically under a name fixed by the unit), a retried unit is neither
  lost nor duplicated.

Units are plain top-level functions of one picklable argument; a function bound to large shared
data (``functools.partial``) is stored once in Ray's object store, not once per task.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import enum
import os
import re
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, TypeVar

from tqdm.auto import tqdm

__all__ = [
    "BackendConfig",
    "BackendError",
    "BackendKind",
    "TaskPool",
    "check_backend",
    "default_workers",
    "die_with_parent",
    "fixed_torch_threads",
    "map_tasks",
    "ray_session",
    "run_tasks",
    "task_pool",
]

T = TypeVar("T")
R = TypeVar("R")

RAY_EXTRA_HINT = 'the ray back end needs Ray: pip install "mergebench[ray]"'


class BackendError(RuntimeError):
    """The back end cannot run the work (Ray missing or unreachable, a worker lacks a package)."""


class BackendKind(str, enum.Enum):
    """Where units of work run."""

    LOCAL = "local"
    RAY = "ray"


def default_workers() -> int:
    """Worker processes by default: 2, or 1 on a one-core machine."""
    return min(2, os.cpu_count() or 1)


@dataclass(frozen=True)
class BackendConfig:
    """How to run units of work.

    Attributes:
        kind: ``local`` (this process or a local process pool) or ``ray``.
        workers: local worker processes (1 = in this process); with Ray and no address, the CPUs
            of the local Ray instance. With a Ray address the cluster's size decides.
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``);
            ``None`` takes ``RAY_ADDRESS`` from the environment, else starts a local instance.
        max_retries: times Ray re-runs a unit whose worker died (system failures only; an
            exception raised by the unit itself is not retried).
        max_in_flight: units submitted ahead of completion (0 = ``2 * workers``, at least 2);
            bounds the memory that finished-but-unread results take.
    """

    kind: BackendKind = BackendKind.LOCAL
    workers: int = 1
    address: str | None = None
    max_retries: int = 3
    max_in_flight: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", BackendKind(self.kind))
        if not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 1:
            raise ValueError(f"workers: must be a positive integer, got {self.workers!r}")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"max_retries: must be an integer >= 0, got {self.max_retries!r}")
        if not isinstance(self.max_in_flight, int) or self.max_in_flight < 0:
            raise ValueError(f"max_in_flight: must be an integer >= 0, got {self.max_in_flight!r}")
        if self.address is not None and self.kind is not BackendKind.RAY:
            raise ValueError("address: only the ray back end takes a cluster address")

    def for_units(self, units: int) -> BackendConfig:
        """This configuration with ``workers`` capped at ``units`` (at least 1): a job of three
        units starts at most three worker processes, whatever ``--workers`` says."""
        n = max(1, min(self.workers, int(units)))
        return self if n == self.workers else dataclasses.replace(self, workers=n)

    @property
    def in_flight(self) -> int:
        """Units submitted ahead of completion."""
        return self.max_in_flight or max(2, 2 * self.workers)

    @property
    def ray_address(self) -> str | None:
        """The cluster address in force: :attr:`address`, else ``RAY_ADDRESS``, else ``None``."""
        return self.address or os.environ.get("RAY_ADDRESS") or None


@contextlib.contextmanager
def fixed_torch_threads(n: int = 1) -> Iterator[None]:
    """Run torch on ``n`` intra-op threads inside the block, then restore the setting.

    A unit that trains or runs a network does it inside this block, so its floating-point
    results do not depend on how many threads the process it lands in would use (the driver,
    a pool worker and a Ray worker differ). On small networks one thread is also the fastest.
    Without torch installed the block runs unchanged.
    """
    try:
        # imported here: torch loads only where a network is built or run (`import predictors` stays light)
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


# --- local process pool ------------------------------------------------------------------------

_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
_WATCH_INTERVAL_S = 0.25


def _pid_alive(pid: int) -> bool:
    if os.name != "posix":
        return True  # os.kill(pid, 0) would terminate the process on Windows
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _watch_parent(parent_pid: int, ppid: int) -> None:
    while True:
        time.sleep(_WATCH_INTERVAL_S)
        if os.getppid() != ppid or not _pid_alive(parent_pid):
            os._exit(1)


def die_with_parent(parent_pid: int) -> None:
    """Pool initializer: make this worker die with the process that started it.

    The worker ignores SIGINT (a Ctrl-C reaches the whole process group; the parent stops the
    run). On Linux the kernel kills the worker when its parent dies (``PR_SET_PDEATHSIG``); on
    every platform a daemon thread also exits the worker once its parent process is gone or it
    has been re-parented (checked every 0.25 s), so no worker outlives a ``kill -9``.
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the watchdog thread still applies
            pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    ppid = os.getppid()
    if not _pid_alive(parent_pid):  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid, ppid), daemon=True,
                     name="mergebench-parent-watch").start()


# --- task pools ------------------------------------------------------------------------------


class TaskPool:
    """Submit units of work and collect them as they finish (see :func:`task_pool`).

    ``submit(fn, *args)`` returns a handle; ``wait(handles)`` blocks until at least one is done
    and returns the done ones (in submission order); ``result(handle)`` gives a unit's result or
    raises its error. The in-process pool runs a unit at ``submit``.
    """

    def submit(self, fn: Callable[..., R], *args: Any) -> Any:
        """Start ``fn(*args)``; returns its handle."""
        raise NotImplementedError

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        """The handles among ``handles`` that are done (at least one)."""
        raise NotImplementedError

    def result(self, handle: Any) -> Any:
        """The result of a done unit (its exception is raised here)."""
        raise NotImplementedError

    def cancel(self, handles: Sequence[Any]) -> None:
        """Cancel units that have not finished (best effort)."""


class _Done:
    __slots__ = ("error", "value")

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.value, self.error = None, None
        try:
            self.value = fn(*args)
        except Exception as exc:
            self.error = exc


class _InProcess(TaskPool):
    def submit(self, fn: Callable[..., R], *args: Any) -> Any:
        return _Done(fn, args)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        return list(handles)

    def result(self, handle: Any) -> Any:
        if handle.error is not None:
            raise handle.error
        return handle.value


class _LocalPool(TaskPool):
    def __init__(self, pool: ProcessPoolExecutor) -> None:
        self.pool = pool

    def submit(self, fn: Callable[..., R], *args: Any) -> Any:
        return self.pool.submit(fn, *args)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = wait(list(handles), return_when=FIRST_COMPLETED)
        return [h for h in handles if h in done]

    def result(self, handle: Any) -> Any:
        return handle.result()

    def cancel(self, handles: Sequence[Any]) -> None:
        for h in handles:
            h.cancel()


class _RayPool(TaskPool):
    def __init__(self, ray: Any, cfg: BackendConfig) -> None:
        self.ray = ray
        self.remote = ray.remote(max_retries=cfg.max_retries, retry_exceptions=False)(_call)
        self.refs: dict[int, Any] = {}  # id(fn) -> object-store reference of fn

    def submit(self, fn: Callable[..., R], *args: Any) -> Any:
        ref = self.refs.get(id(fn))
        if ref is None:
            ref = self.refs[id(fn)] = (self.ray.put(fn), fn)  # keep fn alive: ids stay unique
        return self.remote.remote(ref[0], *args)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = self.ray.wait(list(handles), num_returns=1)
        ids = set(done)
        return [h for h in handles if h in ids]

    def result(self, handle: Any) -> Any:
        try:
            return self.ray.get(handle)
        except Exception as exc:
            err = _explain(self.ray, exc)
            if err is exc:
                raise
            raise err from exc

    def cancel(self, handles: Sequence[Any]) -> None:
        for h in handles:
            with contextlib.suppress(Exception):
                self.ray.cancel(h, force=True)


@contextlib.contextmanager
def task_pool(config: BackendConfig | None = None, *, wait_on_exit: bool = True) -> Iterator[TaskPool]:
    """A :class:`TaskPool` on the configured back end, closed on exit.

    Local with ``workers = 1``: in this process. Local with more: a process pool whose workers
    die with their parent (:func:`die_with_parent`); on exit it waits for started units when
    ``wait_on_exit`` (no file may land after the caller's clean-up), else returns at once (after
    an error or Ctrl-C the workers end with this process). Ray: tasks on the session of
    :func:`ray_session`.
    """
    cfg = config or BackendConfig()
    if cfg.kind is BackendKind.RAY:
        with ray_session(cfg) as ray:
            yield _RayPool(ray, cfg)
        return
    if cfg.workers == 1:
        yield _InProcess()
        return
    pool = ProcessPoolExecutor(max_workers=cfg.workers, initializer=die_with_parent,
                               initargs=(os.getpid(),))
    ok = False
    try:
        yield _LocalPool(pool)
        ok = True
    finally:
        pool.shutdown(wait=ok and wait_on_exit, cancel_futures=True)


# --- Ray -----------------------------------------------------------------------------------------


def _import_ray() -> Any:
    try:
        # imported here: the optional ray extra, needed only for --backend ray
        import ray
    except ImportError as exc:
        raise BackendError(RAY_EXTRA_HINT) from exc
    return ray


REACH_TIMEOUT_S = 5.0
"""Seconds to wait for a TCP answer from a Ray address before calling it unreachable (Ray's own
connection retries take minutes)."""


def _check_reachable(address: str) -> None:
    """Fail fast on a ``host:port`` / ``ray://host:port`` address that nothing answers on."""
    m = re.fullmatch(r"(?:ray://)?\[?([^\]]+?)\]?:(\d+)", address.strip())
    if m is None:
        return  # "auto" and other forms: Ray resolves them (and fails fast when nothing runs)
    host, port = m.group(1), int(m.group(2))
    try:
        with socket.create_connection((host, port), timeout=REACH_TIMEOUT_S):
            pass
    except OSError as exc:
        raise BackendError(
            f"cannot reach the Ray cluster at {address!r}: no answer on {host}:{port} "
            f"({exc.strerror or type(exc).__name__}); start it with `ray start --head` or check "
            "--ray-address / RAY_ADDRESS"
        ) from exc


def check_backend(cfg: BackendConfig) -> None:
    """Fail fast, before a command writes anything, where the back end cannot run: Ray missing,
    or a cluster address nothing answers on (a local back end always can).

    Raises:
        BackendError: one line, as :func:`ray_session` would raise it later.
    """
    if cfg.kind is not BackendKind.RAY:
        return
    ray = _import_ray()
    if not ray.is_initialized() and cfg.ray_address:
        _check_reachable(cfg.ray_address)


@contextlib.contextmanager
def ray_session(cfg: BackendConfig) -> Iterator[Any]:
    """The ``ray`` module, connected: to the configured cluster, or to a local instance started
    here (``num_cpus = workers``) and shut down on exit. A session already open is reused."""
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        address = cfg.ray_address
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
        if address:
            _check_reachable(address)
        try:
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=cfg.workers, **kw)
        except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise BackendError(f"cannot connect to {where}: {first}") from exc
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _call(fn: Callable[..., R], *args: Any) -> R:
    """Body of every Ray task (Ray resolves ``fn`` from the object store)."""
    return fn(*args)


def _explain(ray: Any, exc: BaseException) -> BaseException:
    """A user-facing error for a failed Ray task: a missing package on a worker gets a hint."""
    cause = getattr(exc, "cause", None) or exc.__cause__ or exc
    text = f"{type(cause).__name__}: {cause}"
    missing = re.search(r"No module named '([^']+)'", str(exc))
    if isinstance(cause, ModuleNotFoundError) or missing:
        name = getattr(cause, "name", None) or (missing.group(1) if missing else "a module")
        return BackendError(
            f"a Ray worker cannot import {name}: install mergebench on every node of the cluster "
            f"(or submit with a runtime_env that does; see docs/scale-out.md) ({text.splitlines()[0]})"
        )
    if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(cause, Exception):
        return cause  # the unit's own exception, as the local back end raises it
    return BackendError(f"a Ray task failed: {text.splitlines()[0]}")


def run_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    config: BackendConfig | None = None,
    *,
    desc: str = "",
    progress: bool = False,
    unit: str = "task",
) -> Iterator[tuple[int, R]]:
    """Run ``fn(task)`` for every task on the configured back end; yield ``(index, result)`` as
    units complete (any order). A progress bar (tqdm) counts completed units.

    Raises:
        BackendError: Ray is missing or unreachable, or a worker cannot import a package.
        Exception: whatever ``fn`` raised for a unit (the first one), as the local back end does.
    """

    tasks = list(tasks)
    cfg = (config or BackendConfig()).for_units(len(tasks))
    with tqdm(total=len(tasks), desc=desc or None, disable=not progress, unit=unit) as bar, \
            task_pool(cfg) as pool:
        running: dict[Any, int] = {}
        nxt = 0
        try:
            while nxt < len(tasks) or running:
                while nxt < len(tasks) and len(running) < cfg.in_flight:
                    running[pool.submit(fn, tasks[nxt])] = nxt
                    nxt += 1
                for handle in pool.wait(list(running)):
                    i = running.pop(handle)
                    result = pool.result(handle)
                    bar.update(1)
                    yield i, result
        finally:
            pool.cancel(list(running))


def map_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    config: BackendConfig | None = None,
    **kw: Any,
) -> list[R]:
    """:func:`run_tasks`, results in task order."""
    tasks = list(tasks)
    out: list[Any] = [None] * len(tasks)
    for i, result in run_tasks(fn, tasks, config, **kw):
        out[i] = result
    return out
