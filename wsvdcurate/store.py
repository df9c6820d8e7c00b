"""OUT, the output folder: its layout and every read and write of it.

Everything a run, a unit or a reader keeps under OUT is named here by a key, a POSIX path
relative to OUT (as a manifest's paths are), and is read and written through an `OutStore`:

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
    .wsvdcurate.lock  .overrides.lock         the run's and the overrides' file locks

Every write is whole or absent: locally a temporary file in the same folder, renamed into place
(text is fsynced first); a killed run leaves only temporaries, which the next run sweeps. The
done markers are the files themselves: a unit's cache entry, and a video's manifest written
after everything it names. A store pickles to its root, so units carry it to workers.

The file-system calls are this class's, on `path(key)`, and the writes go through `_replaced`
and `atomic_write_text`. `objectstore.ObjectStore` replaces them for an OUT on a URL (s3://,
gs://, memory://) with whole-object puts and gets (and a local staging file for OpenImageIO
and OpenCV); `OutStore.of`, `for_run` and `existing` open either. The stages, units and readers
speak in keys; `url(key)` and `location(key)` name one to a person or a reader outside the
store. A key `<shard>#<member>` names a frame packed in a shard (`frame_shards.py`), read as a
file's. Only fetching into OUT/videos needs a local OUT (`path`).
"""

from __future__ import annotations

import fcntl
import fnmatch
import io
import json
import os
import shutil
import tarfile
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from . import frame_shards, outputs
from .frame_shards import MEMBER, split_member
from .manifest import Manifest
from .storage import is_url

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
SHARD_INDEXES = 64  # shards whose member index a store keeps in memory
TEMPORARY = ".*.tmp*"  # the names writes go to before they are renamed into place


class OutError(ValueError):
    """A folder given as OUT cannot be one; the message says what was given and what to pass."""


class RunLockedError(RuntimeError):
    """OUT is in use by another run; the message names it."""


