"""The work units: a whole-video analysis pass, a shot's checks, and chunks of a shot's frames.

Each is a plain function of picklable inputs, so any executor can run it. The video unit decodes
the video once, at a small size (`analyse_video`); a shot's checks run on its middle frame
(`start_shot`); an accepted shot's frames are written in chunks (`frame_chunks`,
`process_chunk`) that seek to their own range, and `finish_shot` puts them together.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import queue
import shutil
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from . import outputs
from .flow import FlowBackend, create_backend, stereo_flows
from .flow.onnx import FlowModelError
from .manifest import (
    ContainerStereo,
    Crop,
    DisparityScale,
    EyeOrder,
    Format,
    Frame,
    Reason,
    Shot,
    View,
)
from .recipe import FlowConfig, FramesConfig, Recipe, StereoFormatConfig
from .review.thumbs import ShotThumbs, write_check_thumbnails
from .stages.brightness import check_brightness
from .stages.eye_order import Votes, decide_eye_order, occlusion_votes
from .stages.frames import is_static, robust_max_flow, static_shot_reason
from .stages.letterbox import Bars, bars_differ, detect_bars
from .stages.reproject import (
    CONTAINER_NAME,
    panorama_size,
    to_perspective,
    video_projection,
    views_for,
)
from .stages.shots import ShotSplitter
from .stages.stereo_checks import (
    Disparity,
    compute_disparity,
    disparity_of,
    stereo_metrics,
    stereo_reasons,
    texture_strength,
)
from .stages.stereo_format import (
    PACKED_LABELS,
    STEREO_LABELS,
    anaglyph_score,
    declared_label,
    detect_format,
    layout_for,
    sample_scores,
)
from .video import (
    SIDE_BY_SIDE,
    Probe,
    VideoError,
    container_stereo,
    decode_frames,
    iter_frames,
    sample_indices,
    scaled_size,
    seek_frame,
    set_decode_threads,
    split_views,
    to_rgb,
)

# The decode pass only ever shrinks frames (to 320 px views for the shot split, 960 px for the
# format samples): area averaging is the right filter for that, and on a 1080p frame it costs a
# third of swscale's default bilinear (1.1 against 3.2 ms), which the pass pays on every frame.
ANALYSIS_SCALER = "AREA"
T = TypeVar("T")

log = logging.getLogger("wsvdcurate")


@dataclass
class VideoAnalysis:
    """What the one decode pass over a whole video found."""

    format: Format
    shots: list[tuple[int, int]] = field(default_factory=list)
    shot_scores: dict[str, list[float | None]] = field(default_factory=dict)
    bars: Bars = field(default_factory=Bars)
    frames_decoded: int = 0


PROGRESS_EVERY = 100  # frames of the decode pass between two progress reports


def analyse_video(path: Path, probe: Probe, recipe: Recipe,
                  progress: Callable[[int], None] | None = None) -> VideoAnalysis:
    """Format, shots and letterbox from a single decode pass.

    A long video (`seek_min_frames`) has its format samples fetched by seeking first: one that
    is not stereo is then rejected without being decoded whole, and a stereo one is split into
    shots for its own layout only. Either way the samples are the same frames, so the result is.
    """
    fmt_cfg = recipe.stereo_format
    container = container_stereo(path)
    declared = declared_label(container, fmt_cfg)
    sample_at = sample_indices(probe.frame_count, fmt_cfg.sample_frames)
    sample_size = scaled_size(probe.width, probe.height, fmt_cfg.analysis_width)
    if probe.frame_count >= fmt_cfg.seek_min_frames:
        samples, decoded = _seek_samples(path, probe, sample_at, sample_size)
        scored = _on_cores(functools.partial(sample_scores, cfg=fmt_cfg), samples)
        fmt = detect_format(samples, probe.width, probe.height, fmt_cfg, container, scored,
                            _anaglyph_on_cores(fmt_cfg))
        if fmt.label not in STEREO_LABELS:
            return VideoAnalysis(format=fmt, frames_decoded=decoded)
        splitters, _, count = _decode_pass(path, probe, recipe, [fmt.label], [], sample_size,
                                           progress)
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
                                                     sample_size, progress, score)
            scored = _scores(scoring, samples, fmt_cfg)
        fmt = detect_format(samples, probe.width, probe.height, fmt_cfg, container, scored,
                            _anaglyph_on_cores(fmt_cfg))
        if fmt.label in STEREO_LABELS and fmt.label not in splitters:
            # The first samples said otherwise and this layout's splitter was dropped: its
            # shots from a pass of its own, as a long video's are (the result is the same).
            log.info("%s: the first format samples did not say %s; its shots take a second "
                     "decode pass", path.name, fmt.label)
            splitters, _, again = _decode_pass(path, probe, recipe, [fmt.label], [],
                                               sample_size, progress)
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
    rescored = dict(zip(waiting, _on_cores(functools.partial(sample_scores, cfg=cfg),
                                           [samples[i] for i in waiting]), strict=True))
    return [rescored[i] if i in rescored else future.result()
            for i, future in enumerate(scoring)]


def _anaglyph_on_cores(cfg: StereoFormatConfig
                       ) -> Callable[[Sequence[np.ndarray]], list[float]]:
    """How `detect_format` gets the samples' anaglyph scores: on a thread per core (about 0.3 s
    of CPU a sample, and only for a video that no packed layout makes stereo)."""
    return lambda samples: _on_cores(functools.partial(anaglyph_score, cfg=cfg), samples)


def _on_cores(work: Callable[[np.ndarray], T], samples: Sequence[np.ndarray],
              threads: int | None = None) -> list[T]:
    """`work` of each sample, on `threads` threads, by default one per core (OpenCV and numpy
    let go of the GIL)."""
    threads = min(len(samples), threads or os.cpu_count() or 1)
    if threads <= 1:
        return [work(sample) for sample in samples]
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="wsvd-samples") as pool:
        return list(pool.map(work, samples))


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
    matched at the working size in its stored order (the first view taken as the left eye)."""
    cfg = recipe.stereo_format
    declared = (fmt.container.right_first if fmt.source == "container" and fmt.container
                else None)
    votes: list[Votes] = []
    if cfg.eye_order == "auto":
        size, _, _ = working_sizes(probe, fmt, recipe.stereo_checks.working_width)
        backend = flow_backend(recipe.flow)

        def vote(sample: np.ndarray) -> Votes:
            rgb = cv2.resize(sample, size, interpolation=cv2.INTER_LINEAR)
            first, second = (np.ascontiguousarray(v) for v in split_views(rgb, fmt.label))
            disp = compute_disparity(first, second, backend,
                                     recipe.stereo_checks.lr_tolerance_px)
            return occlusion_votes(first, disp)

        # Like the decode pass, every shot waits for this: a backend that can match on several
        # threads at once matches the samples on one per core (the votes are the same).
        votes = _on_cores(vote, samples, None if getattr(backend, "THREAD_SAFE", False) else 1)
    return decide_eye_order(votes, declared, cfg)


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
    sample_at: Sequence[int], sample_size: tuple[int, int],
    progress: Callable[[int], None] | None = None,
    on_sample: Callable[[np.ndarray], None] | None = None,
) -> tuple[dict[str, ShotSplitter], list[np.ndarray], int]:
    """Shot splitters fed every frame (one per candidate layout), the samples, frames decoded
    (reported to `progress` every PROGRESS_EVERY frames). Each sample goes to `on_sample` as
    it is decoded: the format's scoring of it (ORB matching of its halves each way: about a
    quarter of a second of CPU a sample) runs beside the rest of the pass instead of after it.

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
    for index, frame in iter_frames(path, fps=probe.fps, threads=0):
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


@dataclass(frozen=True)
class ShotTask:
    """Everything a worker needs to process one shot, picklable."""

    path: Path
    video_id: str
    out_root: Path
    probe: Probe
    format: Format
    bars: Bars
    index: int
    start_frame: int
    end_frame: int
    view: View | None = None  # the perspective view of equirectangular eyes
    source_shot: int | None = None  # the video's shot it is a view of


def shot_tasks(path: Path, video_id: str, out_root: Path, probe: Probe, analysis: VideoAnalysis,
               recipe: Recipe, fmt: Format | None = None) -> list[ShotTask]:
    """One unit per shot, or, for equirectangular eyes, per shot and perspective view (index =
    shot x views + view). `fmt` is the video's format as overrides leave it (the analysis's by
    default)."""
    fmt = fmt or analysis.format
    views = views_for(fmt.projection, recipe.equirect, recipe.stereo_checks.working_width)
    if not views:
        return [ShotTask(path, video_id, out_root, probe, fmt, analysis.bars, index, start, end)
                for index, (start, end) in enumerate(analysis.shots)]
    return [ShotTask(path, video_id, out_root, probe, fmt, Bars(), shot * len(views) + v, start,
                     end, view, shot)
            for shot, (start, end) in enumerate(analysis.shots) for v, view in enumerate(views)]


def decode_size(task: ShotTask, recipe: Recipe) -> tuple[int, int]:
    """The whole frame's decode size: the working size, or for a perspective view of
    equirectangular eyes, the panorama size that view samples at its own resolution."""
    if task.view is None:
        return working_sizes(task.probe, task.format, recipe.stereo_checks.working_width)[0]
    view_w, view_h = _display_view(task.probe, task.format)
    width, height = panorama_size(task.format.projection, task.view,
                                  (round(view_w), round(view_h)))
    return (2 * width, height) if task.format.label in SIDE_BY_SIDE else (width, 2 * height)


def working_sizes(
    probe: Probe, fmt: Format, working_width: int
) -> tuple[tuple[int, int], int, int]:
    """Decode size of the whole frame, and the (width, height) of one un-squeezed view in it."""
    view_w, view_h = _display_view(probe, fmt)
    width, height = scaled_size(int(view_w), int(view_h), working_width)
    if fmt.label in SIDE_BY_SIDE:
        return (2 * width, height), width, height
    return (width, 2 * height), width, height


def _display_view(probe: Probe, fmt: Format) -> tuple[float, float]:
    """One view's size in source pixels, un-squeezed to its display aspect."""
    layout = fmt.layout
    return ((layout.view_width or probe.width) * layout.squeeze_x,
            (layout.view_height or probe.height) * layout.squeeze_y)


