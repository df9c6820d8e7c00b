"""Which of SGBM's raw matches to trust, and how far: the two directions' cross-check and the
texture under each match, and the masks of what rests on a match.

Takes SGBM's raw disparities of a view pair's two directions (float32, x_b = x_a - d, NaN where
it found none) and the grey view; `cross_checked` returns the masks of the matches the other
direction confirms, `match_support` each match's weight in [0, 1] (its inverse variance up to a
cap), which the membrane fill (`sgbm_fill`) takes as its data term, and `match_masks` the pixels
that rest on a textured, confirmed match and those filled where the other view did not confirm
one (the EXR's `matched` channel, and what the `valid` mask leaves out). `nan_to` is the fast NaN
replacement both steps need.
"""

from __future__ import annotations

import cv2
import numpy as np

from .base import pixel_grid


def cross_checked(d_ab: np.ndarray, d_ba: np.ndarray,
                  tolerance_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Where each direction's raw disparity is confirmed by the other: a pixel's match in the
    other view points back to it within `tolerance_px`. Disparities here are SGBM's (x_b = x_a -
    d), so a consistent pair has d_ba(x - d_ab) = -d_ab."""
    xs, ys = pixel_grid(*d_ab.shape)
    masks = []
    for own, other in ((d_ab, d_ba), (d_ba, d_ab)):
        back = cv2.remap(nan_to(other, np.inf), xs - nan_to(own, 0.0), ys,
                         cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=np.inf)
        with np.errstate(invalid="ignore"):
            masks.append(np.abs(back + own) <= tolerance_px)
    return masks[0], masks[1]


def nan_to(disparity: np.ndarray, value: float) -> np.ndarray:
    """A copy of a float32 disparity (finite or NaN, as `_match` gives it) with `value` for
    NaN: what np.nan_to_num gives such an array, 30x faster (1 ms against 0.03 ms at 400x225;
    it runs several times a frame)."""
    out = disparity.copy()
    cv2.patchNaNs(out, value)
    return out


_SUPPORT_WINDOW = 5


def match_support(gray: np.ndarray, agreed: np.ndarray, texture: float) -> np.ndarray:
    """How far a cross-checked match is trusted, in [0, 1]: the image's horizontal gradient
    energy under it (5x5, image in [0, 1]) over `texture`, capped at 1; 0 where the directions
    disagree. A stereo match is constrained by horizontal gradient alone, and its variance falls
    as that energy grows, so this is its inverse variance up to the cap. A flat area gets no
    weight at all: there SGBM's values come from its path aggregation, not from the image
    (on a flat grey wall a weight floor of 0.05 pulled the fill 2.2 px off the truth)."""
    support = texture_weight(gray, texture)
    support *= agreed  # as np.where(agreed, support, 0) (energy >= 0), without its branches
    return support


def texture_weight(gray: np.ndarray, texture: float) -> np.ndarray:
    """The horizontal gradient energy under each pixel (5x5, image in [0, 1]) over `texture`,
    capped at 1: `match_support` before the cross-check, which a match needs to count."""
    image = gray.astype(np.float32)
    image /= 255
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3)
    gx *= gx
    energy = cv2.boxFilter(gx, -1, (_SUPPORT_WINDOW, _SUPPORT_WINDOW))
    np.maximum(energy, 0, out=energy)  # in place, each step as out of place (float32)
    energy /= np.float32(texture)
    return np.minimum(energy, 1, out=energy)


# A match rests on texture where its weight is at least this: the fill then keeps at least half
# of it (`sgbm_fill.fill_weak` blends match and membrane by the weight).
MATCHED_WEIGHT = 0.5


def match_masks(agreed: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which pixels of one direction rest on a match (`matched`: cross-checked, with texture
    under it: `weight` is `texture_weight`), and which were filled where texture was (`unsure`:
    the other direction did not confirm the pixel's match).

    A textured pixel whose own match the other view does not confirm is what an occlusion looks
    like: the other view cannot see it, so nothing there can be matched, and the membrane fills
    it from its neighbours, the foreground's beside a depth edge as often as the background's.
    Both directions fill it alike and the left-right check passes it: on the ground-truth sets
    29 % of these pixels (Middlebury) and 20 % (FlyingThings3D) were more than 3 px off, against
    7 % and 3 % of all the pixels the check passes. A textureless pixel's fill follows the
    surface around it and stays."""
    textured = weight >= MATCHED_WEIGHT
    matched = agreed & textured
    unsure = textured & ~agreed
    return matched, unsure
