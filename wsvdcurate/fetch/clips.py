"""Cutting a clip out of a video without re-encoding, with PyAV's own FFmpeg.

yt-dlp downloads a time range only through the `ffmpeg` program, which this tool does not need
and these machines do not have; PyAV's libavformat reads the same URLs (HTTP with range requests,
HLS playlists), so a clip is read from the site from its nearest key frame on: only that part
of the video is transferred. The video stream is copied packet by packet (audio is not needed),
from the key frame at or before `start` to the first packet decoded at or after `end`, with its
timestamps moved to start at zero.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import av


class ClipCancelled(Exception):
    """The fetch was interrupted (Ctrl-C) while the clip was being cut."""


@dataclass(frozen=True)
class Cut:
    start_s: float   # where the clip starts in the source: its first key frame
    packets: int


def cut_clip(source: str | Path, destination: Path, start: float | None, end: float | None,
             headers: dict[str, str] | None = None, timeout_s: float = 30.0,
             stop: threading.Event | None = None) -> Cut:
    """Copy the video packets of `source` (a path or a URL) between `start` and `end`
    (seconds; None: from the start, to the end) into an MP4 at `destination`."""
    options = {"rw_timeout": str(int(timeout_s * 1e6))}
    if headers:
        options["headers"] = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
    with av.open(str(source), options=options, timeout=timeout_s) as inp:
        if not inp.streams.video:
            raise av.error.InvalidDataError(0, f"{source} has no video stream")
        video = inp.streams.video[0]
        zero = video.start_time or 0  # an MPEG-TS stream's clock does not start at 0
        if start:
            inp.seek(zero + int(start / video.time_base), stream=video, backward=True)
        with av.open(str(destination), "w", format="mp4",
                     options={"movflags": "faststart"}) as out:
            copy = out.add_stream_from_template(video)
            return _copy_packets(inp, video, zero, out, copy, end, stop)


def _copy_packets(inp: av.container.InputContainer, video: av.VideoStream, zero: int,
                  out: av.container.OutputContainer, copy: av.VideoStream, end: float | None,
                  stop: threading.Event | None) -> Cut:
    origin: int | None = None
    packets = 0
    for packet in inp.demux(video):
        if stop is not None and stop.is_set():
            raise ClipCancelled("interrupted")
        if packet.dts is None or packet.pts is None:
            continue  # the demuxer's end-of-stream marker
        if origin is None:
            if not packet.is_keyframe:
                continue  # a clip must start with a frame that decodes alone
            origin = packet.pts
        # Packets come in decode order and dts <= pts: once one is decoded at or after the
        # end, every frame shown before the end is in.
        if end is not None and float((packet.dts - zero) * video.time_base) >= end:
            break
        packet.pts -= origin
        packet.dts -= origin
        packet.stream = copy
        out.mux(packet)
        packets += 1
    if origin is None:
        raise av.error.InvalidDataError(0, "no key frame in the range asked for")
    return Cut(float((origin - zero) * video.time_base), packets)
