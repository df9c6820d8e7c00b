"""Stereo matching for rectified view pairs: OpenCV's semi-global matcher, then a vertical search.

The default disparity backend. DIS, a general optical flow, finds disparities up to about 8 % of
the view width and fails beyond, or where the convergence plane lies inside the scene (signed
disparities), even when started from the right answer. A stereo pair is a 1-D search: SGBM covers
a signed range of +-`max_disparity` of the width in one pass, and its path aggregation carries
disparity into weakly textured surfaces that a local flow leaves to drift.

`flow(a, b)` keeps the flow contract: a(x, y) ~ b(x + u, y + v). The range is symmetric, so the
same matcher serves both directions (left to right and right to left) without mirroring. SGBM
runs at `scale` of the view (0.625: 400 px of a 640 px view, a quarter of full resolution's
cost; measured against ground truth, half resolution gave 0.2-0.4 px more error and
three-quarters cost 1.6 times as much for 0.1-0.2 px less), and its result is brought back to
the view's size. It has no vertical component, so v is measured afterwards by a small search
along y at the matched position and fitted as the rig's misalignment, where a real vertical
misalignment shows and an unconstrained flow cannot invent one.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from . import pixel_grid

_MODES = {
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
}
_FILL_WINDOW = 31  # px at matching scale: the neighbourhood that fills pixels SGBM left unset


class SgbmStereo:
    """Semi-global matching over a signed disparity range, every setting in the provenance."""

    BACKEND_NAME = "sgbm"

    def __init__(
        self,
        max_disparity: float = 0.16,
        scale: float = 0.625,
        block_size: int = 3,
        smoothness: tuple[int, int] = (8, 32),
        mode: str = "3way",
        vertical_search_px: int = 3,
        vertical_window: int = 7,
    ) -> None:
        if not 0 < max_disparity <= 0.5:
            raise ValueError(f"max_disparity {max_disparity} is a fraction of the view width: "
                             "use a value in (0, 0.5]")
        if not 0.1 <= scale <= 1:
            raise ValueError(f"scale {scale} must lie in [0.1, 1] (the matching resolution)")
        if mode not in _MODES:
            raise ValueError(f"unknown SGBM mode {mode!r}: use one of {sorted(_MODES)}")
        if block_size < 1 or block_size % 2 == 0:
            raise ValueError(f"block_size {block_size} must be odd and positive")
        self.max_disparity, self.scale, self.block_size = max_disparity, scale, block_size
        self.smoothness, self.mode = tuple(smoothness), mode
        self.vertical_search_px, self.vertical_window = vertical_search_px, vertical_window

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if a.shape != b.shape:
            raise ValueError(f"flow needs two images of one size, got {a.shape} and {b.shape}")
        gray_a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) if a.ndim == 3 else a
        gray_b = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY) if b.ndim == 3 else b
        h, w = gray_a.shape
        size = (max(16, round(w * self.scale)), max(8, round(h * self.scale)))
        small_a, small_b = (cv2.resize(g, size, interpolation=cv2.INTER_AREA) if size != (w, h)
                            else g for g in (gray_a, gray_b))
        u = self.horizontal(small_a, small_b)
        measured = vertical_offset(small_a, small_b, u, self.vertical_search_px,
                                   self.vertical_window)
        v = misalignment_field(measured, small_a, self.vertical_search_px)
        flow = cv2.resize(np.dstack([u, v]), (w, h), interpolation=cv2.INTER_LINEAR)
        flow *= w / size[0]
        return flow

    def flow_many(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        return [self.flow(a, b) for a, b in pairs]

    def horizontal(self, gray_a: np.ndarray, gray_b: np.ndarray) -> np.ndarray:
        """u (= -d of SGBM) at the images' size, float32."""
        reach = max(8, int(np.ceil(self.max_disparity * gray_a.shape[1] / 8)) * 8)
        disparity, known = self._match(gray_a, gray_b, reach)
        return -fill_unknown(disparity, known)

    def _match(self, a: np.ndarray, b: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
        # SGBM leaves a border of numDisparities + minDisparity columns unset (and -minDisparity
        # on the right for a signed range): padding by those keeps every column searched whole.
        # With minDisparity = -reach and numDisparities = 2 * reach, that is reach either side.
        matcher = _matcher(reach, self.block_size, self.smoothness, self.mode)
        padded = [cv2.copyMakeBorder(x, 0, 0, reach, reach, cv2.BORDER_REPLICATE)
                  for x in (a, b)]
        raw = matcher.compute(*padded)[:, reach:reach + a.shape[1]]
        disparity = raw.astype(np.float32) / 16  # SGBM's fixed point: 4 fractional bits
        return disparity, disparity >= -reach

    def provenance(self) -> dict[str, Any]:
        return {"backend": self.BACKEND_NAME, "opencv": cv2.__version__, "options": {
            "max_disparity": self.max_disparity, "scale": self.scale,
            "block_size": self.block_size, "smoothness": list(self.smoothness),
            "mode": self.mode, "vertical_search_px": self.vertical_search_px,
            "vertical_window": self.vertical_window,
        }}


@lru_cache(maxsize=8)
def _matcher(reach: int, block: int, smoothness: tuple[int, int], mode: str) -> Any:
    p1, p2 = smoothness
    # No uniqueness or speckle filtering here: the left-right check downstream decides validity
    # the same way for every backend.
    return cv2.StereoSGBM.create(
        minDisparity=-reach, numDisparities=2 * reach, blockSize=block,
        P1=p1 * block * block, P2=p2 * block * block, disp12MaxDiff=-1, uniquenessRatio=0,
        speckleWindowSize=0, mode=_MODES[mode],
    )


def fill_unknown(values: np.ndarray, known: np.ndarray, window: int = _FILL_WINDOW) -> np.ndarray:
    """Unknown pixels take the mean of the known ones around them (normalised box filter), or
    the median of all where none is near, so that the flow is defined everywhere."""
    if known.all():
        return values
    weight = known.astype(np.float32)
    total = cv2.blur(np.where(known, values, 0).astype(np.float32), (window, window))
    count = cv2.blur(weight, (window, window))
    filled = np.where(known, values, total / np.maximum(count, 1e-6)).astype(np.float32)
    isolated = count < 1e-6
    if isolated.any():
        filled[isolated] = float(np.median(values[known])) if known.any() else 0.0
    return filled


_MIN_VERTICAL_GRADIENT = 5e-3  # mean squared y-gradient over 7x7 (image in [0, 1])
_FIT_ROUNDS = 3
_FIT_INLIER_PX = 1.0
_FIT_STEP = 2  # fit on every second pixel each way: a quarter of the points, the same field


def misalignment_field(measured: np.ndarray, gray: np.ndarray, search_px: int) -> np.ndarray:
    """The rig's vertical misalignment: a quadratic in x and y (offset, roll, scale, keystone)
    fitted robustly to the measured vertical offsets on horizontal structure.

    A rectified pair has none whatever its disparities. Per-pixel offsets also carry matching
    noise: along a slanted edge a small error in u reads as v. A misaligned rig shifts whole
    regions smoothly, so the fitted field keeps it and drops the noise, and both matching
    directions see the same field, as the left-right check expects.
    """
    h, w = measured.shape
    usable = _pins_vertical(gray) & (np.abs(measured) < search_px)
    ys, xs = (i * _FIT_STEP for i in np.nonzero(usable[::_FIT_STEP, ::_FIT_STEP]))
    if len(xs) < 50:
        return np.zeros((h, w), np.float32)
    basis = _quadratic_basis(xs / w - 0.5, ys / h - 0.5)
    target = measured[ys, xs].astype(np.float64)
    inliers = np.ones(len(xs), bool)
    coefficients = np.zeros(basis.shape[1])
    for _ in range(_FIT_ROUNDS):
        coefficients = np.linalg.lstsq(basis[inliers], target[inliers], rcond=None)[0]
        inliers = np.abs(basis @ coefficients - target) < _FIT_INLIER_PX
        if inliers.sum() < 50:
            break
    grid_x, grid_y = pixel_grid(h, w)
    field = _quadratic_basis(grid_x / w - 0.5, grid_y / h - 0.5) @ coefficients
    return field.reshape(h, w).astype(np.float32)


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
