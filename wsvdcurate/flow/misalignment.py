"""The rig's vertical misalignment: measured by a small vertical search at each pixel's
horizontal match, fitted as a smooth quadratic field, and turned into v of both directions.

A horizontal-only matcher (the sgbm backend, an ONNX stereo network) has no vertical component.
`vertical_offset` takes a grey view pair and its horizontal flow u and returns each pixel's
vertical offset; `fit_misalignment` fits them robustly to the field's 6 coefficients
(`Misalignment`); `misalignment_field` returns that field at every pixel of a view and
`vertical_of_rig` the v of both directions. `rig_vertical` does all of it for one pair.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from .base import pixel_grid

# The rig's vertical misalignment: v = c . (1, x, y, x^2, xy, y^2) px of the view matched, with x
# and y from -0.5 to 0.5 across it (`fit_misalignment`).
Misalignment = tuple[float, ...]
NO_MISALIGNMENT: Misalignment = (0.0,) * 6


def vertical_of_rig(u: tuple[np.ndarray, np.ndarray], rig: Misalignment, to_view: float = 1.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """v of both directions of a pair whose horizontal flows `u` (left to right, right to left)
    are known, `to_view` pixels of the rig's per pixel of `u`: one rig has one misalignment, seen
    from the left view and from the right one at each pixel's match, v_rl(x) = -v_lr(x +
    u_rl(x))."""
    h, w = u[0].shape
    v_lr = misalignment_field(rig, h, w, 1 / to_view)
    if not any(rig):
        return v_lr, v_lr
    xs, ys = pixel_grid(h, w)
    v_rl = -cv2.remap(v_lr, xs + u[1], ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return v_lr, v_rl


def rig_vertical(left: np.ndarray, right: np.ndarray, u: tuple[np.ndarray, np.ndarray],
                 search_px: int, window: int) -> tuple[np.ndarray, np.ndarray]:
    """v of both directions of a grey view pair whose horizontal flows `u` are known, the rig's
    misalignment measured on this pair (`vertical_offset`, fitted by `fit_misalignment`). Any
    horizontal-only matcher (an ONNX stereo network) gets its vertical channel here."""
    measured = vertical_offset(left, right, u[0], search_px, window)
    return vertical_of_rig(u, fit_misalignment(measured, left, search_px))


_MIN_VERTICAL_GRADIENT = 5e-3  # mean squared y-gradient over 7x7 (image in [0, 1])
_FIT_ROUNDS = 3
_FIT_INLIER_PX = 1.0
_FIT_STEP = 2  # fit on every second pixel each way: a quarter of the points, the same field


def fit_misalignment(measured: np.ndarray, gray: np.ndarray, search_px: int) -> Misalignment:
    """The rig's vertical misalignment: a quadratic in x and y (offset, roll, scale, keystone)
    fitted robustly to the measured vertical offsets on horizontal structure.

    A rectified pair has none whatever its disparities. Per-pixel offsets also carry matching
    noise: along a slanted edge a small error in u reads as v. A misaligned rig shifts whole
    regions smoothly, so the fitted field keeps it and drops the noise, and both matching
    directions see the same field, as the left-right check expects. Too few usable pixels (a
    textureless view): none.
    """
    h, w = measured.shape
    usable = _pins_vertical(gray) & (np.abs(measured) < search_px)
    ys, xs = (i * _FIT_STEP for i in np.nonzero(usable[::_FIT_STEP, ::_FIT_STEP]))
    if len(xs) < 50:
        return NO_MISALIGNMENT
    basis = _quadratic_basis(xs / w - 0.5, ys / h - 0.5)
    target = measured[ys, xs].astype(np.float64)
    inliers = np.ones(len(xs), bool)
    coefficients = np.zeros(basis.shape[1])
    for _ in range(_FIT_ROUNDS):
        coefficients = np.linalg.lstsq(basis[inliers], target[inliers], rcond=None)[0]
        inliers = np.abs(basis @ coefficients - target) < _FIT_INLIER_PX
        if inliers.sum() < 50:
            break
    return tuple(float(c) for c in coefficients)


@lru_cache(maxsize=4)
def misalignment_field(misalignment: Misalignment, h: int, w: int, px_per_unit: float = 1.0
                       ) -> np.ndarray:
    """The misalignment's v at every pixel of an h x w view, float32 and read-only (a shot's
    frames share one); `px_per_unit` converts its pixels to this view's (the fit is made at the
    matching scale)."""
    if not any(misalignment):
        field = np.zeros((h, w), np.float32)
        field.flags.writeable = False
        return field
    grid_x, grid_y = pixel_grid(h, w)
    field = _quadratic_basis(grid_x / w - 0.5, grid_y / h - 0.5) @ np.asarray(misalignment)
    field = (field * px_per_unit).reshape(h, w).astype(np.float32)
    field.flags.writeable = False
    return field


def _pins_vertical(gray: np.ndarray) -> np.ndarray:
    """Pixels whose neighbourhood is mostly vertical gradient (horizontal structure): there the
    horizontal match cannot absorb a vertical shift, as it does along slanted edges."""
    image = gray.astype(np.float32) / 255
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=3)
    sxx = cv2.boxFilter(gx * gx, -1, (7, 7))
    syy = cv2.boxFilter(gy * gy, -1, (7, 7))
    return (syy > _MIN_VERTICAL_GRADIENT) & (syy > 2 * sxx)


def _quadratic_basis(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    x, y = np.ravel(x), np.ravel(y)
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=1)


def vertical_offset(gray_a: np.ndarray, gray_b: np.ndarray, u: np.ndarray, search_px: int,
                    window: int) -> np.ndarray:
    """v per pixel: the shift along y in [-search_px, search_px] that best matches a window of
    a with b at x + u (sum of squared differences), with a parabola through the best three
    costs for the sub-pixel part. Flat areas give an arbitrary v, as any matcher does there;
    the vertical check measures only where the image has texture both ways."""
    if search_px <= 0:
        return np.zeros(u.shape, np.float32)
    xs, ys = pixel_grid(*gray_a.shape)
    map_x = xs + u
    a = gray_a.astype(np.float32)
    b = gray_b.astype(np.float32)
    offsets = np.arange(-search_px, search_px + 1, dtype=np.float32)
    costs = np.empty((len(offsets), *a.shape), np.float32)
    for i, dy in enumerate(offsets):
        shifted = cv2.remap(b, map_x, ys + dy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        difference = cv2.subtract(a, shifted)
        costs[i] = cv2.boxFilter(difference * difference, cv2.CV_32F, (window, window))
    best = np.argmin(costs, axis=0)
    inner = np.clip(best, 1, len(offsets) - 2)[None]
    before, at, after = (np.take_along_axis(costs, inner + k, 0)[0] for k in (-1, 0, 1))
    curvature = before - 2 * at + after
    sub = np.where(curvature > 1e-6, 0.5 * (before - after) / np.maximum(curvature, 1e-6), 0)
    on_edge = (best == 0) | (best == len(offsets) - 1)
    return np.where(on_edge, offsets[best], offsets[inner[0]] + np.clip(sub, -0.5, 0.5)).astype(
        np.float32)
