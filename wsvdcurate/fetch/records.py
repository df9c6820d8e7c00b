"""DIR/sources.jsonl: what became of every source, one JSON line each.

It is rewritten whole, atomically, each time a source ends, so a killed fetch leaves the lines of
what had ended and nothing half-written. A rerun reads it to skip what is done (a file checked
against its recorded size and sha256) and what will not change (a removed video), and `wsvdcurate
run` reads it to name each video's source in its manifest.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..manifest import SourceInfo
from ..out import atomic_write_text
from ..video import sha256_file
from .sources import source_key

log = logging.getLogger("wsvdcurate")
RECORDS_FILE = "sources.jsonl"

LOCK_FILE = ".sources.lock"

FetchStatus = Literal["ok", "not_stereo", "converted", "unavailable", "forbidden", "not_video",
                      "invalid", "refused", "blocked", "timeout", "network_error", "server_error",
                      "truncated", "error"]
# A rerun will not change these (without --retry-unavailable for the remote ones)...
REMOTE_PERMANENT = {"unavailable", "forbidden", "not_video", "not_stereo", "converted"}
PERMANENT = {"ok", "invalid", "refused", *REMOTE_PERMANENT}
# ... and may fix these: exit status 1 while any is left.
RETRYABLE = {"blocked", "timeout", "network_error", "server_error", "truncated", "error"}

STATUS_MEANING = {
    "ok": "fetched: `file` is complete (its bytes and sha256 are recorded)",
    "not_stereo": "--screen judged a few seconds of it mono (or anaglyph): not downloaded, "
                  "not retried; `screen` has the format scores",
    "converted": "--screen judged a few seconds of its stereo a 2D-to-3D conversion ([origin]): "
                 "not downloaded, not retried; `screen` has the origin score",
    "unavailable": "removed, private or not found (HTTP 404/410): not retried",
    "forbidden": "refused by the site (HTTP 403, geo- or age-restricted): not retried",
    "not_video": "the page holds no video yt-dlp can find: not retried",
    "invalid": "a list entry that is not an http(s) URL or a video id, or a bad clip range",
    "refused": "a scheme other than http(s) (file://, ftp://, ...): never fetched",
    "blocked": "the site asked for a bot check (\"Sign in to confirm you're not a bot\", HTTP "
               "429) and was asked nothing more this run: pass --cookies or "
               "--cookies-from-browser, slow down (--sleep, --max-per-hour) and run it again",
    "timeout": "the server stopped answering: a rerun tries again",
    "network_error": "the connection failed: a rerun tries again",
    "server_error": "the server failed (HTTP 5xx): a rerun tries again",
    "truncated": "the transfer ended early and could not be resumed now: a rerun resumes it",
    "error": "anything else (the message says what): a rerun tries again",
}


class ChosenFormat(BaseModel):
    """The format yt-dlp chose: one file with video, no re-encoding."""

    model_config = ConfigDict(extra="forbid")

    format_id: str | None = None
    ext: str | None = None
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    vcodec: str | None = None
    acodec: str | None = None
    protocol: str | None = None
    note: str | None = Field(None, description="yt-dlp's description of the format")


class Screen(BaseModel):
    """What `--screen` read of a video and what the stereo-format stage made of it."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["range", "from_start", "hls_segments", "whole_file"] = Field(
        description="range: a clip from the middle through range requests; from_start: the "
        "first seconds (the server ignores range requests); hls_segments: the middle segments "
        "of an HLS stream; whole_file: downloaded whole first (nothing less could be read)")
    start_s: float = Field(description="where the screened seconds start in the video")
    seconds: float = Field(description="how much of the video was decoded")
    bytes_read: int = Field(description="bytes transferred for the screen")
    file_bytes: int | None = Field(None, description="the whole format's size, where known")
    label: str = Field(description="the format stage's label: sbs, top_bottom, anaglyph, mono")
    confidence: float
    scores: dict[str, float] = Field(description="the format stage's scores per label")
    frames_sampled: int
    decided_by: str = Field(description="content, or container (its declared packing)")
    origin_label: str | None = Field(
        None, description="the origin judgement on the middle sample's views (native, "
        "converted, unknown); null: not stereo, not perspective, or [origin] off")
    origin_score: float | None = Field(None, description="its score, the probability of a "
                                       "conversion")


