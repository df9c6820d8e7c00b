"""What to fetch: URLs, YouTube ids, and the lists released datasets give them in.

A released list (WSVD's, VDW's, Stereo4D's) is a table of video ids, often with clip times. Read
here: plain text (one URL or id a line, optionally with start and end; `#` comments), CSV or
TSV with a header, JSON Lines; a column `url` or `id` (also `video_id`, `youtube_id`), and
optional `start`/`end` (also `start_time`, `end_time`) in seconds or `HH:MM:SS.mmm`. Only
http(s) URLs, ids and yt-dlp searches (`ytsearch50:vr180 3d`, `ytsearchdate20:sbs 3d`) are
taken: a line that is none of them becomes an `invalid` entry naming its file and line, a
`file://` or other scheme a `refused` one, and the other lines go on. A playlist, a channel, a
page of several videos or a search is expanded into its videos when it is fetched (fetch/__init__).
"""

from __future__ import annotations

import csv
import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

YOUTUBE_ID = re.compile(r"^[A-Za-z0-9_-]{11}$")
# yt-dlp's search prefixes: KEY[N|all]:QUERY, KEY one of its search extractors' (ytsearch,
# ytsearchdate, scsearch, nicosearch, ...); yt-dlp says whether it knows the key.
SEARCH = re.compile(r"^(?P<key>[a-z]+search[a-z]*?)(?P<count>\d+|all)?:(?P<query>\S.*)$", re.I)
# The site a search asks, for its politeness limits (a blocked site is asked nothing more).
SEARCH_SITES = {"ytsearch": "youtube.com", "ytsearchdate": "youtube.com",
                "ytsearchall": "youtube.com", "scsearch": "soundcloud.com",
                "nicosearch": "nicovideo.jp", "bilisearch": "bilibili.com"}
URL_COLUMNS = ("url", "id", "video_id", "youtube_id")
START_COLUMNS = ("start", "start_time", "clip_start")
END_COLUMNS = ("end", "end_time", "clip_end")
LIST_SUFFIXES = {".txt", ".list", ".csv", ".tsv", ".jsonl", ".ndjson", ".json"}
ALLOWED_SCHEMES = {"http", "https"}
COMMENT = re.compile(r"(?:^|\s)#")


class SourceError(ValueError):
    """A command-line SOURCE that is neither a URL, a video id nor a readable list."""


@dataclass(frozen=True)
class Source:
    """One thing to fetch, or why a list entry cannot be: `problem` is (status, message)."""

    given: str                         # as written in the list or on the command line
    url: str = ""                      # what yt-dlp is asked for
    start: float | None = None         # clip range, seconds
    end: float | None = None
    where: str = ""                    # "list.csv line 7", or "" for a command-line argument
    problem: tuple[str, str] | None = None

    from_: str | None = None           # the playlist or search that listed it, as given
    position: int | None = None        # its place there, from 1
    info: dict | None = field(default=None, compare=False, hash=False, repr=False)
    # what yt-dlp said of it while expanding its list, where that is a whole video's info

    @property
    def key(self) -> str:
        return source_key(self.url or self.given, self.start, self.end)

    @property
    def is_search(self) -> bool:
        return bool(SEARCH.match(self.url))

    @property
    def site(self) -> str:
        """The site it asks: a search's, or the URL's host without www./m."""
        match = SEARCH.match(self.url)
        if match:
            return SEARCH_SITES.get(match["key"].lower(), match["key"].lower())
        host = (urlsplit(self.url).netloc or self.url).lower()
        host = re.sub(r"^(www|m|music)\.", "", host)
        return "youtube.com" if host == "youtu.be" else host


def source_key(url: str, start: float | None, end: float | None) -> str:
    """Identifies a source across reruns: its URL (or what was given) and clip range."""
    def fmt(seconds: float | None) -> str:
        return "" if seconds is None else f"{seconds:.3f}"

    return f"{url}|{fmt(start)}|{fmt(end)}"


def parse_time(text: str | float | int | None) -> float | None:
    """Seconds from `12.5`, `75`, `01:15`, `00:01:15.500`; None for an empty value."""
    if text is None or (isinstance(text, str) and not text.strip()):
        return None
    if isinstance(text, int | float):
        value = float(text)
    else:
        parts = text.strip().split(":")
        if len(parts) > 3:
            raise ValueError(f"{text!r} is not a time (seconds or HH:MM:SS.mmm)")
        try:
            numbers = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"{text!r} is not a time (seconds or HH:MM:SS.mmm)") from None
        value = 0.0
        for n in numbers:
            value = value * 60 + n
    if value < 0:
        raise ValueError(f"{text!r} is negative")
    return value


