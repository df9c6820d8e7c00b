"""Shot boundaries from PySceneDetect's detectors, fed the frames of the analysis pass.

The paper splits on histogram differences (PySceneDetect). Hard cuts come from the configured
detector; black stretches (fades to black and back) from two threshold detectors, one cutting
where the picture goes black and one where it comes back. `shot_ranges` then makes the shots:

- a black stretch of at least `min_scene_len` frames is a shot of its own (which the brightness
  filter then rejects) instead of bleeding into its neighbours; a shorter one is a dip between
  two shots, cut once in its middle (where PySceneDetect's ThresholdDetector puts a fade's cut);
- no shot is shorter than `min_scene_len` unless the whole video is. A shorter one is merged
  into a neighbour by dropping the weaker of its two boundaries: a hard cut before a dip's cut
  before a long black stretch's end (the video's own ends are never dropped); between equals the
  later one goes, as PySceneDetect's `min_scene_len` drops a cut that comes too soon.

A hard cut close to a fade is the histogram detector firing on the fade's luma ramp (on
pyscenedetect's testvideo.mp4 and fades.mp4), so the fade's threshold crossing wins.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np
from scenedetect import FrameTimecode, SceneDetector, StatsManager
from scenedetect.detectors import (
    AdaptiveDetector,
    ContentDetector,
    HashDetector,
    HistogramDetector,
    ThresholdDetector,
)

from ..recipe import ShotsConfig

_DETECTORS: dict[str, type[SceneDetector]] = {
    "histogram": HistogramDetector,
    "content": ContentDetector,
    "adaptive": AdaptiveDetector,
    "hash": HashDetector,
}
_AVERAGE_KEY = ThresholdDetector.THRESHOLD_VALUE_KEY
_FADE_OUT, _FADE_IN = -1.0, 1.0  # ThresholdDetector.fade_bias: cut at the first / last black frame

# How hard a boundary is to drop when it makes a shot too short (higher: kept).
_HARD_CUT, _DIP, _BLACK_EDGE, _VIDEO_EDGE = 0, 1, 2, 3


def _make_detector(cfg: ShotsConfig) -> SceneDetector:
    kwargs: dict[str, float | int] = {"min_scene_len": cfg.min_scene_len}
    if cfg.threshold is not None:
        kwargs["threshold"] = cfg.threshold
    return _DETECTORS[cfg.detector](**kwargs)


def shot_ranges(first: int, end: int, hard_cuts: Iterable[int],
                black: Iterable[tuple[int, int]], min_len: int) -> list[tuple[int, int]]:
    """[start, stop) shots of the frames first..end-1 from hard cuts and black stretches
    [start, stop), by the rule in this module's docstring."""
    if end <= first:
        return []
    rank = _boundaries(first, end, hard_cuts, black, min_len)
    bounds = sorted(rank)
    while len(bounds) > 2:
        lengths = [b - a for a, b in itertools.pairwise(bounds)]
        shortest = min(range(len(lengths)), key=lengths.__getitem__)
        if lengths[shortest] >= min_len:
            break
        start, stop = bounds[shortest], bounds[shortest + 1]
        bounds.remove(stop if rank[stop] <= rank[start] else start)
    return list(itertools.pairwise(bounds))


def _boundaries(first: int, end: int, hard_cuts: Iterable[int],
                black: Iterable[tuple[int, int]], min_len: int) -> dict[int, int]:
    """Every candidate boundary with its rank; where two kinds fall on one frame, the higher."""
    rank = {first: _VIDEO_EDGE, end: _VIDEO_EDGE}

    def add(frame: int, kind: int) -> None:
        if first <= frame <= end:
            rank[frame] = max(rank.get(frame, kind), kind)

    for cut in hard_cuts:
        add(cut, _HARD_CUT)
    for start, stop in black:
        if stop - start >= min_len:
            add(start, _BLACK_EDGE)
            add(stop, _BLACK_EDGE)
        else:
            add(start + round((stop - start) / 2), _DIP)  # ThresholdDetector's fade_bias 0
    return rank


@dataclass
class ShotSplitter:
    """Feed it every frame's left view in order; `finish` returns [start, end) shot ranges."""

    cfg: ShotsConfig
    fps: float
    _stats: StatsManager = field(init=False)
    _cut_detector: SceneDetector = field(init=False)
    _fade_out: ThresholdDetector = field(init=False)
    _fade_in: ThresholdDetector = field(init=False)
    _hard_cuts: set[int] = field(init=False, default_factory=set)
    _black: list[tuple[int, int]] = field(init=False, default_factory=list)
    _first: int = field(init=False, default=-1)
    _last: int = field(init=False, default=-1)

    def __post_init__(self) -> None:
        self._stats = StatsManager()
        self._cut_detector = _make_detector(self.cfg)
        # The fade-out detector also reports a video that ends black (add_final_scene).
        self._fade_out = ThresholdDetector(threshold=self.cfg.fade_luma, min_scene_len=1,
                                           fade_bias=_FADE_OUT, add_final_scene=True)
        self._fade_in = ThresholdDetector(threshold=self.cfg.fade_luma, min_scene_len=1,
                                          fade_bias=_FADE_IN)
        for detector in (self._cut_detector, self._fade_out, self._fade_in):
            detector.stats_manager = self._stats
            self._stats.register_metrics(detector.get_metrics())

    def feed(self, frame_number: int, left_view_rgb: np.ndarray) -> None:
        timecode = FrameTimecode(frame_number, fps=self.fps)
        bgr = cv2.cvtColor(left_view_rgb, cv2.COLOR_RGB2BGR)
        # The fade detectors' metric (the mean of every channel of every pixel), given to them
        # through the stats manager as scenedetect allows: OpenCV's channel sums are exact
        # integers, so this is numpy.mean's value to the bit, in a tenth of its time.
        self._stats.set_metrics(timecode, {_AVERAGE_KEY: sum(cv2.sumElems(bgr)) / bgr.size})
        self._hard_cuts.update(_frames(self._cut_detector.process_frame(timecode, bgr)))
        # Both threshold detectors report a black stretch on the frame it ends, together.
        went_black = _frames(self._fade_out.process_frame(timecode, bgr))
        came_back = _frames(self._fade_in.process_frame(timecode, bgr))
        self._black += zip(went_black, came_back, strict=True)
        if self._first < 0:
            self._first = frame_number
        self._last = frame_number

    def finish(self) -> list[tuple[int, int]]:
        if self._last < 0:
            return []
        last, end = FrameTimecode(self._last, fps=self.fps), self._last + 1
        self._hard_cuts.update(_frames(self._cut_detector.post_process(last)))
        self._black += [(start, end) for start in _frames(self._fade_out.post_process(last))]
        return shot_ranges(self._first, end, self._hard_cuts, self._black,
                           self.cfg.min_scene_len)

    def scores(self) -> dict[str, list[float | None]]:
        """Every metric the detectors stored, one value per frame (None where none)."""
        frames = range(self._last + 1)
        out: dict[str, list[float | None]] = {}
        for key in sorted(self._stats.metric_keys):
            values = [self._stats.get_metrics(i, [key])[0] for i in frames]
            out[key] = [round(float(v), 5) if v is not None else None for v in values]
        return out


def _frames(timecodes: Iterable[FrameTimecode]) -> list[int]:
    return [int(tc.frame_num) for tc in timecodes]
