"""The run: ingest, then every video's units scheduled through the executor, the cache asked
first, and each video's manifest written once all its shots are in.

A unit is ("video",), ("check", ShotTask) or ("chunk", ChunkTask). Results land in the cache as
they finish, so a killed run loses at most the units in flight, and a rerun with a changed
threshold redoes only the units whose keys changed (`keys.Keys`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..executors import ExecutorSpec, Unit, open_executor
from ..fold import effective_format, rejects_video, shot_overrides, shot_to_finish
from ..overrides import read_overrides
from ..recipe import Recipe, RecipeError
from ..stages.stereo_format import STEREO_LABELS
from ..store import OutStore
from ..units.analysis import Progress, video_unit
from ..units.check import check_unit
from ..units.chunk import chunk_unit, finish_shot
from ..units.tasks import (
    CHUNK_FRAMES,
    CheckResult,
    ChunkResult,
    ChunkTask,
    ShotResult,
    ShotTask,
    frame_chunks,
    shot_tasks,
)
from ..units.worker import check_flow, flow_uses_gpu
from ..video import VideoError, probe
from .cache import Cache
from .jobs import RunSummary, VideoJob, finished_before, ingest
from .keys import Keys
from .record import frames_exist, write_index, write_video

log = logging.getLogger("wsvdcurate")
POLL_S = 2.0  # how long the run waits for a result before it looks at progress
PROGRESS_LOG_S = 30.0  # between two progress lines of one video's decode pass


class Run:
    def __init__(self, out: OutStore | Path, recipe: Recipe, workers: int | None, force: bool,
                 progress: Any | None = None, threads: int | None = None,
                 chunk_frames: int = CHUNK_FRAMES, executor: ExecutorSpec | None = None) -> None:
        self.store = out if isinstance(out, OutStore) else OutStore.for_run(out)
        self.recipe, self.workers, self.force = recipe, workers, force
        self.threads, self.chunk_frames = threads, chunk_frames
        self.executor = executor or ExecutorSpec()
        self.keys = Keys.of(recipe)
        self.progress = progress
        self.summary = RunSummary()
        self._analysing: dict[str, tuple[VideoJob, int, float]] = {}  # decode passes in flight

    def execute(self, inputs: list[Path]) -> RunSummary:
        for name, cfg in (("flow", self.recipe.flow),
                          ("frames.temporal_flow", self.recipe.frames.temporal_flow)):
            try:
                check_flow(cfg, temporal=name != "flow")
            except ValueError as exc:
                raise RecipeError(f"[{name}] cannot be used: {exc}") from exc
        with self.store.run_lock():
            self.store.sweep_temporaries()
            jobs = ingest(inputs, self.store, self.keys, read_overrides(self.store), self.force,
                          self.summary)
            self._report("videos_total", len(jobs))
            self._units = open_executor(self.executor, self.workers, self.threads, self.store,
                                        gpu=flow_uses_gpu(self.recipe))
            interrupted = True
            try:
                self._schedule(jobs)
                interrupted = False
            finally:  # on an interrupt, units in flight are dropped (they are redone on rerun)
                self._units.close(kill=interrupted)
                write_index(self.store, self.summary)
        return self.summary

    def _schedule(self, jobs: list[VideoJob]) -> None:
        for job in jobs:
            done = None if self.force or job.error else finished_before(self.store, job,
                                                                        self.keys)
            if done is not None:
                log.info("%s: done before with this recipe, skipped (--force redoes it)", job.path)
                self.summary.manifests[job.id] = done
                self._report("video_done", 1)
                continue
            self._start(job)
        units = self._units
        while units.busy:
            batch = units.results(timeout=POLL_S)
            self._poll_analyses()
            for unit, result in batch:
                self._collect(unit, result)
            # Only once the whole batch is in: a result in hand is work not yet counted.
            for job in {id(j): j for j in [u.job for u, _ in batch] + units.dropped()}.values():
                self._finish_if_done(job)

    def _poll_analyses(self) -> None:
        """A log line now and then for each decode pass in flight (a long video's takes
        minutes, and its shots wait for it)."""
        now = time.monotonic()
        for key, (job, logged, since) in list(self._analysing.items()):
            if now - since < PROGRESS_LOG_S:
                continue
            frames = Progress(self.store, job.id).read()
            if frames is not None and frames != logged:
                total = job.probe.frame_count if job.probe else 0
                log.info("%s: decode pass at frame %d of %d", job.path, frames, total)
                self._analysing[key] = (job, frames, now)

    def _reuse_or_submit(self, job: VideoJob, kind: tuple, cached: Any,
                         fn: Callable[..., Any], go_on: Callable[[VideoJob, Any, Any], None]
                         ) -> None:
        """Go on from a unit's cached result as from a fresh one; without one, run the unit
        (on kind's target) and go on when its result comes in (`_collect`)."""
        if cached is not None:
            go_on(job, kind[1], cached)
        else:
            self._submit(job, kind, fn, kind[1], self.recipe)

    def _submit(self, job: VideoJob, kind: tuple, fn: Callable[..., Any], *args: Any) -> None:
        self._units.add(Unit(job, kind, fn, args, what=_describe(kind)))

    def _start(self, job: VideoJob) -> None:
        if job.error is None:
            try:
                job.probe = probe(job.path)
            except VideoError as exc:
                job.error = exc
        if job.error is not None:
            self._finish(job)
            return
        assert job.probe is not None
        self._report("frames_total", job.probe.frame_count)
        cached = Cache(self.store, job.id).analysis(self.keys.analysis)
        if cached is not None:
            job.analysis = cached
            self._start_shots(job)
        else:
            log.info("%s: %d frames %dx%d, analysing (format, shots: one decode pass)", job.path,
                     job.probe.frame_count, job.probe.width, job.probe.height)
            progress = Progress(self.store, job.id)
            progress.clear()
            self._analysing[job.id] = (job, 0, time.monotonic())
            self._submit(job, ("video",), video_unit, job.path, job.probe, self.recipe,
                         progress)
        self._finish_if_done(job)

    def _collect(self, unit: Unit, result: Any) -> None:
        job, kind = unit.job, unit.kind
        cache = Cache(self.store, job.id)
        if kind[0] == "video":  # the decode pass is over, whatever came of it
            self._analysing.pop(job.id, None)
            Progress(self.store, job.id).clear()
        if isinstance(result, VideoError):
            job.error = job.error or result
        elif kind[0] == "video":
            job.analysis = result
            cache.store_analysis(self.keys.analysis, result)
            self._log_format(job)
            self._start_shots(job)
        elif kind[0] == "check":
            cache.store_check(job.keys.checks, result)
            self._checked(job, kind[1], result)
        else:
            cache.store_chunk(job.keys.shots, kind[1], result)
            self._chunk_done(job, kind[1], result)

    def _log_format(self, job: VideoJob) -> None:
        fmt = job.analysis.format
        log.info("%s: %s (%s), %d shots", job.path, fmt.label, fmt.source,
                 len(job.analysis.shots))
        threshold = self.recipe.stereo_format.min_stereo_score
        if fmt.source == "container" and fmt.scores.get(fmt.label, 0.0) < threshold:
            log.warning("%s declares %s, but its halves do not match as views would "
                        "(score %.3f < %g): mis-tagged? [stereo_format] use_container = "
                        "false lets the frames decide", job.path, fmt.label,
                        fmt.scores.get(fmt.label, 0.0), threshold)

    def _finish_if_done(self, job: VideoJob) -> None:
        if not job.finished and not self._units.has(job):
            self._finish(job)

    def _start_shots(self, job: VideoJob) -> None:
        analysis, cache, keys = job.analysis, Cache(self.store, job.id), job.keys
        assert analysis is not None and job.probe is not None and keys is not None
        fmt = effective_format(analysis.format, job.overrides)
        if fmt.label not in STEREO_LABELS or rejects_video(job.overrides):
            return
        tasks = shot_tasks(job.path, job.id, self.store, job.probe, analysis, self.recipe, fmt)
        self._report("shots_total", len(tasks))
        for task in tasks:
            finished = cache.shot(task.index, keys.shot(job.overrides, task.index))
            if finished is not None and frames_exist(self.store, finished.shot):
                self._shot_done(job, finished, frames=task.end_frame - task.start_frame)
                continue
            self._reuse_or_submit(job, ("check", task), cache.check(task.index, keys.checks),
                                  check_unit, self._checked)

    def _checked(self, job: VideoJob, task: ShotTask, result: CheckResult) -> None:
        """A rejected shot is done; an accepted one goes on in chunks of frames (a verdict
        given by hand may decide otherwise: `fold.shot_to_finish`)."""
        entry = shot_overrides(job.overrides).get(task.index)
        shot, needs_frames = shot_to_finish(result.shot, entry.verdict if entry else None)
        if not needs_frames:
            self._fold(job, ShotResult(shot, result.flow),
                       frames=task.end_frame - task.start_frame)
            return
        result = CheckResult(shot, result.bars, result.flow, result.rig)
        job.checks[task.index] = result
        chunks = frame_chunks(task, result.bars, self.chunk_frames, result.rig)
        job.chunks[task.index], job.chunks_expected[task.index] = {}, len(chunks)
        cache = Cache(self.store, job.id)
        for chunk in chunks:
            self._reuse_or_submit(job, ("chunk", chunk), cache.chunk(chunk, job.keys.shots),
                                  chunk_unit, self._chunk_done)

    def _chunk_done(self, job: VideoJob, chunk: ChunkTask, result: ChunkResult) -> None:
        index = chunk.shot.index
        job.chunks[index][chunk.start] = result
        span = chunk.stop - chunk.start
        job.frames_reported += span
        self._report("frames_done", 0, frames=span, kept=len(result.frames))
        if len(job.chunks[index]) == job.chunks_expected[index]:
            check = job.checks.pop(index)
            shot = finish_shot(check.shot, list(job.chunks.pop(index).values()), self.recipe)
            self._fold(job, ShotResult(shot, check.flow), frames=0)

    def _fold(self, job: VideoJob, result: ShotResult, frames: int) -> None:
        """A shot is finished: cache it (its check and chunks fold into it) and count it."""
        assert job.keys is not None
        Cache(self.store, job.id).store_shot(job.keys.shot(job.overrides, result.shot.index),
                                             result)
        self._shot_done(job, result, frames)

    def _shot_done(self, job: VideoJob, result: ShotResult, frames: int) -> None:
        job.shots[result.shot.index] = result.shot
        job.flow = job.flow or result.flow
        job.frames_reported += frames
        kept = len(result.shot.frames) if frames else 0  # else counted chunk by chunk
        self._report("shot_done", 1, kept=kept, frames=frames)

    def _finish(self, job: VideoJob) -> None:
        job.finished = True
        manifest = write_video(self.store, job, self.recipe, self.keys.video)
        self.summary.manifests[job.id] = manifest
        rest = job.probe.frame_count - job.frames_reported if job.probe is not None else 0
        self._report("video_done", 1, frames=max(0, rest))
        if manifest.error is not None:  # shown whatever the log level, but for "error"
            log.warning("%s: failed (%s: %s)", job.path, manifest.error.code,
                        manifest.error.message)
        else:
            log.info("%s: %s", job.path, manifest.status)

    def _report(self, event: str, amount: int, **extra: Any) -> None:
        if self.progress is not None:
            self.progress(event, amount, **extra)


def _describe(kind: tuple) -> str:
    what = kind[0]
    if what == "video":
        return "the whole-video pass"
    target = kind[1]
    if what == "check":
        return f"the checks of shot {target.index}"
    return f"frames {target.start}-{target.stop - 1} of shot {target.shot.index}"
