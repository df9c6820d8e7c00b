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

What rests on a match and what was filled is kept (`stereo_match`): the left view's pixels whose
disparity is a cross-checked, textured match of their own (`matched`: the EXR's channel), and
the fills the left-right check cannot vouch for (`unsure`, which the EXR's `valid` leaves out):
a textured pixel whose match the other view did not confirm is an occlusion, mostly, filled from
its neighbours alike in both directions.

This module holds the backend, its SGBM matcher and a shot's search window; the steps after the
match are modules of their own: the cross-check and the matches' support (`sgbm_support`), the
membrane fill (`sgbm_fill`) and its planes (`sgbm_planes`), the depth-edge reselection
(`sgbm_edges`), and the vertical search and misalignment fit (`misalignment`, which the ONNX
stereo pass shares).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from threadpoolctl import ThreadpoolController

from .base import StereoMatch
from .misalignment import Misalignment, fit_misalignment, vertical_of_rig, vertical_offset
from .sgbm_edges import reselect_at_edges
from .sgbm_fill import fill_weak
from .sgbm_support import cross_checked, match_masks, texture_weight

# The misalignment fit's least squares are small: OpenBLAS's threads only spin on them (a pair
# took 145 ms with 2 BLAS threads on 2 cores, 63 ms with one, when the fill's solve was LAPACK's
# too), so the backend runs them on one, whatever the process allows elsewhere.
_BLAS = ThreadpoolController()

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

# A pixel the depth-edge reselection moved by more than this (view px) rests on a neighbour's
# match, not its own: not `matched`.
_RESELECTED_PX = 0.5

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
        match = self.stereo_match(left, right, rig)
        return match.flow_lr, match.flow_rl, match.rig

    def stereo_match(self, left: np.ndarray, right: np.ndarray,
                     rig: Misalignment | None = None) -> StereoMatch:
        """`stereo_flows_on_rig`, with the left view's pixels that rest on a match: cross-checked,
        textured (`sgbm_support.match_masks`) and not moved by the depth-edge reselection by
        more than _RESELECTED_PX; and the fills the left-right check cannot vouch for
        (`unsure`): where the other view did not confirm a textured match (occlusions, mostly),
        and inside the large flat surfaces that took no plane (`sgbm_planes`)."""
        if left.shape != right.shape:
            raise ValueError(f"flow needs two images of one size, got {left.shape} and "
                             f"{right.shape}")
        small = self.matching_views(left, right)
        h, w = left.shape[:2]
        to_view = w / small[0].shape[1]  # view pixels per matching pixel
        narrow = rig is not None and self.search_range == "coarse" and searches_span(rig)
        with _BLAS.limit(limits=1, user_api="blas"):
            u_lr, u_rl, (matched, unsure) = self.horizontal_matched(small[0], small[1], narrow)
            u = (u_lr, u_rl)
            if rig is None or self.misalignment == "frame":
                measured = vertical_offset(small[0], small[1], u[0], self.vertical_search_px,
                                           self.vertical_window)
                fitted = fit_misalignment(measured, small[0], self.vertical_search_px)
                rig = tuple(c * to_view for c in fitted)
            v = self.vertical(u, rig[:6], to_view)
        reach = round(self.reselect_px * self.scale)
        grey = [x.astype(np.float32) for x in small]  # each view is either direction's a and b
        flows = []
        for i in (0, 1):
            flow = reselect_at_edges(grey[i], grey[1 - i], np.dstack([u[i], v[i]]), reach)
            if i == 0:
                matched &= np.abs(flow[..., 0] - u[0]) <= _RESELECTED_PX / to_view
            flow = cv2.resize(flow, (w, h), interpolation=cv2.INTER_LINEAR)
            flow *= to_view
            flows.append(flow)
        masks = [cv2.resize(m.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
                 .view(bool) for m in (matched, unsure)]
        return StereoMatch(flows[0], flows[1], rig, masks[0], masks[1])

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
        u_lr, u_rl, _ = self.horizontal_matched(left, right, narrow)
        return u_lr, u_rl

    def horizontal_matched(self, left: np.ndarray, right: np.ndarray, narrow: bool = False
                           ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """`horizontal`, and the left direction's `match_masks` (matched, unsure)."""
        full = self.full_range(left.shape[1])
        searched = self.span_search(left, right) if narrow else None
        if searched is not None and not searched.crowded:
            raw, agreed = searched.raw, searched.agreed
        else:
            raw = [self._match(left, right, full), self._match(right, left, full)]
            agreed = cross_checked(raw[0], raw[1], self.cross_check_px)
        weights = [texture_weight(gray, self.support_texture) for gray in (left, right)]
        matched, unsure = match_masks(agreed[0], weights[0])
        unfitted = np.zeros(left.shape, bool)  # the left's flat surfaces a fill leaves unsure
        u_lr, u_rl = (
            -fill_weak(d, weight * ok, gray, other,  # match_support: the weight where agreed
                       self.fill_smoothness, self.fill_scale, self.plane_min_area, flat)
            for d, ok, weight, gray, other, flat in zip(
                raw, agreed, weights, (left, right), (right, left), (unfitted, None),
                strict=True))
        return u_lr, u_rl, (matched & ~unfitted, unsure | unfitted)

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
