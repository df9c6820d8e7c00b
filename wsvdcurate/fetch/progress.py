"""Progress of a fetch: bars on a terminal (rich, as `run` shows its own), a line every few
seconds in a log.

A fetch of a real list runs for hours; each video's line comes only when it ends. The bars show
the sources done of those known so far (a list adds its videos as it is expanded), how many were
fetched, failed and screened out, and a bar per download with its bytes, rate and ETA, from
yt-dlp's progress hooks.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import click

from .lists import Listed
from .records import SourceRecord
from .sources import Source

log = logging.getLogger("wsvdcurate")
LOG_EVERY_S = 5.0


@dataclass
class _Download:
    name: str
    done: int = 0
    total: int | None = None
    speed: float | None = None
    eta: float | None = None


class FetchProgress:
    """Counts the fetch's sources and downloads; `live`: rich bars, else log lines."""

    def __init__(self, sources: int, live: bool | None = None, log_every_s: float = LOG_EVERY_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.live = sys.stderr.isatty() if live is None else live
        self.total, self.log_every_s, self.clock = sources, log_every_s, clock
        self.counts = {"done": 0, "ok": 0, "failed": 0, "screened out": 0}
        self.downloads: dict[str, _Download] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._bar: Any = None
        self._tasks: dict[str, Any] = {}
        self._handlers: list[logging.Handler] = []

    def __enter__(self) -> FetchProgress:
        if self.live:
            from rich.progress import BarColumn, TextColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(TextColumn("{task.description:>24}"), BarColumn(),
                                     TextColumn("{task.fields[detail]}"), transient=False)
            self._bar.start()
            self._overall = self._bar.add_task("sources", total=self.total, detail="")
            # Log lines go above the bars while they show, as `run`'s do.
            from rich.logging import RichHandler

            self._handlers = log.handlers[:]
            log.handlers[:] = [RichHandler(console=self._bar.console, show_path=False)]
        else:
            threading.Thread(target=self._log_lines, daemon=True, name="fetch-progress").start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._bar is not None:
            self._bar.stop()
            log.handlers[:] = self._handlers

    def echo(self, line: str, err: bool = False) -> None:
        """A source's line, above the bars on a terminal."""
        if self._bar is not None:
            self._bar.console.print(line, markup=False, highlight=False)
        else:
            click.echo(line, err=err)

    def listed(self, source: Source, listed: Listed) -> None:
        with self._lock:
            self.total += len(listed.sources) - 1  # the list was counted as one source
        self._refresh()

    def ended(self, record: SourceRecord, reused: bool) -> None:
        kind = ("ok" if record.status == "ok" else
                "screened out" if record.status in ("not_stereo", "converted") else "failed")
        with self._lock:
            self.counts["done"] += 1
            self.counts[kind] += 1
            self.downloads.pop(record.key, None)
            task = self._tasks.pop(record.key, None)
        if task is not None:
            self._bar.remove_task(task)
        self._refresh()

    def bytes(self, key: str, status: dict[str, Any]) -> None:
        """yt-dlp's progress hook, for the download of source `key`."""
        total = status.get("total_bytes") or status.get("total_bytes_estimate")
        with self._lock:
            download = self.downloads.setdefault(
                key, _Download(str(status.get("filename") or key).rsplit("/", 1)[-1]))
            download.done = int(status.get("downloaded_bytes") or download.done)
            download.total = int(total) if total else download.total
            download.speed, download.eta = status.get("speed"), status.get("eta")
        if self._bar is not None:
            if key not in self._tasks:
                self._tasks[key] = self._bar.add_task(download.name[-24:], total=download.total,
                                                      detail="")
            self._bar.update(self._tasks[key], completed=download.done, total=download.total,
                             detail=_transfer(download.done, download.total, download.speed,
                                              download.eta))

    def line(self) -> str:
        """The state in one line, as the log shows it."""
        with self._lock:
            c, downloads = dict(self.counts), list(self.downloads.values())
        text = (f"fetch: {c['done']} of {self.total} sources done ({c['ok']} ok, {c['failed']} "
                f"failed, {c['screened out']} screened out)")
        if downloads:
            done = sum(d.done for d in downloads)
            total = sum(d.total or 0 for d in downloads)
            speed = sum(d.speed or 0 for d in downloads)
            eta = max((d.eta or 0 for d in downloads), default=0)
            text += f"; {len(downloads)} downloading: {_transfer(done, total, speed, eta)}"
        return text

    def _refresh(self) -> None:
        if self._bar is not None:
            c = self.counts
            self._bar.update(self._overall, completed=c["done"], total=self.total,
                             detail=f"{c['done']}/{self.total}: {c['ok']} ok, {c['failed']} "
                             f"failed, {c['screened out']} screened out")

    def _log_lines(self) -> None:
        while not self._stop.wait(self.log_every_s):
            log.info("%s", self.line())


def _transfer(done: int, total: int | None, speed: float | None, eta: float | None) -> str:
    text = f"{done / 1e6:.1f} of {total / 1e6:.1f} MB" if total else f"{done / 1e6:.1f} MB"
    if speed:
        text += f" at {speed / 1e3:.0f} KB/s"
    if eta:
        text += f", ETA {eta:.0f} s"
    return text
