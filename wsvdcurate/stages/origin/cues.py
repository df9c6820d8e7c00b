"""Every cue of a shot's origin, measured on its middle frame's views and disparity."""

from __future__ import annotations

import numpy as np

from ...manifest import Rectification
from ..stereo_checks import Disparity
from .band import band_share, band_texture, disoccluded
from .compensated import copy_residual, detail_residuals, shared_grain
from .geometry import edges_follow_colour, range_share, texture_share, vertical_residual

# The cues, in the order the weights list them.
CUES = ("copy_residual", "shared_grain", "band_texture", "band_share", "range_share",
        "edges_follow_colour", "vertical_residual_px")


def measure_cues(left: np.ndarray, right: np.ndarray, disp: Disparity,
                 rectification: Rectification | None = None) -> dict[str, float | None]:
    """Each cue's value (None: nothing to measure it on), and the share of the view with
    texture (`texture_share`), which says how much evidence there is. The vertical residual is
    the rectification's before correction where the shot has one (the disparity's own, after
    it, is about 0 for any rig), else the disparity's."""
    residuals = detail_residuals(left, right, disp)
    band = disoccluded(disp)
    values = {
        "copy_residual": copy_residual(left, right, disp, residuals),
        "shared_grain": shared_grain(left, right, disp, residuals),
        "band_texture": band_texture(right, disp, band),
        "band_share": band_share(disp, band),
        "range_share": range_share(disp),
        "edges_follow_colour": edges_follow_colour(left, disp),
        "vertical_residual_px": (rectification.residual_before_px
                                 if rectification is not None
                                 and rectification.residual_before_px is not None
                                 else vertical_residual(disp)),
        "texture_share": texture_share(left),
    }
    return {k: (None if v is None else round(v, 4)) for k, v in values.items()}
