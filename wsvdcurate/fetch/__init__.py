"""`wsvdcurate fetch`: the paper's first step, collecting the videos, from the lists that datasets
of this kind are released as (video ids with clip times), or from playlists, channels, pages and
searches, expanded into their videos (each recorded with `from` and `position`), optionally
screened for stereo on a few seconds before a whole file is fetched (`--screen`).

Every source ends with one line in DIR/sources.jsonl (records.py), rewritten as each ends. A
rerun fetches only what is not done: a complete file (its size and sha256 as recorded) is kept,
a permanent failure (a removed video, one screened out) is not tried again unless asked, a
partial download resumes, and a list is expanded again, so that only its new videos are
fetched. A site that asks for a bot check is asked nothing more in that run. Downloads run
`jobs` at a time in daemon threads, so Ctrl-C returns at once and leaves only `.partial/` files,
which the rerun completes. Two fetches into one folder merge their records (records.py).
"""

from __future__ import annotations

from .download import PARTIAL_DIR, FetchOptions
from .lists import Listed
from .records import PERMANENT, RECORDS_FILE, RETRYABLE, STATUS_MEANING, SourceLookup, SourceRecord
from .runner import FetchSummary, Pace, fetch
from .sources import Source, SourceError, expand, is_list_file, is_web_source, read_list

__all__ = ["PARTIAL_DIR", "PERMANENT", "RECORDS_FILE", "RETRYABLE", "STATUS_MEANING",
           "FetchOptions", "FetchSummary", "Listed", "Pace", "Source", "SourceError",
           "SourceLookup", "SourceRecord", "expand", "fetch", "is_list_file", "is_web_source",
           "read_list"]
