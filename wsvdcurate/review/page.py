"""OUT/review/index.html: every video and shot of a run, with its pictures, metrics against their
thresholds and reasons, on one static page that opens from disk (no network: its script and
styles are inline, its pictures are files under OUT).

The page's data is one JSON block in the HTML, escaped so that nothing taken from a file (a video
named `<script>…`) can end it; the script only ever puts text into the page as text. It pages
through the shots (PAGE_SIZE a page, pictures loaded lazily), and holds only what its filters and
histograms need: the cards' data is in files beside it that it loads as it shows them
(`paging.py`), so a page of 100,000 shots opens with one file of 500 read.
"""

from __future__ import annotations

import json
import logging
import re
import secrets
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import Any

from ..out import REVIEW_PAGE, REVIEW_SHOTS, THUMBS, OutStore
from ..overrides import read_overrides
from ..stages.checks import SHOT_CHECKS
from ..tables import Tables
from ..tables.schema import SHOT_METRICS
from .listed import ListedStore
from .paging import PagedData, file_key, paged
from .select import Shots
from .thumbs import ShotThumbs, colormap_stops

log = logging.getLogger("wsvdcurate")
STATIC = Path(__file__).with_name("static")
# The tables' columns the page shows (100,000 shots' other columns would take seconds to read)
VIDEO_COLUMNS = ["video_id", "path", "status", "source", "source_url", "format", "right_first",
                 "error_code", "error_message", "recipe_hash", "video_override"]
SHOT_COLUMNS = ["video_id", "shot", "start_frame", "end_frame", "status", "override",
                *SHOT_METRICS, "origin_score", "other_metrics"]
_PLACEHOLDER = re.compile(r"__(NONCE|TOKEN|STYLE|SCRIPT|DATA|OVERRIDES)__")

def thresholds(recipe: dict[str, Any]) -> dict[str, float]:
    """Each metric's threshold in a manifest's recipe (missing where the recipe lacks it)."""
    found = {}
    for check in SHOT_CHECKS:
        value = recipe.get(check.section, {}).get(check.setting)
        if isinstance(value, int | float):
            found[check.metric] = float(value)
    return found


def _pictures(out: OutStore, video_id: str, index: int) -> dict[str, Any]:
    """Which of the shot's pictures exist (l: left view, d: disparity, v: valid mask, s: strip,
    o: a converted shot's evidence) and the colour map's range."""
    thumbs = ShotThumbs.of(out, video_id, index)
    have = "".join(flag for flag, path in (("l", thumbs.left), ("d", thumbs.disparity),
                                           ("v", thumbs.valid), ("s", thumbs.strip),
                                           ("o", thumbs.origin))
                   if thumbs.has(path))
    found: dict[str, Any] = {"p": have}
    try:
        meta = json.loads(out.read_text(thumbs.meta))
        found["lo"], found["hi"] = meta.get("disparity_min"), meta.get("disparity_max")
    except (OSError, ValueError):
        pass
    return found


