"""OUT's layout: the keys of everything a run keeps under OUT, as POSIX paths relative to it (as
a manifest's paths are). Pure: strings in, strings out; nothing here touches a file.

A key `<shard>#<member>` names a kept frame packed in a shard (`shards.py`), which the stores
read as they read a file's.
"""

from __future__ import annotations

from pathlib import Path

MANIFESTS = "manifests"
FRAMES = "frames"
CACHE = "cache"
THUMBS = "review/thumbs"
REVIEW_PAGE = "review/index.html"
REVIEW_SHOTS = "review/shots"  # the page's cards' data, in files it loads (review/paging.py)
REPORT = "report"
REPORT_PAGE = "report/index.html"
INDEX = "index.json"
OVERRIDES = "overrides.json"
HASHES = "cache/hashes.json"
VIDEOS = "videos"
FETCH_RECORDS = "videos/sources.jsonl"  # what `run` fetched into OUT (fetch/records.py)
RUN_LOCK = ".wsvdcurate.lock"
OVERRIDES_LOCK = ".overrides.lock"
STORAGE_CHECK = "cache/.storage-check"
TABLES = "tables"
TABLE_PARTS = "tables/parts"
# What a folder holds once a run has written into it: any of them makes it an OUT.
MARKERS = (MANIFESTS, INDEX, RUN_LOCK)
TEMPORARY = ".*.tmp*"  # the names a local store's writes go to before they are renamed into place
# The kept frames' layouts (recipe `[output] frames`): a file each, or a tar a chunk.
FILES, SHARDS = "files", "shards"
MEMBER = "#"  # between a shard's key and a member's name, in a manifest's paths


def manifest_key(video_id: str) -> str:
    return f"{MANIFESTS}/{video_id}.json"


def frames_key(video_id: str) -> str:
    return f"{FRAMES}/{video_id}"


def shot_key(video_id: str, shot: int) -> str:
    """The folder of one shot's kept frames."""
    return f"{FRAMES}/{video_id}/shot_{shot:04d}"


def frame_key(video_id: str, shot: int, frame: int, suffix: str) -> str:
    """A kept frame's file: `suffix` "exr" (disparity), the image's format, or "flow.exr"."""
    stem = f"{shot_key(video_id, shot)}/{frame:07d}"
    return f"{stem}_flow.exr" if suffix == "flow.exr" else f"{stem}.{suffix}"


def thumbs_key(video_id: str, shot: int, kind: str) -> str:
    """A review picture of a shot: kind "left.jpg", "disparity.jpg", "valid.png", "json",
    "strip.jpg" or "origin.jpg" (a converted shot's evidence)."""
    return f"{THUMBS}/{video_id}/shot_{shot:04d}.{kind}"


def report_key(name: str) -> str:
    """A file of the report: a figure ("funnel.svg"), its numbers ("numbers.json")."""
    return f"{REPORT}/{name}"


def cache_key(video_id: str, entry: str | None = None) -> str:
    """A video's cache folder, or one entry in it."""
    return f"{CACHE}/{video_id}" + (f"/{entry}" if entry else "")


def analysis_key(video_id: str) -> str:
    return cache_key(video_id, "analysis.json")


def progress_key(video_id: str) -> str:
    return cache_key(video_id, "analysis.progress")


def check_key(video_id: str, shot: int) -> str:
    return cache_key(video_id, f"shot_{shot:04d}.check.json")


def chunk_key(video_id: str, shot: int, start: int | None = None,
              stop: int | None = None) -> str:
    """A chunk of frames [start, stop) of a shot; without them, a glob of all its chunks."""
    span = "*" if start is None else f"{start:07d}_{stop:07d}"
    return cache_key(video_id, f"shot_{shot:04d}.frames_{span}.json")


def shard_key(video_id: str, shot: int, start: int, stop: int) -> str:
    """The tar of a chunk's kept frames [start, stop), in the shards layout."""
    return f"{shot_key(video_id, shot)}/{start:07d}_{stop:07d}.tar"


def shot_result_key(video_id: str, shot: int) -> str:
    return cache_key(video_id, f"shot_{shot:04d}.json")


def table_key(name: str) -> str:
    """A table of OUT (videos, shots, reasons, frames, recipes), compacted."""
    return f"{TABLES}/{name}.parquet"


def table_part_key(name: str, video_id: str) -> str:
    """One video's rows of a table, written with its manifest until the run compacts them."""
    return f"{TABLE_PARTS}/{name}/{video_id}.parquet"


def split_member(key: str) -> tuple[str, str | None]:
    """(shard key, member name) of a member's key; (key, None) for a file's."""
    shard, sep, member = key.partition(MEMBER)
    return (shard, member) if sep else (key, None)


def member_key(shard: str, name: str) -> str:
    return f"{shard}{MEMBER}{name}"


def member_name(frame: int, suffix: str) -> str:
    """A frame's member: `suffix` "exr", the image's format, or "flow.exr" (the WebDataset key
    is the frame number, the part before the first dot)."""
    return f"{frame:07d}.{suffix}"


def frame_place(path: Path | str) -> tuple[Path, str] | None:
    """(OUT's folder, video id) of a kept frame's local file, from its place in the layout
    (frames/<id>/shot_NNNN/<file>); None for a file elsewhere."""
    path = Path(path)
    if len(path.parents) > 3 and path.parents[2].name == FRAMES:
        return path.parents[3], path.parents[1].name
    return None
