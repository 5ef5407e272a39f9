"""Where many matches run: a local process pool, or Ray tasks on one machine or a cluster.

An engine maps a picklable function over jobs (`key -> args`) and reports each job's outcome
as it arrives: the function's return value, or a `TaskError` when the function raised or the
process running it died. A job is never lost: every key is reported once, unless the run is
interrupted (Ctrl-C), in which case the outstanding jobs are cancelled, the ones that had
finished are still reported, and `run` returns False.

The function and its arguments travel by pickle (cloudpickle under Ray): a module-level
function goes by reference, so the workers must import the project. The local pool spawns
workers from this interpreter; Ray ships the project's own packages to every node through its
runtime environment (`py_modules`), so the nodes need only the dependencies installed
(`pip install 'panda-stacker[cluster]'` or the same requirements, on the same Python version).

Engines are context managers: the pool or the Ray connection lives from `__enter__` to
`__exit__` and is reused by every `run` in between (one per tuning trial, say); `__exit__`
always shuts everything down (a locally started Ray leaves no processes behind).
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import logging
import multiprocessing as mp
import os
import signal
import socket
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ENGINES = ("local", "ray")
EXTRA_HINT = "pip install -e '.[cluster]'"  # from a checkout; 'panda-stacker[cluster]' otherwise
POLL_S = 0.5  # [s] wall time between checks for finished tasks (and for Ctrl-C)
RAY_OBJECT_STORE_BYTES = 128 * 2**20  # [B] a local Ray's object store: rows are tiny
RAY_TASK_RETRIES = 1  # a task whose worker or node died runs once more before it is a crash
CONNECT_TIMEOUT_S = 10.0  # [s] for a cluster's address to answer before Ray is asked to join
# where `ray start --head` leaves the address that `auto` means (Ray's documented behaviour)
RAY_CURRENT_CLUSTER = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"

Key = Hashable
OnResult = Callable[[Key, Any], None]


class EngineError(Exception):
    """An engine cannot start or run; `str()` is one line for the user."""


class MissingExtra(EngineError):
    """An optional dependency is not installed; names the extra that brings it."""

    def __init__(self, what: str, module: str):
        super().__init__(f"{what} needs the optional extra 'cluster' ({module} is not "
                         f"installed): {EXTRA_HINT}")


def require(module: str, what: str):
    """Import an optional dependency or raise MissingExtra naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(what, module) from None


@dataclass(frozen=True)
class TaskError:
    """A job that did not return: it raised (`message` is 'Type: text') or its worker died
    (`message` starts 'worker died:'), or it was given up after a deadline."""

    message: str
    traceback: str | None = None

    @classmethod
    def from_exception(cls, exc: BaseException, prefix: str = "") -> "TaskError":
        text = " ".join(str(exc).split())
        return cls(f"{prefix}{type(exc).__name__}: {text}" if text else f"{prefix}"
                   f"{type(exc).__name__}",
                   "".join(traceback.format_exception(exc, limit=8)))


def check_address(text: str) -> str:
    """`auto` or HOST:PORT (a running Ray cluster's GCS address); raises EngineError."""
    if text == "auto":
        return text
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise EngineError(f"--address {text!r}: expected auto or HOST:PORT (e.g. "
                          f"10.0.0.5:6379, the address `ray start --head` prints)")
    return text


def make(name: str, workers: int | None = None, address: str | None = None):
    """The engine called `name` ('local' or 'ray'), not yet entered.

    workers: local processes (default 1, in this process), or the CPUs a locally started Ray
    uses (default all cores); address: a running Ray cluster ('auto' or HOST:PORT), Ray only.
    Raises EngineError (MissingExtra when Ray is not installed) before anything starts."""
    if name not in ENGINES:
        raise EngineError(f"--engine {name!r}: expected one of {', '.join(ENGINES)}")
    if name == "local":
        if address is not None:
            raise EngineError("--address applies to --engine ray only")
        return LocalEngine(workers or 1)
    require("ray", "--engine ray")
    if address is not None:
        address = check_address(address)
        if workers is not None:
            raise EngineError("--workers does not apply with --address (the cluster's CPUs "
                              "decide; each match takes one)")
    return RayEngine(address, workers)