def disparity_scale(probe: Probe, fmt: Format, working_width: int) -> DisparityScale:
    """Source pixels per working pixel of disparity, stored (squeezed) and display (un-squeezed).

    A letterbox crop cuts the working view but does not rescale it, so the uncropped working
    width is the one that counts.
    """
    _, width, height = working_sizes(probe, fmt, working_width)
    stored = (fmt.layout.view_width or probe.width) / width
    return DisparityScale(working_width=width, working_height=height, stored_px_per_px=stored,
                          display_px_per_px=stored * fmt.layout.squeeze_x)


_BACKENDS: dict[str, FlowBackend] = {}
_TEXT: dict[int, Any] = {}  # the text detector, by its max_side
_TEXT_LOCK = threading.Lock()
_WORKER = {"threads": 1}


def set_worker_threads(threads: int) -> None:
    """The threads this worker may use: OpenCV, the FFmpeg decoder, OpenImageIO, numpy's BLAS
    and each model (onnxruntime flow, text detector), so that N workers share the cores instead
    of fighting. (Uncapped, OpenBLAS runs a spinning thread per core in every worker: the sgbm
    backend's misalignment fit made 2 workers 1.8x slower.)"""
    _WORKER["threads"] = max(1, threads)
    threadpool_limits(_WORKER["threads"])
    cv2.setNumThreads(_WORKER["threads"])
    set_decode_threads(_WORKER["threads"])
    outputs.set_threads(_WORKER["threads"])


