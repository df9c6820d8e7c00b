"""What a threshold would change, before a rerun: each shot's verdict worked out again from the
metrics its checks measured (the shots table) and its kept frames' static metric (the frames
table), with the thresholds given in place of its recipe's.

A threshold only compares a measured value, so its effect is known without measuring again:
brightness, text, vertical disparity, disparity range, left-right consistency, and the static
check per frame. A shot an earlier check rejected was not measured by the later ones (the
brightness check stops a shot; a shot whose flow failed has no stereo metrics): where such a
metric would decide, the shot is counted unknown. A threshold that changes what is measured
(a working width, a tolerance, the flow) needs a rerun.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..stages.checks import SHOT_CHECKS, ShotCheck
from .read import Tables

STATIC = "frames.static_max_flow_px"  # per frame: a frame under it is dropped
SUPPORTED = (*(c.key for c in SHOT_CHECKS), STATIC)
_SHOT_CODES = {c.code for c in SHOT_CHECKS} | {"static"}


class WhatIfError(ValueError):
    """A --what-if the tables cannot answer; the message says which they can."""


def parse(assignments: list[str]) -> dict[str, float]:
    """`section.name=value` pairs, each a threshold the tables can answer for."""
    found = {}
    for text in assignments:
        key, sep, value = text.partition("=")
        key = key.strip()
        if not sep:
            raise WhatIfError(f"--what-if {text!r}: give section.name=value, e.g. "
                              "stereo_checks.min_lr_fraction=0.6")
        if key not in SUPPORTED:
            raise WhatIfError(
                f"--what-if {key}: not a threshold the tables can answer for (they hold the "
                f"metrics of {', '.join(SUPPORTED)}); a setting that changes what is measured "
                "needs a rerun")
        try:
            found[key] = float(value)
        except ValueError:
            raise WhatIfError(f"--what-if {text!r}: {value!r} is not a number") from None
    return found


def what_if(tables: Tables, changes: dict[str, float]) -> dict[str, Any]:
    """How many shots and kept frames each threshold change would flip, either way."""
    return ShotVerdicts(tables).what_if(changes)


class ShotVerdicts:
    """The shots of processed videos, read from the tables once, with what a verdict under
    other thresholds takes: their metrics, their recipes' thresholds, their kept frames'
    static metric. `under(changes)` answers for any thresholds (`what_if` for one set, the
    report's threshold curves for many)."""

    def __init__(self, tables: Tables) -> None:
        shots, self.frame_shot, self.max_flow = _shots(tables)
        recipes = tables.recipes()
        self.count = shots.num_rows
        self._hashes = pc.unique(shots.column("recipe_hash"))
        self._recipe_of = pc.index_in(shots.column("recipe_hash"), value_set=self._hashes)

        def column(name: str) -> np.ndarray:
            return shots.column(name).to_numpy(zero_copy_only=False).astype(float)

        self.metrics = {c.metric: column(c.metric) for c in SHOT_CHECKS}
        self._recipes = recipes
        self.enabled = {c.key: self.switched_on(c.enabled) if c.enabled else None
                        for c in SHOT_CHECKS}
        for c in SHOT_CHECKS:
            rejects = self.rejecting(c)
            if rejects is not None:
                on = self.enabled[c.key]
                self.enabled[c.key] = rejects if on is None else on & rejects
        self.thresholds = {c.key: self.setting(c.key, math.nan) for c in SHOT_CHECKS}
        self.carried = shots.column("carried").to_numpy(zero_copy_only=False).astype(bool)
        self.was_static = shots.column("was_static").to_numpy(zero_copy_only=False).astype(bool)

        def equal(name: str, value: str) -> np.ndarray:
            return pc.fill_null(pc.equal(shots.column(name), value), False).to_numpy(
                zero_copy_only=False)

        self.accepted_now = equal("status", "accepted")
        self.forced_accept, self.forced_reject = equal("override", "accept"), equal(
            "override", "reject")
        native = equal("override", "native")  # past the origin check whatever its score
        for c in SHOT_CHECKS:
            if c.code == "converted" and self.enabled[c.key] is not None:
                self.enabled[c.key] = self.enabled[c.key] & ~native
        self.kept = np.bincount(self.frame_shot, minlength=self.count).astype(np.int64)
        self.static_best = column("static_best")  # the largest max flow of a shot rejected static
        self.static = self.setting(STATIC, math.nan)
        self.stride = self.setting("frames.stride", 1)
        self.span = column("end_frame") - column("start_frame") - 1  # the last is never kept
        self.kept_share = _kept_share(shots)
        self._recipe_verdicts()

    def _per_shot(self, value_of: Callable[[dict[str, Any] | None], Any], null: Any,
                  dtype: type) -> np.ndarray:
        """A value of each shot's recipe: `value_of` its settings by section (None: a recipe
        the tables do not hold), worked out once a recipe; `null` for a shot with no recipe."""
        values = [value_of(self._recipes.get(h)) for h in self._hashes.to_pylist()]
        by_recipe = np.array([*values, null], dtype=dtype)  # (the last: a null hash)
        return by_recipe[pc.fill_null(self._recipe_of, len(values)).to_numpy()]

    def setting(self, key: str, default: Any) -> np.ndarray:
        """Each shot's recipe's value of `section.name` (`default` where it has none)."""
        section, name = key.split(".")
        return self._per_shot(lambda r: (r or {}).get(section, {}).get(name, default), default,
                              float)

    def switched_on(self, key: str) -> np.ndarray:
        """A check's switch per shot; off in a recipe without its section (a version before
        the stage ran none of it)."""
        section, name = key.split(".")
        return self._per_shot(
            lambda r: True if r is None else bool(r.get(section, {}).get(name, section in r)),
            True, bool)

    def rejecting(self, check: ShotCheck) -> np.ndarray | None:
        """Where a check that can also only flag (`ShotCheck.rejecting`: `[origin] action`)
        rejects, per shot; None for the others."""
        if check.rejecting is None:
            return None
        key, value = check.rejecting
        section, name = key.split(".")
        return self._per_shot(lambda r: (r or {}).get(section, {}).get(name, value) == value,
                              True, bool)

    def on(self, key: str) -> np.ndarray | bool:
        """Where a check (its threshold's key) is on: per shot, or True for a check that has no
        switch."""
        enabled = self.enabled[key]
        return True if enabled is None else enabled

    def frames_to_make(self, shots: np.ndarray) -> int:
        """The frames a rerun would consider for `shots` (won back, their frames never made):
        their span at their recipe's stride, before any frame is dropped static."""
        return int((self.span[shots] // np.maximum(self.stride[shots], 1)).sum())

    def measured(self, key: str) -> np.ndarray:
        """The shots a check (its threshold's key) measured, where it is on."""
        if key not in self._measured:
            check = next(c for c in SHOT_CHECKS if c.key == key)
            on = self.on(key)
            self._measured[key] = on & ~np.isnan(self.metrics[check.metric])
        return self._measured[key]

    def _recipe_verdicts(self) -> None:
        """What stays the same whatever the thresholds changed: each check's failures at the
        recipes' thresholds, the shots some check never measured, and the static check's part
        at the recipes' thresholds (the report asks for hundreds of changes of one)."""
        self._measured: dict[str, np.ndarray] = {}
        self._fails_now = {}
        self._never_measured = np.zeros(self.count, dtype=bool)
        for c in SHOT_CHECKS:
            measured = self.measured(c.key)
            self._fails_now[c.key] = measured & c.fails(self.metrics[c.metric],
                                                        self.thresholds[c.key])
            on = self.on(c.key)
            self._never_measured |= on & np.isnan(self.metrics[c.metric])
        self._static_now = self._static_part(None)

    def checks(self, changes: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """Which shots fail a check with the thresholds given (each shot's recipe's for the
        rest), and which reach a check that was never measured."""
        fails = self.carried.copy()
        for c in SHOT_CHECKS:
            if c.key in changes:
                fails |= self.measured(c.key) & c.fails(self.metrics[c.metric], changes[c.key])
            else:
                fails |= self._fails_now[c.key]
        return fails, self._never_measured & ~fails

    def lost(self, static: float | None) -> np.ndarray:
        """Each shot's kept frames a static threshold would drop."""
        if static is None:
            return np.zeros(self.count, dtype=np.int64)
        under = self.frame_shot[self.max_flow < static]
        return np.bincount(under, minlength=self.count).astype(np.int64)

    def _static_part(self, static: float | None) -> tuple[np.ndarray, ...]:
        """Under a static threshold (None: each shot's recipe's): each shot's frames lost, the
        threshold it is held to, its frames kept (-1: a rerun makes them) and whether the static
        check rejects it."""
        lost = self.lost(static)
        new_static = self.static if static is None or math.isnan(static) else np.full(
            self.count, static)
        accepted = self.accepted_now
        with np.errstate(invalid="ignore"):
            revived = self.was_static & (self.static_best >= new_static)  # some frame moves
        # Frames kept under the thresholds given, of the shots that pass the checks
        frames_after = np.where(accepted, self.kept - lost, -1)
        static_after = (accepted & (frames_after == 0)) | (self.was_static & ~revived)
        return lost, new_static, frames_after, static_after

    def under(self, changes: dict[str, float]) -> Verdicts:
        """Each shot's verdict with the thresholds given in place of its recipe's."""
        new_fail, new_unknown = self.checks(changes)
        lost, new_static, frames_after, static_after = (
            self._static_part(changes[STATIC]) if STATIC in changes else self._static_now)
        ok = np.where(new_unknown, -1, np.where(new_fail | static_after, 0, 1))
        ok[self.forced_accept] = 1
        ok[self.forced_reject] = 0
        return Verdicts(ok, frames_after, lost, new_static)

    def what_if(self, changes: dict[str, float]) -> dict[str, Any]:
        """How many shots and kept frames each threshold change would flip, either way."""
        verdicts = self.under(changes)
        new_ok, lost = verdicts.accepted, verdicts.lost
        old_ok = self.accepted_now.astype(int)  # as recorded
        won = (old_ok == 0) & (new_ok == 1)
        dropped = (old_ok == 1) & (new_ok == 0)
        stays = (old_ok == 1) & (new_ok == 1)
        to_make = won & (verdicts.frames < 0)
        per_check = []
        for c in SHOT_CHECKS:
            if c.key not in changes:
                continue
            measured = self.measured(c.key)
            metric, old = self.metrics[c.metric], self.thresholds[c.key]
            fails_now = measured & c.fails(metric, old)
            fails_then = measured & c.fails(metric, changes[c.key])
            on = self.on(c.key)
            per_check.append({
                "key": c.key, "code": c.code, "value": changes[c.key],
                "now": used_values(old),
                "would_pass": int((fails_now & ~fails_then).sum()),
                "would_fail": int((~fails_now & fails_then).sum()),
                "not_measured": int((on & np.isnan(metric)).sum()),
            })
        result = {
            "changes": changes,
            "shots": self.count,
            "checks": per_check,
            "shots_rejected_to_accepted": int(won.sum()),
            "shots_accepted_to_rejected": int(dropped.sum()),
            "shots_unknown": int((new_ok == -1).sum()),
            "frames_lost": int(self.kept[dropped].sum() + lost[stays].sum()),
            "frames_kept_now": int(self.kept.sum()),
            "shots_to_make": int(to_make.sum()),
            "frames_to_make_span": self.frames_to_make(to_make),
            "kept_share": self.kept_share,
            "frames_gained_unknown_shots": int(
                (stays & (verdicts.static < self.static)).sum()),
        }
        if STATIC in changes:
            result["static"] = {"value": changes[STATIC], "now": used_values(self.static)}
        return result


def used_values(thresholds: np.ndarray) -> list[float]:
    """The thresholds the shots were held to, each once (none: unset)."""
    return [float(v) for v in np.unique(thresholds[~np.isnan(thresholds)])]


@dataclass(frozen=True)
class Verdicts:
    """Each shot's verdict under some thresholds (`ShotVerdicts.under`)."""

    accepted: np.ndarray  # 1 accepted, 0 rejected, -1 unknown (a check never measured decides)
    frames: np.ndarray  # its kept frames that stay, -1 where a rerun would make them
    lost: np.ndarray  # its kept frames the static threshold drops
    static: np.ndarray  # the static threshold it is held to


def _shots(tables: Tables) -> tuple[pa.Table, np.ndarray, np.ndarray]:
    """The shots of videos processed (`ok`), with their recipe and the static reason's value;
    and the kept frames' shot (a row of it) and static metric."""
    videos = tables.read("videos", ["video_id", "status", "recipe_hash"])
    videos = videos.filter(pc.equal(videos.column("status"), "ok")).drop_columns(["status"])
    columns = ["video_id", "shot", "start_frame", "end_frame", "status", "override",
               "reason_codes", *(c.metric for c in SHOT_CHECKS), "frames_kept", "frames_static"]
    shots = tables.read("shots", columns)
    codes = shots.column("reason_codes").combine_chunks()  # (a list column cannot pass a join)
    flat, owner = pc.list_flatten(codes), pc.list_parent_indices(codes).to_numpy()

    def having(codes_found: pa.Array) -> pa.Array:
        """Each shot: whether some reason of it is one of `codes_found` (a bool per code)."""
        mask = pc.fill_null(codes_found, False).to_numpy(zero_copy_only=False)
        return pa.array(np.bincount(owner[mask], minlength=shots.num_rows) > 0)

    not_ours = pc.invert(pc.is_in(flat, value_set=pa.array(sorted(_SHOT_CODES))))
    shots = shots.drop_columns(["reason_codes"]).append_column(
        "carried", having(not_ours)).append_column("was_static", having(pc.equal(flat, "static")))
    shots = shots.join(videos, "video_id", join_type="inner")
    reasons = tables.read("reasons", ["video_id", "shot", "code", "value"])
    best = reasons.filter(pc.equal(reasons.column("code"), "static")).select(
        ["video_id", "shot", "value"]).rename_columns(["video_id", "shot", "static_best"])
    shots = shots.join(best, ["video_id", "shot"], join_type="left outer")
    return (shots, *_frame_rows(tables, shots))


def _frame_rows(tables: Tables, shots: pa.Table) -> tuple[np.ndarray, np.ndarray]:
    """Each kept frame of these shots: its shot's row, and its static metric. A frame's shot is
    found by a number made of its video's place among the shots' videos and its index (no join
    of a table of millions of frames: their video ids are looked up a batch at a time)."""
    ids = pc.unique(shots.column("video_id"))
    index = shots.column("shot").to_numpy(zero_copy_only=False).astype(np.int64)
    width = int(index.max()) + 1 if index.size else 1
    keys = pc.index_in(shots.column("video_id"), value_set=ids).to_numpy().astype(
        np.int64) * width + index
    order = np.argsort(keys)
    known = keys[order]
    rows, flows = [], []
    for batch in tables.batches("frames", ["video_id", "shot", "max_flow"]):
        place = pc.index_in(batch.column("video_id"), value_set=ids)  # null: not these videos
        shot = batch.column("shot").to_numpy(zero_copy_only=False)
        ok = place.is_valid().to_numpy(zero_copy_only=False) & (shot < width)
        key = place.fill_null(0).to_numpy().astype(np.int64)[ok] * width + shot[ok]
        at = np.minimum(np.searchsorted(known, key), max(len(known) - 1, 0))
        found = known[at] == key if len(known) else np.zeros(len(key), dtype=bool)
        rows.append(order[at[found]])
        flows.append(batch.column("max_flow").to_numpy(zero_copy_only=False)
                     .astype(float)[ok][found])
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    return np.concatenate(rows), np.concatenate(flows)


def _kept_share(shots: pa.Table) -> float | None:
    """The share of an accepted shot's checked frames the static check keeps, over the
    dataset: what the frames of a shot won back are estimated at."""
    kept = pc.sum(shots.column("frames_kept")).as_py() or 0.0
    static = pc.sum(shots.column("frames_static")).as_py() or 0.0
    return round(kept / (kept + static), 3) if kept + static else None


def render(result: dict[str, Any]) -> str:
    """The what-if in lines a person reads."""
    def now(values: list[float]) -> str:
        return ", ".join(f"{v:g}" for v in values) or "unset"

    lines = []
    for row in result["checks"]:
        lines.append(f"{row['key']} = {row['value']:g} (the runs used {now(row['now'])}): "
                     f"{row['would_pass']} shots that fail {row['code']} now would pass it, "
                     f"{row['would_fail']} that pass would fail"
                     + (f"; {row['not_measured']} shots were never measured by it"
                        if row["not_measured"] else ""))
    if "static" in result:
        s = result["static"]
        lines.append(f"{STATIC} = {s['value']:g} (the runs used {now(s['now'])}): "
                     f"{result['frames_lost']} of {result['frames_kept_now']} kept frames move "
                     "less and would be dropped" if result["frames_lost"] else
                     f"{STATIC} = {s['value']:g} (the runs used {now(s['now'])}): no kept "
                     "frame would be dropped")
    lines.append(f"shots: {result['shots_rejected_to_accepted']} rejected now would be accepted, "
                 f"{result['shots_accepted_to_rejected']} accepted now would be rejected, of "
                 f"{result['shots']}" + (
                     f"; {result['shots_unknown']} unknown (a check they never reached would "
                     "decide: rerun to know)" if result["shots_unknown"] else ""))
    gained = ""
    if result["shots_to_make"]:
        share = result["kept_share"]
        estimate = (f", about {round(result['frames_to_make_span'] * share)} at this "
                    f"dataset's share kept ({share:.0%})" if share is not None else "")
        gained = (f"; the {result['shots_to_make']} shots won back have no frames yet (a rerun "
                  f"makes them): {result['frames_to_make_span']} frames at the stride{estimate}")
    if result["frames_gained_unknown_shots"]:
        gained += (f"; {result['frames_gained_unknown_shots']} accepted shots would keep some of "
                   "the frames dropped as static now (their motion is not recorded: rerun)")
    lines.append(f"kept frames: {result['frames_lost']} of {result['frames_kept_now']} lost"
                 + gained)
    return "\n".join(lines)
