"""Planes for large textureless surfaces, fitted to the trusted matches around their outline.

`fit_flat_surfaces` takes the membrane's fill of a disparity (overwritten in place), the raw
disparity, its support and both grey views. Each flat surface of at least `min_area` of the
view whose outline's matches agree on one plane (RANSAC, then Cauchy-weighted least squares:
`_robust_plane`), and where that plane lines the outline up with the other view
(`_explains_outline`), takes the plane in the fill; a surface that takes none keeps the membrane,
and where given a mask, its pixels beyond the outline's reach are marked unsure (nothing in a
flat patch says whether the membrane is right). The membrane fill (`sgbm_fill.fill_weak`) calls
it.
"""

from __future__ import annotations

import cv2
import numpy as np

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
_FILL_REACH_PX = 4  # at the matching scale: how far into a flat surface its outline vouches


def fit_flat_surfaces(fill: np.ndarray, disparity: np.ndarray, support: np.ndarray,
                      gray: np.ndarray, other: np.ndarray, min_area: float,
                      unsure: np.ndarray | None = None) -> None:
    """Overwrite `fill`, in place, with a plane on each large textureless surface whose outline's
    trusted matches agree on one; where given, mark in `unsure` (bool, in place) each large
    surface that keeps a fill which does not line its outline up with `other` either.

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

    A surface that takes no plane keeps the membrane, which both views fill alike, so the
    left-right check passes it whether it is right or not: a flat panel in front of a textured
    wall, filled from the wall's matches around it, came out 5.5 px off and consistent. Its
    outline tells: the panel's own edges do not line up with the other view under the wall's
    disparity (more than 3 grey levels on average). Such a surface is `unsure`.
    """
    h, w = disparity.shape
    flat = ((support <= _FLAT_SUPPORT) & _gentle(gray)).view(np.uint8)
    labels, large = _large_regions(flat, min_area * h * w)
    anchors = support > _ANCHOR_SUPPORT
    ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * _ANCHOR_RING + 1,) * 2)
    rng = np.random.default_rng(0)  # the same planes on every run
    for k, (x0, y0, bw, bh) in large:
        pad = _ANCHOR_RING + 1
        box = (slice(max(0, y0 - pad), min(h, y0 + bh + pad)),
               slice(max(0, x0 - pad), min(w, x0 + bw + pad)))
        surface = labels[box] == k
        plane = _outline_plane(surface, box, (bw, bh), disparity, anchors, ring, rng)
        band = _inner_band(surface, box)
        if plane is not None and _explains_outline(plane, fill, band, gray, other):
            sy, sx = np.nonzero(surface)
            sy, sx = sy + box[0].start, sx + box[1].start
            fill[sy, sx] = plane[0] * sx + plane[1] * sy + plane[2]
        elif unsure is not None:
            _mark_unsure_fill(unsure, fill, surface, box, band, gray, other)


def _gentle(gray: np.ndarray) -> np.ndarray:
    """Where the grey level changes by at most _FLAT_GRADIENT a pixel (the 3x3 Sobel gradient's
    magnitude over 8). Sobel's sums of a uint8 image are whole numbers, so the squared magnitude
    is compared exactly in integers: the same pixels as the float magnitude's test, for about
    half its cost."""
    gx = cv2.Sobel(gray, cv2.CV_16S, 1, 0, ksize=3).astype(np.int32)
    gy = cv2.Sobel(gray, cv2.CV_16S, 0, 1, ksize=3).astype(np.int32)
    gx *= gx
    gy *= gy
    gx += gy
    return gx <= int((8 * _FLAT_GRADIENT) ** 2)


def _large_regions(flat: np.ndarray, min_pixels: float
                   ) -> tuple[np.ndarray, list[tuple[int, tuple[int, int, int, int]]]]:
    """The 4-connected regions of a uint8 mask (labels, 0 outside) and those of at least
    `min_pixels` with their bounding boxes (x, y, width, height), in label order: what
    connectedComponentsWithStats gives, without its statistics for the hundreds of small
    regions a view has (they cost twice the labelling itself)."""
    count, labels = cv2.connectedComponents(flat, connectivity=4)
    areas = np.bincount(labels.ravel(), minlength=count)
    large = []
    for k in np.nonzero(areas[1:] >= min_pixels)[0] + 1:
        x0, y0, bw, bh = cv2.boundingRect((labels == k).view(np.uint8))
        large.append((int(k), (x0, y0, bw, bh)))
    return labels, large


