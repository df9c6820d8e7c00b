"""The review page's data in two parts, so that it opens quickly however many shots it holds.

The page itself (OUT/review/index.html) holds what its filters, counts and histograms need over
every shot selected: each video's id, path, status, format and reason codes, each shot's index,
status and reason codes (one small number a shot: its "kind", an entry of a table of the
distinct status and codes), and each threshold check's histogram and counts precomputed at
every step of its slider. The cards' data (metrics, reasons' messages, pictures, sources) is in
files of ROWS_PER_FILE rows, OUT/review/shots/page-NNNN.js, which the page loads as script
elements when a card of theirs is to be shown: from disk (file://, where a page may not fetch)
as from `review --serve`.
"""

from __future__ import annotations

import math
import secrets
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..out import REVIEW_SHOTS

ROWS_PER_FILE = 500  # rows (a shot, or a video without shots) in each file of cards' data
HISTOGRAM_BINS = 30
SLIDER_STEPS = 400  # a threshold's slider moves over its range in this many steps
VIDEO_FIELDS = ("source", "source_url", "error", "reasons", "thresholds", "o", "right_first")


def file_key(number: int) -> str:
    return f"{REVIEW_SHOTS}/page-{number:04d}.js"


@dataclass(frozen=True)
class PagedData:
    summary: dict[str, Any]  # the page's own data
    files: list[dict[str, Any]]  # the cards' data, ROWS_PER_FILE rows a file


def paged(data: dict[str, Any]) -> PagedData:
    """`page.page_data`'s videos and shots split into the page's summary and the files of
    cards' data; the two carry the same stamp, so the page can tell files of another build."""
    stamp = secrets.token_hex(8)
    kinds: dict[tuple[str, tuple[str, ...]], int] = {}
    videos, shots, row_kinds, files = [], [], [], []
    current: dict[str, Any] = {"stamp": stamp, "file": 0, "videos": {}, "shots": []}

    def add_row(number: int, video: dict[str, Any], shot: dict[str, Any] | None) -> None:
        nonlocal current
        if len(current["shots"]) == ROWS_PER_FILE:
            files.append(current)
            current = {"stamp": stamp, "file": len(files), "videos": {}, "shots": []}
        current["videos"].setdefault(str(number), {k: video[k] for k in VIDEO_FIELDS})
        current["shots"].append(shot)
        shots.append(None if shot is None else shot["i"])
        key = ("", ()) if shot is None else (shot["s"], tuple(r[0] for r in shot["r"]))
        row_kinds.append(kinds.setdefault(key, len(kinds)))

    for number, video in enumerate(data["videos"]):
        videos.append([video["id"], video["path"], video["status"], video["format"],
                       [r[0] for r in video["reasons"]], len(video["shots"])])
        for shot in video["shots"] or [None]:
            add_row(number, video, shot)
    if current["shots"] or not files:
        files.append(current)
    measured = MeasuredShots.of(data["videos"], [spec["key"] for spec in data["metrics"]])
    summary = {k: v for k, v in data.items() if k != "videos"}
    summary |= {
        "stamp": stamp, "rows_per_file": ROWS_PER_FILE, "files": len(files),
        "metrics": [spec | {"histogram": histogram(spec, measured)} for spec in data["metrics"]],
        "kinds": [[status, list(codes)] for status, codes in kinds],
        "videos": videos, "shots": shots, "kind": row_kinds,
    }
    return PagedData(summary, files)


def _failing(rejects: str, values: np.ndarray, threshold: float | np.ndarray) -> np.ndarray:
    return values < threshold if rejects == "below" else values > threshold


@dataclass(frozen=True)
class MeasuredShots:
    """Every shot's status and metrics as the histograms count them, in columns."""

    rejected_alone_by: np.ndarray  # the code of a shot's every reason if it has one, else ""
    accepted: np.ndarray  # accepted, and not by hand
    values: dict[str, np.ndarray]  # metric: NaN where not measured
    limits: dict[str, np.ndarray]  # metric: the threshold its video's recipe set, or NaN

    @classmethod
    def of(cls, videos: list[dict[str, Any]], metrics: list[str]) -> MeasuredShots:
        alone, accepted = [], []
        values: dict[str, list[float]] = {m: [] for m in metrics}
        limits: dict[str, list[float]] = {m: [] for m in metrics}
        for video in videos:
            own = [video["thresholds"].get(m, math.nan) for m in metrics]
            for shot in video["shots"]:
                codes = {r[0] for r in shot["r"]}
                alone.append(codes.pop() if shot["s"] == "rejected" and len(codes) == 1 else "")
                accepted.append(shot["s"] == "accepted" and not shot["o"])
                for metric, limit in zip(metrics, own, strict=True):
                    value = shot["m"].get(metric)
                    values[metric].append(value if isinstance(value, int | float) else math.nan)
                    limits[metric].append(limit)
        return cls(np.array(alone, dtype=object), np.array(accepted, dtype=bool),
                   {m: np.array(v, dtype=float) for m, v in values.items()},
                   {m: np.array(v, dtype=float) for m, v in limits.items()})


def histogram(spec: dict[str, Any], shots: MeasuredShots) -> dict[str, Any] | None:
    """A threshold check's metric over every shot that measured it: its bins, and at each of
    its slider's steps (the threshold the run used among them) the shots that pass, those a
    move there would win (rejected for this check alone, passing there) and lose (accepted, not
    by hand, failing there). None where no shot measured it or no recipe sets its threshold."""
    key, rejects, threshold = spec["key"], spec["rejects"], spec["threshold"]
    measured = np.isfinite(shots.values[key])
    values = shots.values[key][measured]
    limits = np.where(np.isnan(shots.limits[key][measured]), np.nan if threshold is None
                      else threshold, shots.limits[key][measured])
    only = shots.rejected_alone_by[measured] == spec["code"]
    accepted = shots.accepted[measured]
    if not len(values) or threshold is None:
        return None
    with np.errstate(invalid="ignore"):
        fails_own = _failing(rejects, values, limits)
    lo, hi = min(threshold, values.min()), max(threshold, values.max())
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    bins = np.minimum(HISTOGRAM_BINS - 1,
                      np.floor((values - lo) / (hi - lo) * HISTOGRAM_BINS).astype(int))
    step = (hi - lo) / SLIDER_STEPS
    below = math.ceil((threshold - lo) / step - 1e-9)  # steps from the threshold down to lo
    above = math.ceil((hi - threshold) / step - 1e-9)
    edges = threshold + step * np.arange(-below, above + 1)
    edges[below] = threshold  # exactly: the counts the page opens with are the run's
    won = only & fails_own
    lost = accepted & ~fails_own
    return {
        "lo": float(lo), "hi": float(hi), "min": float(edges[0]), "max": float(edges[-1]),
        "step": step, "at": below, "shots": len(values),
        "bins": np.bincount(bins, minlength=HISTOGRAM_BINS).tolist(),
        "pass": _passing(rejects, values, edges).tolist(),
        "won": _passing(rejects, values[won], edges).tolist(),
        "lost": (int(lost.sum()) - _passing(rejects, values[lost], edges)).tolist(),
    }


def _passing(rejects: str, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """How many of `values` pass at each of `edges` as threshold."""
    ordered = np.sort(values)
    if rejects == "below":  # fails below: passes where value >= threshold
        return len(ordered) - np.searchsorted(ordered, edges, side="left")
    return np.searchsorted(ordered, edges, side="right")
