"""Which shots a review page holds (`wsvdcurate review --status/--reason/--video/--sample`).

At the field's scale a page of every shot is neither readable nor quick to make (each shot's
pictures are looked up, and made where a run did not make them). A selection is worked out from
OUT's shots table alone: the shots of one status, those rejected for one reason, those of one
video, and at most N of them drawn at random (seeded, so the same command gives the same page).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..tables import Tables

Shots = set[tuple[str, int]]  # (video_id, shot index)


@dataclass(frozen=True)
class Selection:
    status: str | None = None  # a shot's status: accepted, rejected
    reason: str | None = None  # a reason code the shot has
    video: str | None = None  # a video id prefix, path or file name (`inspect.find_video`)
    sample: int | None = None  # at most this many of the shots selected, at random
    seed: int = 0

    @property
    def everything(self) -> bool:
        return self == Selection(seed=self.seed)

    def describe(self) -> str:
        """The selection in words, for the page's title and the command's line ("" for every
        shot)."""
        if self.everything:
            return ""
        parts = [f"{self.status} shots" if self.status else "shots"]
        if self.reason:
            parts.append(f"rejected {self.reason}")
        if self.video:
            parts.append(f"of {self.video}")
        if self.sample is not None:
            parts.append(f"{self.sample} at random (seed {self.seed})")
        return ", ".join(parts)

    def shots(self, tables: Tables) -> Shots | None:
        """The (video_id, shot) pairs selected; None for every shot (no selection). Raises
        LookupError where --video matches no single video."""
        if self.everything:
            return None
        table = tables.read("shots", ["video_id", "shot", "status", "reason_codes"])
        ids, indices = table.column("video_id").to_pylist(), table.column("shot").to_pylist()
        keep = np.ones(len(ids), dtype=bool)
        if self.status:
            keep &= np.array(table.column("status").to_pylist(), dtype=object) == self.status
        if self.reason:
            codes = table.column("reason_codes").to_pylist()
            keep &= np.array([self.reason in (c or []) for c in codes], dtype=bool)
        if self.video:
            from ..inspect import find_video

            keep &= np.array(ids, dtype=object) == find_video(tables, self.video)
        chosen = np.flatnonzero(keep)
        if self.sample is not None and len(chosen) > self.sample:
            chosen = np.sort(np.random.default_rng(self.seed).choice(chosen, self.sample,
                                                                     replace=False))
        return {(ids[i], indices[i]) for i in chosen}


EVERY_SHOT = Selection()  # no selection: the page holds every shot
