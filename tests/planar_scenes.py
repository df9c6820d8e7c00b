"""Random piecewise-planar stereo scenes with exact ground truth: a textured background plane and
two to four polygons in front of it, most of them one flat colour (a painted panel, the side of a
box), some cut by the view's borders, each on a plane of its own (slanted up to 0.08 px of
disparity per px). The textures are scikit-image's real photographs.

Both views are rendered from the same surfaces with a depth test (nearest wins), so the left
view's truth, its occlusions and the pixels whose match leaves the right view are all exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import skimage.data as skdata

SIZE = (640, 360)
_MARGIN = 200  # px of scene either side of the view, for surfaces seen from the other eye


@dataclass
class Surface:
    plane: tuple[float, float, float]  # disparity a x + b y + c at the left view's (x, y)
    outline: np.ndarray | None         # polygon in left-view pixels; None: everywhere
    texture: int                       # which photograph, where `colour` is None
    colour: np.ndarray | None = None   # RGB of a flat surface
    shading: tuple[float, float] = (0.0, 0.0)  # its brightness slope across the view, x and y


@dataclass
class StereoScene:
    left: np.ndarray       # RGB
    right: np.ndarray
    disparity: np.ndarray  # the left view's truth, x_right = x_left - d
    visible: np.ndarray    # left pixels the right view sees (not occluded, match in view)
    in_view: np.ndarray    # left pixels whose true match lies inside the right view


def _photographs() -> list[np.ndarray]:
    grey = [skdata.camera(), skdata.brick()]
    return [skdata.astronaut(), skdata.chelsea(), skdata.coffee(), skdata.rocket(),
            *(np.dstack([g] * 3) for g in grey)]


def random_surfaces(seed: int) -> list[Surface]:
    rng = np.random.default_rng(seed)
    w, h = SIZE
    c = rng.uniform(3, 25)
    a, b = rng.uniform(-0.02, 0.02, 2)
    surfaces = [Surface((a, b, c - a * w / 2 - b * h / 2), None, int(rng.integers(0, 6)))]
    for _ in range(int(rng.integers(2, 5))):
        flat = rng.random() < 0.7
        cx, cy = rng.uniform(-50, w + 50), rng.uniform(-30, h + 30)
        rx, ry = rng.uniform(60, 200), rng.uniform(40, 140)
        turn = rng.uniform(0, np.pi)
        angles = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(4, 7))))
        outline = np.stack([
            cx + rx * np.cos(angles) * np.cos(turn) - ry * np.sin(angles) * np.sin(turn),
            cy + rx * np.cos(angles) * np.sin(turn) + ry * np.sin(angles) * np.cos(turn)], 1)
        d = rng.uniform(c + 3, c + 50)
        a, b = rng.uniform(-0.08, 0.08, 2)
        colour = rng.uniform(30, 220, 3)
        shading = tuple(rng.uniform(-0.1, 0.1, 2))
        surfaces.append(Surface((a, b, d - a * cx - b * cy), outline, int(rng.integers(0, 6)),
                                colour if flat else None, shading))
    return surfaces


def render(surfaces: list[Surface]) -> StereoScene:
    w, h = SIZE
    photos = [cv2.resize(p, (w + 2 * _MARGIN, h), interpolation=cv2.INTER_AREA).astype(np.float32)
              for p in _photographs()]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    views = []
    for eye in ("left", "right"):
        nearest = np.full((h, w), -np.inf, np.float32)
        image = np.zeros((h, w, 3), np.float32)
        for s in surfaces:
            a, b, c = s.plane
            # the surface point each pixel sees, in left-view coordinates: the right pixel x_r
            # sees the left's x with x - d(x) = x_r
            sx = xs if eye == "left" else ((xs + b * ys + c) / (1 - a)).astype(np.float32)
            d = (a * sx + b * ys + c).astype(np.float32)
            covered = np.ones((h, w), bool) if s.outline is None else _inside(s.outline, sx, ys)
            if s.colour is not None:
                light = 1 + s.shading[0] * (sx / w - 0.5) + s.shading[1] * (ys / h - 0.5)
                colour = s.colour[None, None, :] * light[..., None]
            else:
                colour = cv2.remap(photos[s.texture], sx + _MARGIN, ys, cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REFLECT)
            take = covered & (d > nearest)
            nearest[take] = d[take]
            image[take] = colour[take]
        views.append((np.clip(image, 0, 255).astype(np.uint8), nearest))
    (left, truth), (right, right_truth) = views
    seen = cv2.remap(right_truth, xs - truth, ys, cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=-1e9)
    match_x = xs - truth
    in_view = (match_x >= 0) & (match_x <= w - 1)
    return StereoScene(left, right, truth, (np.abs(seen - truth) < 1.0) & in_view, in_view)


def _inside(outline: np.ndarray, sx: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Whether each (sx, ys) lies inside the polygon, on a 4x finer grid."""
    w, h = SIZE
    canvas = np.zeros((4 * h, 4 * (w + 2 * _MARGIN)), np.uint8)
    cv2.fillPoly(canvas, [((outline + np.array([_MARGIN, 0])) * 4).astype(np.int32)], 1)
    col = np.clip(((sx + _MARGIN) * 4).astype(np.intp), 0, canvas.shape[1] - 1)
    row = np.clip((ys * 4).astype(np.intp), 0, canvas.shape[0] - 1)
    return canvas[row, col].astype(bool)
