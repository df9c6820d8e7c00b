"""One source through yt-dlp's Python API: find the video, choose its format, download, record.

The format is the best single file with video at up to `max_height` (yt-dlp's own ordering
among those), so nothing is merged or re-encoded and a side-by-side frame stays as it was
uploaded; audio is not needed. Downloads go to DIR/.partial/ and reach their final name only when
complete (yt-dlp resumes a `.part` file there with an HTTP range request on the next try or
rerun). A clip range is read from the site from its nearest key frame (clips.py): only that
part is transferred, where the format can be read from a point (HTTP, HLS); other formats are
downloaded whole and cut here. Every failure becomes a status (records.py) and the site's or
server's message.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av

from ..video import sha256_file
from .clips import ClipCancelled, Cut, cut_clip
from .records import ChosenFormat, FetchStatus, SourceRecord, now_utc
from .sources import Source

log = logging.getLogger("wsvdcurate")
PARTIAL_DIR = ".partial"
SEEKABLE_PROTOCOLS = {"http", "https", "m3u8", "m3u8_native"}
HLS_PROTOCOLS = {"m3u8", "m3u8_native"}
MAX_STEM = 80


class FetchCancelled(BaseException):
    """Raised inside a download when the fetch is interrupted; BaseException, so that yt-dlp
    does not report it as the video's error."""


@dataclass(frozen=True)
class FetchOptions:
    max_height: int = 1080
    rate_bytes_s: float | None = None   # per download
    retries: int = 5
    timeout_s: float = 30.0
    backoff_s: float = 1.0              # first retry's wait; doubles, at most 60 s


def fetch_one(source: Source, folder: Path, options: FetchOptions, stop: threading.Event,
              attempts: int = 1) -> SourceRecord:
    """Fetch `source` into `folder`; always returns its record, whatever happened."""
    record = SourceRecord(source=source.given, where=source.where, url=source.url,
                          status="error", start=source.start, end=source.end,
                          fetched_at=now_utc(), attempts=attempts)
    try:
        info = _extract(source.url, options, stop)
        if info.get("_type") in {"playlist", "multi_video"}:
            entries = len(list(info.get("entries") or []))
            return _failed(record, "not_video", f"{source.url} is a playlist of {entries} "
                           "videos, not one video: list the videos' own URLs instead")
        record = _described(record, info)
        fetched = _download(source, info, folder, options, stop)
    except FetchCancelled:
        raise
    except Exception as exc:
        status, message = classify(exc)
        return _failed(record, status, message)
    return _finished(record, fetched, folder)


def _extract(url: str, options: FetchOptions, stop: threading.Event) -> dict[str, Any]:
    import yt_dlp

    with yt_dlp.YoutubeDL(_params(options, stop)) as ydl:
        return ydl.extract_info(url, download=False)


def _params(options: FetchOptions, stop: threading.Event, **extra: Any) -> dict[str, Any]:
    def progress(_: dict) -> None:
        if stop.is_set():
            raise FetchCancelled

    h = options.max_height

    def backoff(n: int) -> float:
        return min(options.backoff_s * 2 ** n, 60.0)

    return {
        # One file with video, as uploaded (no merging, no re-encoding); below the cap if any.
        "format": f"bv*[height<=?{h}]/b[height<=?{h}]/wv*/w",
        "quiet": True, "no_warnings": True, "noprogress": True, "logger": _YtdlpLog(),
        "noplaylist": True, "socket_timeout": options.timeout_s,
        "retries": options.retries, "fragment_retries": options.retries,
        "extractor_retries": min(options.retries, 3),
        "retry_sleep_functions": {"http": backoff, "fragment": backoff, "extractor": backoff},
        "ratelimit": options.rate_bytes_s, "continuedl": True, "overwrites": False,
        "progress_hooks": [progress], "updatetime": False,
        **extra,
    }


