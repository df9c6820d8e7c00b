"""Letterbox / pillarbox bars: found on the left view, cropped before any analysis."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..recipe import LetterboxConfig


@dataclass(frozen=True)
class Bars:
    """Crop as fractions of the view: [left, right) x [top, bottom)."""

    left: float = 0.0
    top: float = 0.0
    right: float = 1.0
    bottom: float = 1.0

    @property
    def is_full(self) -> bool:
        return (self.left, self.top, self.right, self.bottom) == (0.0, 0.0, 1.0, 1.0)

    def pixels(self, width: int, height: int) -> tuple[int, int, int, int]:
        """(x, y, w, h) in pixels of a view of that size."""
        x0, y0 = round(self.left * width), round(self.top * height)
        x1, y1 = round(self.right * width), round(self.bottom * height)
        return x0, y0, max(1, x1 - x0), max(1, y1 - y0)

    def apply(self, image: np.ndarray) -> np.ndarray:
        x, y, w, h = self.pixels(image.shape[1], image.shape[0])
        return image[y : y + h, x : x + w]


def _bar_length(profile: np.ndarray, cfg: LetterboxConfig) -> int:
    """How many leading entries of a row/column luma profile are bar (dark, up to the limit)."""
    limit = int(len(profile) * cfg.max_bar_fraction)
    dark = profile[:limit] <= cfg.bar_luma
    length = int(np.argmin(dark)) if not dark.all() else limit
    return length if length >= cfg.min_bar_px else 0


def detect_bars(views_rgb: Sequence[np.ndarray], cfg: LetterboxConfig) -> Bars:
    """Bars present in every given view (a bar must be dark in all of them, so take the max)."""
    if not cfg.enabled or not views_rgb:
        return Bars()
    luma = np.max([cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in views_rgb], axis=0)
    rows, cols = luma.mean(axis=1), luma.mean(axis=0)
    if rows.max() <= cfg.bar_luma:  # an all-black frame has no bars, it is black
        return Bars()
    h, w = luma.shape
    top, bottom = _bar_length(rows, cfg), _bar_length(rows[::-1], cfg)
    left, right = _bar_length(cols, cfg), _bar_length(cols[::-1], cfg)
    return Bars(left / w, top / h, 1 - right / w, 1 - bottom / h)


def bars_differ(a: Bars, b: Bars, tolerance: float = 0.01) -> bool:
    return any(
        abs(x - y) > tolerance
        for x, y in zip((a.left, a.top, a.right, a.bottom), (b.left, b.top, b.right, b.bottom),
                        strict=True)
    )