def flow_backend(cfg: FlowConfig, threads: int | None = None) -> FlowBackend:
    """One backend per worker and configuration (models load once)."""
    key = cfg.model_dump_json()
    if key not in _BACKENDS:
        _BACKENDS[key] = create_backend(cfg.backend, threads=threads or _WORKER["threads"],
                                        **_backend_options(cfg))
    return _BACKENDS[key]


def _backend_options(cfg: FlowConfig) -> dict[str, Any]:
    """The backend's options from the recipe; DIS also takes the recipe's preset."""
    options = dict(cfg.options)
    if cfg.backend == "dis":
        options.setdefault("preset", cfg.preset)
    return options


def check_flow(cfg: FlowConfig, temporal: bool = False) -> None:
    """Build the backend once and drop it, so that a bad spec or model fails before any video
    does (raises ValueError: UnknownBackendError, FlowModelError, or bad options). A temporal
    flow must be a flow: a stereo model matches along rows only."""
    try:
        backend = create_backend(cfg.backend, threads=1, **_backend_options(cfg))
    except TypeError as exc:  # an option the backend does not take
        raise ValueError(f"flow backend {cfg.backend!r}: {exc}") from exc
    signature = getattr(backend, "signature", None)
    if temporal and signature is not None and signature.kind == "stereo":
        raise ValueError(f"{cfg.backend} is a stereo model ({signature.kind_reason}): the motion "
                         "between frames needs a flow model (two-channel output) or 'dis'")


