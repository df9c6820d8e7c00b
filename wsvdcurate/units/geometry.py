"""The sizes and views the units share: the decode size of a shot's frames, one view's working
size, the scale from stored disparity to source pixels, the views of a frame (split, cropped,
or reprojected from equirectangular eyes), the letterbox crop and a multiview rig's attributes.
Pure functions of the probe, the format and the recipe.
"""

from __future__ import annotations

import math

import numpy as np

from ..manifest import (
    Crop,
    DisparityScale,
    Format,
)
from ..recipe import Recipe
from ..stages.letterbox import Bars
from ..stages.rectify import Correction
from ..stages.reproject import (
    panorama_size,
    to_perspective,
)
from ..video import (
    SIDE_BY_SIDE,
    Probe,
    scaled_size,
    split_views,
)
from .tasks import ShotTask


def decode_size(task: ShotTask, recipe: Recipe) -> tuple[int, int]:
    """The whole frame's decode size: the working size, or for a perspective view of
    equirectangular eyes, the panorama size that view samples at its own resolution."""
    if task.view is None:
        return working_sizes(task.probe, task.format, recipe.stereo_checks.working_width)[0]
    view_w, view_h = _display_view(task.probe, task.format)
    width, height = panorama_size(task.format.projection, task.view,
                                  (round(view_w), round(view_h)))
    return (2 * width, height) if task.format.label in SIDE_BY_SIDE else (width, 2 * height)


def working_sizes(
    probe: Probe, fmt: Format, working_width: int
) -> tuple[tuple[int, int], int, int]:
    """Decode size of the whole frame, and the (width, height) of one un-squeezed view in it."""
    view_w, view_h = _display_view(probe, fmt)
    width, height = scaled_size(int(view_w), int(view_h), working_width)
    if fmt.label in SIDE_BY_SIDE:
        return (2 * width, height), width, height
    return (width, 2 * height), width, height


def _display_view(probe: Probe, fmt: Format) -> tuple[float, float]:
    """One view's size in source pixels, un-squeezed to its display aspect."""
    layout = fmt.layout
    return ((layout.view_width or probe.width) * layout.squeeze_x,
            (layout.view_height or probe.height) * layout.squeeze_y)


def disparity_scale(probe: Probe, fmt: Format, working_width: int) -> DisparityScale:
    """Source pixels per working pixel of disparity, stored (squeezed) and display (un-squeezed).

    A letterbox crop cuts the working view but does not rescale it, so the uncropped working
    width is the one that counts.
    """
    _, width, height = working_sizes(probe, fmt, working_width)
    stored = (fmt.layout.view_width or probe.width) / width
    return DisparityScale(working_width=width, working_height=height, stored_px_per_px=stored,
                          display_px_per_px=stored * fmt.layout.squeeze_x)


def views(task: ShotTask, rgb: np.ndarray, bars: Bars, correction: Correction | None = None
          ) -> tuple[np.ndarray, np.ndarray]:
    """A frame's left and right views at working size: split, cropped to the bars (or the
    perspective views of equirectangular eyes), the right one corrected where the shot's
    rectification was applied (`stages.rectify`); the left stays as decoded."""
    left, right = split_views(rgb, task.format.label, task.format.layout.right_first)
    if task.view is not None:
        left, right = (to_perspective(left, task.format.projection, task.view),
                       to_perspective(right, task.format.projection, task.view))
    else:
        left, right = bars.apply(left), bars.apply(right)
    return left, right if correction is None else correction.apply(right)


def crop_of(bars: Bars, fmt: Format) -> Crop | None:
    """The manifest's crop (source pixels of one view) for letterbox bars, or None."""
    if bars.is_full:
        return None
    x, y, w, h = bars.pixels(fmt.layout.view_width or 0, fmt.layout.view_height or 0)
    return Crop(x=x, y=y, width=w, height=h)


def rig_attributes(fmt: Format, working_width: int) -> dict[str, float]:
    """The baseline and field of view a multiview stream gives, with the focal length in working
    pixels they imply, so that depth = focal_px x baseline_mm / disparity (in mm)."""
    container = fmt.container
    if container is None or container.packing != "multiview":
        return {}
    attributes: dict[str, float] = {}
    if container.baseline_mm is not None:
        attributes["wsvd:baseline_mm"] = container.baseline_mm
    if container.hfov_deg is not None:
        attributes["wsvd:hfov_deg"] = container.hfov_deg
        attributes["wsvd:focal_px"] = working_width / 2 / math.tan(
            math.radians(container.hfov_deg) / 2)
    return attributes
