"""One source through yt-dlp's Python API: find the video, choose its format, screen it, download,
record. A source that turns out to be a list (a playlist, a channel, a page of several videos, a
search) is answered with its videos instead, from yt-dlp's flat extraction (lists.py).

The format is the best single file with video at up to `max_height` (yt-dlp's own ordering among
those; evidence.py), one the site marks as carrying both eyes first, so nothing is merged or
re-encoded and a side-by-side frame stays as it was uploaded; audio is not needed. Downloads go to
DIR/.partial/ and reach their final name only when complete (yt-dlp resumes a `.part` file there
with an HTTP range request on the next try or rerun). A clip range is read from the site from
its nearest key frame (clips.py): only that part is transferred, where the format can be read
from a point (HTTP, HLS); other formats are downloaded whole and cut here. Every failure becomes
a status and the site's or server's message (failures.py).
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import av

from ..recipe import OriginConfig, StereoFormatConfig
from ..video import sha256_file
from .clips import ClipCancelled, Cut, cut_clip
from .evidence import conversion_evidence, format_selector, says_stereo, site_evidence
from .failures import classify
from .lists import LIST_TYPES, Listed, listed_videos
from .ranges import ReadCancelled, serves_ranges
from .records import ChosenFormat, FetchStatus, Screen, SourceRecord, now_utc
from .sources import Source

log = logging.getLogger("wsvdcurate")
PARTIAL_DIR = ".partial"
HTTP_PROTOCOLS = {"http", "https"}
HLS_PROTOCOLS = {"m3u8", "m3u8_native"}
SEEKABLE_PROTOCOLS = HTTP_PROTOCOLS | HLS_PROTOCOLS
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
    max_per_source: int | None = None   # videos taken from one playlist, channel or search
    screen: bool = False                # judge a few seconds before fetching a video whole
    screen_seconds: float = 4.0
    stereo_format: StereoFormatConfig = field(default_factory=StereoFormatConfig)
    origin: OriginConfig | None = None  # the screen judges a stereo video's origin too
    cookies: Path | None = None         # a Netscape cookies.txt, as yt-dlp's --cookies
    cookies_from_browser: tuple | None = None  # yt-dlp's (browser, profile, keyring, container)
    sleep_s: float = 0.0                # between requests to a site, and before each download
    max_per_hour: int | None = None     # videos started an hour (fetch/__init__ paces them)
    extractors: tuple[type, ...] = ()   # yt-dlp extractors tried first (tests' fixtures)
    on_bytes: Callable[[str, dict], None] | None = field(default=None, compare=False)
    # hears yt-dlp's progress of each download: (source key, yt-dlp's progress dict)


def fetch_one(source: Source, folder: Path, options: FetchOptions, stop: threading.Event,
              attempts: int = 1) -> SourceRecord | Listed:
    """Fetch `source` into `folder`: its record, whatever happened, or, for a list, its
    videos."""
    record = SourceRecord(source=source.given, where=source.where, url=source.url,
                          status="error", start=source.start, end=source.end,
                          fetched_at=now_utc(), attempts=attempts, from_=source.from_,
                          position=source.position)
    try:
        info = _extract(source, options, stop)
        if info.get("_type") in LIST_TYPES:
            listed = listed_videos(source, info, options.max_per_source)
            if not listed.sources:
                return _failed(record, "not_video", f"{source.url} lists no videos")
            return listed
        record = _described(record, info)
        whole = None
        if options.screen:
            record, whole = _screened(record, info, options, stop)
            if record.status in ("not_stereo", "converted"):
                return record
        fetched = (_kept_whole(source, info, folder, whole, options, stop) if whole is not None
                   else _download(source, info, folder, options, stop))
        if options.screen and record.screen is None:
            from .screen import screen_file  # the format stage's imports: only for --screen

            record = _verdict(record, screen_file(fetched.path, options.stereo_format,
                                                  options.screen_seconds, options.origin))
            if record.status in ("not_stereo", "converted"):
                fetched.path.unlink()
                return record
    except FetchCancelled:
        raise
    except Exception as exc:
        status, message = classify(exc)
        return _failed(record, status, message)
    return _finished(record, fetched, folder)


def _extract(source: Source, options: FetchOptions, stop: threading.Event) -> dict[str, Any]:
    """yt-dlp's info of a source, its format chosen: a page's video as the list gave it, a
    flat entry through the extractor that listed it, anything else as yt-dlp finds it."""
    given = source.info or {}
    with _ydl(_params(options, stop), options) as ydl:
        if given.get("formats"):
            return ydl.process_ie_result(dict(given), download=False)
        ie_key = given.get("ie_key") or next(
            (ie.ie_key() for ie in options.extractors if ie.suitable(source.url)), None)
        return ydl.extract_info(source.url, download=False, ie_key=ie_key)


def _ydl(params: dict[str, Any], options: FetchOptions):
    import yt_dlp

    ydl = yt_dlp.YoutubeDL(params)
    for extractor in options.extractors:
        ydl.add_info_extractor(extractor())
    return ydl


def _params(options: FetchOptions, stop: threading.Event, **extra: Any) -> dict[str, Any]:
    def progress(status: dict) -> None:
        if stop.is_set():
            raise FetchCancelled
        if options.on_bytes is not None:
            options.on_bytes(extra.get("_key", ""), status)

    h = options.max_height

    def backoff(n: int) -> float:
        return min(options.backoff_s * 2 ** n, 60.0)

    politeness = {
        "cookiefile": str(options.cookies) if options.cookies else None,
        "cookiesfrombrowser": options.cookies_from_browser,
        "sleep_interval_requests": options.sleep_s or None,
        "sleep_interval": options.sleep_s or None,
    }
    extra = dict(extra)
    return {
        # One file with video, as uploaded (no merging, no re-encoding), stereo first.
        "format": format_selector(h),
        # A list's videos as the list gives them; each is then extracted on its own.
        "extract_flat": "in_playlist", "playlistend": options.max_per_source,
        "quiet": True, "no_warnings": True, "noprogress": True, "logger": _YtdlpLog(),
        "noplaylist": True, "socket_timeout": options.timeout_s,
        "retries": options.retries, "fragment_retries": options.retries,
        "extractor_retries": min(options.retries, 3),
        "retry_sleep_functions": {"http": backoff, "fragment": backoff, "extractor": backoff},
        "ratelimit": options.rate_bytes_s, "continuedl": True, "overwrites": False,
        "progress_hooks": [progress], "updatetime": False,
        **{k: v for k, v in politeness.items() if v is not None},
        **{k: v for k, v in extra.items() if not k.startswith("_")},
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
    evidence = site_evidence(info)
    converted = conversion_evidence(info)
    return record.model_copy(update={
        "site_evidence": evidence, "site_says_stereo": says_stereo(evidence) or None,
        "conversion_evidence": converted, "site_says_converted": bool(converted) or None,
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


def _screened(record: SourceRecord, info: dict[str, Any], options: FetchOptions,
              stop: threading.Event) -> tuple[SourceRecord, bytes | None]:
    """The record with `--screen`'s verdict on the chosen format (`not_stereo` where the format
    stage would not take it as stereo), and the whole file where the screen read all of it.
    Where no part of it can be read alone (an index at the end of a file on a server without
    ranges), it is judged once fetched."""
    from .screen import ScreenError, screen_remote  # the format stage's imports: only here

    cfg, seconds = options.stereo_format, options.screen_seconds
    try:
        screen, whole = screen_remote(info, cfg, seconds, options.timeout_s, stop,
                                      _clip_center(record.start, record.end, seconds),
                                      options.origin)
    except ReadCancelled:
        raise FetchCancelled from None
    except ScreenError as exc:
        log.info("%s: the screen could not judge what it read (%s): judged once fetched",
                 record.url, exc)
        return record.model_copy(update={"screen": None}), None
    return _verdict(record, screen), whole


def _kept_whole(source: Source, info: dict[str, Any], folder: Path, whole: bytes,
                options: FetchOptions, stop: threading.Event) -> Fetched:
    """The file the screen read all of, at its final name, or cut to its clip."""
    stem = file_stem(info, source)
    partial = folder / PARTIAL_DIR
    partial.mkdir(parents=True, exist_ok=True)
    clip = source.start is not None or source.end is not None
    path = partial / f"{stem}.{info.get('ext') or 'mp4'}"
    path.write_bytes(whole)
    if clip:
        final = folder / f"{stem}.mp4"
        cut = _cut(path, partial / f"{stem}.cut.mp4", final, source, {}, options, stop)
        path.unlink()
        return Fetched(final, "local", cut.start_s)
    final = folder / path.name
    os.replace(path, final)
    return Fetched(final)


def _clip_center(start: float | None, end: float | None, seconds: float) -> float | None:
    """Where a clip's screen is centred: its middle (None for a whole video: the middle)."""
    if start is None and end is None:
        return None
    if end is None:
        return (start or 0.0) + seconds / 2
    return ((start or 0.0) + end) / 2


