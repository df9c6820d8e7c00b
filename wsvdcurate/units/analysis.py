"""A video's analysis: format, eye order, projection, shots and letterbox from one decode pass.

Takes the video's path and probe, the recipe and where to report how far it is (`video_unit`);
returns a `VideoAnalysis` (the format: label, layout, eye order, scores; the shots as frame
ranges with their detector scores; the letterbox bars), or a `VideoError`.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..flow.onnx import FlowModelError
from ..manifest import (
    ContainerStereo,
    EyeOrder,
    Format,
)
from ..out import OutStore
from ..recipe import FlowConfig, Recipe, StereoFormatConfig
from ..stages.eye_order import Votes, decide_eye_order, occlusion_votes
from ..stages.letterbox import detect_bars
from ..stages.reproject import (
    CONTAINER_NAME,
    video_projection,
)
from ..stages.shots import ShotSplitter
from ..stages.stereo_checks import (
    compute_disparity,
)
from ..stages.stereo_format import (
    PACKED_LABELS,
    STEREO_LABELS,
    anaglyph_score,
    declared_label,
    detect_format,
    layout_for,
    sample_scores,
)
from ..video import (
    Probe,
    VideoError,
    container_stereo,
    iter_frames,
    sample_indices,
    scaled_size,
    seek_frame,
    split_views,
    to_rgb,
)
from .geometry import working_sizes
from .tasks import VideoAnalysis
from .threads import on_cores
from .worker import flow_backend, preload_text_detector

# The decode pass only ever shrinks frames (to 320 px views for the shot split, 960 px for the
# format samples): area averaging is the right filter for that, and on a 1080p frame it costs a
# third of swscale's default bilinear (1.1 against 3.2 ms), which the pass pays on every frame.
ANALYSIS_SCALER = "AREA"
log = logging.getLogger("wsvdcurate")
PROGRESS_EVERY = 100  # frames of the decode pass between two progress reports


def video_unit(path: Path, info: Probe, recipe: Recipe, progress: Progress | None = None,
               frames: range | None = None) -> VideoAnalysis | VideoError:
    """The unit an executor runs for one video: the decode pass over `frames` (a clip's;
    None: all of them), reporting how far it is."""
    preload_text_detector(recipe)  # the shots' checks need it next
    try:
        return analyse_video(path, info, recipe, progress, frames)
    except VideoError as exc:
        return exc
    except FlowModelError as exc:  # in the eye-order vote, which matches sampled frames
        return VideoError("flow_error", f"the flow model failed on {path.name}'s sampled "
                          f"frames: {exc}")
    except OSError as exc:  # the file went away or became unreadable mid-run
        return VideoError("unreadable", f"cannot read {path} any more: {exc}; check it and rerun")


@dataclass(frozen=True)
class Progress:
    """Where a decode pass in flight reports its frame count: a cache entry of its video's, for
    the run to read now and then (a long video's pass takes minutes, and its shots wait)."""

    store: OutStore
    video_id: str

    @property
    def key(self) -> str:
        return self.store.progress_key(self.video_id)

    def __call__(self, frames: int) -> None:
        with contextlib.suppress(OSError):  # only a progress report
            self.store.write_bytes(self.key, str(frames).encode())

    def read(self) -> int | None:
        try:
            return int(self.store.read_text(self.key))
        except (OSError, ValueError):
            return None

    def clear(self) -> None:
        self.store.remove(self.key)


def analyse_video(path: Path, probe: Probe, recipe: Recipe,
                  progress: Callable[[int], None] | None = None,
                  frames: range | None = None) -> VideoAnalysis:
    """Format, shots and letterbox from a single decode pass over `frames` (a clip's range of
    the file: its samples, shots and bars come from those frames alone; None: all of them).

    A long video (`seek_min_frames`) has its format samples fetched by seeking first: one that
    is not stereo is then rejected without being decoded whole, and a stereo one is split into
    shots for its own layout only. Either way the samples are the same frames, so the result is.
    """
    fmt_cfg = recipe.stereo_format
    span = range(probe.frame_count) if frames is None else frames
    container = container_stereo(path)
    declared = declared_label(container, fmt_cfg)
    sample_at = [span.start + i for i in sample_indices(len(span), fmt_cfg.sample_frames)]
    sample_size = scaled_size(probe.width, probe.height, fmt_cfg.analysis_width)
    if len(span) >= fmt_cfg.seek_min_frames:
        samples, decoded = _seek_samples(path, probe, sample_at, sample_size)
        scored = on_cores(functools.partial(sample_scores, cfg=fmt_cfg), samples)
        fmt = detect_format(samples, probe.width, probe.height, fmt_cfg, container, scored,
                            _anaglyph_on_cores(fmt_cfg))
        if fmt.label not in STEREO_LABELS:
            return VideoAnalysis(format=fmt, frames_decoded=decoded)
        splitters, _, count = _decode_pass(path, probe, recipe, [fmt.label], [], sample_size,
                                           frames, progress)
        count += decoded
    else:
        narrowing = _LayoutNarrowing(_candidate_layouts(container, declared), fmt_cfg,
                                     settled=declared is not None)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="wsvd-format") as scorer:
            scoring: list[Future[dict[str, float]]] = []

            def score(sample: np.ndarray) -> None:
                future = scorer.submit(sample_scores, sample, fmt_cfg)
                future.add_done_callback(functools.partial(narrowing.scored, len(scoring)))
                scoring.append(future)

            splitters, samples, count = _decode_pass(path, probe, recipe, narrowing, sample_at,
                                                     sample_size, frames, progress, score)
            scored = _scores(scoring, samples, fmt_cfg)
        fmt = detect_format(samples, probe.width, probe.height, fmt_cfg, container, scored,
                            _anaglyph_on_cores(fmt_cfg))
        if fmt.label in STEREO_LABELS and fmt.label not in splitters:
            # The first samples said otherwise and this layout's splitter was dropped: its
            # shots from a pass of its own, as a long video's are (the result is the same).
            log.info("%s: the first format samples did not say %s; its shots take a second "
                     "decode pass", path.name, fmt.label)
            splitters, _, again = _decode_pass(path, probe, recipe, [fmt.label], [],
                                               sample_size, frames, progress)
            count += again
    analysis = VideoAnalysis(format=fmt, frames_decoded=count)
    if fmt.label in STEREO_LABELS:
        _set_projection(path, probe, fmt, fmt_cfg)
        fmt.eye_order = _eye_order(samples, probe, fmt, recipe)
        fmt.layout.right_first = fmt.eye_order.right_first
        splitter = splitters[fmt.label]
        analysis.shots = splitter.finish()
        analysis.shot_scores = splitter.scores()
        if fmt.projection == "perspective":  # a panorama has no letterbox
            lefts = [split_views(s, fmt.label, fmt.layout.right_first)[0] for s in samples]
            analysis.bars = detect_bars(lefts, recipe.letterbox)
    return analysis


