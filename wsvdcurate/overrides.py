"""Verdicts given by hand: OUT/overrides.json, written by `review --serve` and `override`.

The paper curated by hand twice: outliers removed after the stereo split, and videos with
obviously wrong disparity removed at the end. This file holds those decisions so that a rerun
honours them (`fold.py` folds them into the manifests):

    {"overrides": [{"video": "<id>", "shot": 3, "verdict": "reject", "note": "...",
                    "time": "2025-01-01T12:00:00+00:00"}, ...]}

One entry per (video, shot); `shot` null is the video itself. Shot verdicts: `accept`,
`reject`, `native` (its origin is native, whatever `[origin]` judged). Video verdicts:
`swap_eyes` (the eyes are stored the other way round), `not_stereo`, `reject`.
wsvdcurate.train reads the same file (`train/clips.py`).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal, get_args

from pydantic import ValidationError

from .manifest import Override
from .out import OVERRIDES, OutStore, open_out

Verdict = Literal["accept", "reject", "native", "swap_eyes", "not_stereo"]
SHOT_VERDICTS = ("accept", "reject", "native")
VIDEO_VERDICTS = ("reject", "swap_eyes", "not_stereo")


class OverridesError(ValueError):
    """overrides.json cannot be read or an override makes no sense; the message says why."""


def check_entry(verdict: str, shot: int | None) -> None:
    """Raise OverridesError for a verdict that does not apply at that level."""
    if verdict not in get_args(Verdict):
        raise OverridesError(f"unknown verdict {verdict!r}: one of {', '.join(get_args(Verdict))}")
    if shot is not None and verdict not in SHOT_VERDICTS:
        raise OverridesError(f"{verdict} is about a whole video: give no shot")
    if shot is None and verdict not in VIDEO_VERDICTS:
        raise OverridesError(f"{verdict} is about one shot: give its index")


def read_overrides(out: OutStore | Path) -> list[Override]:
    """Every entry of OUT/overrides.json, in file order; none when it does not exist."""
    store = open_out(out)
    path = store.url(OVERRIDES)
    try:
        data = json.loads(store.read_text(OVERRIDES))
    except FileNotFoundError:
        return []
    except (OSError, ValueError) as exc:
        raise OverridesError(f"{path} cannot be read ({exc}): fix or move it") from exc
    entries = data.get("overrides") if isinstance(data, dict) else data
    try:
        found = [Override.model_validate(e) for e in entries]
        for entry in found:
            check_entry(entry.verdict, entry.shot)
    except (TypeError, ValidationError, OverridesError) as exc:
        raise OverridesError(f"{path}: expected {{'overrides': [{{'video': ID, 'shot': N or "
                             f"null, 'verdict': ..., 'note': ..., 'time': ...}}]}} ({exc}); "
                             "fix or move the file") from exc
    return found


def write_overrides(out: OutStore | Path, entries: list[Override]) -> None:
    """OUT/overrides.json, atomically (readers never see half a file)."""
    store = open_out(out)
    store.write_json(OVERRIDES, {"overrides": [e.model_dump(mode="json") for e in entries]},
                     indent=2)


def set_override(out: OutStore | Path, video: str, shot: int | None, verdict: str | None,
                 note: str = "") -> list[Override]:
    """Set (or with verdict None, clear) the entry of (video, shot); returns every entry."""
    if verdict is not None:
        check_entry(verdict, shot)
    store = open_out(out)
    with store.overrides_lock():  # one writer at a time (the server's threads, `override`)
        entries = [e for e in read_overrides(store) if (e.video, e.shot) != (video, shot)]
        if verdict is not None:
            entries.append(Override(video=video, shot=shot, verdict=verdict, note=note,
                                    time=datetime.now(UTC).isoformat(timespec="seconds")))
        write_overrides(store, entries)
    return entries


def overrides_of(entries: list[Override], video: str) -> list[Override]:
    """The entries about one video, the video's own first, then by shot."""
    mine = [e for e in entries if e.video == video]
    return sorted(mine, key=lambda e: -1 if e.shot is None else e.shot)
