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
from typing import BinaryIO

import av
import numpy as np
from av.sidedata.sidedata import Type as SideDataType

from .manifest import ContainerStereo
from .remote import StoreFile, scratch_copy

VIDEO_EXTENSIONS = frozenset(
    [".mp4", ".m4v", ".mov", ".mkv", ".webm", ".avi", ".ts", ".mts", ".m2ts", ".flv", ".wmv",
     ".mpg", ".mpeg", ".3gp", ".ogv",
     ".264", ".h264", ".avc", ".265", ".h265", ".hevc"]  # raw elementary streams
)
# Demuxers of elementary streams without a container: no timestamps, no frame count.
RAW_STREAM_DEMUXERS = frozenset(["h264", "hevc", "mpegvideo", "m4v", "vvc"])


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
    width: int          # of a decoded frame: for multiview-coded stereo, both eyes side by side
    height: int
    fps: float
    frame_count: int    # coded frames (access units): one per frame number
    duration: float
    codec: str
    warnings: tuple[str, ...] = ()  # what was assumed (a raw stream's frame rate)


def sha256_file(path: Path | StoreFile, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with _read_binary(path) as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _read_binary(path: Path | StoreFile) -> BinaryIO:
    """A local file, or an object on a store: its scratch copy (made now, for the units that
    decode it next), or the object read with ranged requests."""
    if isinstance(path, StoreFile):
        local = scratch_copy(path)
        return open(local, "rb") if local else path.open("rb")
    return open(path, "rb")


def _open(path: Path | StoreFile) -> av.container.InputContainer:
    if isinstance(path, StoreFile):
        return _open_stored(path)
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


def _open_stored(path: StoreFile) -> av.container.InputContainer:
    """A video on a store, demuxed by FFmpeg from a file object whose reads are ranged
    requests: a seek reads from where it lands, not the object from its start."""
    try:
        size = path.stat().st_size
    except FileNotFoundError as exc:
        raise VideoError("unreadable", f"cannot read {path}: no such object; check the "
                         "URL") from exc
    except Exception as exc:  # the store's own errors (a connection, a denied request)
        raise VideoError("unreadable", f"cannot read {path}: {type(exc).__name__}; check the "
                         "store's endpoint and credentials") from exc
    if size == 0:
        raise VideoError("empty_file", f"{path} is empty (0 bytes): upload it again or "
                         "remove it")
    local = scratch_copy(path)
    try:
        return av.open(str(local) if local else path.open("rb"), metadata_errors="ignore")
    except (av.error.FFmpegError, UnicodeDecodeError) as exc:
        raise VideoError("not_a_video", _not_a_video_message(path, exc)) from exc


def _not_a_video_message(path: Path | StoreFile, exc: Exception) -> str:
    with _read_binary(path) as f:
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
    fps, warnings = float(rate), []
    raw = container.format.name in RAW_STREAM_DEMUXERS
    if raw and stream.codec_context.framerate:
        fps = float(stream.codec_context.framerate)  # the stream's own timing (H.264 VUI, ...)
    elif raw:
        # FFmpeg's raw demuxers assume 25 frames/s when the stream's headers give no timing.
        warnings.append(f"the raw {stream.codec_context.name} stream gives no frame rate: "
                        f"{fps:g} frames/s assumed; re-mux it with its real rate for true times")
    duration = _duration(container, stream)
    frames = stream.frames or round(duration * fps)
    if frames <= 0 and raw:  # no container index: count the coded frames
        frames = _count_packets(container, stream)
        duration = frames / fps
    if frames <= 0:
        raise VideoError("no_frames", _no_frames_message(path, container, stream))
    width = stream.codec_context.width
    if stream.codec_context.name in MULTIVIEW_CODECS and _first_views(path) is not None:
        width *= 2  # both eyes, packed side by side (see _pack_views)
    return Probe(width, stream.codec_context.height, fps, frames, duration,
                 stream.codec_context.name, tuple(warnings))


def _count_packets(container: av.container.InputContainer, stream: av.VideoStream) -> int:
    try:
        return sum(1 for packet in container.demux(stream) if packet.size)
    except av.error.FFmpegError:
        return 0


def _no_frames_message(path: Path, container: av.container.InputContainer,
                       stream: av.VideoStream) -> str:
    what = (f"a {container.format.name} container with a {stream.codec_context.name} stream of "
            f"{stream.codec_context.width}x{stream.codec_context.height}")
    return (f"{path} has no video frames to decode ({what}, but no coded frame in it): it is "
            "probably truncated; download it again")


# FFmpeg's enum AVStereo3DType and AVSphericalProjection (libavutil/stereo3d.h, spherical.h);
# both structs start with that enum (an int), AVStereo3D then has its flags.
_STEREO3D_PACKINGS = ("2d", "sbs", "top_bottom", "frame_sequence", "checkerboard",
                      "sbs_quincunx", "lines", "columns", "unspecified")
_STEREO3D_FLAG_INVERT = 1  # "Right/Bottom represents the left view"
_PROJECTIONS = ("equirectangular", "cubemap", "equirectangular_tile", "half_equirectangular",
                "rectilinear", "fisheye", "parametric_immersive")


def container_stereo(path: Path) -> ContainerStereo | None:
    """The stereo packing and spherical projection the file declares, or None if it declares
    neither. FFmpeg attaches them to every decoded frame, so the first frame tells; a stream
    that codes both eyes (MV-HEVC) is `multiview`, one of H.264 MVC `h264_mvc`."""
    try:
        with _open(path) as container:
            stream = container.streams.video[0]
            codec = stream.codec_context.name
            declared = next((frame_container_stereo(f) for f in container.decode(stream)), None)
    except (av.error.FFmpegError, IndexError):
        return None  # no frame to read it from: the decode pass reports what is wrong with it
    if codec == "h264" and _is_h264_mvc_file(path):
        return ContainerStereo(packing="h264_mvc")
    views = _first_views(path) if codec in MULTIVIEW_CODECS else None
    if views is None:
        return declared
    base, _ = views
    return ContainerStereo(
        packing="multiview", right_first=base.eye == _VIEW_RIGHT,
        projection=declared.projection if declared else None,
        baseline_mm=base.baseline_um / 1000 if base.baseline_um else None,
        hfov_deg=base.hfov_deg)


# -- multiview-coded stereo (MV-HEVC: iPhone and Vision Pro spatial video) ----------------------
# Both eyes are in one coded stream. FFmpeg decodes the second view only when the decoder's
# `view_ids` option asks for it (-1: all) before the first decode; an access unit then gives two
# frames with the same pts, base view first, each naming its eye in its STEREO3D side data
# (which eye the base view is differs from file to file). They are packed here side by side at
# full width, base view first, into one frame: every stage then reads a multiview video as a
# full-width side-by-side one (label "multiview"), and a frame number counts access units.
MULTIVIEW_CODECS = frozenset(["hevc"])
_VIEW_LEFT, _VIEW_RIGHT = 1, 2  # enum AVStereo3DView
# AVStereo3D: type, flags, view, primary_eye, baseline (um), horizontal disparity adjustment
# (num, den), horizontal field of view (num, den, degrees); FFmpeg 7.1 and later.
_STEREO3D_INTS = 9
_PLANAR_FORMATS = frozenset(["yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p",
                             "yuvj444p", "gray", "yuv420p10le", "yuv422p10le", "yuv444p10le",
                             "yuv420p12le", "gray10le"])


@dataclass(frozen=True)
class EyeView:
    """What a decoded view's STEREO3D side data says of it."""

    eye: int                  # _VIEW_LEFT or _VIEW_RIGHT
    baseline_um: int          # 0: not given
    hfov_deg: float | None


def _eye_view(frame: av.VideoFrame) -> EyeView | None:
    values = _side_ints(frame.side_data, SideDataType.STEREO3D, _STEREO3D_INTS)
    if values is None or values[2] not in (_VIEW_LEFT, _VIEW_RIGHT):
        return None
    hfov = values[7] / values[8] if values[8] > 0 and values[7] > 0 else None
    return EyeView(values[2], values[4] & 0xFFFFFFFF, hfov)


def _first_views(path: Path) -> tuple[EyeView, EyeView] | None:
    """The base and second view of the first access unit, if the stream codes two eyes."""
    try:
        with _open(path) as container:
            stream = _video_stream(container, 1)
            if stream.codec_context.name not in MULTIVIEW_CODECS:
                return None
            first = None
            for frame in container.decode(stream):
                view = _eye_view(frame)
                if view is None:
                    return None
                if first is None:
                    first = (frame.pts, view)
                    continue
                return (first[1], view) if frame.pts == first[0] and view.eye != first[
                    1].eye else None
    except (av.error.FFmpegError, VideoError):
        pass
    return None


def _decoded(container: av.container.InputContainer, stream: av.VideoStream
             ) -> Iterator[av.VideoFrame]:
    """The stream's frames, the two views of a multiview access unit packed into one."""
    base = None
    for frame in container.decode(stream):
        if _eye_view(frame) is None:
            yield frame
        elif base is None or base.pts != frame.pts:
            base = frame  # a base view (a lone view before it, of a damaged unit, is dropped)
        else:
            yield _pack_views(base, frame)
            base = None


def _pack_views(first: av.VideoFrame, second: av.VideoFrame) -> av.VideoFrame:
    """Two views side by side in one frame, plane by plane (no colour conversion, so that the
    frame scales as a side-by-side file's would)."""
    name = first.format.name
    if name in _PLANAR_FORMATS and (second.format.name, second.width, second.height) == (
            name, first.width, first.height):
        packed = av.VideoFrame(2 * first.width, first.height, name)
        sample = 2 if "10" in name or "12" in name else 1
        for out, a, b in zip(packed.planes, first.planes, second.planes, strict=True):
            row = a.width * sample
            rows = np.frombuffer(out, np.uint8).reshape(out.height, out.line_size)
            rows[:, :row] = np.frombuffer(a, np.uint8).reshape(a.height, a.line_size)[:, :row]
            rows[:, row:2 * row] = np.frombuffer(b, np.uint8).reshape(b.height,
                                                                       b.line_size)[:, :row]
    else:
        packed = av.VideoFrame.from_ndarray(np.hstack(
            [first.to_ndarray(format="rgb24"), second.to_ndarray(format="rgb24")]), "rgb24")
    packed.pts, packed.time_base = first.pts, first.time_base
    return packed


# -- H.264 MVC (Annex H, 3D Blu-ray): FFmpeg decodes its base view only ------------------------
_MVC_NAL_TYPES = frozenset([15, 20])  # subset sequence parameter set, coded slice extension
_MVC_SCAN_PACKETS = 30


def _is_h264_mvc_file(path: Path) -> bool:
    try:
        with _open(path) as container:
            return is_h264_mvc(container, container.streams.video[0])
    except (av.error.FFmpegError, IndexError):
        return False


def is_h264_mvc(container: av.container.InputContainer, stream: av.VideoStream) -> bool:
    """Whether the first packets of an H.264 stream carry MVC's second-view NAL units."""
    extradata = stream.codec_context.extradata or b""
    length_size = (extradata[4] & 3) + 1 if extradata[:1] == b"\x01" and len(extradata) > 4 \
        else None  # avcC (MP4, Matroska): length-prefixed NAL units, else Annex B start codes
    try:
        for count, packet in enumerate(container.demux(stream)):
            if count >= _MVC_SCAN_PACKETS:
                break
            if _MVC_NAL_TYPES & set(_nal_types(bytes(packet), length_size)):
                return True
    except av.error.FFmpegError:
        pass
    return False


def _nal_types(data: bytes, length_size: int | None) -> Iterator[int]:
    if length_size is None:
        at = data.find(b"\x00\x00\x01")
        while at != -1 and at + 3 < len(data):
            yield data[at + 3] & 0x1F
            at = data.find(b"\x00\x00\x01", at + 3)
        return
    at = 0
    while at + length_size < len(data):
        size = int.from_bytes(data[at:at + length_size], "big")
        yield data[at + length_size] & 0x1F
        at += length_size + size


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


def frames_to(path: Path, frame_number: int, fps: float | None = None,
              threads: int | None = None) -> Iterator[tuple[int, av.VideoFrame]]:
    """Every frame decoded on the way to frame_number (from the key frame before it) and then
    that frame, each with its number (`threads`: as `iter_frames`)."""
    for index, frame in _decode_from(path, frame_number, fps, threads):
        yield index, frame
        if index >= frame_number:
            return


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
            origin = _first_pts_of(path, container, stream) if seek else None
            if seek and not _seek(container, stream, origin, start_frame / rate):
                continue
            index = -1
            try:
                for frame in _decoded(container, stream):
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
    if stream.codec_context.name in MULTIVIEW_CODECS:
        stream.codec_context.options = {"view_ids": "-1"}  # both eyes of MV-HEVC, if coded
    return stream


_FIRST_PTS: dict[tuple[str, int, int], int | None] = {}  # by path, size and mtime


def _first_pts_of(path: Path, container: av.container.InputContainer,
                  stream: av.video.stream.VideoStream) -> int | None:
    """`_first_pts`, once per file and process: a worker seeks into the same video for each
    of its shots' checks and chunks, and finding it decodes the stream's first frames (about
    0.1 s of a 1080p H.264 file at one thread)."""
    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key not in _FIRST_PTS:
        if len(_FIRST_PTS) >= 256:
            _FIRST_PTS.clear()
        _FIRST_PTS[key] = _first_pts(container, stream)
    return _FIRST_PTS[key]


def _first_pts(container: av.container.InputContainer, stream: av.video.stream.VideoStream
               ) -> int | None:
    """The timestamp of the stream's first frame, which is frame 0.

    Not the stream's start_time: an MPEG-4 Part 2 AVI with B-frames starts at 0 and its first
    frame has pts 1 (the demuxer's dts plus the decoder's delay). Decoding that one frame is the
    only way to know; it costs one frame per seek.
    """
    try:
        for frame in _decoded(container, stream):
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
    path: Path, size: tuple[int, int], start_frame: int = 0, fps: float | None = None,
    threads: int | None = None,
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (source frame number, RGB frame at size = (width, height)) from start_frame on
    (`threads`: as `iter_frames`)."""
    for index, frame in iter_frames(path, start_frame, fps, threads):
        yield index, to_rgb(frame, size)


def scaled_size(width: int, height: int, target_width: int) -> tuple[int, int]:
    """(w, h) with w = target_width (never upscaling) and h keeping the aspect, both even."""
    scale = min(1.0, target_width / width)
    return max(2, 2 * round(width * scale / 2)), max(2, 2 * round(height * scale / 2))


SIDE_BY_SIDE = ("sbs", "multiview")  # labels whose frames hold the views left and right


def split_views(
    frame: np.ndarray, label: str, right_first: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right views of a stereo frame: left (or top) is the left view unless
    `right_first`."""
    h, w = frame.shape[:2]
    if label in SIDE_BY_SIDE:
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
