"""The report's numbers from OUT's tables: the overview `inspect` gives (`inspect.totals`), the
funnel, the reasons by stage, the dataset's figures as a paper's Table 1 gives them, per source
and per format, and the run's cost. Every function here returns plain data (numbers, lists,
dicts), which the page and `numbers.json` show as they are and the figures draw."""

from __future__ import annotations

import json
from collections import Counter
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ..inspect import totals
from ..out import FETCH_RECORDS
from ..stages.checks import SHOT_CHECKS
from ..tables import Tables
from ..tables.schema import SCHEMAS

# The shot reasons in the order the pipeline gives them: the one-metric checks' (in the order
# they run), then the others. The funnel's steps; codes not listed (a stage added since) come
# before `static`.
FUNNEL_ORDER = tuple(dict.fromkeys([*(c.code for c in SHOT_CHECKS), "flow_error", "converted",
                                    "static", "manual"]))
STEREO_FORMATS = ("sbs", "top_bottom", "multiview")
# Columns of the shots table that the rectify and origin stages add, shown where they exist
RECTIFICATION = tuple(c for c in SCHEMAS["shots"].names if c.startswith("rectification_"))
ORIGIN = ("origin_label", "origin_score")
TOP_GROUPS = 20  # rows of the per-source tables (the rest summed in one row)

VIDEO_COLUMNS = ["video_id", "status", "format", "error_code", "shots", "accepted_shots",
                 "kept_frames", "overrides", "width", "height", "view_width", "view_height",
                 "fps", "duration", "source_url", "source_uploader", "timing"]


def _np(table: pa.Table, name: str, dtype: Any = float) -> np.ndarray:
    return table.column(name).to_numpy(zero_copy_only=False).astype(dtype)


def _counts(values: list[Any]) -> dict[str, int]:
    """Counts by value, largest first (None as "unknown")."""
    found = Counter("unknown" if v is None else str(v) for v in values)
    return dict(sorted(found.items(), key=lambda kv: (-kv[1], kv[0])))


def fetch_statuses(tables: Tables) -> dict[str, int] | None:
    """The sources `run` fetched into OUT, by fetch status (null: OUT fetched nothing)."""
    store = tables.store
    if not store.is_file(FETCH_RECORDS):
        return None
    statuses = []
    for line in store.read_text(FETCH_RECORDS).splitlines():
        try:
            statuses.append(json.loads(line).get("status"))
        except ValueError:
            continue
    return _counts(statuses)


def funnel_order(codes: set[str]) -> list[str]:
    """The shot reasons found, in the pipeline's order (FUNNEL_ORDER, others before static)."""
    known = [c for c in FUNNEL_ORDER if c in codes]
    others = sorted(codes - set(FUNNEL_ORDER))
    at = known.index("static") if "static" in known else len(known)
    return known[:at] + others + known[at:]


def funnel(videos: pa.Table, shots: pa.Table, reasons: pa.Table,
           fetched: dict[str, int] | None) -> list[dict[str, Any]]:
    """The steps from sources to frames: each step's count, its share of the step before and
    of the first, and its parts (`by`) where it has them."""
    ok = pc.equal(videos.column("status"), "ok")
    stereo = videos.filter(ok)
    steps: list[dict[str, Any]] = []
    if fetched is not None:
        steps.append({"step": "sources listed", "count": sum(fetched.values()), "by": fetched})
        steps.append({"step": "fetched", "count": fetched.get("ok", 0)})
    steps.append({"step": "videos", "count": videos.num_rows,
                  "by": _counts(videos.column("status").to_pylist())})
    steps.append({"step": "stereo (processed)", "count": stereo.num_rows,
                  "by": _counts(stereo.column("format").to_pylist())})
    by_origin = (_counts(shots.column("origin_label").to_pylist())
                 if "origin_label" in shots.column_names else None)
    steps.append({"step": "shots", "count": shots.num_rows,
                  **({"by": by_origin} if by_origin else {})})
    shot_reasons = reasons.filter(pc.is_valid(reasons.column("shot")))
    order = funnel_order(set(shot_reasons.column("code").to_pylist()))
    first = _first_failed(shot_reasons, order)
    for position, code in enumerate(order):
        steps.append({"step": f"past {code}", "count": shots.num_rows - int(
            (first <= position).sum()), "code": code})
    steps.append({"step": "accepted", "count": int(pc.sum(pc.equal(
        shots.column("status"), "accepted")).as_py() or 0)})
    steps.append({"step": "frames kept", "count": int(pc.sum(
        videos.column("kept_frames")).as_py() or 0)})
    units = {"sources listed": "sources", "fetched": "sources", "videos": "videos",
             "stereo (processed)": "videos", "frames kept": "frames"}
    for before, step in zip([None, *steps], steps, strict=False):
        step["unit"] = units.get(step["step"], "shots")
        if before is not None and before["unit"] == step["unit"] and before["count"]:
            step["share_of_previous"] = round(step["count"] / before["count"], 4)
    return steps


