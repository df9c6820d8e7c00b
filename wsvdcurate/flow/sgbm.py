"""Stereo matching for rectified view pairs: OpenCV's semi-global matcher, cross-checked, filled
along surfaces and snapped to image edges, then a vertical search.

The default disparity backend. DIS, a general optical flow, finds disparities up to about 8 % of
the view width and fails beyond, or where the convergence plane lies inside the scene (signed
disparities), even when started from the right answer. A stereo pair is a 1-D search: SGBM covers
a signed range of +-`max_disparity` of the width in one pass. Its raw matches have two failures
the left-right check cannot see, because both directions make them alike, and the steps after it
remove them:

- On textureless surfaces SGBM's paths carry disparity in streaks. Each direction's matches
  count only where the other direction confirms them (`cross_checked`), weighted by the
  horizontal texture under them (`match_support`); an edge-aware membrane through the trusted
  ones fills the rest (`fill_weak`), so a slanted wall between two outlines comes out as that
  wall. A large textureless surface whose outline's matches agree on one plane takes that plane
  (`fit_flat_surfaces`): the membrane flattens where the view cuts a surface off, and the two
  views, cut differently, then disagree.
- At depth edges a matching window sides with the stronger texture, and a foreground's disparity
  spills onto the background. Each pixel takes the disparity of whichever neighbour along its row
  matches it best (grey levels, 3x3) (`reselect_at_edges`).

Against ground truth at 640 px (FlyingThings3D, Middlebury, KITTI) these steps took the mean
error on FlyingThings from 2.3-2.5 to 0.9-1.0 px and its left-right fraction from 0.66-0.70 to
0.80-0.82 (0.88-0.89 visible), and Middlebury's and KITTI's error down a little; see
`tests/test_hard_stereo.py`.

`flow(a, b)` keeps the flow contract: a(x, y) ~ b(x + u, y + v); `stereo_flows(left, right)`
returns both directions at once. SGBM runs at `scale` of the view (0.625: 400 px of a 640 px
view, a quarter of full resolution's cost; half resolution gave 0.2-0.4 px more error and
three-quarters cost 1.6 times as much for 0.1-0.2 px less), and its result is brought back to
the view's size. It has no vertical component, so v is measured afterwards by a small search
along y at the matched position and fitted as the rig's misalignment, where a real vertical
misalignment shows and an unconstrained flow cannot invent one. A rig's misalignment belongs to
the shot: the pipeline measures it on the shot's middle frame and matches every kept frame on it
(`stereo_flows_on_rig`, option `misalignment = "shot"`), which saves the search and the fit, a
tenth of a frame's matching, on every frame but one. A shot's frames are also not searched
over the whole +-`max_disparity`: SGBM's cost is proportional to the disparities it searches,
and the Middlebury, KITTI and FlyingThings3D clips of the tests span a fifth to two fifths of
it. Each frame measures its own span first, with SGBM at a quarter of the size (a sixty-fourth
of the work: a sixteenth of the pixels, a quarter of the disparities), and is searched over
that span and a margin (option `search_range = "coarse"`). A frame whose agreed matches crowd
the margin's outer half (a thin near object the coarse match missed) is matched again over the
full range, so that nothing is cut off; where the shot's middle frame does so, all its frames
search the full range (`rig_for_shot`). A single pair, and a shot's check, search the full
range.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import qdldl
import scipy.sparse
from threadpoolctl import ThreadpoolController

from . import pixel_grid

# The misalignment fit's least squares are small: OpenBLAS's threads only spin on them (a pair
# took 145 ms with 2 BLAS threads on 2 cores, 63 ms with one, when the fill's solve was LAPACK's
# too), so the backend runs them on one, whatever the process allows elsewhere.
_BLAS = ThreadpoolController()

# The rig's vertical misalignment: v = c . (1, x, y, x^2, xy, y^2) px of the view matched, with x
# and y from -0.5 to 0.5 across it (`fit_misalignment`).
Misalignment = tuple[float, ...]
NO_MISALIGNMENT: Misalignment = (0.0,) * 6
# What a shot's check hands its frames (`rig_for_shot`): the misalignment's 6 coefficients and,
# with search_range "coarse", a 7th: 1 where the shot's frames search their own span, 0 where its
# middle frame, searched so, crowded its window and so they search the full range. A rig of 6
# (measured on a single pair, or cached by an earlier version) lets each frame decide alone.
Rig = tuple[float, ...]
_MISALIGNMENT_PER = ("shot", "frame")
_SEARCH_RANGES = ("coarse", "full")

# The disparities a shot's frame is searched over: the span of its cross-checked matches at
# 1/_COARSE of the matching size (_SPAN_PERCENTILES), widened either way by a quarter of it, at
# least _SPAN_MARGIN_PX at the matching scale. A frame whose agreed matches crowd the outer half
# of that margin (more than _CROWDED of them) is matched again over the full range: beyond the
# window a match would have been cut off.
_COARSE = 4
_SPAN_PERCENTILES = (1.0, 99.0)
_SPAN_MIN_MATCHES = 100  # fewer agreed coarse matches: the full range
_SPAN_MARGIN_PX = 12
_SPAN_MARGIN = 0.25
_CROWDED = 0.005

_MODES = {
    "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
}


class SgbmStereo:
    """Semi-global matching over a signed disparity range, every setting in the provenance."""

    BACKEND_NAME = "sgbm"
    THREAD_SAFE = True  # one instance may match pairs on several threads at once

    def __init__(
        self,
        max_disparity: float = 0.16,
        scale: float = 0.625,
        block_size: int = 3,
        smoothness: tuple[int, int] = (8, 32),
        mode: str = "3way",
        vertical_search_px: int = 3,
        vertical_window: int = 7,
        cross_check_px: float = 0.35,
        support_texture: float = 1e-3,
        fill_smoothness: float = 0.25,
        fill_scale: float = 0.25,
        plane_min_area: float = 0.01,
        reselect_px: int = 8,
        misalignment: str = "shot",
        search_range: str = "coarse",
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
        if not 0 < fill_scale <= 1:
            raise ValueError(f"fill_scale {fill_scale} must lie in (0, 1] (of the matching size)")
        if misalignment not in _MISALIGNMENT_PER:
            raise ValueError(f"misalignment {misalignment!r}: use one of {_MISALIGNMENT_PER} "
                             "(measured once per shot on its middle frame, or on every frame)")
        if search_range not in _SEARCH_RANGES:
            raise ValueError(f"search_range {search_range!r}: use one of {_SEARCH_RANGES} (a "
                             "shot's frames over the span a quarter-size match of each finds, "
                             "or over the full +-max_disparity)")
        if not 0 <= plane_min_area < 1:
            raise ValueError(f"plane_min_area {plane_min_area} is a fraction of the view: use a "
                             "value in [0, 1), 0 to fill every surface with the membrane alone")
        self.max_disparity, self.scale, self.block_size = max_disparity, scale, block_size
        self.smoothness, self.mode = tuple(smoothness), mode
        self.vertical_search_px, self.vertical_window = vertical_search_px, vertical_window
        self.cross_check_px, self.support_texture = cross_check_px, support_texture
        self.fill_smoothness = fill_smoothness
        self.fill_scale, self.reselect_px = fill_scale, reselect_px
        self.plane_min_area = plane_min_area
        self.misalignment = misalignment
        self.search_range = search_range

    def stereo_flows(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both flows of a view pair, left to right and right to left, computed together: each
        direction's matches count only where the other direction confirms them."""
        flow_lr, flow_rl, _ = self.stereo_flows_on_rig(left, right)
        return flow_lr, flow_rl

    def stereo_flows_on_rig(
        self, left: np.ndarray, right: np.ndarray, rig: Misalignment | None = None
    ) -> tuple[np.ndarray, np.ndarray, Misalignment]:
        """Both flows, and the rig's vertical misalignment they use (in pixels of these views).

        A rig's misalignment belongs to the shot, not to a frame: given `rig` (measured on
        another frame of the same shot, at this size), the vertical search and fit are skipped
        and v is that field, unless the backend's `misalignment` option is "frame"; and the pair,
        a shot's frame, is searched over the span of disparities it covers (`horizontal`),
        unless `search_range` is "full". Without it, the misalignment is measured on this pair
        and the full range searched."""
        if left.shape != right.shape:
            raise ValueError(f"flow needs two images of one size, got {left.shape} and "
                             f"{right.shape}")
        small = self.matching_views(left, right)
        h, w = left.shape[:2]
        to_view = w / small[0].shape[1]  # view pixels per matching pixel
        narrow = rig is not None and self.search_range == "coarse" and searches_span(rig)
        with _BLAS.limit(limits=1, user_api="blas"):
            u = self.horizontal(small[0], small[1], narrow)
            if rig is None or self.misalignment == "frame":
                measured = vertical_offset(small[0], small[1], u[0], self.vertical_search_px,
                                           self.vertical_window)
                fitted = fit_misalignment(measured, small[0], self.vertical_search_px)
                rig = tuple(c * to_view for c in fitted)
            v = self.vertical(u, rig[:6], to_view)
        reach = round(self.reselect_px * self.scale)
        flows = []
        for i in (0, 1):
            flow = reselect_at_edges(small[i], small[1 - i], np.dstack([u[i], v[i]]), reach)
            flow = cv2.resize(flow, (w, h), interpolation=cv2.INTER_LINEAR)
            flow *= to_view
            flows.append(flow)
        return flows[0], flows[1], rig

    def matching_views(self, left: np.ndarray, right: np.ndarray) -> list[np.ndarray]:
        """The pair in grey at the matching size (`scale` of theirs, area-averaged)."""
        gray = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) if x.ndim == 3 else x for x in (left, right)]
        h, w = gray[0].shape
        size = (max(16, round(w * self.scale)), max(8, round(h * self.scale)))
        return [cv2.resize(g, size, interpolation=cv2.INTER_AREA) if size != (w, h) else g
                for g in gray]

    def horizontal(self, left: np.ndarray, right: np.ndarray, narrow: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """u of both directions at the images' size: SGBM's cross-checked matches, weighted by
        their texture, with the rest filled along the surfaces they lie on.

        Over +-max_disparity of the width, or, `narrow`, over the span a quarter-size match of
        the pair finds and a margin (`coarse_span`, `search_window`): SGBM's cost is
        proportional to the disparities searched. Where the pair's agreed matches then crowd
        the margin, it is matched again over the full range."""
        full = self.full_range(left.shape[1])
        searched = self.span_search(left, right) if narrow else None
        if searched is not None and not searched.crowded:
            raw, agreed = searched.raw, searched.agreed
        else:
            raw = [self._match(left, right, full), self._match(right, left, full)]
            agreed = cross_checked(raw[0], raw[1], self.cross_check_px)
        u_lr, u_rl = (
            -fill_weak(d, match_support(gray, ok, self.support_texture), gray, other,
                       self.fill_smoothness, self.fill_scale, self.plane_min_area)
            for d, ok, gray, other in zip(raw, agreed, (left, right), (right, left), strict=True))
        return u_lr, u_rl

    def full_range(self, width: int) -> tuple[int, int]:
        """The disparities (low, high) a pair `width` px wide is searched over in full."""
        reach = max(8, int(np.ceil(self.max_disparity * width / 8)) * 8)
        return -reach, reach - 1

    def span_search(self, left: np.ndarray, right: np.ndarray) -> SpanSearch | None:
        """Both directions matched over the span of disparities the pair covers (`coarse_span`)
        and a margin (`search_window`), and whether their agreed matches crowd that window;
        None where it is the full range (too few coarse matches, or a span that fills it)."""
        full = self.full_range(left.shape[1])
        span = self.coarse_span(left, right, full[1] + 1)
        window = full if span is None else search_window(span, full)
        if window == full:
            return None
        raw = [self._match(left, right, window), self._match(right, left, (-window[1], -window[0]))]
        agreed = cross_checked(raw[0], raw[1], self.cross_check_px)
        return SpanSearch(raw, agreed, crowds_window(raw[0], agreed[0], span, window, full))

    def rig_for_shot(self, left: np.ndarray, right: np.ndarray, rig: Rig) -> Rig:
        """The rig a shot's frames are matched on, from its middle frame (`left`, `right`, and
        the misalignment `rig` its full match measured): with search_range "coarse", whether the
        middle frame, searched over its own span as the frames would be, crowded that window. If
        it did, every frame of the shot searches the full range: on the real VR180 clip 71 of 75
        frames crowded theirs and each was then matched three times (a third slower than the
        full search alone), where they now are matched once."""
        if self.search_range != "coarse":
            return rig
        searched = self.span_search(*self.matching_views(left, right))
        return (*rig[:6], 0.0 if searched is not None and searched.crowded else 1.0)

    def coarse_span(self, left: np.ndarray, right: np.ndarray,
                    reach: int) -> tuple[float, float] | None:
        """The span of a pair's disparities at its size (_SPAN_PERCENTILES of the cross-checked
        matches), from SGBM at 1/_COARSE of it over +-`reach` / _COARSE: a sixteenth of the
        pixels and a quarter of the disparities of the match itself. None where too few
        matches agree to say."""
        h, w = left.shape
        size = (max(16, w // _COARSE), max(8, h // _COARSE))
        small = [cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (left, right)]
        coarse_reach = max(8, -(-reach // (8 * _COARSE)) * 8)
        coarse = (-coarse_reach, coarse_reach - 1)
        raw = [self._match(small[0], small[1], coarse), self._match(small[1], small[0], coarse)]
        matches = raw[0][cross_checked(raw[0], raw[1], self.cross_check_px)[0]]
        if matches.size < _SPAN_MIN_MATCHES:
            return None
        low, high = np.percentile(matches, _SPAN_PERCENTILES) * (w / size[0])
        return float(low), float(high)

    def vertical(self, u: tuple[np.ndarray, np.ndarray], rig: Misalignment,
                 to_view: float) -> tuple[np.ndarray, np.ndarray]:
        """v of both directions at the matching size, `to_view` view pixels per pixel
        (`vertical_of_rig`)."""
        return vertical_of_rig(u, rig, to_view)

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a to b alone: both directions are matched all the same, as each vets the other."""
        return self.stereo_flows(a, b)[0]

    def flow_many(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        return [self.flow(a, b) for a, b in pairs]

    def _match(self, a: np.ndarray, b: np.ndarray, window: tuple[int, int]) -> np.ndarray:
        """SGBM's disparity (= -u) at the images' size over the disparities `window` (low,
        high, both searched), float32, NaN where it found none."""
        low, high = window
        count = -(-(high - low + 1) // 16) * 16  # SGBM searches a multiple of 16
        high = low + count - 1
        # SGBM leaves the first high + 1 columns unset (a match there would fall left of b) and
        # the last -low of a signed range: padding by those keeps every column searched whole.
        left_pad, right_pad = max(0, high + 1), max(0, -low)
        matcher = _matcher(low, count, self.block_size, self.smoothness, self.mode)
        padded = [cv2.copyMakeBorder(x, 0, 0, left_pad, right_pad, cv2.BORDER_REPLICATE)
                  for x in (a, b)]
        raw = matcher.compute(*padded)[:, left_pad:left_pad + a.shape[1]]
        disparity = raw.astype(np.float32) / 16  # SGBM's fixed point: 4 fractional bits
        disparity[disparity < low] = np.nan
        return disparity

    def provenance(self) -> dict[str, Any]:
        return {"backend": self.BACKEND_NAME, "opencv": cv2.__version__, "options": {
            "max_disparity": self.max_disparity, "scale": self.scale,
            "block_size": self.block_size, "smoothness": list(self.smoothness),
            "mode": self.mode, "vertical_search_px": self.vertical_search_px,
            "vertical_window": self.vertical_window, "cross_check_px": self.cross_check_px,
            "support_texture": self.support_texture, "fill_smoothness": self.fill_smoothness,
            "fill_scale": self.fill_scale, "plane_min_area": self.plane_min_area,
            "reselect_px": self.reselect_px, "misalignment": self.misalignment,
            "search_range": self.search_range,
        }}


_MATCHERS = threading.local()  # an OpenCV matcher keeps scratch buffers: one per thread


def _matcher(low: int, count: int, block: int, smoothness: tuple[int, int], mode: str) -> Any:
    key = (low, count, block, smoothness, mode)
    matchers = _MATCHERS.__dict__.setdefault("by_key", {})
    if key not in matchers:
        if len(matchers) >= 8:
            matchers.clear()
        p1, p2 = smoothness
        # No uniqueness or speckle filtering here: the left-right check downstream decides
        # validity the same way for every backend.
        matchers[key] = cv2.StereoSGBM.create(
            minDisparity=low, numDisparities=count, blockSize=block,
            P1=p1 * block * block, P2=p2 * block * block, disp12MaxDiff=-1, uniquenessRatio=0,
            speckleWindowSize=0, mode=_MODES[mode],
        )
    return matchers[key]


@dataclass(frozen=True)
class SpanSearch:
    """A pair's SGBM disparities (both directions) over its own span, where they agree, and
    whether the agreed ones crowd the window's margin (`crowds_window`)."""

    raw: list[np.ndarray]
    agreed: tuple[np.ndarray, np.ndarray]
    crowded: bool


def searches_span(rig: Rig) -> bool:
    """Whether a shot's frames search their own span (`Rig`): a rig of 6 leaves it to each."""
    return len(rig) < 7 or rig[6] > 0.5


def search_window(span: tuple[float, float], full: tuple[int, int]) -> tuple[int, int]:
    """The disparities (low, high, in whole pixels) a frame is searched over, given the span of
    its disparities: the span and a margin either way, within `full`."""
    margin = max(_SPAN_MARGIN_PX, _SPAN_MARGIN * (span[1] - span[0]))
    low = max(full[0], int(np.floor(span[0] - margin)))
    high = min(full[1], int(np.ceil(span[1] + margin)))
    return (low, high) if low < high else full


def crowds_window(disparity: np.ndarray, agreed: np.ndarray, span: tuple[float, float],
                  window: tuple[int, int], full: tuple[int, int]) -> bool:
    """Whether a pair's agreed matches lie in the outer half of the window's margin (more than
    _CROWDED of them) on a side where the window does not reach the full range's end: beyond
    the window, a match would have been cut off."""
    matches = disparity[agreed]
    if matches.size == 0:
        return False
    crowded = 0
    if window[0] > full[0]:
        crowded += (matches < (window[0] + span[0]) / 2).sum()
    if window[1] < full[1]:
        crowded += (matches > (window[1] + span[1]) / 2).sum()
    return bool(crowded > _CROWDED * matches.size)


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
    image = gray.astype(np.float32) / 255
    gx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=3)
    energy = np.maximum(cv2.boxFilter(gx * gx, -1, (_SUPPORT_WINDOW, _SUPPORT_WINDOW)), 0)
    support = np.minimum(energy / texture, 1)
    support *= agreed  # as np.where(agreed, support, 0) (energy >= 0), without its branches
    return support


_EDGE_CONTRAST = 8.0  # grey levels: neighbours this different are 1/e coupled in the fill
_EDGE_LEAK = 1e-3     # the coupling left across the strongest edge, so no region floats free


def fill_weak(disparity: np.ndarray, support: np.ndarray, gray: np.ndarray, other: np.ndarray,
              smoothness: float, fill_scale: float, plane_min_area: float) -> np.ndarray:
    """The disparity with its weakly supported pixels replaced by an edge-aware membrane through
    the supported ones: at `fill_scale` of the size, x minimises
    sum support (x - d)^2 + smoothness sum coupling (x_i - x_j)^2 over 4-neighbours, coupled
    strongly within a surface and weakly across an image edge.

    On a textureless surface (a painted wall, the side of a box) SGBM's paths carry disparity in
    streaks that the left-right check cannot tell from the truth: both directions streak alike.
    The membrane replaces them with what the surface's supported outline implies, and a slanted
    plane between two outlines comes out as that plane. Where a surface's outline is only partly
    in view, the membrane flattens towards the open side; textureless surfaces of at least
    `plane_min_area` of the image take the plane their outline's matches agree on instead, where
    it lines them up with `other`, the other view (`fit_flat_surfaces`). Fully supported pixels
    keep their match; the others blend it with the fill by their support.
    """
    h, w = disparity.shape
    coarse = (max(4, round(w * fill_scale)), max(4, round(h * fill_scale)))
    weight = (support * np.isfinite(disparity)).astype(np.float32, copy=False)  # support >= 0
    known = nan_to(disparity, 0.0)
    total = cv2.resize(weight * known, coarse, interpolation=cv2.INTER_AREA)
    count = cv2.resize(weight, coarse, interpolation=cv2.INTER_AREA)
    guide = cv2.resize(gray, coarse, interpolation=cv2.INTER_AREA).astype(np.float64)
    membrane = _solve_membrane(total.astype(np.float64), count.astype(np.float64), guide,
                               smoothness)
    membrane = membrane.astype(np.float32)
    if coarse != (w, h):
        membrane = cv2.resize(membrane, (w, h), interpolation=cv2.INTER_LINEAR)
    if plane_min_area > 0:
        fit_flat_surfaces(membrane, known, weight, gray, other, plane_min_area)
    return (weight * known + (1 - weight) * membrane).astype(np.float32)


_FLAT_SUPPORT = 0.1     # a flat pixel: its match is trusted at most this much ...
_FLAT_GRADIENT = 6.0    # ... and its grey level changes by at most this much a pixel
_ANCHOR_SUPPORT = 0.5   # the matches a surface's plane is fitted to
_ANCHOR_RING = 4        # px around the flat surface where they are looked for
_PLANE_INLIER_PX = 0.5  # at the matching scale
_PLANE_MIN_INLIERS = 40
_PLANE_MIN_AGREEMENT = 0.5  # of the outline's matches within _PLANE_INLIER_PX of the plane
_PLANE_MIN_SPREAD = 0.05    # their spread across the surface (std over its extent): no lines
_PLANE_HYPOTHESES = 100
_PLANE_SCORED = 256      # matches each hypothesis is scored on
_PLANE_PRECHECK = 0.3    # of them, for the best hypothesis before refinement
_PLANE_REFINE_ROUNDS = 10
_PLANE_REFINED = 1024    # matches the refinement weighs (an even subsample)
_PLANE_SETTLED_PX = 1e-2  # the refinement stops once the plane moves less across the outline
_OUTLINE_BAND = 4        # px: the surface's own pixels this close to its outline must match
_OUTLINE_COST_MAX = 3.0  # the other view under the plane within this (mean grey levels) ...
_OUTLINE_COST_RATIO = 1.3  # ... and about as well as under the membrane
_OUTLINE_COST_SLACK = 0.5
_BAND_KERNEL = np.ones((2 * _OUTLINE_BAND + 1,) * 2, np.uint8)


def fit_flat_surfaces(fill: np.ndarray, disparity: np.ndarray, support: np.ndarray,
                      gray: np.ndarray, other: np.ndarray, min_area: float) -> None:
    """Overwrite `fill`, in place, with a plane on each large textureless surface whose outline's
    trusted matches agree on one.

    A flat surface (little support, little grey-level change) bigger than `min_area` of the
    image is a connected region; the matches around it (within 4 px) are its outline's. A plane
    through them (RANSAC, then iteratively reweighted least squares with Cauchy weights, so
    that the matches of the surfaces beside it count for little) is taken where at least half of
    them lie within 0.5 px of it and they spread across the surface, not along one line, and
    where it lines the surface's outline up with `other`, the other view: within 3 grey levels,
    and about as well as the membrane does (`_explains_outline`).

    The membrane is a plane only where the outline closes around the surface. A surface that
    runs off the view, like the top of a box cut by the image's corner, has no outline on that
    side, and the membrane flattens towards it: on FlyingThings3D's box that left the far corner
    3-5 px short in the left view and 1.5 px in the right, and the left-right check dropped it.
    The plane continues the surface, in both views alike.
    """
    h, w = disparity.shape
    edge = cv2.magnitude(cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3),
                         cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)) / 8
    flat = ((support <= _FLAT_SUPPORT) & (edge <= _FLAT_GRADIENT)).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(flat, connectivity=4)
    anchors = support > _ANCHOR_SUPPORT
    ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * _ANCHOR_RING + 1,) * 2)
    rng = np.random.default_rng(0)  # the same planes on every run
    large = np.nonzero(stats[1:, cv2.CC_STAT_AREA] >= min_area * h * w)[0] + 1  # 0: not flat
    for k in large:
        x0, y0, bw, bh = stats[k, :4]
        pad = _ANCHOR_RING + 1
        box = (slice(max(0, y0 - pad), min(h, y0 + bh + pad)),
               slice(max(0, x0 - pad), min(w, x0 + bw + pad)))
        surface = labels[box] == k
        around = cv2.dilate(surface.view(np.uint8), ring).astype(bool) & anchors[box]
        ys, xs = np.nonzero(around)
        if len(xs) < _PLANE_MIN_INLIERS:
            continue
        xs, ys = xs + box[1].start, ys + box[0].start
        d = disparity[ys, xs].astype(np.float64)
        plane = _robust_plane(xs.astype(np.float64), ys.astype(np.float64), d, rng)
        if plane is None:
            continue
        inliers = np.abs(plane[0] * xs + plane[1] * ys + plane[2] - d) < _PLANE_INLIER_PX
        if inliers.sum() < _PLANE_MIN_INLIERS or inliers.mean() < _PLANE_MIN_AGREEMENT:
            continue
        spread = np.sqrt(max(np.linalg.eigvalsh(np.cov(xs[inliers], ys[inliers]))[0], 0))
        if spread < _PLANE_MIN_SPREAD * max(bw, bh):
            continue
        if not _explains_outline(plane, fill, surface, box, gray, other):
            continue
        sy, sx = np.nonzero(surface)
        sy, sx = sy + box[0].start, sx + box[1].start
        fill[sy, sx] = plane[0] * sx + plane[1] * sy + plane[2]