def _mark_unsure_fill(unsure: np.ndarray, fill: np.ndarray, surface: np.ndarray,
                      box: tuple[slice, slice], band: tuple[np.ndarray, np.ndarray],
                      gray: np.ndarray, other: np.ndarray) -> None:
    """Mark in `unsure` the pixels of a flat surface that kept the membrane where its fill is a
    guess: all of it where the fill does not line its outline (`band`) up with the other view,
    else those more than _FILL_REACH_PX inside its outline. A flat surface's fill is checked by
    its outline alone: inside, the membrane drifts towards whatever the matches around it say
    (the wall behind a panel), and nothing in a flat patch can tell."""
    ys, xs = band
    if len(xs) == 0 or _outline_cost(fill[ys, xs], band, gray, other) > _OUTLINE_COST_MAX:
        unsure[box] |= surface
        return
    inside = cv2.distanceTransform(surface.view(np.uint8), cv2.DIST_L2, 3) > _FILL_REACH_PX
    unsure[box] |= inside


def _outline_plane(surface: np.ndarray, box: tuple[slice, slice], extent: tuple[int, int],
                   disparity: np.ndarray, anchors: np.ndarray, ring: np.ndarray,
                   rng: np.random.Generator) -> np.ndarray | None:
    """The plane the matches around a surface (`anchors` within the `ring` of it) agree on:
    at least half of them within 0.5 px, spread across it (`extent`, its bounding box's width
    and height); None where they agree on none."""
    around = cv2.dilate(surface.view(np.uint8), ring).astype(bool) & anchors[box]
    ys, xs = np.nonzero(around)
    if len(xs) < _PLANE_MIN_INLIERS:
        return None
    xs, ys = xs + box[1].start, ys + box[0].start
    d = disparity[ys, xs].astype(np.float64)
    plane = _robust_plane(xs.astype(np.float64), ys.astype(np.float64), d, rng)
    if plane is None:
        return None
    inliers = np.abs(plane[0] * xs + plane[1] * ys + plane[2] - d) < _PLANE_INLIER_PX
    if inliers.sum() < _PLANE_MIN_INLIERS or inliers.mean() < _PLANE_MIN_AGREEMENT:
        return None
    spread = np.sqrt(max(np.linalg.eigvalsh(np.cov(xs[inliers], ys[inliers]))[0], 0))
    if spread < _PLANE_MIN_SPREAD * max(extent):
        return None
    return plane


def _inner_band(surface: np.ndarray, box: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray]:
    """The (ys, xs) of a surface's own pixels within 4 px of its outline, in the image."""
    inner = surface & ~cv2.erode(surface.view(np.uint8), _BAND_KERNEL,
                                 borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    ys, xs = np.nonzero(inner)
    return ys + box[0].start, xs + box[1].start


def _outline_cost(disparity: np.ndarray, band: tuple[np.ndarray, np.ndarray],
                  gray: np.ndarray, other: np.ndarray) -> float:
    """How far the band's pixels are from the other view under `disparity` (one value each):
    the mean absolute grey-level difference, the other view sampled linearly along the row (a
    stereo match moves along it), its border replicated."""
    ys, xs = band
    own = gray[ys, xs].astype(np.float32)
    row = other.astype(np.float32)
    last = other.shape[1] - 1
    x = np.clip(xs - disparity, 0, last)
    x0 = np.minimum(x.astype(np.intp), last - 1)
    t = (x - x0).astype(np.float32)
    return float(np.abs(own - (row[ys, x0] * (1 - t) + row[ys, x0 + 1] * t)).mean())


def _explains_outline(plane: np.ndarray, fill: np.ndarray, band: tuple[np.ndarray, np.ndarray],
                      gray: np.ndarray, other: np.ndarray) -> bool:
    """Whether the plane lines the surface's outline up with the other view: its own pixels
    within 4 px of the outline (`band`) match the other view under the plane within 3 grey
    levels on average, and no worse than 1.3 times the membrane's fill does, plus half a level.

    A textureless surface's matches are on its outline, and the matches around it can belong
    to what lies behind it: a flat panel in front of a textured wall has a few matches on its
    left and right edges at its own disparity and many on the wall, and a plane through the
    most of them is the wall's (testRoom1's blue panel, 10 px in front of the wall, came out at
    the wall's 0-1 px). Only the panel's own disparity lines its edges up in the other view.
    A right plane matches its outline to within a grey level or so; the bound is absolute as
    well as relative because the membrane can be as wrong as the plane (a flat patch 46 px in
    front of a brick wall: 4.8 levels under the wall's plane, 9.2 under the membrane)."""
    ys, xs = band
    planar = _outline_cost(plane[0] * xs + plane[1] * ys + plane[2], band, gray, other)
    return planar <= min(_OUTLINE_COST_MAX, _OUTLINE_COST_RATIO
                         * _outline_cost(fill[ys, xs], band, gray, other) + _OUTLINE_COST_SLACK)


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
