"""Summaries of a dataset's manifests, for a person (`inspect`) or a script (`inspect --json`)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .manifest import Manifest, Override, SourceInfo


def _video_line(m: Manifest) -> dict[str, Any]:
    accepted = sum(s.status == "accepted" for s in m.shots)
    reasons = [r.code for r in m.reasons] or sorted(
        {r.code for s in m.shots for r in s.reasons})
    return {
        "id": m.video.id, "path": m.video.path, "status": m.status,
        "format": m.format.label if m.format else None,
        "shots": len(m.shots), "accepted": accepted,
        "frames": sum(len(s.frames) for s in m.shots),
        "reasons": reasons, "error": m.error.model_dump() if m.error else None,
    }


def summarise(manifests: list[Manifest]) -> dict[str, Any]:
    reasons: Counter[str] = Counter()
    for m in manifests:
        reasons.update(r.code for r in m.reasons)
        reasons.update(r.code for s in m.shots for r in s.reasons)
    return {
        "videos": len(manifests),
        "by_status": dict(Counter(m.status for m in manifests)),
        "by_format": dict(Counter(m.format.label if m.format else "unknown" for m in manifests)),
        "shots": sum(len(m.shots) for m in manifests),
        "shots_accepted": sum(s.status == "accepted" for m in manifests for s in m.shots),
        "frames": sum(len(s.frames) for m in manifests for s in m.shots),
        "reasons": dict(reasons.most_common()),
        "errors": dict(Counter(m.error.code for m in manifests if m.error)),
        "overrides": sum(len(m.overrides) for m in manifests),
        "per_video": [_video_line(m) for m in manifests],
    }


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


def find_video(manifests: list[Manifest], key: str) -> Manifest:
    """The manifest whose id starts with key, or whose input path, file name or file name
    without its extension is key."""

    def names(m: Manifest) -> set[str]:
        name = m.video.path.rsplit("/", 1)[-1]
        return {m.video.path, name, name.rsplit(".", 1)[0]}

    found = [m for m in manifests if m.video.id.startswith(key) or key in names(m)]
    if len(found) != 1:
        known = ", ".join(f"{m.video.id} ({m.video.path})" for m in manifests[:10])
        what = "no video" if not found else f"{len(found)} videos"
        raise LookupError(f"{what} match {key!r}; give an id prefix or a file name: {known}")
    return found[0]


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


def source_line(source: SourceInfo) -> str:
    """Where a fetched video came from, in one line: page, title, uploader, licence, clip."""
    parts = [source.url]
    if source.title:
        parts.append(f'"{source.title}"')
    if source.uploader:
        parts.append(f"by {source.uploader}")
    if source.license:
        parts.append(f"licence: {source.license}")
    if source.start is not None or source.end is not None:
        end = "end" if source.end is None else f"{source.end:g} s"
        clip = f"clip {source.start or 0:g} s to {end}"
        if source.clip_start_s is not None:
            clip += f" (the file starts at {source.clip_start_s:g} s, a key frame)"
        parts.append(clip)
    return ", ".join(parts)


def render_video(m: Manifest, entries: list[Override] | None = None) -> str:
    """One video: its verdict, format, and every shot with its reasons, values and thresholds."""
    fmt = m.format
    lines = [f"{m.video.path}  (id {m.video.id})", f"status: {m.status}"]
    if m.video.source is not None:
        lines.append(f"source: {source_line(m.video.source)}")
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
        overruled = " (overruled by hand)" if s.status == "accepted" else ""
        for r in s.reasons:
            lines.append(f"{head} {r.code} ({r.stage}): {r.message}{overruled}")
    return "\n".join(lines)


def reason_rows(manifests: list[Manifest], code: str) -> list[dict[str, Any]]:
    """Every video and shot rejected for `code`, nearest to its threshold first: the shots a
    change of that threshold would win back come at the top."""
    rows = []
    for m in manifests:
        found = [(None, r) for r in m.reasons] + [(s, r) for s in m.shots for r in s.reasons]
        for shot, r in found:
            if r.code != code:
                continue
            margin = None
            if r.value is not None and r.threshold:
                margin = abs(r.value - r.threshold) / abs(r.threshold)
            rows.append({
                "video": m.video.id, "path": m.video.path,
                "shot": shot.index if shot else None,
                "frames": [shot.start_frame, shot.end_frame] if shot else None,
                "value": r.value, "threshold": r.threshold, "margin": margin,
                "message": r.message,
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


def frame_rows(manifests: list[Manifest], root: Path | str | None = None
               ) -> Iterator[dict[str, Any]]:
    """Every kept frame of every accepted shot, where it came from and its files: the list a
    training loader reads. Paths are relative to the output folder, or under `root` (a folder,
    or the URL of an OUT on a store)."""
    def place(path: str | None) -> str | None:
        return f"{str(root).rstrip('/')}/{path}" if root is not None and path is not None else path

    for m in manifests:
        for shot in m.shots:
            if shot.status != "accepted":
                continue
            for f in shot.frames:
                yield {"video": m.video.id, "source": m.video.path, "shot": shot.index,
                       "frame": f.frame, "time": f.time, "image": place(f.image),
                       "disparity": place(f.disparity), "flow": place(f.flow),
                       "valid_fraction": f.valid_fraction}
