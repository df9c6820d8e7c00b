"""The run's jobs: one per distinct input video (its content id, duplicates folded into the
first copy), what is known of it so far, and whether an earlier run already finished it."""

from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..exit_codes import EXIT_FAILED, EXIT_OK
from ..fetch.records import SourceLookup
from ..ingest import Digest, content_digests
from ..manifest import Manifest, Override, Shot, SourceInfo, VideoInfo
from ..out import OutStore
from ..overrides import overrides_of
from ..units.tasks import CheckResult, ChunkResult, VideoAnalysis
from ..video import Probe, VideoError
from .keys import Keys

log = logging.getLogger("wsvdcurate")
UNREADABLE_PREFIX = "unreadable-"  # the id of a file that could not be read, from its path
FRAME_EPSILON = 1e-6  # frames: a clip's times are float seconds; 5 s at 30 frames/s is frame 150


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

    @property
    def clip(self) -> range | None:
        """The frames of a fetched clip that lie in its range (`clip_frames`), once probed;
        None where the run uses every frame."""
        if self.probe is None:
            return None
        return clip_frames(self.info.source, self.probe.fps, self.probe.frame_count)

    @property
    def frames(self) -> range:
        """The frames the run uses: the clip's, or all of them (once probed)."""
        assert self.probe is not None
        clip = self.clip
        return range(self.probe.frame_count) if clip is None else clip


def clip_frames(source: SourceInfo | None, fps: float, frame_count: int) -> range | None:
    """The frames of a fetched clip whose source time (`clip_start_s` + the frame's time) lies
    within the range its list asked for, [start, end): a clip is cut without re-encoding from
    the key frame at or before `start`, and its last packets may show a frame at `end` or
    after, so its first and last frames may be footage the list did not ask for. None where
    that is every frame of the file (a video that is no clip, or a clip cut exactly)."""
    if source is None or (source.start is None and source.end is None):
        return None
    origin = source.clip_start_s or 0.0

    def first_at_or_after(seconds: float | None, otherwise: int) -> int:
        if seconds is None:
            return otherwise
        frame = math.ceil((seconds - origin) * fps - FRAME_EPSILON)
        return max(0, min(frame_count, frame))

    first = first_at_or_after(source.start, 0)
    stop = max(first, first_at_or_after(source.end, frame_count))
    return None if (first, stop) == (0, frame_count) else range(first, stop)


@dataclass
class RunSummary:
    manifests: dict[str, Manifest] = field(default_factory=dict)
    index: list[dict[str, str]] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        failed = any(m.status == "failed" for m in self.manifests.values())
        return EXIT_FAILED if failed else EXIT_OK


def ingest(inputs: list[Path], store: OutStore, keys: Keys, overrides: list[Override],
           force: bool, summary: RunSummary) -> list[VideoJob]:
    """One job per distinct content, in input order; every input gets its row of the index
    (`summary.index`), a duplicate pointing at its first copy."""
    by_sha: dict[str, VideoJob] = {}
    jobs: list[VideoJob] = []
    digests = content_digests(inputs, store, reuse=not force)
    sources = SourceLookup()  # a fetched video's line of the sources.jsonl beside it
    for path in inputs:
        job = _new_job(path, digests[path])
        if job.error is None and isinstance(path, Path):  # fetched: local files only
            job.info.source = sources.of(path, job.info.sha256)
        first = by_sha.get(job.info.sha256)
        if first is not None and job.error is None:
            first.info.duplicates.append(str(path))
            summary.index.append({"path": str(path), "id": first.id,
                                  "duplicate_of": str(first.path)})
            log.info("%s has the same content as %s: processed once", path, first.path)
            continue
        by_sha[job.info.sha256] = job
        job.overrides = overrides_of(overrides, job.id)
        job.keys = keys.of_video(job.overrides)
        summary.index.append({"path": str(path), "id": job.id})
        jobs.append(job)
    return jobs


def _new_job(path: Path, digest: Digest | OSError) -> VideoJob:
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


def clip_note(job: VideoJob) -> str:
    """What a log line about the job's decode pass adds for a clip: the frames it uses."""
    clip, source = job.clip, job.info.source
    if clip is None or source is None:
        return ""
    return (f", frames {clip.start}-{clip.stop - 1} only: the clip's {_seconds(source)} of "
            "the source")


def empty_clip(job: VideoJob) -> VideoError:
    """A fetched clip with none of its frames in the range its list asked for."""
    source = job.info.source
    assert source is not None
    return VideoError(
        "no_frames", f"{job.path} has no frame within its clip's {_seconds(source)} of the "
        f"source (it starts at {source.clip_start_s or 0:g} s there): fetch it again, or run "
        "it without its line in sources.jsonl to use all its frames")


def _seconds(source: SourceInfo) -> str:
    end = "the end" if source.end is None else f"{source.end:g} s"
    return f"{source.start or 0:g} s to {end}"


def finished_before(store: OutStore, job: VideoJob, keys: Keys) -> Manifest | None:
    """The manifest an earlier run wrote for this job with the same recipe, inputs and
    verdicts by hand, if there is one (a failed video is tried again: the cause may be gone)."""
    try:
        old = store.read_manifest(job.id)
    except (OSError, ValueError):
        return None
    same = (old.recipe_hash == keys.video and old.video.duplicates == job.info.duplicates
            and old.overrides == job.overrides and _inside_clip(old, job.info.source))
    return old if same and old.status != "failed" else None


def _inside_clip(old: Manifest, source: SourceInfo | None) -> bool:
    """Whether an earlier manifest of a clip keeps to the clip's range (one made by a version
    that used every frame of the file does not, and is redone)."""
    if old.video.fps is None or old.video.frame_count is None:
        return True
    clip = clip_frames(source, old.video.fps, old.video.frame_count)
    return clip is None or all(clip.start <= s.start_frame and s.end_frame <= clip.stop
                               for s in old.shots)


def describe(kind: tuple) -> str:
    """A unit, as a message about it names it."""
    what = kind[0]
    if what == "video":
        return "the whole-video pass"
    target = kind[1]
    if what == "check":
        return f"the checks of shot {target.index}"
    return f"frames {target.start}-{target.stop - 1} of shot {target.shot.index}"
