"""Probing, decoding, seeking and view splitting. FFmpeg (via PyAV) does all scaling."""

from __future__ import annotations

import hashlib
import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from av.sidedata.sidedata import Type as SideDataType

from .manifest import ContainerStereo

VIDEO_EXTENSIONS = frozenset(
    [".mp4", ".m4v", ".mov", ".mkv", ".webm", ".avi", ".ts", ".mts", ".m2ts", ".flv", ".wmv",
     ".mpg", ".mpeg", ".3gp", ".ogv"]
)


_DECODE = {"threads": 0}  # FFmpeg decoder threads; 0 lets FFmpeg pick (one per core)


def set_decode_threads(threads: int) -> None:
    """Decoder threads for this process: a worker gets its share of the cores, not all of them."""
    _DECODE["threads"] = max(0, threads)


class VideoError(Exception):
    """A video that cannot be processed. `code` is stable; `message` says what to do."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message

    def __reduce__(self) -> tuple[type[VideoError], tuple[str, str]]:
        # Units return it from worker processes: it must unpickle with both arguments (an
        # unpicklable result breaks the whole pool).
        return type(self), (self.code, self.message)


@dataclass(frozen=True)
class Probe:
    width: int
    height: int
    fps: float
    frame_count: int
    duration: float
    codec: str


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _open(path: Path) -> av.container.InputContainer:
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise VideoError("unreadable", f"cannot read {path}: {exc.strerror}") from exc
    if size == 0:
        raise VideoError("empty_file", f"{path} is empty (0 bytes): re-download or remove it")
    if not os.access(path, os.R_OK):
        raise VideoError("unreadable", f"cannot read {path}: permission denied; fix its mode")
    try:
        return av.open(str(path), metadata_errors="ignore")
    except av.error.PermissionError as exc:
        raise VideoError("unreadable", f"cannot read {path}: permission denied") from exc
    except (av.error.InvalidDataError, UnicodeDecodeError) as exc:
        raise VideoError("not_a_video", _not_a_video_message(path, exc)) from exc
    except av.error.FFmpegError as exc:
        raise VideoError("not_a_video", _not_a_video_message(path, exc)) from exc


def _not_a_video_message(path: Path, exc: Exception) -> str:
    with open(path, "rb") as f:
        head = f.read(12)
    if b"ftyp" in head:
        return (
            f"{path} starts like an MP4 but FFmpeg cannot read it ({exc}); it is probably "
            "truncated (an interrupted download): download it again"
        )
    return f"{path} is not a video FFmpeg can read ({exc}); check the file or remove it"


# Demuxers that read what is not a moving video: still images (JPEG, MPO, PNG, ...) and text,
# which FFmpeg's tty demuxer renders as ANSI art at 25 frames/s.
_STILL_DEMUXERS = frozenset(["image2", "tty", "bin", "xbin", "adf", "idf"])


def is_video_file(path: Path) -> bool:
    """Whether FFmpeg reads path as a moving video, not a still image or a text file."""
    try:
        with _open(path) as container:
            demuxer = container.format.name
            if demuxer in _STILL_DEMUXERS or demuxer.endswith("_pipe"):
                return False
            _probe(container, path)
    except VideoError:
        return False
    return True


def probe(path: Path) -> Probe:
    """Resolution, rate, length and codec; raises VideoError when the file is no video."""
    with _open(path) as container:
        return _probe(container, path)


def _probe(container: av.container.InputContainer, path: Path) -> Probe:
    if not container.streams.video:
        raise VideoError("no_video_stream", f"{path} has no video stream (audio only?)")
    stream = container.streams.video[0]
    rate = stream.average_rate or stream.guessed_rate or stream.base_rate
    if not rate or not stream.codec_context.width:
        raise VideoError(
            "no_frame_rate",
            f"cannot obtain the frame rate or size of {path}: re-mux it (e.g. to MP4)",
        )
    fps = float(rate)
    duration = _duration(container, stream)
    frames = stream.frames or round(duration * fps)
    if frames <= 0:
        raise VideoError("no_frames", f"{path} has no video frames: it is probably truncated")
    return Probe(
        stream.codec_context.width, stream.codec_context.height, fps, frames, duration,
        stream.codec_context.name,
    )


# FFmpeg's enum AVStereo3DType and AVSphericalProjection (libavutil/stereo3d.h, spherical.h);
# both structs start with that enum (an int), AVStereo3D then has its flags.
_STEREO3D_PACKINGS = ("2d", "sbs", "top_bottom", "frame_sequence", "checkerboard",
                      "sbs_quincunx", "lines", "columns", "unspecified")
_STEREO3D_FLAG_INVERT = 1  # "Right/Bottom represents the left view"
_PROJECTIONS = ("equirectangular", "cubemap", "equirectangular_tile", "half_equirectangular",
                "rectilinear", "fisheye", "parametric_immersive")


def container_stereo(path: Path) -> ContainerStereo | None:
    """The stereo packing and spherical projection the file declares, or None if it declares
    neither. FFmpeg attaches them to every decoded frame, so the first frame tells."""
    try:
        with _open(path) as container:
            for frame in container.decode(container.streams.video[0]):
                return frame_container_stereo(frame)
    except (av.error.FFmpegError, IndexError):
        pass  # no frame to read it from: the decode pass reports what is wrong with the file
    return None


def frame_container_stereo(frame: av.VideoFrame) -> ContainerStereo | None:
    side = frame.side_data
    stereo = _side_ints(side, SideDataType.STEREO3D, 2)
    projection = _side_ints(side, SideDataType.SPHERICAL, 1)
    if stereo is None and projection is None:
        return None
    packing, flags = stereo if stereo is not None else (None, 0)
    return ContainerStereo(
        packing=_name(_STEREO3D_PACKINGS, packing),
        right_first=bool(flags & _STEREO3D_FLAG_INVERT),
        projection=_name(_PROJECTIONS, projection[0]) if projection is not None else None,
    )


def _side_ints(side: av.sidedata.sidedata.SideDataContainer, kind: SideDataType,
               count: int) -> tuple[int, ...] | None:
    if kind not in side:
        return None
    raw = bytes(side[kind])
    return struct.unpack_from(f"={count}i", raw) if len(raw) >= 4 * count else None


def _name(names: tuple[str, ...], value: int | None) -> str | None:
    if value is None:
        return None
    return names[value] if 0 <= value < len(names) else f"unknown_{value}"


def _duration(container: av.container.InputContainer, stream: av.video.stream.VideoStream) -> float:
    if stream.duration and stream.time_base:
        return float(stream.duration * stream.time_base)
    if container.duration:
        return container.duration / av.time_base
    return 0.0


def _decode_error(path: Path, index: int, exc: Exception) -> VideoError:
    return VideoError(
        "decode_error",
        f"{path} fails to decode at frame {index} ({exc}); the file is damaged: "
        "download it again or re-encode it",
    )


def iter_frames(
    path: Path, start_frame: int = 0, fps: float | None = None, threads: int | None = None
) -> Iterator[tuple[int, av.VideoFrame]]:
    """Yield (source frame number, decoded frame) from start_frame on.

    Seeks to the key frame before start_frame when the stream allows it, then decodes forward.
    Frame numbers come from timestamps, so that they agree with a decode from the start: frame
    n is the frame shown n / fps seconds after the first one, which is frame 0 whatever its
    own timestamp (manifests/README.md, "Frame numbers").
    `threads`: decoder threads, 0 for FFmpeg's choice; None for this process's setting.
    """
    for index, frame in _decode_from(path, start_frame, fps, threads):
        if index >= start_frame:
            yield index, frame


def seek_frame(path: Path, frame_number: int, fps: float | None = None
               ) -> tuple[av.VideoFrame | None, int, int]:
    """The frame at frame_number (or the last one, if the stream ends before it), its number,
    and how many frames were decoded to get there (from the key frame before it)."""
    found, index, decoded = None, -1, 0
    for index, frame in _decode_from(path, frame_number, fps, None):
        found, decoded = frame, decoded + 1
        if index >= frame_number:
            break
    return found, index, decoded


def _decode_from(
    path: Path, start_frame: int, fps: float | None, threads: int | None
) -> Iterator[tuple[int, av.VideoFrame]]:
    """Every frame decoded on the way to start_frame and after it, with its frame number.

    A seek that lands past the target, or on no decodable frame at all (a stream without an
    index, such as MPEG-TS, with few key frames), falls back to decoding from the start.
    """
    threads = _DECODE["threads"] if threads is None else threads
    for seek in (True, False) if start_frame > 0 else (False,):
        decoded = False
        with _open(path) as container:
            stream = _video_stream(container, threads)
            rate = fps or float(stream.average_rate or stream.guessed_rate)
            origin = _first_pts(container, stream) if seek else None
            if seek and not _seek(container, stream, origin, start_frame / rate):
                continue
            index = -1
            try:
                for frame in container.decode(stream):
                    if origin is None:
                        origin = frame.pts  # decoding from the start: this frame is frame 0
                    index = _frame_index(frame, origin, stream.time_base, rate, index)
                    if seek and not decoded and index > start_frame:
                        break  # landed past the target: decode from the start instead
                    decoded = True
                    yield index, frame
            except av.error.FFmpegError as exc:
                raise _decode_error(path, index + 1, exc) from exc
        if decoded:
            return


def _video_stream(container: av.container.InputContainer, threads: int
                  ) -> av.video.stream.VideoStream:
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"
    if threads:
        stream.codec_context.thread_count = threads
    return stream


def _first_pts(container: av.container.InputContainer, stream: av.video.stream.VideoStream
               ) -> int | None:
    """The timestamp of the stream's first frame, which is frame 0.

    Not the stream's start_time: an MPEG-4 Part 2 AVI with B-frames starts at 0 and its first
    frame has pts 1 (the demuxer's dts plus the decoder's delay). Decoding that one frame is the
    only way to know; it costs one frame per seek.
    """
    try:
        for frame in container.decode(stream):
            return frame.pts
    except av.error.FFmpegError:
        pass  # a damaged start: the decode after the seek says what is wrong
    return None


def _seek(container: av.container.InputContainer, stream: av.video.stream.VideoStream,
          origin: int | None, seconds: float) -> bool:
    """Seek to the key frame at or before `seconds` after the first frame; False if it cannot."""
    if origin is None or not stream.time_base:
        return False
    try:
        container.seek(origin + int(seconds / stream.time_base), backward=True, any_frame=False,
                       stream=stream)
    except av.error.FFmpegError:
        return False
    return True


def _frame_index(frame: av.VideoFrame, origin: int | None, time_base: Fraction | None,
                 rate: float, previous: int) -> int:
    """The frame number from the timestamp: round((pts - first pts) * rate), and never the
    previous number or less (a frame without pts, or timestamps closer than a frame, counts on)."""
    if frame.pts is None or origin is None or not time_base:
        return previous + 1
    return max(previous + 1, round(float((frame.pts - origin) * time_base) * rate))


def to_rgb(frame: av.VideoFrame, size: tuple[int, int], interpolation: str | None = None
           ) -> np.ndarray:
    """The frame as RGB at size = (width, height), scaled by FFmpeg (swscale's `interpolation`,
    its default bilinear when None)."""
    return frame.reformat(size[0], size[1], format="rgb24",
                          interpolation=interpolation).to_ndarray()


def decode_frames(
    path: Path, size: tuple[int, int], start_frame: int = 0, fps: float | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (source frame number, RGB frame at size = (width, height)) from start_frame on."""
    for index, frame in iter_frames(path, start_frame, fps):
        yield index, to_rgb(frame, size)


def scaled_size(width: int, height: int, target_width: int) -> tuple[int, int]:
    """(w, h) with w = target_width (never upscaling) and h keeping the aspect, both even."""
    scale = min(1.0, target_width / width)
    return max(2, 2 * round(width * scale / 2)), max(2, 2 * round(height * scale / 2))


def split_views(
    frame: np.ndarray, label: str, right_first: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right views of a stereo frame: left (or top) is the left view unless
    `right_first`."""
    h, w = frame.shape[:2]
    if label == "sbs":
        first, second = frame[:, : w // 2], frame[:, w // 2 : 2 * (w // 2)]
    elif label == "top_bottom":
        first, second = frame[: h // 2], frame[h // 2 : 2 * (h // 2)]
    else:
        raise ValueError(f"no views to split in a {label!r} frame")
    return (second, first) if right_first else (first, second)


def sample_indices(frame_count: int, count: int) -> list[int]:
    """`count` frame numbers spread evenly over the video, away from its first and last frames."""
    count = max(1, min(count, frame_count))
    step = frame_count / (count + 1)
    return sorted({min(frame_count - 1, math.floor(step * (i + 1))) for i in range(count)})
