"""Summaries of a dataset for a person (`inspect`) or a script (`inspect --json`), from its
tables (OUT/tables): a dataset of 100,000 videos is answered without reading its manifests."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from .manifest import Manifest, Override
from .tables import Tables

_LINE_COLUMNS = ["video_id", "path", "status", "format", "shots", "accepted_shots",
                 "kept_frames", "reason_codes", "error_code", "error_message", "overrides"]


def totals(videos: pa.Table, reasons: pa.Table) -> dict[str, Any]:
    """The counts `inspect` gives at its top (and the report its overview), from the videos'
    status, format, shots, accepted_shots, kept_frames, error_code and overrides columns and
    the reasons' codes."""
    codes = {r["values"]: r["counts"] for r in pc.value_counts(reasons.column("code")).to_pylist()}
    return {
        "videos": videos.num_rows,
        "by_status": dict(Counter(videos.column("status").to_pylist())),
        "by_format": dict(Counter(f or "unknown" for f in videos.column("format").to_pylist())),
        "shots": int(pc.sum(videos.column("shots")).as_py() or 0),
        "shots_accepted": int(pc.sum(videos.column("accepted_shots")).as_py() or 0),
        "frames": int(pc.sum(videos.column("kept_frames")).as_py() or 0),
        "reasons": dict(sorted(codes.items(), key=lambda kv: (-kv[1], kv[0]))),
        "errors": dict(Counter(c for c in videos.column("error_code").to_pylist() if c)),
        "overrides": int(pc.sum(videos.column("overrides")).as_py() or 0),
    }


def summarise(tables: Tables) -> dict[str, Any]:
    videos = tables.read("videos", _LINE_COLUMNS)
    c = {name: videos.column(name).to_pylist() for name in _LINE_COLUMNS}
    errors = [{"code": code, "message": message} if code is not None else None
              for code, message in zip(c["error_code"], c["error_message"], strict=True)]
    per_video = [
        {"id": vid, "path": path, "status": status, "format": fmt, "shots": shots,
         "accepted": accepted, "frames": frames, "reasons": codes_, "error": error}
        for vid, path, status, fmt, shots, accepted, frames, codes_, error in zip(
            c["video_id"], c["path"], c["status"], c["format"], c["shots"],
            c["accepted_shots"], c["kept_frames"], c["reason_codes"], errors, strict=True)]
    return {**totals(videos, tables.read("reasons", ["code"])), "per_video": per_video}


def render_text(summary: dict[str, Any]) -> str:
    def counts(d: dict[str, int]) -> str:
        return ", ".join(f"{k} {v}" for k, v in d.items()) or "none"

    lines = [
        f"{summary['videos']} videos — by status: {counts(summary['by_status'])}",
        f"by format: {counts(summary['by_format'])}",
        f"shots: {summary['shots']} ({summary['shots_accepted']} accepted), "
        f"frames kept: {summary['frames']}",
        f"reasons: {counts(summary['reasons'])}",
    ]
    if summary["errors"]:
        lines.append(f"errors: {counts(summary['errors'])}")
    if summary["overrides"]:
        lines.append(f"verdicts by hand honoured: {summary['overrides']} "
                     "(`inspect --video` lists them)")
    lines.append("")
    for v in summary["per_video"]:
        detail = v["error"]["message"] if v["error"] else (
            f"{v['accepted']}/{v['shots']} shots, {v['frames']} frames"
            + (f"; {', '.join(v['reasons'])}" if v["reasons"] else ""))
        lines.append(f"{v['id']}  {v['status']:<8} {v['format'] or '-':<10} {v['path']}  {detail}")
    return "\n".join(lines)


def find_video(tables: Tables, key: str) -> str:
    """The id of the video whose id starts with key, or whose input path, file name or file
    name without its extension is key."""
    videos = tables.read("videos", ["video_id", "path"]).to_pylist()

    def names(v: dict[str, Any]) -> set[str]:
        name = v["path"].rsplit("/", 1)[-1]
        return {v["path"], name, name.rsplit(".", 1)[0]}

    found = [v for v in videos if v["video_id"].startswith(key) or key in names(v)]
    if len(found) != 1:
        known = ", ".join(f"{v['video_id']} ({v['path']})" for v in videos[:10])
        what = "no video" if not found else f"{len(found)} videos"
        raise LookupError(f"{what} match {key!r}; give an id prefix or a file name: {known}")
    return found[0]["video_id"]