class _YtdlpLog:
    """yt-dlp's messages into our log at debug level: the record carries what matters."""

    def debug(self, message: str) -> None:
        log.debug("yt-dlp: %s", message)

    info = debug

    def warning(self, message: str) -> None:
        log.debug("yt-dlp warning: %s", message)

    def error(self, message: str) -> None:
        log.debug("yt-dlp error: %s", message)


def _described(record: SourceRecord, info: dict[str, Any]) -> SourceRecord:
    return record.model_copy(update={
        "id": info.get("id"), "extractor": info.get("extractor_key") or info.get("extractor"),
        "webpage_url": info.get("webpage_url"), "title": info.get("title"),
        "uploader": info.get("uploader"), "upload_date": info.get("upload_date"),
        "license": info.get("license"), "duration_s": info.get("duration"),
        "format": ChosenFormat(
            format_id=info.get("format_id"), ext=info.get("ext"), width=info.get("width"),
            height=info.get("height"), fps=info.get("fps"), vcodec=info.get("vcodec"),
            acodec=info.get("acodec"), protocol=info.get("protocol"),
            note=info.get("format")),
    })


def file_stem(info: dict[str, Any], source: Source) -> str:
    """The file's name from the site's id, never from a title: letters, digits, `.-_` only.
    The generic extractor's id is the URL's last part, which two sites can share, so its
    names carry a hash of the URL."""
    extractor = _safe(str(info.get("extractor_key") or info.get("extractor") or "web")).lower()
    stem = f"{extractor}_{_safe(str(info.get('id') or 'video'))}"
    if extractor == "generic":
        stem += "_" + hashlib.sha256(source.url.encode()).hexdigest()[:8]
    if source.start is not None or source.end is not None:
        stem += f"_{_seconds(source.start or 0)}-{_seconds(source.end)}"
    return stem


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)[:MAX_STEM].strip("._") or "video"


def _seconds(value: float | None) -> str:
    return "end" if value is None else f"{value:.3f}".rstrip("0").rstrip(".")


@dataclass(frozen=True)
class Fetched:
    path: Path                      # at its final name
    section: str | None = None      # how a clip was cut: "remote" or "local"
    clip_start_s: float | None = None


def _download(source: Source, info: dict[str, Any], folder: Path, options: FetchOptions,
              stop: threading.Event) -> Fetched:
    stem = file_stem(info, source)
    partial = folder / PARTIAL_DIR
    partial.mkdir(parents=True, exist_ok=True)
    protocol = str(info.get("protocol") or "")
    clip = source.start is not None or source.end is not None
    if clip and protocol in SEEKABLE_PROTOCOLS:
        final = folder / f"{stem}.mp4"
        cut = _cut(info["url"], partial / f"{stem}.mp4", final, source, info, options, stop)
        return Fetched(final, "remote", cut.start_s)
    whole = _ytdlp_download(info, partial, f"{stem}.{info.get('ext') or 'mp4'}", options, stop)
    if clip or protocol in HLS_PROTOCOLS:
        # An HLS download is MPEG-TS whatever its name: copied into a real MP4 here.
        final = folder / f"{stem}.mp4"
        cut = _cut(whole, partial / f"{stem}.cut.mp4", final, source, {}, options, stop)
        whole.unlink()
        return Fetched(final, "local", cut.start_s) if clip else Fetched(final)
    final = folder / whole.name
    os.replace(whole, final)
    return Fetched(final)


def _ytdlp_download(info: dict[str, Any], partial: Path, name: str, options: FetchOptions,
                    stop: threading.Event) -> Path:
    import yt_dlp

    # The name is literal (the template's `%` is escaped), in .partial/ until complete.
    params = _params(options, stop, outtmpl=name.replace("%", "%%"),
                     paths={"home": str(partial), "temp": str(partial)})
    with yt_dlp.YoutubeDL(params) as ydl:
        done = ydl.process_ie_result(dict(info), download=True)
    downloads = done.get("requested_downloads") or [{}]
    return Path(downloads[0].get("filepath") or partial / name)


