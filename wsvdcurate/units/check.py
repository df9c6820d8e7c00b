"""A shot's checks, on its middle frame: brightness, text and the stereo checks (the paper's
vertical disparity, disparity range and left-right consistency).

Takes a `ShotTask` and the recipe (`check_unit`); returns a `CheckResult`: the shot rejected
with its reasons, or accepted with the letterbox bars and the rig its frames are matched on, or
a `VideoError`. Writes the review page's pictures of the middle frame (OUT/review/thumbs).
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from ..flow.onnx import FlowModelError
from ..manifest import (
    Reason,
    Shot,
)
from ..recipe import Recipe
from ..review.origin_picture import write_evidence_picture
from ..review.thumbs import ShotThumbs, write_check_thumbnails
from ..stages.brightness import check_brightness
from ..stages.letterbox import Bars, bars_differ, detect_bars
from ..stages.origin import converted_reason, judge_origin
from ..stages.rectify import Correction, misaligned_reason, rectify_shot
from ..stages.stereo_checks import (
    Disparity,
    compute_disparity,
    stereo_metrics,
    stereo_reasons,
    texture_strength,
)
from ..video import VideoError, frames_to, to_rgb
from .geometry import crop_of, decode_size, views
from .tasks import CheckResult, Rig, ShotTask, rejected, write_error
from .worker import flow_backend, flow_provenance, text_detector


def read_frame(task: ShotTask, size: tuple[int, int], frame_number: int,
                threads: int | None = None) -> np.ndarray:
    return read_frames(task, size, frame_number, 1, threads)[-1]


_MIN_SAMPLE_GAP = 5  # frames between the sampled frames of a shot, at least


def read_frames(task: ShotTask, size: tuple[int, int], frame_number: int, count: int,
                threads: int | None = None) -> list[np.ndarray]:
    """The frame `frame_number` (last) and up to count - 1 frames of the shot decoded on the way
    to it from the key frame before it, spread over that stretch: a shot's sampled frames at
    the cost of the one (only the kept ones are converted)."""
    gap = max(_MIN_SAMPLE_GAP, (frame_number - task.start_frame) // max(count, 1))
    before: deque[np.ndarray] = deque(maxlen=count - 1)
    last = -gap
    for index, frame in frames_to(task.path, frame_number, task.probe.fps, threads):
        if index >= frame_number:
            return [*before, to_rgb(frame, size)]
        if count > 1 and index >= task.start_frame and index - last >= gap:
            before.append(to_rgb(frame, size))
            last = index
    raise VideoError("decode_error", f"frame {frame_number} of {task.path} cannot be reached by "
                     "decoding: the stream ends early or is damaged; re-encode it")


def check_shot(task: ShotTask, recipe: Recipe) -> tuple[Shot, Bars, Rig | None]:
    """The shot-level filters on the middle frame: brightness, text, stereo checks; and the
    rig's vertical misalignment measured there, where the flow backend models one (the shot's
    frames are matched on it)."""
    middle = (task.start_frame + task.end_frame - 1) // 2
    # Every frame of the shot waits for its check: the way to its middle frame (from the key
    # frame before it, a few hundred ms at 1080p) decodes on FFmpeg's own threads.
    sampled = read_frames(task, decode_size(task, recipe), middle,
                          recipe.rectify.sample_frames if recipe.rectify.enabled else 1,
                          threads=0)
    rgb = sampled[-1]
    bars = task.bars
    own = (detect_bars([views(task, rgb, Bars())[0]], recipe.letterbox) if task.view is None
           else Bars())
    if bars_differ(own, bars) and not own.is_full:
        bars = own
    left, right = views(task, rgb, bars)
    shot = Shot(index=task.index, start_frame=task.start_frame, end_frame=task.end_frame,
                view=task.view, source_shot=task.source_shot,
                status="accepted", crop=crop_of(bars, task.format) if bars != task.bars else None)
    luma, reason = check_brightness(left, recipe.brightness)
    shot.metrics["middle_mean_luma"] = round(luma, 3)
    if reason is None and recipe.rectify.enabled:
        reason = _rectify(task, sampled, (left, right), bars, recipe, shot)
        correction = Correction.of(shot.rectification)
        if correction is not None:
            right = correction.apply(right)
    if reason is not None:
        write_check_thumbnails(ShotThumbs.of(task.store, task.video_id, task.index), left, None)
        return rejected(shot, [reason]), bars, None
    if recipe.text.enabled:
        # The text model and the stereo side (matching, its checks, the shot's search span:
        # about 0.5 and 0.4 s a 1080p shot at one thread each) run side by side; a shot the text
        # rejects keeps the stereo side's metrics, not its reasons.
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="wsvd-text") as text:
            coverage = text.submit(_text_reason, left, right, recipe, shot)
            stereo = _stereo_side(left, right, recipe)
            reason = coverage.result()
    else:
        stereo = _stereo_side(left, right, recipe)
    thumbs = ShotThumbs.of(task.store, task.video_id, task.index)
    if reason is not None or isinstance(stereo, FlowModelError):
        write_check_thumbnails(thumbs, left, None)
        failed = reason if reason is not None else flow_error_reason(stereo)
        if not isinstance(stereo, FlowModelError):
            # Measured, so kept: `inspect --what-if` of a text threshold needs them
            shot.metrics.update(stereo[1])
        return rejected(shot, [failed]), bars, None
    disp, metrics, reasons, rig = stereo
    # The review page's pictures of this frame, while its disparity is in hand (a few ms).
    write_check_thumbnails(thumbs, left, disp, disp.supervision(recipe.frames.valid))
    shot.metrics.update(metrics)
    if recipe.origin.enabled:
        # Once a shot, on the views and disparity in hand (about 50-150 ms at 640 px); judged
        # on a shot the stereo checks reject too, as `--what-if` of their thresholds needs it
        shot.origin = judge_origin(left, right, disp, recipe.origin, shot.rectification,
                                   task.site_says_converted)
        decides = shot.origin.label == "converted" and not reasons  # rejects, or flags
        reason = converted_reason(shot.origin, recipe.origin)
        if reason is not None and decides:
            reasons = [reason]
        if decides:  # the review page's picture of the evidence
            write_evidence_picture(task.store, thumbs.origin, left, right, disp)
        elif thumbs.has(thumbs.origin):  # an earlier recipe's verdict
            task.store.remove(thumbs.origin)
    return (rejected(shot, reasons) if reasons else shot), bars, rig


def _rectify(task: ShotTask, sampled: list[np.ndarray], middle: tuple[np.ndarray, np.ndarray],
             bars: Bars, recipe: Recipe, shot: Shot) -> Reason | None:
    """The shot's rectification from its sampled frames (the middle one's views given), recorded
    on the shot; a `misaligned` reason where it is beyond the recipe's limits."""
    pairs = [views(task, rgb, bars) for rgb in sampled[:-1]] + [middle]
    grey = [tuple(cv2.cvtColor(view, cv2.COLOR_RGB2GRAY) for view in pair) for pair in pairs]
    shot.rectification, metrics = rectify_shot(grey, recipe.rectify)
    shot.metrics.update(metrics)
    return misaligned_reason(metrics, recipe.rectify)


