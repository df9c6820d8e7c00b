"""Both flows of a view pair from a stereo network, which returns one disparity d >= 0 per pixel.

A stereo network (RAFT-Stereo, CREStereo, IGEV, ...) matches the left view against the right
one over d = x_left - x_right in [0, R], R its range. Real stereo video has disparities of both
signs (towed-in rigs, a convergence plane inside the scene) and spans more or less than R, so
each pair is first measured: the format stage's sparse matches (ORB, level and coherent) give
its lowest and highest disparity. The right view is then shifted by s whole pixels,
right_s(x) = right(x - s), so that the model sees d - s in [0, R], and s is added back to what it
returns. A pair that spans more than R gets two passes, shifted for its low and its high end,
and each pixel takes the pass whose disparity lines it up with the other view better; one that
spans more than twice R is refused with the numbers, never clipped. Sparse matches can miss the
nearest or farthest surface (on FlyingThings3D at 320 px they spanned 11..24 px of a true
0.5..51): where more than 2 % of the model's disparities sit at an end of the range it was
given, the window is widened by half a range that way and the pair matched again. (Below 2 %
it goes unseen: there the 1.6 % of pixels beyond a range of 48 came back at its end. At 0.5 %
the strip a shift brings in and the occlusions tripped it on ordinary pairs.)

The right view's disparity, for the left-right check, is the same model's on the mirrored pair
(both views flipped and swapped: the right view becomes a left one, with the same disparities).
A stereo network has no vertical channel: v is the rig's misalignment, measured as the sgbm
backend measures it (`misalignment.rig_vertical`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .base import pixel_grid

__all__ = ["EDGE_PX", "DisparitySpreadError", "StereoSettings", "clipped_ends",
           "disparity_window", "pick_better", "plan_shifts", "shift_columns", "stereo_pair_flows"]

_MIN_WINDOW_MATCHES = 12  # fewer sparse matches: the pair's range is not measured
# The sparse matches run on views at most this wide: the window needs a few pixels' precision
# (a margin is added), and at 640 px ORB and its matching cost more than a small model's pass.
_WINDOW_WIDTH = 320
_WINDOW_PERCENTILES = (1.0, 99.0)  # of the sparse matches' disparities: a stray match is ignored
_PICK_WINDOW = 5  # px, the patch that compares two passes' disparities
EDGE_PX = 2.0  # at the model's size: a disparity this close to an end of its range is clipped
_CLIPPED_FRACTION = 0.02  # of the view at an end: the window missed disparities there
_WIDENINGS = 2  # times the window may be widened before the pair is refused


class DisparitySpreadError(ValueError):
    """A pair's disparities span more than two passes of the model can cover."""


@dataclass(frozen=True)
class StereoSettings:
    """How the model's disparities are taken, in pixels of the images given to it."""

    reach_px: float  # the model's range R at the images' size
    margin_px: float  # added either side of the sparse matches' range
    edge_px: float  # a disparity this close to an end of the range is taken as clipped
    vertical_search_px: int  # 0: no vertical channel
    vertical_window: int
    vertical_scale: float  # of the view, where the misalignment is measured


DisparityRunner = Callable[[Sequence[tuple[np.ndarray, np.ndarray]]], list[np.ndarray]]


def stereo_pair_flows(left: np.ndarray, right: np.ndarray, disparities: DisparityRunner,
                      settings: StereoSettings) -> tuple[np.ndarray, np.ndarray]:
    """flow(left, right) and flow(right, left), float32 (H, W, 2), from `disparities`, which runs
    the model on pairs of images and returns each pair's d = x_first - x_second (H, W) in the
    images' pixels (the model's sign and scale already applied)."""
    reach, margin = settings.reach_px, settings.margin_px
    window = disparity_window(left, right) or (margin, reach - margin)  # none: the model's own
    for widening in range(_WIDENINGS + 1):
        shifts = plan_shifts(window, reach, margin)
        d_left, d_right = _matched(left, right, shifts, disparities)
        low, high = clipped_ends(d_left, shifts, reach, settings.edge_px)
        if not (low or high):
            break
        if widening == _WIDENINGS:
            raise DisparitySpreadError(
                f"the model's disparities still reach the ends of its range after widening it "
                f"{_WIDENINGS} times ({shifts[0]:g}..{shifts[-1] + reach:.0f} px): the views' "
                "disparities lie beyond it; set [flow.options] max_disparity_px to the range "
                "the model was trained for, or lower [stereo_checks] working_width")
        window = (window[0] - reach / 2 * low, window[1] + reach / 2 * high)
    u_lr, u_rl = -d_left, d_right
    v_lr, v_rl = _vertical(left, right, (u_lr, u_rl), settings)
    return np.dstack([u_lr, v_lr]).astype(np.float32), np.dstack([u_rl, v_rl]).astype(np.float32)


def _matched(left: np.ndarray, right: np.ndarray, shifts: list[int],
             disparities: DisparityRunner) -> tuple[np.ndarray, np.ndarray]:
    """The left and right views' disparities, one batch of the pair and the mirrored pair per
    shift, the better pass per pixel where there are two."""
    mirrored = (np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1]))
    pairs = [pair for s in shifts
             for pair in ((left, shift_columns(right, s)),
                          (mirrored[0], shift_columns(mirrored[1], s)))]
    found = disparities(pairs)
    d_left = [found[2 * i] + s for i, s in enumerate(shifts)]
    d_right = [np.ascontiguousarray(found[2 * i + 1][:, ::-1]) + s for i, s in enumerate(shifts)]
    if len(shifts) == 1:
        return d_left[0], d_right[0]
    return pick_better(d_left, left, right), pick_better(d_right, right, left, sign=-1)


