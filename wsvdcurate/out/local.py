"""OUT in a local folder: each key a file under it. A write goes to a temporary file in the same
folder and is renamed into place (text is fsynced first), so a killed run leaves only
temporaries, which the next run sweeps; the run's and the overrides' locks are file locks.
"""

from __future__ import annotations

import fcntl
import fnmatch
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .. import outputs
from .base import OutError, OutStore, RunLockedError
from .layout import (
    INDEX,
    MANIFESTS,
    OVERRIDES_LOCK,
    RUN_LOCK,
    STORAGE_CHECK,
    TEMPORARY,
    frame_place,
)


class LocalStore(OutStore):
    """OUT in a folder. It pickles to its root."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)

    def __reduce__(self) -> tuple[type[LocalStore], tuple[str]]:
        return LocalStore, (str(self.root),)

    def __str__(self) -> str:
        return str(self.root)

    # ------------------------------------------------------------ opening

    @classmethod
    def for_run(cls, root: Path | str) -> LocalStore:
        """The folder a run writes into: a new one, an empty one, or an OUT."""
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise OutError(f"--out {root} is a file, not a folder: pass a new folder, or the "
                           "--out of an earlier run to add to it")
        return cls(root)

    @classmethod
    def existing(cls, root: Path | str) -> LocalStore:
        """The folder of an OUT a run wrote, for the commands that read one."""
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

    @staticmethod
    def frame_owner(path: Path) -> tuple[LocalStore, str] | None:
        """The OUT and video id a kept frame's local file belongs to, from its place in the
        layout (frames/<id>/shot_NNNN/<file>); None for a file elsewhere."""
        place = frame_place(path)
        return None if place is None else (LocalStore(place[0]), place[1])

    def resolved(self) -> LocalStore:
        return LocalStore(self.root.resolve())

    def absolute(self) -> LocalStore:
        return LocalStore(self.root.absolute())

    # ------------------------------------------------------------ where a key is

    def url(self, key: str = "") -> str:
        return str(self.path(key))

    def location(self, key: str) -> Path:
        return self.path(key)

    def path(self, key: str = "") -> Path:
        return self.root / key if key else self.root

    def key_of(self, path: Path | str) -> str | None:
        try:
            return Path(path).resolve().relative_to(self.root.resolve()).as_posix()
        except ValueError:
            return None

    # ------------------------------------------------------------ reading

    def _exists(self, key: str) -> bool:
        return self.path(key).exists()

    def _is_file(self, key: str) -> bool:
        return self.path(key).is_file()

    def _read_bytes(self, key: str) -> bytes:
        return self.path(key).read_bytes()

    def read_text(self, key: str) -> str:
        return self.path(key).read_text(encoding="utf-8")

    def _modified_ns(self, key: str) -> int | None:
        try:
            return self.path(key).stat().st_mtime_ns
        except OSError:
            return None

    def _open(self, key: str) -> BinaryIO:
        return self.path(key).open("rb")

    def _read_exr(self, key: str) -> tuple[dict[str, np.ndarray], dict[str, object]]:
        return outputs.read_exr(self.path(key))

    def _read_image(self, key: str) -> np.ndarray | None:
        return outputs.read_image(self.path(key))

    def _read_range(self, key: str, offset: int, size: int) -> bytes:
        with self.path(key).open("rb") as handle:
            handle.seek(offset)
            return handle.read(size)

    def list(self, prefix: str, pattern: str = "*") -> list[str]:
        try:
            names = os.listdir(self.path(prefix))  # (100,000 manifests: 0.1 s, glob's 1.5)
        except (FileNotFoundError, NotADirectoryError):
            return []
        return sorted(f"{prefix}/{name}" for name in names if fnmatch.fnmatchcase(name, pattern))

    def modified(self, prefix: str, pattern: str = "*") -> dict[str, int]:
        folder = self.path(prefix)
        if not folder.is_dir():
            return {}
        found = {}
        for entry in os.scandir(folder):
            if fnmatch.fnmatchcase(entry.name, pattern):
                found[f"{prefix}/{entry.name}"] = entry.stat().st_mtime_ns
        return dict(sorted(found.items()))

    # ------------------------------------------------------------ writing (whole or absent)

    def write_text(self, key: str, text: str) -> None:
        atomic_write_text(self.path(key), text)

    def write_bytes(self, key: str, data: bytes) -> None:
        atomic_write_bytes(self.path(key), data)

    @contextmanager
    def writing(self, key: str) -> Iterator[Path]:
        with _replaced(self.path(key)) as tmp:
            yield tmp

    def put_exr(self, key: str, channels: Mapping[str, np.ndarray],
                attributes: Mapping[str, str | float | int], compression: str = "zip",
                pixel_type: str = "float") -> None:
        with _replaced(self.path(key)) as tmp:
            outputs.write_exr(tmp, channels, attributes, compression, pixel_type,
                              name=self.path(key))

    def put_image(self, key: str, rgb: np.ndarray) -> None:
        with _replaced(self.path(key)) as tmp:
            outputs.write_image(tmp, rgb, name=self.path(key))

    # ------------------------------------------------------------ removing

    def remove(self, key: str) -> None:
        self.path(key).unlink(missing_ok=True)

    def remove_tree(self, key: str) -> None:
        shutil.rmtree(self.path(key), ignore_errors=True)

    def sweep_temporaries(self) -> None:
        for tmp in self.root.rglob(TEMPORARY):
            tmp.unlink(missing_ok=True)

    # ------------------------------------------------------------ locks

    @contextmanager
    def run_lock(self) -> Iterator[None]:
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
        key = f"{STORAGE_CHECK}.tmp{os.getpid()}"
        try:
            self.write_bytes(key, b"")
            self.remove(key)
        except OSError as exc:
            return f"cannot write to {self.root}: {exc.strerror or exc}"
        return None


# ---------------------------------------------------------------- local files, whole or absent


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
