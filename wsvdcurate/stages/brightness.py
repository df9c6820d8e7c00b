"""Dark shots: the paper drops shots whose middle frame is a black screen."""

from __future__ import annotations

import cv2
import numpy as np

from ..manifest import Reason
from ..recipe import BrightnessConfig


def mean_luma(image_rgb: np.ndarray) -> float:
    """Mean luma (BT.601, 0-255) of an RGB image."""
    return float(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY).mean())


def check_brightness(middle_rgb: np.ndarray, cfg: BrightnessConfig) -> tuple[float, Reason | None]:
    luma = mean_luma(middle_rgb)
    if luma >= cfg.min_mean_luma:
        return luma, None
    return luma, Reason(
        code="dark", stage="brightness", value=round(luma, 3), threshold=cfg.min_mean_luma,
        message=f"middle frame mean luma {luma:.1f} < {cfg.min_mean_luma:g} (0-255): black screen",
    )
