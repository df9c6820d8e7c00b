"""`--screen`: judge a few seconds of a video with the run's own stereo-format stage before
fetching it whole.

Most of what a search or a channel finds is not stereo. The screen reads a short stretch of the
format yt-dlp chose: from the middle through range requests (ranges.py), the first seconds where
the server gives no ranges, the middle segments of an HLS stream. It samples frames across that
stretch as the run samples them across a video (at the recipe's analysis width, with the same
scaler) and labels them with `detect_format` and the recipe's thresholds, so a VR180, 360 or
anaglyph video is judged by the rules the run would apply, and a file's declared packing counts
as it does there.
"""

from __future__ import annotations

import functools
import io
import threading
from pathlib import Path
from typing import Any
from urllib.parse import urljoin

import av
import cv2
import numpy as np

from ..recipe import OriginConfig, StereoFormatConfig
from ..stages.stereo_format import STEREO_LABELS, anaglyph_score, detect_format, sample_scores
from ..units.analysis import ANALYSIS_SCALER
from ..units.threads import on_cores
from ..video import frame_container_stereo, scaled_size, split_views, to_rgb
from .ranges import RangeReader, open_remote, read_all
from .records import Screen

HLS_PROTOCOLS = {"m3u8", "m3u8_native"}


class ScreenError(Exception):
    """Nothing could be decoded from what the screen read."""


def is_stereo(screen: Screen) -> bool:
    """Whether the run would take the video as stereo (sbs, top-bottom, multiview)."""
    return screen.label in STEREO_LABELS


def screen_remote(info: dict[str, Any], cfg: StereoFormatConfig, seconds: float,
                  timeout_s: float, stop: threading.Event | None = None,
                  center_s: float | None = None, origin: OriginConfig | None = None
                  ) -> tuple[Screen, bytes | None]:
    """Screen the format yt-dlp chose (`info`'s url, protocol and headers) on `seconds` around
    `center_s` (a clip's middle; None: the video's); with the whole file where the screen
    happened to read all of it (a video not much longer than `seconds`), so that it is not
    transferred twice."""
    url, headers = info["url"], info.get("http_headers")
    if str(info.get("protocol") or "") in HLS_PROTOCOLS:
        return _screen_hls(url, headers, cfg, seconds, timeout_s, center_s, origin), None
    reader = open_remote(url, headers, timeout_s, stop)
    try:
        method = "range" if isinstance(reader, RangeReader) else "from_start"
        start, decoded, fmt = _judge(reader, cfg, seconds, method == "range", center_s, origin)
    finally:
        reader.close()
    whole = reader.whole() if isinstance(reader, RangeReader) else None
    return _screen(method, start, decoded, reader.bytes_read, reader.size, fmt), whole


def screen_file(path: Path, cfg: StereoFormatConfig, seconds: float,
                origin: OriginConfig | None = None) -> Screen:
    """Screen a file downloaded whole (no part of it could be read alone)."""
    with open(path, "rb") as file:
        start, decoded, fmt = _judge(file, cfg, seconds, True, origin=origin)
    size = path.stat().st_size
    return _screen("whole_file", start, decoded, size, size, fmt)


def _screen(method: str, start: float, decoded: float, bytes_read: int, size: int | None,
            judged: tuple[Any, Any]) -> Screen:
    fmt, origin = judged
    return Screen(method=method, start_s=round(start, 3), seconds=round(decoded, 3),
                  bytes_read=bytes_read, file_bytes=size, label=fmt.label,
                  confidence=fmt.confidence, scores=fmt.scores,
                  frames_sampled=fmt.frames_sampled, decided_by=fmt.source,
                  origin_label=origin.label if origin else None,
                  origin_score=origin.score if origin else None)


_WORKING_WIDTH = 640  # the stereo checks' default working width, one view


