"""OUT on object storage: the store whose keys are objects under a URL (s3://bucket/prefix,
gs://..., memory://...), read and written through fsspec.

The layout, the done markers and the readers are `base.OutStore`'s; only the file-system calls
differ. Every object is put whole (`pipe_file`, all-or-nothing on S3: never a temporary and a
rename, which a store does as a copy and a delete), so there are no temporaries to sweep, and a
video's manifest is still put after everything it names. OpenImageIO and OpenCV write to a local
staging file whose bytes are then put. A failed put is tried again with a doubling pause
(`wsvdcurate.remote.retried`); what still fails raises OSError, which a unit reports as
`write_error`.
The run's lock is an object created with a conditional put (If-None-Match: *): of two runs, one
creates it and the other is refused. A stale lock (a killed run's) is taken over with a put
conditional on the version that was judged stale (S3's If-Match), so of two runs taking it over
at once one wins; and the holder's refreshes are conditional on its own last version, so a run
whose lock another took over stops.
"""

from __future__ import annotations

import _thread
import fnmatch
import json
import logging
import os
import posixpath
import socket
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .. import outputs
from ..remote import (
    READ_BLOCK,
    StorageError,
    connect_problem,
    endpoint,
    filesystem,
    modified_ns,
    retried,
)
from .base import OutError, OutStore, RunLockedError, decode_exr, decode_image
from .layout import MANIFESTS, OVERRIDES_LOCK, RUN_LOCK

log = logging.getLogger("wsvdcurate")
INDEX_BLOCK = 1 << 16  # a shard's headers are read in blocks this small
LOCK_REFRESH_S = 30.0  # the run's lock object is put again this often while it runs ...
LOCK_STALE_S = 300.0   # ... and one not refreshed for this long is a killed run's
LOCK_WAIT_S = 30.0   # the overrides lock: how long a writer waits for another to finish
LOCK_POLL_S = 0.1


