"""Work units, the cache, and the run that schedules them (through an executor: `executors`).

A video is one unit (probe, format, shots: one decode pass), then each of its shots is one, then
each chunk of an accepted shot's frames.
Results land in OUT/cache/<id>/ as they finish (atomically, keyed by the settings that produced
them); a video's manifest is written last, from the cache, once all its shots are in. A killed run
therefore loses at most the shots in flight, and a rerun with a changed threshold redoes only the
units whose settings changed.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import astuple, dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from . import __version__
from .executors import ExecutorSpec, Unit, open_executor
from .fetch.records import SourceLookup
from .flow.onnx import FlowModelError
from .fold import (
    effective_format,
    fold_overrides,
    rejects_video,
    shot_overrides,
    shot_to_finish,
    video_override,
)
from .ingest import Digest, content_digests
from .manifest import (
    ErrorInfo,
    Format,
    Frame,
    Manifest,
    Override,
    Reason,
    Shot,
    VideoInfo,
    atomic_write_text,
    read_manifest,
    write_manifest,
)
from .overrides import overrides_of, read_overrides
from .pipeline import (
    CHUNK_FRAMES,
    ChunkResult,
    ChunkTask,
    Rig,
    ShotTask,
    VideoAnalysis,
    analyse_video,
    check_flow,
    crop_of,
    disparity_scale,
    finish_shot,
    flow_provenance,
    flow_uses_gpu,
    frame_chunks,
    preload_text_detector,
    process_chunk,
    shot_tasks,
    start_shot,
)
from .recipe import Recipe, RecipeError
from .stages.letterbox import Bars
from .stages.stereo_format import STEREO_LABELS
from .video import Probe, VideoError, probe, sha256_file

log = logging.getLogger("wsvdcurate")
T = TypeVar("T")
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


ANALYSIS_POLL_S = 2.0  # how long the run waits for a result before it looks at progress
ANALYSIS_LOG_S = 30.0  # between two progress lines of one video's decode pass
PROGRESS_FILE = "analysis.progress"  # in OUT/cache/<id>/, written by the decode pass
UNREADABLE_PREFIX = "unreadable-"  # the id of a file that could not be read, from its path


class RunLockedError(RuntimeError):
    pass


# ---------------------------------------------------------------- keys and cache


def _digest(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def flow_identity(recipe: Recipe) -> dict[str, Any]:
    """The flow settings and, for a model file, its content hash: a changed model redoes shots."""
    return {"spec": recipe.flow.backend, **_model_hash(recipe.flow.backend, "model_sha256")}


def _model_hash(spec: str, key: str) -> dict[str, str]:
    name, _, model = spec.partition(":")
    if name == "onnx" and Path(model).is_file():
        return {key: sha256_file(Path(model))}
    return {}


@dataclass(frozen=True)
class Keys:
    """What each cached result depends on. The decode pass: format (with the eye order, voted on
    with the disparity flow), shots, letterbox. A shot's
    checks: those and the shot filters, stereo checks and flow (so a recipe that changes only
    how frames are kept, such as preview.toml's stride, reuses them). Frames and whole shots:
    all of the recipe, and the content of each model file it names."""

    analysis: str
    checks: str
    shots: str
    video: str

    @classmethod
    def of(cls, recipe: Recipe) -> Keys:
        data = recipe.model_dump(mode="json")
        flow = flow_identity(recipe)
        # The eye order is voted on with the disparity backend, so the decode pass depends on it.
        analysis = _digest([__version__, data["stereo_format"], data["shots"], data["letterbox"],
                            data["flow"], flow])
        checks = _digest([analysis, data["brightness"], data["text"], data["stereo_checks"],
                          data["flow"], flow])
        # The static check's flow, where it is a model file: its hash too (a recipe without
        # one keeps the key it had before it counted).
        temporal = _model_hash(recipe.frames.temporal_flow.backend, "temporal_model_sha256")
        shots = _digest([analysis, data, flow, *([temporal] if temporal else [])])
        return cls(analysis=analysis, checks=checks, shots=shots, video=shots)

    def of_video(self, overrides: list[Override]) -> Keys:
        """The keys of one video's units: the eye order it is worked with (a manual swap_eyes
        redoes its shots) is part of what its checks and frames depend on."""
        entry = video_override(overrides)
        if entry is None or entry.verdict != "swap_eyes":
            return self
        return Keys(analysis=self.analysis, checks=_digest([self.checks, "swap_eyes"]),
                    shots=_digest([self.shots, "swap_eyes"]), video=self.video)

    def shot(self, overrides: list[Override], index: int) -> str:
        """A finished shot's key: a manual verdict decides whether its frames exist."""
        entry = shot_overrides(overrides).get(index)
        return self.shots if entry is None else _digest([self.shots, entry.verdict])


