"""A shot's right-view correction: the paper rejects a rig whose views sit a pixel apart in
height or half a degree apart in roll (its vertical-disparity check); Stereo4D corrects them.

Two cameras on a bar are rarely aligned to the pixel, a 3D lens adds a small difference in
vertical scale, a hand-held pair is worse. What matters for stereo matching is only where a
left pixel's match lies vertically, so the right view's misalignment is estimated from point
matches of the shot's sampled frames and undone on the right view before any disparity is
computed. The left view is never touched, so the EXR and the JPEG stay pixel-aligned and a
disparity is still x_left - x_right in the left view's pixels.

The model, in pixels from the view's centre: the right view is the corrected one rolled by
`roll`, scaled vertically by `scale_y` and shifted down by `offset_y`, optionally with a
vertical keystone (the vertical scale changing across the width: toed-in cameras),

    x_r = X cos(roll) - scale_y Y sin(roll)
    y_r = tan(roll) x_r + (scale_y / cos(roll) + keystone x_r) Y + offset_y

where (X, Y) is a pixel of the corrected right view. A match (x_l, y_l) <-> (x_r, y_r) is
aligned when its corrected Y equals y_l, which makes y_r linear in the unknowns: a least-squares
fit on RANSAC's inliers. Lens distortion and eyes that are not level across the frame (a
vertical disparity that changes with depth) are not corrected: the checks judge what is left.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..manifest import Reason, Rectification
from ..recipe import RectifyConfig

_RATIO_TEST = 0.75  # Lowe's ratio: matches that are not ambiguous
_ORB_FEATURES = 2000  # per view and frame
_LK_WINDOW = 15  # px: the patch Lucas-Kanade places each match with
_LK_MOVE_PX = 2.0  # farther from ORB's match: another point, not a finer one
_RANSAC_ROUNDS = 200
_RANSAC_SEED = 0  # the same frames give the same correction on every run


@dataclass(frozen=True)
class Correction:
    """The right view's misalignment, in pixels of the view it was measured on (the working
    view the frames are written at); `apply` undoes it."""

    offset_y_px: float = 0.0
    roll_deg: float = 0.0
    scale_y: float = 1.0
    keystone: float = 0.0  # change of the vertical scale per px of x from the centre

    @classmethod
    def of(cls, rectification: Rectification | None) -> Correction | None:
        """The correction a shot's manifest entry records as applied, or None."""
        if rectification is None or not rectification.applied:
            return None
        return cls(rectification.offset_y_px, rectification.roll_deg, rectification.scale_y,
                   rectification.keystone)

    def source_of(self, x: np.ndarray, y: np.ndarray, h: int, w: int
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Where the corrected right view's pixels (x, y) lie in the right view as decoded."""
        roll = math.radians(self.roll_deg)
        cx, cy = (w - 1) / 2, (h - 1) / 2
        big_x, big_y = x - cx, y - cy
        x_r = big_x * math.cos(roll) - self.scale_y * big_y * math.sin(roll)
        y_r = (math.tan(roll) * x_r + (self.scale_y / math.cos(roll) + self.keystone * x_r)
               * big_y + self.offset_y_px)
        return x_r + cx, y_r + cy

    def apply(self, right: np.ndarray) -> np.ndarray:
        """The right view as an aligned rig would have seen it. Bilinear, on fixed-point maps
        (1/32 px): 1.2 ms a 640 x 360 view, against 5 ms bicubic, whose sharper resampling
        moved the misaligned copies' coverage by 0.3 points at most and their error by less
        than 0.03 px, either way (tests/test_rectify.py)."""
        maps = _maps(self, *right.shape[:2])
        return cv2.remap(right, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def largest_shift_px(self, h: int, w: int) -> float:
        """How far the correction moves any pixel of an h x w view: at a corner."""
        xs = np.array([0, w - 1, 0, w - 1], np.float64)
        ys = np.array([0, 0, h - 1, h - 1], np.float64)
        x_r, y_r = self.source_of(xs, ys, h, w)
        return float(np.hypot(x_r - xs, y_r - ys).max())


_MAPS: dict[tuple[Correction, int, int], tuple[np.ndarray, np.ndarray]] = {}


def _maps(correction: Correction, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """The remap tables of a correction at a view size, fixed-point: a shot's frames share
    them."""
    key = (correction, h, w)
    if key not in _MAPS:
        if len(_MAPS) > 8:
            _MAPS.clear()
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        map_x, map_y = correction.source_of(xs, ys, h, w)
        _MAPS[key] = cv2.convertMaps(map_x.astype(np.float32), map_y.astype(np.float32),
                                     cv2.CV_16SC2)
    return _MAPS[key]


@dataclass(frozen=True)
class Matches:
    """Point matches of view pairs of one size, pooled: left and right points (x, y)."""

    left: np.ndarray  # float64 (N, 2)
    right: np.ndarray
    height: int
    width: int


def view_matches(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> Matches:
    """The unambiguous matches of each grey view pair (ORB with Lowe's ratio test), each
    refined to a fraction of a pixel by Lucas-Kanade from where ORB put it, pooled over the
    pairs (a shot's sampled frames). Measured on the Middlebury pair misaligned by known
    amounts: as close to them as SIFT's matches (0.02 px, 0.02 deg, 0.0005 of scale) at a sixth
    of the CPU (60 against 400 ms a pair at 640 px). Matches far from level are kept: the fit's
    RANSAC sorts them."""
    orb = cv2.ORB_create(nfeatures=_ORB_FEATURES, fastThreshold=10)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    found_l, found_r = [np.empty((0, 2))], [np.empty((0, 2))]
    for left, right in pairs:
        keys_l, desc_l = orb.detectAndCompute(left, None)
        keys_r, desc_r = orb.detectAndCompute(right, None)
        if desc_l is None or desc_r is None or min(len(keys_l), len(keys_r)) < 2:
            continue
        good = [p[0] for p in matcher.knnMatch(desc_l, desc_r, k=2)
                if len(p) == 2 and p[0].distance < _RATIO_TEST * p[1].distance]
        if not good:
            continue
        at_l = np.float32([keys_l[m.queryIdx].pt for m in good]).reshape(-1, 1, 2)
        at_r = np.float32([keys_r[m.trainIdx].pt for m in good]).reshape(-1, 1, 2)
        refined, status, _ = cv2.calcOpticalFlowPyrLK(
            left, right, at_l, at_r.copy(), winSize=(_LK_WINDOW, _LK_WINDOW), maxLevel=1,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        # Lucas-Kanade converged near ORB's match: the same point, placed more finely
        kept = (status[:, 0] == 1) & (np.linalg.norm(refined - at_r, axis=2)[:, 0] < _LK_MOVE_PX)
        found_l.append(at_l[kept, 0].astype(np.float64))
        found_r.append(refined[kept, 0].astype(np.float64))
    h, w = pairs[0][0].shape[:2]
    return Matches(np.concatenate(found_l), np.concatenate(found_r), h, w)


@dataclass(frozen=True)
class Fit:
    """A correction fitted to matches, with the matches' vertical residuals before and after."""

    correction: Correction
    inliers: int
    residual_before_px: float  # median |y_r - y_l| of the inliers, as decoded
    residual_after_px: float  # the same, once corrected


def fit_correction(matches: Matches, cfg: RectifyConfig) -> Fit | None:
    """The correction that levels the matches (RANSAC over the linear model of the module's
    docstring, then least squares on the inliers), or None where too few matches agree."""
    if len(matches.left) < cfg.min_matches:
        return None
    cx, cy = (matches.width - 1) / 2, (matches.height - 1) / 2
    x_r, y_r = matches.right[:, 0] - cx, matches.right[:, 1] - cy
    y_l = matches.left[:, 1] - cy
    basis = _basis(x_r, y_l, cfg.keystone)
    # Only matches that a correction within the limits could level are candidates
    reach = cfg.max_offset_px + abs(math.radians(cfg.max_roll_deg)) * cx + cfg.max_scale * cy
    candidates = np.abs(y_r - y_l) <= reach + cfg.inlier_px
    inliers = _ransac(basis, y_r, candidates, cfg.inlier_px)
    if inliers.sum() < cfg.min_matches:
        return None
    for _ in range(2):  # refit on the inliers of the refit: RANSAC's sample was minimal
        coefficients = np.linalg.lstsq(basis[inliers], y_r[inliers], rcond=None)[0]
        inliers = candidates & (np.abs(basis @ coefficients - y_r) < cfg.inlier_px)
    coefficients = np.linalg.lstsq(basis[inliers], y_r[inliers], rcond=None)[0]
    slope, scale, offset = coefficients[:3]
    roll = math.atan(slope)
    correction = Correction(offset_y_px=float(offset), roll_deg=math.degrees(roll),
                            scale_y=float(scale * math.cos(roll)),
                            keystone=float(coefficients[3]) if cfg.keystone else 0.0)
    return Fit(correction, int(inliers.sum()),
               float(np.median(np.abs(y_r - y_l)[inliers])),
               float(np.median(np.abs(basis @ coefficients - y_r)[inliers])))


def level_matches(left: np.ndarray, right: np.ndarray, size: tuple[int, int], inlier_px: float,
                  max_roll_deg: float, max_scale: float) -> np.ndarray:
    """Which point matches (x, y rows of a view pair of `size` = (width, height)) one rig
    levels: a roll and a vertical scale up to the limits and any vertical offset, to within
    inlier_px; at least those level with the median offset (a rectified pair's test)."""
    dy = right[:, 1] - left[:, 1]
    around_median = np.abs(dy - np.median(dy)) <= inlier_px if len(dy) else np.zeros(0, bool)
    (w, h), n = size, len(dy)
    if n < 3:
        return around_median
    cx, cy = (w - 1) / 2, (h - 1) / 2
    basis = _basis(right[:, 0] - cx, left[:, 1] - cy, False)
    inliers = _ransac(basis, right[:, 1] - cy, np.ones(n, bool), inlier_px)
    if inliers.sum() <= around_median.sum():
        return around_median
    slope, scale, _ = np.linalg.lstsq(basis[inliers], right[inliers, 1] - cy, rcond=None)[0]
    if abs(math.degrees(math.atan(slope))) > max_roll_deg or abs(scale - 1) > max_scale:
        return around_median
    return inliers


def _basis(x_r: np.ndarray, y_l: np.ndarray, keystone: bool) -> np.ndarray:
    columns = [x_r, y_l, np.ones_like(x_r)] + ([x_r * y_l] if keystone else [])
    return np.stack(columns, axis=1)


def _ransac(basis: np.ndarray, target: np.ndarray, candidates: np.ndarray,
            inlier_px: float) -> np.ndarray:
    """The largest set of candidate rows that one model levels to within inlier_px."""
    rows = np.flatnonzero(candidates)
    best = np.zeros(len(target), bool)
    if len(rows) < basis.shape[1]:
        return best
    rng = np.random.default_rng(_RANSAC_SEED)
    for _ in range(_RANSAC_ROUNDS):
        sample = rng.choice(rows, basis.shape[1], replace=False)
        try:
            coefficients = np.linalg.solve(basis[sample], target[sample])
        except np.linalg.LinAlgError:
            continue
        inliers = candidates & (np.abs(basis @ coefficients - target) < inlier_px)
        if inliers.sum() > best.sum():
            best = inliers
    return best


def rectify_shot(pairs: Sequence[tuple[np.ndarray, np.ndarray]], cfg: RectifyConfig
                 ) -> tuple[Rectification, dict[str, float]]:
    """A shot's rectification from its sampled frames' grey view pairs (at the working size the
    frames are written at): what is estimated, and whether it is applied (not below the noise
    floor, nor with too few matches); with the size of each part, the metrics the recipe's
    limits judge (`misaligned_reason`)."""
    matches = view_matches(pairs)
    fit = fit_correction(matches, cfg)
    if fit is None:  # nothing to correct by: the size of what is corrected is nought
        return Rectification(applied=False, matches=len(matches.left)), _sizes(Correction())
    c = fit.correction
    shift = c.largest_shift_px(matches.height, matches.width)
    applied = shift >= cfg.min_shift_px
    record = Rectification(
        applied=applied, offset_y_px=round(c.offset_y_px, 3), roll_deg=round(c.roll_deg, 4),
        scale_y=round(c.scale_y, 5), keystone=round(c.keystone, 8), matches=fit.inliers,
        residual_before_px=round(fit.residual_before_px, 3),
        residual_after_px=round(fit.residual_after_px if applied else fit.residual_before_px, 3),
        largest_shift_px=round(shift, 3),
    )
    return record, _sizes(c)


def _sizes(c: Correction) -> dict[str, float]:
    return {"rectify_offset_px": round(abs(c.offset_y_px), 3),
            "rectify_roll_deg": round(abs(c.roll_deg), 4),
            "rectify_scale": round(abs(c.scale_y - 1), 5)}


# metric, its limit in [rectify], what it is, its unit
_LIMITS = (("rectify_offset_px", "max_offset_px", "vertical offset", " px"),
           ("rectify_roll_deg", "max_roll_deg", "roll", "\N{DEGREE SIGN}"),
           ("rectify_scale", "max_scale", "vertical scale difference", ""))


def misaligned_reason(metrics: dict[str, float], cfg: RectifyConfig) -> Reason | None:
    """The first part of the correction beyond its limit, as a `misaligned` reason: such a
    pair is not a rig that a small correction mends."""
    for metric, setting, name, unit in _LIMITS:
        value, limit = metrics.get(metric, 0.0), getattr(cfg, setting)
        if value > limit:
            return Reason(
                code="misaligned", stage="rectify", value=value, threshold=limit,
                message=f"the right view's {name} is {value:.3g}{unit}, beyond the largest "
                f"corrected ({limit:g}{unit}, [rectify] {setting})")
    return None
