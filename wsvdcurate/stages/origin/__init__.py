"""A shot's origin: was its second view shot by a second camera (`native`), or made from the
first by a 2D-to-3D converter (`converted`)? A depth network trained on conversions learns the
converter's depth, not the world's.

Judged once per shot, after the stereo checks, on the middle frame's views and their disparity
(`cues`: what the views share once the disparity is undone, the occluded bands only a second
camera sees, and the disparity's own shape; the rectification's vertical residual before
correction supports). The shipped weights (`model`) combine the cues into a score, the
probability of a conversion; `[origin] threshold` decides, `action` rejects (`converted`) or
flags. Too little texture to judge: `unknown`, neither rejected nor flagged.
"""

from __future__ import annotations

import numpy as np

from ...manifest import Origin, Reason, Rectification
from ...recipe import OriginConfig
from ..stereo_checks import Disparity
from .cues import CUES, measure_cues
from .model import load_model

# What each cue says, for the message of a verdict it decided (positive push: converted).
EVIDENCE = {
    "copy_residual": ("the views share their fine detail once the disparity is undone",
                      "the views' fine detail differs as two cameras' does"),
    "shared_grain": ("the two views carry the same grain (a copy)",
                     "the two views carry independent grain (two sensors)"),
    "band_texture": ("the bands only the right eye sees are stretched or smeared",
                     "the bands only the right eye sees hold new texture"),
    "band_share": ("no occluded band beside the depth edges (a smooth warp)",
                   "occluded bands beside the depth edges, as a second camera sees"),
    "range_share": ("a disparity range clamped like a converter's",
                    "a disparity range unlike a converter's"),
    "edges_follow_colour": ("depth edges follow the colour edges",
                            "depth edges independent of the colour edges"),
    "vertical_residual_px": ("geometry too perfect for a rig (no vertical residual)",
                             "a rig's vertical residual before rectification"),
}


def judge_origin(left: np.ndarray, right: np.ndarray, disp: Disparity, cfg: OriginConfig,
                 rectification: Rectification | None = None,
                 site_says_converted: bool = False) -> Origin:
    """The shot's origin from its middle frame's views (the right one as rectified) and their
    disparity; `rectification`, the shot's, whose residual before correction is a cue; where
    the page it came from names a conversion, `[origin] site_weight` is added to the log-odds."""
    cues = measure_cues(left, right, disp, rectification)
    model = load_model()
    prior = cfg.site_weight if site_says_converted else 0.0
    score = round(model.score(cues, prior), 4)
    if (cues["texture_share"] or 0.0) < cfg.min_texture_share:
        return Origin(label="unknown", score=score, cues=_recorded(cues),
                      evidence="too little texture to judge")
    label = "converted" if score > cfg.threshold else "native"
    evidence = deciding_evidence(model.contributions(cues), label)
    if prior and label == "converted":
        evidence += "; the page it came from names a conversion"
    return Origin(label=label, score=score, cues=_recorded(cues), evidence=evidence)


def deciding_evidence(contributions: dict[str, float], label: str, count: int = 2) -> str:
    """The cues that pushed hardest towards the verdict, in words."""
    towards = 1.0 if label == "converted" else -1.0
    ranked = sorted((c * towards, name) for name, c in contributions.items() if c * towards > 0)
    words = [EVIDENCE[name][0 if towards > 0 else 1] for _, name in reversed(ranked[-count:])]
    return "; ".join(words) or "no single cue stands out"


def converted_reason(origin: Origin, cfg: OriginConfig) -> Reason | None:
    """The `converted` reason of a shot judged converted where `[origin] action` rejects."""
    if origin.label != "converted" or cfg.action != "reject":
        return None
    return Reason(code="converted", stage="origin", value=origin.score, threshold=cfg.threshold,
                  message=f"judged a 2D-to-3D conversion (score {origin.score:.2f} > "
                  f"{cfg.threshold:g}): {origin.evidence}")


def _recorded(cues: dict[str, float | None]) -> dict[str, float]:
    return {name: value for name, value in cues.items() if value is not None}


__all__ = ["CUES", "converted_reason", "judge_origin"]
