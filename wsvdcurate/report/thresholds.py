"""The report's threshold numbers: each one-metric check's distribution over the shots with the
threshold and the count either side, and its curve (accepted shots and kept frames as the
threshold moves), from the verdicts `--what-if` works out (`tables.whatif.ShotVerdicts`); the
static check likewise over the kept frames."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..stages.checks import SHOT_CHECKS, ShotCheck
from ..tables.whatif import STATIC, ShotVerdicts, used_values

BINS = 30  # of a distribution
POINTS = 33  # of a curve
NEAR = 0.1  # a near miss: within this share of the threshold


def _threshold(values: np.ndarray) -> float | None:
    """The threshold most shots were held to (their recipes may differ)."""
    values = values[~np.isnan(values)]
    if not values.size:
        return None
    unique, counts = np.unique(values, return_counts=True)
    return float(unique[np.argmax(counts)])


def _span(values: np.ndarray, threshold: float | None) -> tuple[float, float]:
    """The range a figure covers: the values' and the threshold."""
    ends = [float(values.min()), float(values.max())] if values.size else []
    if threshold is not None:
        ends.append(threshold)
    lo, hi = (min(ends), max(ends)) if ends else (0.0, 1.0)
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def distribution(verdicts: ShotVerdicts, check: ShotCheck) -> dict[str, Any]:
    """A check's metric over the shots it measured: histogram, threshold, the count failing and
    passing it, the near misses either side, and the shots it never measured (or was off)."""
    measured = verdicts.measured(check.key)
    values = verdicts.metrics[check.metric][measured]
    threshold = _threshold(verdicts.thresholds[check.key])
    fails = check.fails(values, np.full(values.size, threshold if threshold is not None
                                        else math.nan))
    lo, hi = _span(values, threshold)
    counts, edges = np.histogram(values, bins=BINS, range=(lo, hi))
    near = abs(threshold) * NEAR if threshold else 0.0
    close = np.abs(values - threshold) <= near if threshold is not None else np.zeros(0, bool)
    enabled = verdicts.enabled[check.key]
    return {
        "metric": check.metric, "key": check.key, "code": check.code,
        "rejects": check.rejects, "threshold": threshold,
        "thresholds_used": used_values(verdicts.thresholds[check.key]),
        "measured": int(values.size), "fail": int(fails.sum()),
        "pass": int(values.size - fails.sum()),
        "near_fail": int((close & fails).sum()), "near_pass": int((close & ~fails).sum()),
        "not_measured": int((~measured & verdicts.on(check.key)).sum()),
        "off": int((~enabled).sum()) if enabled is not None else 0,
        "histogram": {"edges": [round(float(e), 5) for e in edges], "counts": counts.tolist()},
    }


def _point(verdicts: ShotVerdicts, changes: dict[str, float]) -> dict[str, Any]:
    """Accepted shots and kept frames under one set of thresholds; the shots unknown (a check
    never measured would decide) and the frames of shots won back a rerun would make."""
    v = verdicts.under(changes)
    accepted = v.accepted == 1
    made = accepted & (v.frames >= 0)
    to_make = accepted & (v.frames < 0)
    share = verdicts.kept_share or 0.0
    return {"accepted": int(accepted.sum()), "unknown": int((v.accepted == -1).sum()),
            "frames": int(v.frames[made].sum()), "shots_to_make": int(to_make.sum()),
            "frames_to_make": round(float(verdicts.frames_to_make(to_make)) * share)}


def curve(verdicts: ShotVerdicts, key: str, values: np.ndarray,
          threshold: float | None) -> dict[str, Any]:
    """Accepted shots and kept frames at POINTS thresholds over the values' range (and at the
    threshold itself), every other threshold as each shot's recipe has it."""
    lo, hi = _span(values, threshold)
    grid = set(np.linspace(lo, hi, POINTS).round(6).tolist())
    if threshold is not None:
        grid.add(threshold)
    points = [{"threshold": t, **_point(verdicts, {key: t})} for t in sorted(grid)]
    return {"key": key, "threshold": threshold, "points": points}


def check_numbers(verdicts: ShotVerdicts) -> list[dict[str, Any]]:
    """Each one-metric check in the pipeline's order: its distribution and its curve."""
    found = []
    for check in SHOT_CHECKS:
        numbers = distribution(verdicts, check)
        values = verdicts.metrics[check.metric][verdicts.measured(check.key)]
        numbers["curve"] = curve(verdicts, check.key, values, numbers["threshold"])
        found.append(numbers)
    return found


def static_numbers(verdicts: ShotVerdicts) -> dict[str, Any]:
    """The static check over the kept frames (a frame under the threshold is dropped): the
    kept frames' metric and its curve. The frames dropped already are not in the tables."""
    values = verdicts.max_flow[~np.isnan(verdicts.max_flow)]
    threshold = _threshold(verdicts.static)
    lo, hi = _span(values, threshold)
    counts, edges = np.histogram(values, bins=BINS, range=(lo, hi))
    return {
        "metric": "max_flow", "key": STATIC, "code": "static", "rejects": "below",
        "threshold": threshold, "measured": int(values.size),
        "histogram": {"edges": [round(float(e), 5) for e in edges], "counts": counts.tolist()},
        "dropped_shots": int(verdicts.was_static.sum()),
        "curve": curve(verdicts, STATIC, values, threshold),
    }