class Cache:
    """OUT/cache/<id>/, each result tagged with its key: analysis.json (the decode pass),
    shot_NNNN.check.json (a shot's checks), shot_NNNN.frames_SSSSSSS_EEEEEEE.json (a chunk of an
    accepted shot's frames, until the shot is done) and shot_NNNN.json (the finished shot)."""

    def __init__(self, out: Path, video_id: str) -> None:
        self.root = out / "cache" / video_id

    @property
    def progress_file(self) -> Path:
        """How far the decode pass in flight is (frames), written by its worker."""
        return self.root / PROGRESS_FILE

    def _read(self, name: str, key: str, parse: Callable[[dict[str, Any]], T]) -> T | None:
        """The value stored under key, parsed; None if absent, stale, or in another format
        (written by another version: the unit is redone)."""
        try:
            data = json.loads((self.root / name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if data.get("key") != key:
            return None
        try:
            return parse(data["value"])
        except (KeyError, TypeError, ValueError):
            return None

    def _write(self, name: str, key: str, value: Any) -> None:
        atomic_write_text(self.root / name, json.dumps({"key": key, "value": value}) + "\n")

    def analysis(self, key: str) -> VideoAnalysis | None:
        return self._read("analysis.json", key, lambda data: VideoAnalysis(
            format=Format.model_validate(data["format"]),
            shots=[tuple(s) for s in data["shots"]], shot_scores=data["shot_scores"],
            bars=Bars(*data["bars"]), frames_decoded=data["frames_decoded"],
        ))

    def store_analysis(self, key: str, a: VideoAnalysis) -> None:
        self._write("analysis.json", key, {
            "format": a.format.model_dump(mode="json"), "shots": a.shots,
            "shot_scores": a.shot_scores, "bars": astuple(a.bars),
            "frames_decoded": a.frames_decoded,
        })

    def shot(self, index: int, key: str) -> ShotResult | None:
        """A finished shot."""
        return self._read(f"shot_{index:04d}.json", key, lambda data: ShotResult(
            Shot.model_validate(data["shot"]), data["flow"]))

    def store_shot(self, key: str, result: ShotResult) -> None:
        self._write(f"shot_{result.shot.index:04d}.json", key,
                    {"shot": result.shot.model_dump(mode="json"), "flow": result.flow})
        for part in self.root.glob(f"shot_{result.shot.index:04d}.frames_*.json"):
            part.unlink(missing_ok=True)  # its chunks: folded into the shot
        # Its check stays: a recipe that changes only how frames are kept reuses it.

    def check(self, index: int, key: str) -> CheckResult | None:
        """A shot's checks, done; its frames not yet (all) written."""
        return self._read(f"shot_{index:04d}.check.json", key, lambda data: CheckResult(
            Shot.model_validate(data["shot"]), Bars(*data["bars"]), data["flow"],
            None if data["rig"] is None else tuple(data["rig"])))

    def store_check(self, key: str, result: CheckResult) -> None:
        self._write(f"shot_{result.shot.index:04d}.check.json", key, {
            "shot": result.shot.model_dump(mode="json"), "flow": result.flow,
            "bars": astuple(result.bars), "rig": result.rig,
        })

    def chunk(self, chunk: ChunkTask, key: str) -> ChunkResult | None:
        return self._read(_chunk_name(chunk), key, lambda data: ChunkResult(
            data["start"], [Frame.model_validate(f) for f in data["frames"]],
            data["checked"], data["best_max_flow"], data.get("error"),
        ))

    def store_chunk(self, key: str, chunk: ChunkTask, result: ChunkResult) -> None:
        self._write(_chunk_name(chunk), key, {
            "start": result.start, "frames": [f.model_dump(mode="json") for f in result.frames],
            "checked": result.checked, "best_max_flow": result.best_max_flow,
            "error": result.error,
        })


def _chunk_name(chunk: ChunkTask) -> str:
    return f"shot_{chunk.shot.index:04d}.frames_{chunk.start:07d}_{chunk.stop:07d}.json"


# ---------------------------------------------------------------- units (run in workers)


def video_unit(path: Path, info: Probe, recipe: Recipe, progress_file: Path | None = None
               ) -> VideoAnalysis | VideoError:
    """The decode pass; how far it is goes to progress_file, for the run to read."""
    def report(frames: int) -> None:
        if progress_file is None:
            return
        try:
            tmp = progress_file.with_name(f".{progress_file.name}.tmp{os.getpid()}")
            tmp.write_text(str(frames))
            os.replace(tmp, progress_file)
        except OSError:
            pass  # only a progress report

    preload_text_detector(recipe)  # the shots' checks need it next
    try:
        return analyse_video(path, info, recipe, report)
    except VideoError as exc:
        return exc
    except FlowModelError as exc:  # in the eye-order vote, which matches sampled frames
        return VideoError("flow_error", f"the flow model failed on {path.name}'s sampled "
                          f"frames: {exc}")
    except OSError as exc:  # the file went away or became unreadable mid-run
        return VideoError("unreadable", f"cannot read {path} any more: {exc}; check it and rerun")


@dataclass(frozen=True)
class ShotResult:
    """A finished shot's manifest entry, and the provenance of the flow backend if the worker
    that checked it had run it (None when not: every shot it saw was rejected before the
    stereo checks)."""

    shot: Shot
    flow: dict[str, Any] | None


@dataclass(frozen=True)
class CheckResult:
    """A shot after its checks: rejected (final), or accepted with its frames still to write."""

    shot: Shot
    bars: Bars
    flow: dict[str, Any] | None
    rig: Rig | None = None  # the rig's misalignment measured by the checks, for its frames


def check_unit(task: ShotTask, recipe: Recipe) -> CheckResult | VideoError:
    try:
        shot, bars, rig = start_shot(task, recipe)
    except VideoError as exc:
        return exc
    except OSError as exc:
        return _write_error(task, exc)
    return CheckResult(shot, bars, flow_provenance(recipe.flow), rig)


def chunk_unit(chunk: ChunkTask, recipe: Recipe) -> ChunkResult | VideoError:
    try:
        return process_chunk(chunk, recipe)
    except VideoError as exc:
        return exc
    except OSError as exc:
        return _write_error(chunk.shot, exc)


def _write_error(task: ShotTask, exc: OSError) -> VideoError:
    """Decoding errors are VideoErrors already: an OSError here is the output side."""
    where = exc.filename or task.out_root
    return VideoError(
        "write_error",
        f"cannot write {where}: {exc.strerror or exc}; free space or fix the output folder, "
        "then rerun (failed videos are retried)",
    )


# ---------------------------------------------------------------- the run


@dataclass
class VideoJob:
    info: VideoInfo
    path: Path
    overrides: list[Override] = field(default_factory=list)  # given by hand, this video's
    keys: Keys | None = None  # the run's, for this video's eye order
    probe: Probe | None = None
    analysis: VideoAnalysis | None = None
    shots: dict[int, Shot] = field(default_factory=dict)
    checks: dict[int, CheckResult] = field(default_factory=dict)  # accepted, frames pending
    chunks: dict[int, dict[int, ChunkResult]] = field(default_factory=dict)
    chunks_expected: dict[int, int] = field(default_factory=dict)
    flow: dict[str, Any] | None = None  # provenance, as reported by a worker that ran the flow
    frames_reported: int = 0  # source frames counted as done in the progress
    error: VideoError | None = None
    finished: bool = False
    started: float = field(default_factory=time.monotonic)

    @property
    def id(self) -> str:
        return self.info.id


@dataclass
class RunSummary:
    manifests: dict[str, Manifest] = field(default_factory=dict)
    index: list[dict[str, str]] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        failed = any(m.status == "failed" for m in self.manifests.values())
        return EXIT_FAILED if failed else EXIT_OK


@contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Refuse a second run on the same output folder while the first is alive."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / ".wsvdcurate.lock"
    with open(path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise RunLockedError(
                f"{out} is in use by another wsvdcurate run ({holder}); wait for it to finish "
                "or pass a different --out"
            ) from exc
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}")
        handle.flush()
        yield


def _remove_temporaries(out: Path) -> None:
    """Temporary files a killed run left behind (finished files are never temporary)."""
    for tmp in out.rglob(".*.tmp*"):
        tmp.unlink(missing_ok=True)


class Run:
    def __init__(self, out: Path, recipe: Recipe, workers: int | None, force: bool,
                 progress: Any | None = None, threads: int | None = None,
                 chunk_frames: int = CHUNK_FRAMES, executor: ExecutorSpec | None = None) -> None:
        self.out, self.recipe, self.workers, self.force = out, recipe, workers, force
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
        with run_lock(self.out):
            _remove_temporaries(self.out)
            self.overrides = read_overrides(self.out)
            jobs = self._ingest(inputs)
            self._report("videos_total", len(jobs))
            self._units = open_executor(self.executor, self.workers, self.threads, self.out,
                                        gpu=flow_uses_gpu(self.recipe))
            interrupted = True
            try:
                self._schedule(jobs)
                interrupted = False
            finally:  # on an interrupt, units in flight are dropped (they are redone on rerun)
                self._units.close(kill=interrupted)
                self._write_index()
        return self.summary

    # -- ingest: content ids, duplicates, what is already done
    def _ingest(self, inputs: list[Path]) -> list[VideoJob]:
        by_sha: dict[str, VideoJob] = {}
        jobs: list[VideoJob] = []
        digests = content_digests(inputs, self.out, reuse=not self.force)
        sources = SourceLookup()  # a fetched video's line of the sources.jsonl beside it
        for path in inputs:
            job = self._new_job(path, digests[path])
            if job.error is None:
                job.info.source = sources.of(path, job.info.sha256)
            first = by_sha.get(job.info.sha256)
            if first is not None and job.error is None:
                first.info.duplicates.append(str(path))
                self.summary.index.append({"path": str(path), "id": first.id,
                                           "duplicate_of": str(first.path)})
                log.info("%s has the same content as %s: processed once", path, first.path)
                continue
            by_sha[job.info.sha256] = job
            job.overrides = overrides_of(self.overrides, job.id)
            job.keys = self.keys.of_video(job.overrides)
            self.summary.index.append({"path": str(path), "id": job.id})
            jobs.append(job)
        return jobs

    def _new_job(self, path: Path, digest: Digest | OSError) -> VideoJob:
        if isinstance(digest, OSError):
            exc = digest
            sha = hashlib.sha256(str(path.resolve()).encode()).hexdigest()
            info = VideoInfo(path=str(path), id=UNREADABLE_PREFIX + sha[:16], sha256="",
                             size_bytes=0)
            if isinstance(exc, PermissionError):
                message = (f"cannot read {path}: permission denied; make it readable by this "
                           "user (e.g. chmod a+r) or leave it out")
            else:
                message = f"cannot read {path}: {exc.strerror or exc}; check that it exists"
            return VideoJob(info, path, error=VideoError("unreadable", message))
        info = VideoInfo(path=str(path), id=digest.sha256[:16], sha256=digest.sha256,
                         size_bytes=digest.size)
        return VideoJob(info, path)

    def _manifest_path(self, video_id: str) -> Path:
        return self.out / "manifests" / f"{video_id}.json"

    def _is_done(self, job: VideoJob) -> bool:
        path = self._manifest_path(job.id)
        if self.force or not path.is_file():
            return False
        try:
            old = read_manifest(path)
        except ValueError:
            return False
        # A failed video is tried again: the cause (space, permissions, a crash) may be gone.
        return (old.status != "failed" and old.recipe_hash == self.keys.video
                and old.video.duplicates == job.info.duplicates
                and old.overrides == job.overrides)

    # -- scheduling: a unit is ("video",), ("check", ShotTask) or ("chunk", ChunkTask)
    def _schedule(self, jobs: list[VideoJob]) -> None:
        for job in jobs:
            if job.error is None and self._is_done(job):
                log.info("%s: done before with this recipe, skipped (--force redoes it)", job.path)
                self.summary.manifests[job.id] = read_manifest(self._manifest_path(job.id))
                self._report("video_done", 1)
                continue
            self._start(job)
        units = self._units
        while units.busy:
            batch = units.results(timeout=ANALYSIS_POLL_S)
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
            if now - since < ANALYSIS_LOG_S:
                continue
            try:
                frames = int(Cache(self.out, job.id).progress_file.read_text())
            except (OSError, ValueError):
                continue
            if frames != logged:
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
        cached = Cache(self.out, job.id).analysis(self.keys.analysis)
        if cached is not None:
            job.analysis = cached
            self._start_shots(job)
        else:
            log.info("%s: %d frames %dx%d, analysing (format, shots: one decode pass)", job.path,
                     job.probe.frame_count, job.probe.width, job.probe.height)
            progress_file = Cache(self.out, job.id).progress_file
            progress_file.parent.mkdir(parents=True, exist_ok=True)
            progress_file.unlink(missing_ok=True)
            self._analysing[job.id] = (job, 0, time.monotonic())
            self._submit(job, ("video",), video_unit, job.path, job.probe, self.recipe,
                         progress_file)
        self._finish_if_done(job)

    def _collect(self, unit: Unit, result: Any) -> None:
        job, kind = unit.job, unit.kind
        cache = Cache(self.out, job.id)
        if kind[0] == "video":  # the decode pass is over, whatever came of it
            self._analysing.pop(job.id, None)
            cache.progress_file.unlink(missing_ok=True)
        if isinstance(result, VideoError):
            job.error = job.error or result
        elif kind[0] == "video":
            job.analysis = result
            cache.store_analysis(self.keys.analysis, result)
            fmt = result.format
            log.info("%s: %s (%s), %d shots", job.path, fmt.label, fmt.source,
                     len(result.shots))
            threshold = self.recipe.stereo_format.min_stereo_score
            if fmt.source == "container" and fmt.scores.get(fmt.label, 0.0) < threshold:
                log.warning("%s declares %s, but its halves do not match as views would "
                            "(score %.3f < %g): mis-tagged? [stereo_format] use_container = "
                            "false lets the frames decide", job.path, fmt.label,
                            fmt.scores.get(fmt.label, 0.0), threshold)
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
        analysis, cache, keys = job.analysis, Cache(self.out, job.id), job.keys
        assert analysis is not None and job.probe is not None and keys is not None
        fmt = effective_format(analysis.format, job.overrides)
        if fmt.label not in STEREO_LABELS or rejects_video(job.overrides):
            return
        tasks = shot_tasks(job.path, job.id, self.out, job.probe, analysis, self.recipe, fmt)
        self._report("shots_total", len(tasks))
        for task in tasks:
            finished = cache.shot(task.index, keys.shot(job.overrides, task.index))
            if finished is not None and _frames_exist(self.out, finished.shot):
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
        cache = Cache(self.out, job.id)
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
        Cache(self.out, job.id).store_shot(job.keys.shot(job.overrides, result.shot.index), result)
        self._shot_done(job, result, frames)

    def _shot_done(self, job: VideoJob, result: ShotResult, frames: int) -> None:
        job.shots[result.shot.index] = result.shot
        job.flow = job.flow or result.flow
        job.frames_reported += frames
        kept = len(result.shot.frames) if frames else 0  # else counted chunk by chunk
        self._report("shot_done", 1, kept=kept, frames=frames)

    # -- manifests
    def _finish(self, job: VideoJob) -> None:
        job.finished = True
        manifest = fold_overrides(self._manifest(job), job.overrides)
        write_manifest(manifest, self._manifest_path(job.id))
        # A failed video keeps the frames of its finished shots, for its retry.
        self._prune_frames(job.id, list(job.shots.values()) if manifest.error else manifest.shots)
        self.summary.manifests[job.id] = manifest
        rest = job.probe.frame_count - job.frames_reported if job.probe is not None else 0
        self._report("video_done", 1, frames=max(0, rest))
        if manifest.error is not None:  # shown whatever the log level, but for "error"
            log.warning("%s: failed (%s: %s)", job.path, manifest.error.code,
                        manifest.error.message)
        else:
            log.info("%s: %s", job.path, manifest.status)

    def _manifest(self, job: VideoJob) -> Manifest:
        info = job.info
        if job.probe is not None:
            p = job.probe
            info = info.model_copy(update={
                "width": p.width, "height": p.height, "fps": p.fps, "frame_count": p.frame_count,
                "duration": p.duration, "codec": p.codec, "warnings": list(p.warnings),
            })
        manifest = Manifest(
            tool_version=__version__, video=info, status="ok",
            recipe=self.recipe.model_dump(mode="json"), recipe_hash=self.keys.video,
            timing={"wall": round(time.monotonic() - job.started, 3)},
        )
        if job.error is not None:
            manifest.status = "failed"
            manifest.error = ErrorInfo(code=job.error.code, message=job.error.message)
            manifest.stages_run = ["ingest"]
            return manifest
        return self._fill(manifest, job)

    def _fill(self, manifest: Manifest, job: VideoJob) -> Manifest:
        analysis = job.analysis
        assert analysis is not None
        fmt = analysis.format
        manifest.format = fmt
        manifest.stages_run = ["ingest", "stereo_format"]
        if fmt.label == "mono":
            manifest.status = "rejected"
            code = "unsupported_format" if unsupported_packing(fmt) else "not_stereo"
            manifest.reasons = [_format_reason(code, fmt, self.recipe)]
            return manifest
        if fmt.label == "anaglyph":
            manifest.status = "rejected"
            manifest.reasons = [_format_reason("unsupported_format", fmt, self.recipe)]
            return manifest
        manifest.stages_run += ["shots", "letterbox", "brightness", "text", "stereo_checks",
                                "frames"]
        manifest.shot_scores = analysis.shot_scores
        manifest.crop = crop_of(analysis.bars, fmt)
        if job.probe is not None and fmt.projection == "perspective":  # views: each has focal_px
            manifest.disparity_scale = disparity_scale(job.probe, fmt,
                                                       self.recipe.stereo_checks.working_width)
        manifest.shots = [job.shots[i] for i in sorted(job.shots)]
        # From the workers: the parent never loads a model just to describe it.
        ran = job.flow or {"backend": self.recipe.flow.backend.partition(":")[0]}
        manifest.flow = {**ran, **flow_identity(self.recipe)}
        return manifest

    def _prune_frames(self, video_id: str, shots: list[Shot]) -> None:
        """Files under frames/<id>/ that the manifest does not name: folders of shots that no
        longer exist (the shot split changed), frames an earlier recipe kept (another stride),
        shots rejected by hand."""
        root = self.out / "frames" / video_id
        if not root.is_dir():
            return
        named = {self.out / path for s in shots for f in s.frames
                 for path in (f.image, f.disparity, f.flow) if path}
        folders = {path.parent for path in named}
        for child in root.iterdir():
            if child not in folders:
                shutil.rmtree(child, ignore_errors=True)
                continue
            for file in child.iterdir():
                if file not in named:
                    file.unlink(missing_ok=True)

    def _write_index(self) -> None:
        """index.json: this run's inputs, after the rows of earlier runs for inputs not given
        this time (a dataset grows run by run). Results of a file whose content changed are
        removed first."""
        rows = [dict(r, status=self.summary.manifests[r["id"]].status)
                if r["id"] in self.summary.manifests else r for r in self.summary.index]
        given = {_resolved(r["path"]) for r in rows}
        earlier = [r for r in _read_index(self.out) if _resolved(r["path"]) not in given]
        rows = earlier + rows
        self._remove_replaced({r["id"] for r in rows}, {
            _resolved(r["path"]) for r in self.summary.index
            if not r["id"].startswith(UNREADABLE_PREFIX)})
        atomic_write_text(self.out / "index.json", json.dumps(rows, indent=2) + "\n")

    def _remove_replaced(self, live: set[str], given: set[Path]) -> None:
        """Manifest, frames and cache of an old content of a file given now (same path, new
        id): they describe a video that is no longer there, and would be counted by inspect."""
        for path in sorted((self.out / "manifests").glob("*.json")):
            if path.stem in live:
                continue
            try:
                old = read_manifest(path)
            except ValueError:
                continue
            if _resolved(old.video.path) not in given:
                continue
            log.warning("%s has changed since it was run (id %s, now another): the results of "
                        "its old content are removed", old.video.path, old.video.id)
            for folder in ("frames", "cache", "review/thumbs"):
                shutil.rmtree(self.out / folder / path.stem, ignore_errors=True)
            path.unlink(missing_ok=True)  # last: a kill before it leaves this to the next run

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


def _frames_exist(out: Path, shot: Shot) -> bool:
    """Whether a cached shot's frames are all on disk (a video rejected by hand has its frames
    removed; cleared, the shot is redone from its cached check)."""
    return all((out / f.disparity).is_file() and (out / f.image).is_file() for f in shot.frames)


def _resolved(path: str) -> Path:
    return Path(path).resolve()


def _read_index(out: Path) -> list[dict[str, Any]]:
    """The rows of OUT/index.json; none if it is missing or unreadable (it is rebuilt)."""
    try:
        rows = json.loads((out / "index.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    if not isinstance(rows, list):
        return []
    return [r for r in rows if isinstance(r, dict) and isinstance(r.get("path"), str)
            and isinstance(r.get("id"), str)]


def unsupported_packing(fmt: Format) -> str | None:
    """A stereo packing the file declares that has no views to split side by side or top and
    bottom (frame-sequential, interleaved lines or columns, checkerboard), if any."""
    packing = fmt.container.packing if fmt.container else None
    if packing in (None, "2d", "unspecified", *STEREO_LABELS):
        return None
    return packing


def _format_reason(code: str, fmt: Format, recipe: Recipe) -> Reason:
    cfg = recipe.stereo_format
    if code == "not_stereo":
        best = max(fmt.scores.get("sbs", 0.0), fmt.scores.get("top_bottom", 0.0))
        return Reason(code="not_stereo", stage="stereo_format", value=best,
                      threshold=cfg.min_stereo_score,
                      message=f"no left/right views: best stereo match score {best:.3f} < "
                      f"{cfg.min_stereo_score:g} (the halves do not match point to point)")
    packing = unsupported_packing(fmt)
    if packing == "h264_mvc":
        return Reason(code="unsupported_format", stage="stereo_format", value=None,
                      threshold=None,
                      message="the stream is H.264 MVC (Annex H, as on 3D Blu-ray: subset SPS "
                      "and coded slice extension NAL units); only its base view, one eye, can be "
                      "decoded here: convert it to MV-HEVC or side-by-side with a tool that "
                      "decodes MVC (e.g. FRIMDecode, or edge264) and run that")
    if packing is not None:
        return Reason(code="unsupported_format", stage="stereo_format", value=None,
                      threshold=None,
                      message=f"the file declares {packing} stereo packing; only side-by-side "
                      "and top-bottom are supported: convert it (e.g. FFmpeg's stereo3d filter "
                      "to sbsl) and run that")
    score = fmt.scores.get("anaglyph", 0.0)
    return Reason(code="unsupported_format", stage="stereo_format", value=score,
                  threshold=cfg.min_anaglyph_score,
                  message="red-cyan anaglyph: the views cannot be separated cleanly; "
                  "find a side-by-side version of this video")
