"""Training on a curated dataset: the paper's NMG loss and metrics, a PyTorch Dataset over OUT,
splits by source video, a one-clip-per-video sampler and WebDataset shards.

torch is an optional extra (`pip install 'wsvdcurate[train]'`). The names below are imported on
first use, so that the torch-free parts (clips, splits, shards) work without it.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_EXPORTS = {
    "nmg_loss": "loss", "gradient_pairs": "loss",
    "nmg_error": "metrics", "depth_metrics": "metrics",
    "WSVDDataset": "dataset", "VideoSampler": "dataset",
    "Clip": "clips", "list_clips": "clips", "manual_rejects": "clips",
    "split_of": "splits", "SPLITS": "splits", "DEFAULT_RATIOS": "splits",
    "write_shards": "shards",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    except ModuleNotFoundError as exc:
        if exc.name != "torch":
            raise
        raise ModuleNotFoundError(
            f"wsvdcurate.train.{name} needs PyTorch: pip install 'wsvdcurate[train]' "
            "(torch 2.13.0, the CPU build)", name="torch") from exc