def _cut(src: str | Path, tmp: Path, final: Path, source: Source, info: dict[str, Any],
         options: FetchOptions, stop: threading.Event) -> Cut:
    try:
        cut = cut_clip(src, tmp, source.start, source.end, info.get("http_headers"),
                       options.timeout_s, stop)
    except ClipCancelled:
        tmp.unlink(missing_ok=True)
        raise FetchCancelled from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, final)
    return cut


def _finished(record: SourceRecord, fetched: Fetched, folder: Path) -> SourceRecord:
    path = fetched.path
    duration = _duration(path)
    return record.model_copy(update={
        "section": fetched.section, "clip_start_s": fetched.clip_start_s,
        "status": "ok", "error": None, "file": path.relative_to(folder).as_posix(),
        "sha256": sha256_file(path), "bytes": path.stat().st_size,
        "duration_s": duration if duration is not None else record.duration_s,
        "fetched_at": now_utc(),
    })


def _duration(path: Path) -> float | None:
    try:
        with av.open(str(path)) as container:
            return container.duration / 1e6 if container.duration else None
    except av.error.FFmpegError:
        return None


def _failed(record: SourceRecord, status: FetchStatus, message: str) -> SourceRecord:
    return record.model_copy(update={"status": status, "error": message, "fetched_at": now_utc()})


# -- what a failure means: the site's words, yt-dlp's, the server's status, FFmpeg's error
_PATTERNS: list[tuple[FetchStatus, re.Pattern[str]]] = [(status, re.compile(p, re.I)) for
                                                        status, p in [
    ("not_video", r"unsupported url|no video formats found|no suitable formats"
                  r"|requested format is not available"),
    ("forbidden", r"http error 40[13]|http error 451|sign in to confirm your age|age[- ]restrict"
                  r"|not available in your country|geo[- ]?restrict|members[- ]only"
                  r"|join this channel"),
    ("unavailable", r"http error 40[4]|http error 410|video unavailable|private video"
                    r"|has been removed|no longer available|account .* terminated"),
    ("server_error", r"http error (5\d\d|429)"),
    ("truncated", r"bytes read, \d+ more expected|content too short|incomplete ?read"
                  r"|downloaded file is empty|did not get any data"),
    ("timeout", r"timed? ?out"),
    ("network_error", r"connection|network|resolve|unreachable|remote end closed|eof occurred"
                      r"|name or service|temporary failure|ssl"),
]]
_HTTP_STATUS: dict[int, FetchStatus] = {401: "forbidden", 403: "forbidden", 451: "forbidden",
                                        404: "unavailable", 410: "unavailable",
                                        429: "server_error"}


def classify(exc: BaseException) -> tuple[FetchStatus, str]:
    """A status and a message for a failed fetch."""
    message = _clean(str(getattr(exc, "msg", None) or exc))
    cause = getattr(exc, "exc_info", None)
    cause = cause[1] if cause else exc
    status_code = getattr(cause, "status", None)
    if isinstance(status_code, int):
        if status_code in _HTTP_STATUS:
            return _HTTP_STATUS[status_code], message
        if status_code >= 500:
            return "server_error", message
    if isinstance(cause, TimeoutError):
        return "timeout", message
    if type(cause).__name__ in {"UnsupportedError"}:
        return "not_video", message
    if type(cause).__name__ == "GeoRestrictedError":
        return "forbidden", message
    if isinstance(exc, av.error.HTTPNotFoundError | av.error.HTTPForbiddenError):
        return ("unavailable" if isinstance(exc, av.error.HTTPNotFoundError) else "forbidden",
                message)
    for status, pattern in _PATTERNS:
        if pattern.search(message):
            return status, message
    return "error", message


def _clean(message: str) -> str:
    message = re.sub(r"\x1b\[[0-9;]*m", "", message).strip()
    return re.sub(r"^ERROR:\s*", "", message)
