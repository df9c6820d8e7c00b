"""The training pairs of a run's output: every kept frame with the next kept frame of its shot.

Read from OUT's tables through the same listing as `wsvdcurate frames`, less what a person
rejected by hand in OUT/overrides.json. No torch here: the Dataset and the shard export share it.

overrides.json, as this module reads it (the review tool writes it):

    {"overrides": [{"video": "<video id>", "shot": 3, "verdict": "reject", "note": "...",
                    "time": "..."}, ...]}

(a bare list of entries is read too). An entry with verdict "reject" removes that shot; with
"shot" null or absent it removes the whole video, as does verdict "not_stereo". Other verdicts
("accept", "swap_eyes") need a rerun to change any frame, and are left to it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import groupby, pairwise
from pathlib import Path
from typing import Any

from ..inspect import frame_rows
from ..out import MANIFESTS, OVERRIDES, OutStore, open_out
from ..tables import Tables
from .splits import DEFAULT_RATIOS, DEFAULT_SALT, SPLITS, split_of

_REMOVING = {"reject", "not_stereo"}


@dataclass(frozen=True)
class Clip:
    """One training pair: a kept frame and the next kept frame of its shot. Paths are absolute;
    `flow` is the run's temporal flow EXR from `frame` to `next_frame`, or None when the run
    wrote none for this pair (then it is computed at load)."""

    video: str
    source: str
    shot: int
    frame: int
    next_frame: int
    time: float
    image: Path
    next_image: Path
    disparity: Path
    flow: Path | None
    split: str


def manual_rejects(out: OutStore | Path) -> set[tuple[str, int | None]]:
    """(video id, shot index) pairs rejected by hand in OUT/overrides.json, (video id, None) for a
    whole video; empty when the file does not exist."""
    store = open_out(out)
    path = store.url(OVERRIDES)
    if not store.is_file(OVERRIDES):
        return set()
    data = json.loads(store.read_text(OVERRIDES))
    entries = data.get("overrides") if isinstance(data, dict) else data
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ValueError(f"{path}: expected {{'overrides': [{{'video': ID, 'shot': N, "
                         "'verdict': 'reject', ...}, ...]}; fix or move the file")
    def target(entry: dict[str, Any]) -> tuple[str, int | None]:
        shot = entry.get("shot")
        whole = shot is None or entry.get("verdict") == "not_stereo"
        return str(entry["video"]), None if whole else int(shot)

    return {target(e) for e in entries if e.get("verdict") in _REMOVING}


def _is_rejected(row: dict[str, Any], rejects: set[tuple[str, int | None]]) -> bool:
    return (row["video"], None) in rejects or (row["video"], row["shot"]) in rejects


def _clip(out: OutStore, row: dict[str, Any], following: dict[str, Any], split: str) -> Clip:
    # A written flow EXR holds the flow to the next source frame: it is this pair's flow only
    # when the next kept frame is that frame (not after a static frame or with a stride).
    flow = row["flow"] if row["flow"] and following["frame"] == row["frame"] + 1 else None
    return Clip(
        video=row["video"], source=row["source"], shot=row["shot"], frame=row["frame"],
        next_frame=following["frame"], time=row["time"], image=out.location(row["image"]),
        next_image=out.location(following["image"]), disparity=out.location(row["disparity"]),
        flow=out.location(flow) if flow else None, split=split,
    )


def read_tables(out: OutStore | Path) -> Tables:
    """A run's output's tables (OUT/tables): the listing every reader here takes."""
    store = open_out(out)
    if not store.exists(MANIFESTS):
        raise FileNotFoundError(f"{store.url(MANIFESTS)} not found: pass the --out folder of "
                                "a wsvdcurate run")
    return Tables(store)


def video_recipes(out: OutStore | Path) -> dict[str, dict[str, Any]]:
    """Each video's recipe, by id, from the tables."""
    tables = read_tables(out)
    recipes = tables.recipes()
    videos = tables.read("videos", ["video_id", "recipe_hash"]).to_pylist()
    return {v["video_id"]: recipes.get(v["recipe_hash"], {}) for v in videos}


def list_clips(out: OutStore | Path, split: str | None = None,
               ratios: Sequence[float] = DEFAULT_RATIOS,
               salt: str = DEFAULT_SALT) -> list[Clip]:
    """Every training pair of OUT (split None), or those of the videos in one split."""
    if split not in (None, *SPLITS):
        raise ValueError(f"split must be None or one of {SPLITS}, not {split!r}")
    out = open_out(out).resolved()
    rejects = manual_rejects(out)
    rows = [r for r in frame_rows(read_tables(out)) if not _is_rejected(r, rejects)]
    clips = []
    for (video, _), shot_rows in groupby(rows, key=lambda r: (r["video"], r["shot"])):
        video_split = split_of(video, ratios, salt)
        if split is None or video_split == split:
            ordered = sorted(shot_rows, key=lambda r: r["frame"])
            clips += [_clip(out, a, b, video_split) for a, b in pairwise(ordered)]
    return clips