def flow_uses_gpu(recipe: Recipe) -> bool:
    """Whether a flow of the recipe runs on a GPU: an ONNX model given an execution provider
    other than the CPU's (`[flow.options] providers`)."""
    for cfg in (recipe.flow, recipe.frames.temporal_flow):
        providers = cfg.options.get("providers") or []
        if cfg.backend.startswith("onnx:") and any(p != "CPUExecutionProvider" for p in providers):
            return True
    return False


def flow_provenance(cfg: FlowConfig) -> dict[str, Any] | None:
    """The provenance of the backend for cfg if this worker has run it, else None."""
    backend = _BACKENDS.get(cfg.model_dump_json())
    return backend.provenance() if backend is not None else None


def _text_detector(max_side: int) -> Any:
    """This worker's text detector with its model loaded, once (under a lock: it may be loading
    on `preload_text_detector`'s thread)."""
    from .stages.text import TextDetector

    with _TEXT_LOCK:
        if max_side not in _TEXT:
            detector = TextDetector(threads=_WORKER["threads"], max_side=max_side)
            detector.load()
            _TEXT[max_side] = detector
        return _TEXT[max_side]


def preload_text_detector(recipe: Recipe) -> None:
    """Load the text model on a thread of its own while the decode pass runs, where the shots'
    checks will need it (its imports and model take 3-4 s a process, which the first shot's
    check would otherwise wait for). A failure here is left to the checks, which load it again
    and report it."""
    if not recipe.text.enabled or recipe.text.max_side in _TEXT:
        return

    def load() -> None:
        try:
            _text_detector(recipe.text.max_side)
        except Exception:  # reported by the check that needs it
            log.debug("preloading the text model failed; the checks load it", exc_info=True)

    threading.Thread(target=load, name="wsvd-text-model", daemon=True).start()


def _read_frame(task: ShotTask, size: tuple[int, int], frame_number: int,
                threads: int | None = None) -> np.ndarray:
    for index, rgb in decode_frames(task.path, size, frame_number, task.probe.fps, threads):
        if index >= frame_number:
            return rgb
    raise VideoError("decode_error", f"frame {frame_number} of {task.path} cannot be reached by "
                     "decoding: the stream ends early or is damaged; re-encode it")


def _views(task: ShotTask, rgb: np.ndarray, bars: Bars) -> tuple[np.ndarray, np.ndarray]:
    left, right = split_views(rgb, task.format.label, task.format.layout.right_first)
    if task.view is not None:
        return (to_perspective(left, task.format.projection, task.view),
                to_perspective(right, task.format.projection, task.view))
    return bars.apply(left), bars.apply(right)


def crop_of(bars: Bars, fmt: Format) -> Crop | None:
    """The manifest's crop (source pixels of one view) for letterbox bars, or None."""
    if bars.is_full:
        return None
    x, y, w, h = bars.pixels(fmt.layout.view_width or 0, fmt.layout.view_height or 0)
    return Crop(x=x, y=y, width=w, height=h)


# What a shot's check measured on its middle frame for the shot's frames, where the backend
# models it (`Disparity.rig`; sgbm: the rig's vertical misalignment and how its frames search).
Rig = tuple[float, ...]


