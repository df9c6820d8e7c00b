"""`wsvdcurate review OUT`: the pictures a run did not make yet, then the page.

A shot checked by this version has its middle-frame pictures already (its check made them). One
checked before has them made here: from a kept frame's image and EXR when the middle frame was
kept (no flow run), else by decoding the middle frame again (and running the disparity flow
again only where its checks measured one). An accepted shot's strip is made from its kept
frames' images, again when they changed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2

from ..manifest import Manifest, Shot
from ..out import OutStore, open_out
from ..recipe import Recipe
from ..remote import video_source
from ..stages.letterbox import Bars
from ..stages.stereo_checks import Disparity
from ..tables import Tables
from ..units.check import write_shot_pictures
from ..units.tasks import ShotTask
from ..video import VideoError, probe
from .page import write_page
from .select import EVERY_SHOT, Selection
from .thumbs import ShotThumbs, write_check_thumbnails, write_strip

log = logging.getLogger("wsvdcurate")


@dataclass
class ReviewStats:
    shots: int = 0
    pictures_from_frames: int = 0  # middle frame kept: read back, no flow
    pictures_decoded: int = 0
    pictures_missing: int = 0  # the video cannot be read any more
    strips: int = 0


def _bars(m: Manifest, shot: Shot) -> Bars:
    crop, layout = shot.crop or m.crop, m.format.layout if m.format else None
    if crop is None or layout is None or not layout.view_width or not layout.view_height:
        return Bars()
    w, h = layout.view_width, layout.view_height
    return Bars(crop.x / w, crop.y / h, (crop.x + crop.width) / w, (crop.y + crop.height) / h)


def _from_kept_frame(out: OutStore, m: Manifest, shot: Shot, thumbs: ShotThumbs) -> bool:
    """The pictures from the middle frame's own image and EXR, when it was kept."""
    middle = (shot.start_frame + shot.end_frame - 1) // 2
    kept = next((f for f in shot.frames if f.frame == middle), None)
    if kept is None:
        return False
    left = out.read_image(kept.image)
    try:
        channels, _ = out.read_exr(kept.disparity)
    except OSError:
        return False
    if left is None:
        return False
    valid = channels["valid"] > 0.5
    disp = Disparity(channels["disparity"], channels["vertical"], valid, valid)
    write_check_thumbnails(thumbs, cv2.cvtColor(left, cv2.COLOR_BGR2RGB), disp, valid)
    return True


def _decoded(out: OutStore, m: Manifest, shots: list[Shot], stats: ReviewStats) -> None:
    """The pictures of these shots from the video, decoded again."""
    try:
        source = video_source(m.video.path, getattr(out, "options", None))
        info = probe(source)
        recipe = Recipe.model_validate(m.recipe)
    except (VideoError, ValueError) as exc:
        log.warning("%s: no pictures for %d shots (%s)", m.video.path, len(shots), exc)
        stats.pictures_missing += len(shots)
        return
    assert m.format is not None
    for shot in shots:
        task = ShotTask(source, m.video.id, out, info, m.format, _bars(m, shot),
                        shot.index, shot.start_frame, shot.end_frame, shot.view, shot.source_shot)
        try:
            write_shot_pictures(task, recipe, shot)
            stats.pictures_decoded += 1
        except VideoError as exc:
            log.warning("%s shot %d: no pictures (%s)", m.video.path, shot.index, exc)
            stats.pictures_missing += 1


def _strip(out: OutStore, images: list[str], thumbs: ShotThumbs, stats: ReviewStats) -> None:
    """The strip of an accepted shot's kept frames (`images`), made again when they changed."""
    if not images:
        out.remove(thumbs.strip)
        return
    newest = max((out.modified_ns(key) or 0 for key in images), default=0)
    made = out.modified_ns(thumbs.strip)
    if made is not None and made >= newest:
        return
    if write_strip(thumbs, images):
        stats.strips += 1


def video_pictures(out: OutStore, m: Manifest, indices: set[int], stats: ReviewStats) -> None:
    """The missing middle-frame pictures of these shots of one video."""
    to_decode = []
    for shot in (s for s in m.shots if s.index in indices):
        thumbs = ShotThumbs.of(out, m.video.id, shot.index)
        if _from_kept_frame(out, m, shot, thumbs):
            stats.pictures_from_frames += 1
        else:
            to_decode.append(shot)
    if to_decode:
        _decoded(out, m, to_decode, stats)


def build_review(out: OutStore | Path, selection: Selection = EVERY_SHOT
                 ) -> tuple[Path | str, ReviewStats]:
    """Make what pictures are missing and write OUT/review/index.html, from OUT's tables (a
    video's manifest is read only where its shots lack pictures); with a `selection`, for its
    shots only, and the page holds only them."""
    out = open_out(out)
    tables = Tables(out)
    stats = ReviewStats()
    selected = selection.shots(tables)
    images: dict[tuple[str, int], list[str]] = {}
    for batch in tables.batches("frames", ["video_id", "shot", "image"]):
        for video_id, shot, image in zip(*(c.to_pylist() for c in batch.columns), strict=True):
            images.setdefault((video_id, shot), []).append(image)
    missing: dict[str, set[int]] = {}
    for batch in tables.batches("shots", ["video_id", "shot"]):
        for video_id, shot in zip(*(c.to_pylist() for c in batch.columns), strict=True):
            if selected is not None and (video_id, shot) not in selected:
                continue
            stats.shots += 1
            thumbs = ShotThumbs.of(out, video_id, shot)
            if not thumbs.has(thumbs.left):
                missing.setdefault(video_id, set()).add(shot)
            _strip(out, images.get((video_id, shot), []), thumbs, stats)
    for video_id, indices in missing.items():
        try:
            manifest = out.read_manifest(video_id)
        except (OSError, ValueError) as exc:
            log.warning("%s: no pictures for %d shots (its manifest: %s)", video_id,
                        len(indices), exc)
            stats.pictures_missing += len(indices)
            continue
        video_pictures(out, manifest, indices, stats)
    return write_page(out, tables, selected, selection.describe()), stats
