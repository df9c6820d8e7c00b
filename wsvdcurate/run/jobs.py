"""The run's jobs: one per distinct input video (its content id, duplicates folded into the
first copy), what is known of it so far, and whether an earlier run already finished it."""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..exit_codes import EXIT_FAILED, EXIT_OK
from ..fetch.records import SourceLookup
from ..ingest import Digest, content_digests
from ..manifest import Manifest, Override, Shot, VideoInfo
from ..overrides import overrides_of
from ..store import OutStore
from ..units.tasks import CheckResult, ChunkResult, VideoAnalysis
from ..video import Probe, VideoError
from .keys import Keys

log = logging.getLogger("wsvdcurate")
UNREADABLE_PREFIX = "unreadable-"  # the id of a file that could not be read, from its path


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


def finished_before(store: OutStore, job: VideoJob, keys: Keys) -> Manifest | None:
    """The manifest an earlier run wrote for this job with the same recipe, inputs and
    verdicts by hand, if there is one (a failed video is tried again: the cause may be gone)."""
    try:
        old = store.read_manifest(job.id)
    except (OSError, ValueError):
        return None
    same = (old.recipe_hash == keys.video and old.video.duplicates == job.info.duplicates
            and old.overrides == job.overrides)
    return old if same and old.status != "failed" else None


def describe(kind: tuple) -> str:
    """A unit, as a message about it names it."""
    what = kind[0]
    if what == "video":
        return "the whole-video pass"
    target = kind[1]
    if what == "check":
        return f"the checks of shot {target.index}"
    return f"frames {target.start}-{target.stop - 1} of shot {target.shot.index}"