def _scores(scoring: list[Future[dict[str, float]]], samples: Sequence[np.ndarray],
            cfg: StereoFormatConfig) -> list[dict[str, float]]:
    """The samples' layout scores once the decode pass is over. While it decodes, one thread
    scores them as they come; those it has not started by the end are scored on a thread per
    core: a short video's decoding ends long before 8 samples' scoring (about 0.2 s of CPU
    each) would on one thread, and every shot of the video waits for this."""
    waiting = [i for i, future in enumerate(scoring) if future.cancel()]
    rescored = dict(zip(waiting, on_cores(functools.partial(sample_scores, cfg=cfg),
                                           [samples[i] for i in waiting]), strict=True))
    return [rescored[i] if i in rescored else future.result()
            for i, future in enumerate(scoring)]


def _anaglyph_on_cores(cfg: StereoFormatConfig
                       ) -> Callable[[Sequence[np.ndarray]], list[float]]:
    """How `detect_format` gets the samples' anaglyph scores: on a thread per core (about 0.3 s
    of CPU a sample, and only for a video that no packed layout makes stereo)."""
    return lambda samples: on_cores(functools.partial(anaglyph_score, cfg=cfg), samples)


def _set_projection(path: Path, probe: Probe, fmt: Format, cfg: StereoFormatConfig) -> None:
    """Each eye's projection; an equirectangular one fixes the eye's display aspect, declared
    or not."""
    fmt.projection, fmt.projection_source = video_projection(path, fmt.container, cfg)
    if fmt.projection != "perspective":
        declared = fmt.container or ContainerStereo()
        spherical = declared.model_copy(update={"projection": CONTAINER_NAME[fmt.projection]})
        fmt.layout = layout_for(fmt.label, probe.width, probe.height, cfg, spherical)


