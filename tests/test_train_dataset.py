"""WSVDDataset, splits by video and the one-clip-per-video sampler, over real runs' output."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from collections import Counter
from itertools import pairwise
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import run_cli

from wsvdcurate.outputs import read_exr
from wsvdcurate.train import SPLITS, VideoSampler, WSVDDataset, split_of


def _listed(out: Path) -> list[dict]:
    """What `wsvdcurate frames` lists: every kept frame."""
    code, output = run_cli("frames", str(out))
    assert code == 0, output
    return [json.loads(line) for line in output.splitlines()]


def _warp(image: torch.Tensor, flow: torch.Tensor) -> np.ndarray:
    """image sampled at p + flow(p): what the flow says the first frame looks like."""
    h, w = flow.shape[1:]
    grid_x, grid_y = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    rgb = image.permute(1, 2, 0).numpy()
    return cv2.remap(rgb, grid_x + flow[0].numpy(), grid_y + flow[1].numpy(), cv2.INTER_LINEAR)


@pytest.mark.slow
def test_one_item_per_kept_frame_with_a_next_kept_frame_in_its_shot(train_out):
    data = WSVDDataset(train_out)
    rows = _listed(train_out)
    shots = Counter((r["video"], r["shot"]) for r in rows)
    assert len(shots) == 3 and len(data) == sum(n - 1 for n in shots.values())
    following = {(a["video"], a["frame"]): b["frame"] for a, b in pairwise(rows)
                 if (a["video"], a["shot"]) == (b["video"], b["shot"])}
    assert {(c.video, c.frame): c.next_frame for c in data.clips} == following

    item = data[5]
    row = next(r for r in rows if (r["video"], r["frame"]) == (item["video"], item["frame"]))
    assert item["image"].shape == item["next_image"].shape == (3, 360, 640)
    assert item["image"].dtype == torch.float32
    assert 0 <= item["image"].min() < item["image"].max() <= 1
    jpeg = cv2.cvtColor(cv2.imread(str(train_out / row["image"])), cv2.COLOR_BGR2RGB)
    assert np.array_equal((item["image"].permute(1, 2, 0) * 255).round().byte().numpy(), jpeg)
    channels, _ = read_exr(train_out / row["disparity"])
    assert item["disparity"].shape == (1, 360, 640) and item["valid"].dtype == torch.bool
    assert np.array_equal(item["disparity"][0].numpy(), channels["disparity"])
    assert item["valid"].float().mean().item() == pytest.approx(row["valid_fraction"], abs=1e-4)


@pytest.mark.slow
def test_flow_is_read_where_the_run_wrote_it_and_computed_where_not(train_out):
    data = WSVDDataset(train_out)
    written = {r["video"] for r in _listed(train_out) if r["flow"]}
    assert len(written) == 1
    sources = {(c.video in written, data[i]["flow_source"]) for i, c in enumerate(data.clips)}
    assert sources == {(True, "written"), (False, "computed")}
    for index in (0, next(i for i, c in enumerate(data.clips) if c.video in written)):
        item = data[index]
        # The flow explains the motion: the next frame warped back matches the first.
        still = (item["image"] - item["next_image"]).abs().mean().item()
        warped = np.abs(item["image"].permute(1, 2, 0).numpy()
                        - _warp(item["next_image"], item["flow"]))[20:-20, 20:-20].mean()
        assert item["flow"].shape == (2, 360, 640) and warped < 0.5 * still
    # Computing at load agrees with what the run wrote, to well under a pixel.
    index = next(i for i, c in enumerate(data.clips) if c.video in written)
    read = data[index]["flow"]
    data.clips[index] = dataclasses.replace(data.clips[index], flow=None)
    computed = data[index]
    assert computed["flow_source"] == "computed"
    assert (computed["flow"] - read).norm(dim=0).median().item() < 0.5


@pytest.fixture
def train_copy(train_out: Path, tmp_path: Path) -> Path:
    """A copy of the session's `train_out`, for a test to change."""
    shutil.copytree(train_out, tmp_path / "dataset")
    return tmp_path / "dataset"