def _explains_outline(plane: np.ndarray, fill: np.ndarray, surface: np.ndarray,
                      box: tuple[slice, slice], gray: np.ndarray, other: np.ndarray) -> bool:
    """Whether the plane lines the surface's outline up with the other view: its own pixels
    within 4 px of the outline match the other view under the plane within 3 grey levels on
    average, and no worse than 1.3 times the membrane's fill does, plus half a level.

    A textureless surface's matches are on its outline, and the matches around it can belong
    to what lies behind it: a flat panel in front of a textured wall has a few matches on its
    left and right edges at its own disparity and many on the wall, and a plane through the
    most of them is the wall's (testRoom1's blue panel, 10 px in front of the wall, came out at
    the wall's 0-1 px). Only the panel's own disparity lines its edges up in the other view.
    A right plane matches its outline to within a grey level or so; the bound is absolute as
    well as relative because the membrane can be as wrong as the plane (a flat patch 46 px in
    front of a brick wall: 4.8 levels under the wall's plane, 9.2 under the membrane)."""
    inner = surface & ~cv2.erode(surface.view(np.uint8), _BAND_KERNEL,
                                 borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    ys, xs = np.nonzero(inner)
    ys, xs = ys + box[0].start, xs + box[1].start
    own = gray[ys, xs].astype(np.float32)
    row = other.astype(np.float32)
    last = other.shape[1] - 1

    def cost(disparity: np.ndarray) -> float:
        # linear along the row (a stereo match moves along it), the border replicated
        x = np.clip(xs - disparity, 0, last)
        x0 = np.minimum(x.astype(np.intp), last - 1)
        t = (x - x0).astype(np.float32)
        return float(np.abs(own - (row[ys, x0] * (1 - t) + row[ys, x0 + 1] * t)).mean())

    planar = cost(plane[0] * xs + plane[1] * ys + plane[2])
    return planar <= min(_OUTLINE_COST_MAX,
                         _OUTLINE_COST_RATIO * cost(fill[ys, xs]) + _OUTLINE_COST_SLACK)


def _robust_plane(xs: np.ndarray, ys: np.ndarray, d: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray | None:
    """(a, b, c) of d = a x + b y + c: the RANSAC hypothesis most matches agree with (scored on
    an even subsample), refined over up to 1024 of them by Cauchy-weighted least squares, which
    settles on the dominant plane whichever nearby hypothesis won. None where no hypothesis has
    even `_PLANE_PRECHECK` of the subsample with it: the refinement could not bring that to the
    agreement a plane needs."""
    step = max(1, len(d) // _PLANE_SCORED)
    sx, sy, sd = xs[::step], ys[::step], d[::step]
    picks = rng.integers(0, len(sd), size=(_PLANE_HYPOTHESES, 3))
    systems = np.stack([sx[picks], sy[picks], np.ones(picks.shape)], axis=-1)
    solvable = np.abs(np.linalg.det(systems)) > 1e-3
    if not solvable.any():
        return None
    hypotheses = np.linalg.solve(systems[solvable], sd[picks][solvable][..., None])[..., 0]
    residual = np.abs(hypotheses @ np.stack([sx, sy, np.ones_like(sx)]) - sd)
    agreeing = (residual < _PLANE_INLIER_PX).sum(axis=1)
    if agreeing.max() < _PLANE_PRECHECK * len(sd):
        return None
    plane = hypotheses[np.argmax(agreeing)]
    step = max(1, len(d) // _PLANE_REFINED)
    design = np.stack([xs[::step], ys[::step], np.ones_like(xs[::step])], axis=1)
    target = d[::step]
    extent = np.array([np.ptp(xs), np.ptp(ys), 1.0])
    for _ in range(_PLANE_REFINE_ROUNDS):
        weight = 1 / (1 + ((design @ plane - target) / _PLANE_INLIER_PX) ** 2)
        weighted = design * weight[:, None]
        refined = np.linalg.solve(weighted.T @ design + 1e-9 * np.eye(3), weighted.T @ target)
        settled = np.abs((refined - plane) * extent).sum() < _PLANE_SETTLED_PX
        plane = refined
        if settled:
            break
    return plane


def _solve_membrane(weighted: np.ndarray, weight: np.ndarray, guide: np.ndarray,
                    smoothness: float) -> np.ndarray:
    """x of (W + smoothness L) x = weighted, W = diag(weight) and L the coupled grid's
    Laplacian: a sparse SPD system, solved by a sparse LDL' factorisation (qdldl) in a
    fill-reducing order (AMD). The grid's pattern is the same for every system of its size, so
    each thread orders it once and then only refactors the values.

    On the 100 x 56 grid of a 400 x 225 match this takes 6-7 ms a system where LAPACK's banded
    Cholesky (unknowns ordered by column, bandwidth the grid's height) took 12-16 ms: the band
    fills in whole, the AMD order's factor keeps to a fraction of it. Both solve the same system
    (their solutions differ by about 1e-12 px; a chunk's EXRs came out the same to the bit)."""
    h, w = weight.shape
    # coupling to the neighbour above / to the left, 0 at the grid's border (unknowns ordered by
    # column: index j = column * h + row)
    up = np.zeros((w, h))
    up[:, 1:] = _coupling(np.diff(guide, axis=0)).T
    left = np.zeros((w, h))
    left[1:, :] = _coupling(np.diff(guide, axis=1)).T
    up, left = smoothness * up.ravel(), smoothness * left.ravel()
    degree = up + left
    degree[:-1] += up[1:]
    degree[:-h] += left[h:]
    grid = _membrane_grid(h, w)
    values = grid.matrix.data  # refilled in place: the pattern stays
    values[grid.left] = -left[h:]
    values[grid.up] = -up[grid.below]
    values[grid.diagonal] = weight.T.ravel() + degree + 1e-9  # no support at all: solvable
    if grid.solver is None:
        grid.solver = qdldl.Solver(grid.matrix, upper=True)
    else:
        grid.solver.update(grid.matrix, upper=True)
    x = grid.solver.solve(weighted.T.ravel())
    return x.reshape(w, h).T


@dataclass
class _MembraneGrid:
    """The upper triangle of an h x w grid's 5-point system as a CSC matrix whose values are
    refilled for each system (at `left`, `up` and `diagonal` of its data: each column holds the
    coupling to the left, the one above, then the diagonal; `below`: the unknowns that have one
    above), and the factorisation of the last one (its fill-reducing order is the pattern's,
    kept for the next)."""

    matrix: scipy.sparse.csc_matrix
    left: np.ndarray
    up: np.ndarray
    below: np.ndarray
    diagonal: np.ndarray
    solver: Any = None


_GRIDS = threading.local()  # a factorisation is state: one per thread and grid size


def _membrane_grid(h: int, w: int) -> _MembraneGrid:
    grids = _GRIDS.__dict__.setdefault("by_size", {})
    if (h, w) not in grids:
        if len(grids) >= 4:
            grids.clear()
        n = h * w
        j = np.arange(n)
        # Column j of the upper triangle holds row j - h (the unknown to the left, j >= h), row
        # j - 1 (the one above, unless j starts a grid column: the pattern is the grid's alone,
        # which is what the fill-reducing order needs to see) and row j.
        has_left, has_up = j >= h, j % h > 0
        count = 1 + has_up + has_left
        indptr = np.concatenate([[0], np.cumsum(count)])
        diagonal = indptr[1:] - 1
        up = diagonal[has_up] - 1
        left = indptr[:-1][has_left]
        rows = np.empty(indptr[-1], np.int32)
        rows[diagonal], rows[up], rows[left] = j, j[has_up] - 1, j[has_left] - h
        matrix = scipy.sparse.csc_matrix((np.zeros(indptr[-1]), rows, indptr), shape=(n, n))
        grids[(h, w)] = _MembraneGrid(matrix, left, up, j[has_up], diagonal)
    return grids[(h, w)]


def _coupling(step: np.ndarray) -> np.ndarray:
    return np.exp(-(step / _EDGE_CONTRAST) ** 2) + _EDGE_LEAK


def reselect_at_edges(gray_a: np.ndarray, gray_b: np.ndarray, flow: np.ndarray,
                      reach_px: int) -> np.ndarray:
    """Each pixel takes the horizontal flow of whichever neighbour along its row, up to
    `reach_px` either way (at 2, 4, 8, ... px), matches it best (3x3 absolute difference).

    Matching windows that straddle a depth edge side with the stronger texture, so a
    foreground's disparity spills a few pixels onto the background beside it (and the other way
    round), where both directions agree and the left-right check keeps it. Offering each pixel
    its neighbours' disparities, the one that fits its own grey levels wins: the edge snaps back."""
    if reach_px < 2:
        return flow
    xs, ys = pixel_grid(*gray_a.shape)
    a, b = gray_a.astype(np.float32), gray_b.astype(np.float32)
    u, v = flow[..., 0], flow[..., 1]
    map_y = ys + v
    best_u = u.copy()
    best_cost = _window_cost(a, b, xs + u, map_y)
    shifted, better = np.empty_like(u), np.empty(u.shape, bool)
    step = 2
    while step <= reach_px:
        for k in (-step, step):
            if k > 0:
                shifted[:, :-k], shifted[:, -k:] = u[:, k:], u[:, -1:]
            else:
                shifted[:, -k:], shifted[:, :-k] = u[:, :k], u[:, :1]
            cost = _window_cost(a, b, xs + shifted, map_y)
            np.less(cost, best_cost, out=better)
            # OpenCV's masked copy: numpy's copyto(where=) branches on every pixel of a mask
            # this irregular and took 0.85 ms against 0.03 ms here (the same values).
            cv2.copyTo(shifted, better.view(np.uint8), best_u)
            np.minimum(cost, best_cost, out=best_cost)
        step *= 2
    return np.dstack([best_u, v])


def _window_cost(a: np.ndarray, b: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    warped = cv2.remap(b, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return cv2.boxFilter(cv2.absdiff(a, warped), -1, (3, 3))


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