def _first_failed(shot_reasons: pa.Table, order: list[str]) -> np.ndarray:
    """For each shot with reasons, the funnel position of its first (one value per shot)."""
    if not shot_reasons.num_rows:
        return np.zeros(0, dtype=int)
    position = pc.index_in(shot_reasons.column("code"), value_set=pa.array(order, pa.string()))
    table = pa.table({"video_id": shot_reasons.column("video_id"),
                      "shot": shot_reasons.column("shot"), "position": position})
    first = table.group_by(["video_id", "shot"]).aggregate([("position", "min")])
    return _np(first, "position_min", int)


def reasons_by_stage(reasons: pa.Table) -> list[dict[str, Any]]:
    """Each stage's reasons: code, level (video or shot) and count, stages in pipeline order."""
    level = pc.if_else(pc.is_valid(reasons.column("shot")), "shot", "video")
    table = pa.table({"stage": reasons.column("stage"), "code": reasons.column("code"),
                      "level": level})
    rows = table.group_by(["stage", "code", "level"]).aggregate([("code", "count")]).to_pylist()
    place = {code: i for i, code in enumerate(("not_stereo", "unsupported_format",
                                               *FUNNEL_ORDER))}
    rows.sort(key=lambda r: (place.get(r["code"], len(place)), r["stage"], r["level"]))
    return [{"stage": r["stage"], "code": r["code"], "level": r["level"],
             "count": r["code_count"]} for r in rows]


def _quantiles(values: np.ndarray) -> dict[str, float] | None:
    values = values[~np.isnan(values)]
    if not values.size:
        return None
    q = np.quantile(values, [0.0, 0.05, 0.5, 0.95, 1.0])
    return {"count": int(values.size), "mean": round(float(values.mean()), 4),
            **{k: round(float(v), 4) for k, v in zip(("min", "p5", "median", "p95", "max"), q,
                                                     strict=True)}}


def _histogram(values: np.ndarray, bins: int = 30) -> dict[str, list[float]] | None:
    values = values[~np.isnan(values)]
    if not values.size:
        return None
    counts, edges = np.histogram(values, bins=bins)
    return {"edges": [round(float(e), 4) for e in edges], "counts": counts.tolist()}


def accepted_shots(videos: pa.Table, shots: pa.Table) -> pa.Table:
    """The accepted shots, with their clip's length in seconds (at their video's rate)."""
    accepted = shots.filter(pc.equal(shots.column("status"), "accepted"))
    accepted = accepted.select([f.name for f in accepted.schema  # (nested ones cannot join)
                                if not pa.types.is_nested(f.type)])
    rates = videos.select(["video_id", "fps"])
    accepted = accepted.join(rates, "video_id", join_type="left outer")
    frames = pc.subtract(accepted.column("end_frame"), accepted.column("start_frame"))
    seconds = pc.divide(pc.cast(frames, pa.float64()), accepted.column("fps"))
    return accepted.append_column("seconds", seconds)


def dataset_figures(videos: pa.Table, shots: pa.Table) -> dict[str, Any]:
    """The dataset as a paper's Table 1 gives it: videos, clips (accepted shots), frames, hours,
    clip lengths, resolutions, formats, disparity range; origin and rectification where the
    shots table records them."""
    clips = accepted_shots(videos, shots)
    seconds = _np(clips, "seconds")
    with_clips = pc.greater(videos.column("accepted_shots"), 0)
    stereo = videos.filter(pc.equal(videos.column("status"), "ok"))
    resolution = [f"{w}x{h}" if w else None for w, h in zip(
        stereo.column("width").to_pylist(), stereo.column("height").to_pylist(), strict=True)]
    view = [f"{w}x{h}" if w else None for w, h in zip(
        stereo.column("view_width").to_pylist(), stereo.column("view_height").to_pylist(),
        strict=True)]
    found: dict[str, Any] = {
        "videos": videos.num_rows,
        "videos_with_clips": int(pc.sum(with_clips).as_py() or 0),
        "clips": clips.num_rows,
        "frames": int(pc.sum(videos.column("kept_frames")).as_py() or 0),
        "hours_of_clips": round(float(np.nansum(seconds)) / 3600, 4),
        "hours_of_video": round(float(np.nansum(_np(videos, "duration"))) / 3600, 4),
        "clip_seconds_mean": round(float(np.nanmean(seconds)), 3) if seconds.size else None,
        "clip_seconds_median": round(float(np.nanmedian(seconds)), 3) if seconds.size else None,
        "clip_seconds": _histogram(seconds),
        "resolutions": _counts(resolution),
        "view_resolutions": _counts(view),
        "formats": _counts(videos.column("format").to_pylist()),
        "disparity_range": _quantiles(_np(clips, "disparity_range")),
        "disparity_range_histogram": _histogram(_np(clips, "disparity_range")),
        "disparity_min": _quantiles(_np(clips, "disparity_min")),
        "disparity_max": _quantiles(_np(clips, "disparity_max")),
    }
    if "origin_label" in clips.column_names:
        found["origin"] = _counts(clips.column("origin_label").to_pylist())
    if "rectification_applied" in clips.column_names:
        found["rectification"] = _rectification(clips)
    return found


