"""A copy or two sensors: the right view carried onto the left by the disparity, and how much
of the left view's fine detail and grain it carries too.

A converter makes the right view by resampling the left one, so once the disparity is undone
the two views share their fine detail and their grain (noise, compression blocks) pixel for
pixel. Two cameras see the scene from two places through two sensors: their detail differs a
little (viewpoint, focus, lens) and their grain not at all.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..stereo_checks import Disparity

_SHIFTS_PX = (-0.5, -0.25, 0.0, 0.25, 0.5)  # the disparity's own error, searched per pixel
_WINDOW = 5  # px: the patch a residual is summed over
_MIN_PIXELS = 200  # fewer measured pixels: no evidence


def gray(view: np.ndarray) -> np.ndarray:
    return (cv2.cvtColor(view, cv2.COLOR_RGB2GRAY) if view.ndim == 3 else view).astype(np.float32)


def high_pass(image: np.ndarray, sigma: float) -> np.ndarray:
    return image - cv2.GaussianBlur(image, (0, 0), sigma)


def carried(right: np.ndarray, disp: Disparity, shift_px: float = 0.0) -> np.ndarray:
    """The right view sampled where each left pixel's match is: R(x - d + shift, y + v)."""
    h, w = disp.disparity.shape
    xs = np.arange(w, dtype=np.float32)[None, :] - disp.disparity + np.float32(shift_px)
    ys = np.arange(h, dtype=np.float32)[:, None] + disp.vertical
    return cv2.remap(right, xs.astype(np.float32), ys.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def trusted(disp: Disparity) -> np.ndarray:
    """Pixels whose disparity rests on a checked match of their own."""
    mask = disp.valid & disp.in_view
    if disp.matched is not None:
        mask = mask & disp.matched
    if disp.unsure is not None:
        mask = mask & ~disp.unsure
    return mask


def detail_residuals(left: np.ndarray, right: np.ndarray, disp: Disparity
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: the residual of the two views' fine detail over a small patch, normalised by
    their energy (0: the same detail, 1: unrelated), at the best of a few sub-pixel shifts; the
    left view's detail energy there; and the right view's detail carried at that best shift."""
    detail_left = high_pass(gray(left), 1.0)
    gray_right = gray(right)
    energy = cv2.boxFilter(detail_left * detail_left, -1, (_WINDOW, _WINDOW))
    best = best_detail = None
    for shift in _SHIFTS_PX:
        detail_right = high_pass(carried(gray_right, disp, shift), 1.0)
        diff = detail_left - detail_right
        residual = cv2.boxFilter(diff * diff, -1, (_WINDOW, _WINDOW)) / (
            energy + cv2.boxFilter(detail_right * detail_right, -1, (_WINDOW, _WINDOW)) + 1e-3)
        if best is None:
            best, best_detail = residual, detail_right
        else:
            better = residual < best
            best = np.where(better, residual, best)
            best_detail = np.where(better, detail_right, best_detail)
    return best, energy, best_detail


def copy_residual(left: np.ndarray, right: np.ndarray, disp: Disparity,
                  residuals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                  ) -> float | None:
    """The median residual of fine detail over the more textured half of the trusted pixels:
    near 0 for a resampled copy, higher for two cameras."""
    residual, energy, _ = residuals or detail_residuals(left, right, disp)
    mask = trusted(disp)
    if mask.sum() < _MIN_PIXELS:
        return None
    textured = mask & (energy >= np.median(energy[mask]))
    return float(np.median(residual[textured]))


def shared_grain(left: np.ndarray, right: np.ndarray, disp: Disparity,
                 residuals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                 ) -> float | None:
    """The correlation of the two views' fine detail over the flattest third of the trusted
    pixels, where what is left is grain: near 1 for a copy, near 0 for two sensors."""
    _, energy, detail_right = residuals or detail_residuals(left, right, disp)
    mask = trusted(disp)
    if mask.sum() < 3 * _MIN_PIXELS:
        return None
    flat = mask & (energy <= np.percentile(energy[mask], 33))
    a = high_pass(gray(left), 1.0)[flat]
    b = detail_right[flat]
    if a.std() < 1e-3 or b.std() < 1e-3:
        return None
    return float(np.corrcoef(a, b)[0, 1])

