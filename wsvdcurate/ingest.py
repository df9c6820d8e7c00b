"""Inputs: the videos among what the user passed, and their content hashes.

A video's id is its content's sha256, so a renamed, moved or copied file is recognised. Hashing
is the one step that reads every byte of every input before any work starts, so the hashes are
kept in OUT (cache/hashes.json) under each file's path, size, modification time and inode: a rerun
(resuming after a kill, after a recipe change) hashes only the files that changed. Files are
hashed a few at a time (hashlib releases the GIL), which overlaps their reads.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from .out import HASHES, OutStore
from .video import VIDEO_EXTENSIONS, is_video_file, sha256_file

log = logging.getLogger("wsvdcurate")
HASH_THREADS = 4


def discover(paths: Iterable[Path], exclude: Path | None = None) -> list[Path]:
    """Files given directly, and in folders (recursively) every file that probes as a video,
    except hidden ones, those in hidden folders (a fetch's `.partial/` downloads) and those under
    `exclude` (the output folder, when it sits among the inputs)."""
    skip = exclude.resolve() if exclude is not None else None
    found: list[Path] = []
    for path in paths:
        if path.is_dir():
            for child in sorted(p for p in path.rglob("*") if p.is_file()):
                if skip is not None and child.resolve().is_relative_to(skip):
                    continue
                hidden = any(part.startswith(".") for part in child.relative_to(path).parts)
                if not hidden and _looks_like_video(child):
                    found.append(child)
        else:
            found.append(path)
    return list(dict.fromkeys(found))


def _looks_like_video(path: Path) -> bool:
    """A video extension is enough to be tried (and fail loudly); otherwise FFmpeg must read it
    as a moving video (not a photo, not a text file)."""
    return path.suffix.lower() in VIDEO_EXTENSIONS or is_video_file(path)


@dataclass(frozen=True)
class Digest:
    sha256: str
    size: int


def content_digests(paths: list[Path], store: OutStore, reuse: bool = True
                    ) -> dict[Path, Digest | OSError]:
    """Each path's sha256 and size, or the OSError that kept it from being read. With `reuse`,
    a file whose size, modification time and inode are those hashed before (kept in OUT's
    store) is not read again."""
    known = _read_known(store)  # kept for the files not given this time, even without reuse
    results: dict[Path, Digest | OSError] = {}
    todo: dict[Path, tuple[str, list[int]]] = {}
    for path in paths:
        try:
            st = path.stat()
        except OSError as exc:
            results[path] = exc
            continue
        key, stamp = str(path.resolve()), [st.st_size, st.st_mtime_ns, st.st_ino]
        entry = known.get(key) if reuse else None
        if entry is not None and entry[:3] == stamp:
            results[path] = Digest(entry[3], st.st_size)
        else:
            todo[path] = (key, stamp)
    if todo:
        log.info("hashing %d input files (%.1f GB)", len(todo),
                 sum(s[1][0] for s in todo.values()) / 1e9)
    try:
        with ThreadPoolExecutor(max_workers=max(1, min(HASH_THREADS, len(todo)))) as pool:
            hashed = dict(zip(todo, pool.map(_hash, todo), strict=True))
        for path, value in hashed.items():
            results[path] = value
            if isinstance(value, Digest):
                key, stamp = todo[path]
                known[key] = [*stamp, value.sha256]
    finally:
        if todo:
            _write_known(store, known)
    return {path: results[path] for path in paths}


def _hash(path: Path) -> Digest | OSError:
    try:
        return Digest(sha256_file(path), path.stat().st_size)
    except OSError as exc:
        return exc


def _read_known(store: OutStore) -> dict[str, list]:
    """Path -> [size, mtime_ns, inode, sha256]; empty when missing or unreadable (rebuilt)."""
    data = store.read_json(HASHES)
    if not isinstance(data, dict):
        return {}
    return {k: v for k, v in data.items()
            if isinstance(v, list) and len(v) == 4 and isinstance(v[3], str)}


def _write_known(store: OutStore, known: dict[str, list]) -> None:
    try:
        store.write_json(HASHES, known, sort_keys=True)
    except OSError as exc:  # only a speed-up: the next run hashes again
        log.warning("cannot save input hashes to %s: %s", store.url(HASHES), exc)
