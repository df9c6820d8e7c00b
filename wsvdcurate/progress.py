"""Progress: a live bar on a terminal, plain log lines otherwise.

The runner reports events: `videos_total`, `frames_total` (a video's source frames, once it is
probed), `shots_total`, `shot_done` (with the shot's source frames and the frames it kept) and
`video_done` (with its source frames not yet counted). Source frames done over source frames in
all is the run's progress, and what the ETA is computed from.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger("wsvdcurate")


class Progress:
    """Counts videos, shots and frames from the runner's events; shows frames/s and an ETA."""

    def __init__(self, level: str = "info", live: bool | None = None,
                 log_every_s: float = 30.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.live = sys.stderr.isatty() if live is None else live
        self.level = level
        self.log_every_s = log_every_s
        self.totals = {"videos": 0, "shots": 0, "frames": 0}
        self.done = {"videos": 0, "shots": 0, "frames": 0, "kept": 0}
        self.start = clock()
        self._logged = self.start
        self._bar: Any = None

    def __enter__(self) -> Progress:
        handler: logging.Handler
        if self.live:
            from rich.logging import RichHandler
            from rich.progress import BarColumn, TextColumn, TimeRemainingColumn
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(
                TextColumn("{task.description:>6}"), BarColumn(),
                TextColumn("{task.completed}/{task.total}"), TextColumn("{task.fields[detail]}"),
                TimeRemainingColumn(), transient=False,
            )
            self._bar.start()
            self._tasks = {key: self._bar.add_task(key, total=None, detail="")
                           for key in ("videos", "shots", "frames")}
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

    # -- figures
    @property
    def elapsed(self) -> float:
        return max(1e-6, self.clock() - self.start)

    def eta_s(self) -> float | None:
        """Seconds left, from the source frames done so far; None before any are done."""
        done, total = self.done["frames"], self.totals["frames"]
        if not done or not total:
            return None
        return max(0.0, self.elapsed * (total - done) / done)

    def line(self) -> str:
        d, t = self.done, self.totals
        eta = self.eta_s()
        return (f"videos {d['videos']}/{t['videos']}, shots {d['shots']}/{t['shots']}, "
                f"frames {d['frames']}/{t['frames']} ({d['frames'] / self.elapsed:.1f}/s), "
                f"kept {d['kept']}, ETA {_clock(eta) if eta is not None else '?'}")

    # -- events
    def update(self, event: str, amount: int, frames: int = 0, kept: int = 0) -> None:
        kind, _, what = event.partition("_")
        key = {"video": "videos", "shot": "shots"}.get(kind, kind)
        if what == "total":
            self.totals[key] += amount
            return
        self.done[key] += amount
        self.done["frames"] += frames
        self.done["kept"] += kept
        if self._bar is not None:
            self._render()
            return
        now = self.clock()
        if key == "videos" or now - self._logged >= self.log_every_s:
            self._logged = now
            log.info("progress: %s", self.line())

    def _render(self) -> None:
        rate = self.done["frames"] / self.elapsed
        details = {"videos": "", "shots": f"kept frames {self.done['kept']}",
                   "frames": f"{rate:.1f} frames/s"}
        for key, task in self._tasks.items():
            self._bar.update(task, total=self.totals[key] or None, completed=self.done[key],
                             detail=details[key])


def _clock(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"
