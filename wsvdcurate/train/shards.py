"""`wsvdcurate export OUT --webdataset DIR`: the training pairs as WebDataset tar shards.

WebDataset's conventions: a shard is a plain tar whose members are named KEY.EXTENSION, the
members of one sample adjacent, the key free of dots. Per sample:

    KEY.jpg            the frame's left view, the run's own file (KEY.png when the run wrote PNG)
    KEY.next.jpg       the next kept frame of the shot (the pair's second image)
    KEY.disparity.npy  float32 (H, W), px at the working width, d = x_left - x_right
    KEY.valid.png      uint8 (H, W), 255 where the pixel passed the left-right check
    KEY.flow.npy       float32 (H, W, 2), only where the run wrote this pair's temporal flow
    KEY.json           provenance: video, source, shot, frames, split, files in OUT, EXR
                       attributes, recipe hash, tool and flow backend versions

KEY is `<video id>_<shot>_<frame>`. Shards are `wsvd-000000.tar`, ... (read them with
`webdataset.WebDataset("DIR/wsvd-{000000..000009}.tar")`); files are written under a temporary
name and renamed, and the same OUT exports to byte-identical shards.
"""

from __future__ import annotations

import io
import json
import os
import tarfile
from collections.abc import Iterator, Sequence
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np

from ..manifest import Manifest
from ..out import OutStore, open_out
from .clips import Clip, list_clips
from .splits import DEFAULT_RATIOS, DEFAULT_SALT

SHARD_PATTERN = "wsvd-{:06d}.tar"
SHARD_GLOB = "wsvd-[0-9][0-9][0-9][0-9][0-9][0-9].tar"
DEFAULT_SHARD_SIZE = 200  # samples: 1.1 MB each at 640 px (1.7 MB with flow), 220 MB a shard


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array, np.float32))
    return buffer.getvalue()


def _png(mask: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", np.where(mask, 255, 0).astype(np.uint8))
    if not ok:
        raise OSError("OpenCV could not encode the valid mask as PNG")
    return encoded.tobytes()


def _provenance(clip: Clip, out: OutStore, manifest: Manifest, attributes: dict[str, Any],
                valid: np.ndarray) -> dict[str, Any]:
    relative = {name: out.key_of(getattr(clip, name))
                for name in ("image", "next_image", "disparity")}
    return {
        "video": clip.video, "source": clip.source, "shot": clip.shot, "frame": clip.frame,
        "next_frame": clip.next_frame, "time": clip.time, "split": clip.split, **relative,
        "flow": out.key_of(clip.flow) if clip.flow else None,
        "valid_fraction": round(float(valid.mean()), 4),
        "exr": {k: v for k, v in attributes.items() if k.startswith("wsvd:")},
        "recipe_hash": manifest.recipe_hash, "tool_version": manifest.tool_version,
        "flow_backend": manifest.flow,
    }


def sample_members(clip: Clip, out: OutStore, manifest: Manifest) -> Iterator[tuple[str, bytes]]:
    """(extension, payload) of every member of one pair's sample, in a fixed order."""
    def key(path: Path) -> str:
        return out.key_of(path) or str(path)

    channels, attributes = out.read_exr(key(clip.disparity))
    valid = channels["valid"] > 0.5
    image_ext = PurePosixPath(str(clip.image)).suffix.lstrip(".")  # a Path, or a URL
    yield image_ext, out.read_bytes(key(clip.image))
    yield f"next.{image_ext}", out.read_bytes(key(clip.next_image))
    yield "disparity.npy", _npy(channels["disparity"])
    yield "valid.png", _png(valid)
    if clip.flow is not None:
        flow, _ = out.read_exr(key(clip.flow))
        yield "flow.npy", _npy(np.stack([flow["u"], flow["v"]], axis=-1))
    provenance = _provenance(clip, out, manifest, attributes, valid)
    yield "json", json.dumps(provenance, sort_keys=True, default=str).encode()


def _add(tar: tarfile.TarFile, name: str, payload: bytes) -> None:
    info = tarfile.TarInfo(name)  # fixed owner, mode and time: the same input, the same bytes
    info.size, info.mode, info.mtime = len(payload), 0o444, 0
    tar.addfile(info, io.BytesIO(payload))


class _Manifests(dict):
    """The manifests of the videos the shards hold, each read when a sample first needs its
    provenance (the listing came from the tables)."""

    def __init__(self, out: OutStore) -> None:
        super().__init__()
        self.out = out

    def __missing__(self, video_id: str) -> Manifest:
        self[video_id] = manifest = self.out.read_manifest(video_id)
        return manifest


def _write_shard(path: Path, clips: Sequence[Clip], out: OutStore,
                 manifests: dict[str, Manifest]) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with tarfile.open(tmp, "w", format=tarfile.USTAR_FORMAT) as tar:
        for clip in clips:
            key = f"{clip.video}_{clip.shot:04d}_{clip.frame:07d}"
            for extension, payload in sample_members(clip, out, manifests[clip.video]):
                _add(tar, f"{key}.{extension}", payload)
    os.replace(tmp, path)


def write_shards(out: OutStore | Path, directory: Path, shard_size: int = DEFAULT_SHARD_SIZE,
                 split: str | None = None, ratios: Sequence[float] = DEFAULT_RATIOS,
                 salt: str = DEFAULT_SALT) -> tuple[list[Path], int]:
    """Every training pair of OUT (or of one split) into tar shards of `shard_size` samples in
    `directory`; shards of an earlier export there that this one did not write are removed.
    Returns the shards and the number of samples."""
    if shard_size < 1:
        raise ValueError(f"shard_size must be at least 1, not {shard_size}")
    out = open_out(out).resolved()
    clips = list_clips(out, split, ratios, salt)
    manifests = _Manifests(out)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for number, start in enumerate(range(0, len(clips), shard_size)):
        path = directory / SHARD_PATTERN.format(number)
        _write_shard(path, clips[start:start + shard_size], out, manifests)
        written.append(path)
    for stale in set(directory.glob(SHARD_GLOB)) - set(written):
        stale.unlink()
    return written, len(clips)
