"""The fetch of a list of sources into a folder (`fetch`): each source expanded, screened,
downloaded `jobs` at a time in daemon threads and recorded in DIR/sources.jsonl as it ends;
`FetchSummary` counts what became of them, `Pace` spaces the requests to one site."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .download import FetchCancelled, FetchOptions, fetch_one
from .lists import Listed
from .records import (
    REMOTE_PERMANENT,
    RETRYABLE,
    RecordStore,
    SourceRecord,
    is_complete,
    now_utc,
)
from .sources import Source

log = logging.getLogger("wsvdcurate")
CANCEL_WAIT_S = 5.0


@dataclass
class FetchSummary:
    records: list[SourceRecord] = field(default_factory=list)  # this run's sources, in order
    reused: int = 0   # complete files and permanent failures of an earlier fetch, kept

    @property
    def counts(self) -> Counter[str]:
        return Counter(r.status for r in self.records)

    @property
    def retryable(self) -> list[SourceRecord]:
        return [r for r in self.records if r.status in RETRYABLE]

    def files(self, folder: Path) -> list[Path]:
        return [folder / r.file for r in self.records if r.status == "ok" and r.file]


def fetch(sources: list[Source], folder: Path, options: FetchOptions | None = None,
          jobs: int = 1, retry_unavailable: bool = False,
          on_record: Callable[[SourceRecord, bool], None] | None = None,
          on_listed: Callable[[Source, Listed], None] | None = None) -> FetchSummary:
    """Fetch every source into `folder`; `on_record(record, reused)` hears of each video as it
    ends, `on_listed(source, listed)` of each list as it is expanded into its videos."""
    options = options or FetchOptions()
    folder.mkdir(parents=True, exist_ok=True)
    run = _FetchRun(folder, options, retry_unavailable, on_record, on_listed)
    todo = [item for item in (run.admit(source) for source in sources) if item is not None]
    run.work(todo, max(1, jobs))
    run.summary.records = [run.ended[k] for k in run.order() if k in run.ended]
    return run.summary


class _FetchRun:
    """One fetch's state: what ended, the lists' videos in order, the sites that asked for a
    bot check, and the pace of `max_per_hour`."""

    def __init__(self, folder: Path, options: FetchOptions, retry_unavailable: bool,
                 on_record: Callable[[SourceRecord, bool], None] | None,
                 on_listed: Callable[[Source, Listed], None] | None) -> None:
        self.folder, self.options, self.retry_unavailable = folder, options, retry_unavailable
        self.on_record, self.on_listed = on_record, on_listed
        self.store = RecordStore(folder)
        self.summary = FetchSummary()
        self.ended: dict[str, SourceRecord] = {}
        self.given: list[str] = []
        self.videos_of: dict[str, list[str]] = {}  # a list's key -> its videos' keys
        self.seen: set[str] = set()
        self.blocked: dict[str, str] = {}           # site -> the message that blocked it
        self.pace = Pace(options.max_per_hour)
        self._lock = threading.Lock()

    def order(self) -> list[str]:
        def flat(key: str, depth: int = 0) -> list[str]:
            if key in self.videos_of and depth < 3:
                return [k for v in self.videos_of[key] for k in flat(v, depth + 1)]
            return [key]

        return list(dict.fromkeys(k for key in self.given for k in flat(key)))

    def end(self, record: SourceRecord, reused: bool = False) -> None:
        with self._lock:
            self.ended[record.key] = record
            if reused:
                self.summary.reused += 1
        if self.on_record is not None:
            self.on_record(record, reused)

    def admit(self, source: Source, attempts_from: SourceRecord | None = None
              ) -> tuple[Source, int] | None:
        """What to do with a source: end it now (a problem, a record to keep) or fetch it."""
        with self._lock:
            if source.key in self.seen:
                return None
            self.seen.add(source.key)
            if source.from_ is None:
                self.given.append(source.key)
        previous = self.store.get(source.key)
        if source.problem is not None:
            status, message = source.problem
            record = SourceRecord(source=source.given, where=source.where, url=source.url,
                                  status=status, error=message, start=source.start,
                                  end=source.end, fetched_at=now_utc())
            self.store.put(record)
            self.end(record)
            return None
        if previous is not None and _keep(previous, self.folder, self.retry_unavailable):
            self.end(previous, reused=True)
            return None
        return source, (previous.attempts + 1) if previous else 1

    def work(self, todo: list[tuple[Source, int]], jobs: int) -> None:
        pending: queue.Queue[tuple[Source, int]] = queue.Queue()
        for item in todo:
            pending.put(item)
        stop = threading.Event()

        def worker() -> None:
            while not stop.is_set():
                try:
                    item = pending.get(timeout=0.1)
                except queue.Empty:
                    if pending.unfinished_tasks == 0:
                        return  # nothing queued, and no list still being expanded
                    continue
                try:
                    for more in self.one(*item, stop):
                        pending.put(more)
                except FetchCancelled:
                    return
                finally:
                    pending.task_done()

        threads = [threading.Thread(target=worker, daemon=True, name=f"fetch-{i}")
                   for i in range(jobs)]
        for thread in threads:
            thread.start()
        try:
            for thread in threads:
                while thread.is_alive():
                    thread.join(0.2)  # a short join keeps Ctrl-C answered at once
        except KeyboardInterrupt:
            stop.set()  # downloads stop at their next block; their .part files stay for a rerun
            for thread in threads:
                thread.join(CANCEL_WAIT_S / len(threads))
            raise

    def one(self, source: Source, attempts: int, stop: threading.Event
            ) -> list[tuple[Source, int]]:
        """Fetch one source; a list's videos come back to be fetched in turn."""
        site = source.site
        if site in self.blocked:
            record = SourceRecord(
                source=source.given, where=source.where, url=source.url, status="blocked",
                error=f"not asked: {site} asked for a bot check earlier in this run "
                f"({self.blocked[site]})", start=source.start, end=source.end,
                fetched_at=now_utc(), attempts=attempts, from_=source.from_,
                position=source.position)
            self.store.put(record)
            self.end(record)
            return []
        self.pace.wait(stop)
        outcome = fetch_one(source, self.folder, self.options, stop, attempts)
        if isinstance(outcome, Listed):
            with self._lock:
                self.videos_of[source.key] = [s.key for s in outcome.sources]
            if self.on_listed is not None:
                self.on_listed(source, outcome)
            return [item for item in (self.admit(s) for s in outcome.sources)
                    if item is not None]
        if outcome.status == "blocked":
            with self._lock:
                self.blocked.setdefault(site, (outcome.error or "").split(" -- ")[0])
        self.store.put(outcome)
        self.end(outcome)
        return []


class Pace:
    """At most `per_hour` sources started an hour, evenly spaced (3600 / per_hour s apart)."""

    def __init__(self, per_hour: int | None, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.interval = 3600.0 / per_hour if per_hour else 0.0
        self.clock = clock
        self.next_at: float | None = None
        self._lock = threading.Lock()

    def wait(self, stop: threading.Event) -> None:
        if not self.interval:
            return
        with self._lock:
            now = self.clock()
            at = now if self.next_at is None else max(now, self.next_at)
            self.next_at = at + self.interval
        while not stop.is_set() and self.clock() < at:
            stop.wait(min(0.5, at - self.clock()))
        if stop.is_set():
            raise FetchCancelled


def _keep(previous: SourceRecord, folder: Path, retry_unavailable: bool) -> bool:
    if previous.status == "ok":
        if is_complete(previous, folder):
            return True
        log.info("%s: %s is missing or changed since it was fetched: fetching it again",
                 previous.source, previous.file)
        return False
    return previous.status in REMOTE_PERMANENT and not retry_unavailable
