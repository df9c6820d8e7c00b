"""Static-frame removal: the paper drops frames whose maximum flow magnitude is under 8 px."""

from __future__ import annotations

import numpy as np

from ..manifest import Reason
from ..recipe import FramesConfig
from .stereo_checks import Disparity


def robust_max_flow(flow: np.ndarray, percentile: float) -> float:
    """A high percentile of the flow magnitude: a true maximum is one outlier pixel's value."""
    return float(np.percentile(np.hypot(flow[..., 0], flow[..., 1]), percentile))


def is_static(max_flow: float, cfg: FramesConfig) -> bool:
    return max_flow < cfg.static_max_flow_px


def static_shot_reason(frames_checked: int, best_max_flow: float, cfg: FramesConfig) -> Reason:
    return Reason(
        code="static", stage="frames", value=round(best_max_flow, 3),
        threshold=cfg.static_max_flow_px,
        message=f"all {frames_checked} frames are static: the largest robust max flow is "
        f"{best_max_flow:.2f} px < {cfg.static_max_flow_px:g} px (at the working resolution)",
    )


def frame_statistics(disp: Disparity, vertical_px: float) -> dict[str, float | None]:
    """A kept frame's valid fraction, and the disparity (minimum, median, maximum) and vertical
    misalignment (the share over `vertical_px`) of its valid pixels: the manifest's frame
    fields, the frames table's columns. None where no pixel is valid."""
    valid = disp.valid
    count = np.count_nonzero(valid)  # the fractions as mean() gives them: whole counts over n
    stats: dict[str, float | None] = {"valid_fraction": round(float(count / valid.size), 4)}
    if not count:
        return stats | dict.fromkeys(
            ("disparity_min", "disparity_median", "disparity_max", "vertical_fraction"))
    d = disp.disparity[valid]
    low, median, high = np.percentile(d, [0.0, 50.0, 100.0])
    return stats | {
        "disparity_min": round(float(low), 3), "disparity_median": round(float(median), 3),
        "disparity_max": round(float(high), 3),
        "vertical_fraction": round(
            float(np.count_nonzero((np.abs(disp.vertical) > vertical_px) & valid) / count), 4),
    }
