"""`wsvdcurate export OUT --webdataset DIR`: shards read back with the webdataset package."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import webdataset as wds
from conftest import run_cli

from wsvdcurate.outputs import read_exr
from wsvdcurate.train import WSVDDataset

pytestmark = pytest.mark.slow


def _export(out: Path, directory: Path, *options: str) -> str:
    code, output = run_cli("export", str(out), "--webdataset", str(directory), *options)
    assert code == 0, output
    return output


def test_shards_read_back_with_webdataset_hold_every_pair(train_out, tmp_path):
    pairs = WSVDDataset(train_out).clips
    output = _export(train_out, tmp_path / "shards", "--shard-size", "16")
    shards = sorted((tmp_path / "shards").glob("*.tar"))
    assert len(shards) == -(-len(pairs) // 16) and f"wrote {len(pairs)} samples" in output
    pattern = str(tmp_path / "shards" / f"wsvd-{{000000..{len(shards) - 1:06d}}}.tar")
    assert pattern in output
    samples = list(wds.WebDataset(pattern, shardshuffle=False).decode("rgb8"))
    assert [(s["json"]["video"], s["json"]["frame"]) for s in samples] == [
        (c.video, c.frame) for c in pairs]
    for sample, clip in zip(samples, pairs, strict=True):
        assert sample["__key__"] == f"{clip.video}_{clip.shot:04d}_{clip.frame:07d}"
        assert sample["json"]["next_frame"] == clip.next_frame
        assert sample["jpg"].shape == sample["next.jpg"].shape == (360, 640, 3)
        assert ("flow.npy" in sample) == (clip.flow is not None)
    # A pair with written flow: every member checked against the run's files.
    sample, clip = next((s, c) for s, c in zip(samples, pairs, strict=True) if c.flow)
    channels, _ = read_exr(clip.disparity)
    assert np.array_equal(sample["disparity.npy"], channels["disparity"])
    assert np.array_equal(sample["valid.png"][..., 0] > 127, channels["valid"] > 0.5)
    assert np.array_equal(sample["next.jpg"],
                          cv2.cvtColor(cv2.imread(str(clip.next_image)), cv2.COLOR_BGR2RGB))
    flow, _ = read_exr(clip.flow)
    assert np.array_equal(sample["flow.npy"][..., 1], flow["v"])
    provenance = sample["json"]
    assert provenance["exr"]["wsvd:video"] == clip.video and provenance["recipe_hash"]
    assert (train_out / provenance["disparity"]).is_file() and provenance["split"] == clip.split


def test_export_again_is_identical_drops_stale_shards_and_honours_splits(train_out, tmp_path):
    directory = tmp_path / "shards"
    _export(train_out, directory, "--shard-size", "8")
    first = {p.name: p.read_bytes() for p in directory.glob("*.tar")}
    _export(train_out, directory, "--shard-size", "8")
    assert {p.name: p.read_bytes() for p in directory.glob("*.tar")} == first
    _export(train_out, directory, "--shard-size", "1000")
    assert [p.name for p in directory.glob("*.tar")] == ["wsvd-000000.tar"]
    for split in ("train", "val", "test"):
        expected = len(WSVDDataset(train_out, split=split))
        output = _export(train_out, tmp_path / split, "--split", split)
        shards = sorted(str(p) for p in (tmp_path / split).glob("*.tar"))
        samples = list(wds.WebDataset(shards, shardshuffle=False)) if shards else []
        assert len(samples) == expected, output
        assert all(json.loads(s["json"])["split"] == split for s in samples)
