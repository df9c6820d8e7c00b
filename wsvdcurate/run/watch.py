"""The decode passes in flight, watched: a log line now and then for each (a long video's pass
takes minutes, and its shots wait for it), from the frame count its worker reports."""

from __future__ import annotations

import logging
import time

from ..out import OutStore
from ..units.analysis import Progress
from .jobs import VideoJob

log = logging.getLogger("wsvdcurate")
PROGRESS_LOG_S = 30.0  # between two progress lines of one video's decode pass


class PassWatch:
    def __init__(self, store: OutStore) -> None:
        self.store = store
        self._passes: dict[str, tuple[VideoJob, int, float]] = {}  # id: job, frames, logged at

    def started(self, job: VideoJob) -> Progress:
        """Where the job's pass reports how far it is (what an earlier pass left is cleared)."""
        progress = Progress(self.store, job.id)
        progress.clear()
        self._passes[job.id] = (job, 0, time.monotonic())
        return progress

    def ended(self, job: VideoJob) -> None:
        self._passes.pop(job.id, None)
        Progress(self.store, job.id).clear()

    def poll(self) -> None:
        now = time.monotonic()
        for key, (job, logged, since) in list(self._passes.items()):
            if now - since < PROGRESS_LOG_S:
                continue
            frames = Progress(self.store, job.id).read()
            if frames is not None and frames != logged:
                total = len(job.frames) if job.probe else 0
                log.info("%s: decode pass at frame %d of %d", job.path, frames, total)
                self._passes[key] = (job, frames, now)
