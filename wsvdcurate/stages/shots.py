"""Shot boundaries from PySceneDetect's detectors, fed the frames of the analysis pass.

The paper splits on histogram differences (PySceneDetect). Hard cuts come from the configured
detector; fades to black from two threshold detectors, one cutting where the picture goes black
and one where it comes back, so that a black stretch becomes a shot of its own (which the
brightness filter then rejects) instead of bleeding into its neighbours.
"""

from __future__ import annotations

import itertools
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
_FADE_OUT, _FADE_IN = -1.0, 1.0  # ThresholdDetector.fade_bias: cut at the first / last black frame


def _make_detector(cfg: ShotsConfig) -> SceneDetector:
    kwargs: dict[str, float | int] = {"min_scene_len": cfg.min_scene_len}
    if cfg.threshold is not None:
        kwargs["threshold"] = cfg.threshold
    return _DETECTORS[cfg.detector](**kwargs)


@dataclass
class ShotSplitter:
    """Feed it every frame's left view in order; `finish` returns [start, end) shot ranges."""

    cfg: ShotsConfig
    fps: float
    _stats: StatsManager = field(init=False)
    _detectors: list[SceneDetector] = field(init=False)
    _cuts: set[int] = field(init=False, default_factory=set)
    _last: int = field(init=False, default=-1)

    def __post_init__(self) -> None:
        self._stats = StatsManager()
        fades = [
            ThresholdDetector(threshold=self.cfg.fade_luma, min_scene_len=1, fade_bias=bias)
            for bias in (_FADE_OUT, _FADE_IN)
        ]
        self._detectors = [_make_detector(self.cfg), *fades]
        for detector in self._detectors:
            detector.stats_manager = self._stats
            self._stats.register_metrics(detector.get_metrics())

    def feed(self, frame_number: int, left_view_rgb: np.ndarray) -> None:
        timecode = FrameTimecode(frame_number, fps=self.fps)
        bgr = cv2.cvtColor(left_view_rgb, cv2.COLOR_RGB2BGR)
        for detector in self._detectors:
            self._cuts.update(int(tc.frame_num) for tc in detector.process_frame(timecode, bgr))
        self._last = frame_number

    def finish(self) -> list[tuple[int, int]]:
        if self._last < 0:
            return []
        end = FrameTimecode(self._last, fps=self.fps)
        for detector in self._detectors:
            self._cuts.update(int(tc.frame_num) for tc in detector.post_process(end))
        cuts = sorted(c for c in self._cuts if 0 < c <= self._last)
        bounds = [0, *cuts, self._last + 1]
        return [(a, b) for a, b in itertools.pairwise(bounds) if b > a]

    def scores(self) -> dict[str, list[float | None]]:
        """Every metric the detectors stored, one value per frame (None where none)."""
        frames = range(self._last + 1)
        out: dict[str, list[float | None]] = {}
        for key in sorted(self._stats.metric_keys):
            values = [self._stats.get_metrics(i, [key])[0] for i in frames]
            out[key] = [round(float(v), 5) if v is not None else None for v in values]
        return out