def screened_origin(frames: list[np.ndarray], fmt: Any, cfg: OriginConfig | None) -> Any:
    """The origin judgement on the middle sample's views, un-squeezed to their display aspect
    at the checks' working width, where the format is stereo and perspective; else None."""
    if cfg is None or not cfg.enabled or fmt.label not in ("sbs", "top_bottom") or (
            fmt.projection != "perspective"):
        return None
    from ..flow import create_backend
    from ..stages.origin import judge_origin
    from ..stages.stereo_checks import compute_disparity

    left, right = split_views(frames[len(frames) // 2], fmt.label, fmt.layout.right_first)
    h, w = left.shape[:2]
    size = scaled_size(round(w * fmt.layout.squeeze_x), round(h * fmt.layout.squeeze_y),
                       _WORKING_WIDTH)
    left, right = (cv2.resize(v, size, interpolation=cv2.INTER_AREA) for v in (left, right))
    disp = compute_disparity(left, right, create_backend("sgbm"), 1.0)
    return judge_origin(left, right, disp, cfg)


def _judge(file: Any, cfg: StereoFormatConfig, seconds: float, seek: bool,
           center_s: float | None = None, origin: OriginConfig | None = None
           ) -> tuple[float, float, tuple[Any, Any]]:
    """(where the decoded stretch starts, its length, the format) of `seconds` of `file`
    around `center_s` (None: its middle) where it can `seek`, else from its start."""
    try:
        with av.open(file, metadata_errors="ignore") as container:
            if not container.streams.video:
                raise ScreenError("no video stream")
            stream = container.streams.video[0]
            duration = container.duration / 1e6 if container.duration else None
            center = center_s if center_s is not None else (duration or 0.0) / 2
            start = max(0.0, center - seconds / 2) if seek else 0.0
            if start:
                container.seek(int(start * 1e6), backward=True)
            frames, first, t0, t1 = _sampled(container, stream, cfg, seconds, start)
    except av.error.FFmpegError as exc:
        raise ScreenError(f"cannot decode what was read: {exc}") from exc
    if not frames:
        raise ScreenError("no frame decoded from what was read")
    # Scored as the run scores a long video's samples: a thread per core.
    scored = on_cores(functools.partial(sample_scores, cfg=cfg), frames)
    fmt = detect_format(frames, stream.width, stream.height, cfg, frame_container_stereo(first),
                        scored, lambda s: on_cores(functools.partial(anaglyph_score, cfg=cfg), s))
    return t0, t1 - t0, (fmt, screened_origin(frames, fmt, origin))


def _sampled(container: Any, stream: Any, cfg: StereoFormatConfig, seconds: float,
             start: float) -> tuple[list[np.ndarray], Any, float, float]:
    """`cfg.sample_frames` frames spread over `seconds` from the first frame at or after
    `start` (decoding from the key frame before it), at the run's analysis size."""
    size = scaled_size(stream.width, stream.height, cfg.analysis_width)
    count = cfg.sample_frames
    samples: list[np.ndarray] = []
    first, t0, t = None, None, start
    zero = float(stream.start_time * stream.time_base) if stream.start_time else 0.0
    for frame in container.decode(stream):
        t = float(frame.time - zero if frame.time is not None else t)
        if first is None and t < start - 1e-3:
            continue
        if first is None:
            first, t0 = frame, t
        if t - t0 >= seconds:
            break
        if len(samples) < count and t - t0 >= seconds * len(samples) / count:
            samples.append(to_rgb(frame, size, ANALYSIS_SCALER))
    return samples, first, t0 if t0 is not None else start, max(t, t0 or start)


def _screen_hls(url: str, headers: dict[str, str] | None, cfg: StereoFormatConfig,
                seconds: float, timeout_s: float, center_s: float | None,
                origin: OriginConfig | None = None) -> Screen:
    """The segments of an HLS media playlist that cover `seconds` at its middle, fetched and
    decoded as one stream (MPEG-TS segments concatenate; an fMP4 stream's init comes first)."""
    playlist = read_all(url, headers, timeout_s)
    segments, init = _segments(playlist.decode("utf-8", "replace"), url)
    if not segments:
        raise ScreenError(f"{url}: an HLS playlist without segments")
    total = sum(d for d, _ in segments)
    begin = max(0.0, (center_s if center_s is not None else total / 2) - seconds / 2)
    chosen, at, start = [], 0.0, None
    for duration, segment in segments:
        if at + duration > begin and at < begin + seconds:
            chosen.append(segment)
            start = at if start is None else start
        at += duration
    data = bytearray(read_all(init, headers, timeout_s) if init else b"")
    for segment in chosen:
        data += read_all(segment, headers, timeout_s)
    _, decoded, fmt = _judge(io.BytesIO(bytes(data)), cfg, seconds, False, origin=origin)
    return _screen("hls_segments", start or 0.0, decoded, len(playlist) + len(data), None, fmt)


def _segments(text: str, base: str) -> tuple[list[tuple[float, str]], str | None]:
    segments: list[tuple[float, str]] = []
    init, duration = None, None
    for line in (line.strip() for line in text.splitlines()):
        if line.startswith("#EXTINF:"):
            duration = float(line[8:].split(",")[0] or 0)
        elif line.startswith("#EXT-X-MAP:") and 'URI="' in line:
            init = urljoin(base, line.split('URI="', 1)[1].split('"', 1)[0])
        elif line and not line.startswith("#") and duration is not None:
            segments.append((duration, urljoin(base, line)))
            duration = None
    return segments, init


__all__ = ["ScreenError", "is_stereo", "screen_file", "screen_remote"]
