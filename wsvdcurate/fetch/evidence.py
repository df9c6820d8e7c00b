"""What a site says of a video's stereo, and the format choice that follows from it.

Sites that serve 3D and VR video to browsers as one eye still say what the upload is: its title,
tags and description use the words uploaders use (3D, SBS, VR180, 3D180, ...), and yt-dlp's
format list marks the formats that carry both eyes or a projection: YouTube's stereo heights end
in `s` (`1080s`, `2160s60`), its format notes name a projection (`mesh`, `equi`), and some
extractors give a stereo layout field (yt-dlp #69, youtube-dl #16647, Stereo4D #6). The
evidence is recorded as found; a format marked stereo is preferred when one is chosen.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

STEREO_WORDS = re.compile(
    r"(?<![a-z0-9])(3-?d|3d ?180|3d ?360|180 ?3d|360 ?3d|vr ?180|h-?sbs|f-?sbs|full[- ]?sbs|"
    r"half[- ]?sbs|sbs|side[- ]by[- ]side|top[- ]and[- ]bottom|top[- ]bottom|over[- ]under|"
    r"stereo(?:scopic)?|anaglyph|spatial video)(?![a-z0-9])", re.I)
PROJECTION_WORDS = re.compile(r"(?<![a-z0-9])(vr ?360|360 ?vr|360°|equirectangular)"
                              r"(?![a-z0-9])", re.I)
# A YouTube stereo height (`1080s`, `2160s60`), or a note naming 3D.
STEREO_NOTE = re.compile(r"(?<![a-z0-9])(\d{3,4}s(?:\d{2})?|3d|threed\w*|stereo\w*)(?![a-z0-9])",
                         re.I)
PROJECTION_NOTE = re.compile(r"(?<![a-z0-9])(mesh|equi\w*|vr)(?![a-z0-9])", re.I)
# Format fields some extractors give for stereo or projection.
STEREO_FIELDS = ("stereo_layout", "stereo3d", "stereo_mode", "stereo", "is_3d")
PROJECTION_FIELDS = ("projection", "projection_type", "spherical")
TEXT_FIELDS = ("title", "description")
MONO_LAYOUTS = {"mono", "monoscopic", "none", "2d", "false", "0"}


# Words that name a 2D-to-3D conversion or a converter (iw3's file names end in _LRF_Full_SBS).
CONVERTED_WORDS = re.compile(
    r"(?<![a-z0-9])(2d[- ]?(?:to|2)[- ]?3d|converted(?: to| into)? 3d|3d conver(?:sion|ted)|"
    r"convert(?:ed)? from 2d|iw3|owl3d|stereocrafter|depthflow|lrf[_ ]full[_ ]sbs|"
    r"2d-3d)(?![a-z0-9])", re.I)
CONVERSION_FIELDS = ("title", "description", "filename", "_filename")


def conversion_evidence(info: dict[str, Any]) -> list[str]:
    """Every word of a video's title, description, tags or file name that names a 2D-to-3D
    conversion or a converter, as `where: what`."""
    found = [f"{field}: {m.group(1)}" for field in CONVERSION_FIELDS
             for m in CONVERTED_WORDS.finditer(str(info.get(field) or ""))]
    found += [f"tag: {tag}" for tag in info.get("tags") or []
              if CONVERTED_WORDS.search(str(tag))]
    return _unique(found)


def site_evidence(info: dict[str, Any]) -> list[str]:
    """Every hint of stereo or a projection in a video's info dict, as `where: what`."""
    found: list[str] = []
    for field in TEXT_FIELDS:
        words = _unique(m.group(1) for m in STEREO_WORDS.finditer(str(info.get(field) or "")))
        words += _unique(m.group(1) for m in PROJECTION_WORDS.finditer(
            str(info.get(field) or "")))
        found += [f"{field}: {w}" for w in words]
    for tag in [*(info.get("tags") or []), *(info.get("categories") or [])]:
        if STEREO_WORDS.fullmatch(str(tag).strip()) or PROJECTION_WORDS.fullmatch(
                str(tag).strip()):
            found.append(f"tag: {tag}")
    for fmt in info.get("formats") or [info]:
        found += [f"format {fmt.get('format_id')}: {mark}" for mark in format_marks(fmt)]
    return _unique(found)


def says_stereo(evidence: list[str]) -> bool:
    """Whether the evidence says the video is stereo (a projection alone does not: a 360
    video is often mono)."""
    return any(STEREO_WORDS.search(e.split(": ", 1)[1]) or STEREO_NOTE.search(
        e.split(": ", 1)[1]) for e in evidence)


def format_marks(fmt: dict[str, Any]) -> list[str]:
    """What a format's fields say: its note's stereo or projection words, a stereo layout."""
    note = str(fmt.get("format_note") or "")
    marks = [m.group(1) for m in STEREO_NOTE.finditer(note)]
    marks += [m.group(1) for m in PROJECTION_NOTE.finditer(note)]
    for field in (*STEREO_FIELDS, *PROJECTION_FIELDS):
        value = fmt.get(field)
        if value not in (None, "", False) and str(value).lower() not in MONO_LAYOUTS:
            marks.append(f"{field}={value}")
    return _unique(marks)


def carries_both_eyes(fmt: dict[str, Any]) -> bool:
    """A format the site marks stereo: a stereo height or note, or a stereo layout field."""
    note = str(fmt.get("format_note") or "")
    return bool(STEREO_NOTE.search(note)) or any(
        fmt.get(f) not in (None, "", False) and str(fmt.get(f)).lower() not in MONO_LAYOUTS
        for f in STEREO_FIELDS)


def choose_format(formats: list[dict[str, Any]], max_height: int) -> dict[str, Any] | None:
    """One file with video, as uploaded (nothing merged or re-encoded): a format marked as
    carrying both eyes first, the best up to `max_height` (yt-dlp's own order: `formats` runs
    worst to best), else the smallest above it; then the same among the others."""
    video = [f for f in formats if f.get("vcodec") != "none"]
    stereo = [f for f in video if carries_both_eyes(f)]
    for group in (stereo, video):
        fitting = [f for f in group if (f.get("height") or 0) <= max_height]
        if fitting:
            return fitting[-1]
        if group:
            return min(group, key=lambda f: f.get("height") or 0)
    return None


def format_selector(max_height: int):
    """`choose_format` as yt-dlp's `format` parameter (a function of its selection context)."""
    def select(ctx: dict[str, Any]) -> Iterator[dict[str, Any]]:
        chosen = choose_format(list(ctx["formats"]), max_height)
        if chosen is not None:
            yield chosen

    return select


def _unique(items: Any) -> list[str]:
    seen: dict[str, str] = {}
    for item in items:
        seen.setdefault(str(item).lower(), str(item))
    return list(seen.values())
