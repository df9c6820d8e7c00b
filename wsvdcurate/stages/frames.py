"""Static-frame removal: the paper drops frames whose maximum flow magnitude is under 8 px."""

from __future__ import annotations

import numpy as np

from ..manifest import Reason
from ..recipe import FramesConfig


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
