"""OUT, the output: its layout and every read and write of it, locally or on object storage.

Everything a run, a unit or a reader keeps under OUT is named by a key, a POSIX path relative
to OUT (as a manifest's paths are; `layout.py`), and is read and written through a store:

    manifests/<id>.json                       one per video, written last (`manifest_key`)
    frames/<id>/shot_NNNN/NNNNNNN.exr|.jpg    a kept frame's disparity and left view (`frame_key`)
    review/thumbs/<id>/shot_NNNN.<kind>       the review page's pictures (`thumbs_key`)
    review/index.html                         the review page
    report/index.html, <figure>.png|.svg     the dataset's report, its figures (`report_key`)
    cache/<id>/analysis.json                  the decode pass's result (`analysis_key`)
    cache/<id>/shot_NNNN.check.json           a shot's checks (`check_key`)
    cache/<id>/shot_NNNN.frames_S_E.json      a chunk of its frames, until the shot is done
    cache/<id>/shot_NNNN.json                 the finished shot (`shot_result_key`)
    cache/<id>/analysis.progress              how far the decode pass in flight is
    cache/hashes.json                         the inputs' sha256 by path, size, mtime, inode
    tables/<name>.parquet                     videos, shots, reasons, frames, recipes (`table_key`)
    tables/parts/<name>/<id>.parquet          a video's rows until the run compacts them
    index.json  overrides.json  videos/       inputs of every run; verdicts by hand; fetched files
    .wsvdcurate.lock  .overrides.lock         the run's and the overrides' locks

The package, from the bottom up (each module imports only those above it in this list):

    layout.py   the keys and names under OUT (pure: strings in, strings out)
    base.py     OutStore, the interface, and what both stores share: the done markers, the
                manifests and the run's files, the members of shards
    local.py    LocalStore, a folder: temporaries renamed into place, file locks
    remote.py   ObjectStore, a URL (s3://, gs://, memory://) through fsspec: whole-object puts,
                a lock by conditional put (`wsvdcurate.remote` has the URLs and retries)
    shards.py   kept frames packed in tars (`[output] frames = "shards"`)

Every write is whole or absent, and the done markers are the files themselves: a unit's cache
entry, and a video's manifest written after everything it names. `open_out`, `open_for_run` and
`open_existing` are the doors: a folder or a URL in, the store out. A store pickles to where it
is, so units carry it to workers.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..remote import is_url
from .base import OutError, OutStore, RunLockedError
from .layout import (
    CACHE,
    FETCH_RECORDS,
    FRAMES,
    HASHES,
    INDEX,
    MANIFESTS,
    OVERRIDES,
    REPORT,
    REPORT_PAGE,
    REVIEW_PAGE,
    REVIEW_SHOTS,
    RUN_LOCK,
    TABLE_PARTS,
    TABLES,
    THUMBS,
    VIDEOS,
)
from .local import LocalStore, atomic_write_bytes, atomic_write_text
from .remote import ObjectStore

__all__ = [
    "CACHE", "FETCH_RECORDS", "FRAMES", "HASHES", "INDEX", "MANIFESTS", "OVERRIDES", "REPORT",
    "REPORT_PAGE", "REVIEW_PAGE", "REVIEW_SHOTS", "RUN_LOCK", "TABLES", "TABLE_PARTS", "THUMBS",
    "VIDEOS", "LocalStore", "ObjectStore", "OutError", "OutStore", "RunLockedError",
    "atomic_write_bytes", "atomic_write_text", "open_existing", "open_for_run", "open_out",
]

Out = OutStore | Path | str  # OUT as the library's functions take it


def open_out(out: Out, options: Mapping[str, Any] | None = None) -> OutStore:
    """The store of OUT as the library's functions take it: a store, its folder or its URL
    (`options`: the filesystem's, `--storage-options`). Nothing is checked."""
    if isinstance(out, OutStore):
        return out
    return ObjectStore(str(out), options) if is_url(out) else LocalStore(out)


def open_for_run(out: Path | str, options: Mapping[str, Any] | None = None) -> OutStore:
    """The store a run writes into: a new folder, an empty one, or an OUT; or a URL on object
    storage, whose endpoint and bucket are checked first (OutError, StorageError)."""
    return ObjectStore.for_run(str(out), options) if is_url(out) else LocalStore.for_run(out)


def open_existing(out: Path | str, options: Mapping[str, Any] | None = None) -> OutStore:
    """The store of an OUT a run wrote, for the commands that read one (a folder or a URL);
    OutError, saying what to pass, for anything else."""
    if is_url(out):
        return ObjectStore.existing(str(out), options)
    return LocalStore.existing(out)