@pytest.mark.slow
def test_manual_rejects_in_overrides_json_are_left_out(train_copy):
    everything = WSVDDataset(train_copy)
    videos = sorted(set(everything.videos()))
    overrides = train_copy / "overrides.json"
    entries = [{"video": videos[0], "shot": 0, "verdict": "reject", "note": "radial distortion",
                "time": "2026-01-01T00:00:00Z"},
               {"video": videos[1], "shot": None, "verdict": "not_stereo", "note": ""},
               {"video": videos[2], "shot": 0, "verdict": "accept", "note": "fine"}]
    overrides.write_text(json.dumps({"overrides": entries}))
    kept = WSVDDataset(train_copy)
    assert set(kept.videos()) == {videos[2]}
    assert len(kept) == everything.videos().count(videos[2])


@pytest.mark.slow
def test_splits_partition_the_videos_by_id_whatever_the_ratios(train_out):
    everything = WSVDDataset(train_out)
    by_split = {s: WSVDDataset(train_out, split=s) for s in SPLITS}
    assert sum(len(d) for d in by_split.values()) == len(everything)
    for split, data in by_split.items():
        assert all(split_of(v) == split for v in data.videos())
    only_test = {s: len(WSVDDataset(train_out, s, ratios=(0, 0, 1))) for s in SPLITS}
    assert only_test == {"train": 0, "val": 0, "test": len(everything)}
    with pytest.raises(ValueError, match="split must be"):
        WSVDDataset(train_out, split="validation")


def test_split_of_is_deterministic_stable_and_in_proportion():
    ids = [hashlib.sha256(str(i).encode()).hexdigest()[:16] for i in range(4000)]
    splits = [split_of(v) for v in ids]
    assert splits == [split_of(v) for v in reversed(ids)][::-1]  # no dependence on the others
    shares = {s: n / len(ids) for s, n in Counter(splits).items()}
    assert shares == pytest.approx({"train": 0.8, "val": 0.1, "test": 0.1}, abs=0.02)
    half = Counter(split_of(v, ratios=(1, 1, 2)) for v in ids)
    assert half["test"] / len(ids) == pytest.approx(0.5, abs=0.03)
    assert any(split_of(v, salt="other") != s for v, s in zip(ids, splits, strict=True))
    with pytest.raises(ValueError, match="three non-negative"):
        split_of(ids[0], ratios=(0.9, 0.1))


@pytest.mark.slow
def test_sampler_draws_one_clip_per_video_per_epoch(train_out):
    data = WSVDDataset(train_out)
    sampler = VideoSampler(data, seed=3)
    epochs = [list(sampler) for _ in range(6)]
    videos = sorted(set(data.videos()))
    assert len(sampler) == 3
    for epoch in epochs:
        assert sorted(data.clips[i].video for i in epoch) == videos
    assert len({tuple(e) for e in epochs}) > 1  # another clip, or order, each epoch
    longest = Counter(data.videos()).most_common(1)[0][0]
    picks = {i for e in epochs for i in e if data.clips[i].video == longest}
    assert len(picks) >= 3
    again = VideoSampler(data, seed=3)
    again.set_epoch(4)
    assert list(again) == epochs[4]
    loader = torch.utils.data.DataLoader(data, batch_size=3, sampler=sampler)
    batch = next(iter(loader))
    assert batch["image"].shape == (3, 3, 360, 640) and sorted(batch["video"]) == videos


@pytest.mark.slow
def test_errors_say_what_to_pass(train_copy, tmp_path):
    with pytest.raises(FileNotFoundError, match="--out folder of a wsvdcurate run"):
        WSVDDataset(tmp_path)
    (train_copy / "overrides.json").write_text(json.dumps({"overrides": {"a": "reject"}}))
    with pytest.raises(ValueError, match="'verdict': 'reject'"):
        WSVDDataset(train_copy)


def test_an_unreadable_frame_names_the_rerun_that_rewrites_it(tmp_path):
    """A plain rerun skips a video that is done, and --force alone takes its shots from the
    cache: the message names the cache folder to remove and --force (tried by hand: the frame
    is written again)."""
    from wsvdcurate.train.dataset import read_rgb

    broken = tmp_path / "out" / "frames" / "a3d3f4cd4ac72682" / "shot_0000" / "0000000.jpg"
    broken.parent.mkdir(parents=True)
    broken.write_text("not a JPEG")
    with pytest.raises(OSError) as caught:
        read_rgb(broken)
    assert f"remove {tmp_path / 'out' / 'cache' / 'a3d3f4cd4ac72682'}" in str(caught.value)
    assert "again with --force" in str(caught.value)