def clipped_ends(disparity: np.ndarray, shifts: list[int], reach_px: float,
                 edge_px: float) -> tuple[bool, bool]:
    """Whether more than 2 % of the disparities sit within `edge_px` of the low or the high end
    of the range the passes covered: the truth goes on beyond that end."""
    low = float(np.mean(disparity <= shifts[0] + edge_px))
    high = float(np.mean(disparity >= shifts[-1] + reach_px - edge_px))
    return low > _CLIPPED_FRACTION, high > _CLIPPED_FRACTION


def disparity_window(left: np.ndarray, right: np.ndarray) -> tuple[float, float] | None:
    """The pair's lowest and highest disparity (1st and 99th percentiles of its coherent sparse
    matches, found on views at most 320 px wide), or None where too few keypoints match to
    say."""
    from ..recipe import StereoFormatConfig
    from ..stages.stereo_format import coherent_matches

    scale = min(1.0, _WINDOW_WIDTH / left.shape[1])
    if scale < 1:
        size = (_WINDOW_WIDTH, max(1, round(left.shape[0] * scale)))
        left, right = (cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (left, right))
    matches = coherent_matches(left, right, StereoFormatConfig())
    if len(matches.dx) < _MIN_WINDOW_MATCHES:
        return None
    low, high = np.percentile(-matches.dx, _WINDOW_PERCENTILES) / scale  # d = x_left - x_right
    return float(low), float(high)


def plan_shifts(window: tuple[float, float] | None, reach_px: float,
                margin_px: float) -> list[int]:
    """The whole-pixel shifts s, one per pass, that bring the window (widened by the margin)
    into the model's [0, reach_px]: no shift where it lies there already, else the smallest one,
    two where it is wider than the range. No window (a pair without keypoints): the model's own
    range, unshifted."""
    if window is None:
        return [0]
    low, high = window[0] - margin_px, window[1] + margin_px
    if high - low <= reach_px:
        first, last = math.ceil(high - reach_px), math.floor(low)  # every s in between fits
        return [min(max(0, first), last)]
    if high - low <= 2 * reach_px:
        return [math.floor(low), math.ceil(high - reach_px)]
    raise DisparitySpreadError(
        f"the views' disparities span {window[0]:.0f}..{window[1]:.0f} px ({high - low:.0f} px "
        f"with the {margin_px:g} px margins), more than two passes of the model's range "
        f"({reach_px:.0f} px at this size) cover; set [flow.options] max_disparity_px to the "
        "range the model was trained for, or lower [stereo_checks] working_width"
    )


def shift_columns(image: np.ndarray, shift: int) -> np.ndarray:
    """image(x - shift) at every x: content moved right by `shift` px (left where negative),
    the first or last column repeated into the gap."""
    if shift == 0:
        return image
    columns = np.clip(np.arange(image.shape[1]) - shift, 0, image.shape[1] - 1)
    return np.ascontiguousarray(image[:, columns])


def pick_better(candidates: Sequence[np.ndarray], first: np.ndarray, second: np.ndarray,
                sign: int = 1) -> np.ndarray:
    """Per pixel, the candidate disparity under which `first` matches `second` best (5x5 mean
    absolute grey difference, second sampled at x - sign * d): of two passes with different
    shifts, each right only where the truth lies in its range, the one that lines the views up."""
    a, b = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(np.float32) for x in (first, second))
    xs, ys = pixel_grid(*a.shape)
    best, best_cost = candidates[0].copy(), None
    for d in candidates:
        warped = cv2.remap(b, xs - sign * d, ys, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        cost = cv2.blur(cv2.absdiff(a, warped), (_PICK_WINDOW, _PICK_WINDOW))
        if best_cost is None:
            best_cost = cost
            continue
        better = cost < best_cost
        best[better] = d[better]
        best_cost = np.minimum(cost, best_cost)
    return best


def _vertical(left: np.ndarray, right: np.ndarray, u: tuple[np.ndarray, np.ndarray],
              settings: StereoSettings) -> tuple[np.ndarray, np.ndarray]:
    if settings.vertical_search_px <= 0:
        zero = np.zeros(left.shape[:2], np.float32)
        return zero, zero
    from .misalignment import rig_vertical

    # Measured at the sgbm backend's scale (0.625 by default): the field is a smooth quadratic,
    # so a smaller view loses nothing, and the search costs as much as the model at full size.
    h, w = left.shape[:2]
    size = (max(16, round(w * settings.vertical_scale)), max(8, round(h * settings.vertical_scale)))
    gray = [cv2.resize(cv2.cvtColor(x, cv2.COLOR_RGB2GRAY), size, interpolation=cv2.INTER_AREA)
            for x in (left, right)]
    small_u = tuple(cv2.resize(x, size, interpolation=cv2.INTER_LINEAR) * (size[0] / w)
                    for x in u)
    v_lr, v_rl = rig_vertical(gray[0], gray[1], small_u, settings.vertical_search_px,
                              settings.vertical_window)
    return tuple(cv2.resize(v, (w, h), interpolation=cv2.INTER_LINEAR) * (h / size[1])
                 for v in (v_lr, v_rl))
