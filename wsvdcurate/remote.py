"""Files on object storage (s3://, gs://, az://, memory://), through fsspec: which arguments are
URLs, their filesystems, endpoints and retries, and the input videos that live on a store
(`StoreFile`, found under a prefix by `find_videos`, copied to a scratch folder once per
machine). OUT on a store is `out.remote.ObjectStore`, which uses the same URLs and retries.

Credentials and endpoints come from where each filesystem looks by itself (AWS_* variables and
profiles, AWS_ENDPOINT_URL, GOOGLE_APPLICATION_CREDENTIALS, ...) and from `--storage-options`,
a JSON object handed to the filesystem as keyword arguments. They travel with a store or a
`StoreFile` to the workers that need them (pickled in memory), and are never written into OUT,
a manifest, a log line or an error message: those name a URL and the endpoint only.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import posixpath
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Mapping
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlsplit

import fsspec

LOCAL_PROTOCOLS = frozenset(["file", "local"])
# Which fsspec package reads which URL scheme, for the message when it is not installed.
EXTRAS = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs",
          "abfs": "adlfs", "abfss": "adlfs"}
# A ranged read asks for at least this much: PyAV reads 32 KiB at a time, and a request per
# read is slow; a block of 50 MiB (s3fs's default) reads a short clip whole at every seek.
READ_BLOCK = 1 << 20
# An input object is copied whole to this machine's scratch folder (once, however many units
# open it) up to this size, and the copies kept there up to the budget (half the free disk at
# most): seeks then cost no request. A larger object is read with ranged requests.
SCRATCH_FOLDER = "wsvd-scratch"
SCRATCH_MAX_OBJECT = 8 << 30
SCRATCH_BUDGET = 64 << 30
COPY_BLOCK = 8 << 20
CONNECT_TIMEOUT_S = 3.0  # the check that a store's endpoint answers, before a run starts
WRITE_ATTEMPTS = 5      # a whole-object put, tried again after a failure ...
WRITE_BACKOFF_S = 0.5   # ... this long after the first, doubling
T = TypeVar("T")


class StorageError(OSError):
    """A store that cannot be used as given; the message names the URL or endpoint, and what to
    check, never a credential."""


def is_url(value: object) -> bool:
    """Whether a command-line argument names an object on a store (a scheme fsspec knows, not a
    local file and not a web page, which `fetch` downloads)."""
    text = str(value)
    if "://" not in text:
        return False
    scheme = text.split("://", 1)[0].lower()
    return scheme not in LOCAL_PROTOCOLS | {"http", "https"} and (
        scheme in fsspec.available_protocols() or scheme in EXTRAS)


def parse_options(text: str | None) -> dict[str, Any]:
    """`--storage-options JSON`: a JSON object, its keys the filesystem's keyword arguments."""
    if not text:
        return {}
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"--storage-options is not JSON ({exc.msg} at character {exc.pos}): "
                         "pass an object such as '{\"anon\": true}'") from None
    if not isinstance(value, dict):
        raise ValueError("--storage-options must be a JSON object, such as "
                         "'{\"endpoint_url\": \"http://127.0.0.1:9000\"}'")
    return value


def filesystem(url: str, options: Mapping[str, Any] | None = None
               ) -> tuple[fsspec.AbstractFileSystem, str]:
    """The filesystem of a URL and the path in it. Listings are not cached: other processes
    (the workers) write under the same prefixes."""
    kwargs = dict(options or {})
    scheme = url.split("://", 1)[0].lower()
    if scheme != "memory":
        kwargs.setdefault("use_listings_cache", False)
    try:
        return fsspec.core.url_to_fs(url, **kwargs)
    except ImportError as exc:
        package = EXTRAS.get(scheme, f"the fsspec package for {scheme}://")
        raise StorageError(f"{scheme}:// needs {package}: pip install {package} (or the "
                           "wsvdcurate extra that has it)") from exc