def _eye_order(samples: Sequence[np.ndarray], probe: Probe, fmt: Format,
               recipe: Recipe) -> EyeOrder:
    """The eye order from the container, the recipe or the samples' occlusion strips, each sample
    matched at the working size in its stored order (the first view taken as the left eye), by
    the built-in matcher unless the recipe asks for the [flow] backend (`eye_order_flow`)."""
    cfg = recipe.stereo_format
    declared = (fmt.container.right_first if fmt.source == "container" and fmt.container
                else None)
    votes: list[Votes] = []
    matcher = None
    if cfg.eye_order == "auto":
        size, _, _ = working_sizes(probe, fmt, recipe.stereo_checks.working_width)
        flow = eye_order_flow(recipe)
        backend, matcher = flow_backend(flow), flow.backend

        def vote(sample: np.ndarray) -> Votes:
            rgb = cv2.resize(sample, size, interpolation=cv2.INTER_LINEAR)
            first, second = (np.ascontiguousarray(v) for v in split_views(rgb, fmt.label))
            disp = compute_disparity(first, second, backend,
                                     recipe.stereo_checks.lr_tolerance_px)
            return occlusion_votes(first, disp)

        # Like the decode pass, every shot waits for this: a backend that can match on several
        # threads at once matches the samples on one per core (the votes are the same).
        votes = on_cores(vote, samples, None if getattr(backend, "THREAD_SAFE", False) else 1)
    return decide_eye_order(votes, declared, cfg).model_copy(update={"matcher": matcher})


def eye_order_flow(recipe: Recipe) -> FlowConfig:
    """What matches the samples for the eye-order vote: the [flow] backend where it is the
    built-in matcher (sgbm) or the recipe asks for it (`eye_order_matcher = "flow"`), else the
    built-in one at its defaults. The order is the video's, and the vote needs occlusions to
    show: a stereo network that smooths them over scored a swapped clip -0.06, where sgbm
    scored it -0.18 (the decision needs 0.15)."""
    builtin = Recipe().flow
    if (recipe.stereo_format.eye_order_matcher == "flow"
            or recipe.flow.backend == builtin.backend):
        return recipe.flow
    return builtin


def _candidate_layouts(container: ContainerStereo | None, declared: str | None
                       ) -> tuple[str, ...]:
    """The layouts whose shots the decode pass may need: a declared one is the one; a stream
    whose second view does not decode (H.264 MVC's base view) is labelled mono whatever it
    shows, so it needs none."""
    if declared:
        return (declared,)
    if container is not None and container.packing == "h264_mvc":
        return ()
    return PACKED_LABELS


class _LayoutNarrowing:
    """The layouts the decode pass still splits into shots, narrowed as its format samples are
    scored: a layout that has lost two samples in a row to one that won them is dropped (the
    other's splitter goes on alone), and so are all of them once the first three samples are
    stereo in neither layout (a mono video needs no shots). The format is still decided from
    every sample; where it comes out a layout whose splitter was dropped, that layout's shots
    take a second pass (`analyse_video`), so what the pass finds never depends on this, only
    what it costs: on the 20 s bench clip, one splitter instead of two for all but its first
    tenth. `settled`: the layouts are known (declared), nothing is dropped.
    """

    CLEAR_WINS = 2  # samples in a row that one layout wins and the other loses
    MONO_SAMPLES = 3  # first samples stereo in neither layout: the pass splits none

    def __init__(self, labels: Sequence[str], cfg: StereoFormatConfig, settled: bool = False
                 ) -> None:
        self.labels = tuple(labels)  # replaced whole, never changed in place: read lock-free
        self.threshold, self.settled = cfg.min_stereo_score, settled
        self.seen: list[dict[str, float]] = []  # the first samples' scores, in sample order
        self._early: dict[int, dict[str, float]] = {}  # scored before a sample ahead of them
        self._lock = threading.Lock()

    def scored(self, index: int, future: Future[dict[str, float]]) -> None:
        """Sample `index`'s scores are in (on a scoring thread). They are weighed in sample
        order: one scored before an earlier sample waits for it."""
        if self.settled or future.cancelled() or future.exception() is not None:
            return  # a failed scoring raises where its result is read; nothing passes it here
        with self._lock:
            self._early[index] = future.result()
            while len(self.seen) in self._early:
                self.seen.append(self._early.pop(len(self.seen)))
                self._narrow()

    def _narrow(self) -> None:
        stereo = [{k for k in PACKED_LABELS if s[k] >= self.threshold} for s in self.seen]
        if len(stereo) >= self.MONO_SAMPLES and not any(stereo):
            self.labels = ()
            return
        recent = stereo[-self.CLEAR_WINS:]
        if len(recent) == self.CLEAR_WINS and all(len(won) == 1 for won in recent) and all(
                won == recent[0] for won in recent):
            self.labels = tuple(k for k in self.labels if k in recent[0])


