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
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..stages.checks import SHOT_CHECKS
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
    shots = _shots(tables, changes.get(STATIC))
    recipes = tables.recipes()
    hashes = shots.column("recipe_hash").to_pylist()

    def setting(key: str, default: Any) -> np.ndarray:
        section, name = key.split(".")
        values = {h: recipes.get(h, {}).get(section, {}).get(name, default) for h in set(hashes)}
        return np.array([values[h] for h in hashes], dtype=float)

    def column(name: str) -> np.ndarray:
        return shots.column(name).to_numpy(zero_copy_only=False).astype(float)

    def switched_on(key: str) -> np.ndarray:
        """A check's switch per shot; off in a recipe without its section (a version before
        the stage ran none of it)."""
        section, name = key.split(".")
        values = {h: recipes[h].get(section, {}).get(name, section in recipes[h])
                  if h in recipes else True for h in set(hashes)}
        return np.array([bool(values[h]) for h in hashes])

    metrics = {c.metric: column(c.metric) for c in SHOT_CHECKS}
    enabled = {c.key: switched_on(c.enabled) if c.enabled else None for c in SHOT_CHECKS}
    old = {c.key: setting(c.key, math.nan) for c in SHOT_CHECKS}  # each shot's recipe's
    new = {k: np.full(len(hashes), changes[k]) if k in changes else v for k, v in old.items()}
    carried = shots.column("carried").to_numpy(zero_copy_only=False).astype(bool)
    was_static = shots.column("was_static").to_numpy(zero_copy_only=False).astype(bool)
    status = np.array(shots.column("status").to_pylist())
    override = np.array(shots.column("override").to_pylist(), dtype=object)

    def checks(thresholds: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Which shots fail a check, and which reach a check that was never measured."""
        fails = carried.copy()
        unknown = np.zeros(len(hashes), dtype=bool)
        for c in SHOT_CHECKS:
            on = enabled[c.key] if enabled[c.key] is not None else True
            measured = ~np.isnan(metrics[c.metric])
            fails |= on & measured & c.fails(metrics[c.metric], thresholds[c.key])
            unknown |= on & ~measured
        return fails, unknown & ~fails

    new_fail, new_unknown = checks(new)
    kept = column("kept").astype(np.int64)
    lost = column("lost").astype(np.int64)
    best = column("static_best")  # the largest max flow of a shot rejected static
    old_static = setting(STATIC, math.nan)
    new_static = np.full(len(hashes), changes.get(STATIC, math.nan))
    new_static = np.where(np.isnan(new_static), old_static, new_static)
    accepted = status == "accepted"
    with np.errstate(invalid="ignore"):
        revived = was_static & (best >= new_static)  # some frame of it would move enough
    # Frames kept under the thresholds given, of the shots that pass the checks
    frames_after = np.where(accepted, kept - lost, -1)  # -1: its frames are made by a rerun
    static_after = (accepted & (frames_after == 0)) | (was_static & ~revived)

    old_ok = accepted.astype(int)  # as recorded
    new_ok = np.where(new_unknown, -1, (~new_fail & ~static_after).astype(int))
    new_ok = np.where(override == "accept", 1, np.where(override == "reject", 0, new_ok))
    won = (old_ok == 0) & (new_ok == 1)
    dropped = (old_ok == 1) & (new_ok == 0)
    stays = (old_ok == 1) & (new_ok == 1)
    to_make = won & (frames_after < 0)
    stride = setting("frames.stride", 1)
    span = column("end_frame") - column("start_frame") - 1  # the last frame is never kept
    per_check = []
    for c in SHOT_CHECKS:
        if c.key not in changes:
            continue
        on = enabled[c.key] if enabled[c.key] is not None else True
        measured = on & ~np.isnan(metrics[c.metric])
        fails_now = measured & c.fails(metrics[c.metric], old[c.key])
        fails_then = measured & c.fails(metrics[c.metric], new[c.key])
        per_check.append({
            "key": c.key, "code": c.code, "value": changes[c.key],
            "now": sorted({float(v) for v in old[c.key] if not math.isnan(v)}),
            "would_pass": int((fails_now & ~fails_then).sum()),
            "would_fail": int((~fails_now & fails_then).sum()),
            "not_measured": int((on & np.isnan(metrics[c.metric])).sum()),
        })
    result = {
        "changes": changes,
        "shots": len(hashes),
        "checks": per_check,
        "shots_rejected_to_accepted": int(won.sum()),
        "shots_accepted_to_rejected": int(dropped.sum()),
        "shots_unknown": int((new_ok == -1).sum()),
        "frames_lost": int(kept[dropped].sum() + lost[stays].sum()),
        "frames_kept_now": int(kept.sum()),
        "shots_to_make": int(to_make.sum()),
        "frames_to_make_span": int((span[to_make] // np.maximum(stride[to_make], 1)).sum()),
        "kept_share": _kept_share(shots),
        "frames_gained_unknown_shots": int((stays & (new_static < old_static)).sum()),
    }
    if STATIC in changes:
        result["static"] = {"value": changes[STATIC],
                            "now": sorted({float(v) for v in old_static if not math.isnan(v)})}
    return result


def _shots(tables: Tables, static: float | None) -> pa.Table:
    """The shots of videos processed (`ok`), with their recipe, kept frames, frames a static
    threshold would drop, and the static reason's value."""
    videos = tables.read("videos", ["video_id", "status", "recipe_hash"])
    videos = videos.filter(pc.equal(videos.column("status"), "ok")).drop_columns(["status"])
    columns = ["video_id", "shot", "start_frame", "end_frame", "status", "override",
               "reason_codes", *(c.metric for c in SHOT_CHECKS), "frames_kept", "frames_static"]
    shots = tables.read("shots", columns)
    codes = shots.column("reason_codes").to_pylist()  # a list column cannot pass a join
    shots = shots.drop_columns(["reason_codes"]).append_column(
        "carried", pa.array([any(c not in _SHOT_CODES for c in cs) for cs in codes])
    ).append_column("was_static", pa.array(["static" in cs for cs in codes], pa.bool_()))
    shots = shots.join(videos, "video_id", join_type="inner")
    frames = tables.read("frames", ["video_id", "shot", "max_flow"])
    kept = frames.group_by(["video_id", "shot"]).aggregate([("max_flow", "count")])
    kept = kept.rename_columns(["video_id", "shot", "kept"])
    if static is not None:
        under = frames.filter(pc.less(frames.column("max_flow"), static))
    else:
        under = frames.slice(0, 0)
    lost = under.group_by(["video_id", "shot"]).aggregate([("max_flow", "count")])
    lost = lost.rename_columns(["video_id", "shot", "lost"])
    reasons = tables.read("reasons", ["video_id", "shot", "code", "value"])
    best = reasons.filter(pc.equal(reasons.column("code"), "static")).select(
        ["video_id", "shot", "value"]).rename_columns(["video_id", "shot", "static_best"])
    for table in (kept, lost, best):
        shots = shots.join(table, ["video_id", "shot"], join_type="left outer")
    return shots.set_column(shots.schema.get_field_index("kept"), "kept",
                            pc.fill_null(shots.column("kept"), 0)).set_column(
        shots.schema.get_field_index("lost"), "lost", pc.fill_null(shots.column("lost"), 0))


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
