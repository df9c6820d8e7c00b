"""A PyTorch Dataset over a run's output, and a sampler that draws one clip per video per epoch,
as the paper trained (§5: "we randomly sample 1 clip per video at each training epoch", so that
long videos do not dominate)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from ..flow import FlowBackend
from ..out import LocalStore, OutStore, open_out
from ..outputs import read_exr, read_image
from ..recipe import Recipe
from ..units.worker import flow_backend
from .clips import Clip, list_clips, video_recipes
from .splits import DEFAULT_RATIOS, DEFAULT_SALT


def _rewrite_hint(path: Path) -> str:
    """How to get a kept frame's file written again: a plain rerun skips a video that is done,
    and --force alone still takes its shots from the cache."""
    owner = LocalStore.frame_owner(path)
    if owner is not None:
        out, video = owner
        return (f"remove {out.url(out.cache_key(video))} and run `wsvdcurate run` on that "
                f"video into {out} again with --force to rewrite its frames")
    return "run `wsvdcurate run` on its video again, into a new --out, to rewrite it"


def read_rgb(path: Path, store: OutStore | None = None) -> np.ndarray:
    """An image file as RGB uint8 (H, W, 3), read through OUT's store where it is in one."""
    key = store.key_of(path) if store is not None else None
    bgr = store.read_image(key) if key is not None else read_image(path)
    if bgr is None:
        raise OSError(f"cannot read {path}: {_rewrite_hint(Path(path))}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _image_tensor(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)


class WSVDDataset(Dataset):
    """One item per kept frame that has a next kept frame in its shot (see `clips.list_clips`):

    - `image`, `next_image`: (3, H, W) float in [0, 1], the left views of the two frames
    - `flow`: (2, H, W) float, (u, v) px from `image` to `next_image`; `flow_source` says whether
      it was read from the run's flow EXR ("written", recipe `frames.write_flow`) or computed
      here ("computed", with the run's own temporal flow settings, `frames.temporal_flow`)
    - `disparity`: (1, H, W) float, px at the working width, d = x_left - x_right (unknown
      scale and shift: train with `nmg_loss`); `valid`: (1, H, W) bool, the left-right check
    - `video` (id), `shot`, `frame`, `next_frame`

    Manual rejects in OUT/overrides.json are left out. `split` picks the videos of one split by
    id (`splits.split_of` with `ratios` and `salt`); None takes them all.
    """

    def __init__(self, out: OutStore | Path | str, split: str | None = None,
                 ratios: Sequence[float] = DEFAULT_RATIOS, salt: str = DEFAULT_SALT) -> None:
        self.out = open_out(out)
        self.clips: list[Clip] = list_clips(self.out, split, ratios, salt)
        self._recipes = video_recipes(self.out)

    def __len__(self) -> int:
        return len(self.clips)

    def __getitem__(self, index: int) -> dict[str, Any]:
        clip = self.clips[index]
        image, next_image = read_rgb(clip.image, self.out), read_rgb(clip.next_image, self.out)
        channels, _ = self._exr(clip.disparity)
        if clip.flow is not None:
            flow_exr, _ = self._exr(clip.flow)
            flow, source = np.stack([flow_exr["u"], flow_exr["v"]], axis=-1), "written"
        else:
            flow, source = self._flow_backend(clip.video).flow(image, next_image), "computed"
        return {
            "image": _image_tensor(image), "next_image": _image_tensor(next_image),
            "flow": torch.from_numpy(np.ascontiguousarray(flow.transpose(2, 0, 1))),
            "flow_source": source,
            "disparity": torch.from_numpy(channels["disparity"])[None],
            "valid": torch.from_numpy(channels["valid"] > 0.5)[None],
            "video": clip.video, "shot": clip.shot, "frame": clip.frame,
            "next_frame": clip.next_frame,
        }

    def _exr(self, path: Path) -> tuple[dict[str, np.ndarray], dict[str, object]]:
        key = self.out.key_of(path)
        return self.out.read_exr(key) if key is not None else read_exr(path)

    def _flow_backend(self, video: str) -> FlowBackend:
        """The run's temporal flow backend for this video, as the run makes it (once per
        process and configuration)."""
        return flow_backend(Recipe.model_validate(self._recipes[video]).frames.temporal_flow)

    def videos(self) -> list[str]:
        """The video id of every item, in item order."""
        return [c.video for c in self.clips]


class VideoSampler(Sampler[int]):
    """Each epoch, one item drawn at random from each video, the videos in random order: an
    epoch is as long as the number of videos. Deterministic from `seed` and the epoch: each
    iteration is the next epoch, and `set_epoch` (as with DistributedSampler) picks one."""

    def __init__(self, dataset: WSVDDataset, seed: int = 0) -> None:
        by_video: dict[str, list[int]] = defaultdict(list)
        for index, video in enumerate(dataset.videos()):
            by_video[video].append(index)
        self.items = [by_video[v] for v in sorted(by_video)]
        self.seed, self.epoch = seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        self.epoch += 1  # without set_epoch, the next iteration is the next epoch
        order = torch.randperm(len(self.items), generator=generator).tolist()
        for v in order:
            pick = torch.randint(len(self.items[v]), (1,), generator=generator).item()
            yield self.items[v][pick]
