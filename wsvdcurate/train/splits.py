"""Train/val/test splits by source video, as the paper held out whole videos (§5: 50 held-out
videos for testing). A video's split is a function of its id alone, so it never changes as a
dataset grows or is listed in another order, and no frame of a test video is ever trained on."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

SPLITS = ("train", "val", "test")
DEFAULT_RATIOS = (0.8, 0.1, 0.1)  # train, val, test
DEFAULT_SALT = "wsvd"  # another salt draws another, equally deterministic, split


def _unit_interval(video_id: str, salt: str) -> float:
    """A uniform number in [0, 1) drawn from sha256 of the salted id."""
    digest = hashlib.sha256(f"{salt}:{video_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64


def check_ratios(ratios: Sequence[float]) -> tuple[float, float, float]:
    """The ratios as (train, val, test) fractions that sum to 1 (any positive scale is taken)."""
    if len(ratios) != len(SPLITS) or any(r < 0 for r in ratios) or sum(ratios) <= 0:
        raise ValueError(f"split ratios must be three non-negative numbers (train, val, test) "
                         f"with a positive sum, e.g. {DEFAULT_RATIOS}; got {tuple(ratios)}")
    total = float(sum(ratios))
    train, val, test = (r / total for r in ratios)
    return train, val, test


def split_of(video_id: str, ratios: Sequence[float] = DEFAULT_RATIOS,
             salt: str = DEFAULT_SALT) -> str:
    """"train", "val" or "test" for a video, in proportion to `ratios` over many videos."""
    train, val, _ = check_ratios(ratios)
    draw = _unit_interval(video_id, salt)
    if draw < train:
        return "train"
    return "val" if draw < train + val else "test"
