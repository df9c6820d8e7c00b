"""The review page's picture of a converted shot's evidence: the two views side by side around
the densest occluded band of the right view (the band outlined in both), where a second camera
would have seen new texture and a converter stretched, smeared or inpainted; or the whole views
where the shot has no band (a smooth warp leaves none).

OUT/review/thumbs/<id>/shot_NNNN.origin.jpg, written by the shot's check while it has the views.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..out import OutStore
from ..stages.origin.band import disoccluded
from ..stages.stereo_checks import Disparity

PICTURE_HEIGHT = 180  # px, each view's crop as shown
_WINDOW = 96  # px of the working view around the band's densest point
JPEG_QUALITY = 85
OUTLINE = (0, 0, 255)  # BGR: the band


def band_window(band: np.ndarray, size: int = _WINDOW) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) of a square window around the band's densest point, or None."""
    if band.sum() < 20:
        return None
    density = cv2.boxFilter(band.astype(np.float32), -1, (size, size))
    y, x = np.unravel_index(int(np.argmax(density)), density.shape)
    h, w = band.shape
    half = size // 2
    y0, x0 = max(0, min(h - size, y - half)), max(0, min(w - size, x - half))
    return y0, min(h, y0 + size), x0, min(w, x0 + size)


def evidence_picture(left: np.ndarray, right: np.ndarray, disp: Disparity) -> np.ndarray:
    """BGR: left and right views (RGB in) side by side around the band, outlined in both (the
    left one where its pixels would land)."""
    band = disoccluded(disp)
    window = band_window(band) or (0, band.shape[0], 0, band.shape[1])
    y0, y1, x0, x1 = window
    outline = cv2.morphologyEx(band.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    views = []
    for view in (left, right):
        crop = cv2.cvtColor(view, cv2.COLOR_RGB2BGR)[y0:y1, x0:x1].copy()
        crop[outline[y0:y1, x0:x1] > 0] = OUTLINE
        scale = PICTURE_HEIGHT / crop.shape[0]
        views.append(cv2.resize(crop, (max(1, round(crop.shape[1] * scale)), PICTURE_HEIGHT),
                                interpolation=cv2.INTER_NEAREST))
    gap = np.full((PICTURE_HEIGHT, 4, 3), 255, np.uint8)
    return np.hstack([views[0], gap, views[1]])


def write_evidence_picture(store: OutStore, key: str, left: np.ndarray, right: np.ndarray,
                           disp: Disparity) -> None:
    ok, data = cv2.imencode(".jpg", evidence_picture(left, right, disp),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise OSError(f"cannot encode {key}")
    store.write_bytes(key, data.tobytes())
