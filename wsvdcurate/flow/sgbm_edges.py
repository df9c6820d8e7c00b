"""Depth-edge reselection: a matched flow's depth edges snapped back to the image's edges.

`reselect_at_edges` takes a grey view pair and a flow (H, W, 2) from the first to the second,
and returns that flow with each pixel's u taken from whichever neighbour along its row matches
the pixel best (3x3 grey levels); v is kept. A matching window that straddles a depth edge
spills the foreground's disparity onto the background beside it: this takes it back.
"""

from __future__ import annotations

import cv2
import numpy as np

from .base import pixel_grid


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
    a, b = (g.astype(np.float32, copy=False) for g in (gray_a, gray_b))  # uint8 or float32
    u, v = np.ascontiguousarray(flow[..., 0]), flow[..., 1]  # u is read a dozen times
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