def source_from_text(given: str, start: float | None = None, end: float | None = None,
                     where: str = "") -> Source:
    """A URL or a YouTube id as a Source, or a Source carrying why it cannot be fetched."""
    text = given.strip()
    label = f"{where}: " if where else ""
    if YOUTUBE_ID.match(text):
        url = f"https://www.youtube.com/watch?v={text}"
    elif SEARCH.match(text):
        url = text
    else:
        scheme = urlsplit(text).scheme.lower()
        if scheme in ALLOWED_SCHEMES:
            url = text
        elif scheme and "://" in text:
            return Source(given, where=where, problem=(
                "refused", f"{label}{text!r}: only http(s) URLs and video ids are fetched, "
                f"not {scheme}:// (a local file is an input of `wsvdcurate run` as it is)"))
        else:
            return Source(given, where=where, problem=(
                "invalid", f"{label}{text!r} is neither an http(s) URL, a YouTube video id "
                "(11 characters of letters, digits, - and _) nor a yt-dlp search "
                "(ytsearch50:QUERY)"))
    if start is not None and end is not None and end <= start:
        return Source(given, url, start, end, where, problem=(
            "invalid", f"{label}the clip ends ({end:g} s) before it starts ({start:g} s)"))
    return Source(given, url, start, end, where)


def is_list_file(path: Path) -> bool:
    """A source list rather than a video: a file with a list's suffix."""
    return path.is_file() and path.suffix.lower() in LIST_SUFFIXES


def is_web_source(text: str) -> bool:
    """What `wsvdcurate run` fetches rather than reads: a list file, a URL with a scheme, a
    yt-dlp search or a YouTube id, where no file or folder of that name exists."""
    path = Path(text)
    if is_list_file(path) or "://" in text:
        return True
    return not path.exists() and bool(SEARCH.match(text.strip()) or YOUTUBE_ID.match(text.strip()))


def read_list(path: Path) -> list[Source]:
    """Every entry of a list file, in order; entries that cannot be fetched carry their problem."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"cannot read the list {path}: {exc}") from exc
    suffix = path.suffix.lower()
    if suffix in {".jsonl", ".ndjson", ".json"}:
        return list(_json_lines(text, path.name))
    if suffix in {".csv", ".tsv"}:
        return list(_table(text, path.name, "\t" if suffix == ".tsv" else ","))
    return list(_plain(text, path.name))


def _plain(text: str, name: str):
    """One URL or id a line, optionally followed by a clip's start and end; `#` starts a
    comment at the start of a line or after a space (a URL's own fragment is kept)."""
    for number, line in enumerate(text.splitlines(), 1):
        text = COMMENT.split(line, maxsplit=1)[0].strip()
        fields = text.split()
        if not fields:
            continue
        where = f"{name} line {number}"
        if SEARCH.match(text):  # a search's query has spaces, and no clip times
            yield Source(text, text, where=where)
            continue
        if len(fields) > 3:
            yield Source(line.strip(), where=where, problem=(
                "invalid", f"{where}: expected a URL or id, then optionally start and end"))
            continue
        try:
            start, end = (parse_time(t) for t in [*fields[1:], None, None][:2])
        except ValueError as exc:
            yield Source(fields[0], where=where, problem=("invalid", f"{where}: {exc}"))
            continue
        yield source_from_text(fields[0], start, end, where)


def _table(text: str, name: str, delimiter: str):
    reader = csv.DictReader(io.StringIO(text), delimiter=delimiter)
    columns = [c.strip().lower() for c in reader.fieldnames or []]
    if not any(c in URL_COLUMNS for c in columns):
        raise SourceError(f"{name}: no `url` or `id` column in its header ({', '.join(columns)}); "
                          "a list with a header row naming one is read")
    for number, row in enumerate(reader, 2):
        clean = {(k or "").strip().lower(): (v or "").strip() for k, v in row.items()}
        if not any(clean.values()) or next(iter(clean.values()), "").startswith("#"):
            continue
        yield _entry(clean, f"{name} line {number}")


def _json_lines(text: str, name: str):
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"{name} line {number}"
        try:
            row = json.loads(line)
        except ValueError as exc:
            yield Source(line.strip(), where=where,
                         problem=("invalid", f"{where}: not a JSON object ({exc.msg})"))
            continue
        if not isinstance(row, dict):
            yield Source(line.strip(), where=where,
                         problem=("invalid", f"{where}: not a JSON object"))
            continue
        yield _entry({str(k).lower(): v for k, v in row.items()}, where)


def _entry(row: dict, where: str) -> Source:
    given = next((str(row[c]).strip() for c in URL_COLUMNS if row.get(c) not in (None, "")), "")
    if not given:
        return Source("", where=where, problem=("invalid", f"{where}: no url or id"))
    try:
        start = parse_time(next((row[c] for c in START_COLUMNS if c in row), None))
        end = parse_time(next((row[c] for c in END_COLUMNS if c in row), None))
    except ValueError as exc:
        return Source(given, where=where, problem=("invalid", f"{where}: {exc}"))
    return source_from_text(given, start, end, where)


def expand(arguments: list[str]) -> list[Source]:
    """The command line's SOURCEs: list files read, URLs and ids taken as they are.

    Raises SourceError for an argument that is none of them (bad arguments, exit 2).
    """
    sources: list[Source] = []
    for argument in arguments:
        path = Path(argument)
        if path.is_file():
            if not is_list_file(path):
                raise SourceError(
                    f"{argument} is a file but not a source list (.txt, .csv, .tsv, .jsonl): "
                    "pass a list of URLs or ids; a video file needs no fetching")
            sources += read_list(path)
            continue
        source = source_from_text(argument)
        if source.problem is not None:
            hint = " (no such file)" if source.problem[0] == "invalid" else ""
            raise SourceError(source.problem[1] + hint)
        sources.append(source)
    return list({s.key: s for s in sources}.values())  # the same source twice is fetched once