def _by_video(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    grouped: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        grouped.setdefault(row["video_id"], []).append(row)
    return grouped


def _metrics(shot: dict[str, Any]) -> dict[str, float]:
    found = {name: shot[name] for name in SHOT_METRICS if shot[name] is not None}
    if shot.get("origin_score") is not None:  # a column of its own (the shot's `origin`)
        found["origin_score"] = shot["origin_score"]
    return found | dict(shot["other_metrics"] or [])


def page_data(out: OutStore, tables: Tables, selected: Shots | None = None,
              selection: str = "") -> dict[str, Any]:
    """The page's data, from OUT's tables: every video and shot with its metrics, reasons and
    pictures; `selected`, only those shots and their videos (`select.Selection`, described in
    the title by `selection`)."""
    recipes = {h: thresholds(r) for h, r in tables.recipes().items()}
    videos = tables.read("videos", VIDEO_COLUMNS).to_pylist()
    shot_rows = tables.read("shots", SHOT_COLUMNS).to_pylist()
    if selected is not None:
        shot_rows = [s for s in shot_rows if (s["video_id"], s["shot"]) in selected]
        with_shots = {video_id for video_id, _ in selected}
        videos = [v for v in videos if v["video_id"] in with_shots]
    shots = _by_video(shot_rows)
    reasons = _by_video(tables.read("reasons").to_pylist())
    frames = tables.read("frames", ["video_id", "shot"])
    kept = {(r["video_id"], r["shot"]): r["shot_count"] for r in frames.group_by(
        ["video_id", "shot"]).aggregate([("shot", "count")]).to_pylist()}

    listed = ListedStore(out)  # one listing a video's pictures

    def reason(r: dict[str, Any]) -> list[Any]:
        return [r["code"], r["stage"], r["value"], r["threshold"], r["message"]]

    def shot_data(video_id: str, shot: dict[str, Any], of: list[dict[str, Any]]
                  ) -> dict[str, Any]:
        return {"i": shot["shot"], "a": shot["start_frame"], "b": shot["end_frame"],
                "s": shot["status"], "r": [reason(r) for r in of], "m": _metrics(shot),
                "o": shot["override"], "k": kept.get((video_id, shot["shot"]), 0),
                **_pictures(listed, video_id, shot["shot"])}

    data = []
    for v in videos:
        vid = v["video_id"]
        own = reasons.get(vid, [])
        data.append({
            "id": vid, "path": v["path"], "status": v["status"], "source": v["source"],
            "source_url": v["source_url"], "format": v["format"],
            "right_first": v["right_first"],
            "reasons": [reason(r) for r in own if r["shot"] is None],
            "error": f"{v['error_code']}: {v['error_message']}" if v["error_code"] else None,
            "thresholds": recipes.get(v["recipe_hash"], {}),
            "o": v["video_override"],
            "shots": [shot_data(vid, s, [r for r in own if r["shot"] == s["shot"]])
                      for s in shots.get(vid, [])],
        })
    specs = []
    for check in SHOT_CHECKS:
        used = Counter(recipes.get(v["recipe_hash"], {}).get(check.metric) for v in videos)
        used.pop(None, None)
        threshold = used.most_common(1)[0][0] if used else None
        specs.append({"key": check.metric, "code": check.code, "rejects": check.rejects,
                      "threshold": threshold})
    title = Path(out.resolved().url()).name
    return {
        "title": f"{title}: {selection}" if selection else title,
        "generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "colormap": colormap_stops(), "metrics": specs, "videos": data,
    }


def script_json(data: Any) -> str:
    """JSON safe inside a <script> element: no `<`, `>` or `&` can close it or start a comment,
    and the line separators JavaScript once rejected are escaped too."""
    text = json.dumps(data, separators=(",", ":"), ensure_ascii=False)
    for raw, escaped in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026"),
                         ("\u2028", "\\u2028"), ("\u2029", "\\u2029")):
        text = text.replace(raw, escaped)
    return text


def render_page(data_json: str, overrides_json: str, token: str | None) -> str:
    """The page's HTML: the template with its data, the overrides, and for a served page the
    token its clicks must carry (absent: a static page, no buttons)."""
    nonce = secrets.token_urlsafe(16)
    html = (STATIC / "page.html").read_text(encoding="utf-8")
    parts = {
        "__NONCE__": nonce, "__TOKEN__": token or "",
        "__STYLE__": (STATIC / "page.css").read_text(encoding="utf-8"),
        "__SCRIPT__": (STATIC / "page.js").read_text(encoding="utf-8"),
        "__DATA__": data_json, "__OVERRIDES__": overrides_json,
    }
    # One pass over the template: what is put in is never searched for placeholders again.
    return _PLACEHOLDER.sub(lambda found: parts[found.group(0)], html)


def overrides_json(out: OutStore) -> str:
    return script_json([e.model_dump(mode="json") for e in read_overrides(out)])


def shots_file_text(part: dict[str, Any]) -> str:
    """A file of cards' data: a script that hands them to the page (`wsvdShots`)."""
    return f"wsvdShots({script_json(part)});\n"


def paged_page_data(out: OutStore, tables: Tables, selected: Shots | None = None,
                    selection: str = "") -> PagedData:
    return paged(page_data(out, tables, selected, selection))


def write_page(out: OutStore, tables: Tables, selected: Shots | None = None,
               selection: str = "") -> Path | str:
    """OUT/review/index.html, the static page (opens from disk, no buttons), and its files of
    cards' data (OUT/review/shots/): the page's local path, or its URL for an OUT on a store
    (`copy_page` brings it to a folder); `selected`: only those shots (`page_data`). The files
    go first and the page last, so a page never names files not written yet."""
    data = paged_page_data(out, tables, selected, selection)
    written = set()
    for part in data.files:
        written.add(file_key(part["file"]))
        out.write_text(file_key(part["file"]), shots_file_text(part))
    out.write_text(REVIEW_PAGE, render_page(script_json(data.summary), overrides_json(out), None))
    for stale in set(out.list(REVIEW_SHOTS, "page-*.js")) - written:
        out.remove(stale)
    return out.location(REVIEW_PAGE)


def copy_page(out: OutStore, folder: Path) -> Path:
    """The page, its files of cards' data and its pictures, from an OUT on a store into a local
    folder where a browser opens them (folder/index.html, folder/shots/..., folder/thumbs/...)."""
    keys = [REVIEW_PAGE, *out.list(REVIEW_SHOTS, "page-*.js")]
    keys += [key for video in out.list(THUMBS) for key in out.list(video)]
    for key in keys:
        target = folder / PurePosixPath(key).relative_to(PurePosixPath(REVIEW_PAGE).parent)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(out.read_bytes(key))
    return folder / "index.html"
