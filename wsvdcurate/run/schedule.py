"""The run: ingest, then every video's units scheduled through the executor, the cache asked
first, and each video's manifest written once all its shots are in.

A unit is ("video",), ("check", ShotTask) or ("chunk", ChunkTask). Results land in the cache as
they finish, so a killed run loses at most the units in flight, and a rerun with a changed
threshold redoes only the units whose keys changed (`keys.Keys`).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..executors import ExecutorSpec, Unit, open_executor
from ..fold import effective_format, rejects_video, shot_overrides, shot_to_finish
from ..out import OutStore, open_for_run
from ..overrides import read_overrides
from ..recipe import Recipe, RecipeError
from ..stages.rectify import Correction
from ..stages.stereo_format import STEREO_LABELS
from ..tables import compact
from ..units.analysis import video_unit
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
from .jobs import (
    RunSummary,
    VideoJob,
    clip_note,
    describe,
    empty_clip,
    finished_before,
    ingest,
)
from .keys import Keys
from .record import frames_exist, log_format, write_index, write_video
from .watch import PassWatch

log = logging.getLogger("wsvdcurate")
POLL_S = 2.0  # how long the run waits for a result before it looks at progress


class Run:
    def __init__(self, out: OutStore | Path, recipe: Recipe, workers: int | None, force: bool,
                 progress: Any | None = None, threads: int | None = None,
                 chunk_frames: int = CHUNK_FRAMES, executor: ExecutorSpec | None = None) -> None:
        self.store = out if isinstance(out, OutStore) else open_for_run(out)
        self.recipe, self.workers, self.force = recipe, workers, force
        self.threads, self.chunk_frames = threads, chunk_frames
        self.executor = executor or ExecutorSpec()
        self.keys = Keys.of(recipe)
        self.progress = progress
        self.summary = RunSummary()
        self._passes = PassWatch(self.store)  # decode passes in flight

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
            # Killed before this, the tables' parts are read as they are; the next run merges.
            tables = compact(self.store)
            for key, why in tables.skipped:
                log.warning("%s is not a manifest this version reads (%s): left out of "
                            "OUT/tables", key, why)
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
            self._passes.poll()
            for unit, result in batch:
                self._collect(unit, result)
            # Only once the whole batch is in: a result in hand is work not yet counted.
            for job in {id(j): j for j in [u.job for u, _ in batch] + units.dropped()}.values():
                self._finish_if_done(job)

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
        self._units.add(Unit(job, kind, fn, args, what=describe(kind)))

    def _start(self, job: VideoJob) -> None:
        if job.error is None:
            try:
                job.probe = probe(job.path)
            except VideoError as exc:
                job.error = exc
        if job.error is not None:
            self._finish(job)
            return
        assert job.probe is not None and job.keys is not None
        if job.clip is not None and not job.clip:
            job.error = empty_clip(job)
            self._finish(job)
            return
        job.keys = job.keys.of_clip(job.clip)
        self._report("frames_total", len(job.frames))
        cached = Cache(self.store, job.id).analysis(job.keys.analysis)
        if cached is not None:
            job.analysis = cached
            self._start_shots(job)
        else:
            log.info("%s: %d frames %dx%d, analysing (format, shots: one decode pass)%s",
                     job.path, job.probe.frame_count, job.probe.width, job.probe.height,
                     clip_note(job))
            self._submit(job, ("video",), video_unit, job.path, job.probe, self.recipe,
                         self._passes.started(job), job.clip)
        self._finish_if_done(job)

    def _collect(self, unit: Unit, result: Any) -> None:
        job, kind = unit.job, unit.kind
        cache = Cache(self.store, job.id)
        if kind[0] == "video":  # the decode pass is over, whatever came of it
            self._passes.ended(job)
        if isinstance(result, VideoError):
            job.error = job.error or result
        elif kind[0] == "video":
            job.analysis = result
            cache.store_analysis(job.keys.analysis, result)
            log_format(job, self.recipe)
            self._start_shots(job)
        elif kind[0] == "check":
            cache.store_check(job.keys.checks, result)
            self._checked(job, kind[1], result)
        else:
            cache.store_chunk(job.keys.shots, kind[1], result)
            self._chunk_done(job, kind[1], result)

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
        if job.info.source is not None and job.info.source.site_says_converted:
            tasks = [dataclasses.replace(t, site_says_converted=True) for t in tasks]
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
        chunks = frame_chunks(task, result.bars, self.chunk_frames, result.rig,
                              Correction.of(shot.rectification))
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
        rest = len(job.frames) - job.frames_reported if job.probe is not None else 0
        self._report("video_done", 1, frames=max(0, rest))
        if manifest.error is not None:  # shown whatever the log level, but for "error"
            log.warning("%s: failed (%s: %s)", job.path, manifest.error.code,
                        manifest.error.message)
        else:
            log.info("%s: %s", job.path, manifest.status)

    def _report(self, event: str, amount: int, **extra: Any) -> None:
        if self.progress is not None:
            self.progress(event, amount, **extra)