class OutStore:
    """One output folder, local today. Keys are POSIX paths relative to it."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)

    def __reduce__(self) -> tuple[type[OutStore], tuple[str]]:
        return OutStore, (str(self.root),)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, OutStore) and other.root == self.root

    def __hash__(self) -> int:
        return hash(self.root)

    def __repr__(self) -> str:
        return f"OutStore({str(self.root)!r})"

    def __str__(self) -> str:
        return str(self.root)

    # ------------------------------------------------------------ opening

    @classmethod
    def for_run(cls, root: Path | str, options: Mapping[str, Any] | None = None) -> OutStore:
        """The store a run writes into: a new folder, an empty one, or an OUT; or a URL on
        object storage (`options`: the filesystem's, `--storage-options`)."""
        if is_url(root):
            return _object_store().for_run(str(root), options)
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise OutError(f"--out {root} is a file, not a folder: pass a new folder, or the "
                           "--out of an earlier run to add to it")
        return cls(root)

    @classmethod
    def existing(cls, root: Path | str, options: Mapping[str, Any] | None = None) -> OutStore:
        """The store of an OUT a run wrote, for the commands that read one (a folder or a URL)."""
        if is_url(root):
            return _object_store().existing(str(root), options)
        root = Path(root)
        if not root.exists():
            raise OutError(f"{root} does not exist: pass the folder a run wrote "
                           "(`wsvdcurate run VIDEOS --out OUT`)")
        if not root.is_dir():
            raise OutError(f"{root} is a file, not a wsvdcurate output folder: pass the folder "
                           "given to `wsvdcurate run --out`")
        store = cls(root)
        if not store.is_out():
            raise OutError(f"{root} is not a wsvdcurate output folder (it has no {MANIFESTS}/ "
                           f"or {INDEX}): pass the folder given to `wsvdcurate run --out`")
        return store

    @classmethod
    def of(cls, out: OutStore | Path | str, options: Mapping[str, Any] | None = None
           ) -> OutStore:
        """A store as the library's functions take OUT: a store, its folder or its URL."""
        if isinstance(out, OutStore):
            return out
        return _object_store()(str(out), options) if is_url(out) else cls(out)

    def resolved(self) -> OutStore:
        """The same OUT with its root made absolute and free of links (as `key_of` compares)."""
        return OutStore(self.root.resolve())

    def absolute(self) -> OutStore:
        """The same OUT with its root made absolute (links kept): what a worker elsewhere opens."""
        return OutStore(self.root.absolute())

    def url(self, key: str = "") -> str:
        """Where a key is, for messages and for what hands it on: a local path, or a URL."""
        return str(self.path(key))

    def location(self, key: str) -> Path | str:
        """What names a key to a reader outside the store (a training Clip): its local file, or
        the object's URL."""
        return self.path(key)

    def is_out(self) -> bool:
        return any(self.exists(marker) for marker in MARKERS)

    # ------------------------------------------------------------ layout (pure)

    @staticmethod
    def manifest_key(video_id: str) -> str:
        return f"{MANIFESTS}/{video_id}.json"

    @staticmethod
    def frames_key(video_id: str) -> str:
        return f"{FRAMES}/{video_id}"

    @staticmethod
    def shot_key(video_id: str, shot: int) -> str:
        """The folder of one shot's kept frames."""
        return f"{FRAMES}/{video_id}/shot_{shot:04d}"

    @staticmethod
    def frame_key(video_id: str, shot: int, frame: int, suffix: str) -> str:
        """A kept frame's file: `suffix` "exr" (disparity), the image's format, or "flow.exr"."""
        stem = f"{OutStore.shot_key(video_id, shot)}/{frame:07d}"
        return f"{stem}_flow.exr" if suffix == "flow.exr" else f"{stem}.{suffix}"

    @staticmethod
    def thumbs_key(video_id: str, shot: int, kind: str) -> str:
        """A review picture of a shot: kind "left.jpg", "disparity.jpg", "valid.png", "json",
        "strip.jpg" or "origin.jpg" (a converted shot's evidence)."""
        return f"{THUMBS}/{video_id}/shot_{shot:04d}.{kind}"

    @staticmethod
    def report_key(name: str) -> str:
        """A file of the report: a figure ("funnel.svg"), its numbers ("numbers.json")."""
        return f"{REPORT}/{name}"

    @staticmethod
    def cache_key(video_id: str, entry: str | None = None) -> str:
        """A video's cache folder, or one entry in it."""
        return f"{CACHE}/{video_id}" + (f"/{entry}" if entry else "")

    @staticmethod
    def analysis_key(video_id: str) -> str:
        return OutStore.cache_key(video_id, "analysis.json")

    @staticmethod
    def progress_key(video_id: str) -> str:
        return OutStore.cache_key(video_id, "analysis.progress")

    @staticmethod
    def check_key(video_id: str, shot: int) -> str:
        return OutStore.cache_key(video_id, f"shot_{shot:04d}.check.json")

    @staticmethod
    def chunk_key(video_id: str, shot: int, start: int | None = None,
                  stop: int | None = None) -> str:
        """A chunk of frames [start, stop) of a shot; without them, a glob of all its chunks."""
        span = "*" if start is None else f"{start:07d}_{stop:07d}"
        return OutStore.cache_key(video_id, f"shot_{shot:04d}.frames_{span}.json")

    @staticmethod
    def shard_key(video_id: str, shot: int, start: int, stop: int) -> str:
        """The tar of a chunk's kept frames [start, stop), in the shards layout."""
        return f"{OutStore.shot_key(video_id, shot)}/{start:07d}_{stop:07d}.tar"

    @staticmethod
    def shot_result_key(video_id: str, shot: int) -> str:
        return OutStore.cache_key(video_id, f"shot_{shot:04d}.json")

    @staticmethod
    def table_key(name: str) -> str:
        """A table of OUT (videos, shots, reasons, frames, recipes), compacted."""
        return f"{TABLES}/{name}.parquet"

    @staticmethod
    def table_part_key(name: str, video_id: str) -> str:
        """One video's rows of a table, written with its manifest until the run compacts them."""
        return f"{TABLE_PARTS}/{name}/{video_id}.parquet"

    @staticmethod
    def frame_owner(path: Path) -> tuple[OutStore, str] | None:
        """The OUT and video id a kept frame's local file belongs to, from its place in the
        layout (frames/<id>/shot_NNNN/<file>); None for a file elsewhere."""
        path = Path(path)
        if len(path.parents) > 3 and path.parents[2].name == FRAMES:
            return OutStore(path.parents[3]), path.parents[1].name
        return None

    def path(self, key: str = "") -> Path:
        """The local file of a key: for what hands a path on (the review server's files, a
        frame list with absolute paths, fetching into OUT/videos)."""
        return self.root / key if key else self.root

    def key_of(self, path: Path) -> str | None:
        """The key of a local path under OUT, or None for a path outside it."""
        try:
            return Path(path).resolve().relative_to(self.root.resolve()).as_posix()
        except ValueError:
            return None

    # ------------------------------------------------------------ reading

    def exists(self, key: str) -> bool:
        if MEMBER in key:
            return self._member_span(key) is not None
        return self.path(key).exists()

    def is_file(self, key: str) -> bool:
        if MEMBER in key:
            return self._member_span(key) is not None
        return self.path(key).is_file()

    def read_bytes(self, key: str) -> bytes:
        if MEMBER in key:
            return self._read_member(key)
        return self.path(key).read_bytes()

    def read_text(self, key: str) -> str:
        return self.path(key).read_text(encoding="utf-8")

    def read_json(self, key: str, default: Any = None) -> Any:
        """The JSON at key; `default` when it is absent or does not parse (callers that must
        tell the two apart read the text)."""
        try:
            return json.loads(self.read_text(key))
        except (OSError, ValueError):
            return default

    def modified_ns(self, key: str) -> int | None:
        key = split_member(key)[0]  # a member's: its shard's
        try:
            return self.path(key).stat().st_mtime_ns
        except OSError:
            return None

    def list(self, prefix: str, pattern: str = "*") -> list[str]:
        """The keys directly under prefix whose names match pattern, sorted."""
        try:
            names = os.listdir(self.path(prefix))  # (100,000 manifests: 0.1 s, glob's 1.5)
        except (FileNotFoundError, NotADirectoryError):
            return []
        return sorted(f"{prefix}/{name}" for name in names if fnmatch.fnmatchcase(name, pattern))

    def open(self, key: str) -> BinaryIO:
        """A binary file to read the object at key from (seekable: Parquet reads its footer)."""
        if MEMBER in key:
            return io.BytesIO(self._read_member(key))
        return self.path(key).open("rb")

    def modified(self, prefix: str, pattern: str = "*") -> dict[str, int]:
        """The keys directly under prefix whose names match pattern, with their modification
        times (ns): one listing, for checking many objects at once."""
        folder = self.path(prefix)
        if not folder.is_dir():
            return {}
        found = {}
        for entry in os.scandir(folder):
            if fnmatch.fnmatchcase(entry.name, pattern):
                found[f"{prefix}/{entry.name}"] = entry.stat().st_mtime_ns
        return dict(sorted(found.items()))

    def read_exr(self, key: str) -> tuple[dict[str, np.ndarray], dict[str, object]]:
        if MEMBER in key:
            return self._read_member_exr(key)
        return outputs.read_exr(self.path(key))

    def read_image(self, key: str) -> np.ndarray | None:
        """An image as OpenCV reads it (BGR), or None where it is missing or unreadable."""
        if MEMBER in key:
            return self._read_member_image(key)
        return outputs.read_image(self.path(key))

    # ------------------------------------------------------------ a shard's members

    def _member_span(self, key: str) -> tuple[str, int, int] | None:
        """(shard key, offset, size) of a member `<shard>#<name>` (frame_shards.py), None where
        the shard or the member is missing. A shard's index is read once per process, again
        when the shard changes."""
        shard, name = split_member(key)
        stamp = self.modified_ns(shard)
        if stamp is None:
            return None
        cache = self.__dict__.setdefault("_shard_indexes", {})
        found = cache.get(shard)
        if found is None or found[0] != stamp:
            try:
                with self._open_for_index(shard) as handle:
                    found = (stamp, frame_shards.index(handle))
            except (OSError, tarfile.TarError):
                return None
            if len(cache) >= SHARD_INDEXES:
                cache.pop(next(iter(cache)))
            cache[shard] = found
        span = found[1].get(name or "")
        return None if span is None else (shard, *span)

    def _open_for_index(self, shard: str) -> BinaryIO:
        return self.path(shard).open("rb")

    def _read_range(self, key: str, offset: int, size: int) -> bytes:
        with self.path(key).open("rb") as handle:
            handle.seek(offset)
            return handle.read(size)

    def _read_member(self, key: str) -> bytes:
        span = self._member_span(key)
        if span is None:
            raise FileNotFoundError(f"{self.url(key)}: no such shard member")
        return self._read_range(*span)

    def _read_member_exr(self, key: str) -> tuple[dict[str, np.ndarray], dict[str, object]]:
        with tempfile.TemporaryDirectory(prefix="wsvd-member-") as folder:
            local = Path(folder) / "member.exr"
            local.write_bytes(self._read_member(key))
            return outputs.read_exr(local)

    def _read_member_image(self, key: str) -> np.ndarray | None:
        import cv2

        try:
            data = self._read_member(key)
        except OSError:
            return None
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)

    # ------------------------------------------------------------ writing (whole or absent)

    def write_text(self, key: str, text: str) -> None:
        atomic_write_text(self.path(key), text)

    def write_json(self, key: str, value: Any, indent: int | None = None,
                   sort_keys: bool = False) -> None:
        self.write_text(key, json.dumps(value, indent=indent, sort_keys=sort_keys) + "\n")

    def write_bytes(self, key: str, data: bytes) -> None:
        atomic_write_bytes(self.path(key), data)

    @contextmanager
    def writing(self, key: str) -> Iterator[Path]:
        """A local path to write the object at key to (by a library that wants a path); put in
        place whole when the block succeeds, dropped when it fails."""
        with _replaced(self.path(key)) as tmp:
            yield tmp

    def put_exr(self, key: str, channels: Mapping[str, np.ndarray],
                attributes: Mapping[str, str | float | int], compression: str = "zip",
                pixel_type: str = "float") -> None:
        with _replaced(self.path(key)) as tmp:
            outputs.write_exr(tmp, channels, attributes, compression, pixel_type,
                              name=self.path(key))

    def put_image(self, key: str, rgb: np.ndarray) -> None:
        """A view as JPEG (q95) or PNG, by the key's extension."""
        with _replaced(self.path(key)) as tmp:
            outputs.write_image(tmp, rgb, name=self.path(key))

    def write_manifest(self, manifest: Manifest) -> None:
        self.write_text(self.manifest_key(manifest.video.id),
                        manifest.model_dump_json(indent=2) + "\n")

    # ------------------------------------------------------------ removing

    def remove(self, key: str) -> None:
        self.path(key).unlink(missing_ok=True)

    def remove_tree(self, key: str) -> None:
        shutil.rmtree(self.path(key), ignore_errors=True)

    def remove_video(self, video_id: str) -> None:
        """Everything of one video: its frames, cache and pictures, then its manifest (last: a
        kill before it leaves the rest to the next run)."""
        for key in (self.frames_key(video_id), self.cache_key(video_id),
                    f"{THUMBS}/{video_id}"):
            self.remove_tree(key)
        self.remove(self.manifest_key(video_id))

    def sweep_temporaries(self) -> None:
        """Temporary files a killed run left behind (finished files are never temporary)."""
        for tmp in self.root.rglob(TEMPORARY):
            tmp.unlink(missing_ok=True)

    # ------------------------------------------------------------ manifests

    def manifest_ids(self) -> list[str]:
        return [Path(key).stem for key in self.list(MANIFESTS, "*.json")]

    def read_manifest(self, video_id: str) -> Manifest:
        """A video's manifest (ValueError where it does not parse, OSError where absent)."""
        return Manifest.model_validate_json(self.read_text(self.manifest_key(video_id)))

    def manifests(self) -> Iterator[Manifest]:
        """Every manifest, in id order (ValueError on one that does not parse)."""
        for video_id in self.manifest_ids():
            yield self.read_manifest(video_id)

    # ------------------------------------------------------------ the run's files

    def read_index(self) -> list[dict[str, Any]]:
        """The rows of index.json; none if it is missing or unreadable (it is rebuilt)."""
        rows = self.read_json(INDEX, [])
        if not isinstance(rows, list):
            return []
        return [r for r in rows if isinstance(r, dict) and isinstance(r.get("path"), str)
                and isinstance(r.get("id"), str)]

    def write_index(self, rows: list[dict[str, Any]]) -> None:
        self.write_json(INDEX, rows, indent=2)

    @contextmanager
    def run_lock(self) -> Iterator[None]:
        """Refuse a second run on the same OUT while the first is alive."""
        with self._locked(RUN_LOCK, wait=False) as handle:
            if handle is None:
                holder = self.path(RUN_LOCK).read_text().strip() or "another process"
                raise RunLockedError(f"{self.root} is in use by another wsvdcurate run "
                                     f"({holder}); wait for it to finish or pass a different "
                                     "--out")
            handle.seek(0)
            handle.truncate()
            handle.write(f"pid {os.getpid()}")
            handle.flush()
            yield

    @contextmanager
    def overrides_lock(self) -> Iterator[None]:
        """One writer of overrides.json at a time (the server's threads, `override` beside)."""
        with self._locked(OVERRIDES_LOCK, wait=True):
            yield

    @contextmanager
    def _locked(self, key: str, wait: bool) -> Iterator[Any]:
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.path(key), "a+") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                yield None
                return
            yield handle

    def storage_problem(self) -> str | None:
        """Why this machine cannot write into OUT, if it cannot (a Ray node's check)."""
        key = f"{STORAGE_CHECK}.tmp{os.getpid()}"
        try:
            self.write_bytes(key, b"")
            self.remove(key)
        except OSError as exc:
            return f"cannot write to {self.root}: {exc.strerror or exc}"
        return None


def _object_store() -> type[OutStore]:
    from .objectstore import ObjectStore  # fsspec's imports, only for an OUT on a store

    return ObjectStore


# ---------------------------------------------------------------- local files


def atomic_write_text(path: Path, text: str) -> None:
    """A local text file written whole or not at all: a temporary file in the same folder,
    fsynced, then renamed over the path (readers never see half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """A local file written whole or not at all (renamed into place)."""
    with _replaced(path) as tmp:
        tmp.write_bytes(data)


@contextmanager
def _replaced(path: Path) -> Iterator[Path]:
    """A temporary path beside `path` (its extension kept last: OpenImageIO and OpenCV pick the
    format from it), renamed over `path` when the block succeeds, removed when it fails."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}-{os.urandom(3).hex()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
