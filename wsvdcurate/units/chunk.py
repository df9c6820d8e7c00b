"""A chunk of an accepted shot's frames: temporal flow, static-frame removal and, for each frame
that moves, its disparity EXR and left view.

Takes a `ChunkTask` (frames [start, stop) of a checked shot) and the recipe (`chunk_unit`);
returns a `ChunkResult`: the kept frames (their files written to OUT/frames/<id>/shot_NNNN/),
how many were checked, the largest motion seen, or the flow model's error. `finish_shot` puts a
shot's chunks together into its manifest entry.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from .. import outputs
from ..flow import FlowBackend, StereoMatch, stereo_match
from ..flow.onnx import FlowModelError
from ..manifest import (
    Frame,
    Shot,
)
from ..out import OutStore
from ..out.layout import SHARDS
from ..out.shards import ShardWriter
from ..recipe import FramesConfig, Recipe, StereoChecksConfig
from ..stages.frames import frame_statistics, is_static, robust_max_flow, static_shot_reason
from ..stages.stereo_checks import (
    disparity_of_match,
)
from ..video import VideoError, iter_frames, scaled_size, to_rgb
from .check import flow_error_reason
from .geometry import decode_size, disparity_scale, rig_attributes, views
from .tasks import ChunkResult, ChunkTask, Rig, ShotTask, rejected, write_error
from .threads import PREFETCH_FRAMES, FrameWriter, prefetched
from .worker import flow_backend


def process_chunk(chunk: ChunkTask, recipe: Recipe, overlap: bool = True) -> ChunkResult:
    """Temporal flow, static-frame removal and, for each moving frame, disparity, EXR and image.

    A frame's motion is its flow to the next frame, so the chunk decodes one frame past its end
    (the shot's last frame is never kept: it has no next frame). The next frames decode, with
    their temporal flow, and the last ones are written on threads of their own while a frame
    is matched; `overlap=False` does all of it in line, on this thread (the same files: for
    profiling).
    """
    size = decode_size(chunk.shot, recipe)
    backend = flow_backend(recipe.flow)
    motion_of = _TemporalFlow(recipe)
    result = ChunkResult(chunk.start, [], 0, 0.0)
    stats: list[Future[dict[str, float | None]]] = []  # each kept frame's, from the writer
    sink = _frame_sink(chunk, recipe)
    try:
        with FrameWriter(FrameWriter.PENDING if overlap else 0) as writer:
            frames = _chunk_frames(chunk, recipe, size, motion_of)
            if overlap:
                frames = prefetched(frames, PREFETCH_FRAMES)
            _match_frames(chunk, recipe, backend, frames, writer, result, stats, sink)
        for frame, measured in zip(result.frames, stats, strict=True):
            for name, value in measured.result().items():
                setattr(frame, name, value)
        if isinstance(sink, ShardWriter) and result.error is None:
            sink.close(result.frames, {"video": chunk.shot.video_id, "shot": chunk.shot.index})
    finally:
        if isinstance(sink, ShardWriter):
            sink.discard()
    return result


def _frame_sink(chunk: ChunkTask, recipe: Recipe) -> OutStore | ShardWriter:
    """Where the chunk's frames are put: OUT's store (a file each), or the chunk's shard."""
    task = chunk.shot
    if recipe.output.frames == SHARDS:
        return ShardWriter(task.store, task.store.shard_key(task.video_id, task.index,
                                                            chunk.start, chunk.stop))
    return task.store


def _match_frames(chunk: ChunkTask, recipe: Recipe, backend: FlowBackend,
                  frames: Iterator[_ChunkFrame], writer: FrameWriter,
                  result: ChunkResult, stats: list[Future[dict[str, float | None]]],
                  sink: OutStore | ShardWriter) -> None:
    task, cfg = chunk.shot, recipe.frames
    previous: _ChunkFrame | None = None
    for current in frames:
        if previous is not None and current.motion is not None:
            motion, max_flow = current.motion
            result.best_max_flow = max(result.best_max_flow, max_flow)
            result.checked += 1
            if not is_static(max_flow, cfg):
                try:
                    frame, measured = _write_frame(
                        task, recipe, backend, previous.index, previous.left,
                        previous.right, motion, max_flow, chunk.rig, writer, sink,
                    )
                except FlowModelError as exc:  # the shot fails (finish_shot); the run goes on
                    result.error = str(exc)
                    return
                result.frames.append(frame)
                stats.append(measured)
        previous = current if current.take else None


@dataclass(frozen=True)
class _ChunkFrame:
    index: int
    take: bool  # a frame to keep if it moves (else only the next frame of one)
    left: np.ndarray
    right: np.ndarray
    # The temporal flow from the frame before, where that one is taken, and its robust maximum
    motion: tuple[np.ndarray, float] | None


def _chunk_frames(chunk: ChunkTask, recipe: Recipe, size: tuple[int, int],
                  motion_of: _TemporalFlow) -> Iterator[_ChunkFrame]:
    """The chunk's frames that are taken or follow a taken one, as views at the working size,
    each with its temporal flow from the frame before if that one is taken: the static check's
    flow is computed where the frames are decoded (ahead of the matching, on its thread)."""
    task, stride = chunk.shot, recipe.frames.stride
    follows = False
    taken: np.ndarray | None = None  # the last frame's view at the flow's size, if taken
    for index, frame in iter_frames(task.path, chunk.start, task.probe.fps):
        if index >= task.end_frame or index > chunk.stop:
            break
        take = index < chunk.stop and (index - task.start_frame) % stride == 0
        if take or follows:
            left, right = views(task, to_rgb(frame, size), chunk.bars, chunk.correction)
            small = motion_of.prepare(left)
            motion = motion_of(taken, small) if taken is not None else None
            yield _ChunkFrame(index, take, left, right, motion)
            taken = small if take else None
        # else: neither kept nor the next frame of a kept one: decoded, not converted
        follows = take


def finish_shot(shot: Shot, chunks: Sequence[ChunkResult], recipe: Recipe) -> Shot:
    """The accepted shot with the kept frames of all its chunks, or rejected `static` (or
    `flow_error`, where the flow model failed on one of its frames)."""
    chunks = sorted(chunks, key=lambda c: c.start)
    shot = shot.model_copy(deep=True)
    failed = next((c.error for c in chunks if c.error is not None), None)
    if failed is not None:
        return rejected(shot, [*shot.reasons, flow_error_reason(FlowModelError(failed))])
    shot.frames = [frame for c in chunks for frame in c.frames]
    checked = sum(c.checked for c in chunks)
    if not shot.frames:
        best = max((c.best_max_flow for c in chunks), default=0.0)
        # An accepted shot has no reasons but those a manual accept overruled: they stay.
        return rejected(shot, [*shot.reasons, static_shot_reason(checked, best, recipe.frames)])
    shot.metrics["frames_kept"] = len(shot.frames)
    shot.metrics["frames_static"] = checked - len(shot.frames)
    return shot


class _TemporalFlow:
    """Flow between consecutive left views for the static check, at `temporal_width`.

    The paper's 8 px is a magnitude at the working width, so magnitudes measured on the smaller
    views are scaled back up. Written flow (`write_flow`) is computed at the working width.
    """

    def __init__(self, recipe: Recipe) -> None:
        self.cfg = recipe.frames
        self.backend = flow_backend(self.cfg.temporal_flow)
        self.width = None if self.cfg.write_flow else self.cfg.temporal_width
        self.scale = 1.0

    def prepare(self, view: np.ndarray) -> np.ndarray:
        """The view at the size the flow runs at."""
        h, w = view.shape[:2]
        if self.width is None or self.width >= w:
            return view
        small = scaled_size(w, h, self.width)
        self.scale = w / small[0]
        return cv2.resize(view, small, interpolation=cv2.INTER_AREA)

    def __call__(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
        """The flow and its robust maximum magnitude in working-width pixels."""
        motion = self.backend.flow(a, b)
        return motion, robust_max_flow(motion, self.cfg.max_flow_percentile) * self.scale


def _write_frame(
    task: ShotTask, recipe: Recipe, backend: FlowBackend, frame_number: int,
    left: np.ndarray, right: np.ndarray, motion: np.ndarray, max_flow: float, rig: Rig | None,
    writer: FrameWriter, sink: OutStore | ShardWriter,
) -> tuple[Frame, Future[dict[str, float | None]]]:
    """A kept frame's flows, matched here; its left-right check and files on the writer's
    thread, which gives its valid fraction (the same as `compute_disparity`'s) and
    statistics (`frame_statistics`)."""
    cfg = recipe.frames
    match = stereo_match(backend, left, right, rig)
    time = frame_number / task.probe.fps
    store = sink  # OUT's store, or the chunk's shard

    def key(suffix: str) -> str:
        if isinstance(sink, ShardWriter):
            return sink.key(frame_number, suffix)
        return sink.frame_key(task.video_id, task.index, frame_number, suffix)

    attributes: dict[str, Any] = {
        "wsvd:video": task.video_id, "wsvd:frame": frame_number, "wsvd:time": time,
        "wsvd:flow_backend": recipe.flow.backend, "wsvd:convention": outputs.DISPARITY_CONVENTION,
    }
    if task.view is None:
        scale = disparity_scale(task.probe, task.format, recipe.stereo_checks.working_width)
        attributes["wsvd:disparity_stored_px_per_px"] = scale.stored_px_per_px
        attributes["wsvd:disparity_display_px_per_px"] = scale.display_px_per_px
        attributes |= rig_attributes(task.format, scale.working_width)
    else:  # a pinhole view: disparity converts to depth with its focal length
        attributes.update({
            "wsvd:projection": task.format.projection, "wsvd:view_yaw_deg": task.view.yaw_deg,
            "wsvd:view_pitch_deg": task.view.pitch_deg, "wsvd:view_fov_deg": task.view.fov_deg,
            "wsvd:focal_px": task.view.focal_px,
        })
    measured = writer.submit(_write_disparity, store, key("exr"), match, left,
                             recipe.stereo_checks, attributes, cfg)
    writer.submit(store.put_image, key(cfg.image_format), left)
    flow_key = None
    if cfg.write_flow:
        flow_key = key("flow.exr")
        writer.submit(store.put_exr, flow_key, {"u": motion[..., 0], "v": motion[..., 1]},
                      attributes, cfg.exr_compression, cfg.exr_pixel_type)
    return Frame(
        frame=frame_number, time=round(time, 6), image=key(cfg.image_format),
        disparity=key("exr"), flow=flow_key, max_flow=round(max_flow, 3),
    ), measured


def _write_disparity(store: OutStore, key: str, match: StereoMatch, left: np.ndarray,
                     checks: StereoChecksConfig, attributes: dict[str, Any], cfg: FramesConfig
                     ) -> dict[str, float | None]:
    """The disparity EXR of a frame's match: its disparity, vertical part, valid mask (recipe
    `[frames] valid`, `Disparity.supervision`) and matched pixels; its valid fraction, matched
    fraction and statistics (the kept frame's fields)."""
    disp = disparity_of_match(match, left, checks.lr_tolerance_px)
    valid = disp.supervision(cfg.valid)
    store.put_exr(key, {
        "disparity": disp.disparity, "vertical": disp.vertical,
        "valid": valid, "matched": disp.matched,  # masks: the writer stores them as 1/0
    }, attributes, cfg.exr_compression, cfg.exr_pixel_type)
    return (frame_statistics(replace(disp, valid=valid), checks.vertical_px)
            | {"matched_fraction": round(float(disp.matched.mean()), 4)})


def chunk_unit(chunk: ChunkTask, recipe: Recipe) -> ChunkResult | VideoError:
    """The unit an executor runs for one chunk."""
    try:
        return process_chunk(chunk, recipe)
    except VideoError as exc:
        return exc
    except OSError as exc:
        return write_error(chunk.shot, exc)