def _rectification(clips: pa.Table) -> dict[str, Any]:
    """How many clips had their right view corrected, and the corrections' sizes."""
    applied = [bool(v) for v in clips.column("rectification_applied").to_pylist()]
    found: dict[str, Any] = {"applied": sum(applied), "not_applied": len(applied) - sum(applied)}
    for name in RECTIFICATION:
        if name != "rectification_applied" and name in clips.column_names:
            found[name] = _quantiles(np.abs(_np(clips, name)) if "offset" in name or "roll" in
                                     name else _np(clips, name))
    return found


def _site(url: str | None) -> str:
    if not url:
        return "local files"
    host = urlsplit(url).hostname or url
    return host.removeprefix("www.")


def _grouped(videos: pa.Table, keys: list[str]) -> list[dict[str, Any]]:
    """Counts and acceptance by `group` (a column of `videos`): videos, stereo videos, shots,
    accepted shots, kept frames; the largest TOP_GROUPS, the rest in one row."""
    table = pa.table({"group": keys, "ok": pc.cast(pc.equal(videos.column("status"), "ok"),
                                                   pa.int64()),
                      "shots": videos.column("shots"), "accepted": videos.column("accepted_shots"),
                      "frames": videos.column("kept_frames")})
    rows = table.group_by("group").aggregate([("ok", "count"), ("ok", "sum"), ("shots", "sum"),
                                              ("accepted", "sum"), ("frames", "sum")]).to_pylist()
    rows.sort(key=lambda r: (-r["ok_count"], r["group"]))
    found = [{"group": r["group"], "videos": r["ok_count"], "stereo": r["ok_sum"],
              "shots": r["shots_sum"], "accepted": r["accepted_sum"], "frames": r["frames_sum"]}
             for r in rows]
    if len(found) > TOP_GROUPS:
        rest = found[TOP_GROUPS:]
        summed = {k: sum(r[k] for r in rest)
                  for k in ("videos", "stereo", "shots", "accepted", "frames")}
        found = [*found[:TOP_GROUPS], {"group": f"{len(rest)} others", **summed}]
    for r in found:
        r["acceptance"] = round(r["accepted"] / r["shots"], 4) if r["shots"] else None
    return found


def per_source(videos: pa.Table) -> dict[str, list[dict[str, Any]]]:
    """Counts and acceptance by site (the source page's host), and by uploader or channel."""
    sites = [_site(u) for u in videos.column("source_url").to_pylist()]
    found = {"site": _grouped(videos, sites)}
    uploaders = videos.column("source_uploader").to_pylist()
    if any(uploaders):
        found["uploader"] = _grouped(videos, [u or "unknown" for u in uploaders])
    return found


def per_format(videos: pa.Table) -> list[dict[str, Any]]:
    return _grouped(videos, [f or "unknown" for f in videos.column("format").to_pylist()])


def cost(videos: pa.Table) -> dict[str, Any] | None:
    """Seconds by what the manifests say they were spent on (`timing`), per video and per kept
    frame; null where no manifest records any."""
    timing = videos.column("timing").combine_chunks()
    if not isinstance(timing, pa.MapArray):  # (no videos: an empty chunked array)
        return None
    timed = int((np.diff(timing.offsets.to_numpy()) > 0).sum())
    if not timed:
        return None
    entries = pa.table({"what": timing.keys, "seconds": timing.items})
    spent = {r["what"]: r["seconds_sum"] or 0.0 for r in
             entries.group_by("what").aggregate([("seconds", "sum")]).to_pylist()}
    frames = int(pc.sum(videos.column("kept_frames")).as_py() or 0)
    return {"videos_timed": timed, "kept_frames": frames, "by": [
        {"what": what, "seconds": round(total, 3), "per_video": round(total / timed, 4),
         "per_kept_frame": round(total / frames, 5) if frames else None}
        for what, total in sorted(spent.items())]}


def shot_columns() -> list[str]:
    """The shots table's columns the report reads (the rectify and origin ones where the
    tables have them)."""
    wanted = ["video_id", "shot", "start_frame", "end_frame", "status", "disparity_range",
              "disparity_min", "disparity_max", *RECTIFICATION, *ORIGIN,
              *(c.metric for c in SHOT_CHECKS)]
    names = SCHEMAS["shots"].names
    return list(dict.fromkeys(c for c in wanted if c in names))


def dataset_numbers(tables: Tables) -> dict[str, Any]:
    """Every number of the report but the thresholds' (thresholds.py)."""
    videos = tables.read("videos", VIDEO_COLUMNS)
    shots = tables.read("shots", shot_columns())
    reasons = tables.read("reasons", ["video_id", "shot", "code", "stage"])
    return {
        "overview": totals(videos, reasons),
        "funnel": funnel(videos, shots, reasons, fetch_statuses(tables)),
        "reasons": reasons_by_stage(reasons),
        "dataset": dataset_figures(videos, shots),
        "per_source": per_source(videos),
        "per_format": per_format(videos),
        "cost": cost(videos),
    }
