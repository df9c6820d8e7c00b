"""What every store of OUT is: the interface the stages, units and readers speak in keys, and
what the two stores share (the layout's keys, the done markers, the manifests and the run's
files, the members of shards). The file-system calls are each store's own (`local.py`,
`remote.py`).
"""

from __future__ import annotations

import io
import json
import tarfile
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from contextlib import AbstractContextManager
from pathlib import Path, PurePosixPath
from typing import Any, BinaryIO

import numpy as np

from .. import outputs
from ..manifest import Manifest
from . import layout
from .layout import INDEX, MANIFESTS, MARKERS, MEMBER, THUMBS, split_member

SHARD_INDEXES = 64  # shards whose member index a store keeps in memory


class OutError(ValueError):
    """A folder given as OUT cannot be one; the message says what was given and what to pass."""


class RunLockedError(RuntimeError):
    """OUT is in use by another run; the message names it."""


class OutStore(ABC):
    """One OUT: a folder (`local.LocalStore`) or a prefix on object storage
    (`remote.ObjectStore`). Keys are POSIX paths relative to it (`layout.py`). Every write is
    whole or absent, and a store pickles to where it is, so units carry it to workers."""

    # ------------------------------------------------------------ which OUT it is

    @abstractmethod
    def __str__(self) -> str:
        """Where OUT is: its folder or its URL. Two stores of one kind there are the same."""

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and str(other) == str(self)

    def __hash__(self) -> int:
        return hash(str(self))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self)!r})"

    # ------------------------------------------------------------ layout (pure)

    manifest_key = staticmethod(layout.manifest_key)
    frames_key = staticmethod(layout.frames_key)
    shot_key = staticmethod(layout.shot_key)
    frame_key = staticmethod(layout.frame_key)
    thumbs_key = staticmethod(layout.thumbs_key)
    report_key = staticmethod(layout.report_key)
    cache_key = staticmethod(layout.cache_key)
    analysis_key = staticmethod(layout.analysis_key)
    progress_key = staticmethod(layout.progress_key)
    check_key = staticmethod(layout.check_key)
    chunk_key = staticmethod(layout.chunk_key)
    shard_key = staticmethod(layout.shard_key)
    shot_result_key = staticmethod(layout.shot_result_key)
    table_key = staticmethod(layout.table_key)
    table_part_key = staticmethod(layout.table_part_key)

    # ------------------------------------------------------------ where it is

    @abstractmethod
    def url(self, key: str = "") -> str:
        """Where a key is, for messages and for what hands it on: a local path, or a URL."""

    @abstractmethod
    def location(self, key: str) -> Path | str:
        """What names a key to a reader outside the store (a training Clip): its local file, or
        the object's URL."""

    @abstractmethod
    def path(self, key: str = "") -> Path:
        """The local file of a key: for what hands a path on (the review server's files, a
        frame list with absolute paths, fetching into OUT/videos); OutError on a store."""

    @abstractmethod
    def key_of(self, path: Path | str) -> str | None:
        """The key of a path (or URL) under OUT, or None for one outside it."""

    @abstractmethod
    def resolved(self) -> OutStore:
        """The same OUT, named as `key_of` compares (a folder: absolute and free of links)."""

    @abstractmethod
    def absolute(self) -> OutStore:
        """The same OUT, named as a worker elsewhere opens it (a folder: absolute, links kept)."""

    def is_out(self) -> bool:
        return any(self.exists(marker) for marker in MARKERS)

    # ------------------------------------------------------------ reading: a file's or a member's

    def exists(self, key: str) -> bool:
        return self._member_span(key) is not None if MEMBER in key else self._exists(key)

    def is_file(self, key: str) -> bool:
        return self._member_span(key) is not None if MEMBER in key else self._is_file(key)

    def read_bytes(self, key: str) -> bytes:
        return self._read_member(key) if MEMBER in key else self._read_bytes(key)

    def read_text(self, key: str) -> str:
        return self.read_bytes(key).decode("utf-8")

    def read_json(self, key: str, default: Any = None) -> Any:
        """The JSON at key; `default` when it is absent or does not parse (callers that must
        tell the two apart read the text)."""
        try:
            return json.loads(self.read_text(key))
        except (OSError, ValueError):
            return default

    def modified_ns(self, key: str) -> int | None:
        """A key's modification time (ns; a member's: its shard's), None where it is absent."""
        return self._modified_ns(split_member(key)[0])

    def open(self, key: str) -> BinaryIO:
        """A binary file to read the object at key from (seekable: Parquet reads its footer)."""
        return io.BytesIO(self._read_member(key)) if MEMBER in key else self._open(key)

    def read_exr(self, key: str) -> tuple[dict[str, np.ndarray], dict[str, object]]:
        """A disparity EXR's channels and attributes (OpenImageIO reads a local file)."""
        return decode_exr(self._read_member(key)) if MEMBER in key else self._read_exr(key)

    def read_image(self, key: str) -> np.ndarray | None:
        """An image as OpenCV reads it (BGR), or None where it is missing or unreadable."""
        if MEMBER not in key:
            return self._read_image(key)
        try:
            data = self._read_member(key)
        except OSError:
            return None
        return decode_image(data)

    @abstractmethod
    def list(self, prefix: str, pattern: str = "*") -> list[str]:
        """The keys directly under prefix whose names match pattern, sorted."""

    @abstractmethod
    def modified(self, prefix: str, pattern: str = "*") -> dict[str, int]:
        """The keys directly under prefix whose names match pattern, with their modification
        times (ns): one listing, for checking many objects at once."""

    # What each store reads a file with (a key of no member).
    @abstractmethod
    def _exists(self, key: str) -> bool: ...

    @abstractmethod
    def _is_file(self, key: str) -> bool: ...

    @abstractmethod
    def _read_bytes(self, key: str) -> bytes: ...

    @abstractmethod
    def _modified_ns(self, key: str) -> int | None: ...

    @abstractmethod
    def _open(self, key: str) -> BinaryIO: ...

    @abstractmethod
    def _read_exr(self, key: str) -> tuple[dict[str, np.ndarray], dict[str, object]]: ...

    @abstractmethod
    def _read_image(self, key: str) -> np.ndarray | None: ...

    @abstractmethod
    def _read_range(self, key: str, offset: int, size: int) -> bytes: ...

    def _open_for_index(self, shard: str) -> BinaryIO:
        """A shard opened to read its members' headers."""
        return self._open(shard)

    # ------------------------------------------------------------ a shard's members

    def _member_span(self, key: str) -> tuple[str, int, int] | None:
        """(shard key, offset, size) of a member `<shard>#<name>` (shards.py), None where the
        shard or the member is missing. A shard's index is read once per process, again when
        the shard changes."""
        shard, name = split_member(key)
        stamp = self.modified_ns(shard)
        if stamp is None:
            return None
        cache = self.__dict__.setdefault("_shard_indexes", {})
        found = cache.get(shard)
        if found is None or found[0] != stamp:
            try:
                with self._open_for_index(shard) as handle:
                    found = (stamp, member_spans(handle))
            except (OSError, tarfile.TarError):
                return None
            if len(cache) >= SHARD_INDEXES:
                cache.pop(next(iter(cache)))
            cache[shard] = found
        span = found[1].get(name or "")
        return None if span is None else (shard, *span)

    def _read_member(self, key: str) -> bytes:
        span = self._member_span(key)
        if span is None:
            raise FileNotFoundError(f"{self.url(key)}: no such shard member")
        return self._read_range(*span)

    # ------------------------------------------------------------ writing (whole or absent)

    @abstractmethod
    def write_text(self, key: str, text: str) -> None: ...

    @abstractmethod
    def write_bytes(self, key: str, data: bytes) -> None: ...

    @abstractmethod
    def writing(self, key: str) -> AbstractContextManager[Path]:
        """A local path to write the object at key to (by a library that wants a path); put in
        place whole when the block succeeds, dropped when it fails."""

    @abstractmethod
    def put_exr(self, key: str, channels: Mapping[str, np.ndarray],
                attributes: Mapping[str, str | float | int], compression: str = "zip",
                pixel_type: str = "float") -> None: ...

    @abstractmethod
    def put_image(self, key: str, rgb: np.ndarray) -> None:
        """A view as JPEG (q95) or PNG, by the key's extension."""

    def write_json(self, key: str, value: Any, indent: int | None = None,
                   sort_keys: bool = False) -> None:
        self.write_text(key, json.dumps(value, indent=indent, sort_keys=sort_keys) + "\n")

    # ------------------------------------------------------------ removing

    @abstractmethod
    def remove(self, key: str) -> None: ...

    @abstractmethod
    def remove_tree(self, key: str) -> None: ...

    @abstractmethod
    def sweep_temporaries(self) -> None:
        """Temporary files a killed run left behind (finished files are never temporary)."""

    def remove_video(self, video_id: str) -> None:
        """Everything of one video: its frames, cache and pictures, then its manifest (last: a
        kill before it leaves the rest to the next run)."""
        for key in (self.frames_key(video_id), self.cache_key(video_id),
                    f"{THUMBS}/{video_id}"):
            self.remove_tree(key)
        self.remove(self.manifest_key(video_id))

    # ------------------------------------------------------------ manifests

    def write_manifest(self, manifest: Manifest) -> None:
        self.write_text(self.manifest_key(manifest.video.id),
                        manifest.model_dump_json(indent=2) + "\n")

    def manifest_ids(self) -> list[str]:
        return [PurePosixPath(key).stem for key in self.list(MANIFESTS, "*.json")]

    def read_manifest(self, video_id: str) -> Manifest:
        """A video's manifest (ValueError where it does not parse, OSError where absent)."""
        return Manifest.model_validate_json(self.read_text(self.manifest_key(video_id)))

    def manifests(self) -> Iterator[Manifest]:
        """Every manifest, in id order (ValueError on one that does not parse)."""
        for video_id in self.manifest_ids():
            yield self.read_manifest(video_id)

    # ------------------------------------------------------------ the run's files and locks

    def read_index(self) -> list[dict[str, Any]]:
        """The rows of index.json; none if it is missing or unreadable (it is rebuilt)."""
        rows = self.read_json(INDEX, [])
        if not isinstance(rows, list):
            return []
        return [r for r in rows if isinstance(r, dict) and isinstance(r.get("path"), str)
                and isinstance(r.get("id"), str)]

    def write_index(self, rows: list[dict[str, Any]]) -> None:
        self.write_json(INDEX, rows, indent=2)

    @abstractmethod
    def run_lock(self) -> AbstractContextManager[None]:
        """Refuse a second run on the same OUT while the first is alive (RunLockedError)."""

    @abstractmethod
    def overrides_lock(self) -> AbstractContextManager[None]:
        """One writer of overrides.json at a time (the server's threads, `override` beside)."""

    @abstractmethod
    def storage_problem(self) -> str | None:
        """Why this machine cannot write into OUT, if it cannot (a Ray node's check)."""


def member_spans(handle: BinaryIO) -> dict[str, tuple[int, int]]:
    """Each member's (offset of its data, size) in a tar, from its headers."""
    with tarfile.open(fileobj=handle, mode="r:") as tar:
        return {m.name: (m.offset_data, m.size) for m in tar if m.isfile()}


def decode_exr(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """An EXR's channels and attributes from its bytes (staged in a local file: OpenImageIO
    reads paths)."""
    with tempfile.TemporaryDirectory(prefix="wsvd-exr-") as folder:
        local = Path(folder) / "read.exr"
        local.write_bytes(data)
        return outputs.read_exr(local)


def decode_image(data: bytes) -> np.ndarray | None:
    """An encoded image's pixels as OpenCV reads them (BGR), None where it does not decode."""
    import cv2

    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
