"""The clips the bench measures on, rendered from the Middlebury pair (nothing is downloaded).

A clip is kept in the output folder and reused by a later run with the same settings.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wsvdcurate.sample import Pair, encode, render_views, side_by_side

from .common import Scale

FPS = 24


@dataclass(frozen=True)
class ShotSpec:
    """One shot of a rendered clip: camera window, convergence shift, exposure, orientation."""

    window: float = 0.85
    offset_px: float = 0.0
    speed_px: float = 12.0
    gain: float = 1.0
    flip: bool = False


# Four visibly different shots (a different crop and exposure each), so that there are cuts.
MAIN_SHOTS = (
    ShotSpec(),
    ShotSpec(window=0.75, offset_px=15.0, gain=0.6),
    ShotSpec(window=0.8, offset_px=-10.0, flip=True),
    ShotSpec(window=0.7, gain=1.35, speed_px=8.0),
)


def shot_frames(pair: Pair, view: tuple[int, int], spec: ShotSpec, frames: int,
                half: bool) -> Iterator[np.ndarray]:
    """SBS frames of one shot, rendered at `view` per eye."""
    for v in render_views(pair, view, frames, spec.window, spec.speed_px, spec.offset_px):
        left, right = v.left, v.right
        if spec.gain != 1.0:
            left, right = (np.clip(x * spec.gain, 0, 255).astype(np.uint8) for x in (left, right))
        if spec.flip:  # upside down keeps the views rectified and the disparities horizontal
            left, right = left[::-1], right[::-1]
        yield side_by_side(left, right, half=half)


def clip_frames(shots: Sequence[tuple[ShotSpec, int]], view: tuple[int, int],
                size: tuple[int, int], half: bool = True) -> Iterator[np.ndarray]:
    """A clip's frames, one shot after another, scaled to `size` (streamed: low memory)."""
    pair = Pair.middlebury()
    for spec, frames in shots:
        for sbs in shot_frames(pair, view, spec, frames, half):
            if sbs.shape[1::-1] != size:
                sbs = cv2.resize(sbs, size, interpolation=cv2.INTER_LINEAR)
            yield sbs


def write_clip(path: Path, frames: Iterator[np.ndarray]) -> tuple[Path, float]:
    """Encode to a temporary name, then rename: a reused clip is always complete."""
    if path.is_file():
        return path, 0.0
    start = time.perf_counter()
    tmp = path.with_name(f".{path.stem}.partial.mp4")
    encode(tmp, frames, fps=FPS)
    tmp.replace(path)
    return path, time.perf_counter() - start


def split_evenly(specs: Sequence[ShotSpec], seconds: float) -> list[tuple[ShotSpec, int]]:
    total = round(seconds * FPS)
    return [(s, total // len(specs) + (i < total % len(specs))) for i, s in enumerate(specs)]


def make_main_clip(out: Path, scale: Scale) -> tuple[Path, float]:
    """1080p half SBS, rendered at 960x540 per view (the source is 741 px wide) and upscaled."""
    shots = split_evenly(MAIN_SHOTS, scale.main_s)
    path = out / "clips" / f"main_1080p_{scale.main_s:g}s.mp4"
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_clip(path, clip_frames(shots, (960, 540), (1920, 1080)))
