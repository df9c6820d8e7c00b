"""Stereo checks on a shot's middle frame: vertical disparity, disparity range, L-R consistency.

Measured naively over whole images these fail on good stereo: occlusions, textureless areas
and borders produce wild flow there. So the vertical and range statistics are taken over the
pixels that pass the left-right check, where the flow is trustworthy, and the range is a
percentile range rather than max - min. The vertical statistic is further limited to pixels
with texture in both directions: in a flat area (a sky, a blurred background) the two flows can
agree with each other and still drift vertically, as nothing there pins the vertical component.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..flow import FlowBackend, pixel_grid, stereo_flows
from ..manifest import Reason
from ..recipe import StereoChecksConfig

_OUT_OF_VIEW = 1e4  # flow sampled outside the image: fails any consistency test


@dataclass(frozen=True)
class Disparity:
    """d = x_left - x_right (= -u of flow(left, right)), its vertical part and validity."""

    disparity: np.ndarray  # float32 (H, W), px at working resolution
    vertical: np.ndarray  # float32 (H, W), v of flow(left, right)
    valid: np.ndarray  # bool (H, W), passes the left-right check
    in_view: np.ndarray  # bool (H, W), the match x - d falls inside the right view
    rig: tuple[float, ...] | None = None  # the backend's vertical misalignment, if it has one


def lr_consistent(flow_lr: np.ndarray, flow_rl: np.ndarray, tolerance_px: float) -> np.ndarray:
    """p is valid where |f_LR(p) + f_RL(p + f_LR(p))| < tolerance."""
    xs, ys = pixel_grid(*flow_lr.shape[:2])
    back = cv2.remap(
        flow_rl, xs + flow_lr[..., 0], ys + flow_lr[..., 1], cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=(_OUT_OF_VIEW, _OUT_OF_VIEW),
    )
    back += flow_lr  # in place: this runs on every kept frame
    back *= back
    return back[..., 0] + back[..., 1] < tolerance_px * tolerance_px


def compute_disparity(
    left: np.ndarray, right: np.ndarray, backend: FlowBackend, tolerance_px: float,
    rig: tuple[float, ...] | None = None,
) -> Disparity:
    """The pair's disparity and its left-right check; `rig`, the misalignment measured on
    another frame of the shot (`Disparity.rig`), for a backend that models one."""
    flow_lr, flow_rl, rig = stereo_flows(backend, left, right, rig)
    return disparity_of(flow_lr, flow_rl, tolerance_px, rig)


def disparity_of(flow_lr: np.ndarray, flow_rl: np.ndarray, tolerance_px: float,
                 rig: tuple[float, ...] | None = None) -> Disparity:
    """The disparity of a pair's two flows (left to right, right to left), with their
    left-right check."""
    valid = lr_consistent(flow_lr, flow_rl, tolerance_px)
    width = flow_lr.shape[1]
    match_x = np.arange(width, dtype=np.float32)[None, :] + flow_lr[..., 0]
    in_view = (match_x >= 0) & (match_x <= width - 1)
    return Disparity(-flow_lr[..., 0], flow_lr[..., 1].copy(), valid, in_view, rig)


_TEXTURE_WINDOW = 7
_MIN_VERTICAL_SUPPORT = 0.01  # fewer textured consistent pixels: measure over all consistent


def texture_strength(image: np.ndarray) -> np.ndarray:
    """Shi-Tomasi's measure per pixel (the smaller eigenvalue of the structure tensor over a
    7x7 window): high where both flow components are constrained by the image."""
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    return cv2.cornerMinEigenVal(gray, _TEXTURE_WINDOW, 3)


def stereo_metrics(disp: Disparity, cfg: StereoChecksConfig,
                   texture: np.ndarray | None = None) -> dict[str, float]:
    """The checks' statistics; `texture` (texture_strength of the left view) limits the
    vertical one to textured pixels."""
    # Pixels whose match falls outside the other view cannot be checked at all (a convergence
    # shift makes a whole strip of them); they are left out of the left-right fraction.
    checkable = disp.in_view if disp.in_view.any() else np.ones_like(disp.valid)
    lr_fraction = float(disp.valid[checkable].mean())
    if not disp.valid.any():
        return {"lr_fraction": 0.0, "vertical_fraction": 1.0, "vertical_support": 0.0,
                "disparity_range": 0.0, "disparity_min": 0.0, "disparity_max": 0.0}
    d = disp.disparity[disp.valid]
    low, high = np.percentile(d, cfg.range_percentiles)
    measured = disp.valid
    if texture is not None and cfg.vertical_min_texture > 0:
        textured = disp.valid & (texture > cfg.vertical_min_texture)
        if textured.mean() >= _MIN_VERTICAL_SUPPORT:
            measured = textured
    vertical = float((np.abs(disp.vertical[measured]) > cfg.vertical_px).mean())
    return {
        "lr_fraction": round(lr_fraction, 4),
        "vertical_fraction": round(vertical, 4),
        "vertical_support": round(float(measured.mean()), 4),
        "disparity_range": round(float(high - low), 3),
        "disparity_min": round(float(low), 3),
        "disparity_max": round(float(high), 3),
    }


def stereo_reasons(metrics: dict[str, float], cfg: StereoChecksConfig) -> list[Reason]:
    """One reason per failed check, in the paper's order."""
    reasons = []
    if metrics["vertical_fraction"] > cfg.max_vertical_fraction:
        reasons.append(Reason(
            code="vertical_disparity", stage="stereo_checks",
            value=metrics["vertical_fraction"], threshold=cfg.max_vertical_fraction,
            message=f"{metrics['vertical_fraction']:.1%} of consistent, textured pixels have "
            f"vertical disparity > {cfg.vertical_px:g} px (limit {cfg.max_vertical_fraction:.0%})",
        ))
    if metrics["disparity_range"] < cfg.min_range_px:
        reasons.append(Reason(
            code="disparity_range", stage="stereo_checks",
            value=metrics["disparity_range"], threshold=cfg.min_range_px,
            message=f"disparity range {metrics['disparity_range']:.2f} px < {cfg.min_range_px:g}"
            " px: near-zero baseline or a flat scene",
        ))
    if metrics["lr_fraction"] < cfg.min_lr_fraction:
        reasons.append(Reason(
            code="lr_consistency", stage="stereo_checks",
            value=metrics["lr_fraction"], threshold=cfg.min_lr_fraction,
            message=f"{metrics['lr_fraction']:.1%} of pixels pass the left-right check "
            f"(need {cfg.min_lr_fraction:.0%})",
        ))
    return reasons
