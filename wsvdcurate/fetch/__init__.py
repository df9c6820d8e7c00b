"""`wsvdcurate fetch`: the paper's first step, collecting the videos, from the lists that datasets
of this kind are released as (video ids with clip times).

Every source ends with one line in DIR/sources.jsonl (records.py), rewritten as each ends. A
rerun fetches only what is not done: a complete file (its size and sha256 as recorded) is kept,
a permanent failure (a removed video) is not tried again unless asked, a partial download
resumes. Downloads run `jobs` at a time in daemon threads, so Ctrl-C returns at once and leaves
only `.partial/` files, which the rerun completes.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .download import PARTIAL_DIR, FetchCancelled, FetchOptions, fetch_one
from .records import (
    PERMANENT,
    RECORDS_FILE,
    REMOTE_PERMANENT,
    RETRYABLE,
    STATUS_MEANING,
    RecordStore,
    SourceLookup,
    SourceRecord,
    is_complete,
    now_utc,
)
from .sources import Source, SourceError, expand, is_list_file, read_list

__all__ = ["PARTIAL_DIR", "PERMANENT", "RECORDS_FILE", "RETRYABLE", "STATUS_MEANING",
           "FetchOptions", "FetchSummary", "Source", "SourceError", "SourceLookup",
           "SourceRecord", "expand", "fetch", "is_list_file", "read_list"]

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
          on_record: Callable[[SourceRecord, bool], None] | None = None) -> FetchSummary:
    """Fetch every source into `folder`; `on_record(record, reused)` hears of each as it ends."""
    options = options or FetchOptions()
    folder.mkdir(parents=True, exist_ok=True)
    store = RecordStore(folder)
    summary = FetchSummary()
    ended: dict[str, SourceRecord] = {}
    todo: list[tuple[Source, int]] = []

    def end(record: SourceRecord, reused: bool = False) -> None:
        ended[record.key] = record
        if on_record is not None:
            on_record(record, reused)

    for source in sources:
        previous = store.get(source.key)
        if source.problem is not None:
            status, message = source.problem
            record = SourceRecord(source=source.given, where=source.where, url=source.url,
                                  status=status, error=message, start=source.start,
                                  end=source.end, fetched_at=now_utc())
            store.put(record)
            end(record)
        elif previous is not None and _keep(previous, folder, retry_unavailable):
            summary.reused += 1
            end(previous, reused=True)
        else:
            todo.append((source, (previous.attempts + 1) if previous else 1))
    _run_jobs(todo, folder, options, max(1, jobs), store, end)
    summary.records = [ended[s.key] for s in sources if s.key in ended]
    return summary


def _keep(previous: SourceRecord, folder: Path, retry_unavailable: bool) -> bool:
    if previous.status == "ok":
        if is_complete(previous, folder):
            return True
        log.info("%s: %s is missing or changed since it was fetched: fetching it again",
                 previous.source, previous.file)
        return False
    return previous.status in REMOTE_PERMANENT and not retry_unavailable


def _run_jobs(todo: list[tuple[Source, int]], folder: Path, options: FetchOptions, jobs: int,
              store: RecordStore, end: Callable[[SourceRecord], None]) -> None:
    pending: queue.Queue[tuple[Source, int]] = queue.Queue()
    for item in todo:
        pending.put(item)
    stop = threading.Event()

    def worker() -> None:
        while not stop.is_set():
            try:
                source, attempts = pending.get_nowait()
            except queue.Empty:
                return
            try:
                record = fetch_one(source, folder, options, stop, attempts)
            except FetchCancelled:
                return
            store.put(record)
            end(record)

    threads = [threading.Thread(target=worker, daemon=True, name=f"fetch-{i}")
               for i in range(min(jobs, len(todo)))]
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
