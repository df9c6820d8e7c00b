"""The shot checks that compare one measured metric with one recipe threshold: which metric,
which setting, the reason code a failure gives, and which side of the threshold fails.

The stages make these comparisons themselves (`brightness`, `text`, `stereo_checks`); this is
the map of them that the readers need without measuring again: `inspect --what-if` works out a
verdict under other thresholds (`tables.whatif`), and the review page draws each metric against
its threshold (`review.page`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShotCheck:
    metric: str  # the shot's `metrics.<name>` (a column of the shots table)
    section: str  # the recipe's section ...
    setting: str  # ... and setting that holds the threshold
    code: str  # the reason a failure gives
    below: bool  # fails when the metric is below the threshold (else above it)
    enabled: str | None = None  # the recipe's section.name that turns the check off
    # (section.name, value): the check rejects only where that setting has that value
    rejecting: tuple[str, str] | None = None

    @property
    def key(self) -> str:
        """The threshold's recipe key, `section.setting`."""
        return f"{self.section}.{self.setting}"

    @property
    def rejects(self) -> str:
        """Which side of the threshold fails, "below" or "above"."""
        return "below" if self.below else "above"

    def fails(self, metric: np.ndarray, threshold: np.ndarray) -> np.ndarray:
        """Where the metric fails the threshold (NaN, not measured: never)."""
        with np.errstate(invalid="ignore"):
            return metric < threshold if self.below else metric > threshold


# In the order the pipeline runs them (a shot the first rejects is not measured by the rest).
SHOT_CHECKS = (
    ShotCheck("middle_mean_luma", "brightness", "min_mean_luma", "dark", below=True),
    *(ShotCheck(metric, "rectify", setting, "misaligned", below=False,
                enabled="rectify.enabled")
      for metric, setting in (("rectify_offset_px", "max_offset_px"),
                              ("rectify_roll_deg", "max_roll_deg"),
                              ("rectify_scale", "max_scale"))),
    ShotCheck("text_coverage", "text", "max_coverage", "text", below=False,
              enabled="text.enabled"),
    ShotCheck("vertical_fraction", "stereo_checks", "max_vertical_fraction",
              "vertical_disparity", below=False),
    ShotCheck("disparity_range", "stereo_checks", "min_range_px", "disparity_range",
              below=True),
    ShotCheck("lr_fraction", "stereo_checks", "min_lr_fraction", "lr_consistency", below=True),
    # the shots table's `origin_score` (null where the judgement is unknown); with
    # `action = "flag"` it rejects nothing
    ShotCheck("origin_score", "origin", "threshold", "converted", below=False,
              enabled="origin.enabled", rejecting=("origin.action", "reject")),
)