class _StopAsInterrupt:
    """While entered, SIGTERM (`kill`, a batch system's stop) is handled as Ctrl-C is: the run
    cancels what is outstanding, keeps what finished, and the engine shuts down. A SIGTERM
    handler already set (app.cli's) is left in place."""

    def __enter__(self) -> None:
        self._old = None
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL):
            self._old = signal.signal(signal.SIGTERM, _raise_interrupt)

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGTERM, self._old)


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt("SIGTERM")


# --- local: a process pool (or this process, for one worker) -------------------------------


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the parent, which cancels and terminates them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalEngine:
    """`workers` spawned processes on this machine; with one worker, this process itself."""

    name = "local"

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise EngineError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.cpus = workers
        self._pool: cf.ProcessPoolExecutor | None = None
        self._signals = _StopAsInterrupt()

    def __enter__(self) -> "LocalEngine":
        self._signals.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._close(kill=bool(exc) and exc[0] is not None)
        finally:
            self._signals.__exit__()

    def describe(self) -> str:
        return f"local, {self.workers} worker{'s' if self.workers > 1 else ''}"

    def run(self, fn: Callable, jobs: Mapping[Key, tuple], on_result: OnResult,
            deadline_s: float | None = None) -> bool:
        """Run `fn(*args)` for every job; True when all were reported, False on Ctrl-C.

        deadline_s: [s] of wall time without any job finishing, after which the outstanding
        jobs are given up (reported as TaskError) and their workers terminated."""
        if self.workers == 1:
            return self._run_here(fn, jobs, on_result)
        pool = self._pool or cf.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=mp.get_context("spawn"),
            initializer=_ignore_sigint)
        self._pool = pool
        futures = {pool.submit(fn, *args): key for key, args in jobs.items()}
        reported: set[cf.Future] = set()
        broken = False
        try:
            pending = set(futures)
            while pending:
                done, pending = cf.wait(pending, timeout=deadline_s,
                                        return_when=cf.FIRST_COMPLETED)
                if not done:  # nothing finished within the deadline: give the rest up
                    for fut in pending:
                        reported.add(fut)
                        on_result(futures[fut], TaskError(
                            f"TimeoutError: no match finished within {deadline_s:.0f} s"))
                    broken = True
                    break
                for fut in done:
                    outcome = _future_outcome(fut)
                    broken |= isinstance(fut.exception(), cf.process.BrokenProcessPool)
                    reported.add(fut)
                    on_result(futures[fut], outcome)
        except KeyboardInterrupt:
            for fut, key in futures.items():  # finished before the interrupt: still reported
                if fut not in reported and fut.done() and not fut.cancelled() and not (
                        # its worker died of the same signal (sent to the process group)
                        isinstance(fut.exception(), cf.process.BrokenProcessPool)):
                    reported.add(fut)
                    on_result(key, _future_outcome(fut))
            self._close(kill=True)
            return False
        if broken:  # a dead worker breaks the whole pool: start a fresh one next time
            self._close(kill=True)
        return True

    def _run_here(self, fn: Callable, jobs: Mapping[Key, tuple], on_result: OnResult) -> bool:
        try:  # one handler around the whole loop: an interrupt between two jobs is caught too
            for key, args in jobs.items():
                try:
                    outcome = fn(*args)
                except Exception as exc:
                    outcome = TaskError.from_exception(exc)
                on_result(key, outcome)
        except KeyboardInterrupt:
            return False
        return True

    def _close(self, kill: bool) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if kill:  # running matches are abandoned, not awaited
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def _future_outcome(fut: cf.Future) -> Any:
    exc = fut.exception()
    if exc is None:
        return fut.result()
    if isinstance(exc, cf.process.BrokenProcessPool):
        return TaskError.from_exception(exc, prefix="worker died: ")
    return TaskError.from_exception(exc)


# --- Ray: one task per job, one CPU per task ------------------------------------------------


def _call(fn: Callable, *args: Any) -> Any:
    """The Ray task: one job."""
    return fn(*args)


def _project_modules() -> list:
    """The project's own packages, shipped to every Ray worker (runtime_env py_modules)."""
    return [importlib.import_module(name) for name in ("app", "motion", "settings", "states")]