def check_shot(task: ShotTask, recipe: Recipe) -> tuple[Shot, Bars, Rig | None]:
    """The shot-level filters on the middle frame: brightness, text, stereo checks; and the
    rig's vertical misalignment measured there, where the flow backend models one (the shot's
    frames are matched on it)."""
    middle = (task.start_frame + task.end_frame - 1) // 2
    # Every frame of the shot waits for its check: the way to its middle frame (from the key
    # frame before it, a few hundred ms at 1080p) decodes on FFmpeg's own threads.
    rgb = _read_frame(task, decode_size(task, recipe), middle, threads=0)
    bars = task.bars
    own = (detect_bars([_views(task, rgb, Bars())[0]], recipe.letterbox) if task.view is None
           else Bars())
    if bars_differ(own, bars) and not own.is_full:
        bars = own
    left, right = _views(task, rgb, bars)
    shot = Shot(index=task.index, start_frame=task.start_frame, end_frame=task.end_frame,
                view=task.view, source_shot=task.source_shot,
                status="accepted", crop=crop_of(bars, task.format) if bars != task.bars else None)
    luma, reason = check_brightness(left, recipe.brightness)
    shot.metrics["middle_mean_luma"] = round(luma, 3)
    if reason is not None:
        write_check_thumbnails(ShotThumbs.of(task.out_root, task.video_id, task.index), left, None)
        return _rejected(shot, [reason]), bars, None
    if recipe.text.enabled:
        # The text model and the stereo side (matching, its checks, the shot's search span:
        # about 0.5 and 0.4 s a 1080p shot at one thread each) run side by side; a shot the text
        # rejects drops the stereo side's findings unused, as if never made.
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="wsvd-text") as text:
            coverage = text.submit(_text_reason, left, right, recipe, shot)
            stereo = _stereo_side(left, right, recipe)
            reason = coverage.result()
    else:
        stereo = _stereo_side(left, right, recipe)
    thumbs = ShotThumbs.of(task.out_root, task.video_id, task.index)
    if reason is not None or isinstance(stereo, FlowModelError):
        write_check_thumbnails(thumbs, left, None)
        failed = reason if reason is not None else flow_error_reason(stereo)
        return _rejected(shot, [failed]), bars, None
    disp, metrics, reasons, rig = stereo
    # The review page's pictures of this frame, while its disparity is in hand (a few ms).
    write_check_thumbnails(thumbs, left, disp)
    shot.metrics.update(metrics)
    return (_rejected(shot, reasons) if reasons else shot), bars, rig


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


def write_shot_pictures(task: ShotTask, recipe: Recipe, with_disparity: bool) -> None:
    """The review page's pictures of a shot checked before the checks made them: its middle
    frame decoded again, and its disparity computed again where its checks measured one."""
    middle = (task.start_frame + task.end_frame - 1) // 2
    left, right = _views(task, _read_frame(task, decode_size(task, recipe), middle), task.bars)
    disp = None
    if with_disparity:
        disp = compute_disparity(left, right, flow_backend(recipe.flow),
                                 recipe.stereo_checks.lr_tolerance_px)
    write_check_thumbnails(ShotThumbs.of(task.out_root, task.video_id, task.index), left, disp)


def _text_reason(left: np.ndarray, right: np.ndarray, recipe: Recipe, shot: Shot) -> Reason | None:
    from .stages.text import text_coverage

    cfg = recipe.text
    coverage = text_coverage(left, _text_detector(cfg.max_side))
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


def _rejected(shot: Shot, reasons: list[Reason]) -> Shot:
    shot.status = "rejected"
    shot.reasons = reasons
    return shot


def shot_dir(task: ShotTask) -> Path:
    return task.out_root / "frames" / task.video_id / f"shot_{task.index:04d}"


def start_shot(task: ShotTask, recipe: Recipe) -> tuple[Shot, Bars, Rig | None]:
    """The shot-level checks, on a clean frame folder (leftovers of an earlier recipe or a kill
    are removed first)."""
    shutil.rmtree(shot_dir(task), ignore_errors=True)
    return check_shot(task, recipe)


@dataclass(frozen=True)
class ChunkTask:
    """The frames [start, stop) of an accepted shot: a work unit of its own."""

    shot: ShotTask
    bars: Bars
    start: int
    stop: int
    rig: Rig | None = None  # the misalignment the shot's check measured; None: every frame's own