class SourceRecord(BaseModel):
    """One line of sources.jsonl."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    source: str = Field(description="the URL or id as given")
    where: str = Field("", description="list file and line it came from; empty: command line")
    from_: str | None = Field(None, alias="from", description="the playlist, channel, page or "
                              "search this video was listed by, as given")
    position: int | None = Field(None, description="the video's place in `from`, from 1")
    url: str = Field("", description="what was asked of yt-dlp")
    status: FetchStatus
    error: str | None = Field(None, description="the site's, the server's or our message")
    id: str | None = Field(None, description="the site's video id")
    extractor: str | None = None
    webpage_url: str | None = None
    file: str | None = Field(None, description="the fetched file, relative to DIR")
    sha256: str | None = None
    bytes: int | None = None
    duration_s: float | None = None
    title: str | None = None
    uploader: str | None = None
    upload_date: str | None = Field(None, description="YYYYMMDD, as the site gives it")
    license: str | None = None
    format: ChosenFormat | None = None
    start: float | None = Field(None, description="clip range asked for, seconds")
    end: float | None = None
    clip_start_s: float | None = Field(
        None, description="where the fetched clip starts in the source video, seconds: the "
        "key frame at or before `start` (the clip is cut without re-encoding)")
    section: Literal["remote", "local"] | None = Field(
        None, description="remote: only the clip's range was downloaded; local: the whole "
        "video was, then cut (a format that cannot be read from a point)")
    screen: Screen | None = Field(None, description="--screen's verdict before the download")
    site_evidence: list[str] = Field(
        default_factory=list, description="what the site says of stereo: words of the title, "
        "tags and description (`title: 3D`), format fields (`format 137: 1080s`)")
    site_says_stereo: bool | None = Field(
        None, description="true: the site marks the video 3D/VR; with a mono verdict, the "
        "format fetched carries one eye: choose another")
    site_says_converted: bool | None = Field(
        None, description="true: the title, description, tags or file name name a 2D-to-3D "
        "conversion or a converter (`conversion_evidence`); it weighs in on each shot's origin, "
        "never decisive alone")
    conversion_evidence: list[str] = Field(
        default_factory=list, description="the words that said so (`title: 2D to 3D`)")
    fetched_at: str = Field(description="when it ended, ISO 8601 UTC")
    attempts: int = Field(1, description="fetches of this source so far, reruns included")

    @property
    def key(self) -> str:
        return source_key(self.url or self.source, self.start, self.end)

    def source_info(self) -> SourceInfo:
        return SourceInfo(url=self.webpage_url or self.url, id=self.id, extractor=self.extractor,
                          title=self.title, uploader=self.uploader, license=self.license,
                          upload_date=self.upload_date, start=self.start, end=self.end,
                          clip_start_s=self.clip_start_s, site_says_stereo=self.site_says_stereo,
                          site_says_converted=self.site_says_converted)

    def line(self) -> str:
        empty = {"site_evidence"} if not self.site_evidence else None
        return self.model_dump_json(exclude_none=True, by_alias=True, exclude=empty)


class RecordStore:
    """sources.jsonl by source key; every `put` merges one record into the file as it is now,
    under a lock, and rewrites it atomically: two fetches into one folder lose no line. The
    file is read again only when another fetch has written it since (a new inode, time or size)."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / RECORDS_FILE
        self._lock_path = folder / LOCK_FILE
        self._lock = threading.Lock()
        self._written: tuple[int, int, int] | None = None
        with self._locked():
            self._reread()

    def get(self, key: str) -> SourceRecord | None:
        return self.records.get(key)

    def put(self, record: SourceRecord) -> None:
        with self._lock, self._locked():
            if self._stamp() != self._written:
                self._reread()  # another fetch's records, with this one's
            self.records[record.key] = record
            self._lines[record.key] = record.line() + "\n"
            atomic_write_text(self.path, "".join(self._lines[k] for k in self.records))
            self._written = self._stamp()

    def _reread(self) -> None:
        self.records: dict[str, SourceRecord] = {r.key: r for r in read_records(self.path)}
        self._lines = {k: r.line() + "\n" for k, r in self.records.items()}  # each made once
        self._written = self._stamp()

    def _stamp(self) -> tuple[int, int, int] | None:
        try:
            stat = self.path.stat()
        except FileNotFoundError:
            return None
        return stat.st_ino, stat.st_mtime_ns, stat.st_size  # each atomic write: a new inode

    @contextlib.contextmanager
    def _locked(self):
        """An exclusive flock on DIR/.sources.lock, held for one read-merge-write."""
        with open(self._lock_path, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)


def read_records(path: Path) -> list[SourceRecord]:
    """The records of a sources.jsonl; a line that does not parse is skipped with a warning."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return []
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            records.append(SourceRecord.model_validate(json.loads(line)))
        except (ValueError, ValidationError) as exc:
            log.warning("%s line %d is not a source record (skipped): %s", path, number,
                        str(exc).splitlines()[0])
    return records


def now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def is_complete(record: SourceRecord, folder: Path) -> bool:
    """An `ok` record whose file is still there with its recorded size and sha256."""
    if record.status != "ok" or not record.file:
        return False
    path = folder / record.file
    try:
        return path.stat().st_size == record.bytes and sha256_file(path) == record.sha256
    except OSError:
        return False


class SourceLookup:
    """For `wsvdcurate run`: the source of a fetched video, from the sources.jsonl beside it."""

    def __init__(self) -> None:
        self._folders: dict[Path, dict[str, SourceRecord]] = {}

    def of(self, video: Path, sha256: str) -> SourceInfo | None:
        folder = video.resolve().parent
        if folder not in self._folders:
            self._folders[folder] = {r.file: r for r in read_records(folder / RECORDS_FILE)
                                     if r.status == "ok" and r.file}
        record = self._folders[folder].get(video.name)
        # A file replaced since it was fetched is not that source any more.
        if record is None or record.sha256 != sha256:
            return None
        return record.source_info()
