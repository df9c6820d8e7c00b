"""What only the second camera sees: the band of the right view beside each depth edge that the
left view has no pixel for.

A second camera sees new texture there, the background continuing. A converter that forward
warps the left view must fill the band: stretched along the row (the background's last column
repeated), smeared or inpainted, it loses its texture across the row first. A smooth backward
warp leaves no band at all.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..stereo_checks import Disparity
from .compensated import gray

_MIN_BAND_PIXELS = 50  # fewer: no evidence from the band
_RING_PX = 9  # the background beside a band it is compared with


def background_disparity(disp: Disparity) -> np.ndarray:
    """The disparity where the left-right check passed; elsewhere the smaller (farther) of the
    nearest checked values on the row, as an occlusion is background."""
    return fill_rows(np.where(disp.valid, disp.disparity, np.nan).astype(np.float32))


def fill_rows(d: np.ndarray) -> np.ndarray:
    """NaNs filled by the smaller of the nearest known values left and right on the row (the
    background of an occlusion), then by the image's median where a row has none."""
    h, w = d.shape
    known = np.isfinite(d)
    if not known.any():
        return np.zeros_like(d)
    cols = np.arange(w)[None, :]
    before = np.maximum.accumulate(np.where(known, cols, -1), axis=1)
    after = np.minimum.accumulate(np.where(known, cols, w)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(h)[:, None]
    from_before = np.where(before >= 0, d[rows, np.clip(before, 0, w - 1)], np.inf)
    from_after = np.where(after < w, d[rows, np.clip(after, 0, w - 1)], np.inf)
    fill = np.minimum(from_before, from_after)
    fill = np.where(np.isfinite(fill), fill, np.nanmedian(d))
    return np.where(known, d, fill).astype(np.float32)


def disoccluded(disp: Disparity) -> np.ndarray:
    """The right view's pixels no left pixel lands on (the left pixels splatted to x - d), less
    the strips at the image's sides."""
    d = background_disparity(disp)
    h, w = d.shape
    target = np.round(np.arange(w)[None, :] - d).astype(np.int64)
    inside = (target >= 0) & (target < w)
    rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
    hit = np.zeros((h, w), bool)
    hit[rows[inside], target[inside]] = True
    between = np.maximum.accumulate(hit, axis=1) & np.maximum.accumulate(hit[:, ::-1],
                                                                         axis=1)[:, ::-1]
    band = (~hit & between).astype(np.uint8)
    # a band one row high is the matcher's noise, not an occlusion
    return cv2.morphologyEx(band, cv2.MORPH_OPEN, np.ones((3, 1), np.uint8)).astype(bool)


def band_share(disp: Disparity, band: np.ndarray | None = None) -> float:
    """The share of the right view in disoccluded bands (a smooth warp: about none)."""
    band = disoccluded(disp) if band is None else band
    return float(band.mean())


def band_texture(right: np.ndarray, disp: Disparity, band: np.ndarray | None = None
                 ) -> float | None:
    """The band's texture across the row against along it, relative to the same ratio in the
    background beside it: about 1 where a camera saw the band, well under 1 where it was
    stretched or smeared along the row."""
    band = disoccluded(disp) if band is None else band
    inner = cv2.erode(band.astype(np.uint8), np.ones((1, 3), np.uint8)).astype(bool)
    grown = cv2.dilate(band.astype(np.uint8), np.ones((1, _RING_PX), np.uint8)).astype(bool)
    ring = grown & ~cv2.dilate(band.astype(np.uint8), np.ones((1, 3), np.uint8)).astype(bool)
    if inner.sum() < _MIN_BAND_PIXELS or ring.sum() < _MIN_BAND_PIXELS:
        return None
    g = gray(right)
    across = np.abs(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3))
    along = np.abs(cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
    in_band = (across[inner].mean() + 1) / (along[inner].mean() + 1)
    beside = (across[ring].mean() + 1) / (along[ring].mean() + 1)
    return float(in_band / beside)