def endpoint(fs: fsspec.AbstractFileSystem) -> str:
    """Where a filesystem sends its requests, for messages (no credential is in it)."""
    client = getattr(fs, "client_kwargs", None) or {}
    protocol = fs.protocol if isinstance(fs.protocol, str) else fs.protocol[0]
    url = None
    if protocol in ("s3", "s3a"):
        url = (client.get("endpoint_url") or getattr(fs, "endpoint_url", None)
               or os.environ.get("AWS_ENDPOINT_URL"))
    return url or f"the {protocol}:// service's default endpoint"


def connect_problem(fs: fsspec.AbstractFileSystem) -> str | None:
    """Why a TCP connection to the filesystem's own endpoint fails, if one is set and it does
    (a stopped server, a wrong port): said in CONNECT_TIMEOUT_S, before the client retries."""
    url = endpoint(fs)
    if not url.startswith(("http://", "https://")):
        return None
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme == "https" else 80)
    try:
        socket.create_connection((parts.hostname, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None


def retried(action: Callable[[], T], what: str, attempts: int | None = None,
            backoff_s: float | None = None) -> T:
    """`action()`, tried again with a doubling pause after a failure other than a missing file or
    a refused precondition (which a retry will not change): the store's client retries a few
    errors itself (S3's SlowDown), not a server that stopped or answered 500 several times."""
    attempts = WRITE_ATTEMPTS if attempts is None else attempts
    backoff_s = WRITE_BACKOFF_S if backoff_s is None else backoff_s
    for attempt in range(attempts):
        try:
            return action()
        except (FileNotFoundError, FileExistsError, PermissionError):
            raise
        except Exception as exc:
            if attempt == attempts - 1:
                raise OSError(f"{what} failed {attempts} times: {type(exc).__name__}: "
                              f"{_short(exc)}") from exc
            time.sleep(backoff_s * 2 ** attempt)
    raise AssertionError("unreachable")


def modified_ns(info: Mapping[str, Any]) -> int:
    """An object's modification time (ns) from its info or a listing's entry, whatever the
    filesystem calls it (S3: LastModified, memory: created, local: mtime)."""
    value = info.get("LastModified") or info.get("mtime") or info.get("created") or 0
    if hasattr(value, "timestamp"):
        return int(value.timestamp() * 1e9)
    return int(float(value) * 1e9)


def _short(exc: BaseException) -> str:
    return str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__


@dataclass(frozen=True)
class StoreStat:
    """A stored object's size and version, in the fields the hash cache reads from os.stat."""
    st_size: int
    st_mtime_ns: int
    st_ino: int  # a number from the object's ETag (the same object, the same number)


@dataclass(frozen=True, eq=False)
class StoreFile:
    """An input video on a store, where a local one is a Path: a URL, opened with ranged reads.
    It pickles to its URL and options, so units carry it to workers."""
    url: str
    options: Mapping[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        return self.url

    def __repr__(self) -> str:
        return f"StoreFile({self.url!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, StoreFile) and other.url == self.url

    def __hash__(self) -> int:
        return hash(self.url)

    @property
    def name(self) -> str:
        return posixpath.basename(self.url.rstrip("/"))

    @property
    def suffix(self) -> str:
        return posixpath.splitext(self.name)[1]

    @property
    def stem(self) -> str:
        return posixpath.splitext(self.name)[0]

    def _fs(self) -> tuple[fsspec.AbstractFileSystem, str]:
        return filesystem(self.url, self.options)

    def resolve(self) -> StoreFile:
        return self

    def stat(self) -> StoreStat:
        fs, path = self._fs()
        info = fs.info(path)
        if info.get("type") == "directory":
            raise IsADirectoryError(f"{self.url} is a prefix, not an object")
        tag = str(info.get("ETag") or info.get("etag") or info.get("md5") or "").strip('"')
        return StoreStat(int(info["size"]), modified_ns(info),
                         int(tag[:15], 16) if _is_hex(tag) else 0)

    def exists(self) -> bool:
        fs, path = self._fs()
        return fs.exists(path)

    def is_file(self) -> bool:
        fs, path = self._fs()
        return fs.isfile(path)

    def open(self, mode: str = "rb") -> Any:
        """The object as a seekable file whose reads are ranged requests of READ_BLOCK bytes
        or more, read ahead of where the reader is."""
        fs, path = self._fs()
        return fs.open(path, mode, block_size=READ_BLOCK, cache_type="readahead")


def scratch_copy(video: StoreFile) -> Path | None:
    """A local copy of an input object in this machine's scratch folder (under the temporary
    folder, shared by the run's processes on it), made by one whole read the first time and
    reused by every later open: the hash, the decode pass and each seek of its checks and
    chunks then read the object once between them. None where the object is larger than
    SCRATCH_MAX_OBJECT or the copies would pass SCRATCH_BUDGET (the least recently used are
    removed first) or free space: it is then read with ranged requests."""
    try:
        stat = video.stat()
    except Exception:  # the open that follows reports it
        return None
    path = _scratch_path(video, stat)
    folder = path.parent
    if path.exists():
        os.utime(path)  # recently used
        return path
    if stat.st_size > SCRATCH_MAX_OBJECT:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f".{path.name}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one download of an object per machine
        if path.exists():
            return path
        if not _make_room(folder, stat.st_size):
            return None
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
        try:
            with video.open("rb") as source, open(tmp, "wb") as target:
                shutil.copyfileobj(source, target, COPY_BLOCK)
            os.replace(tmp, path)
        except Exception:
            tmp.unlink(missing_ok=True)
            return None
    return path


def drop_scratch_copy(video: StoreFile) -> None:
    """Remove an input's scratch copy on this machine (its video is done)."""
    with suppress(Exception):
        path = _scratch_path(video, video.stat())
        path.unlink(missing_ok=True)
        path.with_name(f".{path.name}.lock").unlink(missing_ok=True)


def _scratch_path(video: StoreFile, stat: StoreStat) -> Path:
    stamp = f"{video.url}|{stat.st_size}|{stat.st_mtime_ns}|{stat.st_ino}"
    name = hashlib.sha256(stamp.encode()).hexdigest()[:32] + video.suffix.lower()
    return Path(tempfile.gettempdir()) / SCRATCH_FOLDER / name


def _make_room(folder: Path, size: int) -> bool:
    """Whether `size` more bytes fit the budget and the disk, after removing the least recently
    used copies as needed."""
    copies = sorted((p for p in folder.iterdir() if not p.name.startswith(".")),
                    key=lambda p: p.stat().st_mtime)
    used = sum(p.stat().st_size for p in copies)
    budget = min(SCRATCH_BUDGET, (shutil.disk_usage(folder).free + used) // 2)
    while copies and used + size > budget:
        oldest = copies.pop(0)
        used -= oldest.stat().st_size
        oldest.unlink(missing_ok=True)
    return used + size <= budget


def _is_hex(text: str) -> bool:
    return bool(text[:15]) and all(c in "0123456789abcdefABCDEF" for c in text[:15])


def video_source(path: str, options: Mapping[str, Any] | None = None) -> Any:
    """A video as a manifest names it (`video.path`): a local Path, or a StoreFile for a URL."""
    return StoreFile(path, dict(options or {})) if is_url(path) else Path(path)


def find_videos(url: str, options: Mapping[str, Any], extensions: frozenset[str]
                ) -> list[StoreFile]:
    """An object URL as given, or every object under a prefix (recursively) whose extension is a
    video's, skipping hidden names; StorageError for a bucket or prefix that does not exist."""
    fs, path = filesystem(url, options)
    try:
        if fs.isfile(path):
            return [StoreFile(url, dict(options))]
        found = sorted(fs.find(path))
    except FileNotFoundError as exc:
        raise StorageError(f"{url} does not exist (no such bucket or prefix): check the "
                           "URL") from exc
    base = path.rstrip("/")
    videos = []
    for key in found:
        relative = key[len(base):].lstrip("/")
        hidden = any(part.startswith(".") for part in relative.split("/"))
        if not hidden and posixpath.splitext(key)[1].lower() in extensions:
            videos.append(StoreFile(fs.unstrip_protocol(key), dict(options)))
    return videos
