"""Progress: a live bar on a terminal, plain log lines otherwise."""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

log = logging.getLogger("wsvdcurate")


class Progress:
    """Counts videos, shots and frames from the runner's events; shows frames/s and an ETA."""

    def __init__(self, level: str = "info", live: bool | None = None) -> None:
        self.live = sys.stderr.isatty() if live is None else live
        self.level = level
        self.totals = {"videos": 0, "shots": 0}
        self.done = {"videos": 0, "shots": 0, "frames": 0}
        self.start = time.monotonic()
        self._bar: Any = None

    def __enter__(self) -> Progress:
        handler: logging.Handler
        if self.live:
            from rich.logging import RichHandler
            from rich.progress import BarColumn, TextColumn, TimeRemainingColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/"
                "{task.total}"), TextColumn("{task.fields[detail]}"), TimeRemainingColumn(),
                transient=False,
            )
            self._bar.start()
            self._videos = self._bar.add_task("videos", total=None, detail="")
            self._shots = self._bar.add_task("shots", total=None, detail="")
            handler = RichHandler(console=self._bar.console, show_path=False)
        else:
            handler = logging.StreamHandler(sys.stderr)
            handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        log.handlers[:] = [handler]
        log.setLevel(self.level.upper())
        log.propagate = False
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def update(self, event: str, amount: int, frames: int = 0) -> None:
        kind, _, what = event.partition("_")
        key = "videos" if kind == "videos" or kind == "video" else "shots"
        if what == "total":
            self.totals[key] += amount
        else:
            self.done[key] += amount
            self.done["frames"] += frames
        rate = self.done["frames"] / max(1e-6, time.monotonic() - self.start)
        detail = f"frames {self.done['frames']} ({rate:.1f}/s)"
        if self._bar is not None:
            self._bar.update(self._videos, total=self.totals["videos"],
                             completed=self.done["videos"], detail="")
            self._bar.update(self._shots, total=self.totals["shots"] or None,
                             completed=self.done["shots"], detail=detail)
        elif what == "done" and key == "videos":
            log.info("progress: videos %d/%d, shots %d/%d, %s", self.done["videos"],
                     self.totals["videos"], self.done["shots"], self.totals["shots"], detail)