def override_lines(m: Manifest, entries: list[Override] | None = None) -> list[str]:
    """The verdicts given by hand that the manifest honours, and those in OUT/overrides.json
    (`entries`) that it does not yet (a rerun applies them)."""
    def line(e: Override, state: str) -> str:
        where = "video" if e.shot is None else f"shot {e.shot}"
        note = f" ({e.note})" if e.note else ""
        return f"by hand: {where} {e.verdict}{note}, {e.time}{state}"

    lines = [line(e, "") for e in m.overrides]
    if entries is not None:
        current = [e for e in entries if e.video == m.video.id]
        lines += [line(e, " — not applied yet: rerun") for e in current if e not in m.overrides]
        lines += [line(e, " — cleared since: rerun") for e in m.overrides if e not in current]
    return lines


def render_video(m: Manifest, entries: list[Override] | None = None) -> str:
    """One video: its verdict, format, and every shot with its reasons, values and thresholds."""
    fmt = m.format
    lines = [f"{m.video.path}  (id {m.video.id})", f"status: {m.status}"]
    if m.video.source is not None:
        lines.append(f"source: {m.video.source.line()}")
    if m.error:
        lines.append(f"error: {m.error.code}: {m.error.message}")
    if fmt:
        scores = ", ".join(f"{k} {v:.3f}" for k, v in fmt.scores.items())
        lines.append(f"format: {fmt.label} (confidence {fmt.confidence:.2f}; scores {scores})")
        if fmt.container:
            c = fmt.container
            declared = ", ".join(filter(None, [
                f"packing {c.packing}" if c.packing else "",
                "right view first" if c.right_first else "",
                f"projection {c.projection}" if c.projection else "",
                f"baseline {c.baseline_mm:g} mm" if c.baseline_mm is not None else "",
                f"field of view {c.hfov_deg:g}°" if c.hfov_deg is not None else ""]))
            decided = "it decided the label" if fmt.source == "container" else "not used"
            lines.append(f"container declares: {declared} ({decided})")
    if fmt is not None and fmt.projection != "perspective":
        lines.append(f"projection: {fmt.projection} ({fmt.projection_source}), "
                     "reprojected to perspective views")
    if fmt is not None and fmt.eye_order is not None:
        order = fmt.eye_order
        lines.append(f"eye order: {'right' if order.right_first else 'left'} view stored first "
                     f"({order.source}; occlusion vote {order.score:+.2f} over {order.votes})"
                     + (f": {order.warning}" if order.warning else ""))
    lines += [f"reason: {r.code}: {r.message}" for r in m.reasons]
    lines += override_lines(m, entries)
    for s in m.shots:
        view = (f"  view yaw {s.view.yaw_deg:g} pitch {s.view.pitch_deg:g}" if s.view else "")
        head = (f"shot {s.index:>3}  frames {s.start_frame}-{s.end_frame - 1}{view}  "
                f"{s.status:<8}")
        if s.status == "accepted":
            lines.append(f"{head} {len(s.frames)} frames kept, "
                         f"{int(s.metrics.get('frames_static', 0))} static")
        if s.rectification is not None and s.rectification.applied:
            lines.append(f"{head} {s.rectification.line()}")
        overruled = " (overruled by hand)" if s.status == "accepted" else ""
        for r in s.reasons:
            lines.append(f"{head} {r.code} ({r.stage}): {r.message}{overruled}")
    return "\n".join(lines)