def _check_answers(address: str) -> None:
    """Raise EngineError unless something accepts a TCP connection at the cluster's address
    (for `auto`: the one recorded by the last `ray start --head` here, or RAY_ADDRESS)."""
    target = os.environ.get("RAY_ADDRESS") if address == "auto" else address
    if address == "auto" and not target and RAY_CURRENT_CLUSTER.is_file():
        target = RAY_CURRENT_CLUSTER.read_text().strip()
    if not target:
        return  # Ray says at once that it found no cluster
    host, _, port = target.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except (OSError, ValueError) as exc:
        raise EngineError(f"--address {address}: no Ray cluster answers at {target} within "
                          f"{CONNECT_TIMEOUT_S:.0f} s ({type(exc).__name__}: {exc}); is "
                          f"`ray start --head` running there?") from None


class RayEngine:
    """Ray tasks: on a cluster at `address`, or on a Ray started here with `cpus` CPUs."""

    name = "ray"

    def __init__(self, address: str | None = None, cpus: int | None = None):
        self.address = address
        # [CPUs] a local start's size; a cluster's is read once connected
        self.cpus = None if address is not None else cpus or os.cpu_count() or 1
        self._ray = None
        self._task = None
        self._signals = _StopAsInterrupt()

    def describe(self) -> str:
        where = f"cluster at {self.address}" if self.address else "started here"
        return f"ray, {where}, {self.cpus} CPUs"

    def __enter__(self) -> "RayEngine":
        ray = require("ray", "--engine ray")
        # Ray's usage statistics would be sent over the network: never from this program.
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kwargs: dict[str, Any] = dict(
            include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
            runtime_env={"py_modules": _project_modules(),
                         "excludes": ["__pycache__", "*.pyc"]},
        )
        if self.address is None:
            kwargs.update(num_cpus=self.cpus, object_store_memory=RAY_OBJECT_STORE_BYTES)
        else:  # Ray itself retries a silent address for many minutes: a deadline of our own
            _check_answers(self.address)
        try:
            # "local": a new Ray of our own, even where `ray start` left one running here
            ray.init(address=self.address or "local", **kwargs)
        except Exception as exc:
            ray.shutdown()
            where = f"--address {self.address}" if self.address else "a local Ray"
            raise EngineError(f"{where}: Ray did not start: {type(exc).__name__}: "
                              f"{' '.join(str(exc).split())}") from None
        self._ray = ray
        self._signals.__enter__()
        try:
            self.cpus = int(ray.cluster_resources().get("CPU", 0))
            if self.cpus < 1:
                raise EngineError(f"the Ray cluster at {self.address} has no CPUs for matches")
        except BaseException:
            self.__exit__()
            raise
        self._task = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(_call)
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self._ray is not None:
                self._ray.shutdown()
        finally:
            self._ray = self._task = None
            self._signals.__exit__()

    def run(self, fn: Callable, jobs: Mapping[Key, tuple], on_result: OnResult,
            deadline_s: float | None = None) -> bool:
        """As `LocalEngine.run`, as Ray tasks; cancelled tasks are force-stopped."""
        ray = self._ray
        if ray is None:
            raise EngineError("the Ray engine is used outside its `with` block")
        fn_ref = ray.put(fn)  # shipped once, not once per task
        refs = {self._task.remote(fn_ref, *args): key for key, args in jobs.items()}
        pending = list(refs)
        last = time.monotonic()
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
                if ready:
                    last = time.monotonic()
                elif deadline_s is not None and time.monotonic() - last > deadline_s:
                    for ref in pending:
                        ray.cancel(ref, force=True)
                        on_result(refs[ref], TaskError(
                            f"TimeoutError: no match finished within {deadline_s:.0f} s"))
                    return True
                for ref in ready:
                    on_result(refs[ref], self._outcome(ref))
        except KeyboardInterrupt:
            done, rest = ray.wait(pending, num_returns=len(pending), timeout=0) if pending \
                else ([], [])
            for ref in rest:
                ray.cancel(ref, force=True)
            for ref in done:  # finished before the interrupt: still reported
                on_result(refs[ref], self._outcome(ref))
            return False
        return True

    def _outcome(self, ref) -> Any:
        ray = self._ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # the function raised: its own error
            cause = exc.cause if exc.cause is not None else exc
            return TaskError(TaskError.from_exception(cause).message, str(exc))
        except ray.exceptions.RayError as exc:  # worker or node died, task cancelled, ...
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            return TaskError(f"worker died: {type(exc).__name__}: {first}".rstrip(": "))
