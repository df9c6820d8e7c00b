"""Eye order from the content: which stored view is the left eye (the paper's "inverted cameras").

Swapping the views only negates disparity, and disparities of both signs are normal (towed-in
rigs, a convergence plane inside the scene), so the sign cannot tell. Occlusions can. The left
eye sees a strip of background beside the left edge of every foreground object that the right
eye cannot see; those pixels fail the left-right check. Along a row of the left view such a strip
runs from background (smaller disparity) to the object (larger disparity), and the object's
outline, a strong image edge, is at the strip's right end. With the eyes swapped the disparities
are negated and the strip lies beside the object's right edge: it still runs from smaller to
larger disparity, but the outline is at its left end. Each strip is a vote for one order.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from ..manifest import EyeOrder
from ..recipe import StereoFormatConfig
from .stereo_checks import Disparity

_EDGE_RATIO = 1.5  # one end's gradient over the other's for a strip to vote
_MIN_STRIP_PX = 2
_MAX_STRIP_FRACTION = 0.2  # of the view width: wider failures are not occlusion strips


@dataclass
class Votes:
    """Strips whose outline says the first stored view is the left eye, or the right eye."""

    left_first: int = 0
    right_first: int = 0

    def __add__(self, other: Votes) -> Votes:
        return Votes(self.left_first + other.left_first, self.right_first + other.right_first)

    @property
    def total(self) -> int:
        return self.left_first + self.right_first

    @property
    def score(self) -> float:
        """+1: all say the first view is the left eye; -1: all say it is the right eye."""
        return (self.left_first - self.right_first) / self.total if self.total else 0.0


def occlusion_votes(first: np.ndarray, disp: Disparity) -> Votes:
    """The votes of one view pair: `first` is the stored first view (RGB), `disp` its disparity
    against the second view, taken as if the first were the left eye."""
    gray = cv2.cvtColor(first, cv2.COLOR_RGB2GRAY) if first.ndim == 3 else first
    edges = cv2.blur(np.abs(cv2.Sobel(gray.astype(np.float32), cv2.CV_32F, 1, 0, ksize=3)),
                     (3, 3))
    h, w = gray.shape
    failed = ~disp.valid & disp.in_view
    # Runs of failed pixels along each row, found on the rows laid end to end with a valid
    # column between them so that no run crosses a row.
    padded = np.zeros((h, w + 2), np.int8)
    padded[:, 1:-1] = failed
    steps = np.diff(padded.ravel())
    starts, ends = np.nonzero(steps == 1)[0], np.nonzero(steps == -1)[0]
    rows, start_col, end_col = starts // (w + 2), starts % (w + 2), ends % (w + 2)
    width = end_col - start_col
    keep = ((start_col >= 2) & (end_col <= w - 3) & (width >= _MIN_STRIP_PX)
            & (width <= _MAX_STRIP_FRACTION * w))
    rows, before, after, width = rows[keep], start_col[keep] - 1, end_col[keep], width[keep]
    bounded = disp.valid[rows, before] & disp.valid[rows, after]
    jump = disp.disparity[rows, after] - disp.disparity[rows, before]
    occlusion = bounded & (jump >= np.maximum(_MIN_STRIP_PX, 0.5 * width))
    rows, before, after = rows[occlusion], before[occlusion], after[occlusion]
    # The same window across each end: two columns outside the strip and two inside.
    edge_before = np.max([edges[rows, np.clip(before + k, 0, w - 1)] for k in (-1, 0, 1, 2)],
                         axis=0)
    edge_after = np.max([edges[rows, np.clip(after + k, 0, w - 1)] for k in (-2, -1, 0, 1)],
                        axis=0)
    return Votes(int((edge_after > _EDGE_RATIO * edge_before).sum()),
                 int((edge_before > _EDGE_RATIO * edge_after).sum()))


def decide_eye_order(votes: Iterable[Votes], declared_right_first: bool | None,
                     cfg: StereoFormatConfig) -> EyeOrder:
    """The order from the recipe if it forces one, else from the container, else from the
    content where its votes are clear; a container is overruled only by strong content."""
    total = sum(votes, Votes())
    score, count = round(total.score, 4), total.total
    content_says = (None if count < cfg.eye_order_min_votes or
                    abs(score) < cfg.eye_order_min_score else score < 0)
    confidence = round(min(1.0, abs(score) / max(cfg.eye_order_strong_score, 1e-6))
                       if content_says is not None else 0.0, 4)
    common = {"score": score, "votes": count, "confidence": confidence}
    if cfg.eye_order != "auto":
        return EyeOrder(right_first=cfg.eye_order == "right_first", source="recipe", **common)
    if declared_right_first is None:
        return EyeOrder(right_first=bool(content_says), source="content" if content_says
                        is not None else "default", **common)
    strong = (content_says is not None and count >= 2 * cfg.eye_order_min_votes
              and abs(score) >= cfg.eye_order_strong_score)
    if content_says is None or content_says == declared_right_first:
        return EyeOrder(right_first=declared_right_first, source="container", **common)
    declared = "right" if declared_right_first else "left"
    if strong:
        return EyeOrder(right_first=content_says, source="content", **common,
                        warning=f"the container declares the {declared} view first, but the "
                        f"content strongly says otherwise ({count} occlusion strips, score "
                        f"{score:+.2f}): the views were swapped; set [stereo_format] eye_order "
                        "to force an order")
    return EyeOrder(right_first=declared_right_first, source="container", **common,
                    warning=f"the content leans against the container's order ({count} "
                    f"occlusion strips, score {score:+.2f}), not strongly enough to overrule it")