def _verdict(record: SourceRecord, screen: Screen) -> SourceRecord:
    from .screen import is_stereo

    update: dict[str, Any] = {"screen": screen}
    if not is_stereo(screen):
        scores = ", ".join(f"{k} {v:g}" for k, v in screen.scores.items())
        kept = "removed" if screen.method == "whole_file" else "not downloaded"
        message = (f"judged {screen.label} on {screen.seconds:g} s from {screen.start_s:g} s "
                   f"({scores}; {screen.bytes_read} bytes read): {kept}")
        if record.site_says_stereo:
            message += ("; the site says it is 3D (site_evidence): the format chosen may carry "
                        "one eye, try another (--max-height, or yt-dlp -F to list them)")
        update |= {"status": "not_stereo", "error": message, "fetched_at": now_utc()}
    elif screen.origin_label == "converted":
        kept = "removed" if screen.method == "whole_file" else "not downloaded"
        update |= {"status": "converted", "fetched_at": now_utc(),
                   "error": f"judged a 2D-to-3D conversion on {screen.seconds:g} s from "
                   f"{screen.start_s:g} s (origin score {screen.origin_score:g}): {kept}; "
                   "fetch it without --screen, or with [origin] enabled = false, to keep it"}
    return record.model_copy(update=update)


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
    if clip and protocol in HTTP_PROTOCOLS and not serves_ranges(
            info["url"], info.get("http_headers"), options.timeout_s):
        protocol = "no-ranges"  # a server that answers a range with the whole body: cut here
    if clip and protocol in SEEKABLE_PROTOCOLS:
        final = folder / f"{stem}.mp4"
        cut = _cut(info["url"], partial / f"{stem}.mp4", final, source, info, options, stop)
        return Fetched(final, "remote", cut.start_s)
    whole = _ytdlp_download(info, partial, f"{stem}.{info.get('ext') or 'mp4'}", options, stop,
                            source.key)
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
                    stop: threading.Event, key: str = "") -> Path:
    # The name is literal (the template's `%` is escaped), in .partial/ until complete.
    params = _params(options, stop, outtmpl=name.replace("%", "%%"),
                     paths={"home": str(partial), "temp": str(partial)}, _key=key)
    with _ydl(params, options) as ydl:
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
