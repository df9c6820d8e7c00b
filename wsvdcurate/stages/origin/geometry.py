"""The disparity's own shape: a range clamped to a share of the width, depth edges that follow
colour edges, and a vertical alignment too perfect for a rig.

Converters normalise their depth and scale it to a fixed share of the width (iw3: about 2 % of
the larger side); a depth network or a depth from colour puts a depth edge at colour edges; and
a view made by a horizontal warp has no vertical disparity at all. Each is supporting evidence:
real rigs can have a small range, CG renders and good rigs are aligned perfectly too.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..stereo_checks import Disparity
from .band import background_disparity
from .compensated import gray, high_pass, trusted

_MIN_PIXELS = 200


def range_share(disp: Disparity) -> float | None:
    """The 2-98 % disparity range of the checked pixels, as a share of the width."""
    if disp.valid.sum() < _MIN_PIXELS:
        return None
    low, high = np.percentile(disp.disparity[disp.valid], (2, 98))
    return float((high - low) / disp.disparity.shape[1])


def edges_follow_colour(left: np.ndarray, disp: Disparity) -> float | None:
    """The correlation of the disparity's fine structure with the left view's, over the image:
    texture copied into depth (a depth from colour) correlates."""
    if disp.valid.sum() < _MIN_PIXELS:
        return None
    depth = np.abs(high_pass(background_disparity(disp), 2.0)).ravel()
    colour = np.abs(high_pass(gray(left), 2.0)).ravel()
    if depth.std() < 1e-6 or colour.std() < 1e-6:
        return None
    return float(np.corrcoef(depth, colour)[0, 1])


def vertical_residual(disp: Disparity) -> float | None:
    """The median |vertical disparity| of the trusted pixels, px (a horizontal warp: 0)."""
    mask = trusted(disp)
    if mask.sum() < _MIN_PIXELS:
        return None
    return float(np.median(np.abs(disp.vertical[mask])))


def texture_share(left: np.ndarray) -> float:
    """The share of the left view with texture (a flat scene gives little evidence)."""
    g = cv2.GaussianBlur(gray(left), (0, 0), 1.0)
    magnitude = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    return float((magnitude > 8.0).mean())
