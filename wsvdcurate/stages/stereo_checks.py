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

from ..flow import FlowBackend, StereoMatch, pixel_grid, stereo_match
from ..flow.sgbm_support import MATCHED_WEIGHT, texture_weight
from ..manifest import Reason
from ..recipe import StereoChecksConfig

_OUT_OF_VIEW = 1e4  # flow sampled outside the image: fails any consistency test
_MATCH_TEXTURE = 1e-3  # gradient energy a match needs (sgbm's support_texture default)


@dataclass(frozen=True)
class Disparity:
    """d = x_left - x_right (= -u of flow(left, right)), its vertical part and validity."""

    disparity: np.ndarray  # float32 (H, W), px at working resolution
    vertical: np.ndarray  # float32 (H, W), v of flow(left, right)
    valid: np.ndarray  # bool (H, W), passes the left-right check
    in_view: np.ndarray  # bool (H, W), the match x - d falls inside the right view
    rig: tuple[float, ...] | None = None  # the backend's vertical misalignment, if it has one
    # bool (H, W): the disparity rests on a cross-checked match with texture under it
    # (`flow.StereoMatch`; for a backend that does not say, where the view has texture)
    matched: np.ndarray | None = None
    # bool (H, W): filled where the other view confirmed no textured match; None: not known
    unsure: np.ndarray | None = None

    def supervision(self, mode: str) -> np.ndarray:
        """The EXR's `valid` mask (recipe `[frames] valid`): "consistent", the left-right check
        without the fills the backend cannot vouch for (`unsure`: with sgbm, the pixels filled
        where the other view confirmed no textured match, occlusions mostly, and the inside of
        a large flat surface that took no plane; both directions fill them alike); "matched",
        the consistent pixels that rest on a match of their own; "checked", the left-right
        check alone."""
        if mode == "checked" or (mode == "consistent" and self.unsure is None):
            return self.valid
        if mode == "consistent":
            return self.valid & ~self.unsure
        if mode == "matched":
            return self.valid & self.matched if self.matched is not None else self.valid
        raise ValueError(f"unknown valid mask {mode!r}: use 'consistent', 'matched' or "
                         "'checked'")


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
    return disparity_of_match(stereo_match(backend, left, right, rig), left, tolerance_px)


def disparity_of_match(match: StereoMatch, left: np.ndarray, tolerance_px: float) -> Disparity:
    """The disparity of a pair's `StereoMatch`, with its left-right check and what rests on a
    match; `left`, the left view, says where it has texture for a backend that does not say."""
    matched = match.matched if match.matched is not None else textured(left)
    return disparity_of(match.flow_lr, match.flow_rl, tolerance_px, match.rig, matched,
                        match.unsure)


def disparity_of(flow_lr: np.ndarray, flow_rl: np.ndarray, tolerance_px: float,
                 rig: tuple[float, ...] | None = None, matched: np.ndarray | None = None,
                 unsure: np.ndarray | None = None) -> Disparity:
    """The disparity of a pair's two flows (left to right, right to left), with their
    left-right check."""
    valid = lr_consistent(flow_lr, flow_rl, tolerance_px)
    width = flow_lr.shape[1]
    match_x = np.arange(width, dtype=np.float32)[None, :] + flow_lr[..., 0]
    in_view = (match_x >= 0) & (match_x <= width - 1)
    return Disparity(-flow_lr[..., 0], flow_lr[..., 1].copy(), valid, in_view, rig, matched,
                     unsure)


def textured(view: np.ndarray) -> np.ndarray:
    """Where a view has the horizontal texture a stereo match needs (sgbm's own measure, at its
    default: `sgbm_support.texture_weight`): the `matched` mask of a backend that gives none."""
    gray = cv2.cvtColor(view, cv2.COLOR_RGB2GRAY) if view.ndim == 3 else view
    return texture_weight(gray, _MATCH_TEXTURE) >= MATCHED_WEIGHT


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
