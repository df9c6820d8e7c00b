"""The local executor: a crash-proof process pool on this machine.

`LocalPool` queues units (a function and its picklable arguments, for one job) and runs them in a
spawn-based process pool, at most two per worker at a time. A worker that dies (the system's
out-of-memory killer, a crash in a library) breaks the whole pool; the pool is then replaced and
the units it held are rerun one at a time, so that only the unit that kills its worker again
fails, with `worker_crashed`. `--workers 1` runs units inline, in this process.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable
from concurrent.futures import (
    FIRST_COMPLETED,
    BrokenExecutor,
    Executor,
    Future,
    ProcessPoolExecutor,
    wait,
)
from typing import Any

from ..units.worker import set_worker_threads
from .base import Backlog, Job, Unit, internal_error, worker_crashed

log = logging.getLogger("wsvdcurate")


# ---------------------------------------------------------------- executors


class InlineExecutor(Executor):
    """Runs each unit at submit time in this process: one worker, easy to debug and profile."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # delivered through the future, like a pool would
            future.set_exception(exc)
        return future


def threads_per_worker(workers: int) -> int:
    """Each worker's share of the cores (at least one)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _init_worker(threads: int, run_pid: int) -> None:
    # Ctrl-C on a terminal reaches the whole process group: the run decides what stops, and a
    # worker interrupted mid-unit would report the interrupt as its video's error.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with(run_pid)
    set_worker_threads(threads)


def _die_with(run_pid: int) -> None:
    """A worker must not outlive its run: killed with it, it would go on writing into OUT
    unlocked, beside the run that resumes there."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != run_pid:  # the run died before this worker got here
        os._exit(1)


def make_executor(workers: int, threads: int | None = None) -> Executor:
    threads = threads or threads_per_worker(workers)
    set_worker_threads(threads)
    if workers <= 1:
        return InlineExecutor()
    # spawn, not fork: FFmpeg, OpenCV and onnxruntime keep thread pools that a forked child
    # inherits half-locked (seen here as a worker hanging in swscale).
    return ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                               initargs=(threads, os.getpid()),
                               mp_context=multiprocessing.get_context("spawn"))


# ---------------------------------------------------------------- the pool, crash-proof


class LocalPool:
    """Work units through a process pool that survives its workers dying.

    A worker killed by the system (out of memory) or by a crash in a library breaks the whole
    pool: every unit in it fails, and nothing can be submitted any more. Then the pool is
    replaced and the units that were in it are run again one at a time, so that the one that
    kills its worker is found: its video fails (`worker_crashed`), the others go on.
    At most two units per worker are in the pool at once; the rest wait here.
    """

    def __init__(self, workers: int, threads: int | None) -> None:
        self.workers, self.threads = workers, threads
        self.executor = make_executor(workers, threads)
        self.ready = Backlog()
        self.suspects = Backlog()  # were in a pool that broke: run alone
        self.running: dict[Future, Unit] = {}

    @property
    def busy(self) -> bool:
        return bool(self.ready or self.suspects or self.running)

    def has(self, job: Job) -> bool:
        return any(u.job is job for u in (*self.ready, *self.suspects, *self.running.values()))

    def add(self, unit: Unit) -> None:
        self.ready.add(unit)

    def dropped(self) -> list[Job]:
        """Jobs whose units were dropped (their video had failed) since the last call."""
        return self.ready.dropped() + self.suspects.dropped()

    def results(self, timeout: float | None = None) -> list[tuple[Unit, Any]]:
        """Submit what may go, wait for at least one unit (at most `timeout` seconds); (unit,
        result or VideoError)."""
        self._pump()
        if not self.running:
            return []
        done, _ = wait(self.running, timeout=timeout, return_when=FIRST_COMPLETED)
        if not done:
            return []
        if any(isinstance(f.exception(), BrokenExecutor) for f in done):
            wait(self.running)  # the rest of the broken pool's units fail at once
            done = set(self.running)
        out, broken = [], []
        for future in done:
            unit = self.running.pop(future)
            exc = future.exception()
            if isinstance(exc, BrokenExecutor):
                broken.append(unit)
            elif exc is not None:  # a bug in a worker: fail this video, not the run
                log.error("%s: unexpected error", unit.job.path, exc_info=exc)
                out.append((unit, internal_error(exc)))
            else:
                out.append((unit, future.result()))
        if broken:
            out += self._recover(broken)
        return out

    def _recover(self, broken: list[Unit]) -> list[tuple[Unit, Any]]:
        self._replace_pool()
        if len(broken) == 1 and broken[0].alone:
            unit = broken[0]
            log.error("%s: a worker died running %s", unit.job.path, unit.what)
            return [(unit, worker_crashed(unit, "run this one alone with --workers 1 to see the "
                                                "error"))]
        log.warning("a worker died; running the %d units it took down one at a time",
                    len(broken))
        for unit in broken:
            self.suspects.add(unit)
        return []

    def _pump(self) -> None:
        self.suspects.prune()
        self.ready.prune()
        if self.suspects:
            if not self.running:
                unit = self.suspects.pop()
                unit.alone = True
                self._submit(unit)
            return
        while self.ready and len(self.running) < 2 * max(1, self.workers):
            self._submit(self.ready.pop())

    def _submit(self, unit: Unit) -> None:
        try:
            future = self.executor.submit(unit.fn, *unit.args)
        except BrokenExecutor:  # a worker died while the pool was idle
            self._replace_pool()
            future = self.executor.submit(unit.fn, *unit.args)
        self.running[future] = unit

    def _replace_pool(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = make_executor(self.workers, self.threads)

    def close(self, kill: bool = False) -> None:
        """Wait for the units in flight, or (`kill`, on an interrupt) kill the workers now:
        what they were doing is redone by the next run."""
        if kill and isinstance(self.executor, ProcessPoolExecutor):
            for process in list(getattr(self.executor, "_processes", {}).values()):
                process.kill()
        self.executor.shutdown(wait=not kill, cancel_futures=True)