def reason_rows(tables: Tables, code: str) -> list[dict[str, Any]]:
    """Every video and shot rejected for `code`, nearest to its threshold first: the shots a
    change of that threshold would win back come at the top."""
    found = [b.filter(pc.equal(b.column("code"), code))
             for b in tables.batches("reasons", ["video_id", "shot", "value", "threshold",
                                                 "message", "code"])]
    reasons = [r for b in found for r in b.to_pylist()]
    ids = {r["video_id"] for r in reasons}
    paths, spans = {}, {}
    for b in tables.batches("videos", ["video_id", "path"]):
        paths.update((v, p) for v, p in zip(*(c.to_pylist() for c in b.columns), strict=True)
                     if v in ids)
    for b in tables.batches("shots", ["video_id", "shot", "start_frame", "end_frame"]):
        for v, shot, start, end in zip(*(c.to_pylist() for c in b.columns), strict=True):
            if v in ids:
                spans[v, shot] = [start, end]
    rows = []
    for r in reasons:
        margin = None
        if r["value"] is not None and r["threshold"]:
            margin = abs(r["value"] - r["threshold"]) / abs(r["threshold"])
        rows.append({
            "video": r["video_id"], "path": paths.get(r["video_id"]), "shot": r["shot"],
            "frames": spans.get((r["video_id"], r["shot"])) if r["shot"] is not None else None,
            "value": r["value"], "threshold": r["threshold"], "margin": margin,
            "message": r["message"],
        })
    return sorted(rows, key=lambda r: (r["margin"] is None, r["margin"] or 0.0))


def render_reason(rows: list[dict[str, Any]], code: str) -> str:
    if not rows:
        return f"no video or shot was rejected for {code}"
    near = sum(r["margin"] is not None and r["margin"] <= 0.1 for r in rows)
    lines = [f"{code}: {len(rows)} rejected, {near} within 10% of the threshold "
             "(nearest first)", "",
             f"{'value':>10} {'threshold':>10}  {'video':<16}  {'shot':>4}  {'frames':<11}  path"]
    for r in rows:
        frames = f"{r['frames'][0]}-{r['frames'][1] - 1}" if r["frames"] else "-"
        shot = "-" if r["shot"] is None else str(r["shot"])
        value = "-" if r["value"] is None else f"{r['value']:.4g}"
        threshold = "-" if r["threshold"] is None else f"{r['threshold']:.4g}"
        lines.append(f"{value:>10} {threshold:>10}  {r['video']:<16}  {shot:>4}  {frames:<11}  "
                     f"{r['path']}")
    return "\n".join(lines)


FRAME_FIELDS = ("valid_fraction", "matched_fraction", "disparity_min", "disparity_median",
                "disparity_max", "vertical_fraction", "max_flow")


def frame_rows(tables: Tables, root: Path | str | None = None) -> Iterator[dict[str, Any]]:
    """Every kept frame of every accepted shot, where it came from and its files, streamed
    from the frames table: the list a training loader reads. Paths are relative to the output
    folder, or under `root` (a folder, or the URL of an OUT on a store)."""
    for rows in _frame_batches(tables, root):
        yield from rows


def frame_lines(tables: Tables, root: Path | str | None = None) -> Iterator[str]:
    """`frame_rows` as JSON lines, a batch of them at a time (what `wsvdcurate frames` prints)."""
    dumps = json.JSONEncoder().encode
    for rows in _frame_batches(tables, root):
        yield "".join(f"{dumps(row)}\n" for row in rows)


def _frame_batches(tables: Tables, root: Path | str | None) -> Iterator[list[dict[str, Any]]]:
    prefix = f"{str(root).rstrip('/')}/" if root is not None else ""
    sources = {}
    for b in tables.batches("videos", ["video_id", "path"]):
        sources.update(zip(*(c.to_pylist() for c in b.columns), strict=True))
    columns = ["video_id", "shot", "frame", "time", "image", "disparity", "flow", "shard",
               *FRAME_FIELDS]
    for batch in tables.batches("frames", columns, batch_size=8192):
        c = {name: batch.column(name).to_pylist() for name in columns}
        place = {name: [f"{prefix}{p}" if p is not None else None for p in c[name]]
                 for name in ("image", "disparity", "flow", "shard")}
        yield [{"video": v, "source": sources.get(v), "shot": c["shot"][i],
                "frame": c["frame"][i], "time": c["time"][i], "image": place["image"][i],
                "disparity": place["disparity"][i], "flow": place["flow"][i],
                "shard": place["shard"][i], **{k: c[k][i] for k in FRAME_FIELDS}}
               for i, v in enumerate(c["video_id"])]