@dataclass
class ChunkResult:
    start: int
    frames: list[Frame]
    checked: int  # frames whose motion was measured
    best_max_flow: float
    error: str | None = None  # the flow model's error, where it failed on a frame


CHUNK_FRAMES = 240


def frame_chunks(task: ShotTask, bars: Bars, size: int = CHUNK_FRAMES,
                 rig: Rig | None = None) -> list[ChunkTask]:
    """The shot's frames in chunks of `size`, so that a long shot is shared out between the
    workers and a kill loses at most the chunks in flight. The result does not depend on it."""
    return [ChunkTask(task, bars, a, min(a + size, task.end_frame), rig)
            for a in range(task.start_frame, task.end_frame, size)]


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
    valid: list[Future[float]] = []  # each kept frame's valid fraction, from the writer
    with _FrameWriter(_FrameWriter.PENDING if overlap else 0) as writer:
        frames = _chunk_frames(chunk, recipe, size, motion_of)
        if overlap:
            frames = _prefetched(frames, PREFETCH_FRAMES)
        _match_frames(chunk, recipe, backend, frames, writer, result, valid)
    for frame, fraction in zip(result.frames, valid, strict=True):
        frame.valid_fraction = fraction.result()
    return result


def _match_frames(chunk: ChunkTask, recipe: Recipe, backend: FlowBackend,
                  frames: Iterator[_ChunkFrame], writer: _FrameWriter,
                  result: ChunkResult, valid: list[Future[float]]) -> None:
    task, cfg = chunk.shot, recipe.frames
    previous: _ChunkFrame | None = None
    for current in frames:
        if previous is not None and current.motion is not None:
            motion, max_flow = current.motion
            result.best_max_flow = max(result.best_max_flow, max_flow)
            result.checked += 1
            if not is_static(max_flow, cfg):
                try:
                    frame, fraction = _write_frame(
                        task, recipe, backend, shot_dir(task), previous.index, previous.left,
                        previous.right, motion, max_flow, chunk.rig, writer,
                    )
                except FlowModelError as exc:  # the shot fails (finish_shot); the run goes on
                    result.error = str(exc)
                    return
                result.frames.append(frame)
                valid.append(fraction)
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
            left, right = _views(task, to_rgb(frame, size), chunk.bars)
            small = motion_of.prepare(left)
            motion = motion_of(taken, small) if taken is not None else None
            yield _ChunkFrame(index, take, left, right, motion)
            taken = small if take else None
        # else: neither kept nor the next frame of a kept one: decoded, not converted
        follows = take


PREFETCH_FRAMES = 2  # frames decoded ahead of the matching (the memory it costs)
_END = object()


def _prefetched(items: Iterator[T], depth: int) -> Iterator[T]:
    """`items`, produced on a thread of their own up to `depth` ahead: the next frames decode
    while this one is matched (FFmpeg and swscale release the GIL). The producer's error is
    raised here, where it would have been; leaving early stops the producer."""
    ready: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(_END)
        except BaseException as exc:  # handed to the consumer, raised there
            put(_Raised(exc))
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()  # on this thread: the decoder is closed where it ran

    producer = threading.Thread(target=produce, name="wsvd-decode", daemon=True)
    producer.start()
    try:
        while (item := ready.get()) is not _END:
            if isinstance(item, _Raised):
                raise item.exc
            yield item
    finally:
        stop.set()
        producer.join()


@dataclass(frozen=True)
class _Raised:
    exc: BaseException


class _FrameWriter:
    """Writes a chunk's files on a thread of their own, so that the matching never waits on
    compression and disk: an EXR costs about as much as a DIS flow. At most `pending` writes
    wait (the frames they hold are the memory it costs), 0 to write in line; leaving the block
    waits for all of them and raises the first write's error, as writing in line would have."""

    PENDING = 4

    def __init__(self, pending: int = PENDING) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="wsvd-writer")
        self._pending: deque[Future[Any]] = deque()
        self._limit = pending

    def submit(self, write: Callable[..., T], *args: Any) -> Future[T]:
        """`write(*args)` on the writer's thread (in line if `pending` is 0): its future."""
        if self._limit <= 0:
            done: Future[T] = Future()
            done.set_result(write(*args))
            return done
        while len(self._pending) >= self._limit:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(write, *args))
        return self._pending[-1]

    def __enter__(self) -> _FrameWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)


