"""What every executor shares: the unit it runs, the interface the run holds, the queue of units
waiting to go.

An executor takes units (`add`), hands back their results as they come in (`results`), and on
an interrupt cancels what is in flight (`close(kill=True)`). A unit's result is the unit
function's own return value (a result or a `VideoError`), or a `VideoError` made by the executor
when the unit could not run (`worker_crashed`, `internal_error`). Units of a video that has
failed are dropped before they start.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from ..video import VideoError


class Job(Protocol):
    """What an executor needs of the job a unit belongs to."""

    path: Path
    error: VideoError | None


@dataclass
class Unit:
    job: Job
    kind: tuple  # the caller's key for what this unit is
    fn: Callable[..., Any]
    args: tuple
    what: str = "a unit"  # for people: "the checks of shot 3"
    alone: bool = False  # run alone, after a pool broke with it inside


class ExecutorError(RuntimeError):
    """The executor cannot run this run at all (a node that cannot see the files, no cluster at
    the address, Ray not installed): the message says what is missing, where, and what to do.
    Raised before a unit has written anything, or, for a node that joins mid-run, before any
    of its units has."""


class Executor(Protocol):
    """The run's view of an executor."""

    @property
    def busy(self) -> bool: ...

    def add(self, unit: Unit) -> None: ...

    def has(self, job: Job) -> bool: ...

    def results(self, timeout: float | None = None) -> list[tuple[Unit, Any]]: ...

    def dropped(self) -> list[Job]: ...

    def close(self, kill: bool = False) -> None: ...


def worker_crashed(unit: Unit, advice: str) -> VideoError:
    return VideoError(
        "worker_crashed",
        f"the worker processing this video ({unit.what}) died: killed by the system (out of "
        f"memory?) or a crash in a library. The other videos went on; {advice}",
    )


def internal_error(exc: BaseException) -> VideoError:
    """A bug in a unit: its video fails, not the run."""
    return VideoError("internal_error", f"{type(exc).__name__}: {exc} (please report)")


class Backlog:
    """Units waiting to be submitted, in order; those of a video that has failed are dropped
    (and their jobs reported once, so that the run can finish them)."""

    def __init__(self) -> None:
        self.queue: deque[Unit] = deque()
        self._dropped: list[Job] = []

    def __len__(self) -> int:
        return len(self.queue)

    def __iter__(self) -> Iterator[Unit]:
        return iter(self.queue)

    def add(self, unit: Unit) -> None:
        self.queue.append(unit)

    def prune(self) -> None:
        for unit in [u for u in self.queue if u.job.error is not None]:
            self.queue.remove(unit)  # its video has failed: no need to go on with it
            self._dropped.append(unit.job)

    def pop(self) -> Unit:
        return self.queue.popleft()

    def dropped(self) -> list[Job]:
        """Jobs whose units were dropped since the last call."""
        jobs, self._dropped = self._dropped, []
        return jobs