def _stereo_side(left: np.ndarray, right: np.ndarray, recipe: Recipe
                 ) -> tuple[Disparity, dict[str, float], list[Reason], Rig | None] | FlowModelError:
    """The check's disparity of the middle frame, its stereo metrics and reasons, and the rig
    its frames are matched on (where the backend models one, and the shot passes); or the flow
    model's error on it."""
    backend, cfg = flow_backend(recipe.flow), recipe.stereo_checks
    try:
        disp = compute_disparity(left, right, backend, cfg.lr_tolerance_px)
    except FlowModelError as exc:
        return exc
    metrics = stereo_metrics(disp, cfg, texture_strength(left))
    if disp.rig is not None:
        metrics["misalignment_px"] = round(float(np.abs(disp.vertical).max()), 3)
    reasons = stereo_reasons(metrics, cfg)
    rig = disp.rig
    for_shot = getattr(backend, "rig_for_shot", None)  # sgbm: how the shot's frames search
    if rig is not None and for_shot is not None and not reasons:
        rig = for_shot(left, right, rig)
        if len(rig) > 6:
            metrics["span_search"] = rig[6]
    return disp, metrics, reasons, rig


def write_shot_pictures(task: ShotTask, recipe: Recipe, shot: Shot) -> None:
    """The review page's pictures of a shot checked before the checks made them: its middle
    frame decoded again, its right view corrected as its check did, and its disparity computed
    again where its checks measured one."""
    middle = (task.start_frame + task.end_frame - 1) // 2
    left, right = views(task, read_frame(task, decode_size(task, recipe), middle), task.bars,
                        Correction.of(shot.rectification))
    with_disparity = "lr_fraction" in shot.metrics
    disp = None
    if with_disparity:
        disp = compute_disparity(left, right, flow_backend(recipe.flow),
                                 recipe.stereo_checks.lr_tolerance_px)
    write_check_thumbnails(ShotThumbs.of(task.store, task.video_id, task.index), left, disp,
                           disp.supervision(recipe.frames.valid) if disp is not None else None)


def _text_reason(left: np.ndarray, right: np.ndarray, recipe: Recipe, shot: Shot) -> Reason | None:
    from ..stages.text import text_coverage

    cfg = recipe.text
    coverage = text_coverage(left, text_detector(cfg.max_side))
    shot.metrics["text_coverage"] = round(coverage, 4)
    if coverage <= cfg.max_coverage:
        return None
    return Reason(
        code="text", stage="text", value=round(coverage, 4), threshold=cfg.max_coverage,
        message=f"text covers {coverage:.1%} of the middle frame (limit {cfg.max_coverage:.0%}):"
        " a title card",
    )


def flow_error_reason(exc: FlowModelError) -> Reason:
    """A flow model that failed on a shot's views fails that shot, not the run: the model's
    error, with what to change, is the reason."""
    return Reason(code="flow_error", stage="stereo_checks",
                  message=f"the flow model failed on this shot's views: {exc}")



def start_shot(task: ShotTask, recipe: Recipe) -> tuple[Shot, Bars, Rig | None]:
    """The shot-level checks, on a clean frame folder (leftovers of an earlier recipe or a kill
    are removed first)."""
    task.store.remove_tree(task.store.shot_key(task.video_id, task.index))
    return check_shot(task, recipe)


def check_unit(task: ShotTask, recipe: Recipe) -> CheckResult | VideoError:
    """The unit an executor runs for one shot."""
    try:
        shot, bars, rig = start_shot(task, recipe)
    except VideoError as exc:
        return exc
    except OSError as exc:
        return write_error(task, exc)
    return CheckResult(shot, bars, flow_provenance(recipe.flow), rig)