def finish_shot(shot: Shot, chunks: Sequence[ChunkResult], recipe: Recipe) -> Shot:
    """The accepted shot with the kept frames of all its chunks, or rejected `static` (or
    `flow_error`, where the flow model failed on one of its frames)."""
    chunks = sorted(chunks, key=lambda c: c.start)
    shot = shot.model_copy(deep=True)
    failed = next((c.error for c in chunks if c.error is not None), None)
    if failed is not None:
        return _rejected(shot, [*shot.reasons, flow_error_reason(FlowModelError(failed))])
    shot.frames = [frame for c in chunks for frame in c.frames]
    checked = sum(c.checked for c in chunks)
    if not shot.frames:
        best = max((c.best_max_flow for c in chunks), default=0.0)
        # An accepted shot has no reasons but those a manual accept overruled: they stay.
        return _rejected(shot, [*shot.reasons, static_shot_reason(checked, best, recipe.frames)])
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


def rig_attributes(fmt: Format, working_width: int) -> dict[str, float]:
    """The baseline and field of view a multiview stream gives, with the focal length in working
    pixels they imply, so that depth = focal_px x baseline_mm / disparity (in mm)."""
    container = fmt.container
    if container is None or container.packing != "multiview":
        return {}
    attributes: dict[str, float] = {}
    if container.baseline_mm is not None:
        attributes["wsvd:baseline_mm"] = container.baseline_mm
    if container.hfov_deg is not None:
        attributes["wsvd:hfov_deg"] = container.hfov_deg
        attributes["wsvd:focal_px"] = working_width / 2 / math.tan(
            math.radians(container.hfov_deg) / 2)
    return attributes


def _write_frame(
    task: ShotTask, recipe: Recipe, backend: FlowBackend, shot_dir: Path, frame_number: int,
    left: np.ndarray, right: np.ndarray, motion: np.ndarray, max_flow: float, rig: Rig | None,
    writer: _FrameWriter,
) -> tuple[Frame, Future[float]]:
    """A kept frame's flows, matched here; its left-right check and files on the writer's
    thread, which gives its valid fraction (the same as `compute_disparity`'s)."""
    cfg = recipe.frames
    flow_lr, flow_rl, _ = stereo_flows(backend, left, right, rig)
    time = frame_number / task.probe.fps
    stem = shot_dir / f"{frame_number:07d}"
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
    valid = writer.submit(_write_disparity, stem.with_suffix(".exr"), flow_lr, flow_rl,
                          recipe.stereo_checks.lr_tolerance_px, attributes, cfg)
    writer.submit(outputs.write_image, stem.with_suffix(f".{cfg.image_format}"), left)
    flow_path = None
    if cfg.write_flow:
        flow_path = stem.with_name(stem.name + "_flow.exr")
        writer.submit(outputs.write_exr, flow_path, {"u": motion[..., 0], "v": motion[..., 1]},
                      attributes, cfg.exr_compression, cfg.exr_pixel_type)
    rel = task.out_root
    return Frame(
        frame=frame_number, time=round(time, 6),
        image=str(stem.with_suffix(f".{cfg.image_format}").relative_to(rel)),
        disparity=str(stem.with_suffix(".exr").relative_to(rel)),
        flow=str(flow_path.relative_to(rel)) if flow_path else None,
        max_flow=round(max_flow, 3),
    ), valid


def _write_disparity(path: Path, flow_lr: np.ndarray, flow_rl: np.ndarray, tolerance_px: float,
                     attributes: dict[str, Any], cfg: FramesConfig) -> float:
    """The disparity EXR of a frame's flows, with their left-right check; the fraction of it
    that is valid."""
    disp = disparity_of(flow_lr, flow_rl, tolerance_px)
    outputs.write_exr(path, {
        "disparity": disp.disparity, "vertical": disp.vertical,
        "valid": disp.valid.astype(np.float32),
    }, attributes, cfg.exr_compression, cfg.exr_pixel_type)
    return round(float(disp.valid.mean()), 4)