class ObjectStore(OutStore):
    """OUT under a URL. It pickles to its URL and storage options, so units carry it to workers
    (the options may hold credentials: they are never written anywhere)."""

    def __init__(self, url: str, options: Mapping[str, Any] | None = None) -> None:
        self.address = url.rstrip("/")
        self.options = dict(options or {})
        self.fs, base = filesystem(self.address, self.options)
        self.base = base.rstrip("/")

    def __reduce__(self) -> tuple[type[ObjectStore], tuple[str, dict[str, Any]]]:
        return ObjectStore, (self.address, self.options)

    def __str__(self) -> str:
        return self.address

    # ------------------------------------------------------------ opening

    @classmethod
    def for_run(cls, root: Path | str, options: Mapping[str, Any] | None = None) -> ObjectStore:
        store = cls(str(root), options)
        store.check_reachable()
        if store.fs.isfile(store.base):
            raise OutError(f"--out {store.address} is an object, not a prefix: pass a new "
                           "prefix, or the --out of an earlier run to add to it")
        return store

    @classmethod
    def existing(cls, root: Path | str, options: Mapping[str, Any] | None = None
                 ) -> ObjectStore:
        store = cls(str(root), options)
        store.check_reachable()
        if not store.is_out():
            raise OutError(f"{store.address} is not a wsvdcurate output (it has no "
                           f"{MANIFESTS}/ or index.json): pass the URL given to "
                           "`wsvdcurate run --out`")
        return store

    def check_reachable(self) -> None:
        """StorageError naming the endpoint where the store cannot be reached or its bucket does
        not exist (a run checks before it starts; a refused connection is known at once, not
        after the client's retries)."""
        if "memory" in self.fs.protocol:
            return
        where = endpoint(self.fs)
        check = ("check the endpoint (AWS_ENDPOINT_URL, or endpoint_url in --storage-options), "
                 "the network and the credentials")
        problem = connect_problem(self.fs)
        if problem is not None:
            raise StorageError(f"cannot reach the store of {self.address} at {where} "
                               f"({problem}): {check}")
        bucket = self.base.lstrip("/").split("/", 1)[0]
        try:
            self.fs.ls(bucket, detail=False)
        except FileNotFoundError:
            raise StorageError(f"{self.address}: bucket {bucket!r} does not exist at {where}: "
                               "create it, or check the URL") from None
        except Exception as exc:  # botocore's errors are not all OSErrors
            raise StorageError(f"cannot use the store of {self.address} at {where} "
                               f"({type(exc).__name__}): {check}") from None

    def resolved(self) -> ObjectStore:
        return self

    def absolute(self) -> ObjectStore:
        return self

    # ------------------------------------------------------------ layout

    def _full(self, key: str) -> str:
        return f"{self.base}/{key}" if key else self.base

    def url(self, key: str = "") -> str:
        return f"{self.address}/{key}" if key else self.address

    def path(self, key: str = "") -> Path:
        raise OutError(f"{self.url(key)} is on a store, not a local file: this needs a local "
                       "--out")

    def location(self, key: str) -> str:
        return self.url(key)

    def key_of(self, path: Path | str) -> str | None:
        text = str(path)
        prefix = self.address + "/"
        return text[len(prefix):] if text.startswith(prefix) else None

    # ------------------------------------------------------------ reading

    def _exists(self, key: str) -> bool:
        return self.fs.exists(self._full(key))

    def _is_file(self, key: str) -> bool:
        return self.fs.isfile(self._full(key))

    def _read_bytes(self, key: str) -> bytes:
        return self.fs.cat_file(self._full(key))

    def _modified_ns(self, key: str) -> int | None:
        try:
            return modified_ns(self.fs.info(self._full(key)))
        except (OSError, NotImplementedError):
            return None

    def list(self, prefix: str, pattern: str = "*") -> list[str]:
        try:
            entries = self.fs.ls(self._full(prefix), detail=False)
        except (FileNotFoundError, NotADirectoryError):
            return []
        names = {posixpath.basename(str(e).rstrip("/")) for e in entries}
        return sorted(f"{prefix}/{name}" for name in names
                      if name and fnmatch.fnmatchcase(name, pattern))

    def _open(self, key: str) -> BinaryIO:
        return self.fs.open(self._full(key), "rb", block_size=READ_BLOCK, cache_type="readahead")

    def modified(self, prefix: str, pattern: str = "*") -> dict[str, int]:
        try:
            entries = self.fs.ls(self._full(prefix), detail=True)
        except (FileNotFoundError, NotADirectoryError):
            return {}
        found = {}
        for entry in entries:
            name = posixpath.basename(str(entry["name"]).rstrip("/"))
            if entry.get("type") == "file" and fnmatch.fnmatchcase(name, pattern):
                found[f"{prefix}/{name}"] = modified_ns(entry)
        return dict(sorted(found.items()))

    def _open_for_index(self, shard: str) -> BinaryIO:
        # Small blocks: the headers are read, the members' data between them skipped.
        return self.fs.open(self._full(shard), "rb", block_size=INDEX_BLOCK,
                            cache_type="readahead")

    def _read_range(self, key: str, offset: int, size: int) -> bytes:
        return self.fs.cat_file(self._full(key), start=offset, end=offset + size)

    def _read_exr(self, key: str) -> tuple[dict[str, np.ndarray], dict[str, object]]:
        return decode_exr(self._read_bytes(key))

    def _read_image(self, key: str) -> np.ndarray | None:
        try:
            data = self._read_bytes(key)
        except OSError:
            return None
        return decode_image(data)

    # ------------------------------------------------------------ writing (whole objects)

    def _put(self, key: str, data: bytes) -> None:
        retried(lambda: self.fs.pipe_file(self._full(key), data), f"writing {self.url(key)}")

    def write_text(self, key: str, text: str) -> None:
        self._put(key, text.encode("utf-8"))

    def write_bytes(self, key: str, data: bytes) -> None:
        self._put(key, bytes(data))

    @contextmanager
    def writing(self, key: str) -> Iterator[Path]:
        with _staged(key) as local:
            yield local
            self._put(key, local.read_bytes())

    def put_exr(self, key: str, channels: Mapping[str, np.ndarray],
                attributes: Mapping[str, str | float | int], compression: str = "zip",
                pixel_type: str = "float") -> None:
        with _staged(key) as local:
            outputs.write_exr(local, channels, attributes, compression, pixel_type,
                              name=self.url(key))
            self._put(key, local.read_bytes())

    def put_image(self, key: str, rgb: np.ndarray) -> None:
        with _staged(key) as local:
            outputs.write_image(local, rgb, name=self.url(key))
            self._put(key, local.read_bytes())

    # ------------------------------------------------------------ removing

    def remove(self, key: str) -> None:
        with suppress(FileNotFoundError):
            self.fs.rm_file(self._full(key))

    def remove_tree(self, key: str) -> None:
        with suppress(FileNotFoundError):
            self.fs.rm(self._full(key), recursive=True)

    def sweep_temporaries(self) -> None:
        """Nothing to sweep: an object is put whole or not at all."""

    # ------------------------------------------------------------ locks

    @contextmanager
    def run_lock(self) -> Iterator[None]:
        """Refuse a second run on the same OUT: the lock object is created only where it does
        not exist (a conditional put), and removed when the run ends (unless another run took
        it over)."""
        if not self._create_lock(RUN_LOCK):
            holder = self._lock_holder(RUN_LOCK)
            raise RunLockedError(
                f"{self.address} is in use by another wsvdcurate run ({holder}); wait for it "
                f"to finish or pass a different --out (a run killed elsewhere leaves "
                f"{self.url(RUN_LOCK)}: it is taken over once not refreshed for "
                f"{LOCK_STALE_S / 60:g} min, or remove it)")
        stop, lost = threading.Event(), threading.Event()
        refresher = threading.Thread(target=self._keep_fresh, args=(RUN_LOCK, stop, lost),
                                     name="wsvd-lock", daemon=True)
        refresher.start()
        try:
            yield
        finally:
            stop.set()
            refresher.join()
            if not lost.is_set():
                self.remove(RUN_LOCK)

    def _keep_fresh(self, key: str, stop: threading.Event, lost: threading.Event) -> None:
        """Put the held lock again every LOCK_REFRESH_S: its modification time says the run is
        alive (a lock left unrefreshed for LOCK_STALE_S is a killed run's). Each put is
        conditional on the version the last one left; where another run has put its own since
        (it took the lock over), this run is stopped as Ctrl-C stops it, keeping what finished."""
        version = self._version(key)
        while not stop.wait(LOCK_REFRESH_S):
            try:
                if self._versioned(version):
                    version = self._put_if(key, self._holder().encode(), version)
                else:  # no version to hold it to: put as it is
                    self.fs.pipe_file(self._full(key), self._holder().encode())
            except LockLost:
                lost.set()
                log.error("%s: another run took this run's lock over (%s); this run stops, "
                          "keeping what finished", self.url(key), self._lock_holder(key))
                stop_run()
                return
            except Exception:  # a missed refresh: the next one, or the run's end
                continue

    @contextmanager
    def overrides_lock(self) -> Iterator[None]:
        deadline = time.monotonic() + LOCK_WAIT_S
        while not self._create_lock(OVERRIDES_LOCK):
            if time.monotonic() > deadline:  # a writer that died holding it
                self.remove(OVERRIDES_LOCK)
            time.sleep(LOCK_POLL_S)
        try:
            yield
        finally:
            self.remove(OVERRIDES_LOCK)

    def _create_lock(self, key: str) -> bool:
        """Whether this process holds the lock object now (False: another does). It creates it
        where there is none; a stale one (`_stale_version`) it puts its own over, on the
        condition that it is still the version judged stale: of several takeovers of one
        stale lock, one wins."""
        holder = self._holder().encode()
        try:
            retried(lambda: self.fs.pipe_file(self._full(key), holder, mode="create"),
                    f"creating {self.url(key)}")
            return True
        except FileExistsError:
            pass
        stale = self._stale_version(key)
        if stale is None:
            return False
        try:
            self._put_if(key, holder, stale)
        except (LockLost, FileNotFoundError):
            return False
        return True

    def _put_if(self, key: str, data: bytes, version: str | None) -> str | None:
        """Put `data` at key only if the object there is still `version` (its ETag; S3's
        If-Match), else raise LockLost; the version put, as the store's answer gives it (read
        after the put, another run's put in between would pass for this one's). A store
        without conditional puts on a version (memory://, or no version known) removes the
        object and creates it again: there two runs taking over one stale lock at the same
        moment can both win."""
        path = self._full(key)
        if not self._versioned(version):
            self.fs.rm_file(path)
            try:
                self.fs.pipe_file(path, data, mode="create")
            except FileExistsError:
                raise LockLost(key) from None
            return None
        try:
            answer = self.fs.pipe_file(path, data, IfMatch=version)
        except FileNotFoundError:
            raise LockLost(key) from None
        except OSError as exc:
            if _precondition_failed(exc):
                raise LockLost(key) from None
            raise
        return answer.get("ETag") if isinstance(answer, dict) else None

    def _versioned(self, version: str | None) -> bool:
        """Whether a put can be made conditional on `version` here (S3's If-Match)."""
        return bool(version) and "s3" in _protocols(self.fs)

    def _version(self, key: str) -> str | None:
        """The object's version (its ETag), None where the store gives none."""
        try:
            return self.fs.info(self._full(key), refresh=True).get("ETag")
        except (OSError, NotImplementedError, TypeError):
            return None

    def _holder(self) -> str:
        since = self.__dict__.setdefault(
            "_since", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        return json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": since})

    def _lock_holder(self, key: str) -> str:
        data = self.read_json(key, {})
        if not isinstance(data, dict) or "pid" not in data:
            return "another process"
        return f"pid {data['pid']} on {data.get('host', '?')} since {data.get('since', '?')}"

    def _stale_version(self, key: str) -> str | None:
        """The version (ETag, or "" where the store gives none) of the lock object if it is
        stale, else None: its process, on this machine, is gone; it was not refreshed for
        LOCK_STALE_S (a run killed on another machine); or it is not one a store's run writes (a
        local OUT's lock file, copied up with the rest)."""
        try:
            info = self.fs.info(self._full(key), refresh=True)
        except FileNotFoundError:
            return None
        version = info.get("ETag") or ""
        if time.time() - modified_ns(info) / 1e9 > LOCK_STALE_S:
            return version
        data = self.read_json(key, None)
        if not isinstance(data, dict) or "pid" not in data or "host" not in data:
            return version
        if data["host"] != socket.gethostname():
            return None
        try:
            os.kill(int(data["pid"]), 0)
        except ProcessLookupError:
            return version
        except (OSError, KeyError, TypeError, ValueError):
            return None
        return None

    def storage_problem(self) -> str | None:
        key = f"cache/.storage-check.{socket.gethostname()}.{os.getpid()}"
        try:
            self.write_bytes(key, b"")
            self.remove(key)
        except Exception as exc:
            return f"cannot write to {self.address} at {endpoint(self.fs)}: {exc}"
        return None


def stop_run() -> None:
    """Stop the run in this process as Ctrl-C does (a KeyboardInterrupt in the main thread, where
    `wsvdcurate run` runs): it keeps what finished."""
    _thread.interrupt_main()


class LockLost(Exception):
    """The lock object is not the version this process put or judged stale: another run's."""


def _protocols(fs: Any) -> tuple[str, ...]:
    protocol = fs.protocol
    return (protocol,) if isinstance(protocol, str) else tuple(protocol)


def _precondition_failed(exc: BaseException) -> bool:
    """Whether a store's error is a refused condition (S3's 412 PreconditionFailed), which s3fs
    raises as an OSError with the client's error as its cause."""
    cause = exc.__cause__ or exc.__context__
    code = getattr(cause, "response", {}).get("Error", {}).get("Code")
    return code in ("PreconditionFailed", "412") or "pre-condition" in str(exc).lower()


@contextmanager
def _staged(key: str) -> Iterator[Path]:
    """A local file for a library that writes only paths, its extension the key's (OpenEXR and
    OpenCV pick the format from it); removed once its bytes are put."""
    with tempfile.TemporaryDirectory(prefix="wsvd-stage-") as folder:
        yield Path(folder) / f"object{posixpath.splitext(key)[1]}"
