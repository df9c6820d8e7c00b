"""Kept frames packed in shards (recipe `[output] frames = "shards"`): each chunk of an accepted
shot's kept frames is one tar, in the WebDataset layout, instead of two or three files a frame.

    frames/<id>/shot_NNNN/SSSSSSS_EEEEEEE.tar     the chunk's frames [S, E) (`layout.shard_key`)
        NNNNNNN.exr  NNNNNNN.jpg  NNNNNNN.json      a kept frame's disparity, left view and entry
        NNNNNNN.flow.exr                            its temporal flow, with `write_flow`

A manifest names a member as `<shard key>#<member>`: a kept frame's `image` is for example
`frames/<id>/shot_0002/0000096_0000128.tar#0000101.jpg`. Every store reads such a key as it
reads a file's (`base.OutStore`: read_bytes, read_exr, read_image, is_file, modified_ns), so
every reader takes both layouts. The tar is written whole once its chunk is done, before the
chunk's cache entry: a killed chunk leaves no shard. Members have a fixed owner, mode and time:
the same frames, the same bytes.
"""

from __future__ import annotations

import io
import json
import posixpath
import tarfile
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .. import outputs
from ..manifest import Frame
from .base import OutStore
from .layout import member_key, member_name, split_member


def pack(members: Iterable[tuple[str, bytes]]) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for name, payload in members:
            info = tarfile.TarInfo(name)
            info.size, info.mode, info.mtime = len(payload), 0o644, 0
            tar.addfile(info, io.BytesIO(payload))
    return buffer.getvalue()


class ShardWriter:
    """Where a chunk's frames go in the shards layout: each put is staged in a local folder, and
    `close` puts the tar (with each frame's JSON entry) into OUT. Its put methods are the
    store's, so the chunk writes frames the same way in both layouts."""

    def __init__(self, store: OutStore, shard: str) -> None:
        self.store, self.shard = store, shard
        self._folder = tempfile.TemporaryDirectory(prefix="wsvd-shard-")
        self._staged: dict[str, Path] = {}

    def key(self, frame: int, suffix: str) -> str:
        return member_key(self.shard, member_name(frame, suffix))

    def _local(self, key: str) -> Path:
        name = split_member(key)[1] or posixpath.basename(key)
        path = Path(self._folder.name) / name  # its extension picks the format
        self._staged[name] = path
        return path

    def put_exr(self, key: str, channels: Mapping[str, np.ndarray],
                attributes: Mapping[str, str | float | int], compression: str = "zip",
                pixel_type: str = "float") -> None:
        outputs.write_exr(self._local(key), channels, attributes, compression, pixel_type,
                          name=key)

    def put_image(self, key: str, rgb: np.ndarray) -> None:
        outputs.write_image(self._local(key), rgb, name=key)

    def close(self, frames: list[Frame], entry: Mapping[str, Any]) -> None:
        """The tar of every staged member and each frame's JSON (`entry` and the frame's
        fields but its paths), in frame order, put whole; nothing when no frame was kept."""
        try:
            if frames:
                self.store.write_bytes(self.shard, pack(self._members(frames, entry)))
        finally:
            self._folder.cleanup()

    def discard(self) -> None:
        self._folder.cleanup()

    def _members(self, frames: list[Frame], entry: Mapping[str, Any]
                 ) -> Iterable[tuple[str, bytes]]:
        for frame in frames:
            names = [split_member(k)[1] for k in (frame.disparity, frame.image, frame.flow) if k]
            for name in names:
                yield name, self._staged[name].read_bytes()
            fields = frame.model_dump(mode="json", exclude={"image", "disparity", "flow"})
            yield member_name(frame.frame, "json"), json.dumps(
                {**entry, **fields}, sort_keys=True).encode()
