"""What the work units take and return, all picklable: the video's analysis, a shot's task and
its check's result, a chunk of an accepted shot's frames and its result, and the finished shot.

A video's analysis (`analysis.video_unit`) gives its shots (`shot_tasks`); each shot's check
(`check.check_unit`) gives a `CheckResult`; an accepted shot's frames go out in `frame_chunks`
(`chunk.chunk_unit`, each a `ChunkResult`), and `chunk.finish_shot` makes the `ShotResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..manifest import Format, Frame, Reason, Shot, View
from ..out import OutStore
from ..recipe import Recipe
from ..stages.letterbox import Bars
from ..stages.rectify import Correction
from ..stages.reproject import views_for
from ..video import Probe, VideoError

# What a shot's check measured on its middle frame for the shot's frames, where the backend
# models it (`Disparity.rig`; sgbm: the rig's vertical misalignment and how its frames search).
Rig = tuple[float, ...]


@dataclass
class VideoAnalysis:
    """What the one decode pass over a whole video found."""

    format: Format
    shots: list[tuple[int, int]] = field(default_factory=list)
    shot_scores: dict[str, list[float | None]] = field(default_factory=dict)
    bars: Bars = field(default_factory=Bars)
    frames_decoded: int = 0


@dataclass(frozen=True)
class ShotTask:
    """Everything a worker needs to process one shot, picklable."""

    path: Path
    video_id: str
    store: OutStore  # where its files go (OUT)
    probe: Probe
    format: Format
    bars: Bars
    index: int
    start_frame: int
    end_frame: int
    view: View | None = None  # the perspective view of equirectangular eyes
    source_shot: int | None = None  # the video's shot it is a view of
    site_says_converted: bool = False  # the page it was fetched from names a conversion


def shot_tasks(path: Path, video_id: str, store: OutStore, probe: Probe, analysis: VideoAnalysis,
               recipe: Recipe, fmt: Format | None = None) -> list[ShotTask]:
    """One unit per shot, or, for equirectangular eyes, per shot and perspective view (index =
    shot x views + view). `fmt` is the video's format as overrides leave it (the analysis's by
    default)."""
    fmt = fmt or analysis.format
    views = views_for(fmt.projection, recipe.equirect, recipe.stereo_checks.working_width)
    if not views:
        return [ShotTask(path, video_id, store, probe, fmt, analysis.bars, index, start, end)
                for index, (start, end) in enumerate(analysis.shots)]
    return [ShotTask(path, video_id, store, probe, fmt, Bars(), shot * len(views) + v, start,
                     end, view, shot)
            for shot, (start, end) in enumerate(analysis.shots) for v, view in enumerate(views)]


@dataclass(frozen=True)
class ChunkTask:
    """The frames [start, stop) of an accepted shot: a work unit of its own."""

    shot: ShotTask
    bars: Bars
    start: int
    stop: int
    rig: Rig | None = None  # the misalignment the shot's check measured; None: every frame's own
    correction: Correction | None = None  # the right view's, where the shot's check applied one


@dataclass
class ChunkResult:
    start: int
    frames: list[Frame]
    checked: int  # frames whose motion was measured
    best_max_flow: float
    error: str | None = None  # the flow model's error, where it failed on a frame


CHUNK_FRAMES = 240


def frame_chunks(task: ShotTask, bars: Bars, size: int = CHUNK_FRAMES,
                 rig: Rig | None = None, correction: Correction | None = None
                 ) -> list[ChunkTask]:
    """The shot's frames in chunks of `size`, so that a long shot is shared out between the
    workers and a kill loses at most the chunks in flight. The result does not depend on it."""
    return [ChunkTask(task, bars, a, min(a + size, task.end_frame), rig, correction)
            for a in range(task.start_frame, task.end_frame, size)]


@dataclass(frozen=True)
class CheckResult:
    """A shot after its checks: rejected (final), or accepted with its frames still to write."""

    shot: Shot
    bars: Bars
    flow: dict[str, Any] | None
    rig: Rig | None = None  # the rig's misalignment measured by the checks, for its frames


@dataclass(frozen=True)
class ShotResult:
    """A finished shot's manifest entry, and the provenance of the flow backend if the worker
    that checked it had run it (None when not: every shot it saw was rejected before the
    stereo checks)."""

    shot: Shot
    flow: dict[str, Any] | None


def rejected(shot: Shot, reasons: list[Reason]) -> Shot:
    shot.status = "rejected"
    shot.reasons = reasons
    return shot


def write_error(task: ShotTask, exc: OSError) -> VideoError:
    """Decoding errors are VideoErrors already: an OSError in a unit is the output side. What
    to fix depends on where OUT is: a folder (its space, its permissions) or a store (its
    endpoint, the credentials; its writes were retried already)."""
    from ..remote import is_url

    where = exc.filename or task.store
    fix = ("check the store's endpoint and credentials (the writes were retried)"
           if is_url(str(task.store)) else "free space or fix the output folder")
    return VideoError(
        "write_error",
        f"cannot write {where}: {exc.strerror or exc}; {fix}, then rerun (failed videos are "
        "retried)",
    )
