"""A manifest's rows in each table: the tables derive from the manifests, never the other way."""

from __future__ import annotations

import json
from typing import Any

import pyarrow as pa

from ..manifest import Manifest, Rectification
from .schema import RECTIFICATION_FIELDS, SCHEMAS, SHOT_METRICS

Rows = dict[str, list[dict[str, Any]]]


def manifest_rows(m: Manifest, key: str, modified_ns: int | None) -> Rows:
    """The rows of one video's manifest (stored at `key`, modified at `modified_ns`)."""
    fmt, source = m.format, m.video.source
    accepted = [s for s in m.shots if s.status == "accepted"]
    codes = [r.code for r in m.reasons] or sorted({r.code for s in m.shots for r in s.reasons})
    video = {
        "video_id": m.video.id, "path": m.video.path, "sha256": m.video.sha256,
        "source_url": source.url if source else None,
        "source": source.line() if source else None,
        "source_uploader": source.uploader if source else None,
        "site_says_stereo": getattr(source, "site_says_stereo", None) if source else None,
        "site_says_converted": getattr(source, "site_says_converted", None) if source else None,
        "status": m.status,
        "error_code": m.error.code if m.error else None,
        "error_message": m.error.message if m.error else None,
        "format": fmt.label if fmt else None, "format_source": fmt.source if fmt else None,
        "half": fmt.layout.half if fmt else None,
        "right_first": fmt.layout.right_first if fmt else None,
        "view_width": fmt.layout.view_width if fmt else None,
        "view_height": fmt.layout.view_height if fmt else None,
        "eye_order_source": fmt.eye_order.source if fmt and fmt.eye_order else None,
        "eye_order_score": fmt.eye_order.score if fmt and fmt.eye_order else None,
        "projection": fmt.projection if fmt else None,
        "width": m.video.width, "height": m.video.height, "fps": m.video.fps,
        "frame_count": m.video.frame_count, "duration": m.video.duration,
        "shots": len(m.shots), "accepted_shots": len(accepted),
        "kept_frames": sum(len(s.frames) for s in accepted),
        "reason_codes": codes, "overrides": len(m.overrides),
        "converted_share": m.converted_share,
        "video_override": next((e.verdict for e in m.overrides if e.shot is None), None),
        "recipe_hash": m.recipe_hash, "timing": sorted(m.timing.items()),
        "tool_version": m.tool_version,
        "manifest": key, "manifest_modified_ns": modified_ns,
    }
    shots, reasons, frames = [], [], []
    reasons += [_reason(m.video.id, None, r) for r in m.reasons]
    for s in m.shots:
        metrics = dict(s.metrics)
        shots.append({
            "video_id": m.video.id, "shot": s.index, "start_frame": s.start_frame,
            "end_frame": s.end_frame, "status": s.status, "override": s.override,
            "source_shot": s.source_shot,
            "view_yaw_deg": s.view.yaw_deg if s.view else None,
            "view_pitch_deg": s.view.pitch_deg if s.view else None,
            "reason_codes": [r.code for r in s.reasons],
            **{name: metrics.pop(name, None) for name in SHOT_METRICS},
            "other_metrics": sorted(metrics.items()),
            **_rectification(s.rectification),
            "origin_label": s.origin.label if s.origin else None,
            "origin_score": (s.origin.score if s.origin and s.origin.label != "unknown"
                             else None),
        })
        reasons += [_reason(m.video.id, s.index, r) for r in s.reasons]
        if s.status != "accepted":
            continue
        frames += [{
            "video_id": m.video.id, "shot": s.index, "frame": f.frame, "time": f.time,
            "image": f.image, "disparity": f.disparity, "flow": f.flow,
            "shard": f.disparity.partition("#")[0] if "#" in f.disparity else None,
            "valid_fraction": f.valid_fraction, "matched_fraction": f.matched_fraction,
            "disparity_min": f.disparity_min,
            "disparity_median": f.disparity_median, "disparity_max": f.disparity_max,
            "vertical_fraction": f.vertical_fraction, "max_flow": f.max_flow,
        } for f in s.frames]
    recipes = [{"recipe_hash": m.recipe_hash,
                "recipe": json.dumps(m.recipe, sort_keys=True)}] if m.recipe_hash else []
    return {"videos": [video], "shots": shots, "reasons": reasons, "frames": frames,
            "recipes": recipes}


def _reason(video_id: str, shot: int | None, r: Any) -> dict[str, Any]:
    return {"video_id": video_id, "shot": shot, "code": r.code, "stage": r.stage,
            "value": r.value, "threshold": r.threshold, "message": r.message}


def to_table(name: str, rows: list[dict[str, Any]]) -> pa.Table:
    return pa.Table.from_pylist(rows, schema=SCHEMAS[name])


def _rectification(record: Rectification | None) -> dict[str, Any]:
    """A shot's rectification as the shots table's columns (nulls where none was estimated)."""
    return {"rectification_applied": record.applied if record else None,
            **{f"rectification_{name}": getattr(record, name) if record else None
               for name, _ in RECTIFICATION_FIELDS}}
