"""A source that is a list of videos (a playlist, a channel, a page of several videos, a search):
its videos, as yt-dlp's flat extraction gives them, each a Source `from` the list at its
`position`, to be fetched on its own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .sources import Source

LIST_TYPES = {"playlist", "multi_video"}


@dataclass(frozen=True)
class Listed:
    """A source that is a list: its videos, in order (at most max_per_source)."""

    sources: list[Source]
    title: str | None = None


def listed_videos(source: Source, info: dict[str, Any], limit: int | None) -> Listed:
    """The videos of a list that yt-dlp's flat extraction gave, as Sources `from` it."""
    sources: list[Source] = []
    for position, entry in enumerate(info.get("entries") or [], 1):
        if limit is not None and len(sources) >= limit:
            break
        if not isinstance(entry, dict):
            continue
        url = _entry_url(entry, source, position)
        full = entry if entry.get("formats") or entry.get("_type") not in {"url", None} else None
        sources.append(Source(url, url, source.start, source.end, source.where,
                              from_=source.given, position=position,
                              info=full if full else ({"ie_key": entry.get("ie_key")}
                                                      if entry.get("ie_key") else None)))
    return Listed(sources, info.get("title"))


def _entry_url(entry: dict[str, Any], source: Source, position: int) -> str:
    """An entry's own URL: a flat entry's `url`, a page's video the one file it offers."""
    formats = entry.get("formats") or []
    if entry.get("_type") == "url" and entry.get("url"):
        return str(entry["url"])
    if len(formats) == 1 and formats[0].get("url"):
        return str(formats[0]["url"])
    return str(entry.get("webpage_url") or entry.get("url") or f"{source.url}#{position}")