def _decode_pass(
    path: Path, probe: Probe, recipe: Recipe, labels: Sequence[str] | _LayoutNarrowing,
    sample_at: Sequence[int], sample_size: tuple[int, int], frames: range | None,
    progress: Callable[[int], None] | None = None,
    on_sample: Callable[[np.ndarray], None] | None = None,
) -> tuple[dict[str, ShotSplitter], list[np.ndarray], int]:
    """Shot splitters fed every frame of `frames` (a clip's; None: all of them), one per
    candidate layout, the samples, frames decoded (reported to `progress` every PROGRESS_EVERY
    frames). Each sample goes to `on_sample` as it is decoded: the format's scoring of it (ORB
    matching of its halves each way: about a quarter of a second of CPU a sample) runs beside
    the rest of the pass instead of after it.

    While the layout is unknown the left view is split both ways as we go and the caller keeps
    the splitter of the layout that wins: one pass, memory independent of the length. With a
    `_LayoutNarrowing`, a layout it drops stops being split, and its splitter is not returned:
    only a splitter fed every frame is.
    """
    shots_cfg = recipe.shots
    small = scaled_size(probe.width, probe.height, 2 * shots_cfg.analysis_width)
    narrowing = labels if isinstance(labels, _LayoutNarrowing) else None
    splitters = {label: ShotSplitter(shots_cfg, probe.fps)
                 for label in (narrowing.labels if narrowing else labels)}
    wanted = set(sample_at)
    samples: list[np.ndarray] = []
    last: Any = None
    count = 0
    # Every shot of the video waits for this pass, so it decodes with FFmpeg's own thread count
    # (one per core) rather than this worker's share: decoder threads sleep when not needed.
    first, stop = (0, None) if frames is None else (frames.start, frames.stop)
    for index, frame in iter_frames(path, first, fps=probe.fps, threads=0):
        if stop is not None and index >= stop:
            break
        if narrowing is not None and len(narrowing.labels) < len(splitters):
            live = narrowing.labels
            splitters = {label: s for label, s in splitters.items() if label in live}
        if splitters:
            rgb = to_rgb(frame, small, ANALYSIS_SCALER)
            for label, splitter in splitters.items():
                splitter.feed(index, split_views(rgb, label)[0])
        if index in wanted:
            samples.append(to_rgb(frame, sample_size, ANALYSIS_SCALER))
            if on_sample is not None:
                on_sample(samples[-1])
        last, count = frame, count + 1
        if progress is not None and count % PROGRESS_EVERY == 0:
            progress(count)
    if last is not None and len(samples) < len(wanted):  # the stream was shorter than probed
        samples.append(to_rgb(last, sample_size, ANALYSIS_SCALER))
        if on_sample is not None:
            on_sample(samples[-1])
    return splitters, samples, count


def _seek_samples(
    path: Path, probe: Probe, sample_at: Sequence[int], size: tuple[int, int]
) -> tuple[list[np.ndarray], int]:
    """The frames at sample_at, by seeking (as the decode pass would sample them), and the
    number of frames decoded to get them."""
    samples: list[np.ndarray] = []
    decoded, ended = 0, False
    for target in sample_at:
        frame, index, cost = seek_frame(path, target, probe.fps)
        decoded += cost
        if frame is None or (index < target and ended):
            continue
        ended = index < target  # the stream is shorter than probed: its last frame, once
        samples.append(to_rgb(frame, size, ANALYSIS_SCALER))
    return samples, decoded
